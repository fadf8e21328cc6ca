"""The clearance scores the seed and the free-motion plans of a patch solve ask: of a run of
configurations for the seed's choice of branch, and of a free run for the planner."""

from __future__ import annotations

import numpy as np

from ..geometry.clay import Clay
from ..robot.clearance import sphere_clearance_arrays
from . import free_motion

#: the robot's clearances in free motion are resolved up to this (m), beyond it reported as at
#: least it: the plans ask whether a run keeps its margin, and a near pair of links costs coal
#: calls on their primitives (:func:`..robot.clearance.sphere_clearance_arrays`)
FREE_RESOLVED_M = 0.02
#: the wire's probe points are looked at this far (m) past their margin and radius
PROBE_REACH_M = 0.01


def free_clearance(cell, tool, clay: Clay, params: dict):
    """clearance(q (N, nq)) -> least clearance minus margin (m) of configurations on a free run:
    the robot (its links' primitives, the handle's spheres) against obstacles, workpiece and
    itself, resolved up to FREE_RESOLVED_M, and 15 points along the wire against the workpiece W
    (the free-motion seed's test, :mod:`.free_motion`)."""
    lam, lam_f = params["clearance_margin_m"], params["free_workpiece_margin_m"]
    probe = free_motion.wire_probe(tool)
    r = 0.5 * tool.wire_diameter

    def per_config(q):
        spheres = np.min(list(sphere_clearance_arrays(cell, tool, clay, q, cutoff=FREE_RESOLVED_M).values()),
                         axis=0) - lam
        X = cell.tool_positions(q, tool, probe).reshape(-1, 3)
        dW = (clay.query(X, lam_f + r + PROBE_REACH_M)[1] - r).reshape(len(q), -1).min(axis=1)
        return np.minimum(spheres, dW - lam_f)

    def clearance(q):
        return float(per_config(q).min())

    clearance.per_config = per_config
    return clearance


def seed_score(cell, tool, clay: Clay, cap: float):
    """score(q_run (N, nq)) -> min(cap, least clearance) (m) of a run of configurations, for the
    seed's choice among its tries (:func:`.seed.seed`): past ``cap`` the clearance is enough,
    and smoothness and least travel decide. ``score.many(runs)`` scores several runs in one
    distance query; ``score.enough`` is the cap. The seed's tries often land on the same joints
    (posture seeds of one branch): each run is scored once."""
    scored = {}

    # distances past the cap are not resolved: the score is min(cap, clearance) either way
    def many(runs):
        """min(cap, least clearance) of each run (N_r, nq), the runs not scored yet in one distance
        query (each configuration's clearance is its own, so a run's score is the same alone)."""
        todo = {r.tobytes(): r for r in runs if r.tobytes() not in scored}
        if todo:
            Q = list(todo.values())
            least = np.min(list(sphere_clearance_arrays(cell, tool, clay, np.concatenate(Q), cap).values()), axis=0)
            for key, v in zip(todo, np.split(least, np.cumsum([len(r) for r in Q])[:-1])):
                scored[key] = min(cap, float(v.min()))
        return [scored[r.tobytes()] for r in runs]

    def score(q_run):
        return many([q_run])[0]

    score.enough, score.many = cap, many
    return score
