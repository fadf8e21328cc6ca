"""retime library: analytic durations, limits on every sample, binding limits, baseline, determinism.

Kinematics are analytic fakes with the ``Cell.tool_jacobians`` signature: a
Cartesian robot (tool position = first three joints, J_v = [I 0]) where the
time-optimal straight cut has a closed-form duration, and a planar 2R arm
whose Jacobian changes along the path.
"""

from __future__ import annotations

import hashlib

import numpy as np
import pytest
from toppra.algorithm import TOPPRA
from toppra.constraint import JointVelocityConstraint

from sculpt.core.errors import InfeasibleError, UserError
from sculpt.core.joint_path import interval_labels
from sculpt.retime import (CUT, FREE, INTER, JointPath, Limits, ToolSpeedConstraint, baseline_duration,
    limit_usage, movej_time, retime, slow_cut_runs, split_pieces, summarise, tool_speed_gain, violations)
from sculpt.retime.profile import toppra_profile
from sculpt.retime.constraints import SpeedBounds, piece_constraints


def cartesian(q, tool_index):
    """Tool at (q0, q1, q2), fixed orientation: poses (T,4,4), J (T,6,nq)."""
    T, nq = q.shape
    P = np.tile(np.eye(4), (T, 1, 1))
    P[:, :3, 3] = q[:, :3]
    J = np.zeros((T, 6, nq))
    J[:, 0, 0] = J[:, 1, 1] = J[:, 2, 2] = 1.0
    return P, J


L1, L2 = 0.4, 0.3


def planar_2r(q, tool_index):
    """Planar 2R arm (links L1, L2) in the xy plane; joint 2 (if any) does not move the tool."""
    T, nq = q.shape
    a, b = q[:, 0], q[:, 0] + q[:, 1]
    P = np.tile(np.eye(4), (T, 1, 1))
    P[:, 0, 3] = L1 * np.cos(a) + L2 * np.cos(b)
    P[:, 1, 3] = L1 * np.sin(a) + L2 * np.sin(b)
    P[:, 0, 0], P[:, 0, 1], P[:, 1, 0], P[:, 1, 1] = np.cos(b), -np.sin(b), np.sin(b), np.cos(b)
    J = np.zeros((T, 6, nq))
    J[:, 0, 0], J[:, 0, 1] = -L1 * np.sin(a) - L2 * np.sin(b), -L2 * np.sin(b)
    J[:, 1, 0], J[:, 1, 1] = L1 * np.cos(a) + L2 * np.cos(b), L2 * np.cos(b)
    J[:, 5, :2] = 1.0
    return P, J


def make_limits(nq=6, speed=3.0, accel=3.0, margin=0.0, period=0.008, cut=(0.03, 0.08), free=0.25,
                lower=-5.0, upper=5.0, subdivisions=2):
    return Limits(tuple(f"j{i}" for i in range(nq)), np.full(nq, lower), np.full(nq, upper),
                  np.broadcast_to(np.asarray(speed, float), (nq,)).copy(),
                  np.broadcast_to(np.asarray(accel, float), (nq,)).copy(),
                  cut[0], cut[1], free, period, margin=margin, grid_subdivisions=subdivisions)


def labels(n, segment=CUT, cut_id=0, patch_id=0, tool=0):
    return (np.full(n, segment, np.int8), np.full(n, cut_id, np.int64), np.full(n, patch_id, np.int64),
            np.full(n, tool, np.int64))


def straight(direction, length=0.1, n=51, nq=6):
    u = np.asarray(direction, float) / np.linalg.norm(direction)
    q = np.zeros((n, nq))
    q[:, :3] = np.linspace(0.0, length, n)[:, None] * u
    return q, u


