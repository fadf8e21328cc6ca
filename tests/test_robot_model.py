"""The cell's kinematics against an independent DH formula and finite differences."""

from __future__ import annotations

import json

import numpy as np
import pytest

from sculpt.core.config import load_cell, pose_matrix
from sculpt.core.errors import UserError
from sculpt.robot import Cell
from sculpt.robot.model import SHIPPED_ROBOTS

# Universal Robots' published DH table of the CB3 UR5 (standard DH: Rz(q) Tz(d) Tx(a) Rx(alpha))
DH_D = [0.089159, 0.0, 0.0, 0.10915, 0.09465, 0.0823]
DH_A = [0.0, -0.425, -0.39225, 0.0, 0.0, 0.0]
DH_ALPHA = [np.pi / 2, 0.0, 0.0, np.pi / 2, -np.pi / 2, 0.0]


def dh_fk(q):
    T = np.eye(4)
    for qi, d, a, al in zip(q, DH_D, DH_A, DH_ALPHA):
        ct, st, ca, sa = np.cos(qi), np.sin(qi), np.cos(al), np.sin(al)
        T = T @ np.array([[ct, -st * ca, st * sa, a * ct], [st, ct * ca, -ct * sa, a * st],
                          [0, sa, ca, d], [0, 0, 0, 1.0]])
    return T


def cell_doc(**over):
    doc = {"schema": "sculpt.cell", "version": 1,
           "tools": [{"name": "rect", "mount": {"xyz_m": [0.0, 0.01, 0.0], "rpy_deg": [0.0, 0.0, 30.0]}},
                     {"name": "round", "profile": "round", "samples": 40}],
           "turntable": {"pose": {"xyz_m": [0.45, 0.05, 0.06], "rpy_deg": [2.0, -3.0, 10.0]}},
           "workpiece": {"pose": {"xyz_m": [0.02, -0.01, 0.03], "rpy_deg": [0.0, 0.0, 25.0]}},
           "robot": {"base_pose": {"xyz_m": [0.01, -0.02, 0.0], "rpy_deg": [0.0, 0.0, 15.0]}},
           "obstacles": [{"name": "table", "kind": "box", "size_m": [1.6, 1.2, 0.05],
                          "pose": {"xyz_m": [0.3, 0.0, -0.026]}}]}
    doc.update(over)
    return doc


def make_cell(tmp_path, **over):
    p = tmp_path / "cell.json"
    p.write_text(json.dumps(cell_doc(**over)))
    return Cell.from_config(load_cell(p))


@pytest.fixture(scope="module")
def cell(tmp_path_factory):
    return make_cell(tmp_path_factory.mktemp("cell"))


def random_q(cell, n, seed=0):
    rng = np.random.default_rng(seed)
    return rng.uniform(-np.pi, np.pi, size=(n, cell.nq))


def rot_fd(R_plus, R_minus, R0, h):
    """Angular velocity (3,) from central differences of rotations, in the frame the R's live in."""
    W = (R_plus - R_minus) / (2 * h) @ R0.T
    return np.array([W[2, 1] - W[1, 2], W[0, 2] - W[2, 0], W[1, 0] - W[0, 1]]) / 2


def test_model_layout(cell):
    assert cell.nq == 7 and cell.has_turntable
    assert cell.joint_names[-1] == "turntable"
    assert cell.joint_names[:6] == ["shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint",
                                    "wrist_1_joint", "wrist_2_joint", "wrist_3_joint"]
    np.testing.assert_allclose(cell.velocity_limit[:6], np.pi)            # 180 deg/s
    np.testing.assert_allclose(cell.upper[:6], 2 * np.pi)
    np.testing.assert_allclose(cell.lower[6], -2 * np.pi)
    np.testing.assert_allclose(cell.rest_q, np.radians([0, -90, 90, -90, -90, 0, 0]))
    assert SHIPPED_ROBOTS["ur5"].is_file()


def test_fk_matches_dh_formula(cell):
    q = random_q(cell, 50, seed=1)
    F = cell.flange_poses(q)
    for t in range(len(q)):
        np.testing.assert_allclose(F[t], dh_fk(q[t, :6]), atol=1e-9)
    base = pose_matrix(cell_doc()["robot"]["base_pose"])
    X = cell.tool_world_poses(q, "rect")
    for t in range(5):
        np.testing.assert_allclose(X[t], base @ dh_fk(q[t, :6]) @ cell.tools["rect"].flange_to_tool, atol=1e-9)


