"""Whole turns of the revolute joints in runs of joint vectors (a cut's inter + cut + inter run).

A revolute joint reaches the same pose at q and q + 2 pi m wherever its limits allow both, so an
IK run fixes each joint only up to whole turns. Which turn each run takes decides how far the
arm and the table travel between runs, and whether the table turns the short way round as the
exported program turns it:

- :func:`continuous`: one run unwrapped, each joint on the turn nearest a given configuration;
- :func:`least_travel_turns`: the turns of every run of a job that make its travel least, rest
  to rest;
- :func:`short_turns`: the table's whole turns that make it turn the short way from run to run.
"""

from __future__ import annotations

import numpy as np

from ..robot.model import TURN_TIE_DEG

#: the multiples of 2 pi a joint's run is tried at: three either way reach every turn inside
#: limits of up to +-3 turns (the UR's are +-2 pi, a turntable's at most a few turns)
WHOLE_TURNS = np.arange(-3, 4)
#: rad: a joint value this close outside its limit counts as on it (rounding of 2 pi m shifts)
LIMIT_TOL_RAD = 1e-9
#: the arm's elbow joint: beyond +-pi the arm folds onto itself, so it is never shifted by a turn
ELBOW = 2
#: rad: the most a joint turns between neighbouring configurations of one IK branch; a larger
#: step means the IK swapped branches (a wrist passing its singularity swings round)
MAX_BRANCH_STEP_RAD = 1.0
#: rad: what a table turn longer than the short way (by more than TURN_TIE_DEG) adds to the
#: travel of :func:`least_travel_turns`: taken only where the limits leave no short turn
LONG_TURN_COST = 1e4
#: rad: what :func:`short_turns` adds for each run it moves a whole turn: more than moving one
#: can save in travel (4 pi), less than a long turn
MOVE_COST = 100.0
#: rad: what a table angle inside its limits but not ``margin`` inside them adds: the table may
#: sit on its limit where the only other way is a long turn (cuts that wind the table from 0 to
#: -315 deg may need -360 deg on the way)
MARGIN_COST = 1e3


