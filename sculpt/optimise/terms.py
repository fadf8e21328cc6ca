"""The energy terms of Section 5 as residuals (:class:`.residuals.Residual`) on plain arrays.

Every function here takes positions of points and their Jacobians with
respect to the joint vector of the trajectory point they belong to, and
returns a residual whose rows depend on at most three neighbouring trajectory
points. No robot model is needed: :mod:`.problem` feeds them from the cell's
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
"""

from __future__ import annotations

import numpy as np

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


def _stencil(X: np.ndarray, rows: np.ndarray):
    """Backward / forward differences at interior points ``rows`` (M,) of X (T, S, 3)."""
    vm = X[rows] - X[rows - 1]
    vp = X[rows + 1] - X[rows]
    nm = np.linalg.norm(vm, axis=-1)
    npl = np.linalg.norm(vp, axis=-1)
    return vm, vp, np.maximum(nm, _EPS), np.maximum(npl, _EPS)


def _proj(v_hat: np.ndarray, n: np.ndarray) -> np.ndarray:
    """d(v / |v|) / dv = (I - v_hat v_hat^T) / |v|, shape (..., 3, 3)."""
    return (np.eye(3) - v_hat[..., :, None] * v_hat[..., None, :]) / n[..., None, None]


def _three_point(dr_dm: np.ndarray, dr_dc: np.ndarray, dr_dp: np.ndarray, JX: np.ndarray,
                 rows: np.ndarray, extra: np.ndarray | None = None):
    """Chain a scalar residual's local gradients (T', S, 3) at c_{i-1}, c_i, c_{i+1} to q blocks."""
    Jm = np.einsum("tsx,tsxn->tsn", dr_dm, JX[rows - 1])
    Jc = np.einsum("tsx,tsxn->tsn", dr_dc, JX[rows])
    if extra is not None:
        Jc = Jc + extra
    Jp = np.einsum("tsx,tsxn->tsn", dr_dp, JX[rows + 1])
    Tn, S = dr_dc.shape[:2]
    J = np.stack([Jm, Jc, Jp], axis=2).reshape(Tn * S, 3, 1, -1)
    idx = np.repeat(np.stack([rows - 1, rows, rows + 1], axis=1), S, axis=0)
    return J, idx


def orthogonal(X: np.ndarray, JX: np.ndarray, R: np.ndarray, Jw: np.ndarray, rows: np.ndarray,
               relevance: np.ndarray) -> Residual:
    """Eq. 6: residual sqrt(l_ij) sin^2(angle(u_i, v_ij)), so that its square is l sin^4.

    rows (T',) interior trajectory points (i - 1 and i + 1 on the same cut); relevance (T', S) the
    weight H*_{a,tau}(d_W) of each sample (held fixed within a Newton step). u_i is the facing
    direction (column 0 of R_i); v_ij = (v_-/|v_-| + v_+/|v_+|) / 2 the local cut direction.
    Use with the quadratic activation.
    """
    rows = np.asarray(rows, dtype=np.int64)
    vm, vp, nm, npl = _stencil(X, rows)
    hm, hp = vm / nm[..., None], vp / npl[..., None]
    v = 0.5 * (hm + hp)
    nv = np.maximum(np.linalg.norm(v, axis=-1), _EPS)
    vh = v / nv[..., None]
    u = R[rows][:, None, :, 0]                                   # (T', 1, 3)
    c = np.einsum("tsx,tsx->ts", np.broadcast_to(u, vh.shape), vh)
    s2 = 1.0 - c * c
    l = 0.5 * (nm + npl)
    sl = np.sqrt(l)
    r = sl * s2
    # dr = s2 / (2 sqrt l) dl - 2 c sqrt l dc;  dc/du = vh, dc/dv = (u - c vh) / |v|
    dc_dv = (u - c[..., None] * vh) / nv[..., None]
    dv_dm = -0.5 * np.einsum("tsxy,tsx->tsy", _proj(hm, nm), dc_dv)   # (dc/dv)^T dv/dc_{i-1}
    dv_dp = 0.5 * np.einsum("tsxy,tsx->tsy", _proj(hp, npl), dc_dv)
    dv_dc = -dv_dm - dv_dp
    a = (s2 / (2.0 * sl))[..., None]
    b = (-2.0 * c * sl)[..., None]
    dr_dm = a * (-0.5 * hm) + b * dv_dm
    dr_dp = a * (0.5 * hp) + b * dv_dp
    dr_dc = a * (0.5 * (hm - hp)) + b * dv_dc
    du = _rot_column_jacobian(R[rows][:, :, 0], Jw[rows])             # (T', 3, nq)
    extra = np.einsum("tsx,txn->tsn", b * vh, du)
    J, idx = _three_point(dr_dm, dr_dc, dr_dp, JX, rows, extra)
    return Residual(r.reshape(-1, 1), idx, J, relevance.reshape(-1))


