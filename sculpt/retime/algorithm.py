"""Time-optimal retiming of a joint trajectory with toppra, sampled at the controller period.

For each piece of the trajectory (``path.split_pieces``: a cut with its approach
and retract, or a free run; rest at every join, see :mod:`sculpt.retime.path` for
why) toppra's TOPPRA finds the fastest path-speed profile ``sd(s)`` under joint
speed, joint acceleration and tool speed bounds (:mod:`sculpt.retime.constraints`:
on cut intervals the cut-speed window, its lower bound too) on EXPLICIT gridpoints
(the waypoints, each interval subdivided: on toppra's automatic grid the samples
overshoot the limits by 0.4-4 %).

Where no timing within the joint limits keeps the tool at the window's lower bound,
the piece is timed as fast as the limits allow there (:mod:`sculpt.retime.profile`
says why that is the best timing).

toppra's discretisation has a constant path acceleration ``u_i`` on each grid
interval, so ``sd^2`` is linear in ``s`` there; the profile is evaluated
exactly on the geometric path (never through a re-fitted spline in time):

    s(t) = s_i + sd_i tau + u_i tau^2 / 2,   sd(t) = sd_i + u_i tau,
    q = q(s),  qd = q'(s) sd,  qdd = q''(s) sd^2 + q'(s) u.

Each piece's duration is rounded up to a whole number of control periods
(a uniform time scaling t -> f t, f >= 1, which divides speeds by f and
accelerations by f^2), so every join, where the robot is at rest on a
waypoint, falls exactly on a sample. Every sample is then checked against
every limit; where a sample between gridpoints exceeds a speed or
acceleration limit, gridpoints are added around it and toppra runs again,
and what still exceeds is mended by slowing the piece by the factor that
brings it back inside. Joint position limits cannot be mended by timing: a
joint whose curve would leave them between waypoints is interpolated
monotonically instead (``JointPath``), and a sample outside them is an
:class:`~sculpt.core.errors.InfeasibleError`.

Speed: TOPPRA's two passes are run by :func:`.profile.toppra_profile` (on toppra's
own LP solver, the same profile bit for bit), and the pieces take each of these
steps together, so that their gridpoints and samples reach the kinematics in a
few large calls (:func:`_time_pieces`); each piece is still timed and checked
as if alone: on the 5000-waypoint synthetic of bench/bench_retime.py, TOPPRA's
per-stage Python and one kinematics call per piece and round would take most of
the time.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..core import log
from ..core.errors import InfeasibleError, UserError
from .constraints import Limits, SpeedBounds, ToolJacobians, joint_constraints
from .path import KIND_NAMES, JointPath, path_interval_labels, split_pieces
from .profile import PieceTiming, time_piece

#: Relative slack of the sample check (floating point only; the plan keeps ``margin``).
CHECK_RTOL = 1e-9
#: Slack of the joint position check, rad.
POSITION_TOL = 1e-9
#: Time-scaling iterations before a piece is declared impossible to sample within its limits.
MAX_SCALINGS = 8
#: Grid refinements where samples exceed a limit by more than REFINE_ABOVE (relative), before scaling.
MAX_REFINES = 3
REFINE_ABOVE = 0.002
#: Most configurations handed to the kinematics in one call (the pieces' blocks are batched up to it).
KINEMATICS_BATCH = 20000
#: Relative slack of rounding a duration up to whole control periods: a duration a rounding error
#: above n periods is n periods
PERIOD_ROUNDING_SLACK = 1e-9
#: Relative overshoot of each slow-down, so that the slowed samples land inside the limits, not on them
SLOWDOWN_SLACK = 1e-6
#: Each slow-down after the first overshoots by this much more (relative): slowing a piece moves
#: its samples along the profile, and those of a profile with sharp peaks between them creep up
#: towards the peaks by a little each time
SLOWDOWN_GROWTH = 5e-3


@dataclass
class Retimed:
    """A retimed trajectory sampled at the control period.

    Arrays (K samples): ``t`` (K,) s; ``q``, ``qd``, ``qdd`` (K, nq) rad, rad/s,
    rad/s^2; ``segment`` (K,) int8; ``cut_id``, ``patch_id``, ``tool_index``,
    ``piece`` (K,) int64; ``tool_position`` (K, 3) m, ``tool_rotation``
    (K, 3, 3), ``tool_velocity`` (K, 3) m/s (TCP relative to the workpiece).
    """

    arrays: dict
    pieces: list = field(default_factory=list)
    limits: Limits | None = None
    #: (K,) path position of every sample in its piece's JointPath (not saved)
    path_s: np.ndarray | None = None

    def __getitem__(self, name):
        return self.arrays[name]

    @property
    def duration(self) -> float:
        return float(self.arrays["t"][-1]) if len(self.arrays["t"]) else 0.0


def sample_intervals(pt: PieceTiming, s: np.ndarray) -> np.ndarray:
    """The waypoint interval of the piece's path that each path position ``s`` (M,) lies in (a
    sample on a waypoint: the interval that starts there; the path's end: its last)."""
    return pt.bounds.intervals_at(s)[1]


