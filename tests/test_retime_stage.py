"""`sculpt retime` end to end on the real UR5 + turntable cell: a straight cut made by IK.

Oracles independent of retime's own Jacobian use: forward kinematics of the
sampled q (finite differences of the TCP position) for the tool speed, and
the closed-form duration of a constant-speed straight cut.
"""

from __future__ import annotations

import hashlib
import json

import numpy as np
import pytest

from sculpt.core import artefacts
from sculpt.core.artefacts import load_json, load_npz, make_meta, save_npz, sha256_file
from sculpt.core.config import load_cell
from sculpt.robot.tool import tools_from_cell
from tests.conftest import write_json

CUT_LENGTH = 0.05

#: Provisional trajectory.npz contract (PREAMBLE), used only while the optimise
#: engineer's schemas/trajectory.v1.schema.json has not landed.
PROVISIONAL_TRAJECTORY_SCHEMA = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "$id": "urn:sculpt:trajectory.v1",
    "allOf": [{"$ref": "urn:sculpt:meta.v1"}],
    "required": ["joint_names", "tools", "patch_names", "mesh_sha256", "cell_sha256"],
    "properties": {"schema": {"const": "sculpt.trajectory"}, "version": {"const": 1},
                   "joint_names": {"type": "array"}, "tools": {"type": "array"},
                   "patch_names": {"type": "array"}, "cell_sha256": {"type": "string"}},
    "x-arrays": {
        "q": {"dtype": "float64", "shape": ["T", "D"], "finite": True},
        "segment": {"dtype": "int8", "shape": ["T"]},
        "cut_id": {"dtype": "int64", "shape": ["T"]},
        "patch_id": {"dtype": "int64", "shape": ["T"]},
        "tool_index": {"dtype": "int64", "shape": ["T"]},
        "tool_position": {"dtype": "float64", "shape": ["T", 3]},
        "tool_rotation": {"dtype": "float64", "shape": ["T", 3, 3]},
    },
}


@pytest.fixture
def trajectory_schema(tmp_path_factory, monkeypatch):
    """The real trajectory schema when it exists, else the provisional one in a copied schema dir."""
    if artefacts.schema_path("sculpt.trajectory", 1).exists():
        yield
        return
    d = tmp_path_factory.mktemp("schemas")
    for p in artefacts.SCHEMA_DIR.glob("*.json"):
        (d / p.name).write_text(p.read_text())
    (d / "trajectory.v1.schema.json").write_text(json.dumps(PROVISIONAL_TRAJECTORY_SCHEMA))
    monkeypatch.setattr(artefacts, "SCHEMA_DIR", d)
    artefacts._load_schema_cached.cache_clear()
    artefacts._registry.cache_clear()
    yield
    artefacts._load_schema_cached.cache_clear()
    artefacts._registry.cache_clear()


def write_cell(path, **limits):
    doc = {"schema": "sculpt.cell", "version": 1, "tools": [{"name": "rect-10"}], "turntable": {},
           "limits": {"cut_speed_max_mm_s": 80.0, **limits}}
    return write_json(path, doc)


def make_job(cell_path):
    """rest -> free approach -> straight 5 cm cut along the facing direction -> free back to rest."""
    from sculpt.robot import Cell

    cfg = load_cell(cell_path)
    cell = Cell.from_config(cfg, tools_from_cell(cfg))
    tool = cell.tools["rect-10"]
    rest = cell.rest_q
    P0 = cell.tool_poses(rest[None], tool)[0]
    P0[:3, 3] += np.array([0.25, 0.0, -0.05])  # nearer the table, still reachable
    n = 26
    P = np.repeat(P0[None], n, 0)
    P[:, :3, 3] += np.linspace(0.0, CUT_LENGTH, n)[:, None] * P0[:3, 0]
    ik = cell.ik(tool, P, q_seed=rest)
    assert np.all(ik.ok)
    s = np.linspace(0, 1, 12)[:, None]
    approach = rest + s * (ik.q[0] - rest)
    leave = ik.q[-1] + s * (rest - ik.q[-1])
    q = np.concatenate([approach[:-1], ik.q, leave[1:]])
    seg = np.r_[np.zeros(11), np.full(n, 2), np.zeros(11)].astype(np.int8)
    cut = np.where(seg == 2, 0, -1).astype(np.int64)
    poses = cell.tool_poses(q, tool)
    return cell, q, seg, cut, poses


