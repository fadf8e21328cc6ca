"""The optimiser on the real robot cell (UR5 + turntable): the whole energy's gradient by finite
differences, and small end-to-end cases with analytic oracles (plane, obstacle, gouge, bowl)."""

from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh

from sculpt.core.artefacts import schema_defaults
from sculpt.core.config import load_cell
from sculpt.geometry.clay import Clay
from sculpt.robot.primitives import primitive_distance
from sculpt.optimise.patch import optimise_patch, optimise_patches
from sculpt.optimise.energy import EnergyModel, Weights, densify, plan_between
from sculpt.robot.clearance import sphere_clearance
from sculpt.core.trajectory import CUT, FREE, INTER
from sculpt.optimise.layout import build_layout, lead_poses, resample_path
from sculpt.optimise.residuals import Activation
from sculpt.optimise.seed import seed
from sculpt.robot import Cell
from tests.conftest import ROOT

#: small and fast settings: few samples, short runs (the defaults are for real patches)
FAST = dict(collision_samples=24, secondary_samples=8, match_samples=300, match_wire_points=9,
            phase1_iterations=15, phase2_iterations=8, fade_factors=[0.1, 0.0], free_points_max=30,
            free_tool_step_max_m=0.2, inter_points=2, cut_point_spacing_m=0.005)


def make_cell(tmp_path, obstacles=(), **optimise):
    doc = json.loads((ROOT / "examples" / "eye" / "cell.json").read_text())
    doc["obstacles"] = doc.get("obstacles", []) + list(obstacles)
    doc["optimise"] = {**FAST, **optimise}
    path = tmp_path / "cell.json"
    path.write_text(json.dumps(doc))
    cfg = load_cell(path)
    return Cell.from_config(cfg), cfg["optimise"]


def slab(size=0.06, height=0.03, subdivide=2):
    """Closed box [-size/2, size/2]^2 x [0, height] (workpiece frame, m)."""
    m = trimesh.creation.box(extents=[size, size, height])
    m.apply_translation([0, 0, height / 2])
    for _ in range(subdivide):
        m = m.subdivide()
    return np.asarray(m.vertices), np.asarray(m.faces, np.int64)


def top_faces(V, F, z):
    return np.flatnonzero(np.all(np.isclose(V[F][:, :, 2], z), axis=1))


def straight_cut(z, y=0.0, x0=-0.02, x1=0.02, n=9, dip=None):
    x = np.linspace(x0, x1, n)
    zz = np.full_like(x, z) if dip is None else z - dip * np.sin(np.pi * (x - x0) / (x1 - x0))
    return np.stack([x, np.full_like(x, y), zz], 1), np.repeat(np.eye(3)[None], n, axis=0)


@pytest.fixture(scope="module")
def cell_and_params(tmp_path_factory):
    return make_cell(tmp_path_factory.mktemp("cell"))


def test_primitive_distances_match_meshes():
    """Box, cylinder and sphere signed distances against their triangle meshes, gradients by FD."""
    from types import SimpleNamespace as NS

    from sculpt.core.config import pose_matrix
    from sculpt.geometry.surface import SurfaceDistance

    obs = [NS(kind="box", size=np.array([0.3, 0.2, 0.1]), pose=pose_matrix({"xyz_m": [0.1, 0.2, 0.0], "rpy_deg": [10, 20, 30]})),
           NS(kind="cylinder", size=np.array([0.1, 0.3]), pose=pose_matrix({"xyz_m": [-0.1, 0.0, 0.1], "rpy_deg": [30, 0, 10]})),
           NS(kind="sphere", size=np.array([0.1]), pose=pose_matrix({"xyz_m": [0.0, 0.0, 0.3]}))]
    P = np.random.default_rng(0).uniform(-0.4, 0.4, (500, 3))
    D, G = primitive_distance(obs, P)
    D_only, none = primitive_distance(obs, P, gradient=False)        # the distances alone: the same
    assert none is None and np.array_equal(D_only, D)
    for o, ob in enumerate(obs):
        m = (trimesh.creation.box(extents=ob.size) if ob.kind == "box" else
             trimesh.creation.cylinder(radius=ob.size[0], height=ob.size[1], sections=256) if ob.kind == "cylinder"
             else trimesh.creation.icosphere(5, ob.size[0]))
        m.apply_transform(ob.pose)
        ref = SurfaceDistance(m.vertices, m.faces).signed(P)[0]
        assert np.abs(ref - D[:, o]).max() < (1e-12 if ob.kind == "box" else 2e-4)
        for k in range(3):
            e = np.zeros(3)
            e[k] = 1e-6
            fd = (primitive_distance(obs, P + e)[0][:, o] - primitive_distance(obs, P - e)[0][:, o]) / 2e-6
            assert np.percentile(np.abs(fd - G[:, o, k]), 98) < 1e-6


def _tiny_problem(cell, p, dip=0.0):
    V, F = slab()
    clay = Clay(V, F, 0.003)
    P, R = straight_cut(0.03 + 0.001, n=5, dip=dip)
    lay0 = build_layout([(0, P, R)], p)
    q, lay, _ = seed(cell, cell.tools["rect-10"], lay0, p)
    tg = np.random.default_rng(0).uniform([-0.02, -0.006, 0.03], [0.02, 0.006, 0.03], (60, 3))
    prob = EnergyModel(cell, cell.tools["rect-10"], lay, clay, tg, np.full(60, 1 / 60), p)
    return prob, q, lay


def test_whole_energy_gradient_with_turntable(cell_and_params):
    """dE/dq of the whole energy (every term, phase-2 weights) against central differences,
    through the turntable joint, at a perturbed configuration where many terms are active."""
    cell, p = cell_and_params
    assert cell.has_turntable and cell.joint_names[-1] == "turntable"
    # a margin of nearly the whole bound makes the cut-timing rows (at and between points) active;
    # one configuration between points: a robot sphere's distance to the slab's mesh is smooth only
    # piecewise (its closest face changes), and at a second configuration one of the directions
    # below crosses such a seam (a 0.4 % error of that direction's derivative)
    p = {**p, "gouge_tolerance_m": 0.0, "clearance_margin_m": 0.03, "free_workpiece_margin_m": 0.01,
         "cut_timing_margin": 0.999, "swept_samples": 1}
    prob, q, lay = _tiny_problem(cell, p, dip=0.005)
    prob = prob.with_weights(Weights(0.3, 1.0))
    rng = np.random.default_rng(1)
    q = q + 0.01 * rng.standard_normal(q.shape)
    q[:, -1] += 0.2                                      # turn the table: the workpiece frame moves
    prob = prob.planned(q)
    asm, fig = prob.evaluate(q, True, figures=True)
    active = [k for k, v in asm.energy.items() if v > 0]
    assert {"pose", "match", "gouge", "regularisation", "smooth", "turntable_hold"} <= set(active), active
    g = asm.grad.copy()
    h = 1e-6
    # the turntable column on the inter and cut points, and random joint entries
    engaged = np.flatnonzero(lay.segment != 0)
    entries = [(int(t), cell.nq - 1) for t in engaged[::2]] + [tuple(x) for x in zip(rng.integers(0, lay.T, 12),
                                                                                       rng.integers(0, cell.nq - 1, 12))]
    for t, j in entries:
        e = np.zeros_like(q)
        e[t, j] = h
        fd = (prob.evaluate(q + e, False)[0].total - prob.evaluate(q - e, False)[0].total) / (2 * h)
        assert abs(fd - g[t, j]) <= 2e-4 * max(1.0, abs(g).max()), (t, j, fd, g[t, j])
    # random directions
    for _ in range(3):
        v = rng.standard_normal(q.shape) * h
        fd = (prob.evaluate(q + v, False)[0].total - prob.evaluate(q - v, False)[0].total) / 2
        assert abs(fd - np.sum(g * v)) <= 1e-4 * abs(g).max() * np.abs(v).sum()
    # the Gauss-Newton Hessian is symmetric positive semi-definite
    Hd = asm.dense_hessian()
    assert np.allclose(Hd, Hd.T)
    assert np.linalg.eigvalsh(Hd).min() > -1e-6 * np.abs(Hd).max()


def test_motion_between_points_rows(cell_and_params):
    """The rows at configurations between points (swept_samples): their gradient (through the
    stencil weights too) against central differences, and their least gouge against an
    independent oracle, retime's own joint curve sampled at the intervals' chord midpoints."""
    from sculpt.core.joint_path import split_pieces
    from sculpt.retime import JointPath

    cell, p = cell_and_params
    p = {**p, "gouge_tolerance_m": 0.0, "free_workpiece_margin_m": 0.01}
    with_b, q, lay = _tiny_problem(cell, {**p, "swept_samples": 1, "between_spacing_m": 0.0}, dip=0.005)
    without, _, _ = _tiny_problem(cell, {**p, "swept_samples": 0}, dip=0.005)
    q = q + 0.01 * np.random.default_rng(2).standard_normal(q.shape)
    with_b, without = with_b.planned(q), without.planned(q)
    a1, f1 = with_b.evaluate(q, True, figures=True)
    a0, f0 = without.evaluate(q, True, figures=True)
    g = a1.grad - a0.grad
    assert a1.total > a0.total and np.abs(g).max() > 0          # the rows are active here

    def between(x):
        return with_b.evaluate(x, False)[0].total - without.evaluate(x, False)[0].total

    h = 1e-6
    rng = np.random.default_rng(3)
    for t in np.flatnonzero(np.abs(g).max(axis=1) > 1e-3 * np.abs(g).max())[:8]:
        for j in range(cell.nq):
            e = np.zeros_like(q)
            e[t, j] = h
            fd = (between(q + e) - between(q - e)) / (2 * h)
            assert abs(fd - g[t, j]) <= 1e-5 * np.abs(g).max(), (t, j, fd, g[t, j])
    v = rng.standard_normal(q.shape) * h
    assert (between(q + v) - between(q - v)) / 2 == pytest.approx(np.sum(g * v), rel=1e-5)
    # oracle: the wire at the chord midpoint of every interval of every piece, on retime's curve
    seg = lay.segment
    zeros = np.zeros(lay.T, np.int64)
    tool = cell.tools["rect-10"]
    least = np.inf
    for pc in split_pieces(seg, lay.cut_id, zeros, zeros):
        path = JointPath(q[pc.first: pc.last + 1])
        s = 0.5 * (path.s_waypoints[:-1] + path.s_waypoints[1:])
        i = np.arange(pc.first, pc.last)
        engaged = (seg[i] != 0) | (seg[i + 1] != 0)
        qm = path(s)[engaged]
        if len(qm):
            X = cell.tool_positions(qm, tool, with_b.P_coll)
            dT = with_b.clay.query(X.reshape(-1, 3), 1.0)[0] - 0.5 * tool.wire_diameter
            Xi = cell.tool_positions(qm, tool, with_b.P_in)
            least = min(least, float(dT.min()), float(with_b.clay.query(Xi.reshape(-1, 3), 1.0)[0].min()))
    assert "gouge_between_m" not in f0.values
    assert f1.values["gouge_between_m"][0] == pytest.approx(least, abs=1e-12)
    assert f1.values["gouge_m"] == f0.values["gouge_m"]           # the points' figure is the points' own


def test_free_motion_is_checked_densely_between_points(cell_and_params):
    """In free motion one midpoint per interval misses most of what the wire sweeps: with
    between_spacing_m the least wire clearance to the workpiece between points is within
    that spacing of the least along retime's joint curve sampled 200 times per interval (the
    oracle); with the midpoint alone it is more than a centimetre off here."""
    from sculpt.core.joint_path import split_pieces
    from sculpt.retime import JointPath

    cell, p = cell_and_params
    tool = cell.tools["rect-10"]
    least = {}
    for spacing in (0.0, 0.004, 0.001):
        prob, q, lay = _tiny_problem(cell, {**p, "between_spacing_m": spacing, "swept_samples": 1})
        least[spacing] = prob.planned(q).figures(q).values["free_tool_workpiece_between_m"][0]
    seg, zeros = lay.segment, np.zeros(lay.T, np.int64)
    dense = np.inf
    for pc in split_pieces(seg, lay.cut_id, zeros, zeros):
        path = JointPath(q[pc.first: pc.last + 1])
        sw = path.s_waypoints
        for i in range(pc.first, pc.last):
            if seg[i] == 0 and seg[i + 1] == 0:
                s = np.linspace(sw[i - pc.first], sw[i - pc.first + 1], 202)[1:-1]
                X = cell.tool_positions(path(s), tool, prob.P_coll)
                dense = min(dense, float(prob.clay.query(X.reshape(-1, 3), 1.0)[1].min()))
    assert least[0.0] - dense > 0.01
    for spacing in (0.004, 0.001):
        assert dense - 1e-4 <= least[spacing] <= dense + spacing, (spacing, least[spacing], dense)


