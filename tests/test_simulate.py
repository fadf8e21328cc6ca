"""Material-removal simulation on analytic cases: grooves, no cuts, convergence, determinism."""

from __future__ import annotations

import hashlib

import numpy as np
import pytest
import trimesh
from matplotlib.path import Path as MplPath

from sculpt.simulate.fidelity import fidelity, seam_events, surface_samples, weighted_quantile
from sculpt.simulate.simulation import DEFAULTS, fidelity_thresholds
from sculpt.geometry.mesh_out import encode_ply, extract_surface
from sculpt.geometry.stock import build_stock
from sculpt.simulate.sweep import LoopProfile, substeps, sweep
from sculpt.robot.tool import pose_matrices
from sculpt.geometry.surface import SurfaceDistance
from sculpt.robot.tool import Tool

MM = 1e-3


def _box(ex, ey, ez):
    m = trimesh.creation.box(extents=[ex, ey, ez])
    return SurfaceDistance(m.vertices, m.faces)


def _straight_cut(z_tcp, x0=-0.04, x1=0.04, n=41, y=0.0):
    x = np.linspace(x0, x1, n)
    pos = np.stack([x, np.full(n, y), np.full(n, z_tcp)], axis=1)
    return pose_matrices(pos, np.repeat(np.eye(3)[None], n, axis=0))


def _run(target, tool, poses, voxel, stock, below=3 * MM):
    grid = build_stock(target, voxel, stock, below)
    prof = LoopProfile.from_tool(tool)
    breaks = np.zeros(len(poses), bool)
    breaks[0] = True
    steps = substeps(poses, breaks, voxel, 4 * MM, np.radians(0.5), tool.depth + tool.width)
    res = sweep(grid, prof, steps)
    return grid, res


@pytest.mark.parametrize("profile", ["rect", "round", "half"])
def test_loop_sdf_matches_polygon_distance(profile):
    """The analytic profile distance equals the distance to Tool.loop_polygon, signed by containment."""
    tool = Tool.from_config({"name": "t", "profile": profile, "width_mm": 10, "depth_mm": 20})
    prof = LoopProfile.from_tool(tool)
    poly = tool.loop_polygon(arc_segments=256)
    closed = np.vstack([poly, poly[:1]])
    rng = np.random.default_rng(0)
    q = rng.uniform([-0.01, -0.005], [0.01, 0.025], size=(2000, 2))
    a, b = closed[:-1], closed[1:]
    ab = b - a
    t = np.clip(np.einsum("qsk,sk->qs", q[:, None] - a[None], ab) / np.einsum("sk,sk->s", ab, ab), 0, 1)
    dist = np.linalg.norm(q[:, None] - (a[None] + t[..., None] * ab[None]), axis=2).min(axis=1)
    inside = MplPath(closed).contains_points(q)
    want = np.where(inside, -dist, dist)
    got = prof.sdf(q[:, 0], q[:, 1])
    np.testing.assert_allclose(got, want, atol=2e-6)


def test_straight_cut_leaves_groove_of_tool_profile():
    """A straight cut with the bottom blade 3 mm under the stock top: groove 11 mm wide (10 mm
    loop + 1 mm wire), floor at the blade minus the wire radius; within one voxel."""
    h = 0.5 * MM
    tool = Tool.from_config({"name": "t"})                      # rect 10 x 30 mm, 1 mm wire
    target = _box(0.03, 0.03, 0.02)                             # top at z = 10 mm; stock top at 15 mm
    grid, res = _run(target, tool, _straight_cut(0.012), h, 5 * MM)
    V, F = extract_surface(grid)
    mesh = trimesh.Trimesh(V, F, process=False)
    assert mesh.is_watertight and mesh.volume > 0
    mid = np.abs(V[:, 0]) < 0.01
    floor = V[mid & (np.abs(V[:, 1]) < 0.004) & (V[:, 2] > 0), 2]
    assert abs(floor.max() - 0.0115) <= h and abs(floor.min() - 0.0115) <= h
    wall = V[mid & (V[:, 2] > 0.0125) & (V[:, 2] < 0.0145) & (np.abs(V[:, 1]) < 0.01)]
    assert abs(wall[:, 1].max() - 0.0055) <= h and abs(-wall[:, 1].min() - 0.0055) <= h
    top = V[mid & (np.abs(V[:, 1]) > 0.007) & (np.abs(V[:, 1]) < 0.014) & (V[:, 2] > 0), 2]
    assert abs(top.max() - 0.015) <= h and abs(top.min() - 0.015) <= h     # the stock beside the groove
    assert res.removed.sum() > 0


