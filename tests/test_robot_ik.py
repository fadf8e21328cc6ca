"""IK: the analytic solver's convention against our FK, round trips, branch consistency, turntable."""

from __future__ import annotations

import numpy as np
import pytest

from sculpt.robot.ik import rotation_error, solve_paths
from tests.test_robot_model import dh_fk, make_cell


@pytest.fixture(scope="module")
def cell(tmp_path_factory):
    return make_cell(tmp_path_factory.mktemp("ik"))


def smooth_path(cell, n=40, seed=0):
    q0 = cell.rest_q.copy()
    q0[:6] += np.array([0.2, 0.35, -0.45, 0.1, 0.3, 0.2])
    q0[-1] = cell.clamp_turntable(0.4)
    s = np.linspace(0.0, 1.0, n)[:, None]
    dq = np.random.default_rng(seed).uniform(-0.25, 0.25, size=7)
    dq[-1] = 0.0
    return q0 + s * dq


def test_ur_analytic_ik_convention_matches_our_fk(cell):
    """ur_analytic_ik takes the flange (tool0 = DH frame 6) in the robot base frame, standard DH."""
    import ur_analytic_ik

    rng = np.random.default_rng(0)
    for _ in range(10):
        q = rng.uniform(-np.pi, np.pi, 6)
        F = cell.flange_poses(np.concatenate([q, [0.0]])[None])[0]
        np.testing.assert_allclose(ur_analytic_ik.ur5.forward_kinematics(*q), F, atol=1e-9)
        sols = ur_analytic_ik.ur5.inverse_kinematics(np.ascontiguousarray(F))
        assert len(sols) >= 1
        for s in sols:
            np.testing.assert_allclose(dh_fk(s), F, atol=1e-8)
        # its TCP argument is the TCP in the flange frame, i.e. Tool.flange_to_tool
        tcp = np.ascontiguousarray(cell.tools["rect"].flange_to_tool)
        np.testing.assert_allclose(ur_analytic_ik.ur5.forward_kinematics_with_tcp(*q, tcp), F @ tcp, atol=1e-9)
        sols = ur_analytic_ik.ur5.inverse_kinematics_with_tcp(np.ascontiguousarray(F @ tcp), tcp)
        assert min(np.abs((s - q + np.pi) % (2 * np.pi) - np.pi).max() for s in sols) < 1e-7


def test_ik_round_trip_one_branch(cell):
    q_true = smooth_path(cell)
    poses = cell.tool_poses(q_true, "rect")
    r = cell.ik("rect", poses, q_seed=q_true[0], turntable=q_true[0, -1])
    assert r.ok.all() and set(r.method) == {"analytic"}
    np.testing.assert_allclose(cell.tool_poses(r.q, "rect"), poses, atol=1e-8)
    np.testing.assert_allclose(r.q, q_true, atol=1e-6)          # seeded on the true branch: the same path
    assert np.abs(np.diff(r.q, axis=0)).max() < 0.1                # no flips
    q, ok = r                                                      # unpacks like (q, ok)
    assert ok.all()


def test_ik_auto_turntable_on_grid(cell):
    q_true = smooth_path(cell, seed=1)
    poses = cell.tool_poses(q_true, "rect")
    r = cell.ik("rect", poses)
    assert r.ok.all()
    k = r.turntable / cell.turntable_step
    assert abs(k - round(k)) < 1e-9
    np.testing.assert_allclose(r.q[:, -1], r.turntable)
    np.testing.assert_allclose(cell.tool_poses(r.q, "rect"), poses, atol=1e-8)
    assert np.abs(np.diff(r.q, axis=0)).max() < 0.1
    assert r.margin > 0


def test_numeric_fallback_and_unreachable_report(cell):
    q_true = smooth_path(cell, n=10, seed=2)
    poses = cell.tool_poses(q_true, "rect")
    far = poses.copy()
    far[5, :3, 3] += [3.0, 0.0, 0.0]                               # 3 m away: out of reach
    r = cell.ik("rect", far, q_seed=q_true[0], turntable=q_true[0, -1])
    assert list(r.unreachable) == [5]
    assert r.method[5] == "numeric"
    # non-UR URDF path: the numeric solver alone follows the cut
    from sculpt.robot.ik import _Solver

    s = _Solver(cell, "rect")
    s.analytic = False
    res = s.solve(poses, q_true[0], q_true[0, -1], 1e-5, 1e-4)
    assert res.ok.all() and set(res.method) == {"numeric"}
    np.testing.assert_allclose(res.q, q_true, atol=1e-4)


def test_solve_paths_reports_by_path_and_index(cell):
    q_true = smooth_path(cell, n=12, seed=3)
    poses = cell.tool_poses(q_true, "rect")
    poses[8, :3, 3] += [0.0, 0.0, 2.5]
    q, ok, angles, bad = solve_paths(cell, poses, np.array([0, 6, 12]), ["rect", "rect"])
    assert ok.sum() == 11
    assert [(b["path"], b["index"]) for b in bad] == [(1, 2)]
    assert np.all(np.isfinite(angles))


def test_rotation_error_is_the_rotation_vector():
    rng = np.random.default_rng(4)
    for angle in (0.3, 2.0, np.pi - 1e-3):
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
        R = np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K
        np.testing.assert_allclose(rotation_error(R, np.eye(3)), angle * axis, atol=1e-6)