@pytest.mark.parametrize("direction, margin", [([1, 0, 0], 0.0), ([1, 2, -2], 0.0), ([0, 1, 0], 0.01)])
def test_straight_cut_has_the_analytic_duration(direction, margin):
    # rest-to-rest at constant tool speed v, ramps at the tool acceleration the
    # leading joint allows (a / max|u_j|): T = L / v + v / a_tool
    length, v, a = 0.1, 0.08, 3.0
    q, u = straight(direction, length)
    lim = make_limits(accel=a, margin=margin)
    timed = retime(q, *labels(len(q)), lim, cartesian)
    f = 1.0 - margin
    a_tool = a * f / np.max(np.abs(u))
    expected = length / (v * f) + v * f / a_tool
    assert timed.pieces[0].duration_toppra == pytest.approx(expected, rel=2e-3)
    n_periods = np.ceil(timed.pieces[0].duration_toppra / lim.control_period_s - 1e-9)
    assert timed.duration == pytest.approx(n_periods * lim.control_period_s)
    speed = np.linalg.norm(timed["tool_velocity"], axis=1)
    assert speed.max() <= v * f * (1 + 1e-9)
    mid = len(speed) // 2
    # cruising at the cap, slowed only by the rounding to whole control periods
    assert speed[mid] == pytest.approx(v * f / timed.pieces[0].scale, rel=1e-3)
    assert violations(timed, lim) == []
    # tool moved exactly on the line, and ends on the last waypoint
    P = timed["tool_position"]
    off = P - (P @ u)[:, None] * u
    assert np.abs(off).max() < 1e-12
    np.testing.assert_allclose(timed["q"][-1], q[-1], atol=1e-15)


def mixed_trajectory(nq=3):
    """free -> inter -> cut -> inter -> free -> cut, a planar 2R arm drawing arcs and lines."""
    parts, segs, cuts = [], [], []

    def add(qs, seg, cut):
        parts.append(qs)
        segs.append(np.full(len(qs), seg))
        cuts.append(np.full(len(qs), cut))

    s = np.linspace(0, 1, 25)
    add(np.stack([0.2 + 0.6 * s, -0.5 + 0.8 * s, 0 * s], 1), FREE, -1)
    add(np.stack([0.8 + 0.05 * s[:6], 0.3 + 0.02 * s[:6], 0 * s[:6]], 1), INTER, -1)
    c = np.linspace(0, 1, 40)
    add(np.stack([0.85 + 0.2 * c, 0.32 + 0.3 * np.sin(3 * c), 0.1 * c], 1), CUT, 0)
    add(np.stack([1.05 + 0.05 * s[:6], 0.32 + 0.3 * np.sin(3) - 0.1 * s[:6], 0.1 + 0 * s[:6]], 1), INTER, -1)
    add(np.stack([1.1 - 0.5 * s, 0.3 - 0.4 * s, 0.1 - 0.1 * s], 1), FREE, -1)
    add(np.stack([0.6 - 0.1 * c, -0.1 + 0.15 * c, 0 * c], 1), CUT, 1)
    q = np.concatenate(parts)[:, :nq]
    seg = np.concatenate(segs).astype(np.int8)
    cut = np.concatenate(cuts).astype(np.int64)
    patch = np.zeros(len(q), np.int64)
    return q, seg, cut, patch, np.zeros(len(q), np.int64)