def test_relative_pose_under_turntable_rotation(cell):
    """Turning the table by a turns the world-fixed TCP by -a about the table axis, seen from the clay."""
    doc = cell_doc()
    Ttt = pose_matrix(doc["turntable"]["pose"])
    Twp = pose_matrix(doc["workpiece"]["pose"])
    q = random_q(cell, 6, seed=2)
    P = cell.tool_poses(q, "rect")
    Xw = cell.tool_world_poses(q, "rect")
    for t in range(len(q)):
        a = q[t, 6]
        Rz = np.eye(4)
        Rz[:2, :2] = [[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]]
        W = Ttt @ Rz @ Twp
        np.testing.assert_allclose(P[t], np.linalg.inv(W) @ Xw[t], atol=1e-12)
        np.testing.assert_allclose(cell.world_to_workpiece(q[t:t + 1])[0], W, atol=1e-12)


def test_tool_jacobian_finite_differences(cell):
    q = random_q(cell, 4, seed=3)
    h = 1e-6
    pose, J = cell.tool_jacobians(q, "rect")
    assert J.shape == (4, 6, 7)
    for t in range(len(q)):
        for n in range(cell.nq):
            dq = np.zeros(cell.nq)
            dq[n] = h
            Pp, Pm = cell.tool_poses(np.stack([q[t] + dq, q[t] - dq]), "rect")
            np.testing.assert_allclose(J[t, :3, n], (Pp[:3, 3] - Pm[:3, 3]) / (2 * h), atol=1e-7)
            np.testing.assert_allclose(J[t, 3:, n], rot_fd(Pp[:3, :3], Pm[:3, :3], pose[t, :3, :3], h), atol=1e-7)
    assert np.abs(J[:, :, 6]).max() > 0.05          # the turntable moves the clay under the tool


def test_tool_points_finite_differences(cell):
    q = random_q(cell, 3, seed=4)
    tool = cell.tools["round"]
    X, JX = cell.tool_points(q, "round")
    assert X.shape == (3, 40, 3) and JX.shape == (3, 40, 3, 7)
    P = cell.tool_poses(q, "round")
    np.testing.assert_allclose(X, np.einsum("tij,sj->tsi", P[:, :3, :3], tool.samples()) + P[:, None, :3, 3],
                               atol=1e-12)
    h = 1e-6
    for n in range(cell.nq):
        dq = np.zeros(cell.nq)
        dq[n] = h
        Xp, _ = cell.tool_points(q + dq, "round")
        Xm, _ = cell.tool_points(q - dq, "round")
        np.testing.assert_allclose(JX[..., n], (Xp - Xm) / (2 * h), atol=1e-7)


def test_sphere_jacobians_finite_differences(cell):
    q = random_q(cell, 3, seed=5)
    C, r, link, JC = cell.spheres(q, tool="rect")
    assert C.shape == (3, len(r), 3) and JC.shape == (3, len(r), 3, 7)
    assert np.all(JC[..., 6] == 0)                   # the arm's spheres do not turn with the table
    h = 1e-6
    for n in range(6):
        dq = np.zeros(cell.nq)
        dq[n] = h
        Cp = cell.spheres(q + dq, tool="rect")[0]
        Cm = cell.spheres(q - dq, tool="rect")[0]
        np.testing.assert_allclose(JC[..., n], (Cp - Cm) / (2 * h), atol=1e-7)


def numpy_forward(cell, q):
    """The batched forward pass as the numpy code that preceded the compiled kernel (one (T, 4, 4)
    matrix product per joint): the kernel repeats its operations in the same order."""
    T, nj = len(q), cell.model.njoints
    oMi = np.empty((T, nj, 4, 4))
    oMi[:, 0] = np.eye(4)
    J = np.zeros((T, 6, cell.model.nv))
    for j in range(1, nj):
        jm = cell.model.joints[j]
        a = {"JointModelRX": np.array([1.0, 0.0, 0.0]), "JointModelRY": np.array([0.0, 1.0, 0.0]),
             "JointModelRZ": np.array([0.0, 0.0, 1.0])}.get(jm.shortname())
        a = np.array(jm.extract().axis, dtype=float) if a is None else a
        K = np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])
        c, s = np.cos(q[:, jm.idx_q]), np.sin(q[:, jm.idx_q])
        R = c[:, None, None] * np.eye(3) + s[:, None, None] * K + (1.0 - c)[:, None, None] * np.outer(a, a)
        A = oMi[:, cell.model.parents[j]] @ np.array(cell.model.jointPlacements[j].homogeneous)
        oMi[:, j, :3, :3] = A[:, :3, :3] @ R
        oMi[:, j, :3, 3] = A[:, :3, 3]
        oMi[:, j, 3] = (0.0, 0.0, 0.0, 1.0)
        w = oMi[:, j, :3, :3] @ a
        J[:, 3:, jm.idx_v] = w
        J[:, :3, jm.idx_v] = np.cross(oMi[:, j, :3, 3], w)
    return oMi, J