def _path_samples(pt: PieceTiming, limits: Limits):
    """Samples of one piece at k * period, k = 0..n_periods: path position s and q, qd, qdd."""
    dt = limits.control_period_s
    local = np.arange(pt.n_periods + 1) * dt
    s, sd, sdd = pt.sample(local)
    d1 = pt.path(s, 1)
    q = pt.path(s)
    qd = d1 * sd[:, None]
    qdd = pt.path(s, 2) * (sd ** 2)[:, None] + d1 * sdd[:, None]
    q[0], q[-1] = pt.path.q_waypoints[0], pt.path.q_waypoints[-1]
    qd[0] = qd[-1] = 0.0
    return s, q, qd, qdd


def _sample_pieces(pts: list, limits: Limits, kinematics: ToolJacobians) -> list:
    """:func:`_path_samples` of pieces with the tool's pose and velocity at every sample:
    ``[(s, q, qd, qdd, poses, v)]``, the kinematics of all pieces in a few calls."""
    path = [_path_samples(pt, limits) for pt in pts]
    kin = _batched_kinematics(kinematics, [(pt.piece.tool_index, p[1]) for pt, p in zip(pts, path)])
    return [(s, q, qd, qdd, poses, np.einsum("kij,kj->ki", J[:, :3, :], qd), J)
            for (s, q, qd, qdd), (poses, J) in zip(path, kin)]


def _chord_scale(q, J, limits: Limits, cap) -> np.ndarray:
    """Per sample (K,), ``cap`` the tool speed cap at each sample (K,) or of all: the time scaling that brings the motion the controller makes of the
    samples inside the limits (<= 1: inside). The controller moves linearly in joint space from
    one sample to the next: at the constant joint speed dq / dt of the chord, the tool at
    ``|J dq / dt|`` (J at either end), the speed changing by the chords' second difference at a
    sample and from rest at the piece's ends (2 |dq| / dt^2 over the first and last period).
    These differ from the path's own speed and acceleration at the samples by the path's
    curvature over one period, most where the joints accelerate hard on a fast free motion; the
    export re-checks its programs by them."""
    K = len(q)
    need = np.zeros(K)
    if K < 2:
        return need
    dt = limits.control_period_s
    dq = np.diff(q, axis=0) / dt                                                  # (K-1, nq)
    # a chord's cap is the stricter of its two samples' (the re-check's: the strictest kind of
    # motion an interval touches)
    cap = np.broadcast_to(np.asarray(cap, dtype=np.float64), (K,))
    tool = np.maximum(np.linalg.norm(np.einsum("kij,kj->ki", J[:-1, :3, :], dq), axis=1),
                      np.linalg.norm(np.einsum("kij,kj->ki", J[1:, :3, :], dq), axis=1)) \
        / np.minimum(cap[:-1], cap[1:])
    joint = np.max(np.abs(dq) / limits.joint_speed, axis=1)
    per_chord = np.maximum(tool, joint)
    need[:-1] = per_chord
    need[1:] = np.maximum(need[1:], per_chord)
    acc = np.zeros((K, dq.shape[1]))
    acc[1:-1] = np.abs(np.diff(dq, axis=0)) / dt
    acc[0], acc[-1] = 2.0 * np.abs(dq[0]) / dt, 2.0 * np.abs(dq[-1]) / dt
    return np.maximum(need, np.sqrt(np.max(acc / limits.joint_accel, axis=1)))


