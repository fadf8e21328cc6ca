"""Residuals with sparse Jacobians over trajectory points, and their assembly.

The energy of eq. 3 is a sum of terms ``weight * sum_m w_m * a(r_m)`` in the
manner of Crocoddyl: a residual vector r_m (of size ``m``) per row, which
depends on at most ``K`` trajectory points, and an activation ``a``
(:mod:`.activations`). A :class:`Residual` holds, for M rows,

- ``r`` (M, m): the residual values,
- ``idx`` (M, K): the trajectory points each row depends on (repeats allowed),
- ``J`` (M, K, m, nq): d r / d q_idx, one (m, nq) block per point,
- ``w`` (M,): non-negative row weights (held fixed within a Newton step).

:func:`assemble` turns a list of (term name, weight, residual, activation)
into the energy per term, the gradient (T, nq) and the Gauss-Newton Hessian
``sum w J^T A J`` (A the activation's Hessian in residual space, positive
semi-definite) as block bands: ``HB[o, t]`` is the (nq, nq) block of rows
``t + o`` and columns ``t``. Because rows couple neighbouring points only,
the bands are few and the Newton system is solved in O(T) (:mod:`.solver`).
"""

from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass

import numpy as np

from ..core.jit import njit
from . import activations as act


@dataclass
class Residual:
    r: np.ndarray                 #: (M, m)
    idx: np.ndarray               #: (M, K) int
    J: np.ndarray | None = None   #: (M, K, m, nq)
    w: np.ndarray | None = None   #: (M,)

    @property
    def rows(self) -> int:
        return self.r.shape[0]

    def select(self, keep: np.ndarray) -> "Residual":
        """The residual restricted to the rows ``keep`` (bool mask or index array)."""
        return Residual(self.r[keep], self.idx[keep], None if self.J is None else self.J[keep],
                        None if self.w is None else self.w[keep])

    @staticmethod
    def empty(m: int, K: int, nq: int) -> "Residual":
        return Residual(np.zeros((0, m)), np.zeros((0, K), dtype=np.int64), np.zeros((0, K, m, nq)),
                        np.zeros(0))


@dataclass(frozen=True)
class Activation:
    """Which penalty of :mod:`.activations` to apply to each residual row.

    ``kind``: ``"quadratic"`` (|r|^2), ``"one_sided"`` (P_lambda of eq. 5 on scalar r,
    parameter ``lam``), ``"smooth_step_norm"`` (H_tau(|r|) of eq. 4, parameter ``tau``).
    """

    kind: str
    param: float = 0.0
    #: one_sided only: rows within ``band`` above lambda (inactive: value and gradient 0) enter
    #: the Gauss-Newton model with the curvature they get once active, so a step sees the
    #: constraints it runs into (without it, a row just above lambda stays out of the model and
    #: every line search stops short of it: the steps shrink to nothing against it)
    band: float = 0.0

    def __call__(self, r: np.ndarray):
        """Value (M,), gradient (M, m), PSD Hessian (M, m, m) with respect to r."""
        M, m = r.shape
        if self.kind == "quadratic":
            return (r * r).sum(axis=1), 2.0 * r, np.broadcast_to(2.0 * np.eye(m), (M, m, m))
        if self.kind == "one_sided":
            if m != 1:
                raise ValueError("one_sided activation needs scalar residuals")
            v, d1, d2 = act.one_sided(r[:, 0], self.param)
            if self.band > 0:
                d2 = np.where(r[:, 0] < self.param + self.band, 2.0, d2)
            return v, d1[:, None], d2[:, None, None]
        if self.kind == "smooth_step_norm":
            return act.smooth_step_of_norm(r, self.param, psd=True)
        raise ValueError(f"unknown activation {self.kind!r}")


QUADRATIC = Activation("quadratic")


@njit(cache=True)
def _accumulate(idx, J, wg, WA, grad, HB):
    """grad[idx_k] += J_k^T wg and HB[idx_l - idx_k, idx_k] += J_l^T WA J_k for every row and
    every ordered pair (k, l) of its points with idx_l >= idx_k (an upper block is the transpose
    of a lower one, so it is not kept).

    idx (M, K), J (M, K, m, nq), wg (M, m) the weighted activation gradients, WA (M, m, m) the
    weighted activation Hessians; grad (T, nq) and HB (B + 1, T, nq, nq) are added to in place.
    One pass over the rows: no (M, nq, nq) temporaries, repeated points summed as they come."""
    M, K, m, nq = J.shape
    if m == 1:
        _accumulate_scalar(idx, J, wg, WA, grad, HB)
        return
    AJ = np.empty((m, nq))
    for r in range(M):
        for k in range(K):
            tk = idx[r, k]
            for a in range(nq):
                s = 0.0
                for i in range(m):
                    s += wg[r, i] * J[r, k, i, a]
                grad[tk, a] += s
            for i in range(m):
                for a in range(nq):
                    s = 0.0
                    for j in range(m):
                        s += WA[r, i, j] * J[r, k, j, a]
                    AJ[i, a] = s
            for l in range(K):
                o = idx[r, l] - tk
                if o < 0:
                    continue
                for a in range(nq):
                    for b in range(nq):
                        s = 0.0
                        for i in range(m):
                            s += J[r, l, i, a] * AJ[i, b]
                        HB[o, tk, a, b] += s


