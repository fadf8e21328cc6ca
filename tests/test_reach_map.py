"""The reach map (sculpt reach) on analytic cases with independent oracles, its artefacts and bad input."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import trimesh

from sculpt.core.artefacts import load_json, load_npz
from sculpt.geometry.surface import face_normals
from sculpt.reach.reasons import REASONS, area_summary, reason_of_stage, stage_of_clearances
from tests.conftest import write_json

EXAMPLE_CELL = Path(__file__).resolve().parents[1] / "examples" / "bunny" / "cell.json"
#: tilt the test cell allows (deg): the oracle of the sphere's underside depends on it
TILT_DEG = 20.0
#: the search options of the tests: coarse, so that they stay fast
FAST = ("--spacing-mm", "8", "--rolls", "4", "--turntable-step-deg", "90", "-q")
#: workpiece frame: the tool's handle ends this far from the blade (depth + handle length of rect-10)
TOOL_REACH_M = 0.150
#: the turntable top is z = 0 of the workpiece frame


def _cell(d: Path) -> Path:
    """The examples' UR5 + turntable cell with one seed tilt of TILT_DEG."""
    doc = json.loads(EXAMPLE_CELL.read_text())
    doc["optimise"] = {"seed_tilt_deg": [TILT_DEG]}
    return write_json(d / "cell.json", doc)


def _decompose(d: Path, mesh: trimesh.Trimesh, **design) -> Path:
    from stages.cli import main

    mesh.export(d / "target.obj")
    write_json(d / "design.json", {"schema": "sculpt.design", "version": 1, "mesh": "target.obj", "units": "m",
                                   **design})
    assert main(["decompose", "-q", "--design", str(d / "design.json"), "-o", str(d / "patches.npz")]) == 0
    return d / "patches.npz"


def _lollipop(R=0.030, centre_z=0.045, stem_r=0.006, segments=32, rings=24) -> trimesh.Trimesh:
    """A sphere of radius R centred centre_z above the turntable on a stem of radius stem_r from
    z = 0 (open at the bottom, where it stands on the table), as a surface of revolution."""
    join = np.arcsin(stem_r / R)                       # polar angle from the bottom pole where the stem joins
    z_join = centre_z - R * np.cos(join)
    stem = [(stem_r, z) for z in np.linspace(0.0, z_join, 4)[:-1]]
    polar = np.linspace(join, np.pi, rings)           # from the join up to the top pole
    sphere = [(R * np.sin(t), centre_z - R * np.cos(t)) for t in polar]
    prof = np.array(stem + sphere)
    prof[-1, 0] = 0.0
    a = 2 * np.pi * np.arange(segments) / segments
    V = [np.column_stack([r * np.cos(a), r * np.sin(a), np.full(segments, z)]) for r, z in prof[:-1]]
    V = np.vstack(V + [[[0.0, 0.0, prof[-1, 1]]]])
    F = []
    for k in range(len(prof) - 2):
        for j in range(segments):
            a0, a1 = k * segments + j, k * segments + (j + 1) % segments
            F += [[a0, a1, a1 + segments], [a0, a1 + segments, a0 + segments]]
    top, last = len(V) - 1, (len(prof) - 2) * segments
    F += [[last + j, last + (j + 1) % segments, top] for j in range(segments)]
    return trimesh.Trimesh(V, np.array(F), process=False)


def _open_cube(size=0.04) -> trimesh.Trimesh:
    """A cube of side ``size`` standing on the turntable, its bottom face open (the clay block)."""
    m = trimesh.creation.box(extents=[size] * 3)
    m = trimesh.Trimesh(m.vertices, m.faces[m.face_normals[:, 2] > -0.5], process=False).subdivide().subdivide()
    return trimesh.Trimesh(m.vertices + [0, 0, size / 2], m.faces)


@pytest.fixture(scope="module")
def lollipop(tmp_path_factory):
    from stages.cli import main

    d = tmp_path_factory.mktemp("lollipop")
    patches = _decompose(d, _lollipop(), placement="none")
    assert main(["reach", "--patches", str(patches), "--cell", str(_cell(d)), *FAST, "-o", str(d / "reach.npz")]) == 0
    return d


def _faces(d: Path):
    p = load_npz(d / "patches.npz", "sculpt.patches")
    V, F = p["vertices"], p["faces"]
    n, area = face_normals(V, F)
    return V[F].mean(axis=1), n, area


def test_sphere_on_stem_top_reachable_underside_blocked_by_the_table(lollipop):
    r = load_npz(lollipop / "reach.npz", "sculpt.reach")
    c, n, area = _faces(lollipop)
    top = n[:, 2] > 0.5
    assert area[top & r["reachable"]].sum() >= 0.95 * area[top].sum()
    # oracle: a normal within 30 deg of straight down, tilted by at most TILT_DEG, keeps the handle
    # at least 40 deg below the horizontal: from a point under 30 mm above the turntable its end is
    # 96 mm lower, through the turntable's top; the other blade's handle lies in the clay or below it
    under = (n[:, 2] < -np.cos(np.radians(30.0))) & (c[:, 2] < 0.030) & (np.hypot(c[:, 0], c[:, 1]) > 0.007)
    assert under.sum() > 10
    assert not r["reachable"][under].any()
    robot_obstacle = REASONS.index("robot_obstacle")
    assert area[under & (r["reason"] == robot_obstacle)].sum() >= 0.9 * area[under].sum()
    assert np.isnan(r["q"][r["reachable"]]).sum() == 0