def test_every_sample_within_every_limit_and_consistent():
    q, seg, cut, patch, tool = mixed_trajectory()
    lim = make_limits(nq=3, speed=[1.0, 1.2, 0.8], accel=[2.0, 3.0, 4.0], margin=0.01, free=0.25,
                      period=0.002)
    timed = retime(q, seg, cut, patch, tool, lim, planar_2r)
    assert violations(timed, lim) == []
    use = limit_usage(timed, lim)
    assert use["joint_speed"]["max"] <= 1 and use["joint_accel"]["max"] <= 1
    assert use["cut_tool_speed"] <= 1 and use["free_tool_speed"] <= 1 and use["inter_tool_speed"] <= 1
    speed = np.linalg.norm(timed["tool_velocity"], axis=1)
    assert speed[timed["segment"] == INTER].max() <= lim.cut_speed_max  # inter defaults to the cut cap
    assert speed[timed["segment"] == FREE].max() > lim.cut_speed_max
    # time-optimal: some limit is (nearly) used; the cut speed reaches its cap somewhere
    assert use["cut_tool_speed"] > 0.95
    dt = lim.control_period_s
    t = timed["t"]
    np.testing.assert_allclose(np.diff(t), dt)
    # independent oracle: central differences of the samples (their error is of order
    # period * acceleration jump, as toppra's acceleration is piecewise constant)
    fd_q = (timed["q"][2:] - timed["q"][:-2]) / (2 * dt)
    piece = timed["piece"]
    inside = (piece[2:] == piece[:-2])
    err = np.abs(fd_q - timed["qd"][1:-1])[inside]
    assert err.max() < lim.control_period_s * lim.joint_accel.max()
    fd_p = (timed["tool_position"][2:] - timed["tool_position"][:-2]) / (2 * dt)
    assert np.abs(fd_p - timed["tool_velocity"][1:-1])[inside].max() < 1e-3
    # the tool velocity is J_v qd of the fake's own Jacobian
    _, J = planar_2r(timed["q"], 0)
    np.testing.assert_allclose(timed["tool_velocity"], np.einsum("kij,kj->ki", J[:, :3], timed["qd"]), atol=1e-12)


def test_the_controllers_chords_stay_within_every_limit():
    """The controller moves linearly in joint space from one sample to the next: on a fast,
    sharply bent free motion (long control period, high accelerations) the chords' own figures
    (joint speed dq/dt, tool speed |J dq/dt| at either end, second differences, 2 |dq| / dt^2
    from and to the rests at the piece ends) stay within the limits, by the fake arm's own
    Jacobian."""
    s = np.linspace(0.0, 1.0, 60)
    q = np.stack([0.3 + 1.2 * s, -0.8 + 1.6 * np.sin(4.0 * s), 0 * s], 1)
    seg, cut, patch, tool = labels(len(q), segment=FREE, cut_id=-1, patch_id=-1)
    # no margin: the path's own samples may use the limits whole (the chords then exceed them by
    # about 1.6 % where they are not checked)
    lim = make_limits(nq=3, speed=[5.0] * 3, accel=[50.0] * 3, margin=0.0, free=0.6, period=0.016)
    timed = retime(q, seg, cut, patch, tool, lim, planar_2r)
    dt = lim.control_period_s
    qs, piece = timed["q"], timed["piece"]
    same = piece[1:] == piece[:-1]
    dq = np.diff(qs, axis=0) / dt
    _, J = planar_2r(qs, 0)
    tool_speed = np.maximum(np.linalg.norm(np.einsum("kij,kj->ki", J[:-1, :3], dq), axis=1),
                            np.linalg.norm(np.einsum("kij,kj->ki", J[1:, :3], dq), axis=1))
    tol = 1 + 1e-9
    assert (tool_speed[same] <= lim.free_tool_speed * tol).all()
    assert (np.abs(dq[same]) <= lim.joint_speed * tol).all()
    inner = same[1:] & same[:-1]
    assert (np.abs(np.diff(dq, axis=0))[inner] / dt <= lim.joint_accel * tol).all()
    first = np.r_[True, ~same[:-1]] & same                     # the first chord of each piece
    assert (2 * np.abs(dq[first]) / dt <= lim.joint_accel * tol).all()
    # the timing is near time-optimal still: some figure binds
    assert tool_speed.max() > 0.95 * lim.free_tool_speed or np.abs(dq).max() > 0.95 * lim.joint_speed.max()


def test_grid_is_refined_where_samples_break_a_limit():
    # coarse waypoints on a wavy path, gridpoints = waypoints, no margin: samples between
    # gridpoints exceed the acceleration limit until the grid is refined there
    c = np.linspace(0, 1, 15)
    q = np.stack([0.6 + 0.3 * c, 0.3 + 0.4 * np.sin(12 * c), 0 * c], 1)
    lim = make_limits(nq=3, speed=1.0, accel=2.0, margin=0.0, subdivisions=1)
    timed = retime(q, *labels(len(q)), lim, planar_2r)
    pt = timed.pieces[0]
    assert pt.refinements >= 1 and len(pt.s) > len(JointPath(q).gridpoints(1))
    assert pt.scale < 1.02  # refinement, not a uniform slow-down, did most of the work
    assert violations(timed, lim) == []
    assert limit_usage(timed, lim)["joint_accel"]["max"] > 0.97


