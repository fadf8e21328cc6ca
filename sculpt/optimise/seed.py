"""The initial joint trajectory of a patch's layout (the seed of the Newton solve).

The second step of a patch solve, after the layout (:mod:`.layout`): the inter + cut + inter
poses of each cut go through the cell's IK as one sequence, one consistent branch and turntable
angle per cut (:func:`seed_cut`, tried from several postures and angles, scored by clearance,
tilted where nothing is clear enough); every joint then takes the whole turns that make the job's
travel least (:func:`.turns.least_travel_turns`); and the runs are joined by free motion, the
shortest clear one of a straight joint-space line, a hop over the clay or a detour through the
rest pose (:func:`assemble`, :mod:`.free_motion`).
"""

from __future__ import annotations

import numpy as np

from ..core import log
from ..robot.ik import ik_branches
from ..robot.tool import pose_matrices
from . import free_motion
from .layout import Layout, LayoutRows, tilt_rotations
from .turns import MAX_BRANCH_STEP_RAD, continuous, least_travel_turns

#: rad: the step between the table angles a cut is tried at (nearest the previous cut's first)
TABLE_TRY_STEP_RAD = np.pi / 4
#: table angles a cut is tried at: the previous cut's angle, then alternately either side of it
#: every TABLE_TRY_STEP_RAD, as many as go round the table once
TABLE_TRY_ANGLES = 8
#: posture seeds tried at each of those angles: the previous configuration, then its four elbow and
#: wrist branches at the same shoulder pan (:func:`posture_seeds`); the pan's other side comes
#: with the IK's own choice of angle
TABLE_POSTURES = 5
#: tries of each tilted frame: the two nearest the previous cut (its posture and table angle
#: first), since every try is an IK run of the whole cut
TILT_TRIES = 2


def posture_seeds(cell, q_from: np.ndarray) -> list[np.ndarray]:
    """Joint vectors that steer the IK's least-travel branch choice to each of the arm's
    shoulder / elbow / wrist branches: q_from first, then the eight sign combinations."""
    out = [np.asarray(q_from, float).copy()]
    for pan in (0.0, np.pi):
        for elbow in (0.5 * np.pi, -0.5 * np.pi):
            for wrist in (-0.5 * np.pi, 0.5 * np.pi):
                q = np.asarray(q_from, float).copy()
                q[0] = q_from[0] + pan
                q[1] = -0.5 * np.pi
                q[2] = elbow
                q[4] = wrist
                out.append(np.clip(q, cell.lower, cell.upper))
    return out


def branch_run(cell, tool, poses: np.ndarray, turntable, branch: int):
    """q (n, nq), ok (n,) of TCP poses (n, 4, 4) on one analytic IK branch
    (:func:`..robot.ik.ik_branches`), the table at ``turntable``: the branch itself where it
    exists at every pose and never steps more than MAX_BRANCH_STEP_RAD (a wrist passing its
    singularity swaps branches), else the cell's IK from the branch's first solution (least
    travel on)."""
    Q, valid = ik_branches(cell, tool, poses, turntable)
    run = np.unwrap(Q[:, branch], axis=0)
    if valid[:, branch].all() and (len(run) < 2 or np.abs(np.diff(run, axis=0)).max() <= MAX_BRANCH_STEP_RAD):
        return run, np.ones(len(run), bool)
    have = np.flatnonzero(valid[:, branch])
    kw = {"turntable": turntable} if cell.has_turntable else {}
    return cell.ik(tool, poses, q_seed=Q[have[0], branch] if len(have) else None, **kw)


def seed_tries(cell, q_prev: np.ndarray) -> list:
    """The (IK seed, turntable angle) tries of a cut after the configuration ``q_prev``, in order:
    first the previous cut's branch and table angle (a short free motion), then the angles nearest
    it, then every posture with the IK's own choice of table angle ("auto"). A seed is a joint
    vector (nq,) or an analytic branch index; the angle None without a turntable."""
    seeds = posture_seeds(cell, q_prev)
    if not cell.has_turntable:
        return [(qs, None) for qs in seeds]
    step = cell.turntable_step
    ks = np.round(np.arange(0, TABLE_TRY_ANGLES) * TABLE_TRY_STEP_RAD / step)       # on the table's grid
    base = float(cell.clamp_turntable(q_prev[-1]))
    angles = [base + sgn * k * step for k in ks for sgn in ((1,) if k == 0 else (1, -1))][:TABLE_TRY_ANGLES]
    angles = [a for a in angles if cell.lower[-1] <= a <= cell.upper[-1]]
    return [(qs, a) for a in angles for qs in seeds[:TABLE_POSTURES]] + [(qs, "auto") for qs in seeds]


