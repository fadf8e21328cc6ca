"""Per-patch optimisation and its merge: the merged parts are the whole run, bit for bit; parts that
do not belong together are refused (exit 2, nothing written)."""

from __future__ import annotations

import hashlib
import json
import shutil

import numpy as np
import pytest
import trimesh

from sculpt.core.artefacts import load_json, load_npz, make_meta, save_json, save_npz
from sculpt.core.config import load_cell, public
from sculpt.robot.tool import describe_tools, tools_from_cell
from stages.cli import main
from tests.conftest import ROOT, write_json
from tests.test_optimise_problem import FAST


def _sha(p):
    return hashlib.sha256(p.read_bytes()).hexdigest()


@pytest.fixture(scope="module")
def job(tmp_path_factory):
    """A 40 x 40 x 20 mm box in three patches (left and right half of the top, each with two straight
    cuts; the bottom without paths), a fast turntable cell, the whole run and the per-patch parts."""
    d = tmp_path_factory.mktemp("merge")
    trimesh.creation.box(extents=[40, 40, 20]).subdivide().subdivide().export(d / "box.off")
    write_json(d / "design.json", {
        "schema": "sculpt.design", "version": 1, "mesh": "box.off", "units": "mm", "fit_size": 40,
        "overlap_rings": 2, "strokes": [{"patch": "left", "points": [[-12, -5, 10], [-12, 5, 10]]},
                                        {"patch": "right", "points": [[12, -5, 10], [12, 5, 10]]},
                                        {"patch": "under", "points": [[0, -5, -10], [0, 5, -10]]}]})
    assert main(["decompose", "-q", "--design", str(d / "design.json"), "-o", str(d / "patches.npz")]) == 0
    cell = json.loads((ROOT / "examples" / "eye" / "cell.json").read_text())
    cell["optimise"] = {**FAST, "phase1_iterations": 6, "phase2_iterations": 3}
    write_json(d / "cell.json", cell)
    patches = load_npz(d / "patches.npz", "sculpt.patches")
    assert patches.meta["patch_names"] == ["left", "right", "under"]
    assert np.isclose(patches["vertices"][:, 2].max(), 0.02)
    # cuts along +x over each half of the top (1 mm of stock over z = 20 mm): patch 0 left, patch 1 right
    pos, off, pp = [], [0], []
    for pid, x0 in ((0, -0.016), (0, -0.016), (1, 0.006), (1, 0.006)):
        y = 0.006 if len(pp) % 2 else -0.006
        x = np.linspace(x0, x0 + 0.010, 6)
        pos.append(np.stack([x, np.full_like(x, y), np.full_like(x, 0.0203)], axis=1))
        off.append(off[-1] + len(x))
        pp.append(pid)
    pos = np.concatenate(pos)
    n, P = len(pos), len(pp)
    tools = tools_from_cell(load_cell(d / "cell.json"))
    save_npz(d / "poses.npz", make_meta("sculpt.poses", 1, {"patches": d / "patches.npz"}, {},
                                        patch_names=patches.meta["patch_names"],
                                        mesh_sha256=patches.meta["mesh_sha256"], tools=describe_tools(tools)), {
        "position": pos, "rotation": np.repeat(np.eye(3)[None], n, axis=0), "path_offsets": np.array(off),
        "path_patch": np.array(pp, np.int64), "path_tool": np.zeros(P, np.int64),
        "path_blade": np.zeros(P, np.int64),
        "point_index": np.concatenate([np.arange(b - a) for a, b in zip(off[:-1], off[1:])]).astype(np.int64),
        "realign_angle": np.zeros(n), "realigned": np.zeros(n, bool), "curvature": np.zeros(n)})
    common = ["--patches", str(d / "patches.npz"), "--poses", str(d / "poses.npz"), "--cell", str(d / "cell.json")]
    assert main(["optimise", "-q", *common, "-o", str(d / "whole" / "trajectory.npz")]) == 0
    for pid in (0, 1):
        assert main(["optimise", "-q", *common, "--patch-id", str(pid), "-o", str(d / "parts" / f"{pid}.npz")]) == 0
    return d, common


def _merge(run_cli, common, parts, out):
    return run_cli("optimise", *common, "--merge", *parts, "-o", out)


