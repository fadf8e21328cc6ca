"""The simulate stage end to end: real patches.npz (decompose), poses/timed artefacts, bad input."""

from __future__ import annotations

import hashlib
import json

import numpy as np
import pytest
import trimesh

from sculpt.core.artefacts import load_json, load_npz, make_meta, save_npz
from sculpt.core.config import load_cell
from sculpt.robot.tool import describe_tools, tools_from_cell
from tests.conftest import decomposed_box, write_json

CELL = {"schema": "sculpt.cell", "version": 1,
        "tools": [{"name": "rect-10"}, {"name": "round-10", "profile": "round"}],
        "simulate": {"voxel_mm": 0.5, "stock_mm": 4.0, "preview_px": 450}}


@pytest.fixture(scope="module")
def job(tmp_path_factory):
    """A 30 x 30 x 20 mm box on the workpiece origin (z from 0 to 20 mm), its patches.npz and cell."""
    d = decomposed_box(tmp_path_factory.mktemp("sim"), (30, 30, 20))
    write_json(d / "cell.json", CELL)
    return d


def _top_cuts(z_blade=0.0214, ys=(-0.008, 0.0, 0.008)):
    """Straight cuts along +x over the box top, the bottom blade 1.4 mm above the target (z = 20 mm)."""
    pos, off = [], [0]
    for y in ys:
        x = np.linspace(-0.03, 0.03, 31)
        pos.append(np.stack([x, np.full_like(x, y), np.full_like(x, z_blade)], axis=1))
        off.append(off[-1] + len(x))
    pos = np.concatenate(pos)
    return pos, np.repeat(np.eye(3)[None], len(pos), axis=0), np.array(off, dtype=np.int64)


def write_poses(path, d, position, rotation, offsets, tool=0, mesh_sha=None):
    patches = load_npz(d / "patches.npz", "sculpt.patches")
    tools = tools_from_cell(load_cell(d / "cell.json"))
    P = len(offsets) - 1
    n = len(position)
    meta = make_meta("sculpt.poses", 1, {"patches": d / "patches.npz"}, {}, patch_names=patches.meta["patch_names"],
                     mesh_sha256=mesh_sha or patches.meta["mesh_sha256"], tools=describe_tools(tools))
    save_npz(path, meta, {
        "position": position, "rotation": rotation, "path_offsets": offsets,
        "path_patch": np.zeros(P, np.int64), "path_tool": np.full(P, tool, np.int64),
        "path_blade": np.zeros(P, np.int64), "point_index": np.concatenate([np.arange(b - a) for a, b in zip(offsets[:-1], offsets[1:])]).astype(np.int64),
        "realign_angle": np.zeros(n), "realigned": np.zeros(n, bool), "curvature": np.zeros(n)})
    return path


def write_timed_cut(path, job, speed):
    """A timed artefact of one straight cut along +x over the box top (601 samples, 8 ms apart,
    the bottom blade 1.4 mm above it), its recorded tool speed along x ``speed`` (601,) m/s."""
    x = np.linspace(-0.03, 0.03, 601)
    K = len(x)
    tools = tools_from_cell(load_cell(job / "cell.json"))
    patches = load_npz(job / "patches.npz", "sculpt.patches")
    meta = make_meta("sculpt.timed", 1, {}, {}, joint_names=[f"j{i}" for i in range(6)],
                     tools=describe_tools(tools), patch_names=patches.meta["patch_names"], control_period_s=0.008,
                     mesh_sha256=patches.meta["mesh_sha256"], cell_sha256="0" * 64, limits={})
    save_npz(path, meta, {
        "t": 0.008 * np.arange(K), "q": np.zeros((K, 6)), "qd": np.zeros((K, 6)), "qdd": np.zeros((K, 6)),
        "segment": np.full(K, 2, np.int8), "cut_id": np.zeros(K, np.int64), "patch_id": np.zeros(K, np.int64),
        "tool_index": np.zeros(K, np.int64), "piece": np.zeros(K, np.int64),
        "tool_position": np.stack([x, np.zeros(K), np.full(K, 0.0214)], axis=1),
        "tool_rotation": np.repeat(np.eye(3)[None], K, axis=0),
        "tool_velocity": np.stack([speed, np.zeros(K), np.zeros(K)], axis=1)})
    return path


def _sha(p):
    return hashlib.sha256(p.read_bytes()).hexdigest()


