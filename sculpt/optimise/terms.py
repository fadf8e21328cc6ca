"""The energy terms of Section 5 as residuals (:class:`.residuals.Residual`) on plain arrays.

Every function here takes positions of points and their Jacobians with
respect to the joint vector of the trajectory point they belong to, and
returns a residual whose rows depend on at most three neighbouring trajectory
points. No robot model is needed: :mod:`.energy` feeds them from the cell's
kinematics, and the tests feed them from a small analytic chain.

Shapes: T trajectory points, S samples per point, nq joints. ``X`` (T, S, 3)
points in the workpiece frame (m), ``JX`` (T, S, 3, nq) their Jacobians;
``R`` (T, 3, 3) tool rotations (columns facing u, aligning, incline),
``Jw`` (T, 3, nq) angular velocity Jacobians; ``Jv`` (T, 3, nq) of the TCP.

Which term is which equation:

- :func:`pose_match` -- phase 1 of Section 5.1 (quadratic on position and rotation).
- :func:`surface_match` -- eq. 4 residual (target sample minus its closest point on S_cut).
- :func:`clearance`, :func:`sphere_pairs`, :func:`joint_limits` -- residuals for P_lambda (eq. 5).
- :func:`orthogonal` -- eq. 6, :func:`smoothness` -- eq. 7, :func:`joint_step` -- eqs. 8-9,
  :func:`tool_step` -- eq. 10, :func:`tool_regularisation` -- eq. 11,
  :func:`joint_hold` -- holds a joint (the turntable) still within a cut.

The joint curve's bend and rate per metre of tool travel (the cut-timing rows) are in
:mod:`.joint_curve`.
"""

from __future__ import annotations

import numpy as np

from ..core.jit import fma, njit
from .residuals import Residual

_EPS = 1e-12


def _skew_times(a: np.ndarray, J: np.ndarray) -> np.ndarray:
    """a x (J columns): (..., 3) x (..., 3, n) -> (..., 3, n)."""
    ax, ay, az = a[..., 0, None], a[..., 1, None], a[..., 2, None]
    Jx, Jy, Jz = J[..., 0, :], J[..., 1, :], J[..., 2, :]
    return np.stack([ay * Jz - az * Jy, az * Jx - ax * Jz, ax * Jy - ay * Jx], axis=-2)


def _rot_column_jacobian(col: np.ndarray, Jw: np.ndarray) -> np.ndarray:
    """d(col)/dq = w x col = -col x Jw: (T, 3), (T, 3, nq) -> (T, 3, nq)."""
    return -_skew_times(col, Jw)


def _row_index(t: np.ndarray, K: int = 1) -> np.ndarray:
    return np.asarray(t, dtype=np.int64).reshape(-1, K)


# ----------------------------------------------------------------------------- phase 1


def pose_match(points: np.ndarray, p: np.ndarray, R: np.ndarray, Jv: np.ndarray, Jw: np.ndarray,
               p_ref: np.ndarray, R_ref: np.ndarray, rotation_length_m: float) -> Residual:
    """Phase-1 pose matching (Section 5.1): residual [p - p_ref, L (R - R_ref) columns] (12 per row).

    ``points`` (M,) trajectory point of each row; p, R, Jv, Jw are per trajectory point (T, ...);
    p_ref (M, 3), R_ref (M, 3, 3). ``rotation_length_m`` L turns a rotation error into a length
    (|R - R_ref|_F = 2 sqrt(2) sin(angle / 2) for one angle).
    """
    t = np.asarray(points, dtype=np.int64)
    L = rotation_length_m
    r = np.concatenate([p[t] - p_ref, L * (R[t] - R_ref).transpose(0, 2, 1).reshape(-1, 9)], axis=1)
    Jcols = [_rot_column_jacobian(R[t][:, :, k], Jw[t]) for k in range(3)]
    J = np.concatenate([Jv[t]] + [L * Jc for Jc in Jcols], axis=1)  # (M, 12, nq)
    return Residual(r, t[:, None], J[:, None])