@njit(cache=True)
def _accumulate_scalar(idx, J, wg, WA, grad, HB):
    """:func:`_accumulate` for scalar residuals (m = 1): each block is an outer product."""
    M, K, _, nq = J.shape
    AJ = np.empty((K, nq))
    for r in range(M):
        w, A = wg[r, 0], WA[r, 0, 0]
        for k in range(K):
            tk = idx[r, k]
            for a in range(nq):
                x = J[r, k, 0, a]
                grad[tk, a] += w * x
                AJ[k, a] = A * x
        for k in range(K):
            tk = idx[r, k]
            for l in range(K):
                o = idx[r, l] - tk
                if o < 0:
                    continue
                for a in range(nq):
                    x = J[r, l, 0, a]
                    for b in range(nq):
                        HB[o, tk, a, b] += x * AJ[k, b]


class Assembly:
    """Energy, gradient and banded Gauss-Newton Hessian of a sum of terms.

    Parameters
    ----------
    T, nq : number of trajectory points and joints
    bands : number of block bands below the diagonal to keep (2 for 3-point stencils)
    scale : term name -> factor on the weight of every ``add`` of that term (the terms not named: none)
    """

    def __init__(self, T: int, nq: int, bands: int = 2, scale: dict | None = None):
        self.T, self.nq, self.bands = T, nq, bands
        self.scale = scale or {}
        # term name -> its energy, in the order the terms first add (the order of the total's sum)
        self.energy: dict[str, float] = defaultdict(float)
        self.grad = np.zeros((T, nq))
        self.HB = np.zeros((bands + 1, T, nq, nq))

    def add(self, name: str, weight: float, res: Residual, activation: Activation,
            derivatives: bool = True) -> float:
        """Add ``weight * sum w a(r)``; with ``derivatives`` also its gradient and GN Hessian."""
        w = np.ones(res.rows) if res.w is None else res.w
        if name in self.scale:
            weight = weight * self.scale[name]
        if res.rows == 0 or weight == 0.0:
            self.energy[name] += 0.0
            return 0.0
        v, g, A = activation(res.r)
        e = float(weight * np.dot(w, v))
        self.energy[name] += e
        if not derivatives:
            return e
        ww = weight * w
        if np.any(np.abs(res.idx - res.idx[:, :1]) > self.bands):
            raise ValueError(f"term {name!r} couples points further apart than {self.bands}")
        M, K = res.idx.shape
        m = res.r.shape[1]
        idx, J, wg = res.idx, res.J, ww[:, None] * g
        if activation.kind == "quadratic":
            # A = 2 w I: a row of m components is m scalar rows (the outer-product kernel)
            WA = np.repeat(2.0 * ww, m)[:, None, None]
            if m > 1:
                idx = np.repeat(idx, m, axis=0)
                J = J.transpose(0, 2, 1, 3).reshape(M * m, K, 1, -1)
                wg = wg.reshape(M * m, 1)
        else:
            WA = ww[:, None, None] * A
        _accumulate(np.ascontiguousarray(idx, dtype=np.int64), np.ascontiguousarray(J, dtype=float),
                    np.ascontiguousarray(wg, dtype=float), np.ascontiguousarray(WA, dtype=float),
                    self.grad, self.HB)
        return e

    def add_constant(self, name: str, e: float) -> None:
        """Add energy ``e`` to term ``name`` with no derivatives (a part of the term q does not change)."""
        self.energy[name] += e

    @property
    def total(self) -> float:
        return float(sum(self.energy.values()))

    def dense_hessian(self) -> np.ndarray:
        """The Hessian as a dense (T nq, T nq) matrix: for tests on tiny problems only."""
        T, nq = self.T, self.nq
        H = np.zeros((T * nq, T * nq))
        for o in range(self.bands + 1):
            for t in range(T - o):
                H[(t + o) * nq:(t + o + 1) * nq, t * nq:(t + 1) * nq] += self.HB[o, t]
                if o:
                    H[t * nq:(t + 1) * nq, (t + o) * nq:(t + o + 1) * nq] += self.HB[o, t].T
        return H


def lower_banded(HB: np.ndarray) -> np.ndarray:
    """Block bands (B+1, T, nq, nq) to LAPACK lower banded storage ``ab`` (u+1, T nq), u = (B+1) nq - 1.

    ``ab[i - j, j] = H[i, j]`` for i >= j, as :func:`scipy.linalg.solveh_banded` takes it.
    """
    B1, T, nq, _ = HB.shape
    n = T * nq
    u = B1 * nq - 1
    ab = np.zeros((u + 1, n))
    a = np.arange(nq)
    for o in range(B1):
        t = np.arange(T - o)
        # rows i = (t + o) nq + a, columns j = t nq + b
        i = (t[:, None, None] + o) * nq + a[None, :, None]
        j = t[:, None, None] * nq + a[None, None, :]
        i, j = np.broadcast_arrays(i, j)
        vals = HB[o, :T - o]
        keep = i >= j
        ab[(i - j)[keep], j[keep]] = vals[keep]
    return ab
