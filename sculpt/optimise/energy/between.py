"""The configurations between trajectory points that the energy checks (the motion retime follows).

Between two points the robot follows the joint curve of its piece (``sculpt.core.joint_path``).
A :class:`BetweenPlan` names the configurations on it that the between rows look at: fixed for
one Newton run (:func:`plan_between` from the run's start), so that its energy is smooth in q,
and denser for the final check (``verdict``). :func:`densify` carries what a check found to
the plans after it, as an explicit floor (interval start -> configurations) the caller keeps.
"""

from __future__ import annotations

from dataclasses import dataclass
from types import MappingProxyType

import numpy as np

from ...core.joint_path import interval_stencils
from ..residuals import Residual
from ...core.trajectory import CUT, FREE

#: most configurations checked inside one interval between points by the energy's plans
MAX_BETWEEN = 24
#: most configurations the final check puts in one interval,
#: as dense as the exporter's check of the timed motion (a gouge between two checked
#: configurations up to half their spacing deep goes unseen)
VERDICT_BETWEEN = 256
#: largest turn (rad) of an arm joint between two configurations the energy checks in free motion
BETWEEN_JOINT_STEP_RAD = 0.1
#: the final check is this many times denser than the energy's plans (spacing and joint turn):
#: a step's travel is measured between its ends, and a wire that swings out and back between two
#: cut points travels farther than that and can dip into the clay within a twentieth of the step
VERDICT_DENSITY = 8.0
#: a step's length below this (rad) counts as zero in the stencil weights' derivatives
_TINY = 1e-300


@dataclass(frozen=True)
class BetweenPlan:
    """Configurations between points: interval start, first and last waypoint of its piece, and
    the fraction along the interval (M,) each; ``spheres`` (M,) bool where the robot's spheres
    are checked too; ``counts``: interval start -> configurations the plan puts in it."""

    start: np.ndarray
    first: np.ndarray
    last: np.ndarray
    frac: np.ndarray
    spheres: np.ndarray
    counts: MappingProxyType

    @property
    def stencil_plan(self) -> tuple:
        return self.start, self.first, self.last, self.frac


def intervals(pieces) -> tuple:
    """(start, first, last) (M,) int of every interval [start, start + 1] of the pieces, with the
    end waypoints of its piece."""
    if not pieces:
        return tuple(np.zeros(0, np.int64) for _ in range(3))
    return (np.concatenate([np.arange(pc.first, pc.last) for pc in pieces]),
            np.concatenate([np.full(pc.last - pc.first, pc.first) for pc in pieces]),
            np.concatenate([np.full(pc.last - pc.first, pc.last) for pc in pieces]))


def stencil_residual(r: np.ndarray, m: np.ndarray, G, stencil, nq: int) -> Residual:
    """Rows r (R,) at configurations between points m (R,) (rows of the stencil plan ``stencil``
    = (idx (M, 4), coef (M, 4), dcoef (M, 4, 3), values (M, 4, nq)) of :func:`stencils`), with
    G (R, nq) their gradients by the configuration's joints (None: no derivatives), as a residual
    of the four stencil points, through the weights too (they depend on the step lengths)."""
    idx, coef, dcoef, values = stencil
    if G is None or not len(m):
        return Residual(r[:, None], idx[m], np.zeros((len(m), 4, 1, nq)))
    J = coef[m][:, :, None, None] * G[:, None, None, :]
    # through the weights: d q_between / d h_j = sum_k dcoef_kj q_k, h_j = |q_j+1 - q_j|
    qs = values[m]                                                        # (R, 4, nq)
    sj = np.einsum("rn,rkj,rkn->rj", G, dcoef[m], qs)                      # (R, 3)
    du = qs[:, 1:] - qs[:, :-1]
    u = du / np.maximum(np.linalg.norm(du, axis=2, keepdims=True), _TINY)
    J[:, :3, 0] -= sj[:, :, None] * u
    J[:, 1:, 0] += sj[:, :, None] * u
    return Residual(r[:, None], idx[m], J)


def held(model, q: np.ndarray) -> np.ndarray:
    """q with the table at each stop on the angle of the point before it (q itself when the
    layout has no stop): the arm comes to rest on the stop first, and the table turns after."""
    if not len(model.stops):
        return q
    qh = q.copy()
    qh[model.stops, -1] = q[model.stops - 1, -1]
    return qh


def stencils(model, q: np.ndarray, derivatives: bool, plan: tuple):
    """Configurations between the trajectory points q (T, nq), on the joint curve of each piece,
    at ``plan`` = (start, first, last, fraction) (M,) each: interval start (M,), stencil points
    (M, 4), weights (M, 4), with ``derivatives`` their derivatives by the three steps (M, 4, 3)
    (else None), and the stencil points' configurations (M, 4, nq).

    A piece that ends at a stop sees the table there at its angle before the stop (:func:`held`)."""
    start, first, last, frac = plan
    out = list(interval_stencils(q, start, first, last, frac, derivatives=derivatives))
    if not derivatives:
        out.append(None)
    values = q[out[1]]
    qh = held(model, q)
    if qh is not q:
        h = model.layout.stop[last]
        if h.any():
            oh = interval_stencils(qh, start[h], first[h], last[h], frac[h], derivatives=derivatives)
            for k in range(1, len(oh)):
                out[k][h] = oh[k]
            values[h] = qh[out[1][h]]
    return (*out, values)