# ----------------------------------------------------------------------------- eq. 4


def surface_match(targets: np.ndarray, corners: np.ndarray, corner_points: np.ndarray,
                  bary: np.ndarray, X: np.ndarray, JX: np.ndarray, weights: np.ndarray) -> Residual:
    """Eq. 4 residual: target sample y minus its closest point on the swept surface S_cut.

    The closest point lies in a triangle of the ruled strip between two consecutive tool centre
    lines; it is written as ``sum_k bary_k X[corner_points_k, corners_k]`` with the triangle and
    its barycentric coordinates held fixed within one Newton step (as in ICP), so the residual is
    linear in the three corners' positions and touches at most two trajectory points.

    targets (M, 3); corner_points (M, 3) trajectory point of each triangle corner; corners (M, 3)
    sample index of each corner; bary (M, 3); weights (M,) (area of each target sample, normalised).
    Use with the activation H_tau(|r|) (``smooth_step_norm``).
    """
    C = X[corner_points, corners]                       # (M, 3 corners, 3)
    JC = JX[corner_points, corners]                     # (M, 3 corners, 3, nq)
    r = targets - np.einsum("mk,mkx->mx", bary, C)
    J = -bary[:, :, None, None] * JC                    # (M, K=3, 3, nq)
    return Residual(r, corner_points.astype(np.int64), J, weights)


# ----------------------------------------------------------------------------- eq. 5 residuals


def clearance(d: np.ndarray, normal: np.ndarray, JP: np.ndarray, points: np.ndarray,
              coef: np.ndarray | None = None, offset: np.ndarray | float = 0.0) -> Residual:
    """Signed clearance residual of points to a surface, for P_lambda (eq. 5).

    The point is ``sum_k coef_k X_k`` of K trajectory points (K = 1: a sample at a trajectory
    point; K = 2, coef 1/2: the midpoint of the swept tool surface between two of them). ``d``
    (M,) its signed distance (negative inside), ``normal`` (M, 3) d d / d point (held fixed within
    a Newton step), ``JP`` (M, K, 3, nq) the Jacobians of the K points, ``points`` (M, K) their
    trajectory points, ``offset`` subtracted from d (a sphere radius).
    """
    M = len(d)
    points = np.asarray(points, dtype=np.int64).reshape(M, -1)
    K = points.shape[1]
    coef = np.ones((M, K)) if coef is None else np.asarray(coef).reshape(M, K)
    J = coef[:, :, None, None] * np.einsum("mx,mkxn->mkn", normal, JP)[:, :, None, :]
    return Residual((d - offset)[:, None], points, J)


def sphere_pairs(ca: np.ndarray, cb: np.ndarray, ra: np.ndarray, rb: np.ndarray, Ja: np.ndarray,
                 Jb: np.ndarray, points: np.ndarray) -> Residual:
    """Self-collision residual |ca - cb| - ra - rb of sphere pairs at one trajectory point each.

    ca, cb (M, 3), radii (M,), Ja, Jb (M, 3, nq), points (M,). For P_lambda (eq. 5).
    """
    diff = ca - cb
    n = np.linalg.norm(diff, axis=1)
    u = diff / np.maximum(n, _EPS)[:, None]
    J = np.einsum("mx,mxn->mn", u, Ja - Jb)
    return Residual((n - ra - rb)[:, None], np.asarray(points, dtype=np.int64)[:, None], J[:, None, None, :])


def link_pairs(d: np.ndarray, n: np.ndarray, Ja: np.ndarray, Jb: np.ndarray, points: np.ndarray) -> Residual:
    """Self-collision residual of link pairs measured on their primitives: the signed distance d
    (M,) between witness points pa on link a and pb on link b, d = n . (pb - pa) with n (M, 3)
    the unit normal from a to b, at one trajectory point each; Ja, Jb (M, 3, nq) the velocity
    Jacobians of pa and pb held on their links (the witness points move along the surfaces
    only to second order). For P_lambda (eq. 5)."""
    J = np.einsum("mx,mxn->mn", n, Jb - Ja)
    return Residual(np.asarray(d, float)[:, None], np.asarray(points, dtype=np.int64)[:, None], J[:, None, None, :])


