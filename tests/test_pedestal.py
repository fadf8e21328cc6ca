"""The pedestal (design.json ``pedestal``): a sphere standing on a stem, with analytic oracles for
the join, the stem's clay in the workpiece and the stock, the robot's clearance of it, the reach
map's and fidelity's account of the join, and the design's round trip."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import trimesh

from sculpt.core.artefacts import load_json, load_npz, save_npz
from sculpt.core.config import load_design
from sculpt.geometry.clay import Clay
from sculpt.geometry.pedestal import Pedestal, StemAndTarget, lowest_hits
from sculpt.geometry.surface import SurfaceDistance, face_normals
from sculpt.reach.reasons import REASONS
from tests.conftest import write_json

EXAMPLE_CELL = Path(__file__).resolve().parents[1] / "examples" / "bunny" / "cell.json"
R_MM, STEM_D_MM, HEIGHT_MM, BAND_MM = 30.0, 20.0, 25.0, 2.0
FAST = ("--spacing-mm", "8", "--rolls", "4", "--turntable-step-deg", "90", "-q")


def _sphere_design(d: Path, **pedestal) -> Path:
    trimesh.creation.icosphere(subdivisions=4, radius=R_MM).export(d / "sphere.ply")
    ped = {"diameter_mm": STEM_D_MM, "height_mm": HEIGHT_MM, "join_band_mm": BAND_MM, **pedestal}
    return write_json(d / "design.json", {"schema": "sculpt.design", "version": 1, "mesh": "sphere.ply",
                                          "units": "mm", "pedestal": ped})


@pytest.fixture(scope="module")
def sphere(tmp_path_factory):
    from stages.cli import main

    d = tmp_path_factory.mktemp("pedestal")
    _sphere_design(d)
    assert main(["decompose", "-q", "--design", str(d / "design.json"), "-o", str(d / "patches.npz")]) == 0
    return d


def _stem(shape="cylinder", half=0.01, top=0.03, band=0.0) -> Pedestal:
    return Pedestal(shape, np.array([0.002, -0.001]), half, top - 0.002, top, band)


def test_the_model_stands_with_its_lowest_point_on_the_stem(sphere):
    p = load_npz(sphere / "patches.npz", "sculpt.patches")
    V = p["vertices"]
    stem = Pedestal.from_meta(p.meta)
    # oracle: the sphere's bottom pole at (0, 0, height), its centre R above
    assert V[:, 2].min() == pytest.approx(HEIGHT_MM * 1e-3, abs=1e-9)
    assert np.allclose(0.5 * (V.min(axis=0) + V.max(axis=0)), [0, 0, (HEIGHT_MM + R_MM) * 1e-3], atol=1e-6)
    assert stem.join_z == pytest.approx(HEIGHT_MM * 1e-3)
    r, R = 0.5 * STEM_D_MM, R_MM
    # the stem reaches the sphere's underside at the footprint's rim: R - sqrt(R^2 - r^2) above the pole
    assert stem.top * 1e3 == pytest.approx(HEIGHT_MM + R - np.sqrt(R * R - r * r), abs=0.05)


def test_the_join_is_the_underside_within_the_footprint_and_band(sphere):
    p = load_npz(sphere / "patches.npz", "sculpt.patches")
    V, F, label = p["vertices"], p["faces"], p["face_label"]
    c = V[F].mean(axis=1)
    centre_z = (HEIGHT_MM + R_MM) * 1e-3
    oracle = (c[:, 2] < centre_z) & (np.hypot(c[:, 0], c[:, 1]) <= (0.5 * STEM_D_MM + BAND_MM) * 1e-3)
    assert oracle.sum() > 50
    assert np.array_equal(label < 0, oracle)
    assert p.meta["pedestal"]["join_faces"] == int(oracle.sum())
    _, area = face_normals(V, F)
    assert p.meta["pedestal"]["join_area_m2"] == pytest.approx(area[oracle].sum())
    # no patch lays paths there, and the sphere without its cap is one disk
    faces = np.concatenate(p.ragged("patch_faces"))
    assert not np.isin(np.flatnonzero(oracle), faces).any()
    assert p["patch_is_disk"].all()


def test_a_box_stem_joins_the_faces_over_its_square():
    V, F = trimesh.creation.icosphere(subdivisions=4, radius=0.03).vertices, trimesh.creation.icosphere(4).faces
    V = np.asarray(V) + [0.002, -0.001, 0.058]
    stem = Pedestal("box", np.array([0.002, -0.001]), 0.008, 0.028, 0.032, 0.0)
    c = V[F].mean(axis=1)
    oracle = (np.abs(c[:, :2] - stem.centre).max(axis=1) <= 0.008) & (c[:, 2] < 0.058)
    assert np.array_equal(stem.join_faces(V, F), oracle)


@pytest.mark.parametrize("shape", ["cylinder", "box"])
def test_stem_distance_analytic_and_its_gradient_by_finite_differences(shape):
    stem = _stem(shape)
    cx, cy = stem.centre
    # oracles: inside on the axis, the nearest of the top, the bottom and the side
    d, _ = stem.signed(np.array([[cx, cy, 0.004], [cx, cy, 0.025], [cx + 0.007, cy, 0.015]]))
    assert np.allclose(d, [-0.004, -0.005, -0.003])
    # outside: beside the side, above the top, off the rim's edge (a cylinder) or a box's corner
    P = np.array([[cx + 0.015, cy, 0.01], [cx, cy, 0.034], [cx + 0.013, cy, 0.034]])
    assert np.allclose(stem.signed(P)[0], [0.005, 0.004, 0.005])
    if shape == "box":
        assert stem.signed(np.array([[cx + 0.013, cy + 0.014, 0.01]]))[0][0] == pytest.approx(0.005)
    rng = np.random.default_rng(3)
    Q = np.column_stack([rng.uniform(-0.02, 0.02, (400, 2)) + stem.centre, rng.uniform(-0.01, 0.04, 400)])
    dQ, g = stem.signed(Q)
    h = 1e-7
    for k in range(3):
        e = np.zeros(3)
        e[k] = h
        fd = (stem.signed(Q + e)[0] - stem.signed(Q - e)[0]) / (2 * h)
        smooth = np.abs(fd - g[:, k]) < 1e-5
        assert smooth.mean() > 0.97          # the rest sit on a ridge of the distance (equidistant faces)
    assert np.allclose(np.linalg.norm(g, axis=1), 1.0)


def test_the_stems_clay_is_in_the_workpiece_and_the_target(sphere):
    p = load_npz(sphere / "patches.npz", "sculpt.patches")
    V, F = p["vertices"], p["faces"]
    inside = np.array([[0.0, 0.006, 0.010], [0.006, 0.0, 0.002]])       # in the stem, under the sphere
    beside = np.array([[0.018, 0.0, 0.010]])                             # 8 mm beside the stem
    bare = Clay(V, F, 0.005)
    clay = Clay(V, F, 0.005, Pedestal.from_meta(p.meta))
    dT0, dW0, *_ = bare.query(inside, 0.05)
    dT, dW, gT, gW, exact = clay.query(np.vstack([inside, beside]), 0.05)
    assert (dT0 > 0).all() and (dW0 > 0).all()
    assert np.allclose(dT[:2], [-0.004, -0.002]) and np.allclose(dW[:2], dT[:2])
    assert dT[2] == pytest.approx(0.008) and exact.all()
    assert np.allclose(gT[2], [1, 0, 0])


def test_the_robot_clearance_sees_the_stem():
    """A stem placed round one of the robot's spheres makes its workpiece clearance negative."""
    from sculpt.core.config import load_cell
    from sculpt.robot import Cell
    from sculpt.robot.clearance import sphere_clearance_arrays
    from sculpt.robot.tool import tools_from_cell

    cfg = load_cell(EXAMPLE_CELL)
    tools = tools_from_cell(cfg)
    cell = Cell.from_config(cfg, tools)
    tool = next(iter(tools.values()))
    q = np.asarray(cell.rest_q, dtype=np.float64)[None]
    kin = cell.forward(q, jacobians=False)
    C, radii, _ = cell.sphere_centres(None, tool, kin=kin)
    Wi = np.linalg.inv(cell.world_to_workpiece(None, kin=kin)[0])
    Cw = C[0] @ Wi[:3, :3].T + Wi[:3, 3]
    k = int(np.argmax(Cw[:, 2]))                                         # the highest sphere
    V = np.asarray(trimesh.creation.icosphere(2, radius=0.01).vertices) + [0.0, 0.0, 0.01]
    F = np.asarray(trimesh.creation.icosphere(2).faces)
    far = Clay(V, F, 0.0)
    stem = Pedestal("cylinder", Cw[k, :2].copy(), 0.02, 0.01, float(Cw[k, 2]) + 0.05, 0.0)
    with_stem = Clay(V, F, 0.0, stem)
    clear = sphere_clearance_arrays(cell, tool, far, q)["workpiece"][0]
    hit = sphere_clearance_arrays(cell, tool, with_stem, q)["workpiece"][0]
    assert clear > 0
    # oracle: the sphere's centre is on the stem's axis, 20 mm from its side
    assert hit <= -(0.02 + radii[k]) + 1e-9


