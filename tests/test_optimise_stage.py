"""The optimise stage end to end: decompose -> poses -> optimise, report, determinism, refusals."""

from __future__ import annotations

import hashlib
import json

import numpy as np
import pytest

from sculpt.core.artefacts import load_json, load_npz, make_meta, save_npz
from sculpt.core.config import load_cell
from sculpt.robot.tool import describe_tools, tools_from_cell
from tests.conftest import ROOT, decomposed_box, write_json
from tests.test_optimise_problem import FAST


@pytest.fixture(scope="module")
def job(tmp_path_factory):
    """A 40 x 40 x 20 mm box (z from 0 to 20 mm), its patches.npz, a turntable cell with fast settings."""
    d = decomposed_box(tmp_path_factory.mktemp("opt"), (40, 40, 20))
    cell = json.loads((ROOT / "examples" / "eye" / "cell.json").read_text())
    cell["optimise"] = {**FAST, "phase1_iterations": 6, "phase2_iterations": 3}
    write_json(d / "cell.json", cell)
    return d


def write_poses(path, d, ys=(-0.006, 0.006), z=0.0203, mesh_sha=None, extra=()):
    """Straight cuts along +x over the box top (the target top is at z = 20 mm), then the
    paths ``extra``: (position (n, 3), rotation (3, 3)) each."""
    patches = load_npz(d / "patches.npz", "sculpt.patches")
    assert np.isclose(patches["vertices"][:, 2].max(), 0.02)
    tools = tools_from_cell(load_cell(d / "cell.json"))
    pos, rot, off = [], [], [0]
    for y in ys:
        x = np.linspace(-0.015, 0.015, 7)
        pos.append(np.stack([x, np.full_like(x, y), np.full_like(x, z)], axis=1))
        rot.append(np.repeat(np.eye(3)[None], len(x), axis=0))
        off.append(off[-1] + len(x))
    for p_, r_ in extra:
        pos.append(p_)
        rot.append(np.repeat(np.asarray(r_, float)[None], len(p_), axis=0))
        off.append(off[-1] + len(p_))
    pos = np.concatenate(pos)
    n, P = len(pos), len(off) - 1
    meta = make_meta("sculpt.poses", 1, {"patches": d / "patches.npz"}, {}, patch_names=patches.meta["patch_names"],
                     mesh_sha256=mesh_sha or patches.meta["mesh_sha256"], tools=describe_tools(tools))
    save_npz(path, meta, {
        "position": pos, "rotation": np.concatenate(rot), "path_offsets": np.array(off),
        "path_patch": np.zeros(P, np.int64), "path_tool": np.zeros(P, np.int64), "path_blade": np.zeros(P, np.int64),
        "point_index": np.concatenate([np.arange(b - a) for a, b in zip(off[:-1], off[1:])]).astype(np.int64),
        "realign_angle": np.zeros(n), "realigned": np.zeros(n, bool), "curvature": np.zeros(n)})
    return path


def _sha(p):
    return hashlib.sha256(p.read_bytes()).hexdigest()


def test_optimise_writes_trajectory_and_report_deterministically(job, tmp_path, run_cli):
    poses = write_poses(tmp_path / "poses.npz", job)
    outs = []
    for k in ("a", "b"):
        out = tmp_path / k / "trajectory.npz"
        rc, _, err = run_cli("optimise", "-q", "--patches", job / "patches.npz", "--poses", poses,
                             "--cell", job / "cell.json", "-o", out)
        assert rc == 0, err
        outs.append(out)
    assert _sha(outs[0]) == _sha(outs[1])
    assert _sha(outs[0].parent / "optimise-report.json") != "" and \
        load_json(outs[0].parent / "optimise-report.json", "sculpt.optimise-report")["feasible"] is True
    tr = load_npz(outs[0], "sculpt.trajectory")
    rep = load_json(outs[0].parent / "optimise-report.json", "sculpt.optimise-report")
    q, seg, cut = tr["q"], tr["segment"], tr["cut_id"]
    assert tr.meta["joint_names"][-1] == "turntable" and q.shape[1] == 7
    assert set(np.unique(cut[seg == 2])) == {0, 1} and np.all(cut[seg == 0] == -1)
    assert rep["trajectory_points"] == len(q) and rep["patches"][0]["cuts"] == 2
    # both rest ends, turntable on the grid, the tool pose columns agree with the cell's kinematics
    from sculpt.robot import Cell

    cell = Cell.from_config(load_cell(job / "cell.json"))
    assert np.allclose(q[0], cell.rest_q) and np.allclose(q[-1], cell.rest_q)
    assert np.allclose(q[:, -1] / cell.turntable_step, np.round(q[:, -1] / cell.turntable_step))
    P = cell.tool_poses(q, "rect-10")
    assert np.allclose(P[:, :3, 3], tr["tool_position"]) and np.allclose(P[:, :3, :3], tr["tool_rotation"])
    # cut points stay near the input (1 mm of stock above the 20 mm top), none gouges
    assert np.all(np.abs(tr["tool_position"][seg == 2, 2] - 0.020) < 0.002)
    figs = rep["patches"][0]["figures"]
    assert figs["gouge_m"]["value"] >= -cell.config["optimise"]["gouge_tolerance_m"]
    assert {ph["phase"] for ph in rep["patches"][0]["phases"]} >= {"1", "2"}


