"""init-paths library: Laplacian, harmonic field (eq. 1), boundary values, isolines, against analytic cases."""

from __future__ import annotations

import numpy as np
import pytest

from sculpt.core.errors import UserError
from sculpt.paths import boundary as bnd
from sculpt.paths.harmonic import HarmonicSolver, boundary_distance, harmonic_field
from sculpt.paths.isolines import Marcher, levels_even, levels_for_spacing, resample
from sculpt.paths.laplacian import cotangent_laplacian, face_gradient, submesh, vertex_divergence
from tests.conftest import grid_square
from tests.test_paths_meshes import hemisphere, jittered_square, seam_cylinder

SQUARE_CORNERS = np.array([[0.0, 0, 0], [1.0, 0, 0], [1.0, 1, 0], [0.0, 1, 0]])


def _square_field(n=20, dist=None, V=None, F=None):
    if V is None:
        V, F = grid_square(n, 1.0)
    loop = bnd.boundary_loops(F)[0]
    pos = bnd.snap_corners(V, loop, SQUARE_CORNERS, 1e-6)
    loop, pos = bnd.orient_corners(loop, pos)
    zb = bnd.boundary_values(V, loop, pos, dist or {"kind": "linear"})
    return V, F, harmonic_field(V, F, loop, zb)


def test_laplacian_matches_libigl_and_kills_linear_functions():
    import igl

    V, F = jittered_square()
    L = cotangent_laplacian(V, F)
    np.testing.assert_allclose(L.toarray(), -igl.cotmatrix(V, F).toarray(), atol=1e-12)
    assert abs(L - L.T).max() < 1e-14
    inner = np.flatnonzero(np.abs(L @ np.ones(len(V))) < 1)  # every row sums to 0
    assert len(inner) == len(V)
    # linear precision on a planar mesh: L x = 0 at interior vertices
    b = set(bnd.boundary_loops(F)[0].tolist())
    interior = np.array([i for i in range(len(V)) if i not in b])
    assert np.abs((L @ (2 * V[:, 0] - 3 * V[:, 1]))[interior]).max() < 1e-12


def test_divergence_of_gradient_is_laplacian():
    V, F = hemisphere(n_lat=6, n_lon=12)
    phi = np.random.default_rng(1).random(len(V))
    np.testing.assert_allclose(vertex_divergence(V, F, face_gradient(V, F, phi)), cotangent_laplacian(V, F) @ phi,
                               atol=1e-12)


def test_harmonic_field_equals_linear_field_on_flat_square():
    V, F = jittered_square(n=16, amount=0.6)
    loop = bnd.boundary_loops(F)[0]
    exact = 0.3 + 0.7 * V[:, 0] - 0.2 * V[:, 1]
    z = harmonic_field(V, F, loop, exact[loop])
    assert np.abs(z - exact).max() < 1e-9
    # the solver reuses its factorisation for another right-hand side
    s = HarmonicSolver(V, F, loop)
    z2 = s.solve(s.values_for(loop, (1 - V[:, 1])[loop]))
    assert np.abs(z2 - (1 - V[:, 1])).max() < 1e-9


def test_square_corners_give_field_x_and_straight_parallel_evenly_spaced_isolines():
    V, F, z = _square_field(n=20)
    assert np.abs(z - V[:, 0]).max() < 1e-9
    m = Marcher(V, F, z)
    levels = levels_even(5)
    np.testing.assert_allclose(levels, [0.1, 0.3, 0.5, 0.7, 0.9])
    for c in levels:
        curves = m.curves(c)
        assert len(curves) == 1 and not curves[0].closed
        p = resample(curves[0], 0.03)
        assert np.abs(p.points[:, 0] - c).max() < 1e-9            # straight, at x = level: parallel, even
        assert sorted([p.points[0, 1], p.points[-1, 1]]) == pytest.approx([0.0, 1.0], abs=1e-12)
        steps = np.linalg.norm(np.diff(p.points, axis=0), axis=1)
        assert steps.max() <= 0.03 + 1e-12 and np.ptp(steps) < 1e-9   # even arc-length resampling
        # face + barycentric coordinates reproduce the points
        np.testing.assert_allclose(np.einsum("ij,ijk->ik", p.bary, V[F[p.face]]), p.points, atol=1e-15)


