"""retime: 5000 waypoints with the tool-speed constraint (goal: at most 1 s), and the
fabrication-time ratio against the paper's movej-at-1-rad/s baseline (goal: at most 0.7).

Part 1 is synthetic on the real UR5 + turntable cell (``examples/head/cell.json``):
40 straight 5 cm cuts of 100 IK waypoints (0.5 mm apart), side by side 4 mm apart, each
joined to the next by a free move of 25 waypoints (joint-space line with the shoulder
lifted 0.04 rad at its middle), and a last free move back to rest: 5000 waypoints, 80 pieces. The time covers the whole
``sculpt.retime.retime`` call (toppra per piece, the tool Jacobian on its gridpoints,
sampling at 8 ms, the Jacobian at every sample).

Part 2 retimes every ``build/<example>/trajectory.npz`` that exists (made by ``make
pipeline EXAMPLE=<example>``) with ``examples/<example>/cell.json``.

Part 3 ("seeded") does the same for every example on optimise's SEED trajectory (its own
layout and IK seed, ``sculpt.optimise.layout`` and ``.seed``, not optimised): the poses come from
``build/<example>/poses.npz`` or from running decompose, init-paths and tool-directions
into a temporary folder. Same cut paths, leads and free runs as the optimised job, so the
ratio against the baseline is representative while optimised trajectories are missing.
"""

from __future__ import annotations

import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from bench._harness import measure, write_result
from sculpt.core.artefacts import load_npz
from sculpt.core.config import load_cell
from sculpt.retime import Limits, baseline_duration, retime, summarise
from sculpt.robot import Cell
from sculpt.robot.tool import tools_from_cell

ROOT = Path(__file__).resolve().parent.parent


def synthetic_job(cell, tool, n_cuts=40, per_cut=100, per_free=25):
    P0 = cell.tool_poses(cell.rest_q[None], tool)[0]
    P0[:3, 3] += np.array([0.25, 0.0, -0.05])
    facing, aligning = P0[:3, 0], P0[:3, 1]
    qs, seg, cut = [], [], []
    seed = cell.rest_q
    s = np.linspace(0.0, 1.0, per_cut)[:, None]
    for k in range(n_cuts):
        start = P0[:3, 3] + (k - n_cuts / 2) * 0.004 * aligning
        P = np.repeat(P0[None], per_cut, 0)
        P[:, :3, 3] = start + s * 0.05 * facing
        ik = cell.ik(tool, P, q_seed=seed)
        if not np.all(ik.ok):
            raise RuntimeError(f"cut {k} unreachable")
        if qs:  # free move from the previous cut's end, the shoulder lifted 0.04 rad at its middle
            a, b = qs[-1][-1], ik.q[0]
            f = np.linspace(0.0, 1.0, per_free + 2)[1:-1, None]
            lift = np.zeros(cell.nq)
            lift[1] = -0.04
            qs.append(a + f * (b - a) + np.sin(np.pi * f) * lift)
            seg.append(np.zeros(per_free, np.int8))
            cut.append(np.full(per_free, -1, np.int64))
        qs.append(ik.q)
        seg.append(np.full(per_cut, 2, np.int8))
        cut.append(np.full(per_cut, k, np.int64))
        seed = ik.q[-1]
    f = np.linspace(0.0, 1.0, per_free + 1)[1:, None]   # and back to rest
    qs.append(seed + f * (cell.rest_q - seed))
    seg.append(np.zeros(per_free, np.int8))
    cut.append(np.full(per_free, -1, np.int64))
    q = np.concatenate(qs)
    return q, np.concatenate(seg), np.concatenate(cut)


def run_retime(q, seg, cut, limits, cell, tool):
    data = cell.make_data()
    patch = np.where(cut >= 0, 0, -1)
    timed = retime(q, seg, cut, patch, np.zeros(len(q), np.int64), limits,
                   lambda qq, ti: cell.tool_jacobians(qq, tool, data=data))
    rep = summarise(timed, limits, baseline_duration(q, limits.baseline_joint_speed, limits.baseline_joint_accel,
                                                     float(cell.velocity_limit[6]) if cell.nq > 6 else None))
    return {"duration_s": rep["duration_s"], "samples": rep["n_samples"], "pieces": rep["pieces"]["count"],
            "peak_cut_speed_mm_s": rep["cut"]["peak_speed_mm_s"],
            "cut_time_in_window_fraction": rep["cut"]["time_in_window_fraction"],
            "baseline_s": rep["baseline"]["duration_s"],
            "baseline_constant_speed_s": rep["baseline"]["constant_speed_duration_s"],
            "ratio_to_baseline": rep["ratio_to_baseline"], "violations": len(rep["violations"])}


def load(cell_path):
    cfg = load_cell(cell_path)
    cell = Cell.from_config(cfg, tools_from_cell(cfg))
    return cfg, cell, Limits.from_cell(cfg, cell)


def examples():
    out = []
    for traj_path in sorted((ROOT / "build").glob("*/trajectory.npz")):
        name = traj_path.parent.name
        cell_path = ROOT / "examples" / name / "cell.json"
        if not cell_path.exists():
            continue
        cfg, cell, limits = load(cell_path)
        traj = load_npz(traj_path, "sculpt.trajectory")
        tools = [cell.tools[t["name"]] for t in traj.meta["tools"]]
        data = cell.make_data()
        q = traj["q"]
        res = measure(lambda: _example(q, traj, limits, cell, tools, data))
        out.append({"example": name, "waypoints": int(len(q)), "seconds": res["seconds"], **res["value"]})
    return out