class _TriedRuns:
    """The IK runs of a cut's tries, each solved when first asked for (the tries before it first):
    ``runs[i]`` is (q_run (n, nq) unwrapped near q_prev, ok (n,), travel from q_prev (rad), poses
    reached)."""

    def __init__(self, cell, tool, poses: np.ndarray, tries: list, q_prev: np.ndarray):
        self.cell, self.tool, self.poses, self.tries, self.q_prev = cell, tool, poses, tries, q_prev
        self.done = []

    def __getitem__(self, i: int):
        cell = self.cell
        while len(self.done) <= i:
            qs, table = self.tries[len(self.done)]
            kw = {"turntable": table} if cell.has_turntable else {}
            q_run, ok = branch_run(cell, self.tool, self.poses, table, qs) if isinstance(qs, int) else \
                cell.ik(self.tool, self.poses, q_seed=qs, **kw)
            q_run, ok = continuous(cell, np.array(q_run, dtype=float), self.q_prev), np.asarray(ok, bool)
            self.done.append((q_run, ok, float(np.abs(q_run[0] - self.q_prev).max()), int(ok.sum())))
        return self.done[i]


def _attempt(cell, tool, position: np.ndarray, frames: np.ndarray, tries: list, q_prev: np.ndarray, score,
             best):
    """The best of ``best`` and the runs of ``tries`` on the TCP poses (position (n, 3), frames
    (n, 3, 3)): most poses reached, then best ``score``, then least travel from ``q_prev``. Returns
    (best, done): best = ((reached, score, -travel), q_run, ok, frames); done when a run reaches
    every pose with ``score.enough`` (the tries after it are not solved)."""
    enough = getattr(score, "enough", np.inf) if score is not None else -np.inf
    many = getattr(score, "many", None) if score is not None else None
    runs = _TriedRuns(cell, tool, pose_matrices(position, frames), tries, q_prev)
    scores, upto = {}, 0
    for i in range(len(tries)):
        if many is not None and i == upto:
            # score.many: the next tries' scores, 1, 2, 4, ... tries at a time (a try that is
            # enough ends the attempt), of the runs that can count, in one call
            upto = min(len(tries), 2 * i + 1)
            todo = {}
            for j in range(i, upto):
                q_j, _, _, reached_j = runs[j]
                if best is None or reached_j >= best[0][0]:
                    todo.setdefault(q_j.tobytes(), q_j)
            todo = {key: x for key, x in todo.items() if key not in scores}
            if todo:
                scores.update(zip(todo, many(list(todo.values()))))
        q_run, ok, travel, reached = runs[i]
        if best is not None and reached < best[0][0]:
            continue        # neither better (it reaches fewer poses) nor done, whatever it scores
        if score is None:
            sc = 0.0
        else:
            sc = scores.get(q_run.tobytes()) if many is not None else None
            sc = score(q_run) if sc is None else sc
        key = (reached, sc, -travel)
        if best is None or key > best[0]:
            best = (key, q_run, ok, frames)
        if ok.all() and sc >= enough:
            return best, True     # reaches everything with enough clearance: keep it
    return best, False


