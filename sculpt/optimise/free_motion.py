"""Seeds of the free motions between cuts (Fig. 12): short hops over the clay, not detours.

A free run joins the end of one cut's retract to the start of the next cut's approach (or a
rest pose). Newton later moves its points, but it can only untangle what the seed nearly gets
right, and every free point costs as much per iteration as a cut point. So the seed picks,
among a few candidate joint-space polylines, the shortest whose densely checked clearance is
non-negative:

1. the straight joint-space line;
2. *hops*: lift the tool along its incline axis (out of the clay at a retract end, by
   construction of the inter poses) by ``h`` in ``free_lift_m``, move in a joint-space line to
   the lifted start of the next approach, descend. The lifted poses come from the cell's IK
   on the same branch and turntable angle (least travel from the end they lift);
3. through the rest pose (long, but the rest pose is clear by definition), straight or, for
   runs round the model, lifted out of the clay by the largest lift first.

If none is clear, the one with the largest least clearance is kept and the optimiser has to
finish the job. Each segment then gets as many points (its end corner included; the whole
run at least ``free_points_min``) as the largest step of the arm's three positioning joints
(``free_step_rad``) and the tool's travel relative to the workpiece (0.7
``free_tool_step_max_m``, at three wire points, so wrist and turntable turns count by what
they move the tool) need.
"""

from __future__ import annotations

import numpy as np

#: joint-space samples per segment for the clearance check of a candidate
CHECK_SAMPLES = 17


def lifted(cell, tool, q: np.ndarray, lift_m: float):
    """The joint vector (nq,) that lifts the TCP at q by ``lift_m`` along its incline axis (tool z),
    on q's branch and turntable angle; None when the IK cannot reach it."""
    from .structure import continuous

    pose = cell.tool_poses(q[None], tool)[0]
    up = pose.copy()
    up[:3, 3] = pose[:3, 3] + lift_m * pose[:3, 2]
    kw = {"turntable": float(q[-1])} if cell.has_turntable else {}
    res = cell.ik(tool, up[None], q_seed=q, **kw)
    q_up, ok = res
    if not bool(np.asarray(ok).all()):
        return None
    q_up = continuous(cell, np.asarray(q_up, float), q)[0]
    if np.abs(q_up - q).max() > 1.0:          # the IK jumped to another branch: not a lift
        return None
    return q_up


def _dense(waypoints: list) -> np.ndarray:
    """CHECK_SAMPLES configurations per segment along a polyline of joint vectors (ends included)."""
    s = np.linspace(0.0, 1.0, CHECK_SAMPLES)[:, None]
    return np.concatenate([a + s * (b - a) for a, b in zip(waypoints[:-1], waypoints[1:])])


def candidates(cell, tool, q_from: np.ndarray, q_to: np.ndarray, rest: np.ndarray, lifts):
    """Candidate polylines (lists of joint vectors, q_from first, q_to last), shortest first; a
    generator, so that the lifts' IK runs only when the candidates before them were not clear."""
    yield [q_from, q_to]
    at_rest = (np.allclose(q_from, rest), np.allclose(q_to, rest))
    ups = []
    for h in lifts:
        a = q_from if at_rest[0] else lifted(cell, tool, q_from, h)
        b = q_to if at_rest[1] else lifted(cell, tool, q_to, h)
        if a is None or b is None:
            continue
        ups.append((a, b))
        yield [w for w, same in ((q_from, False), (a, at_rest[0]), (b, at_rest[1]), (q_to, False)) if not same]
    if not any(at_rest):
        yield [q_from, rest, q_to]
        # round the model: out along the incline, through the rest pose above it, back in
        for a, b in ups[-1:]:
            yield [q_from, a, rest, b, q_to]


def plan(cell, tool, q_from: np.ndarray, q_to: np.ndarray, rest: np.ndarray, clearance, params: dict):
    """Waypoints (list of (nq,) joint vectors, q_from first and q_to last) of one free run.

    clearance(q (N, nq)) -> least clearance over the configurations minus the margin it must
    keep (>= 0: clear). Returns (waypoints, its clearance).
    """
    # a run cannot be clearer than its ends (an approach start may itself sit inside a margin):
    # a candidate that gets no worse than them counts as clear
    base = min(0.0, float(clearance(np.stack([q_from, q_to]))))
    best = None
    for way in candidates(cell, tool, q_from, q_to, rest, params["free_lift_m"]):
        c = float(clearance(_dense(way)))
        if c >= base - 1e-9:
            return way, c
        if best is None or c > best[1]:
            best = (way, c)
    return best


def points(cell, tool, waypoints: list, params: dict) -> np.ndarray:
    """The joint vectors (n, nq) of a free run along its waypoints, the first waypoint excluded
    and the last excluded (they belong to the neighbouring runs), corners included."""
    step = float(params["free_step_rad"])
    delta = 0.7 * float(params["free_tool_step_max_m"])
    probe = tool.samples()[[0, len(tool.samples()) // 2, -1]]     # wire ends and middle
    counts = []
    for a, b in zip(waypoints[:-1], waypoints[1:]):
        line = a + np.linspace(0.0, 1.0, CHECK_SAMPLES)[:, None] * (b - a)
        X = cell.tool_positions(line, tool, probe)
        travel = float(np.linalg.norm(np.diff(X, axis=0), axis=2).max(axis=1).sum())
        # the three positioning joints swing the arm's big links; what the wrist and the turntable
        # do shows in the tool's own travel (relative to the workpiece)
        counts.append(int(max(np.ceil(np.abs(b - a)[:3].max() / step), np.ceil(travel / delta), 1.0)))
    # counts[k] sub-steps on segment k: counts[k] - 1 interior points plus its end corner
    total = sum(counts) - 1
    lo, hi = int(params["free_points_min"]), int(params["free_points_max"])
    while total < lo:
        counts[int(np.argmax([np.abs(b - a).max() / c for a, b, c in
                              zip(waypoints[:-1], waypoints[1:], counts)]))] += 1
        total += 1
    while total > hi and max(counts) > 1:
        counts[int(np.argmax(counts))] -= 1
        total -= 1
    out = []
    for k, (a, b) in enumerate(zip(waypoints[:-1], waypoints[1:])):
        s = np.arange(1, counts[k] + 1) / counts[k]
        if k == len(counts) - 1:
            s = s[:-1]                       # q_to itself starts the next run
        out += [a + x * (b - a) for x in s]
    return np.array(out).reshape(-1, len(waypoints[0]))