def _example(q, traj, limits, cell, tools, data):
    timed = retime(q, traj["segment"], traj["cut_id"], traj["patch_id"], traj["tool_index"], limits,
                   lambda qq, ti: cell.tool_jacobians(qq, tools[ti], data=data))
    base = baseline_duration(q, limits.baseline_joint_speed, limits.baseline_joint_accel,
                             float(cell.velocity_limit[6]) if cell.nq > 6 else None)
    rep = summarise(timed, limits, base)
    return {"duration_s": rep["duration_s"], "cut_s": rep["by_kind_s"]["cut"],
            "baseline_s": base["duration_s"], "baseline_constant_speed_s": base["constant_speed_duration_s"],
            "ratio_to_baseline": rep["ratio_to_baseline"],
            "peak_cut_speed_mm_s": rep["cut"]["peak_speed_mm_s"],
            "cut_time_in_window_fraction": rep["cut"]["time_in_window_fraction"],
            "violations": len(rep["violations"])}


def poses_of(name: str, tmp: Path):
    """poses.npz of an example: build/<name>/poses.npz, else made by the first three stages in ``tmp``."""
    built = ROOT / "build" / name / "poses.npz"
    if built.exists():
        return built
    ex, out = ROOT / "examples" / name, tmp / name
    steps = [["decompose", "--design", ex / "design.json", "-o", out / "patches.npz"],
             ["init-paths", "--patches", out / "patches.npz", "--design", ex / "design.json", "--cell",
              ex / "cell.json", "-o", out / "toolpaths.npz"],
             ["tool-directions", "--toolpaths", out / "toolpaths.npz", "--design", ex / "design.json", "--cell",
              ex / "cell.json", "-o", out / "poses.npz"]]
    for st in steps:
        rc = subprocess.call([sys.executable, "-m", "stages", *map(str, st), "-q"], cwd=ROOT)
        if rc:
            return None
    return out / "poses.npz"


def seeded_trajectory(cfg, cell, poses):
    """optimise's seed for every patch, joined as optimise joins patches (shared rest points)."""
    from sculpt.optimise.layout import build_layout, resample_path
    from sculpt.optimise.seed import seed

    p = cfg["optimise"]
    off, pp, pt = poses["path_offsets"], poses["path_patch"], poses["path_tool"]
    names = [t["name"] for t in poses.meta["tools"]]
    rows = []
    for pid in sorted(set(int(x) for x in pp)):
        ks = [k for k in range(len(pp)) if pp[k] == pid and off[k + 1] > off[k]]
        tool = cell.tool(names[int(pt[ks[0]])])
        paths = [(k, *resample_path(poses["position"][off[k]:off[k + 1]], poses["rotation"][off[k]:off[k + 1]],
                                    p["cut_point_spacing_m"])) for k in ks]
        q, lay, _ = seed(cell, tool, build_layout(paths, p), p)
        start = 0 if not rows else 1
        rows.append((q[start:], lay.segment[start:], lay.cut_id[start:], np.full(lay.T - start, pid),
                     np.full(lay.T - start, [t.name for t in cell.tools.values()].index(tool.name))))
    return [np.concatenate([r[i] for r in rows]) for i in range(5)]


def seeded_examples():
    out = []
    with tempfile.TemporaryDirectory() as tmp:
        for ex in sorted((ROOT / "examples").iterdir()):
            if not ((ex / "design.json").exists() and (ex / "cell.json").exists()):
                continue
            poses_path = poses_of(ex.name, Path(tmp))
            if poses_path is None:
                out.append({"example": ex.name, "error": "the stages before optimise failed"})
                continue
            cfg, cell, limits = load(ex / "cell.json")
            poses = load_npz(poses_path, "sculpt.poses")
            q, seg, cut, patch, tool_index = seeded_trajectory(cfg, cell, poses)
            tools = list(cell.tools.values())
            data = cell.make_data()
            traj = {"segment": seg.astype(np.int8), "cut_id": cut, "patch_id": patch.astype(np.int64),
                    "tool_index": tool_index.astype(np.int64)}
            try:
                res = measure(lambda: _example(q, traj, limits, cell, tools, data))
            except RuntimeError as e:  # e.g. the unoptimised seed leaves a joint limit
                out.append({"example": ex.name, "waypoints": int(len(q)), "error": str(e)})
                continue
            out.append({"example": ex.name, "waypoints": int(len(q)), "seconds": res["seconds"], **res["value"]})
    return out


def main():
    cfg, cell, limits = load(ROOT / "examples" / "head" / "cell.json")
    tool = cell.tools[cfg["tools"][0]["name"]]
    q, seg, cut = synthetic_job(cell, tool)
    assert len(q) == 5000, len(q)
    res = measure(run_retime, q, seg, cut, limits, cell, tool, repeat=3)
    ex = examples()
    seeded = seeded_examples()
    ratios = [e["ratio_to_baseline"] for e in ex]
    seeded_ratios = [e["ratio_to_baseline"] for e in seeded if "ratio_to_baseline" in e]
    write_result("retime", {
        "synthetic_5000": {"waypoints": int(len(q)), "seconds": res["seconds"], "seconds_all": res["seconds_all"],
                           "peak_rss_mib": res["peak_rss_mib"], "goal_seconds": 1.0,
                           "meets_goal": res["seconds"] <= 1.0, **res["value"]},
        "examples": ex,
        "ratio_goal": 0.7,
        "examples_meet_ratio_goal": bool(ex) and all(r <= 0.7 for r in ratios),
        "seeded_examples": seeded,
        "seeded_examples_meet_ratio_goal": bool(seeded_ratios) and all(r <= 0.7 for r in seeded_ratios),
        "note": ("examples is empty until build/<example>/trajectory.npz exists (make pipeline)" if not ex else
                 "baseline: movej rest to rest at every waypoint, leading axis 1 rad/s, 1.4 rad/s^2"),
    })


if __name__ == "__main__":
    main()