def test_the_stock_holds_the_stems_clay():
    from sculpt.geometry.stock import build_stock
    from sculpt.simulate.fidelity import carved_at

    mesh = trimesh.creation.icosphere(subdivisions=3, radius=0.02)
    V = np.asarray(mesh.vertices) + [0, 0, 0.045]
    stem = Pedestal("cylinder", np.zeros(2), 0.006, 0.025, 0.026, 0.0)
    grid = build_stock(StemAndTarget(SurfaceDistance(V, mesh.faces), stem, 0.004), 0.0005, 0.004, 0.002)
    # oracle: the stock is the stem (no stock on it) joined with the sphere grown by 4 mm
    P = np.array([[0, 0, 0.010], [0.0055, 0, 0.005], [0.0065, 0, 0.005], [0.0, 0.0, 0.070], [0.0, 0.0, 0.0675]])
    c = carved_at(grid, P)
    assert c[0] < -0.002 and c[1] < 0 and c[2] > 0
    assert c[3] > 0 and c[4] < 0
    assert np.allclose(c[1:3], [-0.0005, 0.0005], atol=2e-4)


def test_lowest_hits_of_a_sphere_analytic():
    m = trimesh.creation.icosphere(subdivisions=5, radius=1.0)
    z = lowest_hits(np.asarray(m.vertices), np.asarray(m.faces), np.array([[0, 0], [0.5, 0], [0.3, 0.4], [1.5, 0]]))
    assert np.allclose(z[:3], [-1, -np.sqrt(0.75), -np.sqrt(0.75)], atol=2e-3)
    assert np.isnan(z[3])