def test_inter_cap_is_its_own():
    q, seg, cut, patch, tool = mixed_trajectory()
    base = make_limits(nq=3, speed=3.0, accel=30.0)
    fast = Limits(**{**base.__dict__, "inter_tool_speed": 0.15})
    # the faster approach slows to the cut's cap before the cut: a controller chord from an
    # approach sample into the cut's interval is held to the stricter cap, as the export's re-check
    # holds it; so it runs above the cut's cap, below its own
    for lim, cap, least in ((base, 0.08, 0.9 * 0.08), (fast, 0.15, 0.08)):
        timed = retime(q, seg, cut, patch, tool, lim, planar_2r)
        v = np.linalg.norm(timed["tool_velocity"], axis=1)[timed["segment"] == INTER]
        assert least < v.max() <= cap * (1 + 1e-9)
        assert violations(timed, lim) == []


def test_joins_are_rest_on_the_waypoints():
    q, seg, cut, patch, tool = mixed_trajectory()
    lim = make_limits(nq=3, speed=1.0, accel=2.0)
    timed = retime(q, seg, cut, patch, tool, lim, planar_2r)
    pieces = split_pieces(seg, cut, patch, tool)
    first = np.r_[0, np.flatnonzero(np.diff(timed["piece"])) + 1]
    assert len(first) == len(pieces)
    for k, p in zip(first, pieces):
        np.testing.assert_array_equal(timed["q"][k], q[p.first])
        assert np.all(timed["qd"][k] == 0)
        first_interval = interval_labels(seg, cut, patch, tool, p.first, p.last)[0]
        assert timed["segment"][k] == first_interval[0] and timed["cut_id"][k] == first_interval[1]
    assert np.all(timed["qd"][-1] == 0)
    np.testing.assert_array_equal(timed["q"][-1], q[-1])


def test_a_cut_is_entered_and_left_at_the_window_speed():
    """The approach, the cut and the retract are one piece: the samples are labelled as their
    waypoint intervals (the cut's samples cut, the leads' inter), the arm rests only at the
    piece's ends, and the tool enters and leaves the cut inside the window: every cut sample is
    inside it, and so are the samples of the leads' steps next to the cut."""
    q, seg, cut, patch, tool = mixed_trajectory()
    lim = make_limits(nq=3, speed=3.0, accel=30.0, margin=0.01)
    timed = retime(q, seg, cut, patch, tool, lim, planar_2r)
    piece = split_pieces(seg, cut, patch, tool)[1]
    assert (piece.segment, piece.cut_id) == (CUT, 0)
    mine = timed["piece"] == 1
    assert set(timed["segment"][mine].tolist()) == {INTER, CUT}
    assert set(timed["cut_id"][mine & (timed["segment"] == INTER)].tolist()) == {-1}
    speed = np.linalg.norm(timed["tool_velocity"], axis=1)
    on_cut = np.flatnonzero(mine & (timed["segment"] == CUT))
    assert np.all(np.diff(on_cut) == 1)
    assert speed[on_cut].min() >= lim.cut_speed_min and speed[on_cut].max() <= lim.cut_speed_max
    # the leads' steps next to the clay hold the window too: the tool gathers speed before them
    assert speed[on_cut[0] - 1] >= lim.cut_speed_min * (1 - 1e-6)
    assert speed[on_cut[-1] + 1] >= lim.cut_speed_min * (1 - 1e-6)
    assert len(timed.pieces[1].relaxed) == 0
    assert violations(timed, lim) == []


