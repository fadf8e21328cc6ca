"""One Pinocchio model of the whole cell: arm, turntable, workpiece and tool frames (Section 5).

The model
---------
The arm chain is read from a URDF (the shipped UR5, ``ur5.urdf``, or
``robot.urdf`` of cell.json) and its root placed at ``robot.base_pose`` in the
world. When the cell has a turntable, it is one more revolute joint about the
turntable top's +z, attached to the universe and appended LAST, so the
decision vector is ``q = (arm joints..., turntable angle)`` (Section 5, "Model
description": the turntable is simply a 7th joint). The workpiece frame sits on
the turntable joint at ``workpiece.pose`` (on the universe when there is no
turntable); one TCP frame per tool sits on the flange at
``Tool.flange_to_tool``.

Batched kinematics
------------------
Every query takes ``q`` of shape (T, nq). For each configuration one call of
``pinocchio.computeJointJacobians`` gives the joint placements and the
world-frame joint Jacobian ``data.J`` (6, nv), whose column k is the twist
(v at the world origin, omega) of joint k. All the rest is vectorised numpy on
those arrays: the velocity of a point p carried by joint j is
``mask[j] * (Jv + Jw x p)`` with ``mask[j]`` the joints supporting j.

Motion *relative to the workpiece* (what the tool does to the clay) is the
difference of the point's world velocity as carried by the arm and as carried
by the workpiece's joint, turned into workpiece coordinates::

    J_rel = R_W^T (mask_arm - mask_wp) * (Jv + Jw x p)        (linear)
    J_rel = R_W^T (mask_arm - mask_wp) * Jw                    (angular)

so the turntable column is the (negated) effect of turning the clay under the
tool. Every Jacobian here is checked against finite differences in
``tests/test_robot_model.py``.

Model (read-only, shared) and data (scratch of one evaluation) are separate:
:meth:`Cell.make_data` returns a fresh scratch; hot loops pass one in.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..core.config import pose_matrix
from ..core.errors import UserError
from ..core.jit import fma, njit

URDF_DIR = Path(__file__).resolve().parent
SHIPPED_ROBOTS = {"ur5": URDF_DIR / "ur5.urdf"}


def _se3(T: np.ndarray):
    import pinocchio as pin

    return pin.SE3(np.ascontiguousarray(T[:3, :3]), np.ascontiguousarray(T[:3, 3]))


def point_map(Jlin: np.ndarray, Jang: np.ndarray, B: np.ndarray | None = None) -> np.ndarray:
    """(T, 4, 3 * n) matrix M with ``J(p) = [p, 1] @ M`` the (3, n) velocity Jacobian of a point.

    The point is ``B p + o`` for p in a frame with rotation B (T, 3, 3) (None: the identity) and a
    twist Jacobian whose linear rows Jlin (T, 3, n) are the velocity at o and angular rows Jang
    (T, 3, n): ``J(p) = Jlin + Jang x (B p)`` is linear in [p, 1], so all points of a frame come from
    ONE batched matrix product (no loop, no (T, S, 3, n) temporaries but the result).
    """
    T, _, n = Jlin.shape
    J = np.concatenate([Jlin, Jang], axis=1).astype(np.float64, copy=False)
    B = _EYE if B is None else np.ascontiguousarray(B, dtype=np.float64)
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
def _forward_kernel(q, index, placement, axis, K, aa, oMi, J, jacobians):
    """Joint placements oMi (T, nj, 4, 4) and, when ``jacobians``, the world joint Jacobian J
    (T, 6, nv) of q (T, nq), written in place (chain arrays: :meth:`Cell._revolute_chain`).

    Per joint j with parent p, placement M, axis a and angle x: R = c I + s [a]x + (1 - c) a a^T
    (c, s = cos x, sin x), A = oMi[p] M, oMi[j] = (A_R R, A_t), w = oMi[j]_R a, J[:, v] =
    (oMi[j]_t x w, w). The operations and their order are those of the numpy batched code this
    replaced: matrix products accumulate k = 0, 1, ... with fused multiply-adds as OpenBLAS's
    dgemm does, oMi[j]_R @ a as its dgemv (fma(r2, a2, fma(r0, a0, r1 a1))), the cross product
    as np.cross (no fma), so results match it bit for bit on the machine it was checked on.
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
# The kernels below compute what the numpy code they replaced did, in its operations and order,
# so that results match it bit for bit (signed zeros included) on the machine they were checked
# on: a numpy matmul of stacked matrices with two or more rows is OpenBLAS's dgemm, which
# accumulates k = 0, 1, ... with fused multiply-adds from +0 (``fma(a, b, 0.0)`` first, not
# ``a * b``: the sign of an exact zero differs); an elementwise expression is evaluated as
# written (numba does not contract a * b + c without fastmath). (A one-row product, a single
# point, is dgemv in numpy, accumulated otherwise: there the kernels differ from it in the
# last bit.)