def _grid_gains(jobs: list, kinematics: ToolJacobians) -> list:
    """:func:`.constraints.tool_speed_gain` of paths at their gridpoints, ``jobs`` [(path,
    tool_index, s)], the kinematics of all of them in a few calls."""
    kin = _batched_kinematics(kinematics, [(ti, path(s)) for path, ti, s in jobs])
    return [np.linalg.norm(np.einsum("nij,nj->ni", J[:, :3, :], path(s, 1)), axis=1)
            for (path, _, s), (_, J) in zip(jobs, kin)]


def _refined_gains(moving: list, grid_of: dict, known: dict, paths: list, pieces: list,
                   kinematics: ToolJacobians) -> dict:
    """The tool-speed gains of pieces ``moving`` at their gridpoints ``grid_of``: {piece: (M,)}.

    A refined grid keeps every gridpoint of the one before (:func:`_refined`), whose gains
    ``known`` has: only the added gridpoints go to the kinematics."""
    jobs, keep = [], {}
    for k in moving:
        grid, s = grid_of[k], grid_of[k]
        if k in known:
            old_s, old_gain = known[k]
            pos = np.minimum(np.searchsorted(grid, old_s), len(grid) - 1)
            if np.array_equal(grid[pos], old_s):
                new = np.ones(len(grid), bool)
                new[pos] = False
                keep[k] = (pos, old_gain, new)
                s = grid[new]
        jobs.append((paths[k], pieces[k].tool_index, s))
    out = {}
    for k, gain in zip(moving, _grid_gains(jobs, kinematics)):
        if k in keep:
            pos, old_gain, new = keep[k]
            full = np.empty(len(grid_of[k]))
            full[pos], full[new] = old_gain, gain
            gain = full
        out[k] = gain
    return out


def _batched_kinematics(kinematics: ToolJacobians, jobs: list) -> list:
    """``kinematics`` of blocks of configurations, ``jobs`` [(tool_index, q (M, nq))] -> [(poses,
    J)]: the blocks of one tool concatenated, up to ``KINEMATICS_BATCH`` configurations a call.
    The kinematics is per configuration, so every block gets the numbers a call of its own gives;
    one call per piece and round spent most of its time in per-call overhead."""
    out = [None] * len(jobs)
    for tool in sorted({ti for ti, _ in jobs}):
        mine = [r for r, (ti, _) in enumerate(jobs) if ti == tool]
        while mine:
            batch, rows = [], 0
            while mine and (not batch or rows + len(jobs[mine[0]][1]) <= KINEMATICS_BATCH):
                rows += len(jobs[mine[0]][1])
                batch.append(mine.pop(0))
            poses, J = kinematics(np.concatenate([jobs[r][1] for r in batch]), tool)
            a = 0
            for r in batch:
                b = a + len(jobs[r][1])
                out[r] = (poses[a:b], J[a:b])
                a = b
    return out


def _needed_scale(qd, qdd, v, limits: Limits, cap) -> np.ndarray:
    """Per sample (K,): the time scaling that brings it inside the speed/accel limits (<= 1: inside)."""
    r_v = np.max(np.abs(qd) / limits.joint_speed, axis=1, initial=0.0)
    r_a = np.max(np.abs(qdd) / limits.joint_accel, axis=1, initial=0.0)
    r_t = np.linalg.norm(v, axis=1) / cap
    return np.maximum(np.maximum(r_v, np.sqrt(r_a)), r_t)


def _refined(grid: np.ndarray, s_bad: np.ndarray) -> np.ndarray:
    """``grid`` with the intervals around path positions ``s_bad`` split in four."""
    i = np.clip(np.searchsorted(grid, s_bad, side="right") - 1, 0, len(grid) - 2)
    i = np.unique(np.clip(np.r_[i - 1, i, i + 1], 0, len(grid) - 2))
    new = grid[i][:, None] + np.diff(grid)[i][:, None] * np.array([0.25, 0.5, 0.75])[None, :]
    return np.unique(np.r_[grid, new.ravel()])