def joint_limits(q: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> Residual:
    """Joint-limit residuals q - lower and upper - q for every point and joint (for P_lambda, eq. 5).

    q (T, nq); lower, upper (nq,) (rad). Rows ordered (point, joint, side); joints with infinite
    limits give no rows.
    """
    T, nq = q.shape
    finite = np.isfinite(lower) & np.isfinite(upper)
    joints = np.flatnonzero(finite)
    lo = (q[:, joints] - lower[joints])
    hi = (upper[joints] - q[:, joints])
    r = np.stack([lo, hi], axis=2).reshape(-1, 1)
    t = np.repeat(np.arange(T), 2 * len(joints))
    jj = np.tile(np.repeat(joints, 2), T)
    sign = np.tile([1.0, -1.0], T * len(joints))
    J = np.zeros((len(r), 1, 1, nq))
    J[np.arange(len(r)), 0, 0, jj] = sign
    return Residual(r, t[:, None], J)


# ----------------------------------------------------------------------------- eqs. 6, 7
#
# The stencil terms are computed per (trajectory point, sample) by compiled kernels that write
# the residual, its Jacobian blocks and its index rows in place: a numpy formulation would build
# a dozen (T', S, 3, 3) temporaries and stack them. Each kernel performs the vectorised
# formulation's operations in its order (noted where it matters), so the results agree with it
# to rounding: element-wise products and sums as numpy's ufuncs (no fused multiply-adds), the
# 3x3 by 3 x nq products as OpenBLAS's dgemm behind np.matmul, the contractions over one axis as
# np.einsum's loops (as sculpt.robot.model's kernel).


@njit(cache=True, inline="always")
def _at_least_eps(x):
    """np.maximum(x, _EPS) (NaN stays NaN)."""
    return _EPS if x < _EPS else x


def _checked_rows(rows, T: int, before: int, after: int) -> np.ndarray:
    """rows as int64, refused (IndexError, as numpy's indexing would) when ``rows - before`` or
    ``rows + after`` is out of range for T points; the kernels do not check bounds."""
    rows = np.ascontiguousarray(rows, dtype=np.int64)
    if len(rows) and (rows.min() - before < -T or rows.max() + after >= T):
        bad = rows[(rows - before < -T) | (rows + after >= T)][0]
        raise IndexError(f"stencil at point {bad} reaches outside the {T} trajectory points")
    return rows


def _as_float(a: np.ndarray) -> np.ndarray:
    """a as float64, not copied when it is (any layout: the kernels index strided arrays, and a
    subset of the samples, X[:, sub], is one)."""
    return np.asarray(a, dtype=np.float64)


_TILE = 16


def _sample_major(X: np.ndarray, JX: np.ndarray) -> bool:
    """Whether the samples are the outer axis in memory (X[:, sub] is so laid out): the kernels
    then take the points in tiles of _TILE and, within a tile, each sample's points in turn, so
    that both what they read and what they write stay near what they touched last."""
    A = JX if JX.shape[-1] else X
    return bool(A.shape[0] > 1 and A.shape[1] > 1 and abs(A.strides[1]) > abs(A.strides[0]))


def _stencil_rows(kernel, X: np.ndarray, JX: np.ndarray, rows, before: int, after: int, m: int,
                  extra: tuple = ()) -> Residual:
    """The Residual of a stencil kernel over points rows (T',) and every sample of X (T, S, 3):
    one row per (point, sample), m components, on the points rows - before .. rows + after;
    ``kernel(X, JX, *extra, rows, sample_major, r, J, idx)`` fills r, J and idx."""
    T, S = X.shape[:2]
    nq = JX.shape[-1]
    K = before + after + 1
    rows = _checked_rows(rows, T, before, after)
    M = len(rows) * S
    r, J, idx = np.empty((M, m)), np.empty((M, K, m, nq)), np.empty((M, K), dtype=np.int64)
    X, JX = _as_float(X), _as_float(JX)
    kernel(X, JX, *extra, rows, _sample_major(X, JX), r, J, idx)
    return Residual(r, idx, J)


@njit(cache=True)
def _visit_order(n_rows, S, sample_major):
    """(n_rows S, 2) the (row, sample) pairs in the order the stencil kernels take them: in tiles
    of _TILE rows, each sample in turn, when ``sample_major`` (:func:`_sample_major`), else row
    by row."""
    out = np.empty((n_rows * S, 2), np.int64)
    tile = _TILE if sample_major else 1
    k = 0
    for t0 in range(0, n_rows, tile):
        for s in range(S):
            for t in range(t0, min(t0 + tile, n_rows)):
                out[k, 0], out[k, 1] = t, s
                k += 1
    return out


@njit(cache=True, inline="always")
def _two_point(rows, t, s, S, idx):
    """The stencil of row t S + s (point i = rows[t] and the one before it; idx written): i, row."""
    i = rows[t]
    row = t * S + s
    idx[row, 0] = i - 1
    idx[row, 1] = i
    return i, row


@njit(cache=True, inline="always")
def _three_point(X, rows, t, s, S, idx):
    """The stencil of row t S + s (point i = rows[t], sample s; idx written): |v_-|, |v_+| (at
    least _EPS) and v_-/|v_-|, v_+/|v_+| of v_- = c_i - c_i-1, v_+ = c_i+1 - c_i, and i."""
    i = rows[t]
    row = t * S + s
    idx[row, 0] = i - 1
    idx[row, 1] = i
    idx[row, 2] = i + 1
    m0 = X[i, s, 0] - X[i - 1, s, 0]
    m1 = X[i, s, 1] - X[i - 1, s, 1]
    m2 = X[i, s, 2] - X[i - 1, s, 2]
    p0 = X[i + 1, s, 0] - X[i, s, 0]
    p1 = X[i + 1, s, 1] - X[i, s, 1]
    p2 = X[i + 1, s, 2] - X[i, s, 2]
    nm = _at_least_eps(np.sqrt(m0 * m0 + m1 * m1 + m2 * m2))
    npl = _at_least_eps(np.sqrt(p0 * p0 + p1 * p1 + p2 * p2))
    return i, row, nm, npl, m0 / nm, m1 / nm, m2 / nm, p0 / npl, p1 / npl, p2 / npl


@njit(cache=True, inline="always")
def _orthogonal_at(t, s, X, JX, R, du, rows, S, r, J, idx):
    """Row t S + s of :func:`orthogonal` (point rows[t], sample s); du (T', 3, nq) = d u / d q."""
    nq = JX.shape[3]
    i, row, nm, npl, hm0, hm1, hm2, hp0, hp1, hp2 = _three_point(X, rows, t, s, S, idx)
    u0, u1, u2 = R[i, 0, 0], R[i, 1, 0], R[i, 2, 0]
    v0, v1, v2 = 0.5 * (hm0 + hp0), 0.5 * (hm1 + hp1), 0.5 * (hm2 + hp2)
    nv = _at_least_eps(np.sqrt(v0 * v0 + v1 * v1 + v2 * v2))
    vh0, vh1, vh2 = v0 / nv, v1 / nv, v2 / nv
    c = u0 * vh0 + u1 * vh1 + u2 * vh2
    s2 = 1.0 - c * c
    sl = np.sqrt(0.5 * (nm + npl))
    r[row, 0] = sl * s2
    # dc/dv = (u - c vh) / |v|; (dc/dv)^T dv/dc_{i-1} = -(dc/dv)^T Pm / 2, Pm = d hm / d vm
    g0, g1, g2 = (u0 - c * vh0) / nv, (u1 - c * vh1) / nv, (u2 - c * vh2) / nv
    dm0 = -0.5 * (((1.0 - hm0 * hm0) / nm) * g0 + ((0.0 - hm1 * hm0) / nm) * g1
                  + ((0.0 - hm2 * hm0) / nm) * g2)
    dm1 = -0.5 * (((0.0 - hm0 * hm1) / nm) * g0 + ((1.0 - hm1 * hm1) / nm) * g1
                  + ((0.0 - hm2 * hm1) / nm) * g2)
    dm2 = -0.5 * (((0.0 - hm0 * hm2) / nm) * g0 + ((0.0 - hm1 * hm2) / nm) * g1
                  + ((1.0 - hm2 * hm2) / nm) * g2)
    dp0 = 0.5 * (((1.0 - hp0 * hp0) / npl) * g0 + ((0.0 - hp1 * hp0) / npl) * g1
                 + ((0.0 - hp2 * hp0) / npl) * g2)
    dp1 = 0.5 * (((0.0 - hp0 * hp1) / npl) * g0 + ((1.0 - hp1 * hp1) / npl) * g1
                 + ((0.0 - hp2 * hp1) / npl) * g2)
    dp2 = 0.5 * (((0.0 - hp0 * hp2) / npl) * g0 + ((0.0 - hp1 * hp2) / npl) * g1
                 + ((1.0 - hp2 * hp2) / npl) * g2)
    a = s2 / (2.0 * sl)
    b = -2.0 * c * sl
    # dr = s2 / (2 sqrt l) dl - 2 c sqrt l dc, dl/dc_{i-1} = -hm / 2, dl/dc_{i+1} = hp / 2
    rm0 = a * (-0.5 * hm0) + b * dm0
    rm1 = a * (-0.5 * hm1) + b * dm1
    rm2 = a * (-0.5 * hm2) + b * dm2
    rp0 = a * (0.5 * hp0) + b * dp0
    rp1 = a * (0.5 * hp1) + b * dp1
    rp2 = a * (0.5 * hp2) + b * dp2
    rc0 = a * (0.5 * (hm0 - hp0)) + b * (-dm0 - dp0)
    rc1 = a * (0.5 * (hm1 - hp1)) + b * (-dm1 - dp1)
    rc2 = a * (0.5 * (hm2 - hp2)) + b * (-dm2 - dp2)
    bv0, bv1, bv2 = b * vh0, b * vh1, b * vh2
    for n in range(nq):
        J[row, 0, 0, n] = rm0 * JX[i - 1, s, 0, n] + rm1 * JX[i - 1, s, 1, n] + rm2 * JX[i - 1, s, 2, n]
        J[row, 1, 0, n] = ((rc0 * JX[i, s, 0, n] + rc1 * JX[i, s, 1, n] + rc2 * JX[i, s, 2, n])
                           + (bv0 * du[t, 0, n] + bv1 * du[t, 1, n] + bv2 * du[t, 2, n]))
        J[row, 2, 0, n] = rp0 * JX[i + 1, s, 0, n] + rp1 * JX[i + 1, s, 1, n] + rp2 * JX[i + 1, s, 2, n]


@njit(cache=True)
def _orthogonal_kernel(X, JX, R, Jw, rows, sample_major, r, J, idx):
    """:func:`orthogonal` for every (row, sample): r (T' S, 1), J (T' S, 3, 1, nq), idx (T' S, 3);
    the samples in the outer loop when they are the outer axis of X and JX in memory."""
    S = X.shape[1]
    nq = JX.shape[3]
    du = np.empty((rows.shape[0], 3, nq))
    for t in range(rows.shape[0]):
        i = rows[t]
        u0, u1, u2 = R[i, 0, 0], R[i, 1, 0], R[i, 2, 0]
        # du/dq = w x u = -(u x Jw)
        for n in range(nq):
            jx, jy, jz = Jw[i, 0, n], Jw[i, 1, n], Jw[i, 2, n]
            du[t, 0, n] = -(u1 * jz - u2 * jy)
            du[t, 1, n] = -(u2 * jx - u0 * jz)
            du[t, 2, n] = -(u0 * jy - u1 * jx)
    order = _visit_order(rows.shape[0], S, sample_major)
    for k in range(order.shape[0]):
        _orthogonal_at(order[k, 0], order[k, 1], X, JX, R, du, rows, S, r, J, idx)


def orthogonal(X: np.ndarray, JX: np.ndarray, R: np.ndarray, Jw: np.ndarray, rows: np.ndarray,
               relevance: np.ndarray) -> Residual:
    """Eq. 6: residual sqrt(l_ij) sin^2(angle(u_i, v_ij)), so that its square is l sin^4.

    rows (T',) interior trajectory points (i - 1 and i + 1 on the same cut); relevance (T', S) the
    weight H*_{a,tau}(d_W) of each sample (held fixed within a Newton step). u_i is the facing
    direction (column 0 of R_i); v_ij = (v_-/|v_-| + v_+/|v_+|) / 2 the local cut direction.
    Use with the quadratic activation.
    """
    res = _stencil_rows(_orthogonal_kernel, X, JX, rows, 1, 1, 1, (_as_float(R), _as_float(Jw)))
    res.w = relevance.reshape(-1)
    return res


@njit(cache=True, inline="always")
def _smoothness_d(hmx, hmy, hpx, hpy, eye, dex, nm, npl, sl):
    """Entry (x, y) of d r / d c_{i-1}, d r / d c_{i+1}, d r / d c_i (see :func:`_smoothness_kernel`)."""
    Pm = (eye - hmx * hmy) / nm
    Pp = (eye - hpx * hpy) / npl
    return (dex * (-0.5 * hmy) + sl * Pm, dex * (0.5 * hpy) + sl * Pp,
            dex * (0.5 * (hmy - hpy)) - sl * (Pm + Pp))


@njit(cache=True, inline="always")
def _times3(a0, a1, a2, J0, J1, J2):
    """(a0, a1, a2) . (J0, J1, J2) as OpenBLAS's dgemm behind np.matmul: fma(a2, J2, fma(a1, J1, a0 J0))."""
    return fma(a2, J2, fma(a1, J1, a0 * J0))


@njit(cache=True, inline="always")
def _smoothness_at(t, s, X, JX, rows, S, r, J, idx):
    """Row t S + s of :func:`smoothness` (point rows[t], sample s).

    With hm, hp = v_-/|v_-|, v_+/|v_+|, e = hp - hm, l = (|v_-| + |v_+|) / 2, sl = sqrt(l):
    d r / d c_{i-1} = e (dl/dc_{i-1})^T / (2 sl) + sl Pm with dl/dc_{i-1} = -hm / 2 and
    Pm = (I - hm hm^T) / |v_-| = d hm / d v_- (likewise Pp; d r / d c_i = -(the other two)).
    All 27 entries are kept in scalars (registers): the stores into J (which might alias an
    array) would force arrays to be reloaded."""
    nq = JX.shape[3]
    i, row, nm, npl, hm0, hm1, hm2, hp0, hp1, hp2 = _three_point(X, rows, t, s, S, idx)
    sl = np.sqrt(0.5 * (nm + npl))
    e0, e1, e2 = hp0 - hm0, hp1 - hm1, hp2 - hm2
    r[row, 0] = sl * e0
    r[row, 1] = sl * e1
    r[row, 2] = sl * e2
    if nq == 0:
        return
    q = 1.0 / (2.0 * sl)
    d0, d1, d2 = q * e0, q * e1, q * e2
    m00, p00, c00 = _smoothness_d(hm0, hm0, hp0, hp0, 1.0, d0, nm, npl, sl)
    m01, p01, c01 = _smoothness_d(hm0, hm1, hp0, hp1, 0.0, d0, nm, npl, sl)
    m02, p02, c02 = _smoothness_d(hm0, hm2, hp0, hp2, 0.0, d0, nm, npl, sl)
    m10, p10, c10 = _smoothness_d(hm1, hm0, hp1, hp0, 0.0, d1, nm, npl, sl)
    m11, p11, c11 = _smoothness_d(hm1, hm1, hp1, hp1, 1.0, d1, nm, npl, sl)
    m12, p12, c12 = _smoothness_d(hm1, hm2, hp1, hp2, 0.0, d1, nm, npl, sl)
    m20, p20, c20 = _smoothness_d(hm2, hm0, hp2, hp0, 0.0, d2, nm, npl, sl)
    m21, p21, c21 = _smoothness_d(hm2, hm1, hp2, hp1, 0.0, d2, nm, npl, sl)
    m22, p22, c22 = _smoothness_d(hm2, hm2, hp2, hp2, 1.0, d2, nm, npl, sl)
    Jm, Jc, Jp, out = JX[i - 1, s], JX[i, s], JX[i + 1, s], J[row]
    for n in range(nq):
        a0, a1, a2 = Jm[0, n], Jm[1, n], Jm[2, n]
        out[0, 0, n] = _times3(m00, m01, m02, a0, a1, a2)
        out[0, 1, n] = _times3(m10, m11, m12, a0, a1, a2)
        out[0, 2, n] = _times3(m20, m21, m22, a0, a1, a2)
        a0, a1, a2 = Jc[0, n], Jc[1, n], Jc[2, n]
        out[1, 0, n] = _times3(c00, c01, c02, a0, a1, a2)
        out[1, 1, n] = _times3(c10, c11, c12, a0, a1, a2)
        out[1, 2, n] = _times3(c20, c21, c22, a0, a1, a2)
        a0, a1, a2 = Jp[0, n], Jp[1, n], Jp[2, n]
        out[2, 0, n] = _times3(p00, p01, p02, a0, a1, a2)
        out[2, 1, n] = _times3(p10, p11, p12, a0, a1, a2)
        out[2, 2, n] = _times3(p20, p21, p22, a0, a1, a2)


@njit(cache=True)
def _smoothness_kernel(X, JX, rows, sample_major, r, J, idx):
    """:func:`smoothness` for every (row, sample): r (T' S, 3), J (T' S, 3, 3, nq), idx (T' S, 3);
    the samples in the outer loop when they are the outer axis of X and JX in memory."""
    S = X.shape[1]
    order = _visit_order(rows.shape[0], S, sample_major)
    for k in range(order.shape[0]):
        _smoothness_at(order[k, 0], order[k, 1], X, JX, rows, S, r, J, idx)


def smoothness(X: np.ndarray, JX: np.ndarray, rows: np.ndarray, relevance: np.ndarray) -> Residual:
    """Eq. 7 with the chord for the angle: residual sqrt(l_ij) (v_+/|v_+| - v_-/|v_-|) (3 per row).

    Its square is l 4 sin^2(alpha / 2) = l alpha^2 (1 + O(alpha^2)): the same penalty to second
    order, but smooth at alpha = 0 where alpha itself is not. relevance (T', S) is H*_{a,tau}(d_T).
    Use with the quadratic activation.
    """
    res = _stencil_rows(_smoothness_kernel, X, JX, rows, 1, 1, 3)
    res.w = relevance.reshape(-1)
    return res


# ----------------------------------------------------------------------------- eqs. 8-11


def joint_step(q: np.ndarray, rows: np.ndarray, radius_m: np.ndarray) -> Residual:
    """Eq. 9: residual r_k (1 - cos(beta / 2)), beta = q_i,k - q_i-1,k, for points ``rows`` (M,).

    radius_m (nq,) or (M, nq): the fixed estimate r~_k of eq. 8 (m), per joint or per (point,
    joint). One row per (point, joint). Quadratic.
    """
    rows = np.asarray(rows, dtype=np.int64)
    T, nq = q.shape
    beta = q[rows] - q[rows - 1]                                        # (M, nq)
    r = radius_m * (1.0 - np.cos(0.5 * beta))
    dr = radius_m * 0.5 * np.sin(0.5 * beta)
    M = len(rows)
    J = np.zeros((M, nq, 2, 1, nq))
    k = np.arange(nq)
    J[:, k, 0, 0, k] = -dr
    J[:, k, 1, 0, k] = dr
    idx = np.repeat(np.stack([rows - 1, rows], axis=1), nq, axis=0)
    return Residual(r.reshape(-1, 1), idx, J.reshape(M * nq, 2, 1, nq))


@njit(cache=True, inline="always")
def _tool_step_at(t, s, X, JX, rows, S, r, J, idx):
    """Row t S + s of :func:`tool_step` (point rows[t], sample s)."""
    nq = JX.shape[3]
    i, row = _two_point(rows, t, s, S, idx)
    d0 = X[i, s, 0] - X[i - 1, s, 0]
    d1 = X[i, s, 1] - X[i - 1, s, 1]
    d2 = X[i, s, 2] - X[i - 1, s, 2]
    n = np.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
    r[row, 0] = -n
    n = _at_least_eps(n)
    u0, u1, u2 = d0 / n, d1 / n, d2 / n
    for k in range(nq):
        J[row, 0, 0, k] = u0 * JX[i - 1, s, 0, k] + u1 * JX[i - 1, s, 1, k] + u2 * JX[i - 1, s, 2, k]
        J[row, 1, 0, k] = -(u0 * JX[i, s, 0, k] + u1 * JX[i, s, 1, k] + u2 * JX[i, s, 2, k])


@njit(cache=True)
def _tool_step_kernel(X, JX, rows, sample_major, r, J, idx):
    """:func:`tool_step` for every (row, sample): r (M S, 1), J (M S, 2, 1, nq), idx (M S, 2)."""
    S = X.shape[1]
    order = _visit_order(rows.shape[0], S, sample_major)
    for k in range(order.shape[0]):
        _tool_step_at(order[k, 0], order[k, 1], X, JX, rows, S, r, J, idx)


def tool_step(X: np.ndarray, JX: np.ndarray, rows: np.ndarray) -> Residual:
    """Eq. 10: residual -|c_i,j - c_i-1,j| for P_{-delta}; rows (M,) points i with i - 1 before them."""
    return _stencil_rows(_tool_step_kernel, X, JX, rows, 1, 0, 1)


@njit(cache=True, inline="always")
def _tool_regularisation_at(t, s, X, JX, rows, S, r, J, idx):
    """Row t S + s of :func:`tool_regularisation` (point rows[t], sample s)."""
    nq = JX.shape[3]
    i, row = _two_point(rows, t, s, S, idx)
    for x in range(3):
        r[row, x] = X[i, s, x] - X[i - 1, s, x]
        for k in range(nq):
            J[row, 0, x, k] = -JX[i - 1, s, x, k]
            J[row, 1, x, k] = JX[i, s, x, k]


@njit(cache=True)
def _tool_regularisation_kernel(X, JX, rows, sample_major, r, J, idx):
    """:func:`tool_regularisation` for every (row, sample): r (M S, 3), J (M S, 2, 3, nq), idx (M S, 2)."""
    S = X.shape[1]
    order = _visit_order(rows.shape[0], S, sample_major)
    for k in range(order.shape[0]):
        _tool_regularisation_at(order[k, 0], order[k, 1], X, JX, rows, S, r, J, idx)


def tool_regularisation(X: np.ndarray, JX: np.ndarray, rows: np.ndarray) -> Residual:
    """Eq. 11: residual c_i,j - c_i-1,j (3 per row), for the quadratic activation."""
    return _stencil_rows(_tool_regularisation_kernel, X, JX, rows, 1, 0, 3)


def joint_hold(q: np.ndarray, rows: np.ndarray, joint: int) -> Residual:
    """Residual q_i,k - q_i-1,k of one joint (the turntable) at points ``rows``: held still in a cut."""
    rows = np.asarray(rows, dtype=np.int64)
    T, nq = q.shape
    M = len(rows)
    J = np.zeros((M, 2, 1, nq))
    J[:, 0, 0, joint] = -1.0
    J[:, 1, 0, joint] = 1.0
    r = (q[rows, joint] - q[rows - 1, joint])[:, None]
    return Residual(r, np.stack([rows - 1, rows], axis=1), J)