def test_no_cuts_leave_stock_unchanged():
    target = _box(0.02, 0.02, 0.02)
    tool = Tool.from_config({"name": "t"})
    h = 0.5 * MM
    far = _straight_cut(0.2)                                    # 20 cm above the clay
    grid, res = _run(target, tool, far, h, 4 * MM)
    assert res.removed.sum() == 0
    assert np.all(grid.tool == grid.clip)
    np.testing.assert_array_equal(grid.carved(), grid.stock)
    V, F = extract_surface(grid)
    V0, F0 = extract_surface(grid, grid.stock)
    np.testing.assert_array_equal(V, V0)
    np.testing.assert_array_equal(F, F0)
    # the carved surface is the offset of the cube by 4 mm: every vertex 4 mm from the target
    # (within a voxel at the cube's corners, where the distance field is not smooth)
    d, *_ = target.signed(V)
    assert np.abs(d - 0.004).max() < h and np.abs(d - 0.004).mean() < 0.05 * h
    fid = fidelity(grid, target, np.zeros(len(target.F), np.int64), ["all"], res,
                   np.r_[True, np.zeros(len(res.removed) - 1, bool)],
                   **fidelity_thresholds({**DEFAULTS, "below_mm": 3.0}))
    o = fid["overall"]
    assert abs(o["leftover_mean_mm"] - 4.0) < 0.05 and o["gouge_max_mm"] == 0.0
    assert o["untouched_fraction"] == 1.0 and o["within_fraction"] == 0.0 and o["seam_events"] == 0


def _cap_groove_volume(rho, z_blade, half_width, wire_radius, n=4001):
    """Volume (m^3) of the ball of radius rho (centre 0) cut by a straight x-sweep of a rect
    loop: its wire centre line is |y| <= half_width at z >= z_blade, the wire adds its radius
    with round corners at the bottom."""
    w = half_width + wire_radius
    y = np.linspace(-w, w, n)
    corner = np.maximum(np.abs(y) - half_width, 0.0)
    floor = z_blade - np.sqrt(np.maximum(wire_radius ** 2 - corner ** 2, 0.0))   # (n,) groove floor at y
    t = np.linspace(0.0, 1.0, n)
    Z = floor[:, None] + t[None, :] * (rho - floor[:, None])
    chord = 2 * np.sqrt(np.maximum(rho ** 2 - y[:, None] ** 2 - Z ** 2, 0.0))
    return np.trapezoid(np.trapezoid(chord, t, axis=1) * (rho - floor), y)


def test_groove_volume_converges_with_grid_refinement():
    """A straight cut across the stock of a sphere (smooth offset): the volume between the
    stock and carved surfaces tends to the analytic cap-groove volume as the voxel shrinks."""
    tool = Tool.from_config({"name": "t", "width_mm": 6, "depth_mm": 10, "wire_diameter_mm": 1})
    R, stock = 0.010, 0.003
    m = trimesh.creation.icosphere(subdivisions=5, radius=R)
    target = SurfaceDistance(m.vertices, m.faces)
    z_tcp = R + 2.0377 * MM                                     # floor 1.5 mm above the target
    want = _cap_groove_volume(R + stock, z_tcp, 3 * MM, 0.5 * MM)
    errs = []
    for h in (1.0 * MM, 0.5 * MM, 0.25 * MM):
        grid, res = _run(target, tool, _straight_cut(z_tcp, -0.03, 0.03, 31, y=0.123 * MM), h, stock,
                         below=1 * MM)
        assert res.removed.sum() == np.count_nonzero((grid.stock < 0) & (grid.tool <= 0))
        stock_vol = trimesh.Trimesh(*extract_surface(grid, grid.stock), process=False).volume
        carved_vol = trimesh.Trimesh(*extract_surface(grid), process=False).volume
        errs.append(abs(stock_vol - carved_vol - want) / want)
    assert errs[2] < errs[1] < errs[0] and errs[2] < 0.01, errs


