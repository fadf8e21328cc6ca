"""The ruled tool surface S_cut swept by the wire between consecutive wire centre lines of each
cut, and the closest point on it of each target sample (eq. 4)."""

from __future__ import annotations

import numpy as np

from ..geometry.surface import SurfaceDistance, barycentric


class SweptSurface:
    """The ruled surface S_cut swept by the wire between consecutive cut points (eq. 4).

    Parameters
    ----------
    runs : list of index arrays, the trajectory points of each cut in order (segment == cut)
    n_wire : number of wire centre-line points per trajectory point (the strip's columns)
    """

    def __init__(self, runs, n_wire: int):
        self.n_wire = n_wire
        tri, pts = [], []
        offset = 0
        for run in runs:
            run = np.asarray(run, dtype=np.int64)
            pts.append(run)
            n = len(run)
            if n >= 2:
                i = np.arange(n - 1)[:, None]
                j = np.arange(n_wire - 1)[None, :]
                a = (offset + i) * n_wire + j
                b, c, d = a + 1, a + n_wire, a + n_wire + 1
                tri.append(np.stack([a, b, c], -1).reshape(-1, 3))
                tri.append(np.stack([b, d, c], -1).reshape(-1, 3))
            offset += n
        self.points = np.concatenate(pts) if pts else np.zeros(0, np.int64)   # vertex row -> trajectory point
        self.F = np.concatenate(tri) if tri else np.zeros((0, 3), np.int64)
        self._tree = None      # SurfaceDistance over the strip, refitted at each call

    def closest(self, Xw: np.ndarray, targets: np.ndarray):
        """Closest point on S_cut of each target: distance (N,), triangle corners' trajectory points
        (N, 3), corners' wire indices (N, 3), barycentric coordinates (N, 3).

        ``Xw`` (T, n_wire, 3): wire points of every trajectory point. Exact point-triangle
        distances in a box tree over the strip's triangles, built at the first call and refitted
        to the new wire points at the next ones (the strip's triangles never change).
        """
        V = Xw[self.points].reshape(-1, 3)
        if self._tree is None:
            self._tree = SurfaceDistance(V, self.F)
        else:
            self._tree.refit(V)
        dist, face, C = self._tree.closest(targets)
        V = self._tree.V
        tri = self.F[face]
        bc = barycentric(C, V[tri[:, 0]], V[tri[:, 1]], V[tri[:, 2]])
        bc = np.clip(bc, 0.0, 1.0)
        bc /= bc.sum(axis=1, keepdims=True)
        return dist, self.points[tri // self.n_wire], tri % self.n_wire, bc