def test_poses_to_carved_fidelity_preview(job, tmp_path, run_cli):
    poses = write_poses(tmp_path / "poses.npz", job, *_top_cuts())
    out = tmp_path / "a" / "carved.ply"
    rc, _, err = run_cli("simulate", "-q", "--patches", job / "patches.npz", "--cell", job / "cell.json",
                         "--poses", poses, "-o", out)
    assert rc == 0, err
    fid = load_json(out.parent / "fidelity.json", "sculpt.fidelity")
    mesh = trimesh.load(out, process=False)
    assert mesh.is_watertight and len(mesh.faces) == fid["carved"]["faces"]
    assert fid["carved"]["ply_sha256"] == _sha(out)
    o = fid["overall"]
    # three 11 mm wide grooves down to 0.9 mm above the top (z = 20.9 mm) across the 38 mm wide
    # stock top: the top is touched where cut, the sides never; 4 mm of stock left there
    top = fid["patches"][0]
    assert fid["source"] == {"kind": "poses", "poses": 93, "poses_used": 93, "substeps": fid["source"]["substeps"],
                             "substeps_cutting": fid["source"]["substeps_cutting"], "tool_poses_from": "artefact"}
    assert 0.0 < o["untouched_fraction"] < 1.0 and o["gouge_max_mm"] == 0.0
    # (the stock field is interpolated: at the box's sharp edges it is within a voxel)
    assert abs(o["leftover_p95_mm"] - 4.0) < 0.1 and abs(o["leftover_max_mm"] - 4.0) < 0.5 and top["name"] == "all"
    assert o["seam_events"] == 6                         # each cut enters and leaves the stock once
    assert fid["removed_volume_cm3"] > 0
    png = out.parent / "preview.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # same inputs, same bytes
    out2 = tmp_path / "b" / "carved.ply"
    rc, _, err = run_cli("simulate", "-q", "--patches", job / "patches.npz", "--cell", job / "cell.json",
                         "--poses", poses, "-o", out2)
    assert rc == 0, err
    for name in ("carved.ply", "fidelity.json", "preview.png"):
        assert _sha(out.parent / name) == _sha(out2.parent / name), name


def test_preview_does_not_depend_on_the_folders(job, tmp_path, run_cli):
    """The same input bytes in other folders, written to another folder: the same picture (its
    title names the mesh, not a path)."""
    import shutil

    runs = []
    for where in ("first", "elsewhere/other-name"):
        d = tmp_path / where
        d.mkdir(parents=True)
        for name in ("patches.npz", "cell.json"):
            shutil.copyfile(job / name, d / name)
        poses = write_poses(d / "poses.npz", job, *_top_cuts())
        out = d / "out" / "carved.ply"
        rc, _, err = run_cli("simulate", "-q", "--patches", d / "patches.npz", "--cell", d / "cell.json",
                             "--poses", poses, "-o", out)
        assert rc == 0, err
        runs.append(out.parent)
    for name in ("carved.ply", "preview.png"):
        assert _sha(runs[0] / name) == _sha(runs[1] / name), name


def test_cut_at_target_gives_fidelity_on_top_face(job, tmp_path, run_cli):
    """Cuts with the blade 0.5 mm above the top face (the wire's radius) carve it exactly."""
    ys = np.arange(-0.021, 0.0211, 0.007)
    poses = write_poses(tmp_path / "poses.npz", job, *_top_cuts(z_blade=0.0205, ys=ys))
    out = tmp_path / "carved.ply"
    rc, _, err = run_cli("simulate", "-q", "--patches", job / "patches.npz", "--cell", job / "cell.json",
                         "--poses", poses, "-o", out)
    assert rc == 0, err
    fid = json.loads((tmp_path / "fidelity.json").read_text())
    o = fid["overall"]
    # the top is 900 of the box's 4200 mm^2: within 1 mm there and on the top 1 mm of the four
    # sides (4 x 30 mm^2, under the cut floor); 4 mm of stock left on the rest of the sides
    assert abs(o["area_cm2"] - 42.0) < 0.01
    assert abs(o["within_fraction"] - 1020 / 4200) < 0.005, o
    assert abs(fid["patches"][0]["leftover_max_mm"] - 4.0) < 0.01
    assert o["gouge_max_mm"] < 0.26