def test_batched_forward_pass_equals_pinocchio(cell, tmp_path):
    """The batched forward pass against one Pinocchio call per configuration: placements and
    world Jacobians, on the cell (turntable included), without the turntable and on a URDF with
    unaligned and x/y axes; and against the numpy code it replaced (the same operations in the
    same order: bit for bit where OpenBLAS's small products use fused multiply-adds, as on
    AVX2/AVX-512 machines, so 2e-15 leaves room for other BLAS builds)."""
    text = SHIPPED_ROBOTS["ur5"].read_text()
    axes = iter(['<axis xyz="0 0.6 0.8"/>', '<axis xyz="1 0 0"/>', '<axis xyz="0 -1 0"/>'])
    while '<axis xyz="0 0 1"/>' in text and (nxt := next(axes, None)):
        text = text.replace('<axis xyz="0 0 1"/>', nxt, 1)
    urdf = tmp_path / "bent.urdf"
    urdf.write_text(text)
    bent = make_cell(tmp_path, robot={"urdf": str(urdf)})
    kinds = {bent.model.joints[j].shortname() for j in range(1, bent.model.njoints)}
    assert {"JointModelRevoluteUnaligned", "JointModelRX"} <= kinds
    for c in (cell, make_cell(tmp_path, turntable=None), bent):
        assert c._chain is not None                        # the compiled pass, not the fallback
        q = 2 * random_q(c, 200, seed=8)
        a = c.forward(q)
        assert a.oMi.shape == (200, c.model.njoints, 4, 4) and a.J.shape == (200, 6, c.nq)
        b = c.forward_pinocchio(q)
        np.testing.assert_allclose(a.oMi, b.oMi, rtol=0, atol=1e-14)
        np.testing.assert_allclose(a.J, b.J, rtol=0, atol=1e-14)
        oMi, J = numpy_forward(c, q)
        np.testing.assert_allclose(a.oMi, oMi, rtol=0, atol=2e-15)
        np.testing.assert_allclose(a.J, J, rtol=0, atol=2e-15)
        no_jac = c.forward(q, jacobians=False)
        assert no_jac.J is None
        np.testing.assert_array_equal(no_jac.oMi, a.oMi)


def test_batched_forward_pass_shapes(cell):
    """No configuration, one (1-D q), strided or integer q: the same as the contiguous batch."""
    q = random_q(cell, 5, seed=9)
    ref = cell.forward(q)
    for jac in (True, False):
        empty = cell.forward(np.zeros((0, cell.nq)), jacobians=jac)
        assert empty.oMi.shape == (0, cell.model.njoints, 4, 4)
        assert (empty.J is None) if not jac else empty.J.shape == (0, 6, cell.nq)
    one = cell.forward(q[2])
    assert one.oMi.shape == (1, cell.model.njoints, 4, 4) and one.J.shape == (1, 6, cell.nq)
    np.testing.assert_array_equal(one.oMi[0], ref.oMi[2])
    np.testing.assert_array_equal(one.J[0], ref.J[2])
    wide = np.zeros((5, 2 * cell.nq))
    wide[:, ::2] = q
    strided = cell.forward(wide[:, ::2])
    np.testing.assert_array_equal(strided.oMi, ref.oMi)
    np.testing.assert_array_equal(strided.J, ref.J)
    np.testing.assert_array_equal(cell.forward(np.asfortranarray(q)).J, ref.J)
    ints = np.array([[0, -1, 1, 0, 2, 0, 1]])
    np.testing.assert_array_equal(cell.forward(ints).oMi, cell.forward(ints.astype(float)).oMi)
    with pytest.raises(ValueError, match="columns"):
        cell.forward(np.zeros((2, cell.nq + 1)))


def test_no_turntable_cell(tmp_path):
    cell = make_cell(tmp_path, turntable=None)
    assert cell.nq == 6 and not cell.has_turntable
    q = random_q(cell, 3, seed=6)
    pose, J = cell.tool_jacobians(q, "rect")
    W = pose_matrix(cell_doc()["workpiece"]["pose"])
    np.testing.assert_allclose(pose, np.linalg.inv(W) @ cell.tool_world_poses(q, "rect"), atol=1e-12)
    h = 1e-6
    dq = np.zeros(6)
    dq[2] = h
    Pp, Pm = cell.tool_poses(np.stack([q[0] + dq, q[0] - dq]), "rect")
    np.testing.assert_allclose(J[0, :3, 2], (Pp[:3, 3] - Pm[:3, 3]) / (2 * h), atol=1e-7)