def test_between_plan_is_dense_only_near_the_clay_and_where_the_check_failed(cell_and_params):
    """Intervals whose ends are clear of the workpiece by more than twice the wire's travel get
    swept_samples configurations only (in free motion, at least one per BETWEEN_JOINT_STEP_RAD of
    the arm's largest joint turn), the others one per between_spacing_m of travel; the final
    check's plan is denser still, and densify makes the next plan as dense as the check on the
    intervals it names, and on those only."""
    from sculpt.optimise.energy import BETWEEN_JOINT_STEP_RAD, MAX_BETWEEN

    cell, p = cell_and_params
    # one configuration per interval where nothing asks for more: the rules below raise it
    p = {**p, "swept_samples": 1}
    prob, q, lay = _tiny_problem(cell, p)
    plans = {"floor": {}}

    def counts(verdict=False):
        plans[verdict] = plan_between(prob, q, plans["floor"], verdict=verdict)
        s_, n_ = np.unique(plans[verdict].start, return_counts=True)
        return dict(zip(s_.tolist(), n_.tolist()))

    def densify_(starts):
        plans["floor"], raised = densify(plans["floor"], plans[True], starts)
        return raised

    base = counts()
    starts = np.array(sorted(base))
    X = cell.tool_positions(q, prob.tool, prob.P_coll)
    travel = np.linalg.norm(X[starts + 1] - X[starts], axis=2).max(axis=1)
    d = prob.clay.query(X.reshape(-1, 3), 1.0)[1].reshape(len(X), -1).min(axis=1) - prob.wire_radius
    gap = np.minimum(d[starts], d[starts + 1]) - 2.0 * travel
    n = np.array([base[s_] for s_ in starts.tolist()])
    n_sw = p["swept_samples"]
    # in free motion at least as many as keep each arm joint's turn under BETWEEN_JOINT_STEP_RAD
    free = (lay.segment[starts] == 0) | (lay.segment[starts + 1] == 0)
    swing = np.ceil(np.abs(q[starts + 1, :6] - q[starts, :6]).max(axis=1) / BETWEEN_JOINT_STEP_RAD) - 1
    floor = np.where(free, np.maximum(n_sw, np.minimum(swing, MAX_BETWEEN)), n_sw)
    assert np.all(n[gap > 0.01] == floor[gap > 0.01]) and (gap > 0.01).any() and (floor > n_sw).any()
    want = np.maximum(np.clip(np.ceil(travel / p["between_spacing_m"]) - 1, n_sw, MAX_BETWEEN), floor)
    near = gap < 0.0
    assert np.array_equal(n[near], want[near]) and (want[near] > n_sw).any()
    check = counts(verdict=True)
    assert all(check[s_] >= base[s_] for s_ in base)
    s_big = max(base, key=lambda s_: check[s_] - base[s_])
    assert check[s_big] >= 3 * base[s_big] > 3 * n_sw
    assert densify_([s_big]) == 1 and densify_([s_big]) == 0      # news once, then known
    again = counts()
    assert again[s_big] == check[s_big]
    assert {k: v for k, v in again.items() if k != s_big} == {k: v for k, v in base.items() if k != s_big}


def test_plane_matching_converges_to_zero_distance(cell_and_params):
    """The input cut floats 2 mm above a flat top: after phase 2 the swept tool surface S_cut
    passes within a fraction of a millimetre of every target sample under the cut (eq. 4)."""
    cell, p = cell_and_params
    V, F = slab()
    top = top_faces(V, F, 0.03)
    clay = Clay(V, F, 0.003)
    P, R = straight_cut(0.032, n=9)
    p = {**p, "phase2_iterations": 30}
    res = optimise_patch(cell, cell.tools["rect-10"], [(0, P, R)], clay, top, p, label="plane")
    assert not res.failures, res.failures
    prob = res.problem
    blade = np.flatnonzero(np.abs(prob.P_wire[:, 2]) < 1e-9)          # bottom-blade wire points

    def blade_heights(q, lay):
        X = cell.tool_points(q, "rect-10", prob.P_wire[blade])[0]
        inner = (lay.segment == CUT) & (np.abs(X[:, :, 0].mean(axis=1)) < 0.015)
        return X[inner][:, :, 2] - 0.03 - 0.5 * cell.tools["rect-10"].wire_diameter   # the wire's lower edge

    q_seed, lay_seed, _ = seed(cell, cell.tools["rect-10"], build_layout([(0, P, R)], p), p)
    assert np.all(np.abs(blade_heights(q_seed, lay_seed) - 0.0015) < 1e-4)     # the input: its wire 1.5 mm above
    h = blade_heights(res.q, res.layout)
    # on the plane: the swept blade passes through the target samples under it (eq. 4), on the
    # near side of the gouge penalty, which starts at the surface
    assert np.max(np.abs(h)) < 0.5e-3 and np.median(np.abs(h)) < 0.3e-3, h
    assert np.all(h > -0.05e-3), h
    assert res.phases[-1]["energy"]["match"] < 10.0 * 0.97     # matching did something


def test_free_motion_through_an_obstacle_ends_clear(tmp_path):
    """A sphere obstacle placed on the seed's free motion: the result keeps the margin."""
    cell0, p = make_cell(tmp_path)
    tool = cell0.tools["rect-10"]
    V, F = slab()
    P, R = straight_cut(0.031, n=7)
    q, lay, _ = seed(cell0, tool, build_layout([(0, P, R)], p), p)
    free_end = int(np.flatnonzero(lay.segment != 0)[0])
    t = (2 * free_end) // 3                             # on the first free run, nearer the cut than rest
    centre = cell0.tool_world_poses(q[t:t + 1], tool)[0, :3, 3]
    ob = {"name": "ball", "kind": "sphere", "size_m": [0.03], "pose": {"xyz_m": centre.tolist()}}
    cell, p = make_cell(tmp_path, obstacles=[ob])
    before = EnergyModel(cell, tool, lay, Clay(V, F, 0.003), np.zeros((1, 3)),
                         np.ones(1), p).planned(q).figures(q).values
    assert before["tool_obstacle_m"][0] < 0                # the seed passes through the ball
    rest_clear = sphere_clearance(cell, tool, Clay(V, F, 0.003), cell.rest_q[None])
    assert rest_clear > p["clearance_margin_m"]            # but the rest pose is clear of it
    res = optimise_patch(cell, tool, [(0, P, R)], Clay(V, F, 0.003), top_faces(V, F, 0.03), p, label="ball")
    assert not res.failures, res.failures
    margin = p["tool_obstacle_margin_m"]
    # a penalty holds the margin up to a small equilibrium violation
    assert res.figures["tool_obstacle_m"]["value"] >= margin - 5e-4
    assert res.figures["robot_obstacle_m"]["value"] >= p["clearance_margin_m"] - 5e-4


def test_gouging_cut_stops_gouging(cell_and_params):
    """Input poses dip 4 mm into the target mid-cut; the optimised cut stays out of it."""
    cell, p = cell_and_params
    V, F = slab()
    clay = Clay(V, F, 0.003)
    P, R = straight_cut(0.030, n=9, dip=0.004)
    assert clay.sd.signed(P)[0].min() < -0.0035
    res = optimise_patch(cell, cell.tools["rect-10"], [(0, P, R)], clay, top_faces(V, F, 0.03), p, label="gouge")
    assert res.figures["gouge_m"]["value"] >= -p["gouge_tolerance_m"] - 1e-9
    assert not res.failures


def test_the_repair_raises_only_the_penalties_that_work():
    """penalties_to_raise: a failing term not raised yet is raised; one raised before is raised
    again only if its violation shrank by more than a quarter since."""
    from sculpt.optimise.repair import penalties_to_raise

    assert penalties_to_raise({"self": 1.8e-3, "gouge": 2e-4}, {}) == ["gouge", "self"]
    assert penalties_to_raise({"self": 1.83e-3}, {"self": 1.84e-3}) == []            # stuck: left to the rebuild
    assert penalties_to_raise({"self": 1.2e-3}, {"self": 1.84e-3}) == ["self"]       # it works: once more
    assert penalties_to_raise({"self": 1.83e-3, "limits": 0.01}, {"self": 1.84e-3}) == ["limits"]
    assert penalties_to_raise({}, {"self": 1e-3}) == []


def test_a_cut_the_optimiser_cannot_save_is_left_out(cell_and_params):
    """Two cuts, the second 8 mm deep in the target, and no iterations to lift it: after phase 2
    it still gouges, so it is left out (named in dropped_cuts with what failed) and the patch is
    solved again without it; the first cut is kept, and the result is one cut long."""
    cell, p = cell_and_params
    V, F = slab()
    clay = Clay(V, F, 0.003)
    q_p = {**p, "phase1_iterations": 0, "phase2_iterations": 0, "repair_rounds": 0}
    P0, R0 = straight_cut(0.031, y=-0.012, n=9)
    P1, R1 = straight_cut(0.022, y=0.012, n=9)
    res = optimise_patch(cell, cell.tools["rect-10"], [(0, P0, R0), (1, P1, R1)], clay, top_faces(V, F, 0.03),
                         q_p, label="drop")
    assert [d["path"] for d in res.dropped_cuts] == [1]
    assert "gouge_m" in res.dropped_cuts[0]["constraints"]
    assert res.dropped_cuts[0]["first"] == 0 and res.dropped_cuts[0]["end"] >= 9
    assert [k for k, _, _ in res.layout.cuts] == [0]
    assert any(ph["phase"] == "rebuilt" for ph in res.phases)
    assert len(res.q) == res.layout.T and res.problem.layout is res.layout
    off = {**q_p, "rebuild_rounds": 0}
    kept = optimise_patch(cell, cell.tools["rect-10"], [(0, P0, R0), (1, P1, R1)], Clay(V, F, 0.003),
                          top_faces(V, F, 0.03), off, label="keep")
    assert not kept.dropped_cuts and len(kept.layout.cuts) == 2 and kept.failures


def heightfield_solid(X, Y, Z):
    """A closed, outward-oriented mesh of the solid 0 <= z <= Z(x, y) over a grid (m)."""
    n = X.shape[0] - 1
    top = np.stack([X.ravel(), Y.ravel(), Z.ravel()], 1)
    bot = np.stack([X.ravel(), Y.ravel(), np.zeros(X.size)], 1)
    V = np.concatenate([top, bot])
    idx = np.arange((n + 1) ** 2).reshape(n + 1, n + 1)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, 1:].ravel(), idx[1:, :-1].ravel()
    off = (n + 1) ** 2
    faces = [np.stack([a, b, c], 1), np.stack([a, c, d], 1),                       # top, normals +z
             np.stack([a, c, b], 1) + off, np.stack([a, d, c], 1) + off]           # bottom, normals -z
    ring = np.concatenate([idx[0, :-1], idx[:-1, -1], idx[-1, ::-1][:-1], idx[::-1, 0][:-1]])  # boundary loop
    r0, r1 = ring, np.roll(ring, -1)
    faces += [np.stack([r0, r0 + off, r1], 1), np.stack([r1, r0 + off, r1 + off], 1)]
    F = np.concatenate(faces).astype(np.int64)
    m = trimesh.Trimesh(V, F, process=False)
    if m.volume < 0:
        F = F[:, ::-1]
    return V, F


def bowl_with_bump(r=0.025, depth=0.010, bump=0.004, n=40, size=0.07, base=0.03):
    """An "eye socket": a block whose top has a spherical-ish bowl with a bump in its middle."""
    xs = np.linspace(-size / 2, size / 2, n + 1)
    X, Y = np.meshgrid(xs, xs)
    height = lambda x, y: base - depth * np.clip(1 - (x * x + y * y) / r**2, 0, None) \
        + bump * np.exp(-(x * x + y * y) / 0.006**2)  # noqa: E731
    return heightfield_solid(X, Y, height(X, Y)), height


def test_eye_socket_bowl_with_bump_ends_collision_free(cell_and_params):
    """A cut down into a concave bowl, over a bump and up again: the result is feasible (no
    collision, no gouging beyond the tolerance) and its blade stays on the surface."""
    cell, p = cell_and_params
    (V, F), height = bowl_with_bump()
    assert trimesh.Trimesh(V, F).is_watertight
    clay = Clay(V, F, 0.003)
    x = np.linspace(-0.022, 0.022, 16)
    y = np.zeros_like(x)
    z = height(x, y) + 0.0005
    h = 1e-6
    dzdx = (height(x + h, y) - height(x - h, y)) / (2 * h)
    t = np.stack([np.ones_like(x), np.zeros_like(x), dzdx], 1)
    t /= np.linalg.norm(t, axis=1, keepdims=True)
    nrm = np.stack([-dzdx, np.zeros_like(x), np.ones_like(x)], 1)
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    R = np.stack([t, np.cross(nrm, t), nrm], axis=2)
    faces = np.flatnonzero(V[F][:, :, 2].min(axis=1) > 0.015)
    # without the cut-timing term: over this bump it lifts the blade by up to 0.6 mm more, for a
    # curve the wrists can run at the window's speed (a trade the examples' fidelity measures)
    p = {**p, "cut_timing_weight": 0.0}
    res = optimise_patch(cell, cell.tools["rect-10"], [(0, np.stack([x, y, z], 1), R)], clay, faces, p,
                         label="socket")
    assert not res.failures, res.failures
    for name in ("self_m", "robot_obstacle_m", "robot_workpiece_m", "tool_obstacle_m", "free_tool_workpiece_m"):
        assert res.figures[name]["value"] >= 0.0, name
    assert res.figures["gouge_m"]["value"] >= -p["gouge_tolerance_m"]
    Xc = cell.tool_poses(res.q, "rect-10")[:, :3, 3][res.layout.segment == CUT]
    assert np.all(np.abs(Xc[:, 2] - height(Xc[:, 0], Xc[:, 1])) < 0.002)