def test_timed_samples_give_same_result_as_poses(job, tmp_path, run_cli):
    """A timed artefact sampling the same straight cut densely carves like the poses; a
    trajectory with the same tool poses exactly like them."""
    pos, rot, off = _top_cuts(ys=(0.0,))
    poses = write_poses(tmp_path / "poses.npz", job, pos, rot, off)
    write_timed_cut(tmp_path / "timed.npz", job, np.zeros(601))
    tools = tools_from_cell(load_cell(job / "cell.json"))
    patches = load_npz(job / "patches.npz", "sculpt.patches")
    n = len(pos)
    meta = make_meta("sculpt.trajectory", 1, {}, {}, joint_names=[f"j{i}" for i in range(6)],
                     tools=describe_tools(tools), patch_names=patches.meta["patch_names"],
                     mesh_sha256=patches.meta["mesh_sha256"], cell_sha256="0" * 64)
    save_npz(tmp_path / "trajectory.npz", meta, {
        "q": np.zeros((n, 6)), "segment": np.full(n, 2, np.int8), "cut_id": np.zeros(n, np.int64),
        "patch_id": np.zeros(n, np.int64), "tool_index": np.zeros(n, np.int64), "tool_position": pos,
        "tool_rotation": rot})
    res = {}
    for kind, f in (("poses", poses), ("timed", tmp_path / "timed.npz"), ("trajectory", tmp_path / "trajectory.npz")):
        out = tmp_path / kind / "carved.ply"
        rc, _, err = run_cli("simulate", "-q", "--patches", job / "patches.npz", "--cell", job / "cell.json",
                             f"--{kind}", f, "-o", out)
        assert rc == 0, err
        res[kind] = json.loads((out.parent / "fidelity.json").read_text())
    assert res["timed"]["source"]["poses_used"] < 601
    assert res["trajectory"]["overall"] == res["poses"]["overall"]
    for key in ("within_fraction", "leftover_mean_mm", "untouched_fraction"):
        assert abs(res["timed"]["overall"][key] - res["poses"]["overall"][key]) < 1e-3, key
    assert abs(res["timed"]["removed_volume_cm3"] - res["poses"]["removed_volume_cm3"]) < 1e-3


def test_bad_inputs_exit_2_and_write_nothing(job, tmp_path, run_cli):
    poses = write_poses(tmp_path / "poses.npz", job, *_top_cuts())
    out = tmp_path / "x" / "carved.ply"
    base = ["simulate", "--patches", job / "patches.npz", "-o", out]
    # missing file
    rc, _, err = run_cli(*base, "--cell", job / "cell.json", "--poses", tmp_path / "nope.npz")
    assert rc == 2 and "nope.npz" in err and "Traceback" not in err
    # poses made on another mesh
    other = write_poses(tmp_path / "other.npz", job, *_top_cuts(), mesh_sha="a" * 64)
    rc, _, err = run_cli(*base, "--cell", job / "cell.json", "--poses", other)
    assert rc == 2 and "mesh_sha256" in err
    # stock thicker than the loop is deep
    bad = dict(CELL, simulate={"stock_mm": 40.0})
    write_json(tmp_path / "thick.json", bad)
    rc, _, err = run_cli(*base, "--cell", tmp_path / "thick.json", "--poses", poses)
    assert rc == 2 and "simulate.stock_mm" in err
    # a cell whose tool differs from the one the poses were made with
    changed = dict(CELL, tools=[{"name": "rect-10", "width_mm": 12.0}, {"name": "round-10", "profile": "round"}])
    write_json(tmp_path / "changed.json", changed)
    rc, _, err = run_cli(*base, "--cell", tmp_path / "changed.json", "--poses", poses)
    assert rc == 2 and "fingerprint" in err
    # not a rotation
    pos, rot, off = _top_cuts()
    rot = rot.copy()
    rot[5] *= 2.0
    skew = write_poses(tmp_path / "skew.npz", job, pos, rot, off)
    rc, _, err = run_cli(*base, "--cell", job / "cell.json", "--poses", skew)
    assert rc == 2 and "rotation" in err
    # a voxel too small for memory
    write_json(tmp_path / "tiny.json", dict(CELL, simulate={"voxel_mm": 0.05}))
    rc, _, err = run_cli(*base, "--cell", tmp_path / "tiny.json", "--poses", poses)
    assert rc == 2 and "simulate.voxel_mm" in err and "M voxels" in err
    # an unknown simulate setting
    write_json(tmp_path / "typo.json", dict(CELL, simulate={"voxel": 1.0}))
    rc, _, err = run_cli(*base, "--cell", tmp_path / "typo.json", "--poses", poses)
    assert rc == 2 and "voxel" in err
    assert not out.parent.exists() or not any(out.parent.iterdir())