def test_the_design_round_trips_and_patches_record_the_stem(sphere, tmp_path):
    design = load_design(sphere / "design.json")
    assert design["pedestal"] == {"shape": "cylinder", "diameter_mm": STEM_D_MM, "height_mm": HEIGHT_MM,
                                  "join_point": None, "join_band_mm": BAND_MM}
    p = load_npz(sphere / "patches.npz", "sculpt.patches")
    assert p.meta["params"]["pedestal"] == design["pedestal"]
    save_npz(tmp_path / "again.npz", p.meta, p.arrays)
    assert (tmp_path / "again.npz").read_bytes() == (sphere / "patches.npz").read_bytes()
    stem = Pedestal.from_meta(load_npz(tmp_path / "again.npz", "sculpt.patches").meta)
    first = Pedestal.from_meta(p.meta)
    assert np.array_equal(stem.centre, first.centre)
    assert (stem.shape, stem.half_width, stem.join_z, stem.top, stem.band) == \
        (first.shape, first.half_width, first.join_z, first.top, first.band)


def test_a_footprint_beside_the_underside_is_refused():
    """A post 8 mm wide under a plate 40 mm up (a T): a 20 mm stem's verticals beside the post meet
    the plate, not the post's underside, and it is refused; a 6 mm stem joins the post's bottom."""
    from sculpt.core.artefacts import fill_defaults, load_schema
    from sculpt.core.errors import UserError
    from sculpt.geometry.pedestal import place_model

    post, plate = trimesh.creation.box(extents=[8, 8, 40]), trimesh.creation.box(extents=[40, 40, 5])
    V = np.vstack([post.vertices + [0, 0, 20], plate.vertices + [0, 0, 42.5]])
    F = np.vstack([post.faces, plate.faces + len(post.vertices)])
    root = load_schema("sculpt.design", 1)

    def design(d):
        return fill_defaults({"schema": "sculpt.design", "version": 1, "mesh": "t.ply",
                              "pedestal": {"diameter_mm": d, "height_mm": 10}}, root)

    with pytest.raises(UserError) as e:
        place_model(V, F, design(20.0))
    assert e.value.field == "pedestal.diameter_mm"
    T, stem = place_model(V, F, design(6.0))
    assert stem.top == pytest.approx(0.010) and stem.join_z == pytest.approx(0.010)
    assert np.allclose(T[:3, 3], [0, 0, 0.010])