def test_patches_in_turn_are_deterministic(cell_and_params):
    """Two patches (two halves of the slab top), optimised twice: identical results; the
    workpiece is carved after the first (its faces' stock is gone for the second)."""
    cell, p = cell_and_params
    V, F = slab()
    top = top_faces(V, F, 0.03)
    centre_x = V[F[top]].mean(axis=1)[:, 0]
    label = np.full(len(F), 1, np.int64)
    label[top[centre_x < 0]] = 0
    patch_faces = [top[centre_x < 0], top[centre_x >= 0]]
    pa, ra = straight_cut(0.0305, x0=-0.025, x1=-0.005, n=5)
    pb, rb = straight_cut(0.0305, x0=0.005, x1=0.025, n=5)
    poses = {"position": np.concatenate([pa, pb]), "rotation": np.concatenate([ra, rb]),
             "path_offsets": np.array([0, 5, 10]), "path_patch": np.array([0, 1]),
             "path_tool_name": ["rect-10", "rect-10"]}
    q = {**p, "phase1_iterations": 2, "phase2_iterations": 1}
    a = optimise_patches(cell, V, F, label, patch_faces, ["a", "b"], poses, q)
    b = optimise_patches(cell, V, F, label, patch_faces, ["a", "b"], poses, q)
    assert a.q.tobytes() == b.q.tobytes()
    assert [r["figures"] for r in a.patches] == [r["figures"] for r in b.patches]
    assert list(a.patch_id[:3]) == [0, 0, 0] and a.patch_id[-1] == 1
    assert np.allclose(a.q[0], cell.rest_q) and np.allclose(a.q[-1], cell.rest_q)
    # consecutive patches share one rest point
    assert len(a.q) == a.patches[0]["trajectory_points"] + a.patches[1]["trajectory_points"] - 1
    # turntable angles on the grid
    steps = a.q[:, -1] / cell.turntable_step
    assert np.allclose(steps, np.round(steps), atol=1e-9)


def test_roughing_paths_are_not_pulled_onto_the_target(cell_and_params):
    """A cut 3 mm above the slab top (within match_tau_m): as a roughing pass (path_offset 3 mm)
    it keeps its height (phase 1 only); as a finishing cut, surface matching pulls its blade down
    onto the top."""
    cell, p = cell_and_params
    V, F = slab()
    top = top_faces(V, F, 0.03)
    label = np.zeros(len(F), np.int64)
    P, R = straight_cut(0.033, n=7)
    poses = {"position": P, "rotation": R, "path_offsets": np.array([0, 7]), "path_patch": np.array([0]),
             "path_tool_name": ["rect-10"]}
    tool = cell.tools["rect-10"]
    heights = {}
    for offset in (0.003, 0.0):
        job = optimise_patches(cell, V, F, label, [top], ["a"], {**poses, "path_offset": np.array([offset])}, p)
        rep = job.patches[0]
        assert rep["roughing"] == (offset > 0)
        assert ("2" in [ph["phase"] for ph in rep["phases"]]) == (offset == 0)
        cut = job.segment == CUT
        X = cell.tool_poses(job.q[cut], tool)[:, :3, 3]
        heights[offset] = np.median(X[:, 2]) - 0.03
    assert abs(heights[0.003] - 0.003) < 5e-4          # the layer kept
    assert heights[0.0] < 0.0015                       # matched down towards the top