def seed_cut(cell, tool, position: np.ndarray, frames: np.ndarray, own_frames: np.ndarray, q_prev: np.ndarray,
             score, hint, tilt_deg):
    """The IK run of one cut's inter + cut + inter poses (position (n, 3), frames (n, 3, 3), maybe
    half-turned from the cut's ``own_frames``) after the configuration ``q_prev``: the best of
    :func:`seed_tries` (:func:`_attempt`); where none is clear enough, the ``hint`` (tilt rotation,
    table angle, branch, measured on ``own_frames``; or None), then the frames tilted by each of
    :func:`.layout.tilt_rotations` (``tilt_deg``) on the nearest tries. Returns best as
    :func:`_attempt` does; its frames are the cut's reference for pose matching."""
    tries = seed_tries(cell, q_prev)
    best, done = _attempt(cell, tool, position, frames, tries, q_prev, score, None)
    if not done and hint is not None:
        Rh, angle, branch = hint
        best, done = _attempt(cell, tool, position, own_frames @ Rh, [(int(branch), angle)], q_prev, score, best)
    # collision-aware: when no branch and turntable angle keeps the robot clear, tilt the tool
    # (roll about its facing axis, then pitch about its aligning axis) and try the nearest ones again
    for Rk in (tilt_rotations(tilt_deg)[1:] if not done else []):
        best, done = _attempt(cell, tool, position, frames @ Rk, tries[:TILT_TRIES], q_prev, score, best)
        if done:
            break
    return best


def _fill_unreached(cell, q_run: np.ndarray, ok: np.ndarray, q_prev: np.ndarray) -> None:
    """q_run (n, nq) with the poses the IK did not reach (``ok`` False) filled in place from their
    reachable neighbours (interpolated per joint), or all at ``q_prev`` when none is reachable."""
    bad, good = np.flatnonzero(~ok), np.flatnonzero(ok)
    if len(good):
        for j in range(cell.nq):
            q_run[bad, j] = np.interp(bad, good, q_run[good, j])
    else:
        q_run[:] = q_prev


def seed(cell, tool, layout: Layout, params: dict, q_start: np.ndarray | None = None, score=None,
         clearance=None, hints: list | None = None):
    """Initial joint trajectory for a layout: IK per cut, planned hops for free motion.

    Each cut's inter + cut + inter poses go through ``cell.ik`` from several posture seeds
    (:func:`posture_seeds`); the run that reaches most poses and, among those, scores best with
    ``score(q_run) -> float`` (higher is better, e.g. the least clearance, capped where it is
    enough: ``score.enough``), then starts nearest the previous run, is kept. ``score.many(runs)
    -> list of floats``, where the score has it, scores several runs in one call, each as
    ``score`` would to the bit: the tries are then scored 1, 2, 4, ... at a time, the same run
    kept. When no run is clear enough, the cut's frames are tilted by each of ``seed_tilt_deg``
    (roll about the facing axis, then pitch about the aligning axis) and tried again; a tilt that
    scores better becomes the cut's reference for pose matching. ``hints`` (one per cut, or
    None): a configuration known to carry the cut clear (tilt rotation (3, 3), turntable angle,
    IK branch index of :func:`..robot.ik.ik_branches`; from :func:`.reach.configuration_pieces`,
    for the pieces of a split cut), tried before the tilts when the first tries fall short.

    The placeholders of :func:`.layout.build_layout` (one free point between runs) are replaced
    by free runs planned by :func:`.free_motion.plan` with ``clearance(q (N, nq)) -> least
    clearance minus margin`` (None: straight joint-space lines), with points as
    :func:`.free_motion.points` spaces them. Returns (q (T', nq), the new Layout, unreachable:
    list of (path index, point within the run)).
    """
    rest = cell.rest_q if q_start is None else q_start
    runs, unreachable = [], []
    q_prev = rest
    # a symmetric loop cuts the same moving backwards: turning a cut's frames by pi about the incline
    # axis where they face against the previous one spares the wrist a half turn between zigzag cuts
    half_turn = tool.half_turn_symmetric()
    R_ref = layout.ref_rotation.copy()
    for c, (k, a, b) in enumerate(layout.cuts):
        if half_turn:
            u_prev = cell.tool_poses(q_prev[None], tool)[0][:3, 0]
            if float(R_ref[a][:, 0] @ u_prev) < 0.0:
                R_ref[a:b] = R_ref[a:b] * np.array([-1.0, -1.0, 1.0])     # columns x, y negated
        # a hint is measured on the cut's own frames (not half-turned): the branch it names is theirs
        best = seed_cut(cell, tool, layout.ref_position[a:b], R_ref[a:b], layout.ref_rotation[a:b], q_prev, score,
                        hints[c] if hints is not None else None, params["seed_tilt_deg"])
        log.debug(f"seed: cut {c} (path {k}): reaches {best[0][0]} of {b - a} poses, score {best[0][1]:.4f}, "
                  f"travel {-best[0][2]:.2f} rad")
        R_ref[a:b] = best[3]            # tilted or half-turned frames become the cut's reference
        _, q_run, ok, _ = best
        if not ok.all():
            unreachable += [(int(k), int(i)) for i in np.flatnonzero(~ok)]
            _fill_unreached(cell, q_run, ok, q_prev)
        runs.append(q_run)
        q_prev = q_run[-1]
    if unreachable:
        log.warn(f"IK found no solution for {len(unreachable)} inter/cut poses (first: path {unreachable[0][0]}, "
                 f"point {unreachable[0][1]}); the optimiser starts them from their neighbours")
    runs = least_travel_turns(cell, runs, rest, params["joint_limit_margin_rad"])
    kept = [(k, q_run, layout.segment[a:b], layout.cut_id[a:b], layout.ref_position[a:b], R_ref[a:b])
            for (k, a, b), q_run in zip(layout.cuts, runs)]
    q, out = assemble(cell, tool, kept, rest, params, clearance)
    return q, out, unreachable


