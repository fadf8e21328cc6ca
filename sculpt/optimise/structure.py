"""The layout of a patch's trajectory (Fig. 12) and its initial joint values.

Per patch: rest -> free -> inter (approach) -> cut 0 -> inter (retract) -> free
-> inter -> cut 1 -> ... -> inter (retract) -> free -> rest. Every point has a
segment kind (0 free, 1 inter, 2 cut, as in trajectory.npz), the cut it belongs
to (-1 on free motion; = path index in poses.npz for inter and cut points),
and, on cut and inter points, a reference tool pose (the input toolpath for cut
points, a straight lead-in / lead-out for inter points).

The seed: inter + cut + inter poses of each cut go through the cell's IK as one
sequence (one consistent branch and turntable angle per cut); free motion is
the shortest clear one of a straight joint-space line, a hop over the clay or
a detour through the rest pose (:mod:`.free_motion`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..core import log
from ..core.trajectory import CUT, FREE, INTER
from ..robot.model import TURN_TIE_DEG
from ..robot.tool import pose_matrices
from . import free_motion



@dataclass
class Layout:
    """Which trajectory point is what. All arrays have length T."""

    segment: np.ndarray            #: (T,) int8 0 free, 1 inter, 2 cut
    cut_id: np.ndarray             #: (T,) int64 path index of poses.npz, -1 on free motion
    ref_position: np.ndarray       #: (T, 3) reference TCP position (NaN on free points)
    ref_rotation: np.ndarray       #: (T, 3, 3) reference TCP rotation (NaN on free points)
    fixed: np.ndarray              #: (T,) bool: the rest poses at both ends
    cuts: list = field(default_factory=list)  #: per cut: (path index, first point, end point) of inter+cut+inter
    stop: np.ndarray | None = None  #: (T,) bool: free points where the arm rests while the table turns

    def __post_init__(self):
        if self.stop is None:
            self.stop = np.zeros(len(self.segment), bool)

    @property
    def T(self) -> int:
        return len(self.segment)

    def steps_within(self, kinds=(INTER, CUT)) -> np.ndarray:
        """Points i >= 1 such that i - 1 and i lie on the same cut's inter/cut run."""
        i = np.arange(1, self.T)
        same = (self.cut_id[i] == self.cut_id[i - 1]) & (self.cut_id[i] >= 0)
        ok = np.isin(self.segment[i], kinds) & np.isin(self.segment[i - 1], kinds)
        return i[same & ok]