def test_loop_interior_sees_what_the_wire_misses(cell_and_params):
    """A thin finger along the cut direction passes through the loop's enclosed region while every
    wire sample stays outside it: the clay the loop sweeps is cut all the same, so the gouge
    figure must see it (interior samples), and its rows' gradient must match finite differences."""
    cell, p = cell_and_params
    tool = cell.tools["rect-10"]
    Vs, Fs = slab()
    finger = trimesh.creation.cylinder(radius=0.0015, height=0.03, sections=24)
    finger.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [0, 1, 0]))
    # ~12 mm above the top, inside the loop; off the grid's symmetry lines (no ties between facets)
    finger.apply_translation([0.0, 0.0004, 0.03 + 0.0117])
    V = np.vstack([Vs, finger.vertices])
    F = np.vstack([Fs, finger.faces + len(Vs)])
    P, R = straight_cut(0.0315, n=7)
    lay0 = build_layout([(0, P, R)], p)
    q, lay, _ = seed(cell, tool, lay0, p)
    tg = np.zeros((1, 3))
    figs = {}
    for spacing in (0.0, 0.0025):
        prob = EnergyModel(cell, tool, lay, Clay(V, F, 0.003), tg, np.ones(1), {**p, "gouge_interior_spacing_m": spacing})
        figs[spacing] = prob.planned(q).figures(q).values["gouge_m"][0]
    assert figs[0.0] > 0.0                     # the wire alone never touches the finger
    assert figs[0.0025] < -0.0005              # the enclosed region does
    # the penalties alone (the secondary terms hold their weights fixed within a step, eqs. 6-7)
    quiet = {k: 0.0 for k in ("orthogonal_weight_per_m", "smooth_weight_per_m", "joint_step_weight_per_m2",
                              "tool_step_weight_per_m2", "regularisation_weight_per_m2",
                              "turntable_hold_weight_per_rad2")}
    prob = EnergyModel(cell, tool, lay, Clay(V, F, 0.003), tg, np.ones(1), {**p, **quiet},
                       weights=Weights(0.0, 0.0)).planned(q)
    asm = prob.evaluate(q, True)[0]
    assert asm.energy["gouge"] > 0
    g = asm.grad
    h = 1e-6
    t = int(np.flatnonzero(lay.segment == CUT)[len(P) // 2])
    for j in range(cell.nq):
        e = np.zeros_like(q)
        e[t, j] = h
        fd = (prob.evaluate(q + e, False)[0].total - prob.evaluate(q - e, False)[0].total) / (2 * h)
        assert abs(fd - g[t, j]) <= 1e-4 * max(1.0, abs(g[t]).max()), (j, fd, g[t, j])


def test_free_motion_hops_over_a_wall(cell_and_params):
    """Two cuts either side of a wall (an analytic clearance: wire points crossing |y| < 6 mm must
    be above z = 0.1 m): the joint-space line between them runs through it; the free-motion plan
    lifts the tool out along its incline axis, crosses over the wall and comes down, with few points,
    instead of a straight line or the long way through the rest pose."""
    from sculpt.optimise import free_motion

    cell, p = cell_and_params
    tool = cell.tools["rect-10"]
    cuts = [(0, *straight_cut(0.0315, y=-0.02, n=5)), (1, *straight_cut(0.0315, y=0.02, n=5))]
    q, lay, _ = seed(cell, tool, build_layout(cuts, p), p)          # no clearance: straight lines
    a, b = q[lay.cuts[0][2] - 1], q[lay.cuts[1][1]]                # retract end of cut 0, approach start of cut 1
    probe = tool.samples()[[0, len(tool.samples()) // 2, -1]]

    def wall(qs):
        X = cell.tool_points(qs, tool, probe)[0]
        over = np.abs(X[..., 1]) < 0.006
        return float(np.where(over, X[..., 2] - 0.1, 0.05).min())

    assert wall(np.stack([a, b])) >= 0.0
    s = np.linspace(0.0, 1.0, 33)[:, None]
    assert wall(a + s * (b - a)) < 0.0                              # the straight line hits the wall
    way, c, stop = free_motion.plan(cell, tool, a, b, cell.rest_q, wall, p)
    assert c >= 0.0 and len(way) == 4 and stop is None              # lift, cross, descend; one table angle
    assert not any(np.allclose(w, cell.rest_q) for w in way)
    lift = cell.tool_poses(np.stack(way[1:3]), tool)[:, :3, 3] - cell.tool_poses(np.stack([a, b]), tool)[:, :3, 3]
    assert np.allclose(np.linalg.norm(lift, axis=1), p["free_lift_m"][-1], atol=1e-4)   # 20, 50 mm: not enough
    run, at = free_motion.points(cell, tool, way, p)
    assert p["free_points_min"] <= len(run) < 20 and at is None
    pts = np.vstack([a, run, b])
    dense = np.concatenate([x + s * (y - x) for x, y in zip(pts[:-1], pts[1:])])
    assert wall(dense) >= -1e-3                                     # points on the clear polyline


#: (path, first, end) of the three five-point cuts the rebuild tests lay out
PATHS3 = [(0, 0, 5), (1, 0, 5), (2, 0, 5)]


def test_rebuild_leaves_out_failing_cuts_and_plans_failing_free_runs(cell_and_params):
    """Figures that fail all along the second of three cuts and inside the free run after the third:
    that cut goes (with the names of what failed), the other cuts keep their configurations, the
    free run before the first cut is kept as it was, the two runs that changed are planned anew
    (a clearance that holds everywhere gives straight runs), and the rest poses stay. A failing
    free run that no plan clears takes the cut it leads to out."""
    from sculpt.optimise.hard import failing_points
    from sculpt.optimise.rebuild import rebuild
    from sculpt.optimise.energy import Figures

    cell, p = cell_and_params
    tool = cell.tools["rect-10"]
    cuts = [(k, *straight_cut(0.0315, y=y, n=5)) for k, y in ((0, -0.02), (1, 0.0), (2, 0.02))]
    q, lay, _ = seed(cell, tool, build_layout(cuts, p), p)
    fig = Figures(lay.T)
    (_, a0, b0), (_, a1, b1), (_, a2, b2) = lay.cuts
    fig.put("robot_obstacle_m", np.full(lay.T, 0.01), np.arange(lay.T))
    fig.put("robot_obstacle_m", np.full(b1 - a1, -0.004), np.arange(a1, b1))   # all along cut 1
    fig.put("gouge_m", np.array([-0.5 * p["gouge_tolerance_m"]]), np.array([a0 + 2]))   # within tolerance
    fig.put("free_tool_workpiece_m", np.array([-0.002]), np.array([b2 + 1]))   # the run home
    bad = failing_points(fig, p)
    assert sorted(bad) == ["free_tool_workpiece_m", "robot_obstacle_m"]        # the gouge is within tolerance
    assert np.flatnonzero(bad["robot_obstacle_m"]).tolist() == list(range(a1, b1))
    assert np.flatnonzero(bad["free_tool_workpiece_m"]).tolist() == [b2 + 1]
    q2, lay2, paths2, gone = rebuild(cell, tool, q, lay, fig, p, lambda qs: 1.0, PATHS3)
    assert gone == [((1, 0, 5), ["robot_obstacle_m"])] and paths2 == [PATHS3[0], PATHS3[2]]
    assert [k for k, _, _ in lay2.cuts] == [0, 2]
    for (_, a, b), (_, a_, b_) in zip([lay.cuts[0], lay.cuts[2]], lay2.cuts):
        assert np.array_equal(q2[a_:b_], q[a:b])
        assert np.array_equal(lay2.segment[a_:b_], lay.segment[a:b])
        assert np.array_equal(lay2.ref_rotation[a_:b_], lay.ref_rotation[a:b])
    assert np.array_equal(q2[:a0], q[:a0])                     # rest and the run to cut 0 kept
    assert np.array_equal(q2[0], q[0]) and np.array_equal(q2[-1], q[-1]) and lay2.fixed[[0, -1]].all()
    (_, _, c0), (_, c2, d2) = lay2.cuts
    for x, y, a, b in ((q2[c0 - 1], q2[c2], c0, c2), (q2[d2 - 1], q2[-1], d2, lay2.T - 1)):
        run = q2[a:b]
        assert len(run) and np.all(lay2.segment[a:b] == 0)
        t = np.linalg.norm(run - x, axis=1) / np.linalg.norm(y - x)
        np.testing.assert_allclose(run, x + t[:, None] * (y - x), atol=1e-9)   # straight: planned anew
    # a free run that fails where the planner finds no clear way either (clear only at its two
    # ends here): the cut it leads to goes, named by what failed in the run
    fig3 = Figures(lay.T)
    fig3.put("robot_obstacle_m", np.full(lay.T, 0.01), np.arange(lay.T))
    fig3.put("self_between_m", np.array([-0.002]), np.array([b0 + 1]))          # the run from cut 0 to cut 1
    ends = np.stack([q[b0 - 1], q[a1]])

    def per_config(qs):
        return np.where(np.abs(qs[:, None] - ends[None]).max(axis=2).min(axis=1) < 1e-12, 1.0, -1.0)

    def blocked(qs):
        return float(per_config(qs).min())

    blocked.per_config = per_config
    q3, lay3, paths3, gone3 = rebuild(cell, tool, q, lay, fig3, {**p, "free_search_rounds": 4}, blocked, PATHS3)
    assert gone3 == [((1, 0, 5), ["self_between_m"])]
    assert [k for k, _, _ in lay3.cuts] == [0, 2]
    # nothing failing: nothing to rebuild; every cut failing: nothing left to keep
    ok = Figures(lay.T)
    ok.put("robot_obstacle_m", np.full(lay.T, 0.01), np.arange(lay.T))
    assert rebuild(cell, tool, q, lay, ok, p, lambda qs: 1.0, PATHS3) is None
    every = np.concatenate([np.arange(a, b) for _, a, b in lay.cuts])
    ok.put("self_m", np.full(len(every), -0.01), every)
    assert rebuild(cell, tool, q, lay, ok, p, lambda qs: 1.0, PATHS3) is None


def test_failing_cut_points_drop_both_ends_of_a_failing_interval_and_the_end_of_a_failing_lead():
    """A failing cut point goes with the point after it (a between row counts at its interval's
    start); a failing approach takes the first cut point, a failing retract the last."""
    from sculpt.optimise.rebuild import failing_cut_points

    seg = np.array([INTER] * 2 + [CUT] * 6 + [INTER] * 2)
    bad = np.zeros(10, bool)
    assert not failing_cut_points(seg, bad).any()
    bad[4] = True                                      # cut point 2 (or the interval 2 -> 3)
    assert np.flatnonzero(failing_cut_points(seg, bad)).tolist() == [2, 3]
    bad[:] = False
    bad[1] = True                                      # the approach
    assert np.flatnonzero(failing_cut_points(seg, bad)).tolist() == [0]
    bad[7] = True                                      # and the last cut point (or its step onto the retract)
    assert np.flatnonzero(failing_cut_points(seg, bad)).tolist() == [0, 5]
    bad[:] = False
    bad[8] = True                                      # the retract
    assert np.flatnonzero(failing_cut_points(seg, bad)).tolist() == [5]


def test_a_cut_failing_between_two_of_its_points_is_cut_in_two_pieces(cell_and_params):
    """A twelve-point cut whose step from point 5 to point 6 fails (a wrist swinging through its
    singularity, say), between two five-point cuts: it becomes two pieces, points 0-4 and 7-11,
    instead of being left out; points 5 and 6 are reported left out with what failed. The pieces
    keep their points' configurations and their outer approach and retract; the new retract after
    point 4 and approach before point 7 lie on the lead lines of those points and their IK reaches
    them; the free run between the pieces is planned (straight, under a clearance that holds
    everywhere); the other cuts and free runs keep their points, and the masks follow them (a
    failing point of the run home stays failing in the new numbering)."""
    from sculpt.optimise.hard import failing_points
    from sculpt.optimise.rebuild import rebuild, split_failing_cuts
    from sculpt.optimise.energy import Figures

    cell, p = cell_and_params
    tool = cell.tools["rect-10"]
    cuts = [(0, *straight_cut(0.0315, y=-0.02, n=5)), (1, *straight_cut(0.0315, y=0.0, n=12)),
            (2, *straight_cut(0.0315, y=0.02, n=5))]
    paths = [(0, 0, 5), (1, 0, 12), (2, 0, 5)]
    q, lay, _ = seed(cell, tool, build_layout(cuts, p), p)
    (_, a0, b0), (_, a1, b1), (_, a2, b2) = lay.cuts
    n_in = int(p["inter_points"])
    c1 = a1 + n_in                                  # cut 1's first cut point
    fig = Figures(lay.T)
    fig.put("robot_obstacle_m", np.full(lay.T, 0.01), np.arange(lay.T))
    fig.put("self_between_m", np.array([-0.003]), np.array([c1 + 5]))
    home = lay.T - 2                                   # a free point of the run home
    fig.put("free_tool_workpiece_m", np.array([-0.002]), np.array([home]))
    masks = failing_points(fig, p)
    assert sorted(masks) == ["free_tool_workpiece_m", "self_between_m"]
    q2, lay2, masks2, paths2, left = split_failing_cuts(cell, tool, q, lay, masks, paths, p, lambda qs: 1.0)
    assert paths2 == [(0, 0, 5), (1, 0, 5), (1, 7, 12), (2, 0, 5)]
    assert left == [((1, 5, 7), ["self_between_m"])]
    assert [k for k, _, _ in lay2.cuts] == [0, 1, 1, 2]
    (_, e0, f0), (_, e1, f1), (_, e2, f2), (_, e3, f3) = lay2.cuts
    assert np.array_equal(q2[:f0], q[:b0])                     # rest, run to cut 0, cut 0
    assert np.array_equal(q2[e3:f3], q[a2:b2]) and np.array_equal(q2[-1], q[-1])
    # piece one: the old approach and points 0-4, then a new retract
    assert np.array_equal(q2[e1:e1 + n_in + 5], q[a1:c1 + 5])
    assert np.all(lay2.segment[f1 - n_in:f1] == INTER) and np.all(lay2.segment[e1 + n_in:f1 - n_in] == CUT)
    P_out, _ = lead_poses(cuts[1][1][4], cuts[1][2][4], n_in, p["inter_lift_m"], p["inter_lead_m"], into=False)
    np.testing.assert_allclose(lay2.ref_position[f1 - n_in:f1], P_out)
    np.testing.assert_allclose(cell.tool_poses(q2[f1 - n_in:f1], tool)[:, :3, 3], P_out, atol=1e-5)
    # piece two: a new approach, points 7-11 and the old retract
    P_in, _ = lead_poses(cuts[1][1][7], cuts[1][2][7], n_in, p["inter_lift_m"], p["inter_lead_m"], into=True)
    np.testing.assert_allclose(lay2.ref_position[e2:e2 + n_in], P_in)
    np.testing.assert_allclose(cell.tool_poses(q2[e2:e2 + n_in], tool)[:, :3, 3], P_in, atol=1e-5)
    assert np.array_equal(q2[e2 + n_in:f2], q[c1 + 7:b1])
    # between the pieces: planned anew, straight
    run, x, y = q2[f1:e2], q2[f1 - 1], q2[e2]
    assert len(run) and np.all(lay2.segment[f1:e2] == FREE)
    t = np.linalg.norm(run - x, axis=1) / np.linalg.norm(y - x)
    np.testing.assert_allclose(run, x + t[:, None] * (y - x), atol=1e-9)
    # the masks in the new numbering: the run home's failing point kept, the split cut clean
    assert not masks2["self_between_m"].any()
    assert np.flatnonzero(masks2["free_tool_workpiece_m"]).tolist() == [lay2.T - 2]
    # through the rebuild: the same pieces, the run home planned again
    q3, lay3, paths3, gone = rebuild(cell, tool, q, lay, fig, p, lambda qs: 1.0, paths)
    assert paths3 == paths2 and gone == left
    assert np.array_equal(q3[:e3], q2[:e3])
    # a failure all along the cut leaves nothing to split: the rebuild leaves it out whole
    fig.put("self_between_m", np.full(b1 - a1, -0.003), np.arange(a1, b1))
    _, lay4, paths4, gone4 = rebuild(cell, tool, q, lay, fig, p, lambda qs: 1.0, paths)
    assert gone4 == [((1, 0, 12), ["self_between_m"])] and paths4 == [paths[0], paths[2]]


def test_a_run_across_a_left_out_cut_that_finds_no_clear_way_leaves_out_the_next(cell_and_params):
    """Three cuts, the second failing on its own points: the run from the first cut across it to
    the third must cross a wall of the clearance on the elbow (between the first cut's end and
    the third's start, wider than the planner's edge step), which no path can; the third cut goes too (named by the planner's
    verdict: no figure failed on the free points it bridges), and the run from the first cut to
    the rest pose, clear of the wall, is planned instead (straight) and clear."""
    from sculpt.optimise.rebuild import NO_CLEAR_RUN, rebuild
    from sculpt.optimise.energy import Figures

    cell, p = cell_and_params
    tool = cell.tools["rect-10"]
    cuts = [(k, *straight_cut(0.0315, y=y, n=5)) for k, y in ((0, -0.02), (1, 0.0), (2, 0.02))]
    q, lay, _ = seed(cell, tool, build_layout(cuts, p), p)
    (_, a0, b0), (_, a1, b1), (_, a2, b2) = lay.cuts
    from sculpt.optimise.free_motion import EDGE_STEP_RAD

    x_from, x_to = q[b0 - 1, 2], q[a2, 2]
    wall = x_from + np.array([0.2, 0.8]) * (x_to - x_from)        # between the two, not towards the rest pose
    assert abs(wall[1] - wall[0]) > EDGE_STEP_RAD and (q[0, 2] - wall[0]) * (x_from - wall[0]) > 0
    lo, hi = wall.min(), wall.max()

    def per_config(qs):
        return np.where((qs[:, 2] > lo) & (qs[:, 2] < hi), -1.0, 1.0)

    def clearance(qs):
        return float(per_config(qs).min())

    clearance.per_config = per_config
    fig = Figures(lay.T)
    fig.put("robot_obstacle_m", np.full(lay.T, 0.01), np.arange(lay.T))
    fig.put("robot_obstacle_m", np.full(b1 - a1, -0.004), np.arange(a1, b1))   # all along cut 1
    q2, lay2, paths2, gone = rebuild(cell, tool, q, lay, fig, {**p, "free_search_rounds": 4}, clearance, PATHS3)
    assert gone == [((1, 0, 5), ["robot_obstacle_m"]), ((2, 0, 5), [NO_CLEAR_RUN])] and paths2 == PATHS3[:1]
    assert [k for k, _, _ in lay2.cuts] == [0]
    (_, c0, d0), = lay2.cuts
    assert np.array_equal(q2[c0:d0], q[a0:b0])
    assert per_config(q2[d0:]).min() == 1.0                      # the new run home is clear
    run = q2[d0:-1]
    x, y = q2[d0 - 1], q2[-1]
    t = np.linalg.norm(run - x, axis=1) / np.linalg.norm(y - x)
    np.testing.assert_allclose(run, x + t[:, None] * (y - x), atol=1e-9)


def test_interpolation_error_is_a_constraint_on_engaged_steps(cell_and_params):
    """Eq. 8 as a penalty: a joint step between two cut points whose interpolation error
    r~ (1 - cos(beta / 2)) exceeds interpolation_error_m is penalised (the figure reports it), a
    free-motion step of the same size is not; the term's gradient matches finite differences."""
    cell, p = cell_and_params
    prob, q, lay = _tiny_problem(cell, p)
    cut = np.flatnonzero(lay.segment == CUT)
    t = int(cut[len(cut) // 2])
    q = q.copy()
    q[t, 0] += 0.1                              # base joint: 0.9 (1 - cos 0.05) = 1.1 mm > 0.5 mm
    prob = prob.planned(q)
    asm, fig = prob.evaluate(q, True, figures=True)
    assert asm.energy["interpolation"] > 0
    beta = np.abs(q[[t, t + 1], 0] - q[[t - 1, t], 0])
    assert -fig.values["neg_largest_interpolation_error_m"][0] == pytest.approx(
        prob.radius[0] * (1 - np.cos(0.5 * beta.max())), rel=1e-9)
    h = 1e-6
    only = EnergyModel(cell, cell.tools["rect-10"], lay, prob.clay, prob.targets, prob.target_w,
                        {**p, "constraint_weight_per_m2": 1.0, "joint_step_weight_per_m2": 0.0,
                         "tool_step_weight_per_m2": 0.0, "regularisation_weight_per_m2": 0.0,
                         "orthogonal_weight_per_m": 0.0, "smooth_weight_per_m": 0.0,
                         "turntable_hold_weight_per_rad2": 0.0, "joint_limit_weight_per_rad2": 0.0,
                         "cut_timing_weight": 0.0},
                       weights=Weights(0.0, 0.0)).planned(q)
    g = only.evaluate(q, True)[0].grad
    for tt in (t - 1, t):
        e = np.zeros_like(q)
        e[tt, 0] = h
        # the whole of this energy: the gouge rows at the cut's points are in it too
        E = [only.evaluate(q + s * e, False)[0].total for s in (1, -1)]
        assert (E[0] - E[1]) / (2 * h) == pytest.approx(g[tt, 0], rel=1e-5, abs=1e-12)
    free = np.flatnonzero(lay.segment == 0)
    q2 = q.copy()
    q2[t, 0] -= 0.1
    q2[free[1], 0] += 0.1
    assert prob.evaluate(q2, False)[0].energy.get("interpolation", 0.0) == 0.0


def test_energy_is_the_same_when_every_clay_distance_is_exact(cell_and_params):
    """The energy asks the clay for exact distances only where a row may be active (a margin
    from it) and takes lower bounds elsewhere: its value, gradient and Gauss-Newton Hessian are
    those of the same evaluation with every distance within 5 cm exact, and they stay so along
    a few steps (the keyed caches' bounds carried from one evaluation to the next)."""
    cell, p = cell_and_params
    p = {**p, "clearance_margin_m": 0.03, "free_workpiece_margin_m": 0.06}
    prob, q, lay = _tiny_problem(cell, p, dip=0.004)
    ref, _, _ = _tiny_problem(cell, p, dip=0.004)
    for pr in (prob, ref):
        pr.clay.carve(np.arange(len(pr.clay.carved)))      # W = T: no stock to hide the target's rows
    query = ref.clay.query
    ref.clay.query = lambda P, cutoff, key=None: query(P, np.maximum(np.asarray(cutoff, float), 0.05), key)
    rng = np.random.default_rng(3)
    q = q + 0.003 * rng.standard_normal(q.shape)
    for i in range(4):
        q = q + 2e-5 * rng.standard_normal(q.shape)       # small steps: the caches' bounds hold
        if i == 0:                                         # one plan for the steps, from the first
            prob, ref = (pr.with_weights(Weights(0.3, 1.0)).planned(q) for pr in (prob, ref))
        a, b = prob.evaluate(q, True)[0], ref.evaluate(q, True)[0]
        assert {k for k, v in a.energy.items() if v > 0} >= {"gouge", "free_workpiece", "match"}
        assert a.energy == pytest.approx(b.energy, rel=1e-12, abs=1e-15)
        np.testing.assert_allclose(a.grad, b.grad, rtol=1e-10, atol=1e-12 * np.abs(b.grad).max())
        np.testing.assert_allclose(a.HB, b.HB, rtol=1e-10, atol=1e-12 * np.abs(b.HB).max())


def test_relief_clay_is_continuous_below_its_box():
    """An open relief sheet: under it is its block, so the signed distance stays negative and
    continuous as a point sinks through the box's bottom plane; beside the box it is outside."""
    from sculpt.geometry.mesh import height_field_mesh

    x = np.linspace(-0.03, 0.03, 31)
    X, Y = np.meshgrid(x, x, indexing="ij")
    V, F = height_field_mesh(X, Y, 0.02 + 0.004 * np.cos(60 * X) * np.cos(60 * Y))
    n = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    if n[:, 2].sum() < 0:
        F = F[:, ::-1]                                                   # faces up: the clay is below
    clay = Clay(V, F, 0.0)
    lo = V[:, 2].min()
    z = lo + np.linspace(-0.004, 0.004, 81)
    P = np.stack([np.full_like(z, 0.0005), np.full_like(z, 0.0003), z], axis=1)
    dT = clay.query(P, 1.0)[0]
    assert np.all(dT[z < lo] < 0)
    assert np.abs(np.diff(dT)).max() <= np.abs(np.diff(z)).max() + 1e-12     # 1-Lipschitz: no jump
    beside = clay.query(np.array([[0.04, 0.0, lo - 0.002]]), 1.0)[0]
    assert beside[0] > 0
    # far under the box the box distance is no lower bound (the sign stays negative): a small
    # cutoff still answers exactly, and a keyed cache does not carry a wrong bound on
    deep = P - [0.0, 0.0, 0.02]
    ref = clay.query(deep, 1.0)[0]
    assert np.all(ref < -0.015)
    for key in (None, "k", "k"):
        dT, _, _, _, exact = clay.query(deep + (1e-4 if key else 0.0), 0.005, key=key)
        assert exact.all() and np.all(dT < -0.015)


def test_workpiece_distance_is_continuous_where_carving_stopped():
    """The slab's top, half of it carved: d_W is the top offset by the stock over the uncut half
    and the top itself over the carved half (analytic), with no jump between (the old rule by the
    closest face jumped by the stock there), and its gradient is that of finite differences."""
    V, F = slab(subdivide=4)
    s = 0.003
    clay = Clay(V, F, s)
    centre = V[F].mean(axis=1)
    top = top_faces(V, F, 0.03)
    clay.carve(top[centre[top, 0] < 0])
    x = np.linspace(-0.02, 0.02, 401)
    P = np.stack([x, np.full_like(x, 0.003), np.full_like(x, 0.032)], axis=1)   # 2 mm above the top
    dT, dW, gT, gW, _ = clay.query(P, 1.0)
    assert np.allclose(dT, 0.002)
    # analytic: over the carved half the stock falls off with (distance to the uncut half) - height
    ramp = np.clip((np.hypot(np.minimum(x, 0.0), 0.002) - 0.002) / s, 0.0, 1.0)
    assert np.allclose(dW, 0.002 - s * (1.0 - (3.0 - 2.0 * ramp) * ramp**2), atol=1e-12)
    assert np.allclose(dW[x < -0.005], 0.002)                 # carved: the target itself
    assert np.allclose(dW[x > 0], 0.002 - s)                  # uncut: the offset target
    assert np.abs(np.diff(dW)).max() < 4.0 * np.diff(x).max()     # Lipschitz across the ramp
    h = 1e-7
    for axis in range(3):
        e = np.zeros(3)
        e[axis] = h
        fd = (clay.query(P + e, 1.0)[1] - clay.query(P - e, 1.0)[1]) / (2 * h)
        assert np.allclose(fd, gW[:, axis], atol=1e-5), axis
    # nothing carved, everything carved: the offset target and the target
    assert np.allclose(Clay(V, F, s).query(P, 1.0)[1], 0.002 - s)
    full = Clay(V, F, s)
    full.carve(np.arange(len(F)))
    assert np.allclose(full.query(P, 1.0)[1], 0.002)


def test_clay_query_repeats_its_answer_and_forgets_it_when_carving():
    """A keyed query of the same points and cutoff gives the last answer again (the solver's
    value-then-derivatives evaluation of one step), read-only; other points, another cutoff or
    a carve get a fresh one, equal to what a new Clay says."""
    V, F = slab(subdivide=3)
    s = 0.003
    P = np.random.default_rng(5).uniform([-0.04, -0.04, -0.01], [0.04, 0.04, 0.05], (500, 3))
    clay = Clay(V, F, s)
    first = clay.query(P, 0.01, key="k")
    again = clay.query(P.copy(), 0.01, key="k")
    assert all(a is b for a, b in zip(first, again))
    with pytest.raises(ValueError):
        again[0][0] = 1.0
    for out in (clay.query(P, 0.02, key="k"), clay.query(P + 1e-6, 0.01, key="k")):
        assert out[0] is not first[0]
    ref = Clay(V, F, s).query(P + 1e-6, 0.01)
    out = clay.query(P + 1e-6, 0.01, key="k")
    both = out[4] & ref[4]                # exact in both (the key's bounds may skip far points)
    assert both.sum() > 100
    for a, b in zip(out[:4], ref[:4]):
        np.testing.assert_array_equal(a[both], b[both])
    clay.carve(top_faces(V, F, 0.03))
    carved = clay.query(P, 0.01, key="k")
    fresh = Clay(V, F, s)
    fresh.carve(top_faces(V, F, 0.03))
    np.testing.assert_array_equal(carved[1], fresh.query(P, 0.01)[1])
    assert not np.array_equal(carved[1], first[1])


def test_quantised_turntable_keeps_the_tool_on_the_workpiece(cell_and_params):
    """Rounding the turntable to its 1.8 deg grid turns the clay under the tool; the arm takes
    the tool back: every TCP pose relative to the workpiece is the one before (to 1e-9 m and
    rad), the turntable is on the grid, the rest poses are untouched; without the arm's
    correction the tool would be off by millimetres."""
    from scipy.spatial.transform import Rotation

    from sculpt.optimise.turntable import quantise_turntable

    cell, p = cell_and_params
    tool = cell.tools["rect-10"]
    prob, q, lay = _tiny_problem(cell, p)
    q = q.copy()
    q[~lay.fixed, -1] += 0.37 * cell.turntable_step + 0.004 * np.sin(np.arange((~lay.fixed).sum()))
    before = cell.tool_poses(q, tool)
    qq, _ = quantise_turntable(cell, q, lay, tool)
    steps = qq[:, -1] / cell.turntable_step
    assert np.allclose(steps, np.round(steps), atol=1e-9)
    plain_q, _ = quantise_turntable(cell, q, lay)
    assert np.array_equal(qq[lay.fixed], plain_q[lay.fixed])
    after = cell.tool_poses(qq, tool)
    assert np.abs(after[:, :3, 3] - before[:, :3, 3]).max() < 1e-9
    rot = Rotation.from_matrix(after[:, :3, :3] @ np.swapaxes(before[:, :3, :3], 1, 2)).magnitude()
    assert rot.max() < 1e-9
    plain = cell.tool_poses(plain_q, tool)
    assert np.abs(plain[:, :3, 3] - before[:, :3, 3]).max() > 1e-3


def test_free_motion_search_goes_round_what_blocks_every_candidate():
    """The joint-space search (RRT-connect) in a plane with a disc in the way: its path is clear
    along every edge (checked here 20 times as densely), shorter than the tree it came from
    (greedy shortcut), goes round the disc, and is the same path for the same ends."""
    from sculpt.optimise import free_motion

    def clearance(X):                      # clear outside a disc of radius 0.5 at the origin
        return float((np.linalg.norm(X, axis=1) - 0.5).min())

    clearance.per_config = lambda X: np.linalg.norm(X, axis=1) - 0.5
    a, b = np.array([-1.0, 0.0]), np.array([1.0, 0.0])
    assert free_motion.edge_clearances(clearance, a[None], b[None], 0.05)[0] < 0      # straight: through it

    def clear_edges(A, B):
        return free_motion.edge_clearances(clearance, A, B, 0.05) >= 0.0

    lo, hi = np.array([-1.5, -1.5]), np.array([1.5, 1.5])
    ways = [free_motion.connect(a, b, clear_edges, lo, hi, np.random.default_rng(7), rounds=60, step=0.3)[0]
            for _ in range(2)]
    way = ways[0]
    assert way is not None and np.array_equal(np.array(way), np.array(ways[1]))
    assert np.array_equal(way[0], a) and np.array_equal(way[-1], b) and 3 <= len(way) <= 8
    W = np.array(way)
    s = np.linspace(0.0, 1.0, 400)[:, None]
    dense = np.concatenate([x + s * (y - x) for x, y in zip(W[:-1], W[1:])])
    assert clearance(dense) >= -1e-3
    # what a straight edge reaches is one edge after shortening
    assert len(free_motion.shortcut([a, np.array([-1.0, 1.0]), np.array([0.0, 1.2]), np.array([1.0, 1.2])],
                                    clear_edges)) == 2
    # per-edge least clearance against a dense evaluation of each edge
    A = np.array([[-1.0, 0.6], [-1.0, -1.0]])
    B = np.array([[1.0, 0.6], [0.2, 1.0]])
    got = free_motion.edge_clearances(clearance, A, B, 0.01)
    want = [clearance(x + s * (y - x)) for x, y in zip(A, B)]
    assert np.allclose(got, want, atol=2e-4)


def test_a_candidate_is_checked_at_most_an_edge_step_apart():
    """held_clearance on a long straight segment (3 rad in one joint) finds a dip of clearance
    narrower than the 0.19 rad that 17 samples would leave between two: the least clearance it
    reports lies between the analytic least (-0.03) and 0."""
    from types import SimpleNamespace

    from sculpt.optimise import free_motion

    centre, width = 1.40625, 0.04      # clear except within 0.03 rad of joint 0 = 1.40625, mid-way between two of 17

    def per_config(X):
        return np.minimum(0.05, np.abs(X[:, 0] - centre) - 0.5 * width - 0.01)

    def clearance(X):
        return float(per_config(X).min())

    clearance.per_config = per_config
    cell = SimpleNamespace(has_turntable=False)
    way = [np.zeros(2), np.array([3.0, 0.0])]
    assert per_config(np.linspace(0.0, 3.0, free_motion.CHECK_SAMPLES)[:, None] * [1.0, 0.0]).min() > 0
    c, stop = free_motion.held_clearance(cell, clearance, way)
    assert stop is None
    assert -0.03 - 1e-12 <= c < 0.0


def _two_cuts_on_two_table_angles(cell, p, stock=0.003):
    """Two straight cuts over a slab (workpiece W: the slab grown by ``stock``), seeded on straight
    free runs, then the second cut and the run after it turned 0.5 rad on the table: (tool, clay,
    q, layout), the layout without stops."""
    tool = cell.tools["rect-10"]
    V, F = slab()
    clay = Clay(V, F, stock)
    cuts = [(0, *straight_cut(0.031, y=-0.01, n=7)), (1, *straight_cut(0.031, y=0.01, n=7))]
    q, lay, _ = seed(cell, tool, build_layout(cuts, p), p)
    q = q.copy()
    q[lay.cuts[1][1]:-1, -1] += 0.5
    return tool, clay, q, lay


def test_the_table_turns_where_the_free_run_is_clearest(cell_and_params):
    """turn_stops: one stop in each free run whose ends have different turntable angles, none in
    the others, at a point whose wire stays (within 1 mm) as far from the workpiece W over the
    turn, the arm held there, as at any point of its run; W of a slab is the box grown by the
    stock, so the distance is the analytic distance to the box less the stock."""
    from sculpt.optimise.free_motion import turn_stops

    cell, p = cell_and_params
    s = 0.003
    tool, clay, q, lay = _two_cuts_on_two_table_angles(cell, p, s)
    stop = turn_stops(cell, tool, clay, q, lay)
    lo, hi = np.array([-0.03, -0.03, 0.0]), np.array([0.03, 0.03, 0.03])

    def swept(qs, a0, a1):
        out = []
        for x in qs:
            Q = np.repeat(x[None], 91, axis=0)
            Q[:, -1] = np.linspace(a0, a1, 91)
            X = cell.tool_positions(Q, tool, tool.samples())
            out.append((np.linalg.norm(np.maximum(np.maximum(lo - X, X - hi), 0.0), axis=-1) - s).min())
        return np.array(out)

    firsts = [1] + [b for _, _, b in lay.cuts]
    ends = [a for _, a, _ in lay.cuts] + [lay.T - 1]
    turning = 0
    for a, b in zip(firsts, ends):
        here = np.flatnonzero(stop[a:b])
        if abs(q[b, -1] - q[a - 1, -1]) > 1e-9:
            turning += 1
            assert len(here) == 1
            d = swept(q[a:b], q[a - 1, -1], q[b, -1])
            assert d[here[0]] >= d.max() - 1e-3
        else:
            assert len(here) == 0
    assert turning >= 2 and stop.sum() == turning
    assert not stop[lay.segment != 0].any()
    assert not turn_stops(cell, tool, clay, np.where(np.arange(cell.nq) == cell.nq - 1, 0.0, q), lay).any()


def test_the_turn_at_a_stop_is_kept_clear_and_its_gradient_is_exact(cell_and_params):
    """The wire and the handle while the table turns at a stop (arm held, table between the angles
    before and after the stop's free run, fixed from q_turns): its penalty's gradient against central
    differences at the stop's arm joints, zero at every other entry; the figure names the turn's
    least clearance, which is what the configurations of the turn measure."""
    from sculpt.core.trajectory import turn_configurations
    from sculpt.optimise.free_motion import turn_stops

    cell, p = cell_and_params
    p = {**p, "free_workpiece_margin_m": 0.05}          # a wide margin: the turn's rows are active
    tool, clay, q, lay = _two_cuts_on_two_table_angles(cell, p)
    lay.stop = turn_stops(cell, tool, clay, q, lay)
    t = int(np.flatnonzero(lay.stop[:lay.cuts[1][1]])[-1])      # the stop between the cuts
    tg = np.zeros((1, 3))
    with_turns = EnergyModel(cell, tool, lay, clay, tg, np.ones(1), p, q_turns=q).planned(q)
    without = EnergyModel(cell, tool, lay, clay, tg, np.ones(1), p).planned(q)
    assert with_turns.turns and not without.turns

    def turn_energy(x, D=False):
        return with_turns.evaluate(x, D)[0], without.evaluate(x, D)[0]

    a, b = turn_energy(q, True)
    assert a.energy["free_workpiece"] > b.energy["free_workpiece"]
    g = a.grad - b.grad
    others = np.ones_like(g, bool)
    others[t, :-1] = False
    assert np.abs(g[others]).max() <= 1e-9 * max(1.0, np.abs(g).max())
    h = 1e-6
    for j in range(cell.nq - 1):
        e = np.zeros_like(q)
        e[t, j] = h
        fp, fm = turn_energy(q + e), turn_energy(q - e)
        fd = ((fp[0].total - fp[1].total) - (fm[0].total - fm[1].total)) / (2 * h)
        assert abs(fd - g[t, j]) <= 1e-4 * max(1.0, abs(g[t]).max()), (j, fd, g[t, j])
    fig = with_turns.figures(q)
    Q, _ = turn_configurations(q, with_turns.turns)
    X = cell.tool_positions(Q, tool, tool.samples())
    H = cell.tool_positions(Q, tool, tool.handle_spheres()[:, :3])
    wire = clay.query(X.reshape(-1, 3), 1.0)[1].min() - 0.5 * tool.wire_diameter        # the wire's surface
    handle = (clay.query(H.reshape(-1, 3), 1.0)[1].reshape(len(Q), -1) - tool.handle_spheres()[:, 3]).min()
    assert fig.values["turn_tool_workpiece_m"][0] == pytest.approx(min(wire, handle), abs=1e-9)


def test_the_tables_turn_at_a_stop_is_no_joint_step(cell_and_params):
    """Two cuts on two table angles, the table turning at the stop between them: turning it 0.3
    rad further (every point from the stop on) leaves the joint-step energy (eq. 9) as it is, while
    the same change on an arm joint raises it; before, each stop's turn added a constant the
    solver could not lower (1.5e3 on the head's chin)."""
    from sculpt.optimise.free_motion import hold_table, turn_stops

    cell, p = cell_and_params
    tool, clay, q, lay = _two_cuts_on_two_table_angles(cell, p)
    lay.stop = turn_stops(cell, tool, clay, q, lay)
    q = hold_table(q, lay)
    t = int(np.flatnonzero(lay.stop[:lay.cuts[1][1]])[-1])
    prob = EnergyModel(cell, tool, lay, clay, np.zeros((1, 3)), np.ones(1), p, q_turns=q).planned(q)
    assert abs(q[t, -1] - q[t - 1, -1]) > 0.1                    # the table turns there

    def joint_step(x):
        return prob.evaluate(x, False)[0].energy["joint_step"]

    table, arm = q.copy(), q.copy()
    table[t:, -1] += 0.3
    arm[t:, 0] += 0.3
    assert joint_step(table) == pytest.approx(joint_step(q), rel=1e-12, abs=1e-12)
    assert joint_step(arm) > joint_step(q) + 1e-6


def test_a_free_run_turns_the_table_only_at_its_stop(cell_and_params):
    """Between two ends on different table angles the planner holds the table: on the first
    end's angle up to a stop, on the second's after, turning it at the stop with the arm at rest.
    Against a clearance clear on the first angle only over the first 70 % of the straight line,
    on the second only over the last 70 %, and while turning only within 6 % of its middle, the
    straight line is kept with its stop in that middle; its points hold the table that way
    (the stop on the new angle); and hold_table puts a run's table back so."""
    from types import SimpleNamespace as NS

    from sculpt.optimise import free_motion

    cell, p = cell_and_params
    p = {**p, "free_search_rounds": 0}
    tool = cell.tools["rect-10"]
    cuts = [(0, *straight_cut(0.0315, y=-0.02, n=5)), (1, *straight_cut(0.0315, y=0.02, n=5))]
    q, lay, _ = seed(cell, tool, build_layout(cuts, p), p)
    a, b = q[lay.cuts[0][2] - 1].copy(), q[lay.cuts[1][1]].copy()
    b[-1] = a[-1] + 0.5
    a0, a1 = a[-1], b[-1]
    d = b[:6] - a[:6]

    def per_config(X):
        u = (X[:, :6] - a[:6]) @ d / (d @ d)
        on0, on1 = np.isclose(X[:, -1], a0, atol=1e-12), np.isclose(X[:, -1], a1, atol=1e-12)
        ok = np.where(on0, u < 0.7, np.where(on1, u > 0.3, np.abs(u - 0.5) < 0.06))
        return np.where(ok, 1.0, -1.0)

    def clearance(X):
        return float(per_config(X).min())

    clearance.per_config = per_config
    way, c, stop = free_motion.plan(cell, tool, a, b, cell.rest_q, clearance, p)
    assert c == 1.0 and len(way) == 3 and stop == 1
    assert abs((way[1][:6] - a[:6]) @ d / (d @ d) - 0.5) < 0.06
    assert way[0][-1] == a0 and way[1][-1] == a1 and way[2][-1] == a1
    run, at = free_motion.points(cell, tool, way, p, stop)
    assert np.array_equal(run[at], way[1])
    assert np.all(run[:at, -1] == a0) and np.all(run[at:, -1] == a1)
    assert per_config(np.vstack([a, run, b])).min() == 1.0
    # the whole run interpolated, the table turning along it, would not be clear
    s = np.linspace(0.0, 1.0, 33)[:, None]
    assert clearance(a + s * (b - a)) < 0
    # hold_table: a run's table back on the schedule of its stop
    T = len(run) + 2
    layout = NS(cuts=[(0, 0, 1), (1, T - 1, T)], T=T, stop=np.r_[False, np.arange(len(run)) == at, False])
    qq = np.vstack([a, run, b])
    qq[1:-1, -1] = 0.123
    held = free_motion.hold_table(qq, layout)
    assert np.array_equal(held, np.vstack([a, run, b]))


def test_between_points_a_piece_ends_at_its_stop_on_the_old_table_angle(cell_and_params):
    """A free run with a stop, the table held on each side: the configurations between points
    of the piece that ends at the stop are those of retime's joint curve through that piece with
    the stop on the old table angle (retime times it so), and the whole energy's gradient (every
    entry that is a variable: the arm joints, the table on inter and cut points) agrees with
    central differences there."""
    from sculpt.core.joint_path import split_pieces
    from sculpt.optimise.free_motion import hold_table, turn_stops
    from sculpt.retime import JointPath

    cell, p = cell_and_params
    p = {**p, "free_workpiece_margin_m": 0.05, "swept_samples": 1, "between_spacing_m": 0.0}
    tool, clay, q, lay = _two_cuts_on_two_table_angles(cell, p)
    lay.stop = turn_stops(cell, tool, clay, q, lay)
    q = hold_table(q, lay)
    t = int(np.flatnonzero(lay.stop[:lay.cuts[1][1]])[-1])
    assert q[t, -1] != q[t - 1, -1]
    tg = np.random.default_rng(0).uniform([-0.02, -0.006, 0.03], [0.02, 0.006, 0.03], (60, 3))
    prob = EnergyModel(cell, tool, lay, clay, tg, np.full(60, 1 / 60), p, q_turns=q,
                       weights=Weights(0.3, 1.0)).planned(q)
    start, idx, coef, _, values = prob.stencils(q, derivatives=False)
    qb = np.einsum("mk,mkj->mj", coef, values)
    zeros = np.zeros(lay.T, np.int64)
    pc = [x for x in split_pieces(lay.segment, lay.cut_id, zeros, zeros, lay.stop) if x.last == t][0]
    q_piece = q[pc.first: pc.last + 1].copy()
    q_piece[-1, -1] = q_piece[-2, -1]
    path = JointPath(q_piece)
    s = 0.5 * (path.s_waypoints[:-1] + path.s_waypoints[1:])
    rows = np.flatnonzero((start >= pc.first) & (start < pc.last))
    order = np.argsort(start[rows], kind="stable")
    assert np.abs(qb[rows[order]] - path(s)).max() < 1e-9
    assert np.abs(qb[rows, -1] - q[t - 1, -1]).max() < 1e-12               # the table stays till the stop
    # the gradient, with the rows of that piece active
    rng = np.random.default_rng(4)
    x = q + 0.005 * rng.standard_normal(q.shape) * np.r_[np.ones(cell.nq - 1), 0.0]
    asm = prob.evaluate(x, True)[0]
    g = asm.grad
    h = 1e-6
    variable = np.ones_like(q, bool)
    variable[lay.segment == 0, -1] = False
    entries = [(int(r), j) for r in range(max(pc.first, t - 3), min(lay.T, t + 2)) for j in range(cell.nq)
               if variable[r, j]] + [(int(pc.first) - 1, cell.nq - 1)]
    for r, j in entries:
        e = np.zeros_like(q)
        e[r, j] = h
        fd = (prob.evaluate(x + e, False)[0].total - prob.evaluate(x - e, False)[0].total) / (2 * h)
        assert abs(fd - g[r, j]) <= 2e-4 * max(1.0, abs(g).max()), (r, j, fd, g[r, j])
    v = rng.standard_normal(q.shape) * h * variable
    fd = (prob.evaluate(x + v, False)[0].total - prob.evaluate(x - v, False)[0].total) / 2
    assert abs(fd - np.sum(g * v)) <= 1e-4 * abs(g).max() * np.abs(v).sum()


@pytest.mark.parametrize("kind", ["free", "approach", "cut"])
def test_the_robot_is_checked_between_points_off_the_cuts(tmp_path, kind):
    """A small ball put where a robot sphere passes halfway along a step swung round the base (of
    free motion, of the approach, or of a cut: a wrist flip between two cut points swings the arm
    as free motion does), clear of both its ends: the points' figure stays clear, the figure
    between points names the ball (the ball's analytic distance to the spheres at the
    between-point configurations off the cuts and on the cut steps that turn a joint more than
    BETWEEN_JOINT_STEP_RAD), and the rows' gradient agrees with central differences at the
    step's stencil points."""
    from sculpt.optimise.energy import BETWEEN_JOINT_STEP_RAD

    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    cell, p = make_cell(tmp_path / "a")
    p = {**p, "swept_samples": 1}
    prob, q, lay = _tiny_problem(cell, p)
    if kind == "free":
        first = np.flatnonzero(lay.segment == 0)
        t = int(first[(first > 2) & (first < lay.cuts[0][1] - 2)][0])
    elif kind == "approach":                               # the approach's last point, before the cut
        t = int(lay.cuts[0][1]) + int(p["inter_points"]) - 1
        assert lay.segment[t - 1] == lay.segment[t] == 1 and lay.segment[t + 1] == 2
    else:                                                  # a cut point between two cut points
        t = int(lay.cuts[0][1]) + int(p["inter_points"]) + 1
        assert lay.segment[t - 1] == lay.segment[t] == lay.segment[t + 1] == 2
    q = q.copy()
    q[t, 0] += 0.4                                         # a free point swung round the base
    prob = prob.planned(q)
    start, idx, coef, _, values = prob.stencils(q, derivatives=False)
    qb = np.einsum("mk,mkj->mj", coef, values)
    best = None
    for m_ in np.flatnonzero(np.isin(start, [t - 1, t])):          # configurations inside the two swung steps
        C, radii, _ = cell.sphere_centres(np.stack([q[start[m_]], qb[m_], q[start[m_] + 1]]))
        far = np.minimum(np.linalg.norm(C[1] - C[0], axis=1), np.linalg.norm(C[1] - C[2], axis=1)) - radii
        if best is None or far.max() > best[0]:
            best = (far.max(), int(m_), int(np.argmax(far)), C, radii)
    _, m, k, C, radii = best
    ball_r = 0.01
    where = C[1, k]
    assert min(np.linalg.norm(C[0, k] - where), np.linalg.norm(C[2, k] - where)) > radii[k] + ball_r + 0.02
    ball = {"name": "ball", "kind": "sphere", "size_m": [ball_r], "pose": {"xyz_m": where.tolist()}}
    cell_b, p_b = make_cell(tmp_path / "b", obstacles=[ball])
    p_b = {**p_b, "swept_samples": 1}
    prob_b, _, _ = _tiny_problem(cell_b, p_b)
    prob_b = prob_b.planned(q)
    fig = prob_b.figures(q)
    at_points = fig.values["robot_obstacle_m"][0]
    between = fig.values["robot_obstacle_between_m"][0]
    # the oracle: every sphere at every between-point configuration off the cuts (free motion,
    # approach, retract) against the ball
    swung = np.abs(q[start + 1, :6] - q[start, :6]).max(axis=1) > BETWEEN_JOINT_STEP_RAD
    off = (lay.segment[start] != 2) | (lay.segment[start + 1] != 2) | swung
    Cb, rb, _ = cell_b.sphere_centres(qb[off])
    ball_d = (np.linalg.norm(Cb - where, axis=2) - rb - ball_r).min()
    assert at_points > 0 > ball_d
    assert between == pytest.approx(ball_d, abs=1e-9)
    # the gradient of the rows between points: the energy with the ball against central differences
    asm = prob_b.evaluate(q, True)[0]
    g = asm.grad
    h = 1e-6
    rows = sorted(set(idx[m].tolist()))
    for t in rows:
        for j in range(cell.nq - 1):
            e = np.zeros_like(q)
            e[t, j] = h
            fd = (prob_b.evaluate(q + e, False)[0].total - prob_b.evaluate(q - e, False)[0].total) / (2 * h)
            assert abs(fd - g[t, j]) <= 2e-4 * max(1.0, abs(g).max()), (t, j, fd, g[t, j])


def test_each_joint_takes_the_turn_of_least_travel_over_the_job(cell_and_params):
    """A wrist joint whose first run turns it from -3 to -6 rad and whose second starts near
    where that one ends: taking each run's turn nearest the run before (from the rest pose at 0)
    leaves the wrist near -2 pi, 5.6 rad from the rest pose it must return to; the least travel
    over the job takes both runs a turn higher (3.28 + 0.2 + 0.68 rad against 3 + 0.2 + 5.6).
    A run already on its best turn, and every other joint, stay as they are."""
    from sculpt.optimise.turns import least_travel_turns

    cell, _ = cell_and_params
    rest = np.zeros(cell.nq)
    a = np.zeros((5, cell.nq))
    b = np.zeros((4, cell.nq))
    a[:, 4] = np.linspace(-3.0, -6.0, 5)
    b[:, 4] = np.linspace(-5.8, -5.6, 4)
    a[:, 0], b[:, 0] = 0.3, 0.4
    out = least_travel_turns(cell, [a, b], rest)
    assert np.allclose(out[0][:, 4], a[:, 4] + 2 * np.pi) and np.allclose(out[1][:, 4], b[:, 4] + 2 * np.pi)
    for r, o in zip((a, b), out):
        assert np.array_equal(np.delete(o, 4, axis=1), np.delete(r, 4, axis=1))

    def travel(runs):
        pts = [rest] + [x for r in runs for x in (r[0], r[-1])] + [rest]
        return sum(abs(p[4] - q_[4]) for p, q_ in zip(pts[1::2], pts[0::2]))

    assert travel(out) == pytest.approx(3.28319 + 0.2 + 0.68319, abs=1e-4)
    assert travel([a, b]) == pytest.approx(3.0 + 0.2 + 5.6)
    again = least_travel_turns(cell, out, rest)
    assert all(np.array_equal(x, y) for x, y in zip(again, out))


def test_the_turntable_takes_the_turn_that_keeps_its_limits_margin(cell_and_params):
    """Two cuts with the table at -360 deg (its lower limit) and -315 deg, the rest pose's table at
    -180 deg: the least travel alone keeps -360 (180 + 45 + 135 deg, against 180 + 45 + 225 deg a
    turn higher), where the limits' margin cannot be had; with the margin the first cut takes the
    table at 0 deg and the second at 45 deg, the least travel of the turns that keep it."""
    from sculpt.optimise.turns import least_travel_turns

    cell, p = cell_and_params
    assert cell.has_turntable and np.isclose(cell.lower[-1], -2 * np.pi)
    rest = np.zeros(cell.nq)
    rest[-1] = -np.pi
    a, b = np.zeros((3, cell.nq)), np.zeros((2, cell.nq))
    a[:, -1], b[:, -1] = -2 * np.pi, -7 * np.pi / 4
    plain = least_travel_turns(cell, [a, b], rest)
    assert np.allclose(plain[0][:, -1], -2 * np.pi) and np.allclose(plain[1][:, -1], -7 * np.pi / 4)
    out = least_travel_turns(cell, [a, b], rest, p["joint_limit_margin_rad"])
    assert np.allclose(out[0][:, -1], 0.0) and np.allclose(out[1][:, -1], np.pi / 4)
    for r, o in zip((a, b), out):
        assert np.array_equal(o[:, :-1], r[:, :-1])


def test_the_target_distance_is_continuous_under_an_open_base():
    """A ball cut off below its equator (the rim's faces slope inwards, as under a chin) standing
    on a block: along a line 4 mm under the rim, from outside the block into it, the signed
    distance passes through zero at the block's wall and never jumps. Left open, the sign came
    from a rim face seen edge-on and flipped 4 mm from the surface, where the point crossed
    that face's plane."""
    m = trimesh.creation.uv_sphere(radius=0.03, count=[32, 32])
    keep = m.triangles_center[:, 2] > -0.015
    V, F = m.vertices, m.faces[keep]
    used = np.unique(F)
    remap = np.full(len(V), -1)
    remap[used] = np.arange(len(used))
    V, F = V[used] + [0.0, 0.0, 0.06], remap[F]
    rim = V[np.isin(np.arange(len(V)), F[np.any(V[F][:, :, 2] < 0.06 - 0.0149, axis=1)].ravel())]
    z_rim, r_rim = rim[:, 2].min(), np.hypot(rim[:, 0], rim[:, 1]).min()
    clay = Clay(V, F, 0.003)
    x = np.linspace(r_rim + 0.01, r_rim - 0.01, 2001)
    P = np.stack([x, np.zeros_like(x), np.full_like(x, z_rim - 0.004)], axis=1)
    dT = clay.query(P, 1.0)[0]
    assert np.all(np.abs(np.diff(dT)) <= 1.001 * abs(x[1] - x[0]))
    wall = np.abs(x - r_rim) > 3e-4                           # off the polygon's wall by more than its sag
    assert np.all(np.sign(dT[wall]) == np.sign(x[wall] - r_rim))


def test_joint_limits_hold_on_the_joint_curve_between_points(cell_and_params):
    """Points inside a joint's limits whose curve overshoots it between them (a fast approach to a
    point 1 mrad inside the limit, the next one nearly level): the between-point figure is the
    curve's own margin (oracle: retime's JointPath without limits, 2000 samples an interval, is
    never above the final check's figure and within a tenth of it), a hard failure, and its rows' gradient
    matches central differences. Retime would interpolate such a joint monotonically instead,
    off the curve every other check saw."""
    from sculpt.core.joint_path import split_pieces
    from sculpt.optimise.hard import failures
    from sculpt.retime import JointPath

    cell, p = cell_and_params
    prob, q, lay = _tiny_problem(cell, {**p, "between_spacing_m": 0.001})
    free = np.flatnonzero(lay.segment == 0)
    t = int(next(i for i in free if i + 3 < lay.T and np.all(lay.segment[i:i + 4] == 0)))
    j = 3
    up = cell.upper[j]
    q0, q = q, q.copy()
    q[t:t + 4, j] = [up - 0.6, up - 0.3, up - 0.001, up - 0.0005]
    assert np.all(q <= cell.upper) and np.all(q >= cell.lower)
    asm, fig = prob.planned(q, verdict=True).evaluate(q, True, figures=True)   # the final check's plan
    value, at = fig.values["joint_limit_margin_between_rad"]
    zeros = np.zeros(lay.T, np.int64)
    least = np.inf
    for pc in split_pieces(lay.segment, lay.cut_id, zeros, zeros, lay.stop):
        path = JointPath(q[pc.first:pc.last + 1])
        s = np.linspace(0.0, path.length, 2000 * (pc.last - pc.first) + 1)
        Q = path(s)
        fin = np.isfinite(cell.lower)
        least = min(least, float(np.min(np.minimum(Q[:, fin] - cell.lower[fin], cell.upper[fin] - Q[:, fin]))))
    assert least < -0.005
    assert least - 1e-12 <= value <= 0.9 * least
    assert at in (t, t + 1, t + 2)
    assert any(f["constraint"] == "joint_limit_margin_between_rad" for f in failures(fig, lay, p))
    # checked where retime checks it, whatever the between plan: the sparse plan of a Newton run
    # finds the same figure, and retime (with the limits) falls back for joint j exactly there
    prob = prob.planned(q)
    assert prob.evaluate(q, False, figures=True)[1].values["joint_limit_margin_between_rad"] == (value, at)
    piece = next(pc for pc in split_pieces(lay.segment, lay.cut_id, zeros, zeros, lay.stop)
                 if pc.first <= t < pc.last)
    assert j in JointPath(q[piece.first:piece.last + 1], cell.lower, cell.upper).monotone_joints
    q_in = q0      # the problem's own trajectory: no overshoot
    assert j not in JointPath(q_in[piece.first:piece.last + 1], cell.lower, cell.upper).monotone_joints
    assert prob.evaluate(q_in, False, figures=True)[1].values["joint_limit_margin_between_rad"][0] > 0.0
    g = asm.grad
    h = 1e-6
    for tt in range(t, t + 4):
        e = np.zeros_like(q)
        e[tt, j] = h
        fd = (prob.evaluate(q + e, False)[0].total - prob.evaluate(q - e, False)[0].total) / (2 * h)
        assert abs(fd - g[tt, j]) <= 1e-4 * max(1.0, abs(g).max()), (tt, fd, g[tt, j])


def test_a_plan_measures_its_ends_with_its_first_candidate(cell_and_params):
    """free_motion.plan measures the run's two ends with the first candidate's samples (and the
    samples on both table angles of a turning run together): the plan is the one of a clearance
    measured one configuration at a time (the values are each configuration's own), bit for bit,
    in fewer calls."""
    from sculpt.optimise import free_motion
    from sculpt.optimise.clearances import free_clearance

    cell, p = cell_and_params
    tool, clay, q, lay = _two_cuts_on_two_table_angles(cell, p)
    p = {**p, "free_search_rounds": 0}
    batched = free_clearance(cell, tool, clay, p)
    calls = []

    def counted(X):
        calls.append(len(X))
        return batched.per_config(X)

    def clearance(X):
        return float(counted(X).min())

    clearance.per_config = counted

    def one_at_a_time(X):                  # no per_config: free_motion measures each configuration alone
        return float(batched.per_config(X).min())

    for a, b in free_motion.free_gaps(lay):
        q_from, q_to = q[a - 1], q[b]
        calls.clear()
        way, c, stop = free_motion.plan(cell, tool, q_from, q_to, cell.rest_q, clearance, p)
        way1, c1, stop1 = free_motion.plan(cell, tool, q_from, q_to, cell.rest_q, one_at_a_time, p)
        assert c == c1 and stop == stop1 and len(way) == len(way1)
        assert all(np.array_equal(x, y) for x, y in zip(way, way1))
        # the first call: the two ends and the straight line's samples (on both table angles where
        # the table turns)
        turning = abs(q_to[-1] - q_from[-1]) > 1e-9
        assert calls[0] >= 2 + (2 if turning else 1) * free_motion.CHECK_SAMPLES


def test_the_seed_scores_its_tries_in_batches_where_the_score_can(cell_and_params):
    """seed with a score that has ``many`` (several runs in one call, each as the score would)
    keeps the same runs, bit for bit, as one call per try, and scores every try through it."""
    from sculpt.robot.clearance import sphere_clearance_arrays

    cell, p = cell_and_params
    tool = cell.tools["rect-10"]
    V, F = slab()
    clay = Clay(V, F, 0.003)
    cuts = [(0, *straight_cut(0.031, y=-0.01, n=7)), (1, *straight_cut(0.031, y=0.01, n=7))]
    lay = build_layout(cuts, p)
    cap = 0.5          # more than any clearance here: no try is enough, every one is scored
    singles, batches = [], []

    def score(q_run):
        singles.append(q_run.tobytes())
        return min(cap, sphere_clearance(cell, tool, clay, q_run))

    score.enough = cap

    def batched(q_run):
        return min(cap, sphere_clearance(cell, tool, clay, q_run))

    def many(runs):
        batches.append(len(runs))
        v = np.min(list(sphere_clearance_arrays(cell, tool, clay, np.concatenate(runs)).values()), axis=0)
        return [min(cap, float(x.min())) for x in np.split(v, np.cumsum([len(r) for r in runs])[:-1])]

    batched.enough, batched.many = cap, many
    q1, lay1, un1 = seed(cell, tool, lay, p, score=score)
    q2, lay2, un2 = seed(cell, tool, lay, p, score=batched)
    assert np.array_equal(q1, q2) and un1 == un2 and lay1.cuts == lay2.cuts
    assert np.array_equal(lay1.ref_rotation, lay2.ref_rotation, equal_nan=True)
    assert batches and max(batches) > 1 and sum(batches) >= len(set(singles)) > 0


def test_the_table_turns_the_short_way_between_cuts_where_the_limits_allow(cell_and_params):
    """Cuts with the table at 48.6, -142.2 and 3.6 deg from a rest pose at 0 deg, limits +-360
    deg: the least travel alone turns 190.8 deg from the first cut to the second, which the export
    (:func:`sculpt.export.urscript.turntable_steps`, the oracle) would turn 169.2 deg the other way; the
    seed's turns are the export's: the second cut a turn on, at 217.8 deg (the third is then
    reached by the long way, the short one being past the +360 deg limit)."""
    from sculpt.optimise.turns import least_travel_turns
    from sculpt.export.plan import turntable_steps

    cell, _ = cell_and_params
    assert cell.has_turntable and np.allclose([cell.lower[-1], cell.upper[-1]], [-2 * np.pi, 2 * np.pi])
    rest = np.zeros(cell.nq)
    angles = np.radians([48.6, -142.2, 3.6])
    runs = [np.zeros((3, cell.nq)) for _ in angles]
    for r, a in zip(runs, angles):
        r[:, -1] = a
    out = least_travel_turns(cell, runs, rest)
    got = np.array([o[0, -1] for o in out])
    steps = turntable_steps(got, 1.8, [-360.0, 360.0], 0)
    np.testing.assert_allclose(np.radians(steps * 1.8), got, atol=1e-9)
    np.testing.assert_allclose(np.degrees(got), [48.6, 217.8, 3.6], atol=1e-9)


def test_short_turns_moves_a_cut_a_whole_turn_only_where_its_turn_is_the_long_way(cell_and_params):
    """short_turns on runs with the table at 0, 225 and 297 deg after a rest pose at 0 deg: the
    turn to 225 deg is the long way (135 deg the other way), so that run and the one after it
    take their angles a turn lower (-135, -63 deg), which is what the export commands
    (turntable_steps as the oracle); runs whose turns are all short keep their angles."""
    from sculpt.optimise.turns import short_turns
    from sculpt.export.plan import turntable_steps

    cell, p = cell_and_params
    rest = np.zeros(cell.nq)

    def runs(*deg):
        out = [np.zeros((2, cell.nq)) for _ in deg]
        for r, a in zip(out, np.radians(deg)):
            r[:, -1] = a
        return out

    shift = short_turns(cell, runs(0.0, 225.0, 297.0), rest, p["joint_limit_margin_rad"])
    np.testing.assert_allclose(shift, [0.0, -2 * np.pi, -2 * np.pi])
    got = np.radians([0.0, 225.0, 297.0]) + shift
    np.testing.assert_allclose(np.radians(turntable_steps(got, 1.8, [-360.0, 360.0], 0) * 1.8), got, atol=1e-9)
    assert not short_turns(cell, runs(0.0, 90.0, 180.0, 0.0, -170.0), rest).any()


def test_the_rebuild_turns_the_table_the_short_way_across_a_left_out_cut(cell_and_params):
    """Three cuts with the table at 0, 180 and 225 deg, the second failing: across it the table
    would turn 225 deg, so the third cut takes its angle a turn lower (-135 deg, what the export
    commands), its arm joints as they were, and the runs to it and from it home are planned at
    that angle; the first cut and the run to it stay as they were."""
    from sculpt.optimise.rebuild import rebuild
    from sculpt.optimise.energy import Figures

    cell, p = cell_and_params
    tool = cell.tools["rect-10"]
    cuts = [(k, *straight_cut(0.0315, y=y, n=5)) for k, y in ((0, -0.02), (1, 0.0), (2, 0.02))]
    q, lay, _ = seed(cell, tool, build_layout(cuts, p), p)
    q = q.copy()
    (_, a0, b0), (_, a1, b1), (_, a2, b2) = lay.cuts
    assert np.allclose(q[:b0, -1], q[0, -1])              # rest to cut 0 on one table angle
    base = q[0, -1]
    q[b0:a2, -1] = base + np.pi                          # cut 1 and the runs beside it at +180
    q[a2:, -1] = base + np.radians(225.0)
    q[-1] = q[0]
    fig = Figures(lay.T)
    fig.put("robot_obstacle_m", np.full(lay.T, 0.01), np.arange(lay.T))
    fig.put("robot_obstacle_m", np.full(b1 - a1, -0.004), np.arange(a1, b1))   # all along cut 1
    q2, lay2, _, gone = rebuild(cell, tool, q, lay, fig, p, lambda qs: 1.0, PATHS3)
    assert gone == [((1, 0, 5), ["robot_obstacle_m"])]
    (_, c0, d0), (_, c2, d2) = lay2.cuts
    assert np.array_equal(q2[:d0], q[:b0])
    np.testing.assert_allclose(q2[c2:d2, -1], base + np.radians(225.0) - 2 * np.pi, atol=1e-12)
    assert np.array_equal(q2[c2:d2, :-1], q[a2:b2, :-1])
    assert np.all(np.abs(np.diff(q2[:, -1])) <= np.pi + 1e-9)     # no step of the table past a half turn
    assert abs(q2[c2, -1] - q2[d0 - 1, -1]) <= np.pi               # the turn across the left-out cut


def test_a_job_that_winds_the_table_unwinds_it_at_the_rest_pose(cell_and_params):
    """The bunny's left side: cuts at 0, -135, -270, -225 and -315 deg from a rest pose at 0 deg,
    every turn between them short. Only the return to the rest pose is long (315 deg against 45),
    and no choice of turns avoids one long turn. The least travel keeps the runs as they are:
    the long turn stays at the rest pose, where the export follows the trajectory. Moving the
    last cut to 45 deg would travel 90 deg less but put the long turn between two cuts, where
    the export would turn the other way. short_turns moves nothing."""
    from sculpt.optimise.turns import least_travel_turns, short_turns

    cell, p = cell_and_params
    rest = np.zeros(cell.nq)
    runs = [np.zeros((2, cell.nq)) for _ in range(5)]
    for r, a in zip(runs, np.radians([0.0, -135.0, -270.0, -225.0, -315.0])):
        r[:, -1] = a
    out = least_travel_turns(cell, runs, rest, p["joint_limit_margin_rad"])
    assert all(np.array_equal(o, r) for o, r in zip(out, runs))
    assert not short_turns(cell, runs, rest, p["joint_limit_margin_rad"]).any()


def test_each_energy_term_on_its_own_against_finite_differences(cell_and_params, tmp_path):
    """Every term of the energy model, added alone to an assembly (as the evaluation loop adds
    it): its gradient against central differences of its own energy at the entries where it is
    largest, and its Gauss-Newton Hessian symmetric positive semi-definite. A small ball where
    the tool passes on a free run makes the tool-obstacle rows active too."""
    from sculpt.optimise.residuals import Assembly

    cell0, p0 = cell_and_params
    _, q, lay = _tiny_problem(cell0, p0, dip=0.005)
    rng = np.random.default_rng(1)
    q = q + 0.01 * rng.standard_normal(q.shape)
    q[:, -1] += 0.2
    t = (2 * int(np.flatnonzero(lay.segment != 0)[0])) // 3
    centre = cell0.tool_world_poses(q[t:t + 1], cell0.tools["rect-10"])[0, :3, 3]
    ball = {"name": "ball", "kind": "sphere", "size_m": [0.02], "pose": {"xyz_m": centre.tolist()}}
    cell, p = make_cell(tmp_path, obstacles=[ball])
    # a margin of nearly the whole bound makes the cut-timing rows (at and between points) active
    p = {**p, "gouge_tolerance_m": 0.0, "clearance_margin_m": 0.03, "free_workpiece_margin_m": 0.01,
         "cut_timing_margin": 0.999}
    prob, _, _ = _tiny_problem(cell, p, dip=0.005)
    prob = prob.with_weights(Weights(0.3, 1.0)).planned(q)
    data = prob.create_data()

    def alone(term, x, D):
        asm = Assembly(prob.T, prob.nq, bands=3)
        data.compute(prob, x, D, False)
        term.add(prob, data, asm, None)
        return asm

    active = []
    h = 1e-6
    for term in prob.terms:
        asm = alone(term, q, True)
        if asm.total <= 0.0:
            continue
        active.append(type(term).__name__)
        g = asm.grad
        for flat in np.argsort(np.abs(g).ravel())[::-1][:6]:
            t, j = np.unravel_index(flat, g.shape)
            e = np.zeros_like(q)
            e[t, j] = h
            fd = (alone(term, q + e, False).total - alone(term, q - e, False).total) / (2 * h)
            assert abs(fd - g[t, j]) <= 2e-4 * max(1.0, abs(g).max()), (type(term).__name__, t, j, fd, g[t, j])
        Hd = asm.dense_hessian()
        assert np.allclose(Hd, Hd.T), type(term).__name__
        assert np.linalg.eigvalsh(Hd).min() > -1e-6 * max(np.abs(Hd).max(), 1e-300), type(term).__name__
    assert len(active) >= 8 and "ToolObstacles" in active and "CutTiming" in active, active


def test_cut_timing_between_points_against_finite_differences(cell_and_params):
    """The cut-timing rows inside the steps of a cut's run (on the joint curve, the tool's travel
    its own): five per step, and their gradient through the four stencil points against central
    differences of their own energy, wherever it is largest."""
    from sculpt.optimise.energy.limits import between_bend
    from sculpt.optimise.residuals import Assembly

    cell, p = cell_and_params
    prob, q, lay = _tiny_problem(cell, {**p, "cut_timing_margin": 0.999}, dip=0.005)
    q = q + 0.01 * np.random.default_rng(4).standard_normal(q.shape)
    prob = prob.with_weights(Weights(0.3, 1.0)).planned(q)
    data = prob.create_data()
    assert len(prob.timing_between[0]) == 5 * len(prob.timing_steps)

    def energy(x, D):
        asm = Assembly(prob.T, prob.nq, bands=3)
        data.compute(prob, x, D, False)
        res = between_bend(prob, data, data.pose[:, :3, 3], data.Jt[:, :3] if D else None)
        asm.add("cut_timing", 1.0, res.select(res.r[:, 0] < 0.999), Activation("one_sided", 0.999), D)
        return asm

    asm = energy(q, True)
    assert asm.total > 0.0
    g, h = asm.grad, 1e-6
    for flat in np.argsort(np.abs(g).ravel())[::-1][:12]:
        t, j = np.unravel_index(flat, g.shape)
        e = np.zeros_like(q)
        e[t, j] = h
        fd = (energy(q + e, False).total - energy(q - e, False).total) / (2 * h)
        assert abs(fd - g[t, j]) <= 1e-4 * abs(g).max(), (t, j, fd, g[t, j])