def continuous(cell, q_run: np.ndarray, q_near: np.ndarray) -> np.ndarray:
    """A run of joint vectors without 2 pi jumps: each revolute joint unwrapped along the run, then
    shifted by the multiple of 2 pi that keeps it inside its limits and nearest ``q_near`` (the elbow
    kept within +-pi).

    (Limits of +-2 pi let an IK wrap a joint mid-cut, which would be a full turn of the robot.)
    """
    q = np.unwrap(q_run, axis=0)
    if not len(q):
        return q
    # every joint's shifts at once (n, nq, shifts), then each joint's first least key
    V = q[:, :, None] + (2.0 * np.pi) * WHOLE_TURNS
    inside = np.all((V >= (cell.lower - LIMIT_TOL_RAD)[:, None]) & (V <= (cell.upper + LIMIT_TOL_RAD)[:, None]),
                    axis=0)
    # the elbow beyond +-pi folds the arm onto itself; every other joint: least travel
    folded = np.zeros(inside.shape, bool)
    if q.shape[1] > ELBOW and ELBOW < cell.arm_nq:
        folded[ELBOW] = np.abs(V[:, ELBOW]).max(axis=0) > np.pi
    near = np.abs(V[0] - np.asarray(q_near, dtype=float)[:q.shape[1], None])
    for j in range(q.shape[1]):
        best = None
        for m in range(len(WHOLE_TURNS)):
            key = (not inside[j, m], bool(folded[j, m]), near[j, m])
            if best is None or key < best[0]:
                best = (key, m)
        q[:, j] = V[:, j, best[1]]
    return q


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
    shortest one the limits allow costs LONG_TURN_COST more, since the export would turn the other
    way and sweep the tool through the workpiece. From and to the rest pose the export follows the
    trajectory's turn, however long: a job that winds the table round the workpiece unwinds it there.

    The whole job at once, not each run nearest the run before (:func:`continuous`): that choice
    drifts, a wrist run by run towards its limit until the next run is reachable only by turning
    it back through the forearm, the table onto its limit where the margin cannot be restored
    (the table is held on free motion). The elbow keeps its turn within +-pi."""
    if not runs:
        return runs
    out = [np.array(r, dtype=float) for r in runs]
    for j in (range(cell.nq) if joints is None else joints):
        if j == ELBOW:
            continue
        table = cell.has_turntable and j == cell.nq - 1
        options, penalty, reach = _turn_options(cell, out, j, margin, table)
        moved = [(move_cost * (np.array(opt) != 0) if move_cost else 0.0) + pen for opt, pen in zip(options, penalty)]
        for c, m in enumerate(_least_travel_choice(out, j, rest, options, moved, reach, table)):
            out[c][:, j] += 2 * np.pi * m
    return out


def _turn_options(cell, runs: list, j: int, margin: float, table: bool):
    """Per run, for joint ``j``: its whole turns inside the limits (for an arm joint those
    ``margin`` inside them where there are any; for the table each one outside the margin costs
    MARGIN_COST), what each adds, and the run's first value at every turn inside the limits."""
    def inside(x, by):
        return (x >= cell.lower[j] + by - LIMIT_TOL_RAD) & (x <= cell.upper[j] - by + LIMIT_TOL_RAD)

    options, penalty, reach = [], [], []
    for r in runs:
        fits = [m for m in WHOLE_TURNS if np.all(inside(r[:, j] + 2 * np.pi * m, 0.0))] or [0]
        kept = [m for m in fits if np.all(inside(r[:, j] + 2 * np.pi * m, margin))]
        within = fits if table else (kept or fits)
        options.append(within)
        penalty.append(MARGIN_COST * np.array([m not in kept for m in within]) if table and kept != fits
                       else 0.0)
        reach.append(r[0, j] + 2 * np.pi * np.array(fits))
    return options, penalty, reach


def _least_travel_choice(runs: list, j: int, rest: np.ndarray, options: list, moved: list, reach: list,
                         table: bool) -> list:
    """The turn (a whole multiple of 2 pi, from ``options[c]``) of joint ``j`` for each run c that
    makes the travel rest -> run 0 -> ... -> rest least, plus what each choice adds (``moved``): a
    shortest path over the runs' options."""
    tie = np.radians(TURN_TIE_DEG)

    def turn(start, end, to):
        """(new, old) travel from the ends ``end`` to the starts ``start``; ``to``: every value the
        new start may take inside the limits (the short turn is the least to one of them)."""
        d = np.abs(start[:, None] - end[None, :])
        if table:
            short = np.abs(to[:, None] - end[None, :]).min(axis=0)
            d = d + LONG_TURN_COST * (d > short[None, :] + tie)
        return d

    # cost[c][k]: least travel from the rest pose to the end of run c taken with options[c][k]
    first = np.array([runs[0][0, j] + 2 * np.pi * m for m in options[0]])
    cost = [np.abs(first - rest[j]) + moved[0]]
    back = []
    for c in range(1, len(runs)):
        end = np.array([runs[c - 1][-1, j] + 2 * np.pi * m for m in options[c - 1]])
        start = np.array([runs[c][0, j] + 2 * np.pi * m for m in options[c]])
        total = cost[-1][None, :] + turn(start, end, reach[c]) + np.reshape(moved[c], (-1, 1))   # (new, old)
        back.append(np.argmin(total, axis=1))
        cost.append(total.min(axis=1))
    last = np.array([runs[-1][-1, j] + 2 * np.pi * m for m in options[-1]])
    k = int(np.argmin(cost[-1] + np.abs(last - rest[j])))
    chosen = [0] * len(runs)
    for c in range(len(runs) - 1, -1, -1):
        chosen[c] = options[c][k]
        if c > 0:
            k = int(back[c - 1][k])
    return chosen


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
