"""Distance fields against analytic distances: great circles on a sphere, straight lines on a plane."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from sculpt.geometry.geodesic import (HeatGeodesic, dijkstra_distance, distance_fields, exact_distance,
    source_points)
from sculpt.geometry.mesh import mean_edge_length
from tests.conftest import grid_square

R = 0.05   # 50 mm sphere


@pytest.fixture(scope="module")
def sphere():
    s = trimesh.creation.icosphere(subdivisions=5, radius=R)      # 10242 vertices
    V, F = np.asarray(s.vertices), np.asarray(s.faces, dtype=np.int64)
    assert 9000 < len(V) < 11000
    return V, F


def great_circle(V, p):
    p = p / np.linalg.norm(p)
    return R * np.arccos(np.clip(V @ p / np.linalg.norm(V, axis=1), -1.0, 1.0))


def test_heat_on_sphere_within_5_percent_from_a_point_inside_a_face(sphere):
    V, F = sphere
    face, bary = np.array([1234]), np.array([[0.2, 0.3, 0.5]])
    p = source_points(V, F, face, bary)[0]
    true = great_circle(V, p)
    d = HeatGeodesic(V, F)(face, bary)
    h = mean_edge_length(V, F)
    far = true > 3 * h
    rel = np.abs(d - true)[far] / true[far]
    assert rel.max() < 0.05
    assert np.abs(d - true).max() < 0.5 * h                          # also near the source and the antipode


def test_heat_from_two_sources_is_the_nearer_one(sphere):
    V, F = sphere
    face = np.array([10, 4000])
    bary = np.full((2, 3), 1 / 3)
    P = source_points(V, F, face, bary)
    true = np.minimum(great_circle(V, P[0]), great_circle(V, P[1]))
    d = distance_fields(V, F, [(face, bary)], "heat")[0]
    h = mean_edge_length(V, F)
    far = true > 3 * h
    # the heat's smoothing rounds the ridge where the two fronts meet by up to about one edge length
    assert (np.abs(d - true)[far] / true[far]).mean() < 0.02
    assert np.abs(d - true).max() < h


def test_exact_on_sphere_within_5_percent():
    s = trimesh.creation.icosphere(subdivisions=4, radius=R)      # 2562 vertices: MMP is slow in tests
    V, F = np.asarray(s.vertices), np.asarray(s.faces, dtype=np.int64)
    # a source at a vertex: exact geodesics are then exact up to the polyhedral approximation
    face = np.array([777])
    bary = np.array([[1.0, 0.0, 0.0]])
    true = great_circle(V, V[F[777, 0]])
    d = exact_distance(V, F, face, bary)
    far = true > 2 * mean_edge_length(V, F)
    assert (np.abs(d - true)[far] / true[far]).max() < 0.05


def test_dijkstra_is_an_upper_bound_and_seeds_corners_exactly(sphere):
    V, F = sphere
    face, bary = np.array([1234]), np.array([[0.2, 0.3, 0.5]])
    p = source_points(V, F, face, bary)[0]
    true = great_circle(V, p)
    d = dijkstra_distance(V, F, face, bary)
    np.testing.assert_allclose(d[F[1234]], np.linalg.norm(V[F[1234]] - p, axis=1), rtol=1e-12)
    assert np.all(d >= true * (1 - 1e-3) - 1e-12)                    # edge paths are never shorter (chords)
    far = true > 0.2 * R
    assert (d[far] / true[far]).max() < 1.3                          # and not wildly longer on a fine mesh


def test_flat_square_distance_from_a_line():
    V, F = grid_square(40, 0.1)
    # a source line x = 0.03 made of points inside faces
    from sculpt.geometry.surface import SurfaceDistance

    ys = np.linspace(0.0, 0.1, 161)
    P = np.stack([np.full_like(ys, 0.03), ys, np.zeros_like(ys)], axis=1)
    _, face, bary, _ = SurfaceDistance(V, F).snap(P)
    true = np.abs(V[:, 0] - 0.03)
    h = mean_edge_length(V, F)
    for method, tol in (("heat", 0.5 * h), ("dijkstra", 1e-9), ("exact", 0.5 * h)):
        d = distance_fields(V, F, [(face, bary)], method)[0]
        assert np.abs(d - true).max() < tol, method


@pytest.mark.parametrize("method", ["heat", "exact", "dijkstra"])
def test_unreachable_component_is_infinite(method):
    V, F = grid_square(4, 0.1)
    V2 = np.concatenate([V, V + [0.0, 0.0, 1.0]])
    F2 = np.concatenate([F, F + len(V)])
    d = distance_fields(V2, F2, [(np.array([0]), np.array([[1 / 3, 1 / 3, 1 / 3]]))], method)[0]
    assert np.all(np.isfinite(d[:len(V)]))
    assert np.all(np.isinf(d[len(V):]))


def test_unknown_method_is_refused():
    V, F = grid_square(2, 0.1)
    with pytest.raises(ValueError, match="unknown geodesic method"):
        distance_fields(V, F, [(np.array([0]), np.array([[1.0, 0, 0]]))], "bogus")


def test_spd_factor_in_nested_dissection_order_solves_exactly():
    import scipy.sparse as sp
    import scipy.sparse.linalg as sla

    from sculpt.geometry.geodesic import SPDFactor, edge_graph, nested_dissection

    s = trimesh.creation.icosphere(subdivisions=3)
    V, F = np.asarray(s.vertices), np.asarray(s.faces, dtype=np.int64)
    G = edge_graph(V, F)
    order = nested_dissection(V, G, leaf=16)
    assert sorted(order.tolist()) == list(range(len(V)))                    # a permutation
    A = sp.csr_matrix(sp.diags(np.asarray(G.sum(axis=1)).ravel() + 1.0) - G)   # SPD graph Laplacian + I
    b = np.random.default_rng(1).standard_normal(len(V))
    np.testing.assert_allclose(SPDFactor(A, order).solve(b), sla.spsolve(A.tocsc(), b), rtol=1e-10, atol=1e-12)