def _time_pieces(pieces: list, paths: list, bounds: list, limits: Limits, kinematics: ToolJacobians, joint,
                 file) -> list:
    """Time every piece, sample it at the control period, and make every sample respect the limits.

    ``bounds``: the tool speed bounds of each piece (:class:`.constraints.SpeedBounds`).
    Returns ``[(PieceTiming, s_k, (q, qd, qdd, poses, v))]``, one per piece. Where samples
    between gridpoints exceed a speed or acceleration limit (by more than ``REFINE_ABOVE``),
    gridpoints are added around them and toppra runs again (up to ``MAX_REFINES`` times); what
    still exceeds is mended by slowing the piece uniformly (time scaling, at most
    ``MAX_SCALINGS`` times). Every piece goes its own way through these steps, as if alone; the
    pieces take each step together, so that their gridpoints and samples reach the kinematics
    in a few large calls. Of pieces that cannot be timed, the first one's error is raised.
    """
    dt = limits.control_period_s
    done, errors, grids = [None] * len(pieces), {}, [None] * len(pieces)
    mend = {}            # piece -> (timing, s_k, samples, need): left to time scaling
    known_gains = {}     # piece -> (gridpoints, tool-speed gains there) of its last timing
    active = list(range(len(pieces)))
    bar = log.Progress("retime", len(pieces))
    for refine in range(MAX_REFINES + 1):
        if not active:
            break
        moving = [k for k in active if paths[k].length > 0.0]
        grid_of = {k: paths[k].gridpoints(limits.grid_subdivisions) if grids[k] is None else grids[k]
                   for k in moving}
        gain_of = _refined_gains(moving, grid_of, known_gains, paths, pieces, kinematics)
        timed = {}
        for k in active:
            try:
                pt = time_piece(pieces[k], paths[k], limits, kinematics, joint, grid_of.get(k), gain_of.get(k),
                                bounds[k])
            except InfeasibleError as e:
                errors[k] = e.located(file=file)
                continue
            pt.refinements = refine
            pt.n_periods = int(np.ceil(pt.duration_toppra / dt - PERIOD_ROUNDING_SLACK))
            pt.scale = pt.n_periods * dt / pt.duration_toppra if pt.duration_toppra > 0 else 1.0
            timed[k] = pt
            if k in grid_of and pt.s is grid_of[k]:   # not toppra's finer retry grid
                known_gains[k] = (pt.s, gain_of[k])
            if refine == 0:
                bar.update(1, "pieces timed")
        active = []
        for k, (pt, s_k, samples, need, chord) in _sampled(timed, limits, kinematics).items():
            if pt.n_periods == 0:
                done[k] = (pt, s_k, samples)
                continue
            # a finer grid mends what toppra's gridpoints miss; the chords' excess is the control
            # period's own, which only a slower timing mends
            bad = need > 1.0 + REFINE_ABOVE
            if not bad.any() or refine == MAX_REFINES:
                mend[k] = (pt, s_k, samples, np.maximum(need, chord))
            else:
                grids[k] = _refined(pt.s, s_k[bad])
                active.append(k)
    while mend:
        again = {}
        for k, (pt, s_k, samples, need) in mend.items():
            worst = float(need.max())
            if worst <= 1.0 + CHECK_RTOL:
                done[k] = (pt, s_k, samples)
            elif pt.fix_scalings >= MAX_SCALINGS:
                errors[k] = InfeasibleError(
                    f"waypoints {pt.piece.first}..{pt.piece.last}: samples still exceed a speed or acceleration "
                    f"limit by {100 * (worst - 1):.3g} % after {MAX_SCALINGS} slow-downs", file=file, field="q")
            else:
                overshoot = (1.0 + SLOWDOWN_SLACK) * (1.0 + SLOWDOWN_GROWTH * pt.fix_scalings)
                pt.fix_scalings += 1
                pt.n_periods = int(np.ceil(pt.n_periods * worst * overshoot))
                pt.scale = pt.n_periods * dt / pt.duration_toppra
                again[k] = pt
        mend = {k: (pt, s_k, samples, np.maximum(need, chord))
                for k, (pt, s_k, samples, need, chord) in _sampled(again, limits, kinematics).items()}
    bar.close()
    if errors:
        raise errors[min(errors)]
    return done


