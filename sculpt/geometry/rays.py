"""Rays against a triangle mesh: where a click in a 3D view lands on the surface."""

from __future__ import annotations

import numpy as np


def ray_hit(V: np.ndarray, F: np.ndarray, origin, direction) -> tuple[np.ndarray, int] | None:
    """First hit of a ray with a triangle mesh (Moeller-Trumbore over every face at once).

    V (n, 3), F (m, 3); origin, direction (3,) in V's frame. Returns (point (3,), face) or None.
    """
    o = np.asarray(origin, dtype=np.float64)
    d = np.asarray(direction, dtype=np.float64)
    d = d / np.linalg.norm(d)
    A, B, C = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    e1, e2 = B - A, C - A
    p = np.cross(d, e2)
    det = np.einsum("ij,ij->i", e1, p)
    ok = np.abs(det) > 1e-18
    inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
    s = o - A
    u = np.einsum("ij,ij->i", s, p) * inv
    q = np.cross(s, e1)
    v = (q @ d) * inv
    t = np.einsum("ij,ij->i", e2, q) * inv
    hit = ok & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 0)
    if not hit.any():
        return None
    f = int(np.flatnonzero(hit)[np.argmin(t[hit])])
    return o + t[f] * d, f