_EYE = np.eye(3)[None]                      # the identity frame of point_map(B=None), (1, 3, 3)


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
def _spheres_kernel(oMi, local, link, J, eye, mask, jacobians, C, JC):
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
def _tool_points_kernel(Ph, pose, Jt, X, JX):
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
def _tool_positions_kernel(P, pose, X):
    """X (T, S, 3) = P (S, 3) @ R^T (dgemm) + t of poses (T, 4, 4)."""
    for t in range(X.shape[0]):
        for s in range(X.shape[1]):
            p0, p1, p2 = P[s, 0], P[s, 1], P[s, 2]
            for r in range(3):
                X[t, s, r] = fma(p2, pose[t, r, 2], fma(p1, pose[t, r, 1], fma(p0, pose[t, r, 0], 0.0))) \
                    + pose[t, r, 3]


@njit(cache=True)
def _point_jacobian_kernel(J, P, joint, support, uniform, out):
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
def _tcp_kernel(oMi, wj, Pw, fj, Pt, J, sign, pose, Jrel):
    """:meth:`Cell.tool_jacobians` of joint placements oMi (T, nj, 4, 4) and the world Jacobian J
    (T, 6, nv): W = oMi[wj] Pw, X = oMi[fj] Pt, pose = inverse_transform(W) X (T, 4, 4), Jrel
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


#: deg: a table turn at most this much longer than the other way round still counts as the short
#: way (about a half turn either way is as good; the export keeps the trajectory's direction there)
TURN_TIE_DEG = 10.0


@dataclass
class Kinematics:
    """Result of one batched forward pass (all in the world frame).

    oMi : (T, njoints, 4, 4) joint placements; J : (T, 6, nv) world joint Jacobian
    (rows v at the world origin, then omega), or None when not asked for.
    """

    oMi: np.ndarray
    J: np.ndarray | None


class CellData:
    """Scratch of the cell's evaluations: a ``pinocchio.Data`` plus nothing that outlives a call."""

    def __init__(self, model):
        self.pin = model.createData()