def test_unavoidable_collision_exits_3_and_writes_no_trajectory(job, tmp_path, run_cli):
    cell = json.loads((job / "cell.json").read_text())
    # an obstacle right over the workpiece: every cut runs through it
    cell["obstacles"].append({"name": "lid", "kind": "box", "size_m": [0.2, 0.2, 0.01],
                              "pose": {"xyz_m": [0.45, 0.0, 0.06 + 0.025]}})
    cpath = write_json(tmp_path / "cell.json", cell)
    poses = write_poses(tmp_path / "poses.npz", job, ys=(0.0,))
    out = tmp_path / "x" / "trajectory.npz"
    rc, _, err = run_cli("optimise", "-q", "--patches", job / "patches.npz", "--poses", poses, "--cell", cpath,
                         "-o", out)
    assert rc == 3, err
    assert "hard constraints fail" in err and "obstacle" in err
    assert not out.exists()
    rep = load_json(out.parent / "optimise-report.json", "sculpt.optimise-report")
    assert rep["feasible"] is False and rep["written"] is None
    assert any(f["constraint"] in ("tool_obstacle_m", "robot_obstacle_m") for f in rep["patches"][0]["failures"])
    rc, _, err = run_cli("optimise", "-q", "--patches", job / "patches.npz", "--poses", poses, "--cell", cpath,
                         "-o", out, "--allow-infeasible")
    assert rc == 0
    assert not out.exists() and (out.parent / "trajectory.infeasible.npz").exists()
    assert load_npz(out.parent / "trajectory.infeasible.npz", "sculpt.trajectory").meta["feasible"] is False


def test_points_no_pose_reaches_are_left_uncut_and_reported(job, tmp_path, run_cli):
    """A path along the box's foot with the handle pointing down into the turntable: dropped before
    the seed (named in uncut_points); the two cuts on the top are optimised as before."""
    y = np.linspace(-0.015, 0.015, 7)
    foot = np.stack([np.full_like(y, 0.0205), y, np.full_like(y, 0.002)], axis=1)
    down = np.diag([1.0, -1.0, -1.0])                 # incline -z: the handle below the clay
    poses = write_poses(tmp_path / "poses.npz", job, extra=[(foot, down)])
    out = tmp_path / "trajectory.npz"
    rc, _, err = run_cli("optimise", "--patches", job / "patches.npz", "--poses", poses,
                         "--cell", job / "cell.json", "-o", out)
    assert rc == 0, err
    assert "7 of 21 cut points left uncut" in err
    rep = load_json(tmp_path / "optimise-report.json", "sculpt.optimise-report")
    patch = rep["patches"][0]
    assert patch["uncut_points"] == [{"path": 2, "first": 0, "end": 7}]
    assert patch["cuts"] == 2 and rep["feasible"] is True
    tr = load_npz(out, "sculpt.trajectory")
    assert set(np.unique(tr["cut_id"][tr["segment"] == 2])) == {0, 1}
    # a patch with nothing reachable is a failure (exit 3), not a quiet empty program
    only = write_poses(tmp_path / "only.npz", job, ys=(), extra=[(foot, down)])
    rc, _, err = run_cli("optimise", "-q", "--patches", job / "patches.npz", "--poses", only,
                         "--cell", job / "cell.json", "-o", tmp_path / "none" / "trajectory.npz")
    assert rc == 3 and "no cut point reachable clear" in err
    rep = load_json(tmp_path / "none" / "optimise-report.json", "sculpt.optimise-report")
    assert rep["patches"][0]["status"] == "unreachable" and rep["patches"][0]["failures"][0]["constraint"] == "reach"
    assert not (tmp_path / "none" / "trajectory.npz").exists()


def test_refuses_poses_of_another_mesh_and_unknown_patch(job, tmp_path, run_cli):
    poses = write_poses(tmp_path / "poses.npz", job, mesh_sha="f" * 64)
    rc, _, err = run_cli("optimise", "--patches", job / "patches.npz", "--poses", poses, "--cell", job / "cell.json",
                         "-o", tmp_path / "t.npz")
    assert rc == 2 and "mesh_sha256" in err and "another mesh" in err
    poses = write_poses(tmp_path / "poses2.npz", job)
    rc, _, err = run_cli("optimise", "--patches", job / "patches.npz", "--poses", poses, "--cell", job / "cell.json",
                         "-o", tmp_path / "t.npz", "--patch", "nose")
    assert rc == 2 and "--patch" in err and "unknown patch" in err
    assert not (tmp_path / "t.npz").exists()