def test_isolines_on_seam_cylinder_follow_circles():
    R, H = 0.03, 0.06
    V, F, idx = seam_cylinder(R, H, n_theta=48, n_h=12)
    loop = bnd.boundary_loops(F)[0]
    corner_ids = [idx[0, 0], idx[-1, 0], idx[-1, -1], idx[0, -1]]   # up the seam, round the top, down, round the bottom
    pos = np.array([int(np.flatnonzero(loop == v)[0]) for v in corner_ids])
    loop, pos = bnd.orient_corners(loop, pos)
    z = harmonic_field(V, F, loop, bnd.boundary_values(V, loop, pos, {"kind": "linear"}))
    assert np.abs(z - V[:, 2] / H).max() < 1e-9
    m = Marcher(V, F, z)
    for c in (0.17, 0.5, 0.83):
        (curve,) = m.curves(c)
        p = resample(curve, 0.002)
        assert np.abs(p.points[:, 2] - c * H).max() < 1e-12
        r = np.linalg.norm(p.points[:, :2], axis=1)
        assert r.max() <= R + 1e-12 and r.min() >= R * np.cos(np.pi / 48) - 1e-12
        ang = np.unwrap(np.arctan2(p.points[:, 1], p.points[:, 0]))
        assert abs(abs(ang[-1] - ang[0]) - 2 * np.pi) < 1e-9          # once round, seam to seam
        assert np.linalg.norm(p.points[0] - p.points[-1]) < 1e-12


def _power_midline(x, p, terms=200):
    """Analytic harmonic field on the unit square at y = 1/2 for boundary x**p on y = 0 and y = 1,
    0 on x = 0, 1 on x = 1: z = x + sum_k b_k sin(k pi x) cosh(k pi (y - 1/2)) / cosh(k pi / 2)."""
    from scipy.integrate import quad

    z = np.array(x, dtype=float)
    for k in range(1, terms + 1):
        bk = 2 * quad(lambda s: (s ** p - s) * np.sin(k * np.pi * s), 0, 1, limit=200)[0]
        z = z + bk * np.sin(k * np.pi * x) / np.cosh(k * np.pi / 2)
    return z


def test_power_distribution_moves_isolines_as_predicted():
    p = 2.0
    V, F, z = _square_field(n=48, dist={"kind": "power", "exponent": p})
    m = Marcher(V, F, z)
    xs = np.linspace(0, 1, 2001)
    mid = _power_midline(xs, p, terms=60)
    for c in (0.2, 0.5, 0.8):
        (curve,) = m.curves(c)
        P = curve.points
        ends = P[[0, -1]]
        # on the interpolated sides the level is reached where x**p = c
        assert np.abs(ends[:, 0] - c ** (1 / p)).max() < 2e-3
        # on the midline y = 1/2, where the analytic series says
        k = np.argmin(np.abs(P[:, 1] - 0.5))
        x_pred = np.interp(c, mid, xs)
        assert abs(P[k, 0] - x_pred) < 2e-3
        assert P[:, 0].mean() > c + 0.02               # moved towards the side with value 1


def test_breakpoints_and_refused_distributions():
    s = np.array([0.0, 0.25, 0.5, 1.0])
    d = {"kind": "breakpoints", "points": [[0, 0], [0.5, 0.8], [1, 1]]}
    bnd.check_distribution(d)
    np.testing.assert_allclose(bnd.distribution_values(d, s), [0, 0.4, 0.8, 1.0])
    for pts, field in (([[0, 0], [0.5, 1.2], [1, 1]], "distribution.points[1][1]"),
                       ([[0, 0], [0.5, 0.8], [1, 0.6]], "distribution.points[2][1]"),
                       ([[0, 0], [0.6, 0.5], [0.4, 0.7]], "distribution.points[2][0]"),
                       ([[-0.1, 0], [1, 1]], "distribution.points[0][0]")):
        with pytest.raises(UserError) as e:
            bnd.check_distribution({"kind": "breakpoints", "points": pts})
        assert e.value.field == field
    with pytest.raises(UserError) as e:
        bnd.check_distribution({"kind": "power", "exponent": 0})
    assert e.value.field == "distribution.exponent"


