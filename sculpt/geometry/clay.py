"""The clay as signed distances, in batch: the target T and the current workpiece W.

The workpiece model (Section 5, "Model description"): W is the target offset outward by the stock
thickness s where no earlier patch has carved, and the target itself where one has: the stock
left by the roughing pass (Section 6.1) minus what earlier patches removed. Between the two the
stock falls off over a ramp of width s, so that d_W is continuous (see :meth:`Clay.query`). The
optimiser, the reach search and the export's re-checks all ask this one model. A pedestal's stem
(:mod:`.pedestal`) is part of both: clay at its final shape, with no stock on it.
"""

from __future__ import annotations

import numpy as np

from ..core.jit import njit
from ..core.smooth import smooth_step
from .mesh import close_base
from .pedestal import Pedestal, StemAndTarget
from .surface import SurfaceDistance


class Clay:
    """Target T and workpiece W as signed distances (negative inside), with culling.

    Parameters
    ----------
    V, F : the target mesh in the workpiece frame (m)
    stock_m : stock thickness s left on faces not yet carved
    pedestal : the stem the model stands on, or None; T and W are then the union of their solids
        with the stem's (d = min(d, d_stem)), which is never carved

    The target is closed first by the clay block it stands on (:func:`sculpt.geometry.mesh.close_base`:
    a bust's cut-off base or a relief's rim walled down to the turntable top z = 0 and capped),
    so that the signs are those of a solid there too. Signs come from the pseudonormals
    (``sculpt.geometry.surface``), except that points beside or above the bounding box count as outside
    (a hole left open elsewhere); below it they keep theirs. The workpiece frame's z is up.

    The workpiece: d_W(x) = d_T(x) - s * phi(x), phi = 1 - H_1((d_U(x) - |d_T(x)|) / s), with d_U
    the unsigned distance to the faces not yet carved and H_1 the smooth step of eq. 4. Where
    the closest point of T is on an uncut face d_U = |d_T| (phi = 1: the stock is all there); over
    carved faces phi falls to 0 within s of the uncut ones. A rule by the closest face alone
    ("offset where that face is uncut") makes d_W jump by s where the closest face changes
    kind, and a Newton step across such a jump is rejected at any length.
    """

    def __init__(self, V: np.ndarray, F: np.ndarray, stock_m: float, pedestal: Pedestal | None = None):
        # the block the target stands on closes its base: an open rim's signs flip (close_base)
        Vc, Fc, _ = close_base(V, F, floor_z=0.0)
        self.sd = SurfaceDistance(Vc, Fc)
        self.stock = float(stock_m)
        self.pedestal = pedestal
        #: T's signed distance alone (``signed(P)[0]``, its gradient ``[3]``), the stem joined to it
        self.solid = self.sd if pedestal is None else StemAndTarget(self.sd, pedestal, 0.0)
        self.carved = np.zeros(len(Fc), bool)   # the block's faces (after F's) are never carved
        self.uncut = None             # SurfaceDistance of the faces not carved, while some are
        self.lo, self.hi = self.sd.V.min(axis=0), self.sd.V.max(axis=0)
        self._cache: dict = {}
        self._last: dict = {}         # key -> (P, cutoff, answer) of the last query

    def carve(self, faces: np.ndarray) -> None:
        """Mark faces as cut to the target (after a patch is done); clears the caches."""
        self.carved[np.asarray(faces, dtype=np.int64)] = True
        keep = ~self.carved
        self.uncut = SurfaceDistance(self.sd.V, self.sd.F[keep]) if keep.any() and not keep.all() else None
        self._cache.clear()
        self._last.clear()

    def _stock(self, P: np.ndarray, dT: np.ndarray, gT: np.ndarray, face: np.ndarray):
        """Stock thickness s phi (N,) at points P (N, 3), closest faces ``face`` (N,), and its
        gradient (N, 3) (see the class)."""
        N = len(P)
        if self.carved.all():
            return np.zeros(N), np.zeros((N, 3))
        thick, grad = np.full(N, self.stock), np.zeros((N, 3))
        if self.uncut is None or self.stock <= 0:
            return thick, grad
        # where the closest face is uncut, d_U = |d_T| and the stock is all there
        k = np.flatnonzero(self.carved[face])
        if not len(k):
            return thick, grad
        P, dT, gT = P[k], dT[k], gT[k]
        # only an uncut face nearer than |d_T| + s leaves some stock: the search stops there
        dU, _, C = self.uncut.closest(P, within=np.abs(dT) + self.stock)
        some = np.isfinite(dU)
        thick[k[~some]] = 0.0
        k, P, dT, gT, dU, C = k[some], P[some], dT[some], gT[some], dU[some], C[some]
        # d_U >= |d_T| (a subset of the faces), up to rounding
        ramp, slope, _ = smooth_step(np.maximum(dU - np.abs(dT), 0.0), self.stock)
        thick[k] = self.stock * (1.0 - ramp)
        gU = (P - C) / np.maximum(dU, 1e-300)[:, None]
        grad[k] = -self.stock * slope[:, None] * (gU - np.sign(dT)[:, None] * gT)
        return thick, grad

    def query(self, P: np.ndarray, cutoff, key: str | None = None):
        """Signed distances of points P (N, 3) to T and W, with their gradients.

        Only points that may lie within ``cutoff`` of W (or T) are queried exactly: first the
        distance to the mesh's bounding box is a lower bound; then, with a ``key``, the last
        exact answer for the same point slot bounds it too (|d| moves no faster than the point),
        and its closest face starts the slot's search (the same answer, sooner). Under the box
        (not beside it) no bound holds: a point there keeps its sign (see below).
        ``cutoff`` is a number or one per point (m).
        Others get a lower bound >= cutoff and a zero gradient (every term using them is inactive
        there). Returns d_T (N,), d_W (N,), grad d_T (N, 3), grad d_W (N, 3), exact (N,) bool,
        read-only.

        With a ``key``, the same points and cutoff as that key's last query get its answer again:
        the solver evaluates an accepted step's energy first without derivatives and then, at the
        same q, with them.
        """
        P = np.ascontiguousarray(P, dtype=np.float64).reshape(-1, 3)
        N = len(P)
        cut_in = np.asarray(cutoff, dtype=np.float64)
        last = self._last.get(key) if key is not None else None
        if last is not None and last[0].shape == P.shape and last[1].shape == cut_in.shape \
                and np.array_equal(last[1], cut_in) and np.array_equal(last[0], P):
            return last[2]
        cache = self._cache.get(key) if key is not None else None
        if cache is not None and len(cache[0]) != N:
            cache = None
        P0, d0, f0 = cache if cache is not None else (_NO_POINTS, _NO_VALUES, None)
        cut = np.ascontiguousarray(np.broadcast_to(cut_in, (N,)))          # one per point allowed
        dW, near = _lower_bounds(P, self.lo, self.hi, self.stock, P0, d0, cut)
        dT = dW + self.stock
        g = np.zeros((N, 3))
        gW = np.zeros((N, 3))
        k = np.flatnonzero(near)
        if len(k):
            Pn = P[k]
            # the slot's last closest face starts the search (the same answer, found sooner)
            d, face, _, gr = self.sd.signed(Pn, hint=None if f0 is None else f0[k])
            # beside or above the mesh's bounding box a point cannot be inside the solid: an open
            # mesh's pseudonormals would call points beside its rim "inside". Below it they keep
            # their sign: under a relief (an open sheet on its block) is clay, and a flip at the
            # box's bottom plane would make the distance jump there
            out = np.any((Pn[:, :2] < self.lo[:2]) | (Pn[:, :2] > self.hi[:2]), axis=1) | (Pn[:, 2] > self.hi[2])
            flip = out & (d < 0)
            d[flip] = -d[flip]
            gr[flip] = -gr[flip]
            dT[k] = d
            g[k] = gr
            thick, gthick = self._stock(Pn, d, gr, face)
            dW[k] = d - thick
            gW[k] = gr - gthick
        if key is not None:
            # the cache is this Clay's own: updated in place
            if cache is None:
                self._cache[key] = (P.copy(), dT.copy(), np.full(N, -1, np.int64))
            else:
                P0[k], d0[k] = P[k], dT[k]
            if len(k):
                self._cache[key][2][k] = face
        if self.pedestal is not None:
            near = self._join_stem(P, cut, dT, dW, g, gW, near)
        out = (dT, dW, g, gW, near)
        for arr in out:
            arr.setflags(write=False)
        if key is not None:
            self._last[key] = (P.copy(), cut_in.copy(), out)
        return out

    def _join_stem(self, P, cut, dT, dW, g, gW, near) -> np.ndarray:
        """The stem joined to T and W in place (the smaller distance and its gradient); the
        points answered exactly: those of the mesh's answer, and those the stem is nearer
        than the cutoff."""
        dS, gS = self.pedestal.signed(P)
        for d, grad in ((dT, g), (dW, gW)):
            k = dS < d
            d[k] = dS[k]
            grad[k] = gS[k]
        return near | (dS < cut)

    def stem_distance(self, P: np.ndarray) -> np.ndarray:
        """Signed distance (N,) of points P (N, 3) to the stem alone (inf without a pedestal)."""
        if self.pedestal is None:
            return np.full(len(P), np.inf)
        return self.pedestal.signed(P)[0]