def _sampled(timings: dict, limits: Limits, kinematics: ToolJacobians) -> dict:
    """{piece: (timing, s_k, (q, qd, qdd, poses, v), need, chord)}: the samples of the pieces'
    timings {piece: PieceTiming} and the time scaling each sample needs, by the path's speed and
    acceleration there (:func:`_needed_scale`) and by the controller's chords (:func:`_chord_scale`)."""
    out = {}
    for (k, pt), (s_k, *samples) in zip(timings.items(), _sample_pieces(list(timings.values()), limits, kinematics)):
        cap = pt.bounds.interval_max[sample_intervals(pt, s_k)]
        *samples, J = samples
        out[k] = (pt, s_k, samples, _needed_scale(samples[1], samples[2], samples[4], limits, cap),
                  _chord_scale(samples[0], J, limits, cap))
    return out


def retime(q, segment, cut_id, patch_id, tool_index, limits: Limits, kinematics: ToolJacobians,
           file=None, stops=None) -> Retimed:
    """Time-optimal timing of a labelled joint trajectory, sampled at ``limits.control_period_s``.

    Parameters
    ----------
    q : (T, nq) rad
        Joint waypoints (``trajectory.npz`` ``q``).
    segment, cut_id, patch_id, tool_index : (T,) int
        Waypoint labels.
    stops : optional (T,) bool
        Waypoints inside a run where the arm rests too (``trajectory.npz`` ``stop``: the table,
        the last joint, turns there); pieces end at them (:func:`..joint_path.split_pieces`),
        the one before on the table angle of the waypoint before the stop: the timed table
        jumps at the stop with the arm at rest, as the cell turns it.
    limits : Limits
    kinematics : callable
        ``(q (M,nq), tool_index) -> (poses (M,4,4), J (M,6,nq))`` of the TCP
        relative to the workpiece (``Cell.tool_jacobians``).
    file : path, optional
        Named in errors about the input.

    Returns
    -------
    Retimed
        Samples at t = k * period; consecutive pieces share their join
        sample (kept once, labelled with the later piece).

    Raises
    ------
    UserError
        Malformed input (shapes, labels, waypoints outside the joint limits).
    InfeasibleError
        A sample outside the joint position limits, or a piece that cannot
        be timed within its limits.
    """
    q = np.asarray(q, dtype=np.float64)
    labels = [np.asarray(a) for a in (segment, cut_id, patch_id, tool_index)]
    _check_input(q, labels, limits, file)
    pieces = split_pieces(*labels, stops)
    dt = limits.control_period_s
    timings, chunks = [], []
    joint = joint_constraints(limits)
    at_stop = np.zeros(len(q), bool) if stops is None else np.asarray(stops, bool)
    paths, bounds, interval_labels = [], [], []
    for piece in pieces:
        q_piece = q[piece.first: piece.last + 1]
        if at_stop[piece.last] and piece.last > piece.first:
            # the arm comes to rest on the stop with the table (the last joint) where it was; the
            # table turns after, the next piece starting on its new angle
            q_piece = q_piece.copy()
            q_piece[-1, -1] = q_piece[-2, -1]
        path = JointPath(q_piece, limits.lower, limits.upper)
        paths.append(path)
        interval_labels.append(path_interval_labels(piece, path, labels))
        bounds.append(SpeedBounds(path.s_waypoints, interval_labels[-1][:, 0], limits) if path.length > 0.0
                      else SpeedBounds.uniform(piece.segment, 0.0, limits))
    for k, (pt, s_k, (q_k, qd_k, qdd_k, poses, v)) in enumerate(_time_pieces(pieces, paths, bounds, limits,
                                                                             kinematics, joint, file)):
        pt.labels = interval_labels[k]
        keep = slice(None) if k == len(pieces) - 1 else slice(0, -1)
        if pt.n_periods == 0:
            keep = slice(0, 1) if k == len(pieces) - 1 else slice(0, 0)
        sample_labels = pt.labels[sample_intervals(pt, s_k[keep])]
        chunks.append((k, q_k[keep], qd_k[keep], qdd_k[keep], poses[keep], v[keep], s_k[keep], sample_labels))
        timings.append(pt)
    timed = Retimed(arrays=_joined_samples(chunks, dt), pieces=timings, limits=limits,
                    path_s=np.concatenate([c[6] for c in chunks]))
    _check_positions(timed, limits, file)
    return timed


