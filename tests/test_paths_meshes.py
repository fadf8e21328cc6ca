"""Analytic test meshes for the init-paths tests (hemisphere, seam-cut cylinder, jittered square), and their checks."""

from __future__ import annotations

import numpy as np


def hemisphere(R: float = 0.05, n_lat: int = 16, n_lon: int = 48):
    """Upper hemisphere of radius R (z >= 0), pole fan plus latitude rings; outward CCW faces; one boundary loop."""
    phi = np.linspace(0.0, np.pi / 2, n_lat + 1)[1:]
    th = np.linspace(0.0, 2 * np.pi, n_lon, endpoint=False)
    P, T = np.meshgrid(phi, th, indexing="ij")
    ring = np.stack([R * np.sin(P) * np.cos(T), R * np.sin(P) * np.sin(T), R * np.cos(P)], axis=-1).reshape(-1, 3)
    V = np.concatenate([[[0.0, 0.0, R]], ring])
    idx = 1 + np.arange(n_lat * n_lon).reshape(n_lat, n_lon)
    nxt = np.roll(idx, -1, axis=1)
    fan = np.stack([np.zeros(n_lon, dtype=np.int64), idx[0], nxt[0]], axis=1)
    a, b, c, d = idx[:-1], nxt[:-1], nxt[1:], idx[1:]
    quads = np.concatenate([np.stack([a, d, c], -1).reshape(-1, 3), np.stack([a, c, b], -1).reshape(-1, 3)])
    return V, np.concatenate([fan, quads]).astype(np.int64)


def seam_cylinder(R: float = 0.03, H: float = 0.06, n_theta: int = 48, n_h: int = 12):
    """Open cylinder cut along the seam theta = 0: a (n_h+1) x (n_theta+1) grid whose first and last
    columns coincide in space but are distinct vertices. Vertex (i, j) = id i * (n_theta + 1) + j,
    at height i * H / n_h and angle j * 2 pi / n_theta. Outward CCW faces."""
    th = np.linspace(0.0, 2 * np.pi, n_theta + 1)
    h = np.linspace(0.0, H, n_h + 1)
    Hh, Tt = np.meshgrid(h, th, indexing="ij")
    V = np.stack([R * np.cos(Tt), R * np.sin(Tt), Hh], axis=-1).reshape(-1, 3)
    V[:, :2][np.abs(V[:, :2]) < 1e-15] = 0.0
    idx = np.arange((n_h + 1) * (n_theta + 1)).reshape(n_h + 1, n_theta + 1)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, 1:].ravel(), idx[1:, :-1].ravel()
    F = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
    return V, F.astype(np.int64), idx


def jittered_square(n: int = 16, size: float = 1.0, amount: float = 0.3, seed: int = 0):
    """Flat square grid with interior vertices moved randomly in the plane by up to ``amount`` of a cell."""
    from tests.conftest import grid_square

    V, F = grid_square(n, size)
    rng = np.random.default_rng(seed)
    inner = (V[:, 0] > 1e-12) & (V[:, 0] < size - 1e-12) & (V[:, 1] > 1e-12) & (V[:, 1] < size - 1e-12)
    V[inner, :2] += (rng.random((inner.sum(), 2)) - 0.5) * amount * size / n
    return V, F


def test_meshes_are_disks_with_outward_normals():
    from sculpt.paths.boundary import boundary_loops
    from sculpt.geometry.surface import face_normals

    V, F = hemisphere()
    n, _ = face_normals(V, F)
    c = V[F].mean(axis=1)
    assert np.all(np.einsum("ij,ij->i", n, c) > 0)
    assert len(boundary_loops(F)) == 1
    V, F, _ = seam_cylinder()
    n, _ = face_normals(V, F)
    assert np.all(np.einsum("ij,ij->i", n[:, :2], V[F].mean(axis=1)[:, :2]) > 0)
    assert len(boundary_loops(F)) == 1


def grid_mesh(X: np.ndarray):
    """Triangulated grid of points X (nu, nv, 3): vertex (i, j) = id i * nv + j, two triangles per cell."""
    nu, nv = X.shape[:2]
    idx = np.arange(nu * nv).reshape(nu, nv)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    F = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)]).astype(np.int64)
    return X.reshape(-1, 3).astype(np.float64), F


def corrugated_sheet(size: float = 0.06, amplitude: float = 0.004, wavelength: float = 0.01, n: int = 60):
    """Square sheet z = A sin(2 pi x / wavelength) over [0, size]^2, normals up: ridges closer than a stroke."""
    u = np.linspace(0.0, size, n + 1)
    X, Y = np.meshgrid(u, u, indexing="ij")
    Z = amplitude * np.sin(2 * np.pi * X / wavelength)
    return grid_mesh(np.stack([X, Y, Z], axis=-1))


def folded_sheet(flat: float = 0.03, radius: float = 0.002, width: float = 0.04, n_flat: int = 15,
                 n_bend: int = 8, n_v: int = 20):
    """A sheet bent by 90 deg: flat on top (z = 0, x <= 0), a fillet of ``radius`` (n_bend facets), then
    straight down (x = radius). The profile runs in u (x, z), the sheet extends in y over [0, width].
    Developable: the facets are the flat grid's rectangles, so linear fields stay exactly harmonic.
    Returns V, F and the profile's vertex count."""
    top = np.stack([np.linspace(-flat, 0.0, n_flat + 1), np.zeros(n_flat + 1)], axis=1)
    a = np.linspace(0.0, np.pi / 2, n_bend + 1)[1:]
    bend = np.stack([radius * np.sin(a), radius * (np.cos(a) - 1.0)], axis=1)
    down = np.stack([np.full(n_flat, radius), -radius - np.linspace(0.0, flat, n_flat + 1)[1:]], axis=1)
    prof = np.concatenate([top, bend, down])
    y = np.linspace(0.0, width, n_v + 1)
    X = np.zeros((len(prof), n_v + 1, 3))
    X[..., 0] = prof[:, None, 0]
    X[..., 1] = y[None, :]
    X[..., 2] = prof[:, None, 1]
    V, F = grid_mesh(X)
    # outward (up on the top, +x on the side): flip if the first face points down
    n0 = np.cross(V[F[0, 1]] - V[F[0, 0]], V[F[0, 2]] - V[F[0, 0]])
    if n0[2] < 0:
        F = F[:, ::-1].copy()
    return V, F, len(prof)


def test_grid_meshes_are_disks_facing_out():
    from sculpt.paths.boundary import boundary_loops
    from sculpt.geometry.surface import face_normals

    V, F = corrugated_sheet()
    assert len(boundary_loops(F)) == 1 and np.all(face_normals(V, F)[0][:, 2] > 0)
    V, F, _ = folded_sheet()
    n = face_normals(V, F)[0]
    c = V[F].mean(axis=1)
    assert len(boundary_loops(F)) == 1
    assert np.all(n[np.abs(c[:, 2]) < 1e-12][:, 2] > 0.99) and np.all(n[c[:, 0] > 0.002 - 1e-9][:, 0] > 0.99)