def test_stock_mesh_in_design_mesh_units(job, tmp_path, run_cli):
    """simulate.stock_mesh is read in the design mesh's coordinates (mm here) and mapped like it."""
    trimesh.creation.box(extents=[36, 36, 26]).export(tmp_path / "stock.off")
    write_json(tmp_path / "cell.json", dict(CELL, simulate={"voxel_mm": 1.0, "stock_mesh": "stock.off",
                                                            "preview_px": 400}))
    far = _top_cuts(z_blade=0.3, ys=(0.0,))
    poses = write_poses(tmp_path / "poses.npz", job, *far)
    out = tmp_path / "carved.ply"
    rc, _, err = run_cli("simulate", "-q", "--patches", job / "patches.npz", "--cell", tmp_path / "cell.json",
                         "--poses", poses, "-o", out)
    assert rc == 0, err
    fid = json.loads((tmp_path / "fidelity.json").read_text())
    assert "stock_mesh" in fid["inputs"]
    o = fid["overall"]
    assert abs(o["leftover_mean_mm"] - 3.0) < 0.01 and o["untouched_fraction"] == 1.0 and o["seam_events"] == 0
    assert abs(trimesh.load(out).volume - 36 * 36 * 26 * 1e-9) < 0.01 * 36 * 36 * 26 * 1e-9
    # a stock mesh that is not there
    write_json(tmp_path / "gone.json", dict(CELL, simulate={"stock_mesh": "gone.off"}))
    rc, _, err = run_cli("simulate", "-q", "--patches", job / "patches.npz", "--cell", tmp_path / "gone.json",
                         "--poses", poses, "-o", tmp_path / "g" / "carved.ply")
    assert rc == 2 and "gone.off" in err and not (tmp_path / "g").exists()


def test_trajectory_without_tool_poses_uses_forward_kinematics(job):
    """trajectory/timed artefacts without tool_position/tool_rotation get their TCP poses from
    the cell's forward kinematics, per tool."""
    from sculpt.core.artefacts import Artefact
    from sculpt.robot import Cell
    from stages.simulate import motion

    cell = load_cell(job / "cell.json")
    tools = tools_from_cell(cell)
    rc = Cell.from_config(cell, tools)
    rng = np.random.default_rng(3)
    q = rc.rest_q + rng.uniform(-0.2, 0.2, size=(12, rc.nq))
    ti = np.r_[np.zeros(6, np.int64), np.ones(6, np.int64)]
    art = Artefact(meta={"tools": describe_tools(tools)}, arrays={"q": q, "tool_index": ti})
    poses, breaks, pose_tool, tool_list, source = motion("trajectory", art, "traj.npz", cell, tools)
    assert source == "forward-kinematics" and breaks.sum() == 0
    np.testing.assert_array_equal(pose_tool, ti)
    assert [t.name for t in tool_list] == ["rect-10", "round-10"]
    np.testing.assert_allclose(poses[:6], rc.tool_poses(q[:6], "rect-10"), atol=1e-12)
    np.testing.assert_allclose(poses[6:], rc.tool_poses(q[6:], "round-10"), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(poses[:, :3, :3]), 1.0, atol=1e-9)


@pytest.fixture(scope="module")
def box_reach(job, tmp_path_factory):
    """The box's reach map from the real stage, with its reasons replaced by known ones: the top
    reachable, the bottom out of reach, the sides tool-workpiece (the areas are then known)."""
    from stages.cli import main
    from sculpt.core.artefacts import encode_npz

    d = tmp_path_factory.mktemp("reach")
    out = d / "reach.npz"
    assert main(["reach", "-q", "--patches", str(job / "patches.npz"), "--cell", str(job / "cell.json"),
                 "-o", str(out)]) == 0
    patches = load_npz(job / "patches.npz", "sculpt.patches")
    V, F = patches["vertices"], patches["faces"]
    n = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    nz = n[:, 2] / np.linalg.norm(n, axis=1)
    reason = np.where(nz > 0.9, 0, np.where(nz < -0.9, 1, 3)).astype(np.int8)
    with np.load(out, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files if k != "meta"}
        meta = json.loads(str(z["meta"][()]))
    arrays["reason"], arrays["reachable"] = reason, reason == 0
    out.write_bytes(encode_npz(meta, arrays))
    return out