def write_trajectory(path, cell_path, q, seg, cut, poses, tools=None, **extra):
    cfg = load_cell(cell_path)
    tools = tools or [dict(t.describe(), fingerprint=t.fingerprint()) for t in tools_from_cell(cfg).values()]
    from sculpt.robot import Cell

    names = list(Cell.from_config(cfg, tools_from_cell(cfg)).joint_names)
    meta = make_meta("sculpt.trajectory", 1, {"cell": str(cell_path)}, {}, joint_names=names, tools=tools,
                     patch_names=["face"], mesh_sha256="0" * 64, cell_sha256=sha256_file(cell_path), **extra)
    save_npz(path, meta, {"q": q, "segment": seg, "cut_id": cut, "patch_id": np.where(cut >= 0, 0, -1),
                          "tool_index": np.zeros(len(q), np.int64), "tool_position": poses[:, :3, 3],
                          "tool_rotation": poses[:, :3, :3]})
    return path


@pytest.fixture
def job(tmp_path, trajectory_schema):
    cell_path = write_cell(tmp_path / "cell.json")
    cell, q, seg, cut, poses = make_job(cell_path)
    traj = write_trajectory(tmp_path / "trajectory.npz", cell_path, q, seg, cut, poses)
    return cell, cell_path, traj, q