_NO_POINTS, _NO_VALUES = np.zeros((0, 3)), np.zeros(0)


@njit(cache=True)
def _lower_bounds(P, lo, hi, stock, P0, d0, cutoff):
    """Lower bound of d_W (N,) at points P (N, 3), and whether it is below ``cutoff`` (N,) (the
    points to query exactly): the distance to the box [lo, hi] minus the stock (but none under
    the box, not beside it: a point there keeps its sign, which may be negative); with a cache
    (P0 (N, 3), d0 (N,) lower bounds of d_T there; empty without), also d0 - |P - P0| - stock.
    Where the bound is below the cutoff it is the cutoff (the caller answers those exactly)."""
    N = len(P)
    lb = np.empty(N)
    near = np.empty(N, np.bool_)
    cached = len(P0) == N
    for i in range(N):
        sq = 0.0
        for a in range(3):
            t = max(lo[a] - P[i, a], P[i, a] - hi[a], 0.0)
            sq += t * t
        b = np.sqrt(sq) - stock
        if P[i, 2] < lo[2] and lo[0] <= P[i, 0] <= hi[0] and lo[1] <= P[i, 1] <= hi[1]:
            b = -np.inf
        if cached:
            e0, e1, e2 = P[i, 0] - P0[i, 0], P[i, 1] - P0[i, 1], P[i, 2] - P0[i, 2]
            b = max(b, d0[i] - stock - np.sqrt(e0 * e0 + e1 * e1 + e2 * e2))
        near[i] = b < cutoff[i]
        lb[i] = max(b, cutoff[i])
    return lb, near