def test_a_join_point_moves_the_stem(tmp_path):
    from stages.cli import main

    # the join under a point 12 mm off the pole: the stem's axis there, the model shifted over it
    _sphere_design(tmp_path, join_point=[12.0, 0.0, -20.0], diameter_mm=8.0)
    assert main(["decompose", "-q", "--design", str(tmp_path / "design.json"), "-o", str(tmp_path / "p.npz")]) == 0
    p = load_npz(tmp_path / "p.npz", "sculpt.patches")
    V = p["vertices"]
    centre = 0.5 * (V.min(axis=0) + V.max(axis=0))
    assert centre[0] == pytest.approx(-0.012, abs=1e-4) and centre[1] == pytest.approx(0.0, abs=1e-4)
    # oracle: the sphere's underside 12 mm off its axis is sqrt(R^2 - 12^2) below its centre
    assert centre[2] == pytest.approx((HEIGHT_MM + np.sqrt(R_MM ** 2 - 144.0)) * 1e-3, abs=5e-5)


@pytest.fixture(scope="module")
def sphere_reach(sphere):
    from stages.cli import main

    doc = json.loads(EXAMPLE_CELL.read_text())
    write_json(sphere / "cell.json", doc)
    assert main(["reach", "--patches", str(sphere / "patches.npz"), "--cell", str(sphere / "cell.json"), *FAST,
                 "-o", str(sphere / "reach.npz")]) == 0
    return sphere


def test_the_reach_map_gives_the_join_its_own_reason(sphere_reach):
    r = load_npz(sphere_reach / "reach.npz", "sculpt.reach")
    p = load_npz(sphere_reach / "patches.npz", "sculpt.patches")
    join = p["face_label"] < 0
    assert (r["reason"][join] == REASONS.index("pedestal_join")).all()
    assert (r["reason"][~join] != REASONS.index("pedestal_join")).all()
    rep = load_json(sphere_reach / "reach-report.json", "sculpt.reach-report")
    _, area = face_normals(p["vertices"], p["faces"])
    assert rep["overall"]["fraction_by_reason"]["pedestal_join"] == pytest.approx(area[join].sum() / area.sum())
    # the sphere's top half, far from the table, is reached
    c = p["vertices"][p["faces"]].mean(axis=1)
    top = c[:, 2] > (HEIGHT_MM + R_MM) * 1e-3
    assert r["reachable"][top].mean() > 0.95


def test_fidelity_reports_the_join_apart(sphere_reach, tmp_path):
    """No poses cut anything: the join is reported as its own share, the rest as untouched."""
    from sculpt.core.config import load_cell
    from sculpt.robot.tool import tools_from_cell
    from sculpt.simulate.simulation import carve

    p = load_npz(sphere_reach / "patches.npz", "sculpt.patches")
    V, F, label = p["vertices"], p["faces"], p["face_label"]
    tools = tools_from_cell(load_cell(sphere_reach / "cell.json"))
    pose = np.eye(4)
    pose[:3, 3] = [0.3, 0.3, 0.3]                                    # far from the clay
    r = load_npz(sphere_reach / "reach.npz", "sculpt.reach")
    sim = carve(V, F, label, list(p.meta["patch_names"]), pose[None], np.array([True]), np.zeros(1, np.int64),
                [next(iter(tools.values()))], {"voxel_mm": 1.0}, reach=(r["reason"], tuple(REASONS)),
                pedestal=Pedestal.from_meta(p.meta))
    o = sim.figures["overall"]
    _, area = face_normals(V, F)
    join = label < 0
    assert o["pedestal_join_fraction"] == pytest.approx(area[join].sum() / area.sum(), rel=0.05)
    assert o["untouched_fraction"] == pytest.approx(1.0)
    assert o["area_cm2"] == pytest.approx(area[~join].sum() * 1e4, rel=0.02)
    assert o["reach"]["untouched_by_reason"]["pedestal_join"] == 0.0


def test_a_join_takes_in_the_islands_it_cuts_off():
    """On a grid, a join ringing one pair of faces (one grid cell) takes that cell in; the rest of
    the patch, its largest piece, stays."""
    from sculpt.decompose import MeshGraph
    from sculpt.decompose.decomposition import join_islands
    from tests.conftest import grid_square

    V, F = grid_square(10, 0.1)
    c = V[F].mean(axis=1)
    cell = (np.abs(c[:, 0] - 0.055) < 0.005) & (np.abs(c[:, 1] - 0.055) < 0.005)
    ring = (np.abs(c[:, 0] - 0.055) < 0.015) & (np.abs(c[:, 1] - 0.055) < 0.015) & ~cell
    label = np.zeros(len(F), np.int64)
    out = join_islands(MeshGraph(V, F), label, ring, np.zeros(0, np.int64))
    assert cell.sum() == 2 and np.array_equal(out, ring | cell)
    # a stroke on the cell keeps it in its patch
    kept = join_islands(MeshGraph(V, F), label, ring, np.flatnonzero(cell)[:1])
    assert np.array_equal(kept, ring)