def _no_seconds(doc):
    """A report without its timings and output name (they differ between runs)."""
    if isinstance(doc, dict):
        return {k: _no_seconds(v) for k, v in doc.items() if k not in ("seconds", "written")}
    if isinstance(doc, list):
        return [_no_seconds(v) for v in doc]
    return doc


def test_list_patches_prints_the_ids_with_paths(job, run_cli):
    d, common = job
    rc, out, err = run_cli("optimise", "--list-patches", "--poses", d / "poses.npz")
    assert rc == 0, err
    assert out.split() == ["0", "1"]          # 'under' (id 2) has no paths


def test_parts_are_one_patch_each_with_their_report(job):
    d, _ = job
    for pid, name in ((0, "left"), (1, "right")):
        part = load_npz(d / "parts" / f"{pid}.npz", "sculpt.trajectory")
        assert part.meta["patches_optimised"] == [name] and part.meta["params"]["patch"] == name
        assert np.all(part["patch_id"] == pid)
        rep = load_json(d / "parts" / f"{pid}-report.json", "sculpt.optimise-report")
        assert [p["name"] for p in rep["patches"]] == [name] and rep["trajectory_points"] == len(part["q"])
    assert not (d / "parts" / "optimise-report.json").exists()


def test_merged_parts_are_the_whole_run_bit_for_bit(job, tmp_path, run_cli):
    d, common = job
    out = tmp_path / "trajectory.npz"
    # given in any order: joined in patch-id order
    rc, _, err = _merge(run_cli, common, [d / "parts" / "1.npz", d / "parts" / "0.npz"], out)
    assert rc == 0, err
    whole = d / "whole" / "trajectory.npz"
    assert _sha(out) == _sha(whole)            # every array and the meta
    a, b = load_npz(out, "sculpt.trajectory"), load_npz(whole, "sculpt.trajectory")
    assert a.meta["patches_optimised"] == ["left", "right"]
    for k in b.arrays:
        assert np.array_equal(a[k], b[k]), k
    # the report: the whole run's, point indices into the joined trajectory, timings aside
    ra = load_json(tmp_path / "optimise-report.json", "sculpt.optimise-report")
    rb = load_json(d / "whole" / "optimise-report.json", "sculpt.optimise-report")
    assert _no_seconds(ra) == _no_seconds(rb)
    assert ra["written"] == str(out) and ra["seconds"] == pytest.approx(
        sum(load_json(d / "parts" / f"{i}-report.json", "sculpt.optimise-report")["seconds"] for i in (0, 1)), abs=2e-3)
    # a figure of the second patch points at the same configuration in the joined file as in its part
    part = load_npz(d / "parts" / "1.npz", "sculpt.trajectory")
    rp = load_json(d / "parts" / "1-report.json", "sculpt.optimise-report")
    fig = "joint_limit_margin_rad"
    assert np.array_equal(a["q"][ra["patches"][1]["figures"][fig]["point"]],
                          part["q"][rp["patches"][0]["figures"][fig]["point"]])


def _copy_part(d, pid, dst, name=None, meta=None, q0=None):
    """A copy of part ``pid`` (and its report) at dst/<name>.npz, meta fields and q[0] replaced."""
    dst.mkdir(exist_ok=True)
    name = name or str(pid)
    src = load_npz(d / "parts" / f"{pid}.npz", "sculpt.trajectory")
    arrays = {k: src[k].copy() for k in src.arrays}
    if q0 is not None:
        arrays["q"][0] = q0
    save_npz(dst / f"{name}.npz", {**src.meta, **(meta or {})}, arrays)
    shutil.copy(d / "parts" / f"{pid}-report.json", dst / f"{name}-report.json")
    return dst / f"{name}.npz"