def test_split_pieces_gives_connecting_motion_to_the_lower_kind():
    seg = np.array([0, 0, 2, 2, 2, 0, 0, 1, 1, 2, 2])
    cut = np.array([-1, -1, 0, 0, 0, -1, -1, -1, -1, 1, 1])
    z = np.zeros_like(seg)
    pieces = split_pieces(seg, cut, z, z)
    # an approach and its cut are one piece, labelled as the cut
    assert [(p.first, p.last, p.segment, p.cut_id) for p in pieces] == [
        (0, 2, FREE, -1), (2, 4, CUT, 0), (4, 7, FREE, -1), (7, 10, CUT, 1)]
    assert interval_labels(seg, cut, z, z, 7, 10)[:, :2].tolist() == [[INTER, -1], [INTER, -1], [CUT, 1]]


def test_a_cut_and_its_leads_are_one_piece_but_two_cuts_are_not():
    # inter, cut 0, inter, cut 1 (no free motion between), inter, free; then another patch's inter
    seg = np.array([0, 1, 1, 2, 2, 2, 1, 1, 2, 2, 1, 1, 0, 1, 1, 0])
    cut = np.array([-1, -1, -1, 0, 0, 0, -1, -1, 1, 1, -1, -1, -1, -1, -1, -1])
    patch = np.array([0] * 13 + [1, 1, 1])
    z = np.zeros_like(seg)
    pieces = split_pieces(seg, cut, patch, z)
    # the step from the inter run onto cut 1 is inter motion: cut 0's piece's
    assert [(p.first, p.last, p.segment, p.cut_id) for p in pieces] == [
        (0, 1, FREE, -1), (1, 8, CUT, 0), (8, 11, CUT, 1), (11, 13, FREE, -1), (13, 14, INTER, -1),
        (14, 15, FREE, -1)]


def test_binding_joint_speed_is_reported():
    # joint 0 may move at 0.02 rad/s only: the cartesian tool cuts at 20 mm/s < 30 mm/s
    q, _ = straight([1, 0, 0], 0.05, n=26)
    lim = make_limits(speed=[0.02, 3, 3, 3, 3, 3], margin=0.01)
    timed = retime(q, *labels(len(q), cut_id=7, patch_id=3), lim, cartesian)
    assert timed.pieces[0].duration_toppra == pytest.approx(0.05 / (0.02 * 0.99), rel=5e-3)
    runs = slow_cut_runs(timed, lim)
    # every sample is slow; the speed limit of j0 binds everywhere but on the (one-sample) ramps
    assert sum(r["n_samples"] for r in runs) == len(timed["t"])
    assert {r["where"] for r in runs} == {"whole"}
    speed_runs = [r for r in runs if r["binding"]["limit"] == "joint_speed"]
    assert len(speed_runs) == 1 and speed_runs[0]["n_samples"] >= len(timed["t"]) - 4
    assert speed_runs[0]["binding"]["joint"] == "j0" and "j0" in speed_runs[0]["why"]
    assert all(r["binding"]["joint"] == "j0" for r in runs)
    assert speed_runs[0]["cut_id"] == 7 and speed_runs[0]["patch_id"] == 3
    rep = summarise(timed, lim, baseline_duration(q, 1.0, 1.4), ["a", "b", "c", "d"])
    assert rep["cut"]["time_in_window_fraction"] == 0.0
    assert rep["patches"][0]["name"] == "d"


def test_ramps_at_cut_ends_are_reported_as_acceleration():
    q, _ = straight([0, 1, 0], 0.1)
    lim = make_limits(accel=0.5)
    timed = retime(q, *labels(len(q)), lim, cartesian)
    runs = slow_cut_runs(timed, lim)
    assert [r["where"] for r in runs] == ["start", "end"]
    for r in runs:
        assert r["binding"]["limit"] == "joint_accel" and r["binding"]["joint"] == "j1"
    # ramp to 30 mm/s at 0.5 m/s^2 takes 60 ms
    assert runs[0]["t_s"][1] == pytest.approx(0.06, abs=lim.control_period_s + 1e-3)