def _joined_samples(chunks: list, dt: float) -> dict:
    """The arrays of :class:`Retimed` from the pieces' samples ``chunks`` [(piece, q, qd, qdd,
    poses, v, s, labels (M, 4))] in order, each sample labelled as its waypoint interval, at
    t = k * dt."""
    n = [len(c[1]) for c in chunks]
    piece_of = np.repeat(np.arange(len(chunks), dtype=np.int64), n)
    K = int(sum(n))
    labels = np.concatenate([c[7] for c in chunks]).astype(np.int64).reshape(-1, 4)
    return {
        "t": np.arange(K, dtype=np.float64) * dt,
        "q": np.concatenate([c[1] for c in chunks]),
        "qd": np.concatenate([c[2] for c in chunks]),
        "qdd": np.concatenate([c[3] for c in chunks]),
        "tool_position": np.concatenate([c[4][:, :3, 3] for c in chunks]),
        "tool_rotation": np.concatenate([c[4][:, :3, :3] for c in chunks]),
        "tool_velocity": np.concatenate([c[5] for c in chunks]),
        "piece": piece_of,
        "segment": labels[:, 0].astype(np.int8),
        "cut_id": labels[:, 1].copy(),
        "patch_id": labels[:, 2].copy(),
        "tool_index": labels[:, 3].copy(),
    }


def _check_input(q, labels, limits: Limits, file) -> None:
    if q.ndim != 2 or q.shape[1] != limits.nq:
        raise UserError(f"expected shape (T, {limits.nq}) for the cell's joints "
                        f"{', '.join(limits.joint_names)}, found {list(q.shape)}", file=file, field="q")
    if q.shape[0] < 1:
        raise UserError("the trajectory has no waypoints", file=file, field="q")
    if not np.all(np.isfinite(q)):
        raise UserError("contains NaN or infinite values", file=file, field="q")
    for name, a in zip(("segment", "cut_id", "patch_id", "tool_index"), labels):
        if a.shape != (q.shape[0],):
            raise UserError(f"expected shape [{q.shape[0]}], found {list(a.shape)}", file=file, field=name)
    bad = ~np.isin(labels[0], list(KIND_NAMES))
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise UserError(f"expected 0 (free), 1 (inter) or 2 (cut), found {int(labels[0][i])} at waypoint {i}",
                        file=file, field="segment")
    if np.any(labels[3] < 0):
        raise UserError("expected tool indices >= 0", file=file, field="tool_index")
    out = (q < limits.lower - POSITION_TOL) | (q > limits.upper + POSITION_TOL)
    if out.any():
        i, j = (int(x) for x in np.argwhere(out)[0])
        raise UserError(f"waypoint {i} is outside the limits of joint {limits.joint_names[j]}: "
                        f"{q[i, j]:.6g} rad not in [{limits.lower[j]:.6g}, {limits.upper[j]:.6g}]",
                        file=file, field="q")


def _check_positions(timed: Retimed, limits: Limits, file) -> None:
    q = timed["q"]
    out = (q < limits.lower - POSITION_TOL) | (q > limits.upper + POSITION_TOL)
    if out.any():
        k, j = (int(x) for x in np.argwhere(out)[0])
        raise InfeasibleError(
            f"the joint curve through the waypoints leaves the limits of joint {limits.joint_names[j]} at "
            f"t = {timed['t'][k]:.3f} s ({q[k, j]:.6g} rad not in [{limits.lower[j]:.6g}, "
            f"{limits.upper[j]:.6g}]); add waypoints there", file=file, field="q")