def test_same_inputs_same_bytes():
    tool = Tool.from_config({"name": "t", "profile": "round"})
    target = _box(0.02, 0.02, 0.02)
    digests = []
    for _ in range(2):
        grid, _ = _run(target, tool, _straight_cut(0.012, y=0.003), 0.5 * MM, 4 * MM)
        V, F = extract_surface(grid)
        digests.append(hashlib.sha256(encode_ply(V, F)).hexdigest())
    assert digests[0] == digests[1]


def test_substeps_bound_motion_and_keep_breaks():
    P = _straight_cut(0.0, 0.0, 0.02, 3)                        # two 10 mm steps
    P[2, :3, :3] = trimesh.transformations.rotation_matrix(np.radians(10), [0, 0, 1])[:3, :3]
    breaks = np.array([True, False, True])                      # a new path starts at pose 2
    st = substeps(P, breaks, 0.5 * MM, 4 * MM, np.radians(0.5), 0.03)
    assert set(st.segment.tolist()) == {0}
    assert len(st.segment) == 3                                  # ceil(10 / 4)
    np.testing.assert_allclose(st.start[0], P[0])
    np.testing.assert_allclose(st.end[-1], P[1])
    # rotation is split into <= max_turn pieces and the ends meet
    P2 = _straight_cut(0.0, 0.0, 0.001, 2)
    P2[1, :3, :3] = trimesh.transformations.rotation_matrix(np.radians(5), [1, 0, 0])[:3, :3]
    st2 = substeps(P2, np.array([True, False]), 0.5 * MM, 4 * MM, np.radians(0.5), 0.001)
    assert len(st2.segment) == 10
    np.testing.assert_allclose(st2.end[-1], P2[1], atol=1e-12)
    np.testing.assert_allclose(st2.end[:-1], st2.start[1:], atol=1e-12)