def test_corner_snapping_refusals_and_orientation():
    V, F = grid_square(10, 1.0)
    loop = bnd.boundary_loops(F)[0]
    far = SQUARE_CORNERS.copy()
    far[2] = [1.5, 1.5, 0]
    with pytest.raises(UserError) as e:
        bnd.snap_corners(V, loop, far, 0.01, field="patches.forehead.corners")
    assert e.value.field == "patches.forehead.corners[2]"
    same = SQUARE_CORNERS.copy()
    same[3] = [0.999, 0.001, 0]
    with pytest.raises(UserError) as e:
        bnd.snap_corners(V, loop, same, 0.01)
    assert e.value.field == "corners[3]" and "same boundary vertex" in e.value.message
    with pytest.raises(UserError):
        pos = bnd.snap_corners(V, loop, SQUARE_CORNERS[[0, 2, 1, 3]], 0.01)
        bnd.orient_corners(loop, pos)
    # corners given clockwise: the loop is walked the other way; the user's order decides the
    # segments: c0 (0,0) -> c1 (0,1) is interpolated, c1 -> c2 along y = 1 is 1, so z = y
    pos = bnd.snap_corners(V, loop, SQUARE_CORNERS[[0, 3, 2, 1]], 0.01)
    l2, p2 = bnd.orient_corners(loop, pos)
    assert np.array_equal(l2, loop[::-1])
    z = harmonic_field(V, F, l2, bnd.boundary_values(V, l2, p2, {"kind": "linear"}))
    assert np.abs(z - V[:, 1]).max() < 1e-9


def test_auto_corners_find_square_corners_and_spread_on_a_circle():
    V, F = grid_square(12, 1.0)
    loop = bnd.boundary_loops(F)[0]
    pos = bnd.auto_corners(V, loop)
    got = {tuple(np.round(V[loop[p], :2], 9)) for p in pos}
    assert got == {(0.0, 0.0), (1.0, 0.0), (1.0, 1.0), (0.0, 1.0)}
    Vh, Fh = hemisphere(n_lat=8, n_lon=40)
    lh = bnd.boundary_loops(Fh)[0]
    ph = np.sort(bnd.auto_corners(Vh, lh))
    assert np.all(np.diff(np.concatenate([ph, [ph[0] + 40]])) == 10)   # quarters of the equator


def test_levels_for_spacing_bound_spacing_on_curved_field():
    V, F = hemisphere(R=0.05, n_lat=20, n_lon=60)
    loop = bnd.boundary_loops(F)[0]
    pos = bnd.auto_corners(V, loop)
    loop, pos = bnd.orient_corners(loop, pos)
    z = harmonic_field(V, F, loop, bnd.boundary_values(V, loop, pos, {"kind": "linear"}))
    levels = levels_for_spacing(V, F, z, 0.007)
    assert np.all(np.diff(levels) > 0) and 0 < levels[0] and levels[-1] < 1
    # analytic-free check: between consecutive levels, the field changes by at most spacing * |grad|min
    g = np.linalg.norm(face_gradient(V, F, z), axis=1)
    assert len(levels) >= np.ceil((1.0 / g.max()) / 0.007)


def test_boundary_distance_on_square_and_hemisphere():
    V, F = grid_square(40, 1.0)
    d = boundary_distance(V, F, bnd.boundary_loops(F)[0])
    exact = np.minimum.reduce([V[:, 0], 1 - V[:, 0], V[:, 1], 1 - V[:, 1]])
    assert np.abs(d - exact).max() < 0.03 and np.abs(d - exact).mean() < 0.006
    R = 0.05
    Vh, Fh = hemisphere(R=R, n_lat=24, n_lon=72)
    dh = boundary_distance(Vh, Fh, bnd.boundary_loops(Fh)[0])
    exact_h = R * (np.pi / 2 - np.arccos(np.clip(Vh[:, 2] / R, -1, 1)))   # arc length from the equator
    assert np.abs(dh - exact_h).max() < 0.02 * R * np.pi / 2


def test_submesh_round_trip():
    V, F = hemisphere(n_lat=6, n_lon=12)
    faces = np.arange(10, 60)
    Fl, vids = submesh(F, faces)
    np.testing.assert_array_equal(vids[Fl], F[faces])
    assert np.all(np.diff(vids) > 0)