def test_bad_cells(tmp_path):
    with pytest.raises(UserError) as e:
        Cell.from_config({**load_cell_doc(tmp_path), "robot": {"model": "kuka"}})
    assert e.value.field == "robot.model"
    urdf = tmp_path / "arm.urdf"
    urdf.write_text(SHIPPED_ROBOTS["ur5"].read_text().replace('"tool0"', '"flange_x"'))
    with pytest.raises(UserError) as e:
        make_cell(tmp_path, robot={"urdf": "arm.urdf"})
    assert e.value.field == "robot.flange_frame"
    with pytest.raises(UserError) as e:
        make_cell(tmp_path, robot={"urdf": "missing.urdf"})
    assert e.value.field == "robot.urdf"
    # another URDF with the flange renamed and named in the cell works
    cell = make_cell(tmp_path, robot={"urdf": "arm.urdf", "flange_frame": "flange_x"})
    np.testing.assert_allclose(cell.flange_poses(np.zeros((1, 7)))[0], dh_fk(np.zeros(6)), atol=1e-9)


def load_cell_doc(tmp_path):
    p = tmp_path / "c.json"
    p.write_text(json.dumps(cell_doc()))
    return load_cell(p)


# --------------------------------------------------- compiled point kernels vs their numpy code

def numpy_cross_cols(w, p):
    """w x p for w (..., 3, n) columns and points p (..., 3), as the numpy code did it."""
    px, py, pz = p[..., 0, None], p[..., 1, None], p[..., 2, None]
    wx, wy, wz = w[..., 0, :], w[..., 1, :], w[..., 2, :]
    return np.stack([wy * pz - wz * py, wz * px - wx * pz, wx * py - wy * px], axis=-2)


def numpy_point_map(Jlin, Jang, B=None):
    T, _, n = Jlin.shape
    cols = np.broadcast_to(np.eye(3), (T, 3, 3)) if B is None else np.swapaxes(B, 1, 2)
    M = np.empty((T, 4, 3, n))
    M[:, :3] = numpy_cross_cols(Jang[:, None], cols)
    M[:, 3] = Jlin
    return M.reshape(T, 4, 3 * n)


def numpy_point_jacobian_world(cell, kin, joint, P):
    J = kin.J
    mask = cell.support[np.asarray(joint)]
    Jb = J.reshape((J.shape[0],) + (1,) * (P.ndim - 2) + J.shape[1:])
    return (Jb[..., :3, :] + numpy_cross_cols(Jb[..., 3:, :], P)) * mask[..., None, :]


def numpy_tool_jacobians(cell, kin, tool):
    W = kin.oMi[:, cell.workpiece_joint] @ cell.workpiece_placement
    X = kin.oMi[:, cell.flange_joint] @ cell.tool_joint_placement[tool]
    J = kin.J
    lin = (J[:, :3] + numpy_cross_cols(J[:, 3:], X[:, :3, 3])) * cell.sign_rel
    RWt = np.swapaxes(W[:, :3, :3], 1, 2)
    return np.linalg.inv(W) @ X, np.concatenate([RWt @ lin, RWt @ (J[:, 3:] * cell.sign_rel)], axis=1)


def numpy_spheres(cell, kin, tool):
    local, radii, link = cell.collision.sphere_set(tool)
    M = kin.oMi[:, link]
    C = M[..., :3, 3] + M[..., :3, 0] * local[:, 0, None] + M[..., :3, 1] * local[:, 1, None] \
        + M[..., :3, 2] * local[:, 2, None]
    Ch = np.concatenate([C, np.ones(C.shape[:2] + (1,))], axis=2)
    JC = (Ch @ numpy_point_map(kin.J[:, :3], kin.J[:, 3:])).reshape(C.shape + (cell.nq,))
    return C, JC * cell.support[link][None, :, None, :]


def assert_close(a, b):
    """Equal to the numpy code: bit for bit where OpenBLAS's small products accumulate with fused
    multiply-adds from zero (AVX2 / AVX-512 builds), 1e-14 leaves room for other BLAS builds."""
    assert a.shape == b.shape and a.dtype == b.dtype
    np.testing.assert_allclose(a, b, rtol=1e-14, atol=1e-15)