def smoothness(X: np.ndarray, JX: np.ndarray, rows: np.ndarray, relevance: np.ndarray) -> Residual:
    """Eq. 7 with the chord for the angle: residual sqrt(l_ij) (v_+/|v_+| - v_-/|v_-|) (3 per row).

    Its square is l 4 sin^2(alpha / 2) = l alpha^2 (1 + O(alpha^2)): the same penalty to second
    order, but smooth at alpha = 0 where alpha itself is not. relevance (T', S) is H*_{a,tau}(d_T).
    Use with the quadratic activation.
    """
    rows = np.asarray(rows, dtype=np.int64)
    vm, vp, nm, npl = _stencil(X, rows)
    hm, hp = vm / nm[..., None], vp / npl[..., None]
    l = 0.5 * (nm + npl)
    sl = np.sqrt(l)
    e = hp - hm
    r = sl[..., None] * e                                               # (T', S, 3)
    Pm, Pp = _proj(hm, nm), _proj(hp, npl)
    # d r / d c_{i-1} = e (dl/dc_{i-1}) / (2 sl) + sl Pm ; dl/dc_{i-1} = -hm / 2
    de = (1.0 / (2.0 * sl))[..., None, None] * e[..., :, None]         # (T', S, 3, 1)
    Dm = de * (-0.5 * hm)[..., None, :] + sl[..., None, None] * Pm
    Dp = de * (0.5 * hp)[..., None, :] + sl[..., None, None] * Pp
    Dc = de * (0.5 * (hm - hp))[..., None, :] - sl[..., None, None] * (Pm + Pp)
    Jm = np.matmul(Dm, JX[rows - 1])      # batched 3x3 products: matmul is ~5x einsum here
    Jc = np.matmul(Dc, JX[rows])
    Jp = np.matmul(Dp, JX[rows + 1])
    Tn, S = l.shape
    J = np.stack([Jm, Jc, Jp], axis=2).reshape(Tn * S, 3, 3, -1)
    idx = np.repeat(np.stack([rows - 1, rows, rows + 1], axis=1), S, axis=0)
    return Residual(r.reshape(-1, 3), idx, J, relevance.reshape(-1))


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


def _two_point(X: np.ndarray, JX: np.ndarray, rows: np.ndarray):
    d = X[rows] - X[rows - 1]                                           # (M, S, 3)
    M, S = d.shape[:2]
    idx = np.repeat(np.stack([rows - 1, rows], axis=1), S, axis=0)
    return d, idx, M, S


def tool_step(X: np.ndarray, JX: np.ndarray, rows: np.ndarray) -> Residual:
    """Eq. 10: residual -|c_i,j - c_i-1,j| for P_{-delta}; rows (M,) points i with i - 1 before them."""
    rows = np.asarray(rows, dtype=np.int64)
    d, idx, M, S = _two_point(X, JX, rows)
    n = np.linalg.norm(d, axis=-1)
    u = d / np.maximum(n, _EPS)[..., None]
    Jc = np.einsum("msx,msxn->msn", u, JX[rows])
    Jm = np.einsum("msx,msxn->msn", u, JX[rows - 1])
    J = np.stack([Jm, -Jc], axis=2).reshape(M * S, 2, 1, -1)
    return Residual(-n.reshape(-1, 1), idx, J)


def tool_regularisation(X: np.ndarray, JX: np.ndarray, rows: np.ndarray) -> Residual:
    """Eq. 11: residual c_i,j - c_i-1,j (3 per row), for the quadratic activation."""
    rows = np.asarray(rows, dtype=np.int64)
    d, idx, M, S = _two_point(X, JX, rows)
    J = np.stack([-JX[rows - 1], JX[rows]], axis=2).reshape(M * S, 2, 3, -1)
    return Residual(d.reshape(-1, 3), idx, J)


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