def test_tool_speed_constraint_bounds_x():
    q, u = straight([3, 4, 0], 0.1, n=11)
    path = JointPath(q)
    gain = tool_speed_gain(path, cartesian, 0)
    c = ToolSpeedConstraint(gain, 0.05)
    grid = path.gridpoints(2)
    *rest, xbound = c.compute_constraint_params(path, grid)
    assert all(r is None for r in rest)
    # s is joint-space arc length and the tool moves 1 m per unit s here
    np.testing.assert_allclose(xbound[:, 1], 0.05 ** 2, rtol=1e-9)
    np.testing.assert_array_equal(xbound[:, 0], 0.0)
    # same form as toppra's own joint velocity constraint: one joint bound of 0.05 * u_0 rad/s
    v = JointVelocityConstraint(np.r_[0.05 * abs(u[0]), np.full(5, 10.0)])
    xb_toppra = v.compute_constraint_params(path, grid)[-1]
    np.testing.assert_allclose(xb_toppra[:, 1], xbound[:, 1], rtol=1e-6)


def test_no_tool_motion_is_unbounded_by_the_tool_constraint():
    # only the turntable-like joint 4 moves: tool speed constraint inactive, joint limits time it
    q = np.zeros((11, 6))
    q[:, 4] = np.linspace(0, 1.0, 11)
    lim = make_limits(speed=0.5, accel=1.0)
    timed = retime(q, *labels(len(q), segment=FREE), lim, cartesian)
    assert timed.pieces[0].duration_toppra == pytest.approx(1.0 / 0.5 + 0.5 / 1.0, rel=3e-3)


def test_spline_that_would_leave_a_joint_limit_is_monotone_there():
    q = np.zeros((4, 6))
    q[:, 3] = [0.0, 0.99, 0.999, 0.0]  # the quintic through them overshoots 1.0 between the waypoints
    lim = make_limits(upper=1.0)
    free = JointPath(q)
    s = free.s_waypoints
    assert free(np.linspace(0, s[-1], 200))[:, 3].max() > 1.0 + 1e-6
    path = JointPath(q, lim.lower, lim.upper)
    assert path.monotone_joints.tolist() == [3]
    np.testing.assert_allclose(path(s), q, atol=1e-12)  # still through every waypoint
    timed = retime(q, *labels(4, segment=FREE), lim, cartesian)
    assert timed["q"][:, 3].max() <= 1.0
    assert violations(timed, lim) == []


@pytest.mark.parametrize("mutate, field", [
    (lambda a: a.update(q=a["q"][:, :5]), "q"),
    (lambda a: a.update(q=np.where(np.arange(6) == 0, np.nan, a["q"])), "q"),
    (lambda a: a.update(segment=np.full_like(a["segment"], 5)), "segment"),
    (lambda a: a.update(cut_id=a["cut_id"][:3]), "cut_id"),
    (lambda a: a.update(q=a["q"] + 6.0), "q"),
    (lambda a: a.update(tool_index=a["tool_index"] - 1), "tool_index"),
])
def test_bad_input_is_a_user_error(mutate, field):
    q, _ = straight([1, 0, 0], 0.05, n=6)
    seg, cut, patch, tool = labels(6)
    a = {"q": q, "segment": seg, "cut_id": cut, "patch_id": patch, "tool_index": tool}
    mutate(a)
    with pytest.raises(UserError) as e:
        retime(a["q"], a["segment"], a["cut_id"], a["patch_id"], a["tool_index"], make_limits(), cartesian,
               file="traj.npz")
    assert not isinstance(e.value, InfeasibleError)
    assert str(e.value).startswith(f"traj.npz: {field}: ")


def test_deterministic():
    q, seg, cut, patch, tool = mixed_trajectory()
    lim = make_limits(nq=3, speed=1.0, accel=2.0, margin=0.01)
    h = []
    for _ in range(2):
        timed = retime(q, seg, cut, patch, tool, lim, planar_2r)
        h.append(hashlib.sha256(b"".join(timed[k].tobytes() for k in sorted(timed.arrays))).hexdigest())
    assert h[0] == h[1]