def test_report_fractions_sum_to_one_and_match_the_map(lollipop):
    rep = load_json(lollipop / "reach-report.json", "sculpt.reach-report")
    r = load_npz(lollipop / "reach.npz", "sculpt.reach")
    _, _, area = _faces(lollipop)
    for fig in [rep["overall"]] + rep["patches"]:
        assert sum(fig["fraction_by_reason"].values()) == pytest.approx(1.0, abs=1e-12)
        assert sum(fig["area_m2_by_reason"].values()) == pytest.approx(fig["area_m2"], rel=1e-12)
    assert rep["overall"]["reachable_fraction"] == pytest.approx(area[r["reachable"]].sum() / area.sum())
    assert (lollipop / "reach.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_round_trip_through_the_artefact_loader(lollipop, tmp_path):
    from sculpt.core.artefacts import save_npz

    r = load_npz(lollipop / "reach.npz", "sculpt.reach")
    save_npz(tmp_path / "again.npz", r.meta, r.arrays)
    assert (tmp_path / "again.npz").read_bytes() == (lollipop / "reach.npz").read_bytes()
    again = load_npz(tmp_path / "again.npz", "sculpt.reach")
    nq = len(again.meta["joint_names"])
    assert again["q"].shape == (len(again["reason"]), nq) and nq == 7
    assert set(np.unique(again["reason"])) <= set(range(len(REASONS)))
    assert np.array_equal(again["reachable"], again["reason"] == 0)
    # the turntable angle of each face is its configuration's last joint
    ok = again["reachable"]
    assert np.allclose(again["turntable"][ok], again["q"][ok, -1])


def test_the_turntable_top_is_kept_clear_of_the_loop(tmp_path, run_cli):
    """The cube standing right on the table: its sides' bottom band, where the loop would come
    within optimise's tool_obstacle_margin_m (5 mm) of the table, is unreachable for that reason
    (robot-obstacle), the rest reachable."""
    patches = _decompose(tmp_path, _open_cube())
    rc, _, err = run_cli("reach", "--patches", patches, "--cell", _cell(tmp_path), *FAST, "-o", tmp_path / "reach.npz")
    assert rc == 0, err
    r = load_npz(tmp_path / "reach.npz", "sculpt.reach")
    p = load_npz(patches, "sculpt.patches")
    V, F = p["vertices"], p["faces"]
    low = V[F][:, :, 2].min(axis=1) < 0.004                       # faces reaching into the band
    high = V[F][:, :, 2].min(axis=1) > 0.012
    assert (r["reason"][low] == REASONS.index("robot_obstacle")).mean() > 0.5
    assert r["reachable"][high].mean() > 0.95


def test_cube_every_face_reachable_with_the_turntable(tmp_path, run_cli):
    # on a 15 mm base: the loop keeps optimise's 5 mm from the table at the sides' bottom edge
    patches = _decompose(tmp_path, _open_cube(), base_height_mm=15.0)
    rc, _, err = run_cli("reach", "--patches", patches, "--cell", _cell(tmp_path), *FAST, "-o", tmp_path / "reach.npz")
    assert rc == 0, err
    r = load_npz(tmp_path / "reach.npz", "sculpt.reach")
    assert r["reachable"].all()
    # the turntable is used: the four sides are reached at more than one angle
    assert len(np.unique(np.round(r["turntable"], 6))) > 1


def test_a_point_beyond_the_arm_is_out_of_reach(tmp_path, run_cli):
    m = trimesh.creation.box(extents=[0.02] * 3)
    m = trimesh.Trimesh(m.vertices + [2.0, 0.0, 0.03], m.faces)
    patches = _decompose(tmp_path, m, placement="none")
    rc, _, err = run_cli("reach", "--patches", patches, "--cell", _cell(tmp_path), *FAST, "-o", tmp_path / "reach.npz")
    assert rc == 0, err
    r = load_npz(tmp_path / "reach.npz", "sculpt.reach")
    assert (r["reason"] == REASONS.index("out_of_reach")).all()
    assert np.isnan(r["q"]).all()


def test_reasons_follow_the_priority_order():
    # stage s -> reason s + 1; all five checks -> reachable
    assert list(reason_of_stage(np.array([0, 1, 2, 3, 4, 5]))) == [1, 2, 3, 4, 5, 0]
    c = {"workpiece": np.array([-1.0, 1.0, 1.0, 1.0, -1.0]), "obstacles": np.array([1.0, -1.0, 1.0, 1.0, -1.0]),
         "self": np.array([1.0, 1.0, -1.0, 1.0, -1.0])}
    assert list(stage_of_clearances(c, 0.0)) == [2, 3, 4, 5, 2]
    s = area_summary(np.array([1.0, 2.0, 3.0]), np.array([0, 3, 3], np.int8))
    assert s["reachable_fraction"] == pytest.approx(1 / 6)
    assert s["fraction_by_reason"]["tool_workpiece"] == pytest.approx(5 / 6)


def test_bad_input_exit_2_one_line(lollipop, tmp_path, run_cli):
    cell = lollipop / "cell.json"
    rc, _, err = run_cli("reach", "--patches", tmp_path / "missing.npz", "--cell", cell, "-o", tmp_path / "r.npz")
    assert rc == 2 and len(err.strip().splitlines()) == 1 and "not found" in err
    rc, _, err = run_cli("reach", "--patches", lollipop / "reach.npz", "--cell", cell, "-o", tmp_path / "r.npz")
    assert rc == 2 and len(err.strip().splitlines()) == 1 and "sculpt.patches" in err
    rc, _, err = run_cli("reach", "--patches", lollipop / "patches.npz", "--cell", cell, "--spacing-mm", "0",
                         "-o", tmp_path / "r.npz")
    assert rc == 2 and len(err.strip().splitlines()) == 1 and "--spacing-mm" in err
    assert not (tmp_path / "r.npz").exists()