@pytest.mark.parametrize("case, field, words", [
    ("other mesh", "mesh_sha256", "this job's is"),
    ("infeasible", "feasible", "never merged"),
    ("overlap", "patches_optimised", "also in"),
    ("missing", "--merge", "'right'"),
    ("rest point", "q", "rest point"),
    ("no report", "--merge", "report"),
    ("whole run", "patches_optimised", "one patch"),
])
def test_merge_refuses_parts_that_do_not_belong(job, tmp_path, run_cli, case, field, words):
    d, common = job
    p0, p1 = d / "parts" / "0.npz", d / "parts" / "1.npz"
    bad = tmp_path / "bad"
    if case == "other mesh":
        parts, culprit = [p0, _copy_part(d, 1, bad, meta={"mesh_sha256": "f" * 64})], bad / "1.npz"
    elif case == "infeasible":
        parts, culprit = [_copy_part(d, 0, bad, meta={"feasible": False}), p1], bad / "0.npz"
    elif case == "overlap":
        parts, culprit = [p0, p1, _copy_part(d, 1, bad, name="again")], bad / "again.npz"
    elif case == "missing":
        parts, culprit = [p0], None
    elif case == "rest point":
        parts, culprit = [p0, _copy_part(d, 1, bad, q0=np.full(7, 0.1))], bad / "1.npz"
    elif case == "no report":
        culprit = _copy_part(d, 1, bad)
        (bad / "1-report.json").unlink()
        parts, culprit = [p0, culprit], bad / "1-report.json"
    else:
        parts, culprit = [p0, p1, d / "whole" / "trajectory.npz"], d / "whole" / "trajectory.npz"
    out = tmp_path / "out" / "trajectory.npz"
    rc, _, err = _merge(run_cli, common, parts, out)
    assert rc == 2, err
    assert field in err and words in err and "Traceback" not in err
    if culprit is not None:
        assert str(culprit) in err
    assert not out.parent.exists()             # nothing written, not even the report


def test_merge_refuses_parts_of_another_cell(job, tmp_path, run_cli):
    d, common = job
    cell = json.loads((d / "cell.json").read_text())
    cell["optimise"]["phase2_iterations"] += 1
    other = write_json(tmp_path / "cell.json", cell)
    args = common[:-1] + [str(other)]
    out = tmp_path / "out" / "trajectory.npz"
    rc, _, err = _merge(run_cli, args, [d / "parts" / "0.npz", d / "parts" / "1.npz"], out)
    assert rc == 2 and "cell_sha256" in err and str(d / "parts" / "0.npz") in err
    assert not out.exists()


def test_patch_id_out_of_range_and_patch_without_paths(job, tmp_path, run_cli):
    d, common = job
    rc, _, err = run_cli("optimise", *common, "--patch-id", "7", "-o", tmp_path / "7.npz")
    assert rc == 2 and "--patch-id" in err and "unknown patch id" in err
    rc, _, err = run_cli("optimise", *common, "--patch-id", "2", "-o", tmp_path / "2.npz")
    assert rc == 2 and "'under' has no paths" in err
    rc, _, err = run_cli("optimise", *common, "--reuse", "-o", tmp_path / "t.npz")
    assert rc == 2 and "--reuse" in err and "needs --patch" in err
    assert not list(tmp_path.iterdir())


def _poses_with(d, path, shift_path, dy):
    """A copy of the job's poses with path ``shift_path`` moved by ``dy`` (m) along y."""
    src = load_npz(d / "poses.npz", "sculpt.poses")
    arrays = {k: src[k].copy() for k in src.arrays}
    off = arrays["path_offsets"]
    arrays["position"][off[shift_path]:off[shift_path + 1], 1] += dy
    save_npz(path, src.meta, arrays)
    return path


def test_patch_inputs_sha256_changes_with_what_the_patch_reads_only(job, tmp_path):
    from sculpt.optimise.merge import patch_inputs_sha256

    d, _ = job
    patches = load_npz(d / "patches.npz", "sculpt.patches")
    pf = patches.ragged("patch_faces")
    V, F, label = patches["vertices"], patches["faces"], patches["face_label"]

    cell0 = public(load_cell(d / "cell.json"))

    def keys(poses_path, label=label, cell=cell0):
        p = load_npz(poses_path, "sculpt.poses")
        poses = {"position": p["position"], "rotation": p["rotation"], "path_offsets": p["path_offsets"],
                 "path_patch": p["path_patch"], "path_tool_name": ["rect-10"] * len(p["path_patch"])}
        return [patch_inputs_sha256(V, F, label, pf[i], i, n, poses, cell, "1") for i, n in ((0, "left"), (1, "right"))]

    base = keys(d / "poses.npz")
    moved = keys(_poses_with(d, tmp_path / "p.npz", 3, 0.0005))     # path 3 is patch 1's
    assert moved[0] == base[0] and moved[1] != base[1]
    assert keys(_poses_with(d, tmp_path / "q.npz", 0, 0.0005))[1] == base[1]
    relabel = label.copy()
    relabel[np.flatnonzero(label == 0)[:3]] = 2                       # patch 0 cuts less before patch 1
    assert keys(d / "poses.npz", label=relabel)[1] != base[1]
    other = json.loads(json.dumps(cell0))
    other["limits"] = {**other["limits"], "joint_accel_rad_s2": 9.0}  # any setting of the cell, defaults included
    assert all(a != b for a, b in zip(keys(d / "poses.npz", cell=other), base))


