"""Batched forward kinematics of the cell's Pinocchio model: joint placements, Jacobians and
point velocities for T configurations at once (Section 5, "Model description").

Every query takes ``q`` of shape (T, nq). For each configuration the forward pass gives the joint
placements and the world-frame joint Jacobian ``J`` (6, nv), whose column k is the twist (v at the
world origin, omega) of joint k. All the rest works on those arrays: the velocity of a point p
carried by joint j is ``mask[j] * (Jv + Jw x p)`` with ``mask[j]`` the joints supporting j.

Motion *relative to the workpiece* (what the tool does to the clay) is the difference of the
point's world velocity as carried by the arm and as carried by the workpiece's joint, turned into
workpiece coordinates::

    J_rel = R_W^T (mask_arm - mask_wp) * (Jv + Jw x p)        (linear)
    J_rel = R_W^T (mask_arm - mask_wp) * Jw                    (angular)

so the turntable column is the (negated) effect of turning the clay under the tool. The compiled
kernels here are what :class:`sculpt.robot.model.Cell` evaluates; every Jacobian is checked
against finite differences in ``tests/test_robot_model.py``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..core.jit import fma, njit


@dataclass
class Kinematics:
    """Result of one batched forward pass (all in the world frame).

    oMi : (T, njoints, 4, 4) joint placements; J : (T, 6, nv) world joint Jacobian
    (rows v at the world origin, then omega), or None when not asked for.
    """

    oMi: np.ndarray
    J: np.ndarray | None


def point_map(Jlin: np.ndarray, Jang: np.ndarray, B: np.ndarray | None = None) -> np.ndarray:
    """(T, 4, 3 * n) matrix M with ``J(p) = [p, 1] @ M`` the (3, n) velocity Jacobian of a point.

    The point is ``B p + o`` for p in a frame with rotation B (T, 3, 3) (None: the identity) and a
    twist Jacobian whose linear rows Jlin (T, 3, n) are the velocity at o and angular rows Jang
    (T, 3, n): ``J(p) = Jlin + Jang x (B p)`` is linear in [p, 1], so all points of a frame come from
    ONE batched matrix product (no loop, no (T, S, 3, n) temporaries but the result).
    """
    T, _, n = Jlin.shape
    J = np.concatenate([Jlin, Jang], axis=1).astype(np.float64, copy=False)
    B = IDENTITY_FRAME if B is None else np.ascontiguousarray(B, dtype=np.float64)
    M = np.empty((T, 4, 3, n))
    _point_map_kernel(J, B, M)                  # the rows Jang x (B's columns), then Jlin
    return M.reshape(T, 4, 3 * n)


def inverse_transform(T: np.ndarray) -> np.ndarray:
    """Inverse of rigid transforms (..., 4, 4)."""
    out = np.zeros_like(T)
    Rt = np.swapaxes(T[..., :3, :3], -1, -2)
    out[..., :3, :3] = Rt
    out[..., :3, 3] = -np.einsum("...ij,...j->...i", Rt, T[..., :3, 3])
    out[..., 3, 3] = 1.0
    return out


@njit(cache=True, inline="always")
def _rodrigues(c, s, K, aa, n, r, k):
    """Entry (r, k) of R = c I + s [a]x + (1 - c) a a^T, summed in that order."""
    return (c * (1.0 if r == k else 0.0) + s * K[n, r, k]) + (1.0 - c) * aa[n, r, k]


@njit(cache=True, inline="always")
def _row_col(o, p, r, M, n, k):
    """Entry (r, k) of oMi[p] @ M[n], accumulated k = 0..3 with fused multiply-adds."""
    acc = o[p, r, 0] * M[n, 0, k]
    acc = fma(o[p, r, 1], M[n, 1, k], acc)
    acc = fma(o[p, r, 2], M[n, 2, k], acc)
    return fma(o[p, r, 3], M[n, 3, k], acc)


@njit(cache=True)
def forward_kernel(q, index, placement, axis, K, aa, oMi, J, jacobians):
    """Joint placements oMi (T, nj, 4, 4) and, when ``jacobians``, the world joint Jacobian J
    (T, 6, nv) of q (T, nq), written in place (the chain's arrays:
    :meth:`sculpt.robot.model.Cell._revolute_chain`).

    Per joint j with parent p, placement M, axis a and angle x: R = c I + s [a]x + (1 - c) a a^T
    (c, s = cos x, sin x), A = oMi[p] M, oMi[j] = (A_R R, A_t), w = oMi[j]_R a, J[:, v] =
    (oMi[j]_t x w, w). The operations and their order are those of the same computation in
    batched numpy (the reference the tests hold it to): matrix products accumulate k = 0, 1, ...
    with fused multiply-adds as OpenBLAS's dgemm does, oMi[j]_R @ a as its dgemv (fma(r2, a2,
    fma(r0, a0, r1 a1))), the cross product as np.cross (no fma), so results equal numpy's bit
    for bit.
    R and each row of A are kept in scalars (registers): arrays would be reloaded after every
    store into oMi, which they might alias."""
    for t in range(q.shape[0]):
        o = oMi[t]
        for r in range(4):
            for k in range(4):
                o[0, r, k] = 1.0 if r == k else 0.0
        for n in range(index.shape[0]):
            j, p, iq, iv = index[n, 0], index[n, 1], index[n, 2], index[n, 3]
            c = np.cos(q[t, iq])
            s = np.sin(q[t, iq])
            r00 = _rodrigues(c, s, K, aa, n, 0, 0)
            r01 = _rodrigues(c, s, K, aa, n, 0, 1)
            r02 = _rodrigues(c, s, K, aa, n, 0, 2)
            r10 = _rodrigues(c, s, K, aa, n, 1, 0)
            r11 = _rodrigues(c, s, K, aa, n, 1, 1)
            r12 = _rodrigues(c, s, K, aa, n, 1, 2)
            r20 = _rodrigues(c, s, K, aa, n, 2, 0)
            r21 = _rodrigues(c, s, K, aa, n, 2, 1)
            r22 = _rodrigues(c, s, K, aa, n, 2, 2)
            for r in range(3):
                a0 = _row_col(o, p, r, placement, n, 0)
                a1 = _row_col(o, p, r, placement, n, 1)
                a2 = _row_col(o, p, r, placement, n, 2)
                a3 = _row_col(o, p, r, placement, n, 3)
                o[j, r, 0] = fma(a2, r20, fma(a1, r10, a0 * r00))
                o[j, r, 1] = fma(a2, r21, fma(a1, r11, a0 * r01))
                o[j, r, 2] = fma(a2, r22, fma(a1, r12, a0 * r02))
                o[j, r, 3] = a3
            o[j, 3, 0] = 0.0
            o[j, 3, 1] = 0.0
            o[j, 3, 2] = 0.0
            o[j, 3, 3] = 1.0
            if jacobians:
                ax, ay, az = axis[n, 0], axis[n, 1], axis[n, 2]
                wx = fma(o[j, 0, 2], az, fma(o[j, 0, 0], ax, o[j, 0, 1] * ay))
                wy = fma(o[j, 1, 2], az, fma(o[j, 1, 0], ax, o[j, 1, 1] * ay))
                wz = fma(o[j, 2, 2], az, fma(o[j, 2, 0], ax, o[j, 2, 1] * ay))
                px, py, pz = o[j, 0, 3], o[j, 1, 3], o[j, 2, 3]
                J[t, 0, iv] = py * wz - pz * wy
                J[t, 1, iv] = pz * wx - px * wz
                J[t, 2, iv] = px * wy - py * wx
                J[t, 3, iv] = wx
                J[t, 4, iv] = wy
                J[t, 5, iv] = wz


# ------------------------------------------------------------ batched point kernels
#
# The kernels below compute what the same expressions in numpy compute, in its operations and
# order, so that results equal numpy's bit for bit (signed zeros included): a numpy matmul of
# stacked matrices with two or more rows is OpenBLAS's dgemm, which accumulates k = 0, 1, ...
# with fused multiply-adds from +0 (``fma(a, b, 0.0)`` first, not ``a * b``: the sign of an exact
# zero differs); an elementwise expression is evaluated as written (numba does not contract
# a * b + c without fastmath). (A one-row product, a single point, is dgemv in numpy,
# accumulated otherwise: there the kernels differ from it in the last bit.)

#: the identity rotation as a stack of one frame (1, 3, 3): :func:`point_map`'s B=None
IDENTITY_FRAME = np.eye(3)[None]


@njit(cache=True, inline="always")
def _frame_map(J, t, B, tb, M):
    """M (4, 3, nv) of :func:`point_map` for configuration t of the twist Jacobian J (T, 6, nv)
    (rows: linear, angular) and the frame rotation B[tb] (its [:3, :3]): M[j] = Jang x B[:, j]
    each (wy pz - wz py, wz px - wx pz, wx py - wy px), M[3] = Jlin."""
    nv = J.shape[2]
    for j in range(3):
        px, py, pz = B[tb, 0, j], B[tb, 1, j], B[tb, 2, j]
        for v in range(nv):
            wx, wy, wz = J[t, 3, v], J[t, 4, v], J[t, 5, v]
            M[j, 0, v] = wy * pz - wz * py
            M[j, 1, v] = wz * px - wx * pz
            M[j, 2, v] = wx * py - wy * px
    for r in range(3):
        for v in range(nv):
            M[3, r, v] = J[t, r, v]


@njit(cache=True, inline="always")
def _apply_map(h0, h1, h2, h3, m0, m1, m2, m3, out):
    """out (n,) = [h0, h1, h2, h3] @ [m0; m1; m2; m3] (rows (n,) of a flattened point map) as dgemm
    accumulates it: one contiguous loop (vectorised)."""
    for c in range(len(out)):
        out[c] = fma(h3, m3[c], fma(h2, m2[c], fma(h1, m1[c], fma(h0, m0[c], 0.0))))


@njit(cache=True)
def _point_map_kernel(J, B, out):
    """:func:`point_map` into out (T, 4, 3, nv); B (T or 1, 3+, 3+)."""
    M = np.empty((4, 3, J.shape[2]))
    for t in range(J.shape[0]):
        _frame_map(J, t, B, t if B.shape[0] > 1 else 0, M)
        out[t] = M


@njit(cache=True)
def spheres_kernel(oMi, local, link, J, eye, mask, jacobians, C, JC):
    """Sphere centres C (T, K, 3) (world) of local centres (K, 3) on joints ``link`` (K,), and when
    ``jacobians`` their velocity Jacobians JC (T, K, 3, nv) times ``mask`` (K, 3 nv) (1.0 / 0.0: the
    joints that carry the sphere, along JC[t, k] flattened). C = t + R_0 l_0 + R_1 l_1 + R_2 l_2
    summed left to right; JC = [C, 1] @ point_map(J) (``eye``: the identity frame) as dgemm."""
    T, K, nv = C.shape[0], C.shape[1], J.shape[2]
    M = np.empty((4, 3, nv))
    Mf = M.reshape(4, 3 * nv)
    JCf = JC.reshape(JC.shape[0], K, 3 * nv)
    for t in range(T):
        if jacobians:
            _frame_map(J, t, eye, 0, M)
        for k in range(K):
            j = link[k]
            l0, l1, l2 = local[k, 0], local[k, 1], local[k, 2]
            for r in range(3):
                C[t, k, r] = ((oMi[t, j, r, 3] + oMi[t, j, r, 0] * l0) + oMi[t, j, r, 1] * l1) + oMi[t, j, r, 2] * l2
            if jacobians:
                o = JCf[t, k]
                _apply_map(C[t, k, 0], C[t, k, 1], C[t, k, 2], 1.0, Mf[0], Mf[1], Mf[2], Mf[3], o)
                mk = mask[k]
                for c in range(3 * nv):
                    o[c] *= mk[c]


@njit(cache=True)
def tool_points_kernel(Ph, pose, Jt, X, JX):
    """Points Ph (S, 4) (homogeneous, tool frame) at poses (T, 4, 4): X (T, S, 3) = Ph @ pose[:3]^T
    and JX (T, S, 3, nv) = Ph @ point_map(Jt, pose[:3, :3]), as dgemm."""
    T, S, nv = X.shape[0], X.shape[1], Jt.shape[2]
    M = np.empty((4, 3, nv))
    Mf = M.reshape(4, 3 * nv)
    JXf = JX.reshape(T, S, 3 * nv)
    for t in range(T):
        _frame_map(Jt, t, pose, t, M)
        for s in range(S):
            h0, h1, h2, h3 = Ph[s, 0], Ph[s, 1], Ph[s, 2], Ph[s, 3]
            for r in range(3):
                X[t, s, r] = fma(h3, pose[t, r, 3], fma(h2, pose[t, r, 2],
                                                           fma(h1, pose[t, r, 1], fma(h0, pose[t, r, 0], 0.0))))
            _apply_map(h0, h1, h2, h3, Mf[0], Mf[1], Mf[2], Mf[3], JXf[t, s])


@njit(cache=True)
def tool_positions_kernel(P, pose, X):
    """X (T, S, 3) = P (S, 3) @ R^T (dgemm) + t of poses (T, 4, 4)."""
    for t in range(X.shape[0]):
        for s in range(X.shape[1]):
            p0, p1, p2 = P[s, 0], P[s, 1], P[s, 2]
            for r in range(3):
                X[t, s, r] = fma(p2, pose[t, r, 2], fma(p1, pose[t, r, 1], fma(p0, pose[t, r, 0], 0.0))) \
                    + pose[t, r, 3]


@njit(cache=True)
def point_jacobian_kernel(J, P, joint, support, uniform, out):
    """World velocity Jacobians out (T, N, 3, nv) of points P (T, N, 3) carried by joint[t, n]
    (joint (T or 1, N or 1)): Jv + Jw x P (as in :func:`_frame_map`), kept where ``support`` (nj, nv)
    says the joint moves the point; there +0.0 when ``uniform`` (one joint: those columns are not
    computed), else the value times 0.0 (as a mask product)."""
    T, N, nv = P.shape[0], P.shape[1], J.shape[2]
    for t in range(T):
        tj = t if joint.shape[0] > 1 else 0
        for n in range(N):
            j = joint[tj, n if joint.shape[1] > 1 else 0]
            px, py, pz = P[t, n, 0], P[t, n, 1], P[t, n, 2]
            for v in range(nv):
                on = support[j, v]
                if uniform and not on:
                    out[t, n, 0, v] = 0.0
                    out[t, n, 1, v] = 0.0
                    out[t, n, 2, v] = 0.0
                    continue
                wx, wy, wz = J[t, 3, v], J[t, 4, v], J[t, 5, v]
                a0 = J[t, 0, v] + (wy * pz - wz * py)
                a1 = J[t, 1, v] + (wz * px - wx * pz)
                a2 = J[t, 2, v] + (wx * py - wy * px)
                if not uniform:
                    m = 1.0 if on else 0.0
                    a0, a1, a2 = a0 * m, a1 * m, a2 * m
                out[t, n, 0, v] = a0
                out[t, n, 1, v] = a1
                out[t, n, 2, v] = a2


@njit(cache=True, inline="always")
def _mat44(A, B, r, c):
    """(A @ B)[r, c] of 4x4 matrices as dgemm accumulates it."""
    return fma(A[r, 3], B[3, c], fma(A[r, 2], B[2, c], fma(A[r, 1], B[1, c], fma(A[r, 0], B[0, c], 0.0))))


@njit(cache=True)
def tcp_kernel(oMi, wj, Pw, fj, Pt, J, sign, pose, Jrel):
    """:meth:`sculpt.robot.model.Cell.tool_jacobians` of joint placements oMi (T, nj, 4, 4) and the
    world Jacobian J (T, 6, nv): W = oMi[wj] Pw, X = oMi[fj] Pt, pose = inverse_transform(W) X (T, 4, 4), Jrel
    (T, 6, nv) = R_W^T [(Jv + Jw x X_t) sign; Jw sign], each by the operations of the numpy code
    (dgemm's fused accumulation, einsum's (0 + a0 b0) + a1 b1 + a2 b2 for R^T t)."""
    T, nv = oMi.shape[0], J.shape[2]
    W, X, Wi = np.empty((4, 4)), np.empty((4, 4)), np.empty((4, 4))
    lin, ang = np.empty((3, nv)), np.empty((3, nv))
    for t in range(T):
        A, F = oMi[t, wj], oMi[t, fj]
        for r in range(4):
            for c in range(4):
                W[r, c] = _mat44(A, Pw, r, c)
                X[r, c] = _mat44(F, Pt, r, c)
        for r in range(3):
            for c in range(3):
                Wi[r, c] = W[c, r]
            Wi[r, 3] = -(((0.0 + W[0, r] * W[0, 3]) + W[1, r] * W[1, 3]) + W[2, r] * W[2, 3])
            Wi[3, r] = 0.0
        Wi[3, 3] = 1.0
        for r in range(4):
            for c in range(4):
                pose[t, r, c] = _mat44(Wi, X, r, c)
        px, py, pz = X[0, 3], X[1, 3], X[2, 3]
        for v in range(nv):
            wx, wy, wz = J[t, 3, v], J[t, 4, v], J[t, 5, v]
            lin[0, v] = (J[t, 0, v] + (wy * pz - wz * py)) * sign[v]
            lin[1, v] = (J[t, 1, v] + (wz * px - wx * pz)) * sign[v]
            lin[2, v] = (J[t, 2, v] + (wx * py - wy * px)) * sign[v]
            ang[0, v] = wx * sign[v]
            ang[1, v] = wy * sign[v]
            ang[2, v] = wz * sign[v]
        for r in range(3):
            for v in range(nv):
                Jrel[t, r, v] = fma(W[2, r], lin[2, v], fma(W[1, r], lin[1, v], fma(W[0, r], lin[0, v], 0.0)))
                Jrel[t, 3 + r, v] = fma(W[2, r], ang[2, v], fma(W[1, r], ang[1, v], fma(W[0, r], ang[0, v], 0.0)))

