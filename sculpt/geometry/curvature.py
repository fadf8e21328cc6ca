"""Principal curvatures and directions per vertex (used by the re-alignment of Section 4.4, eq. 2).

The estimate is libigl's ``principal_curvature`` (a quadric fitted to the
k-ring of each vertex, Panozzo et al. 2010), checked in
``tests/test_curvature.py`` against the analytic answer on a cylinder
(1/r circumferential, 0 axial) and a sphere (1/r in every direction). The
default neighbourhood of 3 rings is within 1 % on the test cylinder (96
segments) and 1.5 % on the icosphere; 5 rings (libigl's default) reads 5 %
high there and costs half as much again.

Conventions (independent of libigl's, which have changed between releases):

- ``k_max`` is the principal curvature of **largest magnitude**, ``k_min`` the
  other one, so ``|k_max| >= |k_min|``; ``d_max`` / ``d_min`` are their unit
  directions (tangent to the surface, orthogonal, no meaningful sign).
  Ordering by magnitude (not by signed value) makes "max" mean "where the
  surface bends most", for convex and concave regions alike.
- Sign: positive where the surface bends away from its outward normal
  (convex, e.g. +1/r on a sphere whose faces wind counter-clockwise seen from
  outside), negative in concave regions.
- ``magnitude = |k_max|`` (1/m when the mesh is in metres).

Vertices where the fit fails (isolated vertices, too few neighbours) get zero
curvature and zero directions and are flagged in ``valid``. Where the surface
is exactly flat the curvatures are 0 and the directions undefined: libigl
returns zero vectors there, kept as such (``valid`` stays True).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Curvature:
    """Per-vertex principal curvatures of one mesh (all arrays indexed by vertex)."""

    k_max: np.ndarray   #: (V,) signed curvature of largest magnitude (1/length)
    k_min: np.ndarray   #: (V,) signed curvature of smallest magnitude (1/length)
    d_max: np.ndarray   #: (V, 3) unit direction of k_max (zero where undefined: flat)
    d_min: np.ndarray   #: (V, 3) unit direction of k_min (zero where undefined: flat)
    valid: np.ndarray   #: (V,) bool, False where no estimate could be made

    @property
    def magnitude(self) -> np.ndarray:
        """(V,) largest absolute principal curvature (1/length)."""
        return np.abs(self.k_max)

    def direction(self, which: str) -> np.ndarray:
        """(V, 3) principal direction of largest (``"max"``) or smallest (``"min"``) curvature magnitude."""
        if which == "max":
            return self.d_max
        if which == "min":
            return self.d_min
        raise ValueError(f"principal direction must be 'max' or 'min', found {which!r}")


def principal_curvatures(V: np.ndarray, F: np.ndarray, radius_rings: int = 3) -> Curvature:
    """Principal curvatures and directions at every vertex of a triangle mesh.

    Parameters
    ----------
    V : (n, 3) float, vertex positions (m)
    F : (m, 3) int, triangles, consistently oriented (outward normals for a closed mesh)
    radius_rings : int, size of the fitting neighbourhood in rings of edges (>= 2)

    Returns
    -------
    Curvature with (n,) / (n, 3) arrays; see the module docstring for order and sign.
    """
    import igl

    V = np.ascontiguousarray(V, dtype=np.float64)
    F = np.ascontiguousarray(F, dtype=np.int64)
    n = len(V)
    k_max = np.zeros(n)
    k_min = np.zeros(n)
    d_max = np.zeros((n, 3))
    d_min = np.zeros((n, 3))
    valid = np.zeros(n, dtype=bool)
    if len(F) == 0:
        return Curvature(k_max, k_min, d_max, d_min, valid)
    # libigl only sees referenced vertices: isolated ones have no neighbourhood to fit
    used = np.unique(F)
    remap = np.full(n, -1, dtype=np.int64)
    remap[used] = np.arange(len(used))
    pd1, pd2, pv1, pv2, bad = igl.principal_curvature(V[used], remap[F], radius=max(2, int(radius_rings)))
    pd1, pd2 = np.asarray(pd1), np.asarray(pd2)
    pv1, pv2 = np.asarray(pv1), np.asarray(pv2)
    # libigl's sign is relative to its own vertex normals, i.e. to the face winding: for outward
    # winding a convex surface comes out positive, which is the convention we promise (tested).
    swap = np.abs(pv2) > np.abs(pv1)
    kmx = np.where(swap, pv2, pv1)
    kmn = np.where(swap, pv1, pv2)
    dmx = np.where(swap[:, None], pd2, pd1)
    dmn = np.where(swap[:, None], pd1, pd2)
    ok = np.isfinite(kmx) & np.isfinite(kmn) & np.all(np.isfinite(dmx), axis=1) & np.all(np.isfinite(dmn), axis=1)
    ok[np.asarray(bad, dtype=np.int64)] = False

    def unit(d):
        ln = np.linalg.norm(d, axis=1)
        return d / np.where(ln > 0, ln, 1.0)[:, None], ln > 0

    dmx, _ = unit(dmx)
    dmn, _ = unit(dmn)
    k_max[used] = np.where(ok, kmx, 0.0)
    k_min[used] = np.where(ok, kmn, 0.0)
    d_max[used] = np.where(ok[:, None], dmx, 0.0)
    d_min[used] = np.where(ok[:, None], dmn, 0.0)
    valid[used] = ok
    return Curvature(k_max, k_min, d_max, d_min, valid)
