"""Signed distances to a mesh against analytic distances to a sphere and a plane, brute force over
every triangle, and libigl's AABB."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from sculpt.geometry.rays import ray_hit
from sculpt.geometry.surface import SurfaceDistance, barycentric, morton_key
from tests.conftest import grid_square


def test_sphere_signed_distance_and_gradient():
    m = trimesh.creation.icosphere(subdivisions=5, radius=0.05)
    sd = SurfaceDistance(m.vertices, m.faces)
    rng = np.random.default_rng(0)
    P = rng.normal(size=(500, 3))
    P /= np.linalg.norm(P, axis=1)[:, None]
    r = rng.uniform(0.01, 0.09, size=500)
    P *= r[:, None]
    d, face, C, g = sd.signed(P)
    np.testing.assert_allclose(d, r - 0.05, atol=2e-4)   # faceting error of a level-5 icosphere
    np.testing.assert_allclose(np.einsum("ij,ij->i", g, P / r[:, None]), 1.0, atol=1e-2)


def test_plane_sign_on_features():
    V, F = grid_square(4, 1.0)
    sd = SurfaceDistance(V, F)
    P = np.array([[0.25, 0.25, 0.3], [0.5, 0.5, -0.2], [0.5, 0.5, 0.0], [0.3, 0.7, 1e-14]])
    d, face, C, g = sd.signed(P)
    np.testing.assert_allclose(d, [0.3, -0.2, 0.0, 1e-14], atol=1e-12)
    np.testing.assert_allclose(g[:, 2], 1.0)
    bc = barycentric(C, *(V[F[face]][:, k] for k in range(3)))
    np.testing.assert_allclose(bc.sum(axis=1), 1.0)


def test_cutoff_gives_box_lower_bound_far_away_and_exact_near():
    m = trimesh.creation.icosphere(subdivisions=3, radius=0.05)
    sd = SurfaceDistance(m.vertices, m.faces)
    P = np.array([[0.0, 0.0, 0.3], [0.0, 0.0, 0.06], [0.01, 0.0, 0.0], [0.2, 0.2, 0.0]])
    d_exact, _, _, _ = sd.signed(P)
    d, face, C, g = sd.signed(P, cutoff=0.05)
    np.testing.assert_allclose(d[[1, 2]], d_exact[[1, 2]])
    lo, hi = sd.bounds
    np.testing.assert_allclose(d[0], 0.3 - hi[2])                 # distance to the box top
    np.testing.assert_allclose(g[0], [0.0, 0.0, 1.0])
    assert face[0] == -1 and face[3] == -1 and np.all(face[[1, 2]] >= 0)
    assert np.all(d[[0, 3]] <= d_exact[[0, 3]] + 1e-12)           # a lower bound


def test_spatially_sorted_queries_keep_point_order():
    m = trimesh.creation.icosphere(subdivisions=3, radius=0.05)
    sd = SurfaceDistance(m.vertices, m.faces)
    P = np.random.default_rng(1).uniform(-0.1, 0.1, size=(300, 3))
    d, face, C = sd.closest(P)
    for i in (0, 57, 299):
        d1, f1, c1 = sd.closest(P[i:i + 1])
        np.testing.assert_allclose(d[i], d1[0])
        np.testing.assert_allclose(C[i], c1[0])


def brute_force_closest(P, V, F):
    """Distance (N, F) of every point to every triangle, computed without Voronoi regions: the
    projection onto the plane when it falls inside the triangle, else the nearest of the edges."""
    A, B, C = (V[F[:, k]][None] for k in range(3))                      # (1, F, 3)
    p = P[:, None, :]                                                     # (N, 1, 3)
    n = np.cross(B - A, C - A)
    nn = np.einsum("ijk,ijk->ij", n, n)
    h = np.einsum("ijk,ijk->ij", p - A, n) / np.where(nn > 0, nn, 1.0)
    q = p - h[..., None] * n
    inside = nn > 0
    for a, b, c in ((A, B, C), (B, C, A), (C, A, B)):                    # q on the inner side of each edge
        inside = inside & (np.einsum("ijk,ijk->ij", np.cross(b - a, q - a), n) >= 0)
    d = np.where(inside, np.linalg.norm(p - q, axis=2), np.inf)
    for a, b in ((A, B), (B, C), (C, A)):
        e = b - a
        t = np.clip(np.einsum("ijk,ijk->ij", p - a, e) / np.maximum(np.einsum("ijk,ijk->ij", e, e), 1e-300), 0, 1)
        d = np.minimum(d, np.linalg.norm(p - (a + t[..., None] * e), axis=2))
    return d


def test_closest_is_the_brute_force_minimum_over_all_triangles():
    m = trimesh.creation.icosphere(subdivisions=2, radius=0.05)
    rng = np.random.default_rng(3)
    V = m.vertices * rng.uniform(0.8, 1.2, size=(len(m.vertices), 1))  # bumpy: not a sphere any more
    F = np.vstack([m.faces, [[0, 1, 1]]])                                 # plus a degenerate face
    sd = SurfaceDistance(V, F)
    P = np.vstack([rng.uniform(-0.08, 0.08, size=(400, 3)), V[:20], 0.5 * (V[F[:20, 0]] + V[F[:20, 1]])])
    dist, face, C = sd.closest(P)
    D = brute_force_closest(P, V, F)
    np.testing.assert_allclose(dist, D.min(axis=1), rtol=0, atol=1e-15)
    np.testing.assert_allclose(D[np.arange(len(P)), face], dist, rtol=0, atol=1e-15)   # C lies on `face`
    np.testing.assert_allclose(np.linalg.norm(P - C, axis=1), dist, rtol=0, atol=1e-15)
    bc = barycentric(C, *(V[F[face]][:, k] for k in range(3)))
    assert np.all(bc > -1e-9) and np.all(np.isfinite(C))


def test_sign_is_inside_outside_of_a_closed_bumpy_mesh_and_gradients_are_unit():
    import igl

    m = trimesh.creation.icosphere(subdivisions=3, radius=0.05)
    rng = np.random.default_rng(8)
    V = np.ascontiguousarray(m.vertices * rng.uniform(0.85, 1.15, size=(len(m.vertices), 1)))
    F = np.ascontiguousarray(m.faces, dtype=np.int64)
    sd = SurfaceDistance(V, F)
    P = np.vstack([rng.uniform(-0.07, 0.07, size=(3000, 3)), V * 1.001, V * 0.999,
                   0.5 * (V[F[:, 0]] + V[F[:, 1]]) * 1.002])               # near vertices and edges
    d, face, C, g = sd.signed(P)
    inside = igl.winding_number(V, F, P) > 0.5
    np.testing.assert_array_equal(d < 0, inside)
    np.testing.assert_allclose(np.linalg.norm(g, axis=1), 1.0)
    np.testing.assert_allclose(P - C, d[:, None] * g, atol=1e-15)          # grad = (P - C) / d
    on = sd.signed(C[:50])                                                  # on the surface: d = 0
    np.testing.assert_allclose(on[0], 0.0, atol=1e-15)
    np.testing.assert_allclose(np.linalg.norm(on[3], axis=1), 1.0)          # a pseudonormal


def test_closest_is_exact_on_a_very_uneven_mesh():
    """Tiny triangles at geometrically growing spacing next to huge ones: unbalanced trees."""
    rng = np.random.default_rng(9)
    x = 1.05 ** np.arange(300) * 1e-6
    tiny = np.stack([np.stack([x, np.zeros_like(x), np.zeros_like(x)], 1),
                     np.stack([x, 1e-7 + 0 * x, 0 * x], 1),
                     np.stack([x, 0 * x, 1e-7 + 0 * x], 1)], 1)               # (300, 3, 3)
    huge = rng.uniform(-10.0, 10.0, size=(10, 3, 3))
    tris = np.concatenate([tiny, huge])
    V, F = tris.reshape(-1, 3), np.arange(3 * len(tris)).reshape(-1, 3)
    sd = SurfaceDistance(V, F)
    P = np.vstack([rng.uniform(-1, 1, size=(200, 3)) * 10.0 ** rng.uniform(-6, 1, size=(200, 1)),
                   tiny[:, 0] + 1e-8])
    dist, face, C = sd.closest(P)
    D = brute_force_closest(P, V, F)
    np.testing.assert_allclose(dist, D.min(axis=1), rtol=1e-12, atol=1e-18)
    np.testing.assert_allclose(D[np.arange(len(P)), face], dist, rtol=1e-12, atol=1e-18)


def test_closest_matches_libigl_aabb():
    import igl

    m = trimesh.creation.icosphere(subdivisions=4, radius=0.05)
    V, F = np.ascontiguousarray(m.vertices), np.ascontiguousarray(m.faces, dtype=np.int64)
    sd = SurfaceDistance(V, F)
    P = np.random.default_rng(4).uniform(-0.1, 0.1, size=(3000, 3))
    tree = igl.AABB()
    tree.init(V, F)
    sq, face, C = tree.squared_distance(V, F, P)
    dist, face_new, C_new = sd.closest(P)
    np.testing.assert_allclose(dist, np.sqrt(sq), rtol=0, atol=1e-12)
    np.testing.assert_allclose(C_new, C, rtol=0, atol=1e-12)


def test_answers_depend_on_the_point_alone_and_ties_go_to_the_lowest_face():
    V, F = grid_square(4, 1.0)
    sd = SurfaceDistance(V, F)
    inner = np.flatnonzero((V[:, 0] > 0.1) & (V[:, 0] < 0.9) & (V[:, 1] > 0.1) & (V[:, 1] < 0.9))[0]
    P = np.array([V[inner] + [0.0, 0.0, 0.2], V[inner] - [0.0, 0.0, 0.1]])    # above/below a vertex
    _, face, C = sd.closest(P)
    incident = np.flatnonzero((F == inner).any(axis=1))
    assert len(incident) >= 4 and np.all(face == incident.min())
    np.testing.assert_array_equal(C, V[[inner, inner]])
    m = trimesh.creation.icosphere(subdivisions=3, radius=0.05)
    sd = SurfaceDistance(m.vertices, m.faces)
    Q = np.random.default_rng(5).uniform(-0.1, 0.1, size=(500, 3))
    Q = np.vstack([Q, m.vertices[:50] * 1.3])                 # exact ties: nearest point a vertex
    full = sd.signed(Q)
    perm = np.random.default_rng(6).permutation(len(Q))
    shuffled = sd.signed(Q[perm])
    single = [sd.signed(Q[i:i + 1]) for i in (0, 17, 520, 549)]
    for a, b in zip(full, shuffled):
        np.testing.assert_array_equal(a[perm], b)
    for i, s in zip((0, 17, 520, 549), single):
        for a, b in zip(full, s):
            np.testing.assert_array_equal(a[i], b[0])


def test_a_hint_never_changes_the_answer_and_within_stops_the_search_at_a_radius():
    """Any starting face (the right one, a wrong one, none, ties on a vertex) gives the same
    bytes as no hint; ``within`` answers exactly the points whose closest face is that near and
    the others with inf, -1 and NaN (brute force over every face is the oracle)."""
    m = trimesh.creation.icosphere(subdivisions=3, radius=0.05)
    sd = SurfaceDistance(m.vertices, m.faces)
    rng = np.random.default_rng(9)
    P = np.vstack([rng.uniform(-0.1, 0.1, size=(400, 3)), m.vertices[:40] * 1.2])
    ref_c, ref_s = sd.closest(P), sd.signed(P)
    for hint in (ref_c[1], rng.integers(0, len(m.faces), len(P)), np.full(len(P), -1),
                 np.where(rng.random(len(P)) < 0.5, ref_c[1], -1)):
        for a, b in zip(sd.closest(P, hint=hint), ref_c):
            np.testing.assert_array_equal(a, b)
        for a, b in zip(sd.signed(P, hint=hint), ref_s):
            np.testing.assert_array_equal(a, b)
    brute = brute_force_closest(P, m.vertices, m.faces).min(axis=1)
    within = rng.uniform(0.0, 0.06, len(P))
    d, face, C = sd.closest(P, hint=rng.integers(-1, len(m.faces), len(P)), within=within)
    inside, outside = brute < within - 1e-12, brute > within + 1e-12
    assert inside.sum() > 50 and outside.sum() > 50
    np.testing.assert_array_equal(d[inside], ref_c[0][inside])
    np.testing.assert_array_equal(face[inside], ref_c[1][inside])
    assert np.all(np.isinf(d[outside])) and np.all(face[outside] == -1) and np.isnan(C[outside]).all()


def test_cutoff_culls_only_points_far_outside_the_box_and_answers_the_rest_exactly():
    m = trimesh.creation.icosphere(subdivisions=4, radius=0.05)
    sd = SurfaceDistance(m.vertices, m.faces)
    rng = np.random.default_rng(2)
    P = rng.uniform(-0.12, 0.12, size=(2000, 3))
    exact, face_exact, C_exact, g_exact = sd.signed(P)
    cutoff = rng.uniform(0.0, 0.04, size=len(P))
    d, face, C, g = sd.signed(P, cutoff=cutoff)
    culled = face < 0
    assert culled.any() and (~culled).any()
    np.testing.assert_array_equal(culled, sd.box_distance(P)[0] > cutoff)
    assert np.all(d[culled] > cutoff[culled]) and np.all(d[culled] <= exact[culled])
    np.testing.assert_allclose(np.linalg.norm(P[culled] - C[culled], axis=1), d[culled])
    np.testing.assert_allclose(np.linalg.norm(g[culled], axis=1), 1.0)
    for a, b in ((d, exact), (face, face_exact), (C, C_exact), (g, g_exact)):
        np.testing.assert_array_equal(a[~culled], b[~culled])       # the others: the same bytes


def test_morton_key_interleaves_the_bits_of_the_three_axes():
    P = np.random.default_rng(7).uniform(-1.0, 1.0, size=(200, 3))
    lo, hi = np.array([-1.0, -0.5, -1.0]), np.array([1.0, 1.0, 0.5])
    for bits in (10, 21):
        c = (np.clip((P - lo) / (hi - lo), 0.0, 1.0 - 1e-9) * (1 << bits)).astype(np.int64)
        key = sum(((c[:, ax] >> b) & 1) << (3 * b + ax) for b in range(bits) for ax in range(3))
        np.testing.assert_array_equal(morton_key(P, lo, hi, bits), key.astype(np.uint64))


def test_bad_meshes_and_points_are_refused():
    V, F = grid_square(2, 1.0)
    with pytest.raises(ValueError):
        SurfaceDistance(V, F[:0])
    with pytest.raises(ValueError):
        SurfaceDistance(V, F).closest(np.array([[0.5, 0.5, np.nan]]))


def test_a_refitted_tree_answers_as_a_tree_built_on_the_moved_mesh():
    """refit keeps the tree's structure for new vertices: every query (closest and signed, with
    the pseudonormals of the moved mesh) is the same, bit for bit, as from a fresh build."""
    m = trimesh.creation.icosphere(subdivisions=3, radius=0.05)
    rng = np.random.default_rng(11)
    sd = SurfaceDistance(m.vertices, m.faces)
    V = m.vertices * rng.uniform(0.7, 1.3, size=(len(m.vertices), 1)) + [0.01, -0.02, 0.03]   # moved far
    sd.refit(V)
    fresh = SurfaceDistance(V, m.faces)
    P = rng.uniform(-0.09, 0.09, size=(3000, 3))
    for a, b in zip(sd.closest(P), fresh.closest(P)):
        np.testing.assert_array_equal(a, b)
    for a, b in zip(sd.signed(P), fresh.signed(P)):
        np.testing.assert_array_equal(a, b)
    assert sd.bounds[0].tolist() == fresh.bounds[0].tolist() and sd.bounds[1].tolist() == fresh.bounds[1].tolist()
    np.testing.assert_allclose(sd.closest(P)[0], brute_force_closest(P, V, m.faces).min(axis=1), rtol=0, atol=1e-15)
    with pytest.raises(ValueError):
        sd.refit(V[:-1])


def test_ray_hit_lands_on_the_first_face():
    V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 0, 1], [0, 1, 1]], float)
    F = np.array([[0, 1, 2], [3, 4, 5]])
    point, face = ray_hit(V, F, [0.2, 0.2, 5], [0, 0, -1])
    assert face == 1 and np.allclose(point, [0.2, 0.2, 1])
    assert ray_hit(V, F, [2, 2, 5], [0, 0, -1]) is None