def test_reuse_keeps_unchanged_parts_and_the_merge_is_still_the_whole_run(job, tmp_path, run_cli):
    d, common = job
    poses = _poses_with(d, tmp_path / "poses.npz", 3, 0.0005)        # only patch 1 ('right') changes
    args = ["--patches", d / "patches.npz", "--poses", poses, "--cell", d / "cell.json"]
    parts = tmp_path / "parts"
    parts.mkdir()
    for f in ("0.npz", "0-report.json", "1.npz", "1-report.json"):
        shutil.copy(d / "parts" / f, parts / f)
    old = {i: load_npz(d / "parts" / f"{i}.npz", "sculpt.trajectory") for i in (0, 1)}
    rc, _, err = run_cli("optimise", *args, "--reuse", "--patch-id", "0", "-o", parts / "0.npz")
    assert rc == 0 and "kept it" in err, err
    kept = load_npz(parts / "0.npz", "sculpt.trajectory")
    assert np.array_equal(kept["q"], old[0]["q"]) and kept.meta["poses_sha256"] != old[0].meta["poses_sha256"]
    assert load_json(parts / "0-report.json", "sculpt.optimise-report")["seconds"] == \
        load_json(d / "parts" / "0-report.json", "sculpt.optimise-report")["seconds"]
    rc, _, err = run_cli("optimise", *args, "--reuse", "--patch-id", "1", "-o", parts / "1.npz")
    assert rc == 0 and "kept it" not in err, err
    assert not np.array_equal(load_npz(parts / "1.npz", "sculpt.trajectory")["q"], old[1]["q"])
    rc, _, err = run_cli("optimise", "-q", *args, "--merge", parts / "0.npz", parts / "1.npz", "-o", tmp_path / "m.npz")
    assert rc == 0, err
    rc, _, err = run_cli("optimise", "-q", *args, "-o", tmp_path / "whole" / "trajectory.npz")
    assert rc == 0, err
    assert _sha(tmp_path / "m.npz") == _sha(tmp_path / "whole" / "trajectory.npz")
    # a part whose settings differ (a default of the cell schema changed since) is optimised again
    _copy_part(d, 0, tmp_path / "stale", meta={"params": {**old[0].meta["params"], "optimise": {
        **old[0].meta["params"]["optimise"], "seed": 99}}})
    rc, _, err = run_cli("optimise", *args, "-v", "--reuse", "--patch-id", "0", "-o", tmp_path / "stale" / "0.npz")
    assert rc == 0 and "kept it" not in err and "params.optimise.seed of patch 'left' changed" in err, err
    # a part of the old poses (not refreshed) is refused by the merge
    rc, _, err = run_cli("optimise", *args, "--merge", d / "parts" / "0.npz", parts / "1.npz", "-o", tmp_path / "x.npz")
    assert rc == 2 and "poses_sha256" in err and not (tmp_path / "x.npz").exists()


def test_a_part_from_before_stops_merges_without_stops(job, tmp_path, run_cli):
    """A part written before trajectories carried ``stop`` (kept by --reuse) merges with new
    ones: its points get no stops, the other part's stops are kept."""
    d, common = job
    old = load_npz(d / "parts" / "0.npz", "sculpt.trajectory")
    parts = tmp_path / "parts"
    parts.mkdir()
    save_npz(parts / "0.npz", old.meta, {k: v for k, v in old.arrays.items() if k != "stop"})
    (parts / "0-report.json").write_bytes((d / "parts" / "0-report.json").read_bytes())
    out = tmp_path / "trajectory.npz"
    rc, _, err = _merge(run_cli, common, [parts / "0.npz", d / "parts" / "1.npz"], out)
    assert rc == 0, err
    merged = load_npz(out, "sculpt.trajectory")
    new = load_npz(d / "parts" / "1.npz", "sculpt.trajectory")
    n0 = len(old["q"])
    assert not merged["stop"][:n0].any()
    assert np.array_equal(merged["stop"][n0:], new["stop"][1:])