def _planned_free(cell, tool, q_from: np.ndarray, q_to: np.ndarray, rest: np.ndarray, params: dict, clearance):
    """The points (m, nq) of a free run planned from q_from to q_to (both excluded) and its stops
    (m,) bool: :func:`.free_motion.plan` with ``clearance``, or a straight joint-space line without
    one (the table turning at its middle where the ends' angles differ)."""
    if clearance is not None:
        way, _, stop = free_motion.plan(cell, tool, q_from, q_to, rest, clearance, params)
    else:
        way, stop = [q_from, q_to], None
        if cell.has_turntable and abs(float(q_to[-1] - q_from[-1])) > free_motion.SAME_ANGLE_RAD:
            way, stop = free_motion.held([q_from, 0.5 * (q_from + q_to), q_to], 1), 1
    run, at = free_motion.points(cell, tool, way, params, stop)
    st = np.zeros(len(run), bool)
    if at is not None:
        st[at] = True
    return run, st


def assemble(cell, tool, runs: list, rest: np.ndarray, params: dict, clearance=None, keep_free=None):
    """q (T, nq) and the Layout of rest -> free -> run 0 -> free -> ... -> run n-1 -> free -> rest.

    runs : per cut (path index, q (n, nq), segment (n,), cut_id (n,), ref_position (n, 3),
        ref_rotation (n, 3, 3)) of its inter + cut + inter points
    keep_free : None, or one entry per gap (len(runs) + 1: before the first run, between runs,
        after the last): (the free configurations strictly between the gap's ends (m, nq), (m,)
        bool its stops) to keep, or None to plan the gap anew (:func:`.free_motion.plan` with
        ``clearance(q (N, nq))``, a straight joint-space line when ``clearance`` is None; points
        by :func:`.free_motion.points`)

    The Layout's ``stop`` marks, per free run whose ends have different turntable angles, the
    point where the table turns (the planner's, or the middle of a straight line).
    """
    rows, qs = LayoutRows(), []

    def add_free(gap, q_from, q_to):
        if keep_free is not None and keep_free[gap] is not None:
            run, st = keep_free[gap]
            run = np.asarray(run, dtype=float).reshape(-1, cell.nq)
            st = np.asarray(st, bool).reshape(len(run))
        else:
            run, st = _planned_free(cell, tool, q_from, q_to, rest, params, clearance)
        for x, s in zip(run, st):
            qs.append(x)
            rows.free(s)

    qs.append(np.array(rest, dtype=float))
    rows.free()
    q_prev = rest
    for gap, (k, q_run, s_run, c_run, P_run, R_run) in enumerate(runs):
        add_free(gap, q_prev, q_run[0])
        qs += list(q_run)
        rows.run(k, s_run, c_run, P_run, R_run)
        q_prev = q_run[-1]
    add_free(len(runs), q_prev, rest)
    qs.append(np.array(rest, dtype=float))
    rows.free()
    return np.array(qs), rows.layout()