def test_movej_baseline_is_the_trapezoid():
    v, a = 1.0, 1.4
    # long move: cruise; short move: triangle
    np.testing.assert_allclose(movej_time([2.0, 0.1], v, a), [2.0 / v + v / a, 2 * np.sqrt(0.1 / a)])
    q = np.zeros((3, 7))
    q[1, 1], q[2, 1], q[2, 6] = 0.1, 0.3, 0.5  # the leading axis moves 0.1 then 0.2; table turns 0.5 rad
    b = baseline_duration(q, v, a, turntable_speed=0.25)
    assert b["duration_s"] == pytest.approx(2 * np.sqrt(0.1 / a) + 2 * np.sqrt(0.2 / a) + 0.5 / 0.25)
    assert b["constant_speed_duration_s"] == pytest.approx(0.3 + 2.0)
    assert b["moves"] == 2


def test_a_stop_splits_its_run_and_the_arm_rests_there():
    """A stop inside a free run (where the table turns) ends a piece there: the run becomes two
    pieces meeting at the stop, and the timed motion passes the stop's waypoint at rest; stops
    on a run's ends or absent change nothing."""
    seg = np.array([0, 0, 2, 2, 2, 0, 0, 1, 1, 2, 2])
    cut = np.array([-1, -1, 0, 0, 0, -1, -1, -1, -1, 1, 1])
    z = np.zeros_like(seg)
    stops = np.zeros(len(seg), bool)
    stops[[5, 2]] = True                 # inside the free run 4..7; 2 is a run end already
    pieces = split_pieces(seg, cut, z, z, stops)
    assert [(p.first, p.last, p.segment) for p in pieces] == [
        (0, 2, FREE), (2, 4, CUT), (4, 5, FREE), (5, 7, FREE), (7, 10, CUT)]
    assert split_pieces(seg, cut, z, z, np.zeros(len(seg), bool)) == split_pieces(seg, cut, z, z)

    q, seg, cut, patch, tool = mixed_trajectory()
    free = np.flatnonzero(seg == FREE)
    k = int(free[free > 30][10])          # a waypoint inside the second free run
    stops = np.zeros(len(seg), bool)
    stops[k] = True
    lim = make_limits(nq=3, speed=1.0, accel=2.0)
    plain = retime(q, seg, cut, patch, tool, lim, planar_2r)
    timed = retime(q, seg, cut, patch, tool, lim, planar_2r, stops=stops)
    at = np.flatnonzero(np.all(timed["q"] == q[k], axis=1))
    assert len(at) == 1 and np.all(timed["qd"][at[0]] == 0)
    assert timed["piece"].max() == plain["piece"].max() + 1
    near = int(np.argmin(np.abs(plain["q"] - q[k]).max(axis=1)))      # without the stop it passes moving
    assert np.abs(plain["qd"][near]).max() > 0.05
    assert violations(timed, lim) == []


def test_the_table_jumps_at_its_stop_with_the_arm_at_rest():
    """A trajectory that holds the table (here the last joint) on one angle up to a stop and on
    another from it on, as the optimiser plans it: the timed motion holds the old angle to the
    stop exactly (the piece before it does not bend towards the new one), jumps there once,
    between two samples where every joint is at rest, and breaks no limit."""
    q, seg, cut, patch, tool = mixed_trajectory()
    free = np.flatnonzero(seg == FREE)
    second = free[free > 30]
    k = int(second[10])
    q = q.copy()
    q[second[0]:k, 2] = 0.1                # held on the previous cut's angle up to the stop ...
    q[k:, 2] = 0.4                         # ... and on the next cut's from it on
    stops = np.zeros(len(seg), bool)
    stops[k] = True
    lim = make_limits(nq=3, speed=1.0, accel=2.0)
    timed = retime(q, seg, cut, patch, tool, lim, planar_2r, stops=stops)
    jump = np.abs(np.diff(timed["q"][:, 2]))
    j = int(np.argmax(jump))
    assert jump[j] == pytest.approx(0.3, abs=1e-12)
    assert np.sort(jump)[-2] <= lim.joint_speed.max() * lim.control_period_s * 1.01     # the only jump
    assert np.all(timed["q"][j + 1] == q[k]) and np.all(timed["qd"][j + 1] == 0)
    assert np.abs(timed["qd"][j]).max() <= lim.joint_accel.max() * lim.control_period_s * 1.01
    before = (timed["piece"] == timed["piece"][j]) & (np.arange(len(timed["t"])) <= j)
    assert np.abs(timed["q"][before, 2] - 0.1).max() < 1e-12
    assert violations(timed, lim) == []