def test_the_stages_carry_the_stem_to_the_simulated_carving(sphere_reach):
    """decompose -> init-paths -> tool-directions -> simulate --reach on the sphere: fidelity.json
    reports the join apart, the carved clay holds the stem under the sphere."""
    from stages.cli import main

    d = sphere_reach
    (d / "design-paths.json").write_text(json.dumps({**json.loads((d / "design.json").read_text()),
                                                     "patches": {"*": {"n_paths": 6}}, "tool": "rect-10"}))
    common = ["--design", str(d / "design-paths.json"), "--cell", str(d / "cell.json")]
    assert main(["init-paths", "-q", "--patches", str(d / "patches.npz"), *common, "-o", str(d / "tp.npz")]) == 0
    assert main(["tool-directions", "-q", "--toolpaths", str(d / "tp.npz"), *common, "-o", str(d / "poses.npz")]) == 0
    assert main(["simulate", "-q", "--patches", str(d / "patches.npz"), "--cell", str(d / "cell.json"), "--poses",
                 str(d / "poses.npz"), "--reach", str(d / "reach.npz"), "-o", str(d / "sim" / "carved.ply")]) == 0
    o = load_json(d / "sim" / "fidelity.json", "sculpt.fidelity")["overall"]
    p = load_npz(d / "patches.npz", "sculpt.patches")
    _, area = face_normals(p["vertices"], p["faces"])
    join = p["face_label"] < 0
    assert o["pedestal_join_fraction"] == pytest.approx(area[join].sum() / area.sum(), rel=0.05)
    assert o["area_cm2"] == pytest.approx(area[~join].sum() * 1e4, rel=0.02)
    carved = trimesh.load(d / "sim" / "carved.ply")
    # the stem's clay, from the turntable top up to the sphere, is in the carved solid
    mid = carved.vertices[np.abs(carved.vertices[:, 2] - 0.012) < 0.001]
    assert len(mid) and np.hypot(mid[:, 0], mid[:, 1]).max() == pytest.approx(0.5 * STEM_D_MM * 1e-3, abs=6e-4)


def test_a_patchs_fingerprint_holds_the_stem(sphere):
    """optimise --reuse keeps a part only for the same clay: the stem is in its fingerprint (and a
    model without one keeps the fingerprint it had)."""
    from sculpt.optimise.merge import patch_inputs_sha256

    p = load_npz(sphere / "patches.npz", "sculpt.patches")
    poses = {"path_offsets": np.array([0, 2]), "path_patch": np.array([0]), "path_tool_name": ["rect-10"],
             "position": np.zeros((2, 3)), "rotation": np.tile(np.eye(3), (2, 1, 1))}
    args = (p["vertices"], p["faces"], p["face_label"], p.ragged("patch_faces")[0], 0, "all", poses, {}, "v")
    bare = patch_inputs_sha256(*args)
    assert patch_inputs_sha256(*args, None) == bare
    stem = dict(p.meta["pedestal"])
    assert patch_inputs_sha256(*args, stem) != bare
    assert patch_inputs_sha256(*args, {**stem, "shape": "box"}) != patch_inputs_sha256(*args, stem)


@pytest.mark.parametrize("shape, volume", [("cylinder", np.pi * 0.005 ** 2 * 0.025), ("box", 0.01 ** 2 * 0.025)])
def test_the_studio_draws_the_stem_as_a_closed_solid(shape, volume):
    from sculpt.studio.scene import stem_mesh

    V, F = stem_mesh(Pedestal(shape, np.array([0.01, 0.0]), 0.005, 0.02, 0.025, 0.002))
    m = trimesh.Trimesh(V, F)
    assert m.is_watertight
    assert abs(m.volume) == pytest.approx(volume, rel=2e-3)           # 96 segments round the cylinder
    assert np.allclose(V.min(axis=0), [0.005, -0.005, 0.0]) and np.allclose(V.max(axis=0), [0.015, 0.005, 0.025])