class Cell:
    """The robot cell. Build with :meth:`from_config`; see the package docstring for the API."""

    # ---------------------------------------------------------------- building

    @classmethod
    def from_config(cls, cell: dict, tools: dict | None = None) -> "Cell":
        """Build the cell from a loaded cell.json (``sculpt.core.config.load_cell``) and its tools
        (``sculpt.robot.tool.tools_from_cell``; built from ``cell`` when None)."""
        from .tool import tools_from_cell

        if tools is None:
            tools = tools_from_cell(cell)
        return cls(cell, tools)

    def __init__(self, cell: dict, tools: dict):
        import pinocchio as pin

        self.config = cell
        self.file = cell.get("_path")
        robot = cell.get("robot", {}) or {}
        self.urdf_path = self._urdf_path(cell, robot)
        try:
            arm = pin.buildModelFromUrdf(str(self.urdf_path))
        except Exception as e:  # pinocchio raises ValueError/RuntimeError on malformed files
            raise UserError(f"cannot read the URDF {self.urdf_path}: {e}", file=self.file,
                            field="robot.urdf") from None
        if arm.nq != 6 or arm.nv != 6 or any(arm.joints[j].nq != 1 for j in range(1, arm.njoints)):
            raise UserError(f"expected a 6-axis arm of revolute joints, the URDF {self.urdf_path} has "
                            f"nq={arm.nq} over {arm.njoints - 1} joints", file=self.file, field="robot.urdf")
        flange = robot.get("flange_frame", "tool0")
        if not arm.existFrame(flange):
            raise UserError(f"the URDF {self.urdf_path.name} has no frame {flange!r} (frames: "
                            f"{', '.join(f.name for f in arm.frames)})", file=self.file, field="robot.flange_frame")
        self.flange_name = flange
        self.base_pose = pose_matrix(robot.get("base_pose"))
        base = _se3(self.base_pose)
        for j in range(1, arm.njoints):
            if arm.parents[j] == 0:
                arm.jointPlacements[j] = base * arm.jointPlacements[j]
        for f in arm.frames:
            if f.parentJoint == 0 and f.name != "universe":
                f.placement = base * f.placement
        self.arm_nq = 6
        model = arm
        self.turntable = cell.get("turntable")
        self.turntable_joint = None
        if self.turntable is not None:
            tt = self.turntable
            lo, hi = np.radians(tt.get("limits_deg", [-360.0, 360.0]))
            if not lo < hi:
                raise UserError(f"expected lower < upper, found {tt.get('limits_deg')}", file=self.file,
                                field="turntable.limits_deg")
            self.turntable_pose = pose_matrix(tt.get("pose"))
            self.turntable_joint = model.addJoint(
                0, pin.JointModelRZ(), _se3(self.turntable_pose), "turntable",
                np.array([1e3]), np.array([np.radians(tt.get("speed_deg_s", 30.0))]), np.array([lo]), np.array([hi]))
            model.appendBodyToJoint(self.turntable_joint, pin.Inertia.FromCylinder(
                5.0, tt.get("radius_mm", 150.0) * 1e-3, tt.get("height_mm", 60.0) * 1e-3), pin.SE3.Identity())
            model.addJointFrame(self.turntable_joint, 0)
            self.turntable_step = np.radians(tt.get("step_deg", 1.8))
        else:
            self.turntable_pose = None
            self.turntable_step = None
        self.workpiece_joint = 0 if self.turntable_joint is None else self.turntable_joint
        self.workpiece_placement = pose_matrix((cell.get("workpiece") or {}).get("pose"))
        model.addFrame(pin.Frame("workpiece", self.workpiece_joint, _se3(self.workpiece_placement),
                                 pin.FrameType.OP_FRAME))
        fid = model.getFrameId(flange)
        self.flange_joint = int(model.frames[fid].parentJoint)
        self.flange_placement = np.array(model.frames[fid].placement.homogeneous)  # flange in its joint frame
        self.tools = dict(tools)
        self.tool_joint_placement = {}
        for name, tool in self.tools.items():
            P = self.flange_placement @ tool.flange_to_tool
            self.tool_joint_placement[name] = P
            model.addFrame(pin.Frame(f"tcp_{name}", self.flange_joint, _se3(P), pin.FrameType.OP_FRAME))
        self.model = model
        self.nq = model.nq
        self.has_turntable = self.turntable_joint is not None
        self.joint_names = [model.names[j] for j in range(1, model.njoints)]
        self.link_names = self._link_names()
        self.lower = np.array(model.lowerPositionLimit, dtype=float)
        self.upper = np.array(model.upperPositionLimit, dtype=float)
        self.velocity_limit = np.array(model.velocityLimit, dtype=float)
        self._apply_limits(cell.get("limits") or {})
        # support[j, k]: joint k moves joint j's body (nv columns)
        self.support = np.zeros((model.njoints, model.nv), dtype=bool)
        for j in range(1, model.njoints):
            for k in model.supports[j]:
                if k > 0:
                    self.support[j, model.idx_vs[k]] = True
        self.sign_rel = self.support[self.flange_joint].astype(float) - self.support[self.workpiece_joint]
        rest = np.radians(np.asarray(cell.get("rest_q_deg", [0.0, -90.0, 90.0, -90.0, -90.0, 0.0]), dtype=float))
        self.rest_q = np.zeros(self.nq)
        self.rest_q[:len(rest)] = rest[:self.nq]
        bad = np.flatnonzero((self.rest_q < self.lower - 1e-12) | (self.rest_q > self.upper + 1e-12))
        if len(bad):
            raise UserError(f"rest pose joint {self.joint_names[bad[0]]} = {np.degrees(self.rest_q[bad[0]]):g} deg "
                            f"is outside its limits [{np.degrees(self.lower[bad[0]]):g}, "
                            f"{np.degrees(self.upper[bad[0]]):g}] deg", file=self.file, field="rest_q_deg")
        self._data = self.make_data()
        self._chain = self._revolute_chain()
        self.shoulder, self.arm_reach = self._reach()
        self._check_workpiece_reach()
        from .collision import CollisionModel

        self.collision = CollisionModel(self)

    def _reach(self) -> tuple[np.ndarray, float]:
        """Shoulder point (3,) (world; origin of the second arm joint, on the first joint's axis for
        the usual arms) and arm length (m): the joint origins' chain from there to the flange at
        q = 0, which bounds the flange's distance from the shoulder."""
        kin = self.forward(np.zeros((1, self.nq)), jacobians=False)
        arm = [j for j in range(1, self.model.njoints) if j != self.turntable_joint]
        pts = [kin.oMi[0, j][:3, 3] for j in arm[1:]]
        pts.append((kin.oMi[0, self.flange_joint] @ self.flange_placement)[:3, 3])
        pts = np.array(pts)
        return pts[0], float(np.linalg.norm(np.diff(pts, axis=0), axis=1).sum())

    def workpiece_distance(self) -> float:
        """Least distance (m) from the shoulder to the workpiece origin over all turntable angles."""
        if not self.has_turntable:
            return float(np.linalg.norm(self.world_to_workpiece(self.rest_q[None])[0, :3, 3] - self.shoulder))
        q = np.tile(self.rest_q, (361, 1))
        q[:, -1] = np.clip(np.radians(np.arange(-180.0, 181.0)), self.lower[-1], self.upper[-1])
        W = self.world_to_workpiece(q)
        return float(np.linalg.norm(W[:, :3, 3] - self.shoulder, axis=1).min())

    def _check_workpiece_reach(self) -> None:
        longest = max((t.handle_length + t.depth for t in self.tools.values()), default=0.0)
        d = self.workpiece_distance()
        if d > self.arm_reach + longest:
            raise UserError(f"the workpiece origin is {d:.3f} m from the robot's shoulder, beyond its reach of "
                            f"{self.arm_reach:.3f} m plus the longest tool ({longest:.3f} m)", file=self.file,
                            field="workpiece.pose" if not self.has_turntable else "turntable.pose")

    def _urdf_path(self, cell: dict, robot: dict) -> Path:
        if robot.get("urdf"):
            p = Path(robot["urdf"])
            if not p.is_absolute():
                p = Path(cell.get("_dir", ".")) / p
            if not p.is_file():
                raise UserError(f"no such URDF file: {p}", file=cell.get("_path"), field="robot.urdf")
            return p
        name = robot.get("model", "ur5")
        if name not in SHIPPED_ROBOTS:
            raise UserError(f"unknown robot: expected one of {sorted(SHIPPED_ROBOTS)} or robot.urdf, found {name!r}",
                            file=cell.get("_path"), field="robot.model")
        return SHIPPED_ROBOTS[name]

    def _link_names(self) -> list[str]:
        """Name of the body each joint carries (the URDF child link), index = joint id."""
        import pinocchio as pin

        names = ["universe"] * self.model.njoints
        for f in self.model.frames:
            if f.type == pin.FrameType.BODY and names[f.parentJoint] == "universe" and f.parentJoint > 0:
                names[f.parentJoint] = f.name
        if self.turntable_joint is not None:
            names[self.turntable_joint] = "turntable"
        return names

    def _apply_limits(self, limits: dict) -> None:
        v = limits.get("joint_speed_rad_s")
        if v is not None:
            v = np.broadcast_to(np.asarray(v, dtype=float), (self.arm_nq,)) if np.ndim(v) == 0 else np.asarray(v, float)
            if v.shape != (self.arm_nq,) or not np.all(v > 0):
                raise UserError(f"expected one positive speed or {self.arm_nq}, found {limits['joint_speed_rad_s']!r}",
                                file=self.file, field="limits.joint_speed_rad_s")
            self.velocity_limit[:self.arm_nq] = v
        a = np.asarray(limits.get("joint_accel_rad_s2", 3.0), dtype=float)
        a = np.broadcast_to(a, (self.nq,)).copy() if a.ndim == 0 else a
        if a.shape == (self.arm_nq,) and self.has_turntable:
            a = np.concatenate([a, [a.max()]])
        if a.shape != (self.nq,) or not np.all(a > 0):
            raise UserError(f"expected one positive acceleration or one per joint, found {a.tolist()}",
                            file=self.file, field="limits.joint_accel_rad_s2")
        self.acceleration_limit = a

    # ------------------------------------------------------------------- helpers

    def make_data(self) -> CellData:
        """A fresh scratch for evaluations (one per thread / hot loop)."""
        return CellData(self.model)

    @property
    def control_period(self) -> float:
        """Robot controller period (s): ``robot.control_period_s`` or 8 ms (CB3) / 2 ms (e-Series)."""
        robot = self.config.get("robot", {}) or {}
        if robot.get("control_period_s"):
            return float(robot["control_period_s"])
        return 0.002 if robot.get("controller") == "e-series" else 0.008

    def tool(self, tool):
        """A Tool from a name or a Tool (must be one of the cell's tools)."""
        name = tool if isinstance(tool, str) else tool.name
        if name not in self.tools:
            raise UserError(f"unknown tool {name!r}: the cell has {', '.join(self.tools)}", file=self.file,
                            field="tools")
        return self.tools[name]

    def _q(self, q) -> tuple[np.ndarray, bool]:
        q = np.asarray(q, dtype=float)
        single = q.ndim == 1
        q = np.atleast_2d(q)
        if q.shape[1] != self.nq:
            raise ValueError(f"q must have {self.nq} columns ({', '.join(self.joint_names)}), got shape {q.shape}")
        return q, single

    def _revolute_chain(self):
        """The chain as arrays for :func:`_forward_kernel` when all joints are one-angle revolute
        joints (what the batched forward pass handles); else None. In Pinocchio's order (parents
        first): ``index`` (n, 4) int64 rows (joint, parent, q index, v index); ``placement``
        (n, 4, 4) in the parent; ``axis`` (n, 3); Rodrigues' constant parts ``K`` = [axis]x and
        ``aa`` = axis axis^T (n, 3, 3)."""
        axes = {"JointModelRX": (1.0, 0.0, 0.0), "JointModelRY": (0.0, 1.0, 0.0), "JointModelRZ": (0.0, 0.0, 1.0)}
        index, placement, axis, K, aa = [], [], [], [], []
        for j in range(1, self.model.njoints):
            jm = self.model.joints[j]
            kind = jm.shortname()
            if kind in axes:
                a = np.array(axes[kind])
            elif kind == "JointModelRevoluteUnaligned":
                a = np.array(jm.extract().axis, dtype=float)
            else:
                return None
            index.append((j, int(self.model.parents[j]), int(jm.idx_q), int(jm.idx_v)))
            placement.append(np.array(self.model.jointPlacements[j].homogeneous))
            axis.append(a)
            # Rodrigues' constant parts: R = c I + s [a]x + (1 - c) a a^T
            K.append([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])
            aa.append(np.outer(a, a))
        if sorted(i[3] for i in index) != list(range(self.model.nv)):
            return None                            # the kernel writes every column of J once
        n = len(index)
        return (np.array(index, dtype=np.int64).reshape(n, 4), np.array(placement, dtype=float).reshape(n, 4, 4),
                np.array(axis, dtype=float).reshape(n, 3), np.array(K, dtype=float).reshape(n, 3, 3),
                np.array(aa, dtype=float).reshape(n, 3, 3))

    def forward(self, q, data: CellData | None = None, jacobians: bool = True) -> Kinematics:
        """Joint placements (T, njoints, 4, 4) and the world joint Jacobian (T, 6, nv) of q (T, nq).

        Batched over T on Pinocchio's model (its joint placements and axes) by one compiled
        kernel (:func:`_forward_kernel`, ~1 us per configuration): a Python loop of one Pinocchio
        call per configuration spends 95 % of its time converting the results. Equal to
        :meth:`forward_pinocchio` to rounding (tests/test_robot_model.py)."""
        if self._chain is None:
            return self.forward_pinocchio(q, data, jacobians)
        q, _ = self._q(q)
        q = np.ascontiguousarray(q, dtype=np.float64)       # one compiled signature
        T, nj, nv = len(q), self.model.njoints, self.model.nv
        oMi = np.empty((T, nj, 4, 4))
        J = np.empty((T if jacobians else 0, 6, nv))
        _forward_kernel(q, *self._chain, oMi, J, bool(jacobians))
        return Kinematics(oMi, J if jacobians else None)

    def forward_pinocchio(self, q, data: CellData | None = None, jacobians: bool = True) -> Kinematics:
        """:meth:`forward` by one ``pinocchio.computeJointJacobians`` (or ``forwardKinematics``) per
        configuration."""
        import pinocchio as pin

        q, _ = self._q(q)
        data = data or self._data
        model, d = self.model, data.pin
        T, nj = len(q), model.njoints
        oMi = np.empty((T, nj, 4, 4))
        J = np.empty((T, 6, model.nv)) if jacobians else None
        for t in range(T):
            if jacobians:
                pin.computeJointJacobians(model, d, q[t])
                J[t] = d.J
            else:
                pin.forwardKinematics(model, d, q[t])
            for j in range(nj):
                oMi[t, j] = d.oMi[j].homogeneous
        return Kinematics(oMi, J)

    def point_jacobian_world(self, kin: Kinematics, joint, P: np.ndarray) -> np.ndarray:
        """World velocity Jacobian (T, ..., 3, nv) of world points P (T, ..., 3) carried by ``joint``
        (an int, or an int array matching P's middle axes)."""
        J = kin.J
        joint = np.asarray(joint)
        if joint.size and (joint == joint.flat[0]).all():
            joint = joint.flat[0]
        P = np.asarray(P)
        T, N, nv = len(P), int(np.prod(P.shape[1:-1], dtype=np.int64)), J.shape[-1]
        if joint.size == 0 or N == 0:
            return np.zeros(P.shape + (nv,))
        # one compiled pass: no (T, ..., 3, nv) temporaries but the result
        if joint.ndim == 0:
            jt = joint.reshape(1, 1)
        elif joint.ndim <= P.ndim - 2:          # the middle axes only: one row for every t
            jt = np.broadcast_to(joint, P.shape[1:-1]).reshape(1, N)
        else:
            jt = np.broadcast_to(joint, P.shape[:-1]).reshape(T, N)
        out = np.empty((T, N, 3, nv))
        _point_jacobian_kernel(np.ascontiguousarray(J, dtype=np.float64),
                               np.ascontiguousarray(P, dtype=np.float64).reshape(T, N, 3),
                               np.ascontiguousarray(jt, dtype=np.int64), self.support, joint.ndim == 0, out)
        return out.reshape(P.shape + (nv,))

    # --------------------------------------------------------------- the API

    def world_to_workpiece(self, q, data: CellData | None = None, kin: Kinematics | None = None) -> np.ndarray:
        """(T, 4, 4) pose of the workpiece frame in the world (it turns with the turntable)."""
        kin = kin or self.forward(q, data, jacobians=False)
        return kin.oMi[:, self.workpiece_joint] @ self.workpiece_placement

    def tool_poses(self, q, tool, data: CellData | None = None, kin: Kinematics | None = None) -> np.ndarray:
        """(T, 4, 4) TCP of ``tool`` in the WORKPIECE frame for q (T, nq)."""
        tool = self.tool(tool)
        kin = kin or self.forward(q, data, jacobians=False)
        X = kin.oMi[:, self.flange_joint] @ self.tool_joint_placement[tool.name]
        return inverse_transform(self.world_to_workpiece(None, kin=kin)) @ X

    def tool_world_poses(self, q, tool, data: CellData | None = None, kin: Kinematics | None = None) -> np.ndarray:
        """(T, 4, 4) TCP of ``tool`` in the world frame."""
        tool = self.tool(tool)
        kin = kin or self.forward(q, data, jacobians=False)
        return kin.oMi[:, self.flange_joint] @ self.tool_joint_placement[tool.name]

    def flange_poses(self, q, data: CellData | None = None) -> np.ndarray:
        """(T, 4, 4) flange frame (``robot.flange_frame``) in the robot BASE frame (what a UR controller
        reports as the TCP with no TCP offset; ``robot.base_pose`` removed)."""
        kin = self.forward(q, data, jacobians=False)
        return inverse_transform(self.base_pose) @ kin.oMi[:, self.flange_joint] @ self.flange_placement

    def tool_jacobians(self, q, tool, data: CellData | None = None, kin: Kinematics | None = None):
        """TCP poses (T, 4, 4) in the workpiece frame and J (T, 6, nq): rows [linear; angular]
        velocity of the TCP relative to the workpiece, in workpiece coordinates."""
        tool = self.tool(tool)
        kin = kin if kin is not None and kin.J is not None else self.forward(q, data)
        # one compiled pass over the configurations, by the operations of the numpy code:
        #   W = world_to_workpiece, X = oMi[flange] @ tool placement,
        #   lin = (Jv + Jw x X_t) * sign_rel, ang = Jw * sign_rel,
        #   Jrel = [R_W^T lin; R_W^T ang], pose = inverse_transform(W) @ X
        T, nv = len(kin.oMi), kin.J.shape[-1]
        pose, Jrel = np.empty((T, 4, 4)), np.empty((T, 6, nv))
        _tcp_kernel(np.ascontiguousarray(kin.oMi, dtype=np.float64), self.workpiece_joint, self.workpiece_placement,
                    self.flange_joint, self.tool_joint_placement[tool.name],
                    np.ascontiguousarray(kin.J, dtype=np.float64), self.sign_rel, pose, Jrel)
        return pose, Jrel

    def tool_points(self, q, tool, P_tool: np.ndarray | None = None, data: CellData | None = None,
                    kin: Kinematics | None = None, tcp=None):
        """Points P_tool (S, 3) of the tool frame (default: ``tool.samples()``) in the workpiece
        frame: X (T, S, 3) and their Jacobians J (T, S, 3, nq). ``tcp``: the (poses, J) that
        :meth:`tool_jacobians` returned for this q, to map several point sets from one of them."""
        tool = self.tool(tool)
        P_tool = tool.samples() if P_tool is None else np.asarray(P_tool, dtype=float)
        pose, Jt = self.tool_jacobians(q, tool, data, kin) if tcp is None else tcp
        Ph = np.concatenate([P_tool, np.ones((len(P_tool), 1))], axis=1)          # (S, 4)
        # X = Ph @ pose[:3]^T, JX = Ph @ point_map(Jlin, Jang, R) in one compiled pass
        T, S = len(pose), len(P_tool)
        X, JX = np.empty((T, S, 3)), np.empty((T, S, 3, Jt.shape[2]))
        _tool_points_kernel(Ph, np.ascontiguousarray(pose, dtype=np.float64),
                            np.ascontiguousarray(Jt, dtype=np.float64), X, JX)
        return X, JX

    def tool_positions(self, q, tool, P_tool: np.ndarray | None = None, data: CellData | None = None,
                       kin: Kinematics | None = None, poses: np.ndarray | None = None) -> np.ndarray:
        """Points P_tool (S, 3) of the tool frame (default ``tool.samples()``) in the workpiece
        frame, without Jacobians: X (T, S, 3). ``poses``: the :meth:`tool_poses` of this q."""
        tool = self.tool(tool)
        P_tool = tool.samples() if P_tool is None else np.asarray(P_tool, dtype=float)
        if poses is None:
            if len(q) == 0:
                return np.zeros((0, len(P_tool), 3))
            poses = self.tool_poses(np.asarray(q, dtype=float), tool, data=data, kin=kin)
        X = np.empty((len(poses), len(P_tool), 3))
        _tool_positions_kernel(np.ascontiguousarray(P_tool), np.ascontiguousarray(poses, dtype=np.float64), X)
        return X                                                    # P_tool @ R^T + t

    def tool_points_world(self, q, tool, P_tool: np.ndarray | None = None, data: CellData | None = None,
                          kin: Kinematics | None = None):
        """Points P_tool (S, 3) of the tool frame (default ``tool.samples()``) in the WORLD frame:
        X (T, S, 3) and their world velocity Jacobians (T, S, 3, nq) (turntable column zero)."""
        tool = self.tool(tool)
        P_tool = tool.samples() if P_tool is None else np.asarray(P_tool, dtype=float)
        kin = kin if kin is not None and kin.J is not None else self.forward(q, data)
        Xw = kin.oMi[:, self.flange_joint] @ self.tool_joint_placement[tool.name]
        Ph = np.concatenate([P_tool, np.ones((len(P_tool), 1))], axis=1)
        X = Ph @ np.swapaxes(Xw[:, :3, :], 1, 2)
        Xh = np.concatenate([X, np.ones(X.shape[:2] + (1,))], axis=2)
        JX = (Xh @ point_map(kin.J[:, :3], kin.J[:, 3:])).reshape(X.shape + (self.nq,))
        JX *= self.support[self.flange_joint]
        return X, JX

    def sphere_centres(self, q, tool=None, data: CellData | None = None, kin: Kinematics | None = None):
        """Collision sphere centres (T, K, 3) in the WORLD frame, radii (K,) and link (K,), without
        Jacobians (the same numbers :meth:`spheres` gives)."""
        kin = kin or self.forward(q, data, jacobians=False)
        local, radii, link = self.collision.sphere_set(tool)
        C = np.empty((len(kin.oMi), len(link), 3))
        # t + R[:, 0] l0 + R[:, 1] l1 + R[:, 2] l2 per sphere, compiled (no (T, K, 4, 4) gather)
        _spheres_kernel(np.ascontiguousarray(kin.oMi, dtype=np.float64), np.ascontiguousarray(local, dtype=np.float64),
                        np.ascontiguousarray(link, dtype=np.int64), np.zeros((0, 6, self.model.nv)), _EYE,
                        np.zeros((0, self.model.nv)), False, C, np.zeros((0, 0, 3, self.model.nv)))
        return C, radii, link

    def spheres(self, q, tool=None, data: CellData | None = None, kin: Kinematics | None = None):
        """Collision spheres of the arm (and the handle of ``tool`` when given).

        Returns centres (T, K, 3) in the WORLD frame, radii (K,), link (K,) joint id carrying each
        sphere, J (T, K, 3, nq) world velocity Jacobians of the centres.
        """
        kin = kin if kin is not None and kin.J is not None else self.forward(q, data)
        local, radii, link = self.collision.sphere_set(tool)
        T, K, nv = len(kin.oMi), len(link), kin.J.shape[-1]
        # the centres (:meth:`sphere_centres`) and JC = [C, 1] @ point_map(Jlin, Jang) times the
        # joints that carry each sphere, in one compiled pass
        C, JC = np.empty((T, K, 3)), np.empty((T, K, 3, nv))
        _spheres_kernel(np.ascontiguousarray(kin.oMi, dtype=np.float64), np.ascontiguousarray(local, dtype=np.float64),
                        np.ascontiguousarray(link, dtype=np.int64), np.ascontiguousarray(kin.J, dtype=np.float64), _EYE,
                        np.tile(self.support[link], (1, 3)).astype(np.float64), True, C, JC)
        return C, radii, link, JC

    # ---------------------------------------------------------------- the rest

    def ik(self, tool, poses, q_seed=None, **kw):
        """Joint vectors for a sequence of TCP poses in the workpiece frame; see :func:`sculpt.robot.ik.solve_cut`."""
        from .ik import solve_cut

        return solve_cut(self, tool, poses, q_seed=q_seed, **kw)

    def distances(self, q, tool=None, **kw):
        """Clearances of the cell at q; see :meth:`sculpt.robot.collision.CollisionModel.distances`."""
        return self.collision.distances(q, tool=tool, **kw)

    def clamp_turntable(self, angle):
        """Turntable angles snapped to the stepper grid (``turntable.step_deg``)."""
        if self.turntable_step is None:
            return np.asarray(angle, float)
        return np.round(np.asarray(angle, float) / self.turntable_step) * self.turntable_step