def test_retime_cli_writes_timed_and_report_within_limits(job, tmp_path, run_cli):
    cell, cell_path, traj, q = job
    out = tmp_path / "out" / "timed.npz"
    rc, _, err = run_cli("retime", "--trajectory", traj, "--cell", cell_path, "-o", out, "-q")
    assert rc == 0, err
    timed = load_npz(out, "sculpt.timed")
    rep = load_json(out.parent / "retime-report.json", "sculpt.retime-report")
    t, qs, seg = timed["t"], timed["q"], timed["segment"]
    dt = timed.meta["control_period_s"]
    assert dt == 0.008 and timed.meta["joint_names"] == list(cell.joint_names)
    np.testing.assert_allclose(np.diff(t), dt)
    np.testing.assert_array_equal(qs[0], q[0])
    np.testing.assert_array_equal(qs[-1], q[-1])
    assert np.all(np.abs(timed["qd"]) <= cell.velocity_limit * (1 + 1e-9))
    assert np.all(np.abs(timed["qdd"]) <= cell.acceleration_limit * (1 + 1e-9))
    # tool speed from forward kinematics alone (finite differences), against the caps
    P = cell.tool_poses(qs, cell.tools["rect-10"])[:, :3, 3]
    np.testing.assert_allclose(P, timed["tool_position"], atol=1e-12)
    v_fd = np.linalg.norm(np.diff(P, axis=0), axis=1) / dt
    both_cut = (seg[1:] == 2) & (seg[:-1] == 2)
    assert v_fd[both_cut].max() <= 0.080 * (1 + 1e-3)
    assert v_fd[~both_cut].max() <= 0.250 * (1 + 1e-3)
    # the straight cut is a trapezoid in tool speed: L / v + v / a, with v the cap (less the
    # margin and the rounding to whole periods) and a the ramp's slope measured by FK
    v = 0.080 * (1 - 0.01)
    v_cut = v_fd[both_cut]
    ramp = np.flatnonzero(v_cut < 0.9 * v_cut.max())
    ramp = ramp[ramp < len(v_cut) // 2]
    a = np.median(np.diff(v_cut[ramp])) / dt
    assert 0.3 < a < 5.0
    assert rep["by_kind_s"]["cut"] == pytest.approx(CUT_LENGTH / v_cut.max() + v_cut.max() / a, rel=0.02)
    assert rep["cut"]["peak_speed_mm_s"] == pytest.approx(1000 * v, rel=1e-2)
    # below the window only on the ramps: 2 (v_min / a) of the cut time
    assert rep["cut"]["time_in_window_fraction"] == pytest.approx(1 - 2 * 0.030 / a / rep["by_kind_s"]["cut"], abs=0.03)
    assert {r["where"] for r in rep["cut"]["slow_runs"]} <= {"start", "end"}
    assert rep["violations"] == []
    assert rep["duration_s"] == pytest.approx(t[-1])
    assert rep["baseline"]["duration_s"] > rep["duration_s"]
    assert rep["ratio_to_baseline"] == pytest.approx(rep["duration_s"] / rep["baseline"]["duration_s"])
    assert rep["patches"][-1]["name"] == "face" and rep["patches"][-1]["cut_s"] == rep["by_kind_s"]["cut"]


def test_retime_cli_is_deterministic(job, tmp_path, run_cli):
    _, cell_path, traj, _ = job
    digests = []
    for name in ("a", "b"):
        out = tmp_path / name / "timed.npz"
        assert run_cli("retime", "--trajectory", traj, "--cell", cell_path, "-o", out, "-q")[0] == 0
        digests.append([hashlib.sha256(p.read_bytes()).hexdigest() for p in (out, out.parent / "retime-report.json")])
    assert digests[0] == digests[1]


def test_retime_cli_binding_joint_limit_is_reported(job, tmp_path, run_cli):
    cell, _, _, q = job
    slow_cell = write_cell(tmp_path / "slow.json", joint_speed_rad_s=0.02)
    traj = write_trajectory(tmp_path / "t2.npz", slow_cell, q, *make_job(slow_cell)[2:])
    out = tmp_path / "slow" / "timed.npz"
    rc, _, err = run_cli("retime", "--trajectory", traj, "--cell", slow_cell, "-o", out)
    assert rc == 0, err
    rep = json.loads((out.parent / "retime-report.json").read_text())
    # 0.02 rad/s keeps the tool below 30 mm/s over the whole cut: one stretch, the speed limit binds
    runs = rep["cut"]["slow_runs"]
    assert {r["where"] for r in runs} == {"whole"}
    speed_runs = [r for r in runs if r["binding"] and r["binding"]["limit"] == "joint_speed"]
    assert speed_runs and speed_runs[0]["binding"]["joint"] in cell.joint_names
    assert sum(r["n_samples"] for r in speed_runs) > 0.8 * rep["cut"]["slow_samples"]
    assert rep["cut"]["time_in_window_fraction"] == 0.0
    assert "slower than" in err and "joint speed limit" in err


@pytest.mark.parametrize("case", ["missing", "not-npz", "tool-changed", "joints"])
def test_retime_cli_bad_input_exit_2_writes_nothing(job, tmp_path, run_cli, case):
    _, cell_path, traj, _ = job
    args = {"traj": traj, "cell": cell_path}
    if case == "missing":
        args["traj"] = tmp_path / "nothere.npz"
        expect = "nothere.npz: file not found"
    elif case == "not-npz":
        args["traj"] = cell_path
        expect = "not a readable NPZ"
    elif case == "tool-changed":
        args["cell"] = write_json(tmp_path / "wide.json", {"schema": "sculpt.cell", "version": 1, "turntable": {},
                                                            "tools": [{"name": "rect-10", "width_mm": 12.0}]})
        expect = "tools[0].fingerprint: tool 'rect-10'"
    else:
        args["cell"] = write_json(tmp_path / "six.json", {"schema": "sculpt.cell", "version": 1,
                                                           "tools": [{"name": "rect-10"}]})
        expect = "joint_names: joints"
    out = tmp_path / "bad" / "timed.npz"
    rc, _, err = run_cli("retime", "--trajectory", args["traj"], "--cell", args["cell"], "-o", out)
    assert rc == 2
    assert err.startswith("sculpt retime: error: ") and expect in err and "Traceback" not in err
    assert not out.exists() and not (out.parent / "retime-report.json").exists()


def test_retime_cli_refuses_an_infeasible_trajectory(job, tmp_path, run_cli):
    if "feasible" not in artefacts.load_schema("sculpt.trajectory", 1)["properties"]:
        pytest.skip("trajectory schema has no 'feasible' flag")
    _, cell_path, _, q = job
    traj = write_trajectory(tmp_path / "bad.npz", cell_path, q, *make_job(cell_path)[2:], feasible=False)
    out = tmp_path / "inf" / "timed.npz"
    rc, _, err = run_cli("retime", "--trajectory", traj, "--cell", cell_path, "-o", out)
    assert rc == 3 and "bad.npz: feasible: " in err
    assert not out.exists() and not (out.parent / "retime-report.json").exists()