def test_reach_map_splits_the_untouched_area(job, box_reach, tmp_path, run_cli):
    """Cuts over the top only: the bottom (900 of 4200 mm^2), out of reach, is untouched for that
    reason; the top, the only reachable face, is carved within 1 mm; nothing reachable is left."""
    ys = np.arange(-0.021, 0.0211, 0.007)
    poses = write_poses(tmp_path / "poses.npz", job, *_top_cuts(z_blade=0.0205, ys=ys))
    out = tmp_path / "carved.ply"
    rc, _, err = run_cli("simulate", "-q", "--patches", job / "patches.npz", "--cell", job / "cell.json",
                         "--poses", poses, "--reach", box_reach, "-o", out)
    assert rc == 0, err
    fid = json.loads((tmp_path / "fidelity.json").read_text())
    o, r = fid["overall"], fid["overall"]["reach"]
    assert abs(r["reachable_fraction"] - 900 / 4200) < 1e-9
    assert r["within_reachable_fraction"] > 0.995
    assert r["untouched_reachable_fraction"] < 0.005
    assert abs(r["untouched_by_reason"]["out_of_reach"] - 900 / 4200) < 1e-9
    assert r["untouched_by_reason"]["self_collision"] == 0.0
    assert abs(r["untouched_reachable_fraction"] + r["untouched_unreachable_fraction"] - o["untouched_fraction"]) < 1e-12
    assert abs(sum(r["untouched_by_reason"].values()) - r["untouched_unreachable_fraction"]) < 1e-12
    assert fid["inputs"]["reach"] == _sha(box_reach)
    assert fid["patches"][0]["reach"]["reachable_fraction"] == pytest.approx(900 / 4200)
    # the same run without the map: the same figures, no split
    rc, _, err = run_cli("simulate", "-q", "--patches", job / "patches.npz", "--cell", job / "cell.json",
                         "--poses", poses, "-o", tmp_path / "plain" / "carved.ply")
    assert rc == 0, err
    plain = json.loads((tmp_path / "plain" / "fidelity.json").read_text())["overall"]
    assert "reach" not in plain and {k: v for k, v in o.items() if k != "reach"} == plain
    assert (tmp_path / "plain" / "preview.png").read_bytes() != (tmp_path / "preview.png").read_bytes()


def test_reach_map_of_another_mesh_is_refused(job, box_reach, tmp_path, run_cli):
    from sculpt.core.artefacts import encode_npz

    with np.load(box_reach, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files if k != "meta"}
        meta = json.loads(str(z["meta"][()]))
    meta["mesh_sha256"] = "0" * 64
    other = tmp_path / "other.npz"
    other.write_bytes(encode_npz(meta, arrays))
    poses = write_poses(tmp_path / "poses.npz", job, *_top_cuts())
    rc, _, err = run_cli("simulate", "-q", "--patches", job / "patches.npz", "--cell", job / "cell.json",
                         "--poses", poses, "--reach", other, "-o", tmp_path / "carved.ply")
    assert rc == 2 and "other.npz" in err and "mesh_sha256" in err
    assert not (tmp_path / "carved.ply").exists() and not (tmp_path / "fidelity.json").exists()


def test_cut_speed_colours(job, tmp_path, run_cli):
    """--cut-speed-colours: the preview's third panel by cut speed, from a timed trajectory only;
    the carving and its figures are those of the deviation preview."""
    # 0.0125 m/s on the first half (below the window), 0.05 m/s on the second (inside)
    x = np.linspace(-0.03, 0.03, 601)
    write_timed_cut(tmp_path / "timed.npz", job, np.where(x < 0.0, 0.0125, 0.05))
    res = {}
    for name, extra in (("deviation", ()), ("speed", ("--cut-speed-colours",))):
        out = tmp_path / name / "carved.ply"
        rc, _, err = run_cli("simulate", "-q", "--patches", job / "patches.npz", "--cell", job / "cell.json",
                             "--timed", tmp_path / "timed.npz", "-o", out, *extra)
        assert rc == 0, err
        res[name] = (json.loads((out.parent / "fidelity.json").read_text()), (out.parent / "preview.png").read_bytes())
    assert res["speed"][0]["overall"] == res["deviation"][0]["overall"]
    assert res["speed"][1] != res["deviation"][1]
    poses = write_poses(tmp_path / "poses.npz", job, *_top_cuts())
    out = tmp_path / "bad" / "carved.ply"
    rc, _, err = run_cli("simulate", "--patches", job / "patches.npz", "--cell", job / "cell.json",
                         "--poses", poses, "-o", out, "--cut-speed-colours")
    assert rc == 2 and "--cut-speed-colours needs --timed" in err and len(err.strip().splitlines()) == 1
    assert not out.exists()