@pytest.mark.parametrize("T", [1, 2, 50])
def test_point_kernels_equal_the_numpy_code(cell, T):
    """Sphere centres and Jacobians, tool Jacobians, tool points with and without Jacobians, point
    maps and world point Jacobians (one joint, a joint per point, per configuration) against the
    numpy code the compiled kernels replaced (the zero configuration too: exact zeros)."""
    q = random_q(cell, T, seed=11)
    q[0] = 0.0
    kin = cell.forward(q)
    for tool in (None, "rect"):
        C, radii, link, JC = cell.spheres(q, tool=tool, kin=kin)
        C0, JC0 = numpy_spheres(cell, kin, tool)
        assert_close(C, C0)
        assert_close(JC, JC0)
        np.testing.assert_array_equal(cell.sphere_centres(q, tool)[0], C)
        np.testing.assert_array_equal(cell.sphere_centres(None, tool, kin=cell.forward(q, jacobians=False))[0], C)
    pose, Jt = cell.tool_jacobians(q, "rect", kin=kin)
    pose0, Jt0 = numpy_tool_jacobians(cell, kin, "rect")
    np.testing.assert_allclose(pose, pose0, rtol=0, atol=1e-15)          # the inverse: a solve, not R^T
    assert_close(Jt, Jt0)
    rng = np.random.default_rng(12)
    for S in (1, 2, 17):
        P = rng.normal(size=(S, 3)) * 0.05
        Ph = np.concatenate([P, np.ones((S, 1))], axis=1)
        X, JX = cell.tool_points(q, "rect", P, tcp=(pose, Jt))
        assert_close(X, Ph @ np.swapaxes(pose[:, :3, :], 1, 2))
        assert_close(JX, (Ph @ numpy_point_map(Jt[:, :3], Jt[:, 3:], pose[:, :3, :3])).reshape(T, S, 3, cell.nq))
        np.testing.assert_array_equal(cell.tool_points(q, "rect", P)[1], JX)
        X1 = cell.tool_positions(q, "rect", P, poses=pose)
        assert_close(X1, P @ np.swapaxes(pose[:, :3, :3], 1, 2) + pose[:, None, :3, 3])
        np.testing.assert_array_equal(cell.tool_positions(q, "rect", P), X1)
    from sculpt.robot.kinematics import point_map
    for B in (None, pose[:, :3, :3]):
        assert_close(point_map(kin.J[:, :3], kin.J[:, 3:], B), numpy_point_map(kin.J[:, :3], kin.J[:, 3:], B))
    nj = cell.model.njoints
    for joint, shape in [(cell.workpiece_joint, (T, 9, 3)), (np.full(9, cell.flange_joint), (T, 9, 3)),
                         (rng.integers(0, nj, 9), (T, 9, 3)), (rng.integers(0, nj, (T, 1)), (T, 1, 3)),
                         (rng.integers(0, nj, T), (T, 3)), (rng.integers(0, nj, (4, 5)), (T, 4, 5, 3)),
                         (rng.integers(0, nj, (T, 4, 1)), (T, 4, 5, 3))]:
        P = rng.normal(size=shape)
        Jp = cell.point_jacobian_world(kin, joint, P)
        assert Jp.shape == shape + (cell.nq,)
        assert_close(Jp, numpy_point_jacobian_world(cell, kin, joint, P))


def test_point_kernels_without_configurations(cell):
    """Empty batches keep their shapes."""
    q = np.zeros((0, cell.nq))
    kin = cell.forward(q)
    C, radii, link, JC = cell.spheres(q, tool="rect", kin=kin)
    assert C.shape == (0, len(radii), 3) and JC.shape == (0, len(radii), 3, cell.nq)
    assert cell.sphere_centres(q, "rect")[0].shape == (0, len(radii), 3)
    pose, Jt = cell.tool_jacobians(q, "rect", kin=kin)
    assert pose.shape == (0, 4, 4) and Jt.shape == (0, 6, cell.nq)
    X, JX = cell.tool_points(q, "rect", np.zeros((5, 3)), tcp=(pose, Jt))
    assert X.shape == (0, 5, 3) and JX.shape == (0, 5, 3, cell.nq)
    assert cell.tool_positions(q, "rect", np.zeros((5, 3)), poses=pose).shape == (0, 5, 3)
    assert cell.point_jacobian_world(kin, cell.workpiece_joint, np.zeros((0, 4, 3))).shape == (0, 4, 3, cell.nq)