def test_ik_branches_reproduce_the_poses_and_keep_their_index_along_a_path(cell):
    """Every valid branch is an exact solution inside the limits, the eight are distinct postures,
    and a smooth path stays on one branch index (the one its own joints lie on)."""
    from sculpt.robot.ik import ik_branches

    q_true = smooth_path(cell, seed=4)
    poses = cell.tool_poses(q_true, "rect")
    Q, valid = ik_branches(cell, "rect", poses, q_true[0, -1])
    assert Q.shape == (len(q_true), 8, cell.nq) and valid.shape == (len(q_true), 8)
    assert valid.sum(axis=1).min() >= 2
    for b in range(8):
        ok = valid[:, b]
        if ok.any():
            np.testing.assert_allclose(cell.tool_poses(Q[ok, b], "rect"), poses[ok], atol=1e-8)
            assert np.all((Q[ok, b] >= cell.lower - 1e-9) & (Q[ok, b] <= cell.upper + 1e-9))
    wrap = lambda d: (d + np.pi) % (2 * np.pi) - np.pi  # noqa: E731
    # the true path: on exactly one branch index at every pose, the same one throughout
    match = np.abs(wrap(Q[:, :, :6] - q_true[:, None, :6])).max(axis=2) < 1e-6      # (N, 8)
    assert np.all(match.sum(axis=1) == 1)
    assert len(set(np.argmax(match, axis=1))) == 1
    # distinct postures at one pose
    first = Q[0, valid[0], :6]
    gaps = np.abs(wrap(first[:, None] - first[None])).max(axis=2) + 10 * np.eye(len(first))
    assert gaps.min() > 1e-3
    # out of reach: no branch
    far = poses[:1].copy()
    far[0, :3, 3] += [3.0, 0.0, 0.0]
    assert not ik_branches(cell, "rect", far, q_true[0, -1])[1].any()


def _least_travel_numpy(solver, sols, seed):
    """The least-travel branch choice in numpy, as choose_branch was before it was compiled: a
    dynamic programme over the poses with solutions, wrapped joint differences, a flip costing ~inf."""
    from sculpt.robot.ik import TWO_PI, _wrap

    N = len(sols)
    have = np.array([len(s) > 0 for s in sols])
    q = np.full((N, 6), np.nan)
    idx = np.flatnonzero(have)
    if not len(idx):
        return q, have
    cost = (_wrap(sols[idx[0]] - seed[:6]) ** 2).sum(1)
    back = []
    for a, b in zip(idx[:-1], idx[1:]):
        diff = _wrap(sols[b][:, None, :] - sols[a][None, :, :])                        # (nb, na, 6)
        step = (diff ** 2).sum(2) + 1e6 * (np.abs(diff).max(2) > solver.max_step)
        tot = step + cost[None, :]
        k = np.argmin(tot, axis=1)
        back.append(k)
        cost = tot[np.arange(len(k)), k]
    j = int(np.argmin(cost))
    chosen = [j]
    for k in reversed(back):
        j = int(k[j])
        chosen.append(j)
    chosen.reverse()
    lo, hi = solver.cell.lower[:6], solver.cell.upper[:6]
    prev = seed[:6]
    for i, j in zip(idx, chosen):
        v = prev + _wrap(sols[i][j] - prev)
        v = np.where(v > hi, v - TWO_PI, v)
        v = np.where(v < lo, v + TWO_PI, v)
        q[i] = v
        prev = v
    return q, have


def test_the_compiled_branch_choice_is_the_numpy_one_bit_for_bit(cell):
    """choose_branch's kernel repeats the numpy dynamic programme exactly: the same joints, bit for
    bit, from seeds near and far, with poses out of reach (no solutions) among them."""
    from sculpt.robot.ik import _Solver

    s = _Solver(cell, "rect")
    rng = np.random.default_rng(7)
    for k in range(20):
        q_true = smooth_path(cell, n=int(rng.integers(1, 50)), seed=10 + k)
        poses = cell.tool_poses(q_true, "rect")
        if k % 3 == 0:
            poses[rng.integers(0, len(poses)), :3, 3] += [3.0, 0.0, 0.0]
        sols = s.analytic_solutions(s.flange_targets(poses, q_true[0, -1]))
        seed = cell.rest_q + rng.uniform(-3.0, 3.0, cell.nq)
        q1, have1 = s.choose_branch(sols, seed)
        q2, have2 = _least_travel_numpy(s, sols, seed)
        assert np.array_equal(have1, have2) and np.array_equal(q1, q2, equal_nan=True)


def test_ik_branches_of_several_jobs_are_each_jobs_own(cell):
    """ik_branches_many over jobs on different table angles gives each job what ik_branches gives
    it alone, and a second solve of the same poses (remembered solutions, reach margins) the
    same IK result."""
    from sculpt.robot.ik import ik_branches, ik_branches_many, solve_cut

    q_true = smooth_path(cell, seed=5)
    poses = cell.tool_poses(q_true, "rect")
    a = float(q_true[0, -1])
    jobs = [(poses, a), (poses[::3], a + 10 * cell.turntable_step), (poses[:1], None)]
    for (P, t), (Q, valid) in zip(jobs, ik_branches_many(cell, "rect", jobs)):
        Q1, valid1 = ik_branches(cell, "rect", P, t)
        assert np.array_equal(Q, Q1, equal_nan=True) and np.array_equal(valid, valid1)
    r1 = solve_cut(cell, "rect", poses, q_seed=q_true[0])
    r2 = solve_cut(cell, "rect", poses, q_seed=q_true[0])
    assert np.array_equal(r1.q, r2.q) and r1.margin == r2.margin and r1.turntable == r2.turntable