def resample_path(position: np.ndarray, rotation: np.ndarray, spacing_m: float):
    """A path's poses resampled to at most ``spacing_m`` apart by arc length (slerp for rotations).

    Paths already that coarse are returned unchanged; ``spacing_m`` <= 0 disables resampling.
    """
    from scipy.spatial.transform import Rotation, Slerp

    n = len(position)
    if spacing_m <= 0 or n < 2:
        return position, rotation
    seg = np.linalg.norm(np.diff(position, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    if s[-1] <= 0:
        return position[:1], rotation[:1]
    m = max(2, int(np.ceil(s[-1] / spacing_m)) + 1)
    if m >= n and seg.max() <= spacing_m * 1.0001:
        return position, rotation
    keep = np.concatenate([[True], seg > 1e-12])
    s, position, rotation = s[keep], position[keep], rotation[keep]
    t = np.linspace(0.0, s[-1], m)
    P = np.stack([np.interp(t, s, position[:, k]) for k in range(3)], axis=1)
    R = Slerp(s, Rotation.from_matrix(rotation))(t).as_matrix()
    return P, R


def lead_poses(position: np.ndarray, rotation: np.ndarray, n: int, lift_m: float, lead_m: float,
               into: bool) -> tuple[np.ndarray, np.ndarray]:
    """n inter poses on a straight line to (``into``) or from a cut end, excluding the end itself.

    The far end of the line is ``lift_m`` along the tool's incline axis (up out of the clay) and
    ``lead_m`` along its facing axis (before the start / past the end of the cut). Rotation is the
    cut end's, held.
    """
    u, z = rotation[:, 0], rotation[:, 2]
    far = position + lift_m * z + (-lead_m if into else lead_m) * u
    s = np.arange(1, n + 1) / (n + 1)                 # 0 < s < 1, from the cut end outward
    if into:
        s = s[::-1]
    P = position + s[:, None] * (far - position)
    return P, np.repeat(rotation[None], n, axis=0)


def build_layout(paths: list, params: dict) -> Layout:
    """Layout of one patch from its cuts.

    paths : list of (path index, position (n, 3), rotation (n, 3, 3)) in cutting order, already
        resampled. ``params`` (the cell's optimise section) gives inter_points, inter_lift_m,
        inter_lead_m. Free runs get their points later (:func:`seed`), here one placeholder each.
    """
    n_inter = int(params["inter_points"])
    seg, cid, P, R = [FREE], [-1], [np.full(3, np.nan)], [np.full((3, 3), np.nan)]
    cuts = []
    for k, pos, rot in paths:
        seg.append(FREE), cid.append(-1), P.append(np.full(3, np.nan)), R.append(np.full((3, 3), np.nan))
        start = len(seg)
        a_p, a_r = lead_poses(pos[0], rot[0], n_inter, params["inter_lift_m"], params["inter_lead_m"], into=True)
        b_p, b_r = lead_poses(pos[-1], rot[-1], n_inter, params["inter_lift_m"], params["inter_lead_m"], into=False)
        for kind, pp, rr in ((INTER, a_p, a_r), (CUT, pos, rot), (INTER, b_p, b_r)):
            seg += [kind] * len(pp)
            cid += [k] * len(pp)
            P += list(pp)
            R += list(rr)
        cuts.append((k, start, len(seg)))
    seg.append(FREE), cid.append(-1), P.append(np.full(3, np.nan)), R.append(np.full((3, 3), np.nan))
    seg.append(FREE), cid.append(-1), P.append(np.full(3, np.nan)), R.append(np.full((3, 3), np.nan))
    T = len(seg)
    fixed = np.zeros(T, bool)
    fixed[[0, T - 1]] = True
    return Layout(np.array(seg, np.int8), np.array(cid, np.int64), np.array(P), np.array(R), fixed, cuts)


def continuous(cell, q_run: np.ndarray, q_near: np.ndarray) -> np.ndarray:
    """A run of joint vectors without 2 pi jumps: each revolute joint unwrapped along the run, then
    shifted by the multiple of 2 pi that keeps it inside its limits and nearest ``q_near`` (the elbow
    kept within +-pi).

    (Limits of +-2 pi let an IK wrap a joint mid-cut, which would be a full turn of the robot.)
    """
    q = np.unwrap(q_run, axis=0)
    if not len(q):
        return q
    # every joint's seven shifts at once (n, nq, 7), then each joint's first least key
    shifts = np.arange(-3, 4)
    V = q[:, :, None] + (2.0 * np.pi) * shifts
    inside = np.all((V >= (cell.lower - 1e-9)[:, None]) & (V <= (cell.upper + 1e-9)[:, None]), axis=0)
    # the elbow beyond +-pi folds the arm onto itself; every other joint: least travel
    folded = np.zeros(inside.shape, bool)
    if q.shape[1] > 2 and 2 < cell.arm_nq:
        folded[2] = np.abs(V[:, 2]).max(axis=0) > np.pi
    near = np.abs(V[0] - np.asarray(q_near, dtype=float)[:q.shape[1], None])
    for j in range(q.shape[1]):
        best = None
        for m in range(len(shifts)):
            key = (not inside[j, m], bool(folded[j, m]), near[j, m])
            if best is None or key < best[0]:
                best = (key, m)
        q[:, j] = V[:, j, best[1]]
    return q


#: rad: what a table turn longer than the short way (by more than TURN_TIE_DEG) adds to the
#: travel of :func:`least_travel_turns`: taken only where the limits leave no short turn
LONG_TURN_COST = 1e4
#: rad: what :func:`short_turns` adds for each run it moves a whole turn: more than moving one
#: can save in travel (4 pi), less than a long turn
MOVE_COST = 100.0
#: rad: what a table angle inside its limits but not ``margin`` inside them adds: the table may
#: sit on its limit where the only other way is a long turn (the bunny's left side, whose cuts
#: wind from 0 to -315 deg, needs -360 deg on the way)
MARGIN_COST = 1e3


def least_travel_turns(cell, runs: list, rest: np.ndarray, margin: float = 0.0, joints=None,
                       move_cost: float = 0.0) -> list:
    """The runs (list of (n_c, nq) joint runs, in job order between two rest poses ``rest``) with
    each revolute joint of each run (the turntable too) shifted by the multiple of 2 pi that makes
    the job's travel in that joint least, rest to rest: a shortest path over the runs, one joint
    at a time (the shifts of one joint do not change another's travel). A shift keeps an arm
    joint's run ``margin`` (rad) inside the joint's limits where one does, else inside the limits;
    the table's run inside its limits, MARGIN_COST more where not ``margin`` inside them.
    ``joints``: the joints to shift (None: every one but the elbow); ``move_cost`` (rad): added for
    each run shifted from where it is.

    The table turns the short way round between two runs, as the export commands it
    (:func:`sculpt.export.urscript.turntable_steps`): a turn more than TURN_TIE_DEG longer than the
    shortest one the limits allow costs LONG_TURN_COST more. (On the bunny's left side, once the
    rebuild had left out the cuts at 180 deg, the trajectory turned 0 -> 225 deg; the export
    turned -135 deg and swept the tool 11 mm into the target.) From and to the rest pose the
    export follows the trajectory's turn, however long: a job that winds the table round the
    workpiece unwinds it there.

    :func:`continuous` picks each run's turn nearest the run before it, which drifts: on the head
    a wrist went run by run towards its limit of -2 pi until the next run could only be reached
    by turning it 4.6 rad back, through the forearm. The seed's table angles, each nearest the
    cut before, drifted the same way: on the head's chin 17 of 45 cuts sat on the table's limit
    of -360 deg, where the limits' margin could not be restored (the table is held on free
    motion). The elbow keeps its turn within +-pi."""
    if not runs:
        return runs
    out = [np.array(r, dtype=float) for r in runs]
    shifts = np.arange(-3, 4)
    tie = np.radians(TURN_TIE_DEG)
    for j in (range(cell.nq) if joints is None else joints):
        if j == 2:
            continue
        table = cell.has_turntable and j == cell.nq - 1

        def inside(x, by):
            return (x >= cell.lower[j] + by - 1e-9) & (x <= cell.upper[j] - by + 1e-9)

        # per run: its shifts inside the limits (for an arm joint those ``margin`` inside them
        # where there are any; for the table each one outside the margin costs MARGIN_COST), what
        # that adds, and the run's first value at any shift inside the limits
        options, penalty, reach = [], [], []
        for r in out:
            fits = [m for m in shifts if np.all(inside(r[:, j] + 2 * np.pi * m, 0.0))] or [0]
            kept = [m for m in fits if np.all(inside(r[:, j] + 2 * np.pi * m, margin))]
            within = fits if table else (kept or fits)
            options.append(within)
            penalty.append(MARGIN_COST * np.array([m not in kept for m in within]) if table and kept != fits
                           else 0.0)
            reach.append(r[0, j] + 2 * np.pi * np.array(fits))

        def turn(start, end, to):
            """(new, old) travel from the ends ``end`` to the starts ``start``; ``to``: every value the
            new start may take inside the limits (the short turn is the least to one of them)."""
            d = np.abs(start[:, None] - end[None, :])
            if table:
                short = np.abs(to[:, None] - end[None, :]).min(axis=0)
                d = d + LONG_TURN_COST * (d > short[None, :] + tie)
            return d

        def moved(c):
            return (move_cost * (np.array(options[c]) != 0) if move_cost else 0.0) + penalty[c]

        # cost[c][k]: least travel from the rest pose to the end of run c taken with options[c][k]
        first = np.array([out[0][0, j] + 2 * np.pi * m for m in options[0]])
        cost = [np.abs(first - rest[j]) + moved(0)]
        back = []
        for c in range(1, len(out)):
            end = np.array([out[c - 1][-1, j] + 2 * np.pi * m for m in options[c - 1]])
            start = np.array([out[c][0, j] + 2 * np.pi * m for m in options[c]])
            total = cost[-1][None, :] + turn(start, end, reach[c]) + np.reshape(moved(c), (-1, 1))   # (new, old)
            back.append(np.argmin(total, axis=1))
            cost.append(total.min(axis=1))
        last = np.array([out[-1][-1, j] + 2 * np.pi * m for m in options[-1]])
        k = int(np.argmin(cost[-1] + np.abs(last - rest[j])))
        for c in range(len(out) - 1, -1, -1):
            out[c][:, j] += 2 * np.pi * options[c][k]
            if c > 0:
                k = int(back[c - 1][k])
    return out


def short_turns(cell, runs: list, rest: np.ndarray, margin: float = 0.0) -> np.ndarray:
    """(n,) the whole turns (rad, multiples of 2 pi) to add to the table angle of each of the runs
    (list of (n_c, nq), in job order between two rest poses ``rest``) so that the table turns the
    short way round from run to run (:func:`least_travel_turns`'s rule, the export's), moving as
    few runs as that needs (MOVE_COST each). Zeros without a turntable, and where every turn is
    short already."""
    if not cell.has_turntable or not len(runs):
        return np.zeros(len(runs))
    j = cell.nq - 1
    out = least_travel_turns(cell, runs, rest, margin, joints=[j], move_cost=MOVE_COST)
    turns = np.array([o[0, j] - np.asarray(r, dtype=float)[0, j] for o, r in zip(out, runs)])
    return 2.0 * np.pi * np.rint(turns / (2.0 * np.pi))        # whole turns, exactly


def posture_seeds(cell, q_from: np.ndarray) -> list[np.ndarray]:
    """Joint vectors that steer the IK's least-travel branch choice to each of the arm's
    shoulder / elbow / wrist branches: q_from first, then the eight sign combinations."""
    out = [np.asarray(q_from, float).copy()]
    for pan in (0.0, np.pi):
        for elbow in (0.5 * np.pi, -0.5 * np.pi):
            for wrist in (-0.5 * np.pi, 0.5 * np.pi):
                q = np.asarray(q_from, float).copy()
                q[0] = q_from[0] + pan
                q[1] = -0.5 * np.pi if elbow > 0 else -0.5 * np.pi
                q[2] = elbow
                q[4] = wrist
                out.append(np.clip(q, cell.lower, cell.upper))
    return out


def _axis_rotation(axis: int, angle: float) -> np.ndarray:
    """(3, 3) rotation by ``angle`` (rad) about the coordinate axis ``axis`` (0 x, 1 y, 2 z)."""
    c, s = np.cos(angle), np.sin(angle)
    i, j = [k for k in range(3) if k != axis]
    R = np.eye(3)
    R[i, i], R[i, j], R[j, i], R[j, j] = c, -s, s, c
    return R


def tilt_rotations(tilt_deg) -> list[np.ndarray]:
    """Identity, then rolls about the facing axis and pitches about the aligning axis by each of
    ``tilt_deg`` (the cell's ``seed_tilt_deg``): (3, 3) rotations applied to tool frames on the
    right, in the order the seed tries them."""
    return [np.eye(3)] + [_axis_rotation(ax, np.radians(d)) for ax in (0, 1) for d in tilt_deg]


def branch_run(cell, tool, poses: np.ndarray, turntable, branch: int):
    """q (n, nq), ok (n,) of TCP poses (n, 4, 4) on one analytic IK branch
    (:func:`..robot.ik.ik_branches`), the table at ``turntable``: the branch itself where it
    exists at every pose and never steps more than a radian (a wrist passing its singularity
    swaps branches), else the cell's IK from the branch's first solution (least travel on)."""
    from ..robot.ik import ik_branches

    Q, valid = ik_branches(cell, tool, poses, turntable)
    run = np.unwrap(Q[:, branch], axis=0)
    if valid[:, branch].all() and (len(run) < 2 or np.abs(np.diff(run, axis=0)).max() <= 1.0):
        return run, np.ones(len(run), bool)
    have = np.flatnonzero(valid[:, branch])
    kw = {"turntable": turntable} if cell.has_turntable else {}
    return cell.ik(tool, poses, q_seed=Q[have[0], branch] if len(have) else None, **kw)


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

    The placeholders of :func:`build_layout` (one free point between runs) are replaced by free
    runs planned by :func:`.free_motion.plan` with ``clearance(q (N, nq)) -> least clearance
    minus margin`` (None: straight joint-space lines), with points as :func:`.free_motion.points`
    spaces them. Returns (q (T', nq), the new Layout, unreachable: list of
    (path index, point within the run)).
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
        poses = pose_matrices(layout.ref_position[a:b], R_ref[a:b])
        best = None
        # first the previous cut's branch and turntable angle (short free motion), then every
        # posture with the IK's own choice of turntable angle
        if cell.has_turntable:
            # turntable angles on the grid, nearest the previous one first, every 45 degrees
            step = cell.turntable_step
            ks = np.round(np.arange(0, 8) * (np.pi / 4) / step)
            base = float(cell.clamp_turntable(q_prev[-1]))
            angles = [base + sgn * k * step for k in ks for sgn in ((1,) if k == 0 else (1, -1))][:8]
            angles = [a for a in angles if cell.lower[-1] <= a <= cell.upper[-1]]
            tries = [(qs, a) for a in angles for qs in posture_seeds(cell, q_prev)[:5]]
            tries += [(qs, "auto") for qs in posture_seeds(cell, q_prev)]
        else:
            tries = [(qs, None) for qs in posture_seeds(cell, q_prev)]
        enough = getattr(score, "enough", np.inf) if score is not None else -np.inf

        def attempt(frames, tries, best):
            poses = pose_matrices(layout.ref_position[a:b], frames)
            many = getattr(score, "many", None) if score is not None else None
            runs, scores = [], {}

            def run(i):
                """(q_run, ok, travel, poses reached) of try i (the tries before it first)."""
                while len(runs) <= i:
                    qs, table = tries[len(runs)]
                    kw = {"turntable": table} if cell.has_turntable else {}
                    q_run, ok = branch_run(cell, tool, poses, table, qs) if isinstance(qs, int) else \
                        cell.ik(tool, poses, q_seed=qs, **kw)
                    q_run, ok = continuous(cell, np.array(q_run, dtype=float), q_prev), np.asarray(ok, bool)
                    runs.append((q_run, ok, float(np.abs(q_run[0] - q_prev).max()), int(ok.sum())))
                return runs[i]

            upto = 0
            for i in range(len(tries)):
                if many is not None and i == upto:
                    # score.many: the next tries' scores, 1, 2, 4, ... tries at a time (a try that is
                    # enough ends the attempt), of the runs that can count, in one call
                    upto = min(len(tries), 2 * i + 1)
                    todo = {}
                    for j in range(i, upto):
                        q_j, _, _, reached_j = run(j)
                        if best is None or reached_j >= best[0][0]:
                            todo.setdefault(q_j.tobytes(), q_j)
                    todo = {key: x for key, x in todo.items() if key not in scores}
                    if todo:
                        scores.update(zip(todo, many(list(todo.values()))))
                q_run, ok, travel, reached = run(i)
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

        best, done = attempt(R_ref[a:b], tries, None)
        hint = hints[c] if hints is not None else None
        if not done and hint is not None:
            # the hint was measured on the cut's own frames (not half-turned): the branch it names is theirs
            Rh, angle, branch = hint
            best, done = attempt(layout.ref_rotation[a:b] @ Rh, [(int(branch), angle)], best)
        # collision-aware: when no branch and turntable angle keeps the robot clear, tilt the tool
        # (roll about its facing axis, then pitch about its aligning axis) and try the nearest ones again
        tilts = tilt_rotations(params["seed_tilt_deg"])[1:] if not done else []
        for Rk in tilts:
            best, done = attempt(R_ref[a:b] @ Rk, tries[:2], best)
            if done:
                break
        log.debug(f"seed: cut {c} (path {k}): reaches {best[0][0]} of {b - a} poses, score {best[0][1]:.4f}, "
                  f"travel {-best[0][2]:.2f} rad")
        R_ref[a:b] = best[3]            # tilted or half-turned frames become the cut's reference
        _, q_run, ok, _ = best
        if not ok.all():
            bad = np.flatnonzero(~ok)
            unreachable += [(int(k), int(i)) for i in bad]
            good = np.flatnonzero(ok)
            if len(good):  # fill unreachable poses from their reachable neighbours
                for j in range(cell.nq):
                    q_run[bad, j] = np.interp(bad, good, q_run[good, j])
            else:
                q_run[:] = q_prev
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
    seg, cid, P, R, qs, cuts, stops = [], [], [], [], [], [], []

    def add_free(gap, q_from, q_to):
        if keep_free is not None and keep_free[gap] is not None:
            run, st = keep_free[gap]
            run = np.asarray(run, dtype=float).reshape(-1, cell.nq)
            st = np.asarray(st, bool).reshape(len(run))
        else:
            if clearance is not None:
                way, _, stop = free_motion.plan(cell, tool, q_from, q_to, rest, clearance, params)
            else:
                way, stop = [q_from, q_to], None
                if cell.has_turntable and abs(float(q_to[-1] - q_from[-1])) > 1e-9:
                    way, stop = free_motion.held([q_from, 0.5 * (q_from + q_to), q_to], 1), 1
            run, at = free_motion.points(cell, tool, way, params, stop)
            st = np.zeros(len(run), bool)
            if at is not None:
                st[at] = True
        for x in run:
            qs.append(x)
            seg.append(FREE), cid.append(-1), P.append(np.full(3, np.nan)), R.append(np.full((3, 3), np.nan))
        stops.extend(st.tolist())

    def add_rest():
        qs.append(np.array(rest, dtype=float))
        seg.append(FREE), cid.append(-1), P.append(np.full(3, np.nan)), R.append(np.full((3, 3), np.nan))
        stops.append(False)

    add_rest()
    q_prev = rest
    for gap, (k, q_run, s_run, c_run, P_run, R_run) in enumerate(runs):
        add_free(gap, q_prev, q_run[0])
        start = len(seg)
        qs += list(q_run)
        stops.extend([False] * len(q_run))
        seg += list(s_run)
        cid += list(c_run)
        P += list(P_run)
        R += list(R_run)
        cuts.append((k, start, len(seg)))
        q_prev = q_run[-1]
    add_free(len(runs), q_prev, rest)
    add_rest()
    T = len(seg)
    fixed = np.zeros(T, bool)
    fixed[[0, T - 1]] = True
    out = Layout(np.array(seg, np.int8), np.array(cid, np.int64), np.array(P), np.array(R), fixed, cuts,
                 np.array(stops, bool))
    return np.array(qs), out
