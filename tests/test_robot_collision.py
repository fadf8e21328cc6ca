"""Collision model: sphere cover of the links, obstacle / self / clay distances against analytic
formulas and finite differences."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from sculpt.core.errors import UserError
from sculpt.robot.sphere_pairs import near_sphere_pairs
from sculpt.robot.spheres import Primitive, coverage_report, fit_primitive
from sculpt.geometry.surface import SurfaceDistance
from tests.test_robot_model import make_cell

OBSTACLES = [
    {"name": "table", "kind": "box", "size_m": [1.6, 1.2, 0.05], "pose": {"xyz_m": [0.3, 0.0, -0.026]}},
    {"name": "crate", "kind": "box", "size_m": [0.3, 0.2, 0.4],
     "pose": {"xyz_m": [-0.1, 0.45, 0.3], "rpy_deg": [10.0, 0.0, 30.0]}},
    {"name": "ball", "kind": "sphere", "size_m": [0.15], "pose": {"xyz_m": [0.2, -0.3, 0.5]}},
    {"name": "post", "kind": "cylinder", "size_m": [0.08, 0.8],
     "pose": {"xyz_m": [-0.35, -0.25, 0.4], "rpy_deg": [0.0, 20.0, 0.0]}},
]


@pytest.fixture(scope="module")
def cell(tmp_path_factory):
    return make_cell(tmp_path_factory.mktemp("col"), obstacles=OBSTACLES)


def sdf_box(L, size):
    q = np.abs(L) - 0.5 * np.asarray(size)
    return np.linalg.norm(np.maximum(q, 0), axis=-1) + np.minimum(q.max(-1), 0)


def sdf_cylinder(L, r, h):
    q = np.stack([np.hypot(L[..., 0], L[..., 1]) - r, np.abs(L[..., 2]) - 0.5 * h], -1)
    return np.linalg.norm(np.maximum(q, 0), axis=-1) + np.minimum(q.max(-1), 0)


def analytic_obstacle(ob, C):
    L = (C - ob.pose[:3, 3]) @ ob.pose[:3, :3]
    if ob.kind == "box":
        return sdf_box(L, ob.size)
    if ob.kind == "cylinder":
        return sdf_cylinder(L, *ob.size)
    return np.linalg.norm(L, axis=-1) - ob.size[0]


def test_fitted_spheres_cover_every_link(cell):
    col = cell.collision
    assert col.fitted
    for j, prims in col.primitives.items():
        if j == 0:
            continue
        S = col.link_spheres[j]
        assert 6 <= len(S) <= 12
        rep = coverage_report(prims, S, n=3000)
        assert rep["covered"] == 1.0, (cell.link_names[j], rep)
        assert rep["overshoot"] < 2.0, (cell.link_names[j], rep)


def test_fit_box_and_cylinder_cover_exactly():
    rng = np.random.default_rng(0)
    M = np.eye(4)
    M[:3, 3] = [0.1, -0.2, 0.3]
    for prim in (Primitive("box", M, np.array([0.05, 0.3, 0.1])), Primitive("cylinder", M, np.array([0.04, 0.25]))):
        S = fit_primitive(prim, 6)
        P = prim.sample_inside(5000, rng)
        inside = (np.linalg.norm(P[:, None] - S[None, :, :3], axis=2) <= S[None, :, 3]).any(1)
        assert inside.all()
        # corners of the box / rim of the cylinder are covered too (the farthest points)
        assert len(S) == 6


def test_obstacle_distances_against_analytic_formulas(cell):
    rng = np.random.default_rng(1)
    q = rng.uniform(-np.pi, np.pi, size=(30, cell.nq))
    C, r, link, JC = cell.spheres(q, tool="rect")
    col = cell.collision
    D, _ = col.obstacle_distances(C, r, link, JC, cutoff=10.0)        # every pair through coal
    D2, _ = col.obstacle_distances(C, r, link, JC, cutoff=0.02)       # far pairs analytic
    names = [o.name for o in col.obstacles]
    assert names[:4] == ["table", "crate", "ball", "post"] and "robot-base" in names and "turntable" in names
    seen_inside = 0
    for o, ob in enumerate(col.obstacles):
        want = analytic_obstacle(ob, C) - r
        act = ~np.isin(link, ob.exclude_links)
        np.testing.assert_allclose(D[:, act, o], want[:, act], atol=1e-6)
        np.testing.assert_allclose(D2[:, act, o], want[:, act], atol=1e-6)
        assert np.all(np.isinf(D[:, ~act, o]))
        seen_inside += int((want[:, act] < 0).sum())
    assert seen_inside > 0                                             # penetration was exercised


def test_distance_jacobians_finite_differences(cell):
    rng = np.random.default_rng(2)
    q = rng.uniform(-np.pi, np.pi, size=(1, cell.nq))
    m = trimesh.creation.icosphere(subdivisions=4, radius=0.08)
    sd = SurfaceDistance(m.vertices, m.faces)
    cut = 10.0
    res = cell.distances(q, tool="rect", clay={"T": sd}, cutoff=cut)
    h = 1e-6
    fields = {"obstacle": (res.obstacle, res.obstacle_dq), "clay": (res.clay["T"], res.clay_dq["T"]),
              "tool": (res.tool_clay["T"], res.tool_clay_dq["T"])}
    for n in range(cell.nq):
        dq = np.zeros(cell.nq)
        dq[n] = h
        rp = cell.distances(q + dq, tool="rect", clay={"T": sd}, cutoff=cut)
        rm = cell.distances(q - dq, tool="rect", clay={"T": sd}, cutoff=cut)
        for name, (d, J) in fields.items():
            plus = {"obstacle": rp.obstacle, "clay": rp.clay["T"], "tool": rp.tool_clay["T"]}[name]
            minus = {"obstacle": rm.obstacle, "clay": rm.clay["T"], "tool": rm.tool_clay["T"]}[name]
            fin = np.isfinite(d)
            fd = (plus[fin] - minus[fin]) / (2 * h)
            ok = np.abs(fd - J[..., n][fin]) < 1e-5
            assert ok.mean() > 0.99, (name, n)                        # kinks at mesh features aside
        fd = (rp.self - rm.self) / (2 * h)
        t, p = res.self_active[:, 0], res.self_active[:, 1]
        np.testing.assert_allclose(res.self_dq[:, n], fd[t, p], atol=1e-6)


def test_self_pairs_and_sphere_distances(cell):
    col = cell.collision
    pairs = col.self_pairs("rect")
    _, radii, link = col.sphere_set("rect")
    parent = np.asarray(cell.model.parents)
    li, lj = link[pairs[:, 0]], link[pairs[:, 1]]
    assert np.all(li != lj) and np.all(parent[li] != lj) and np.all(parent[lj] != li)
    assert len(pairs) > 100
    q = np.random.default_rng(3).uniform(-np.pi, np.pi, size=(5, cell.nq))
    C, r, _, JC = cell.spheres(q, tool="rect")
    d, act, dq = col.sphere_pair_distances(C, r, JC, pairs, cutoff=np.inf)
    i, j = pairs[:, 0], pairs[:, 1]
    np.testing.assert_allclose(d, np.linalg.norm(C[:, i] - C[:, j], axis=2) - r[i] - r[j])
    assert len(act) == d.size
    rest = cell.distances(cell.rest_q[None], tool="rect")
    assert rest.self.min() > 0                                       # the rest pose is free of self collision


def test_near_sphere_pairs_match_every_pair_measured(cell):
    """The Gram-matrix cull finds exactly the pairs a direct measure of every pair finds, with the
    same gaps, and the least gap of each configuration."""
    pairs = cell.collision.self_pairs("rect")
    q = np.random.default_rng(4).uniform(-np.pi, np.pi, size=(40, cell.nq))
    C, r, _ = cell.sphere_centres(q, tool="rect")
    assert np.array_equal(C, cell.spheres(q, tool="rect")[0])
    i, j = pairs[:, 0], pairs[:, 1]
    d = np.linalg.norm(C[:, i] - C[:, j], axis=2) - r[i] - r[j]
    for below in (-0.02, 0.0, 0.03, 0.2):
        t, p, gap, least = near_sphere_pairs(C, r, pairs, below, least=True)
        want_t, want_p = np.nonzero(d < below)
        assert np.array_equal(t, want_t) and np.array_equal(p, want_p)
        np.testing.assert_array_equal(gap, d[want_t, want_p])
        np.testing.assert_allclose(least, d.min(axis=1), atol=1e-12)
        assert len(t) > 0 or below < 0



def test_near_sphere_pairs_in_any_order(cell):
    """Pairs in any order (shuffled, reversed, repeated: runs of one sphere against consecutive
    ones are what the kernel takes fastest, but any list is measured), a NaN centre (never near,
    never the least), no configuration and no pair."""
    rng = np.random.default_rng(6)
    pairs = cell.collision.self_pairs("rect")
    q = rng.uniform(-np.pi, np.pi, size=(30, cell.nq))
    C, r, _ = cell.sphere_centres(q, tool="rect")
    C[4, 7] = np.nan
    mixed = np.concatenate([pairs[rng.permutation(len(pairs))[:300]], pairs[:40, ::-1], pairs[:5], pairs[:1]])
    i, j = mixed[:, 0], mixed[:, 1]
    d = np.linalg.norm(C[:, i] - C[:, j], axis=2) - r[i] - r[j]
    for below in (0.0, 0.05, np.inf):
        t, p, gap, least = near_sphere_pairs(C, r, mixed, below, least=True)
        want_t, want_p = np.nonzero(d < below)
        assert np.array_equal(t, want_t) and np.array_equal(p, want_p)
        np.testing.assert_array_equal(gap, d[want_t, want_p])
        np.testing.assert_array_equal(least, np.nanmin(d, axis=1))
        assert near_sphere_pairs(C, r, mixed, below)[3] is None
    t, p, gap, least = near_sphere_pairs(C[:0], r, mixed, 0.05, least=True)
    assert t.shape == p.shape == gap.shape == least.shape == (0,)
    t, p, gap, least = near_sphere_pairs(C, r, mixed[:0], 0.05, least=True)
    assert len(t) == 0 and np.all(least == np.inf)

def test_clay_distances_against_a_sphere_under_turntable(cell):
    """Tool samples against a clay sphere centred on the workpiece origin: |X| - R, whatever the angle."""
    m = trimesh.creation.icosphere(subdivisions=5, radius=0.06)
    sd = SurfaceDistance(m.vertices, m.faces)
    q = np.tile(cell.rest_q, (4, 1))
    q[:, 1] += 0.5
    q[:, -1] = [0.0, 0.5, 1.0, 2.0]
    res = cell.distances(q, tool="rect", clay={"T": sd}, cutoff=1.0)
    X, _ = cell.tool_points(q, "rect")
    np.testing.assert_allclose(res.tool_clay["T"], np.linalg.norm(X, axis=2) - 0.06, atol=3e-4)
    C, r, _, _ = cell.spheres(q, tool="rect")
    W = cell.world_to_workpiece(q)
    Cw = np.einsum("tji,tkj->tki", W[:, :3, :3], C - W[:, None, :3, 3])
    np.testing.assert_allclose(res.clay["T"], np.linalg.norm(Cw, axis=2) - 0.06 - r, atol=3e-4)


def test_bad_sphere_cells(tmp_path):
    with pytest.raises(UserError) as e:
        make_cell(tmp_path, robot={"collision_spheres": {"forearm_link": [[0.0, 0.0, 0.0, 0.05],
                                                                          [0.0, 0.0, 0.1, -0.01]]}})
    assert e.value.field == "robot.collision_spheres.forearm_link[1]"
    with pytest.raises(UserError) as e:
        make_cell(tmp_path, robot={"collision_spheres": {"elbow": [[0.0, 0.0, 0.0, 0.05]]}})
    assert e.value.field == "robot.collision_spheres.elbow"
    with pytest.raises(UserError) as e:
        make_cell(tmp_path, turntable={"pose": {"xyz_m": [2.5, 0.0, 0.0]}})
    assert e.value.field == "turntable.pose"
    with pytest.raises(UserError) as e:
        make_cell(tmp_path, turntable=None, workpiece={"pose": {"xyz_m": [0.0, 0.0, 1.8]}})
    assert e.value.field == "workpiece.pose"


def test_given_spheres_are_used(tmp_path):
    cell = make_cell(tmp_path, robot={"collision_spheres": {"forearm_link": [[0.0, 0.0, 0.0, 0.05],
                                                                             [-0.2, 0.0, 0.0, 0.04]]}})
    local, radii, link = cell.collision.sphere_set(None)
    assert len(radii) == 2 and set(link.tolist()) == {3}
    np.testing.assert_allclose(radii, [0.05, 0.04])


def test_tool_fit(tmp_path):
    """A handle pointing back into the wrist does not fit; one offset clear of the flange does."""
    with pytest.raises(UserError) as e:
        make_cell(tmp_path, tools=[{"name": "ok"}, {"name": "side", "mount": {"rpy_deg": [90.0, 0.0, 0.0]}}])
    assert e.value.field == "tools[1].mount" and "wrist_3_link" in e.value.message
    cell = make_cell(tmp_path, tools=[{"name": "side", "mount": {"xyz_m": [0.0, 0.0, 0.05],
                                                                 "rpy_deg": [90.0, 0.0, 0.0]}}])
    assert "side" in cell.tools


def test_tool_samples_vs_obstacles(cell):
    rng = np.random.default_rng(7)
    q = rng.uniform(-np.pi, np.pi, size=(20, cell.nq))
    res = cell.distances(q, tool="rect", cutoff=10.0)
    Xw, JXw = cell.tool_points_world(q, "rect")
    X, _ = cell.tool_points(q, "rect")
    W = cell.world_to_workpiece(q)
    np.testing.assert_allclose(np.einsum("tij,tsj->tsi", W[:, :3, :3], X) + W[:, None, :3, 3], Xw, atol=1e-12)
    for o, ob in enumerate(cell.collision.obstacles):
        np.testing.assert_allclose(res.tool_obstacle[:, :, o], analytic_obstacle(ob, Xw), atol=1e-6)
    assert len(res.tool_obstacle_active) == res.tool_obstacle.size
    h = 1e-6
    for n in (0, 2, 5, 6):
        dq = np.zeros(cell.nq)
        dq[n] = h
        Xp, _ = cell.tool_points_world(q + dq, "rect")
        Xm, _ = cell.tool_points_world(q - dq, "rect")
        np.testing.assert_allclose(JXw[..., n], (Xp - Xm) / (2 * h), atol=1e-7)
        t, s, o = res.tool_obstacle_active[:50].T
        dp = cell.distances(q + dq, tool="rect", cutoff=10.0).tool_obstacle
        dm = cell.distances(q - dq, tool="rect", cutoff=10.0).tool_obstacle
        np.testing.assert_allclose(res.tool_obstacle_dq[:50, n], (dp - dm)[t, s, o] / (2 * h), atol=1e-5)


def _cylinder_surface(prim, M, n=36):
    """Points (n * n * 2 + caps, 3) on the surface of cylinder primitive ``prim`` placed by M (4, 4) (world)."""
    r, h = prim.dims
    a, z = np.meshgrid(np.linspace(0, 2 * np.pi, n, endpoint=False), np.linspace(-h / 2, h / 2, n))
    side = np.stack([r * np.cos(a), r * np.sin(a), z], -1).reshape(-1, 3)
    rr, aa = np.meshgrid(np.linspace(0, r, n // 3), np.linspace(0, 2 * np.pi, n, endpoint=False))
    disc = np.stack([rr * np.cos(aa), rr * np.sin(aa)], -1).reshape(-1, 2)
    caps = np.concatenate([np.c_[disc, np.full(len(disc), s * h / 2)] for s in (-1, 1)])
    P = np.concatenate([side, caps])
    A = M @ prim.placement
    return P @ A[:3, :3].T + A[:3, 3]


def test_self_clearances_measure_the_links_primitives(cell):
    """Where two spheres of arm links are near, self_clearances measures the links' cylinders
    (coal): each distance matches the least distance between dense samples of the two cylinders'
    surfaces (to the sampling's resolution), never below the spheres' gap (they cover the
    cylinders), and the witness points give it, d = n . (pb - pa). Its joint gradient, the
    link_pairs residual's Jacobian n . (J_b(pb) - J_a(pa)), matches central differences of the
    coal distance. At wrist 1 = pi/2 the spheres of wrist 2 and the forearm overlap at every
    wrist 2 angle, the cylinders do not."""
    from sculpt.optimise import terms
    from sculpt.robot.collision import self_clearances
    from sculpt.robot.kinematics import Kinematics

    col = cell.collision
    pairs, prim = col.self_pairs("rect"), col.sphere_primitives("rect")
    assert (prim >= 0).sum() > 0 and (prim < 0).sum() > 0            # arm spheres measured, the handle's not
    q = np.random.default_rng(5).uniform(-np.pi, np.pi, size=(60, cell.nq))
    kin = cell.forward(q)
    C, r, link = cell.sphere_centres(None, "rect", kin=kin)
    (ts, ps, gs), (tl, la, lb, d, pa, pb, n), low = self_clearances(col, kin.oMi, C, r, link, pairs, prim, 0.03,
                                                                    least=True)
    assert len(tl) > 5
    np.testing.assert_allclose(np.einsum("mx,mx->m", n, pb - pa), d, atol=1e-6)
    sphere_gap = np.linalg.norm(C[:, pairs[:, 0]] - C[:, pairs[:, 1]], axis=2) - r[pairs[:, 0]] - r[pairs[:, 1]]
    for m in range(0, len(tl), max(1, len(tl) // 5)):
        A = np.concatenate([_cylinder_surface(p, kin.oMi[tl[m], la[m]]) for p in col.primitives[la[m]]])
        B = np.concatenate([_cylinder_surface(p, kin.oMi[tl[m], lb[m]]) for p in col.primitives[lb[m]]])
        sampled = np.sqrt(((A[:, None] - B[None]) ** 2).sum(-1)).min()
        on = (link[pairs[:, 0]] == la[m]) & (link[pairs[:, 1]] == lb[m])
        assert d[m] >= sphere_gap[tl[m], on].min() - 1e-9
        nearest = d[(tl == tl[m]) & (la == la[m]) & (lb == lb[m])].min()     # over the links' primitive pairs
        if nearest > 0:                               # apart: the samples' least distance, to 5 mm
            assert nearest - 1e-6 <= sampled <= nearest + 5e-3
    assert np.all(low <= 0.03) and np.all(low[ts] <= gs + 1e-12)
    # the gradient: central differences of the coal distance of each measured pair
    kl = Kinematics(None, kin.J[tl])
    J = terms.link_pairs(d, n, cell.point_jacobian_world(kl, la[:, None], pa[:, None])[:, 0],
                         cell.point_jacobian_world(kl, lb[:, None], pb[:, None])[:, 0], tl).J[:, 0, 0, :]
    h = 1e-6
    for m in range(0, len(tl), max(1, len(tl) // 6)):
        # the primitive pair the row measures: the one with its distance at q
        one = lambda x: np.array([x])                                       # noqa: E731
        ia, ib = next((i, j) for i in range(len(col.link_shapes[la[m]])) for j in range(len(col.link_shapes[lb[m]]))
                      if abs(col.link_distances(kin.oMi, tl[m:m + 1], la[m:m + 1], one(i), lb[m:m + 1],
                                                one(j))[0][0] - d[m]) < 1e-9)
        for j in range(6):
            Q = np.repeat(q[tl[m]][None], 2, axis=0)
            Q[:, j] += [h, -h]
            dd = col.link_distances(cell.forward(Q, jacobians=False).oMi, np.arange(2), np.repeat(la[m], 2),
                                    np.repeat(ia, 2), np.repeat(lb[m], 2), np.repeat(ib, 2))[0]
            assert abs((dd[0] - dd[1]) / (2 * h) - J[m, j]) < 2e-3 * max(1.0, abs(J[m, j]))
    # the wall of the spheres at wrist 1 = pi/2, which the cylinders do not make
    w2 = np.linspace(-np.pi, np.pi, 37)
    Q = np.tile(cell.rest_q, (len(w2), 1))
    Q[:, 3], Q[:, 4] = np.pi / 2, w2
    kin = cell.forward(Q, jacobians=False)
    C, r, link = cell.sphere_centres(None, "rect", kin=kin)
    spheres = near_sphere_pairs(C, r, pairs, 0.05, least=True)[3]
    measured = self_clearances(col, kin.oMi, C, r, link, pairs, prim, 0.05, least=True)[2]
    assert spheres.max() < 0 < measured.max()