def test_toppra_profile_is_toppras_own():
    # retime drives toppra's two passes itself (on toppra's LP solver): TOPPRA's profile, bit for bit
    q, seg, cut, patch, tool = mixed_trajectory()
    lim = make_limits(nq=3, speed=[1.0, 1.2, 0.8], accel=[2.0, 3.0, 4.0], margin=0.01)
    c = np.linspace(0, 1, 15)
    wavy = np.stack([0.6 + 0.3 * c, 0.3 + 0.4 * np.sin(12 * c), 0 * c], 1)
    paths = [(JointPath(q[p.first:p.last + 1], lim.lower, lim.upper), p.segment)
             for p in split_pieces(seg, cut, patch, tool)] + [(JointPath(wavy), CUT)]
    for path, segment in paths:
        # a lone cut starts at rest: the window's lower bound cannot hold next to its ends
        constraints = piece_constraints(SpeedBounds.uniform(segment, path.length, lim), lim,
                                        tool_speed_gain(path, planar_2r, 0), relaxed=lambda s: s < np.inf)
        for grid in (path.gridpoints(1), path.gridpoints(3)):
            algo = TOPPRA(constraints, path, gridpoints=grid, solver_wrapper="seidel")
            _, sd, _ = algo.compute_parameterization(0.0, 0.0)
            mine, code = toppra_profile(constraints, path, grid)
            assert code is None and np.array_equal(mine, sd)


def test_pieces_are_timed_as_if_alone_in_few_kinematics_calls():
    q, seg, cut, patch, tool = mixed_trajectory()
    lim = make_limits(nq=3, speed=1.0, accel=2.0, margin=0.01)
    calls = []

    def counted(qq, tool_index):
        calls.append(len(qq))
        return planar_2r(qq, tool_index)

    timed = retime(q, seg, cut, patch, tool, lim, counted)
    pieces = split_pieces(seg, cut, patch, tool)
    rounds = 1 + max(p.refinements for p in timed.pieces) + max(p.fix_scalings for p in timed.pieces)
    assert len(calls) <= 2 * rounds < 2 * len(pieces)   # gridpoints and samples of all pieces per round
    for k, p in enumerate(pieces):
        alone = retime(q[p.first:p.last + 1], *labels(p.n_waypoints, p.segment, p.cut_id, p.patch_id,
                                                      p.tool_index), lim, planar_2r)
        mine = timed["piece"] == k
        keep = slice(None) if k == len(pieces) - 1 else slice(0, -1)   # the join is the next piece's
        for name in ("q", "qd", "qdd", "tool_position", "tool_velocity"):
            np.testing.assert_array_equal(timed[name][mine], alone[name][keep])


def test_the_window_holds_on_the_leads_steps_next_to_the_clay():
    """SpeedBounds: the window's lower bound on the cut's intervals and on the approach's last and
    the retract's first interval (the wire meets the clay a little before the cut's first point
    and leaves it a little after its last), none farther out on the leads or at the piece's ends;
    the window's upper bound on the same intervals."""
    lim = make_limits(nq=3, speed=3.0, accel=30.0)
    kinds = np.array([INTER, INTER, CUT, CUT, INTER, INTER])
    bounds = SpeedBounds(np.arange(7.0), kinds, lim)
    v_min, v_max = bounds(np.arange(6) + 0.5)
    np.testing.assert_array_equal(v_min, lim.cut_speed_min * np.array([0, 1, 1, 1, 1, 0]))
    assert np.all(v_max[1:5] <= lim.cut_speed_max)
    assert np.all(bounds(np.array([0.0, 6.0]))[0] == 0.0)
