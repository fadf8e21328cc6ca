"""Residuals on the joint curve per metre of tool travel: how far each joint bends and runs per
metre the tool moves relative to the workpiece, against what the joint acceleration and speed
limits allow at the cut-speed window's lower bound (the cut-timing term of :mod:`.energy`).

Shapes as in :mod:`.terms`: q (T, nq) joint positions, p (T, 3) tool positions (m), Jv (T, 3, nq)
their Jacobians. The rows are for P_lambda: negative where a joint passes its bound.
"""

from __future__ import annotations

import numpy as np

from .residuals import Residual

_EPS = 1e-12


def _arc_steps(p: np.ndarray, Jv, lo: np.ndarray, hi: np.ndarray, h_min: np.ndarray):
    """The tool's travel over the steps lo -> hi (M,): h (M, 1) m, at least ``h_min`` (M,), and
    dh/dq at both ends (M, nq) each (zero where h is held at its floor); None without ``Jv``."""
    d = p[hi] - p[lo]
    n = np.linalg.norm(d, axis=1)
    h = np.maximum(n, h_min)[:, None]
    if Jv is None or Jv.shape[-1] == 0:
        return h, None, None
    u = np.where((n > h_min)[:, None], d / np.maximum(n, _EPS)[:, None], 0.0)
    return h, -np.einsum("mx,mxk->mk", u, Jv[lo]), np.einsum("mx,mxk->mk", u, Jv[hi])


def joint_curvature_per_length(q: np.ndarray, rows: np.ndarray, p: np.ndarray, Jv, bound: np.ndarray,
                               h_min: np.ndarray) -> Residual:
    """Residual ``1 - |q''(s)| / bound`` per (point, joint), q''(s) the joint curve's second
    derivative with respect to the tool's arc length s, by the three-point difference on the
    uneven grid of the tool's own travel ``h0 = |p_i - p_i-1|``, ``h1 = |p_i+1 - p_i|``:
    ``2 / (h0 + h1) ((q_i+1 - q_i) / h1 - (q_i - q_i-1) / h0)``.

    rows (M,) the middle points; p (T, 3) tool positions (m) and Jv (T, 3, nq) their Jacobians
    (None or zero-width: the residual's Jacobian is left zero-width, for a value-only evaluation);
    bound (nq,) rad/m^2, positive; h_min (M, 2) m, floors of h0 and h1 (a step shorter than its
    floor counts as its floor and its length's derivative as zero, so that points run together
    bound the row instead of sending it to infinity). Negative where the curve bends more than
    ``bound``: for P_lambda.
    """
    rows = np.asarray(rows, dtype=np.int64)
    h_min = np.asarray(h_min, dtype=np.float64).reshape(len(rows), 2)
    h0, a_lo, a_hi = _arc_steps(p, Jv, rows - 1, rows, h_min[:, 0])
    h1, b_lo, b_hi = _arc_steps(p, Jv, rows, rows + 1, h_min[:, 1])
    a0, a1 = q[rows] - q[rows - 1], q[rows + 1] - q[rows]
    c = 2.0 / (h0 + h1)
    coef = np.concatenate([c / h0, -c / h0 - c / h1, c / h1], axis=1)        # (M, 3)
    x = c * (a1 / h1 - a0 / h0)
    points = np.stack([rows - 1, rows, rows + 1], axis=1)
    if a_lo is None:
        return _per_joint_bound(x, None, points, bound)
    dx_h0 = -x / (h0 + h1) + c * a0 / h0 ** 2                                # (M, nq)
    dx_h1 = -x / (h0 + h1) - c * a1 / h1 ** 2
    zero = np.zeros_like(a_lo)
    # d x_j / d q_k at each stencil point through the steps' lengths: (M, 3, nq_j, nq_k)
    through = (dx_h0[:, None, :, None] * np.stack([a_lo, a_hi, zero], axis=1)[:, :, None, :]
               + dx_h1[:, None, :, None] * np.stack([zero, b_lo, b_hi], axis=1)[:, :, None, :])
    return _per_joint_bound(x, coef, points, bound, through)


def joint_rate_per_length(q: np.ndarray, rows: np.ndarray, p: np.ndarray, Jv, bound: np.ndarray,
                          h_min: np.ndarray) -> Residual:
    """Residual ``1 - |q'(s)| / bound`` per (step, joint), q'(s) = (q_i - q_i-1) / h the joint
    curve's rate per metre of tool travel over the step onto ``rows`` (M,), h = |p_i - p_i-1|
    (at least h_min (M,)); bound (nq,) rad/m, positive. For P_lambda, as
    :func:`joint_curvature_per_length`."""
    rows = np.asarray(rows, dtype=np.int64)
    h, lo, hi = _arc_steps(p, Jv, rows - 1, rows, np.asarray(h_min, dtype=np.float64))
    x = (q[rows] - q[rows - 1]) / h
    points = np.stack([rows - 1, rows], axis=1)
    if lo is None:
        return _per_joint_bound(x, None, points, bound)
    coef = np.concatenate([-1.0 / h, 1.0 / h], axis=1)
    through = (-x / h)[:, None, :, None] * np.stack([lo, hi], axis=1)[:, :, None, :]
    return _per_joint_bound(x, coef, points, bound, through)


def _per_joint_bound(x: np.ndarray, coef, points: np.ndarray, bound: np.ndarray, through=None) -> Residual:
    """Rows ``1 - |x_mj| / bound_j`` of the stencil x_m = sum_k coef_mk q_points_mk (per joint),
    ``through`` (M, K, nq, nq) the rest of d x_mj / d q_points_mk (what x depends on besides the
    stencil's weights): residual (M nq, 1), points (M nq, K), Jacobian (M nq, K, 1, nq), or
    zero-width without ``coef``."""
    M, nq = x.shape
    K = points.shape[1]
    bound = np.broadcast_to(np.asarray(bound, dtype=np.float64), (nq,))
    r = 1.0 - np.abs(x) / bound
    idx = np.repeat(points, nq, axis=0)
    if coef is None:
        return Residual(r.reshape(-1, 1), idx, np.zeros((M * nq, K, 1, 0)))
    slope = -np.sign(x) / bound                                                # d r / d x, (M, nq)
    J = np.zeros((M, nq, K, 1, nq)) if through is None else \
        (slope[:, None, :, None] * through).transpose(0, 2, 1, 3)[:, :, :, None, :].copy()
    k = np.arange(nq)
    for s in range(K):
        J[:, k, s, 0, k] += slope * coef[:, s, None]
    return Residual(r.reshape(-1, 1), idx, J.reshape(M * nq, K, 1, nq))
