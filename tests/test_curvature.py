"""Principal curvatures against the analytic answer: cylinder (1/r around, 0 along), sphere (1/r)."""

from __future__ import annotations

import numpy as np
import pytest

from sculpt.geometry.curvature import principal_curvatures


def cylinder_mesh(r: float = 0.02, length: float = 0.08, n_around: int = 96, n_along: int = 60):
    """Open cylinder about the z axis, z in [0, length], faces wound outward: (V, 3), (F, 3)."""
    th = np.linspace(0.0, 2 * np.pi, n_around, endpoint=False)
    z = np.linspace(0.0, length, n_along)
    TH, Z = np.meshgrid(th, z)
    V = np.stack([r * np.cos(TH).ravel(), r * np.sin(TH).ravel(), Z.ravel()], axis=1)
    idx = np.arange(n_along * n_around).reshape(n_along, n_around)
    a, b = idx[:-1, :], np.roll(idx[:-1, :], -1, axis=1)
    c, d = np.roll(idx[1:, :], -1, axis=1), idx[1:, :]
    F = np.concatenate([np.stack([a.ravel(), b.ravel(), c.ravel()], 1),
                        np.stack([a.ravel(), c.ravel(), d.ravel()], 1)]).astype(np.int64)
    return V, F


def sphere_mesh(r: float = 0.05, subdivisions: int = 4):
    import trimesh

    s = trimesh.creation.icosphere(subdivisions=subdivisions, radius=r)
    return np.asarray(s.vertices, dtype=np.float64), np.asarray(s.faces, dtype=np.int64)


def _middle(V, length=0.08, margin=0.02):
    return (V[:, 2] > margin) & (V[:, 2] < length - margin)


def test_mesh_helpers_wind_outward():
    for (V, F), drop_z in ((cylinder_mesh(), True), (sphere_mesh(), False)):
        n = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
        radial = V[F].mean(axis=1)
        if drop_z:
            radial[:, 2] = 0.0
        assert np.all(np.einsum("ij,ij->i", n, radial) > 0)


def test_cylinder_principal_directions_axial_and_circumferential():
    r = 0.02
    V, F = cylinder_mesh(r)
    c = principal_curvatures(V, F)
    m = _middle(V)
    assert c.valid[m].all()
    np.testing.assert_allclose(c.k_max[m], 1.0 / r, rtol=0.02)          # convex: positive
    assert np.abs(c.k_min[m]).max() < 0.01 / r
    axis = np.array([0.0, 0.0, 1.0])
    circ = np.stack([-V[m, 1], V[m, 0], np.zeros(m.sum())], axis=1) / r
    assert np.abs(c.d_max[m] @ axis).max() < 0.02                        # d_max circumferential
    assert np.abs(np.einsum("ij,ij->i", c.d_max[m], circ)).min() > 0.999
    assert np.abs(c.d_min[m] @ axis).min() > 0.999                       # d_min axial
    np.testing.assert_allclose(np.linalg.norm(c.d_max[m], axis=1), 1.0, atol=1e-12)
    np.testing.assert_allclose(c.magnitude, np.abs(c.k_max))
    np.testing.assert_array_equal(c.direction("max"), c.d_max)
    np.testing.assert_array_equal(c.direction("min"), c.d_min)
    with pytest.raises(ValueError):
        c.direction("mean")


def test_inside_out_cylinder_orders_by_magnitude_and_flips_sign():
    """Seen from its normals a hole is concave: k = -1/r, still the 'max' (largest |k|) direction."""
    r = 0.02
    V, F = cylinder_mesh(r)
    c = principal_curvatures(V, F[:, ::-1].copy())
    m = _middle(V)
    np.testing.assert_allclose(c.k_max[m], -1.0 / r, rtol=0.02)
    assert np.abs(c.d_max[m, 2]).max() < 0.02 and np.abs(c.d_min[m, 2]).min() > 0.999


def test_sphere_is_umbilic_with_curvature_one_over_r():
    r = 0.05
    V, F = sphere_mesh(r)
    c = principal_curvatures(V, F)
    assert c.valid.all()
    np.testing.assert_allclose(c.k_max, 1.0 / r, rtol=0.025)
    np.testing.assert_allclose(c.k_min, 1.0 / r, rtol=0.025)
    # directions tangent to the sphere
    radial = V / np.linalg.norm(V, axis=1, keepdims=True)
    assert np.abs(np.einsum("ij,ij->i", c.d_max, radial)).max() < 0.05


def test_isolated_vertex_has_no_estimate():
    V, F = sphere_mesh(0.05, 2)
    V = np.vstack([V, [[1.0, 1.0, 1.0]]])
    c = principal_curvatures(V, F)
    assert not c.valid[-1] and c.valid[:-1].all()
    assert c.k_max[-1] == 0.0 and not c.d_max[-1].any()
    empty = principal_curvatures(V, np.zeros((0, 3), dtype=np.int64))
    assert not empty.valid.any()


def test_flat_plane_has_zero_curvature_and_no_directions():
    from conftest import grid_square

    V, F = grid_square(12, 0.1)
    c = principal_curvatures(V, F)
    assert c.valid.all()
    assert np.abs(c.k_max).max() < 1e-9 and np.abs(c.k_min).max() < 1e-9
    # any direction is principal on a plane: libigl leaves them zero or in the plane
    assert np.abs(c.d_max[:, 2]).max() < 1e-9