def _travel(model, q, qh, start):
    """The largest travel (m) of a tool sample over each interval (M,), relative to the workpiece,
    and the tool samples' positions (T, S, 3)."""
    X = model.cell.tool_positions(q, model.tool, model.P_coll)
    X_end = X[start + 1]
    into = np.flatnonzero(np.isin(start + 1, model.stops))
    if len(into):
        X_end[into] = model.cell.tool_positions(qh[start[into] + 1], model.tool, model.P_coll)
    return np.linalg.norm(X_end - X[start], axis=2).max(axis=1), X


def _near_counts(model, q, qh, start, spacing, cap):
    """Configurations per interval (M,) to keep the wire's travel between two checked ones under
    ``spacing`` (at most ``cap``), and (M,) bool: the intervals that can reach the clay (an
    interval whose ends are clear of the workpiece by more than twice the wire's travel, its
    joint curve may bulge past the chord, plus what the rows look at cannot touch it)."""
    travel, X = _travel(model, q, qh, start)
    looks = model.between_reach
    # exact only as far as an adjacent interval's test needs (beyond: a lower bound, also far)
    adj = np.zeros(len(X))
    np.maximum.at(adj, start, travel)
    np.maximum.at(adj, start + 1, travel)
    reach = np.repeat(looks + model.wire_radius + 2.0 * adj, X.shape[1])
    d = model.clay.query(X.reshape(-1, 3), reach)[1].reshape(len(X), -1).min(axis=1) - model.wire_radius
    near = np.minimum(d[start], d[start + 1]) - 2.0 * travel < looks
    more = np.clip(np.ceil(travel / spacing).astype(np.int64) - 1, int(model.p["swept_samples"]), cap)
    return more, near


def plan_between(model, q: np.ndarray, floor=None, verdict: bool = False) -> BetweenPlan:
    """The configurations between points that the between rows check, for the steps of q (T, nq):
    ``swept_samples`` inside every interval, or as many more as keep the wire's travel between two
    checked configurations under ``between_spacing_m`` (a step touching free motion may carry the
    wire 5 cm, or turn the table 30 degrees: one midpoint can miss the clay it sweeps through), at
    most MAX_BETWEEN, and at least the ``floor`` (interval start -> count, :func:`densify`).

    Only intervals that can reach the clay get more (:func:`_near_counts`); in free motion (where
    the robot's spheres are checked between points too) as many more as keep every arm joint's
    turn between two checked configurations under BETWEEN_JOINT_STEP_RAD. ``verdict``: the plan of
    the final check, VERDICT_DENSITY times denser and up to VERDICT_BETWEEN."""
    n_sw = int(model.p["swept_samples"])
    start, first, last = intervals(model.pieces)
    n = np.full(len(start), n_sw)
    density = VERDICT_DENSITY if verdict else 1.0
    spacing = float(model.p["between_spacing_m"]) / density
    seg = model.layout.segment
    qh = held(model, q)          # a step onto a stop ends there on the old table angle
    arm = np.abs(qh[start + 1, :6] - q[start, :6]).max(axis=1) if len(start) else np.zeros(0)
    # a cut's step that swings the arm as a free one does (a wrist flip between two cut points)
    # moves links through each other between them: it gets the free motion's checks
    big = arm > BETWEEN_JOINT_STEP_RAD
    spheres = (seg[start] != CUT) | (seg[start + 1] != CUT) | big
    counts = {}
    if len(start) and spacing > 0:
        cap = VERDICT_BETWEEN if verdict else MAX_BETWEEN
        more, near = _near_counts(model, q, qh, start, spacing, cap)
        n = np.where(near, more, n_sw)
        # where the arm moves freely its links swing past each other and the table
        free = (seg[start] == FREE) | (seg[start + 1] == FREE) | big
        swing = np.ceil(arm / (BETWEEN_JOINT_STEP_RAD / density)).astype(np.int64) - 1
        n = np.where(free, np.maximum(n, np.minimum(swing, cap)), n)
        if verdict:
            counts = dict(zip(start.tolist(), n.tolist()))
        elif floor:
            low = np.array([floor[s_] if s_ in floor else 0 for s_ in start.tolist()], np.int64)
            n = np.maximum(n, np.minimum(low, VERDICT_BETWEEN))
    reps = np.repeat(np.arange(len(start)), n)
    k = np.arange(len(reps)) - np.repeat(np.cumsum(n) - n, n)          # 0 .. n - 1 in each interval
    return BetweenPlan(start[reps], first[reps], last[reps], (k + 1.0) / (n[reps] + 1.0), spheres[reps],
                       MappingProxyType(counts))


def densify(floor: dict, verdict: BetweenPlan, starts) -> tuple[dict, int]:
    """The floor (interval start -> configurations) with the intervals starting at ``starts`` as
    dense as the final check's plan ``verdict`` made them (where it found what the energy's sparser
    configurations did not see), and how many of them it raises."""
    out = dict(floor)
    raised = 0
    for s_ in np.asarray(starts, np.int64).tolist():
        was = out[s_] if s_ in out else 0
        now = max(was, verdict.counts[s_] if s_ in verdict.counts else 0)
        raised += now > was
        out[s_] = now
    return out, raised