def test_surface_samples_cover_area():
    V = np.array([[0, 0, 0], [0.01, 0, 0], [0, 0.02, 0], [0.01, 0.02, 0.0]])
    F = np.array([[0, 1, 2], [1, 3, 2]])
    P, face, w = surface_samples(V, F, 0.001)
    assert abs(w.sum() - 2e-4) < 1e-12
    assert np.all((P[:, 0] >= 0) & (P[:, 0] <= 0.01) & (P[:, 1] >= 0) & (P[:, 1] <= 0.02))
    assert len(P) >= 2 * 22 ** 2 and np.all(np.bincount(face) == len(P) // 2)
    assert weighted_quantile(np.array([1.0, 2.0, 3.0]), np.array([1.0, 1.0, 2.0]), 0.5) == 2.0


def test_two_cuts_give_two_entries_and_two_exits():
    tool = Tool.from_config({"name": "t"})
    target = _box(0.03, 0.03, 0.02)
    P = np.concatenate([_straight_cut(0.012, y=-0.008), _straight_cut(0.012, y=0.008)])
    h = 0.5 * MM
    grid = build_stock(target, h, 5 * MM, 3 * MM)
    breaks = np.zeros(len(P), bool)
    breaks[[0, 41]] = True
    st = substeps(P, breaks, h, 4 * MM, np.radians(0.5), 0.04)
    res = sweep(grid, LoopProfile.from_tool(tool), st)
    pts, kind = seam_events(res, st.breaks)
    assert kind.tolist() == [1, -1, 1, -1]
    # entries at the stock's -x side (x ~ -25 mm), exits at +x
    assert np.all(pts[kind == 1, 0] < -0.015) and np.all(pts[kind == -1, 0] > 0.015)


def test_stock_mesh_is_intersected_with_cutting_depth():
    """A 26 mm cube of stock around a 20 mm cube: 3 mm left on every face; a 60 mm cube of
    stock is cut back to the offset of the target by the cutting depth (here 4 mm)."""
    target = _box(0.02, 0.02, 0.02)
    tool = Tool.from_config({"name": "t"})
    no_cut = _straight_cut(0.2)
    for side, want_vol in ((0.026, 0.026 ** 3), (0.06, None)):
        grid = build_stock(target, 0.5 * MM, 0.0, 2 * MM, stock_surface=_box(side, side, side), cut_depth=4 * MM)
        steps = substeps(no_cut, np.r_[True, np.zeros(len(no_cut) - 1, bool)], grid.voxel, 4 * MM,
                         np.radians(15), 0.03)
        res = sweep(grid, LoopProfile.from_tool(tool), steps)
        V, F = extract_surface(grid)
        vol = trimesh.Trimesh(V, F, process=False).volume
        if want_vol is not None:
            assert abs(vol - want_vol) / want_vol < 0.01
            d, *_ = target.signed(V)
            assert np.percentile(d, 5) > 0.0029 and np.percentile(d, 50) < 0.0031
        else:
            # the offset of the cube by 4 mm: 20^3 + 6*400*4 + 3*pi*20*16 + 4/3*pi*64 mm^3
            want = (8000 + 9600 + 3 * np.pi * 20 * 16 + 4 / 3 * np.pi * 64) * 1e-9
            assert abs(vol - want) / want < 0.01, (vol, want)
        assert res.removed.sum() == 0


def test_turn_through_the_clay_between_poses_in_the_air():
    """Both poses hold the loop level in the air above the stock; half-way between them the
    loop points straight down into it. The rotation is sub-stepped and the clay is cut."""
    from sculpt.simulate.sweep import segments_near

    target = _box(0.03, 0.03, 0.02)                              # stock top at 15 mm
    tool = Tool.from_config({"name": "t"})
    prof = LoopProfile.from_tool(tool)
    grid = build_stock(target, 0.5 * MM, 5 * MM, 3 * MM)
    P = np.repeat(np.eye(4)[None], 3, axis=0)
    for k, ang in enumerate((np.pi / 2, np.pi, 3 * np.pi / 2)):      # incline +y, -z, -y (about x)
        P[k, :3, :3] = trimesh.transformations.rotation_matrix(ang, [1, 0, 0])[:3, :3]
        P[k, :3, 3] = [0.0, 0.0, 0.035]
    ends = P[[0, 2]]
    corners = np.repeat(prof.corners()[None], 2, axis=0)
    reach = float(np.hypot(tool.depth, 0.5 * tool.width))
    assert segments_near(grid, ends, corners, reach, 1.5 * MM).tolist() == [True]
    assert segments_near(grid, ends, corners, 0.0, 1.5 * MM).tolist() == [False]   # without the sagitta: missed
    steps = substeps(ends, np.array([True, False]), grid.voxel, 10 * MM, np.radians(15), reach)
    assert len(steps.segment) >= 12
    res = sweep(grid, prof, steps)
    assert res.removed.sum() > 0
    # the loop reaches down to 35 - 30.5 = 4.5 mm, through the stock top at 15 mm and into the target
    V, F = extract_surface(grid)
    low = V[(np.abs(V[:, 0]) < 0.003) & (np.abs(V[:, 1]) < 0.002) & (V[:, 2] > 0.001), 2]
    assert low.min() < 0.0095                                    # cut below the target top (10 mm), down to -below


def test_thin_poses_keeps_breaks_ends_and_spacing():
    from sculpt.simulate.sweep import thin_poses

    x = np.linspace(0.0, 0.1, 1001)                              # 0.1 mm apart
    P = _straight_cut(0.0, 0.0, 0.1, 1001)
    keep = np.zeros(1001, bool)
    keep[500] = True                                             # a path starts here
    idx = thin_poses(P, keep, step=0.002, turn=np.radians(2))
    assert idx[0] == 0 and idx[-1] == 1000 and 500 in idx and 499 in idx
    gaps = np.diff(x[idx])
    assert gaps.max() <= 0.002 + 1e-9 and len(idx) < 60
    # a turn in place: kept every 2 degrees
    R = np.repeat(np.eye(4)[None], 91, axis=0)
    for k in range(91):
        R[k, :3, :3] = trimesh.transformations.rotation_matrix(np.radians(k * 0.5), [0, 0, 1])[:3, :3]
    idx = thin_poses(R, np.zeros(91, bool), step=0.002, turn=np.radians(2))
    assert np.all(np.diff(idx) <= 4) and len(idx) <= 25


def test_gouge_depth_along_a_curved_cut_matches_carved_mesh():
    """A cut round a sphere's equator with the blade 1 mm inside it gouges 1.5 mm (blade depth
    plus the wire's radius): the deviation read from the voxel field agrees with the signed
    distance to the carved mesh, however finely the motion is sub-stepped."""
    from sculpt.simulate.simulation import carve

    R = 0.02
    m = trimesh.creation.icosphere(subdivisions=5, radius=R)
    V, F = np.asarray(m.vertices), np.asarray(m.faces, dtype=np.int64)
    lon = np.radians(np.arange(0.0, 361.0, 3.0))
    n = np.stack([np.cos(lon), np.sin(lon), np.zeros_like(lon)], 1)
    T = np.repeat(np.eye(4)[None], len(lon), axis=0)
    T[:, :3, 0] = np.stack([-np.sin(lon), np.cos(lon), np.zeros_like(lon)], 1)       # facing: along the equator
    T[:, :3, 2] = n                                                                 # incline: the normal
    T[:, :3, 1] = np.cross(n, T[:, :3, 0])
    T[:, :3, 3] = (R - 1e-3) * n
    tool = Tool.from_config({"name": "t"})
    P, face, w = surface_samples(V, F, 1e-3)
    band = np.abs(P[:, 2]) < 0.002                                                 # under the blade
    for turn in (15.0, 1.0):
        sim = carve(V, F, np.zeros(len(F), np.int64), ["all"], T, np.r_[True, np.zeros(len(T) - 1, bool)],
                    np.zeros(len(T), np.int64), [tool], {"stock_mm": 3.0, "max_turn_deg": turn})
        dev = sim.deviation(P[band])
        d_mesh, *_ = SurfaceDistance(sim.V, sim.F).signed(P[band])
        assert np.median(np.abs(dev - d_mesh)) < 0.05 * MM
        assert abs(np.median(dev) - 1.5 * MM) < 0.1 * MM, np.median(dev)
        assert abs(sim.figures["overall"]["gouge_max_mm"] - 1.5) < 0.25


def test_blocked_marching_cubes_equals_one_dense_pass_on_noise():
    """Marching cubes block by block, welded by grid edge, gives the same closed surface as one
    pass over the dense volume, also on noise (ambiguous cubes, Lewiner's extra vertices)."""
    from skimage.measure import marching_cubes

    target = _box(0.02, 0.02, 0.02)
    grid = build_stock(target, 1.0 * MM, 3 * MM, 2 * MM)
    rng = np.random.default_rng(7)
    field = (grid.stock + rng.normal(0.0, 1.5 * MM, grid.stock.shape)).astype(np.float32)
    V, F = extract_surface(grid, field)
    mesh = trimesh.Trimesh(V, F, process=False)
    assert mesh.is_watertight and mesh.is_winding_consistent
    B = grid.brick
    dense = np.where(np.repeat(np.repeat(np.repeat(grid.index == -1, B, 0), B, 1), B, 2), grid.fill, -grid.fill)
    dense = dense.astype(np.float32)
    vals = np.where(np.abs(field) < 1e-2 * grid.voxel, 1e-2 * grid.voxel, field).reshape(-1, B, B, B)
    for b, (i, j, k) in enumerate(grid.coords):
        dense[i * B:(i + 1) * B, j * B:(j + 1) * B, k * B:(k + 1) * B] = vals[b]
    v, f, _, _ = marching_cubes(dense, 0.0, allow_degenerate=False)
    ref = trimesh.Trimesh(grid.origin + grid.voxel * v, f, process=False)
    assert len(mesh.faces) == len(ref.faces)
    assert abs(mesh.volume - ref.volume) < 1e-6 * abs(ref.volume)       # float32 vertex rounding differs
    assert abs(mesh.area - ref.area) < 1e-6 * ref.area


def test_a_table_turn_is_a_break_not_a_chord():
    """The poses a table turn with the arm at rest reaches: the trajectory's stops, and in timed
    samples a jump of the table by more than half a grid step (a move at rest turns it far less
    in one period); the sweep then carves nothing between the poses of that turn, where the
    chord between them would run through the clay."""
    from sculpt.simulate.simulation import carve, table_turns

    step = np.radians(1.8)
    table = np.array([0.0, 0.0, 1e-4, 0.5, 0.5, 0.5 + 0.4 * step])
    assert table_turns(table, step_rad=step).tolist() == [False, False, False, True, False, False]
    stop = np.array([False, True, False, False, False, False])
    assert table_turns(table, stop).tolist() == stop.tolist()
    assert table_turns(table, stop, step).tolist() == [False, True, False, True, False, False]
    # two poses in the air on either side of the stock: the chord between them runs through it
    box = trimesh.creation.box(extents=[0.03, 0.03, 0.02])
    tool = Tool.from_config({"name": "t"})
    T = np.repeat(np.eye(4)[None], 2, axis=0)
    T[:, :3, 3] = [[-0.05, 0.0, 0.005], [0.05, 0.0, 0.005]]
    V, F = np.asarray(box.vertices), np.asarray(box.faces, np.int64)
    label = np.zeros(len(F), np.int64)
    swept = carve(V, F, label, ["all"], T, np.array([True, False]), np.zeros(2, np.int64), [tool])
    turned = carve(V, F, label, ["all"], T, np.array([True, True]), np.zeros(2, np.int64), [tool])
    assert swept.result.removed.sum() > 0 and turned.result.removed.sum() == 0


def _face_gouge(positions: np.ndarray) -> float:
    """The deepest cut (m) into the x = -0.2 mm face of a box (x <= -0.2 mm, z 5..25 mm) by the
    10 x 30 mm loop, its frame the world's, through the TCP positions (n, 3) in one motion;
    measured on the face's middle (|y| < 8 mm, z 7..23 mm), 0.5 mm voxels."""
    from sculpt.simulate.simulation import carve

    m = trimesh.creation.box(extents=[0.02, 0.04, 0.02])
    m.apply_translation([-0.0102, 0.0, 0.015])
    V, F = np.asarray(m.vertices), np.asarray(m.faces, dtype=np.int64)
    n = len(positions)
    T = pose_matrices(positions, np.repeat(np.eye(3)[None], n, axis=0))
    sim = carve(V, F, np.zeros(len(F), np.int64), ["all"], T, np.r_[True, np.zeros(n - 1, bool)],
                np.zeros(n, np.int64), [Tool.from_config({"name": "t"})], {"stock_mm": 3.0, "voxel_mm": 0.5})
    P, _, _ = surface_samples(V, F, 0.5e-3)
    face = (np.abs(P[:, 0] + 0.2e-3) < 1e-9) & (np.abs(P[:, 1]) < 0.008) & (P[:, 2] > 0.007) & (P[:, 2] < 0.023)
    return float(sim.deviation(P[face]).max())


def test_a_loop_sliding_in_its_own_plane_against_a_face_gouges_only_as_deep_as_it_goes():
    """The loop's plane vertical, a hair beside a box's face, dragged sideways (within its plane)
    while it rocks 0.05 mm into the face and out again: the face is cut as deep as the plane goes,
    plus the wire's radius (0.55 mm), not as deep as the face lies inside the loop's outline (up
    to 5 mm: every point the rocking plane crosses once read as inside a continuing cut)."""
    n = 41
    y = np.linspace(-0.01, 0.01, n)                          # 0.5 mm steps along the loop's width
    x = np.where(np.arange(n) % 2 == 0, -0.25e-3, -0.15e-3)  # 0.1 mm across the plane each step
    deepest = _face_gouge(np.stack([x, y, np.zeros(n)], 1))
    assert deepest > 0.3 * MM                                 # the wire does cut the face
    assert deepest < 0.55 * MM + 0.25 * MM, deepest           # as deep as it goes, within half a voxel


@pytest.mark.parametrize("back", [False, True])
def test_a_loop_plunged_in_its_own_plane_then_cut_out_gouges_only_as_deep_as_it_went(back):
    """The loop's plane vertical, 0.1 mm inside a box's face (parallel to it), plunged down within
    its plane into the face's region (its wire slits the face), then cut out along its facing axis
    (and, with ``back``, back in to where it stopped and out again). The face is cut as deep as the
    plane went, plus the wire's radius (0.6 mm), not as deep as the face lies inside the loop's
    outline (up to 5.5 mm: where the motion along x starts within one continuing motion, the first
    sub-step of the cut read every point it crossed as inside the cut's plane)."""
    xp = -0.3e-3                                             # the plane 0.1 mm inside the face
    plunge = np.stack([np.full(21, xp), np.zeros(21), np.linspace(0.01, 0.0, 21)], 1)     # 0.5 mm steps down
    out = np.stack([np.linspace(xp, 2e-3, 6)[1:], np.zeros(5), np.zeros(5)], 1)          # then out along +x
    path = [plunge, out] + ([out[::-1][1:], np.array([[xp, 0.0, 0.0]]), out] if back else [])
    deepest = _face_gouge(np.concatenate(path))
    real = 0.1 * MM + 0.5 * MM                                # the plane's depth plus the wire's radius
    assert deepest > 0.3 * MM                                 # the wire does cut the face
    assert deepest < real + 0.25 * MM, deepest                # as deep as it went, within half a voxel


def test_carve_stages_grow_the_groove_along_the_cut_and_end_as_carve():
    """A straight cut in x along the box top: halfway the groove reaches the middle (where the loop is,
    within a voxel and the wire) and no farther; the last stage is carve's surface (within a voxel)."""
    from sculpt.simulate.simulation import carve, carve_stages

    h = 0.5 * MM
    tool = Tool.from_config({"name": "t"})
    m = trimesh.creation.box(extents=[0.1, 0.03, 0.02])                   # top at z = 10 mm
    V, F = np.asarray(m.vertices), np.asarray(m.faces)
    poses = _straight_cut(0.012)                                          # x from -40 to 40 mm, 41 poses
    breaks = np.r_[True, np.zeros(len(poses) - 1, bool)]
    settings = {**DEFAULTS, "voxel_mm": 0.5, "stock_mm": 5.0}
    half, whole = list(carve_stages(V, F, poses, breaks, np.zeros(len(poses), np.int64), [tool], [21, 41], settings))

    def floor(Vc):
        """The groove floor's vertices (away from the stock's sides)."""
        return Vc[(np.abs(Vc[:, 0]) < 0.045) & (np.abs(Vc[:, 1]) < 0.004) & (np.abs(Vc[:, 2] - 0.0115) < h)]

    x = floor(half[0])[:, 0]
    assert x.min() < -0.035 and abs(x.max() - 0.0) <= h + 0.5e-3, "halfway the groove ends at the loop"
    sim = carve(V, F, np.zeros(len(F), np.int64), ["all"], poses, breaks, np.zeros(len(poses), np.int64), [tool],
                settings)
    d, _, _ = SurfaceDistance(sim.V, sim.F).closest(whole[0])
    assert np.abs(d).max() <= h
    assert floor(whole[0])[:, 0].max() > 0.035


def test_cut_speed_field_takes_the_nearest_cutting_wire_point():
    """A straight cut along x, slow on its first half and fast on its second: points beside the
    wire take the speed of the pose that passed there; the free poses and far points none."""
    from sculpt.robot.tool import Tool
    from sculpt.simulate.cut_speed import ABOVE, BELOW, INSIDE, NOT_CUT, CutSpeedField, speed_class

    tool = Tool.from_config({"name": "rect-10"})
    x = np.linspace(-0.03, 0.03, 61)
    poses = np.repeat(np.eye(4)[None], len(x), axis=0)
    poses[:, 0, 3] = x
    speed = np.where(x < 0.0, 0.01, 0.1)
    cutting = np.abs(x) < 0.025
    field = CutSpeedField(poses, speed, cutting, np.zeros(len(x), np.int64), [tool], reach=0.003)
    wire = tool.wire_points(24)
    bottom = wire[len(wire) // 2]                        # the middle of the bottom blade
    P = np.array([[-0.015, *bottom[1:]], [0.015, *bottom[1:]], [0.04, *bottom[1:]], [0.0, 0.5, 0.5]])
    P[:2, 2] += 0.001                                    # a millimetre off the wire
    s = field(P)
    assert s[0] == 0.01 and s[1] == 0.1 and np.isnan(s[2]) and np.isnan(s[3])
    np.testing.assert_array_equal(speed_class(np.r_[s, 0.05], 0.03, 0.08), [BELOW, ABOVE, NOT_CUT, NOT_CUT, INSIDE])
