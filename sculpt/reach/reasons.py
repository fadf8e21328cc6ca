"""Why a face is out of the cell's reach: one reason code per face, in a fixed priority order.

A configuration passes the checks in this order: an IK solution exists (the flange pose is in
the arm's workspace), it lies within the joint limits, the robot (handle included) is clear of
the workpiece, of the obstacles (the table, the turntable, the robot's base), and of itself.
Its *stage* is how many checks it passes in a row (5: all, the tool is held there clear). A face
is reachable when some configuration tried reaches stage 5; otherwise its reason is the check
that the configurations that got furthest fail: out of reach only when no configuration has an
IK solution, joint limits when some have one but none inside the limits, and so on. The faces a
pedestal's stem joins (:mod:`sculpt.geometry.pedestal`) are no target: they are not searched and
have a reason of their own, ``pedestal_join``.
"""

from __future__ import annotations

import numpy as np

#: reason codes (index = code stored in reach.npz ``reason``)
REASONS = ("reachable", "out_of_reach", "joint_limits", "tool_workpiece", "robot_obstacle", "self_collision",
           "pedestal_join")
#: reason code of the faces a pedestal joins
PEDESTAL_JOIN = REASONS.index("pedestal_join")
#: checks a configuration passes in all (its stage then)
ALL_CHECKS = 5
#: stage of a configuration whose IK solutions lie outside the joint limits, and of one inside them
IN_WORKSPACE, IN_LIMITS = 1, 2
#: the colour of each reason in the picture (RGB in [0, 1])
REASON_COLOURS = np.array([
    [0.55, 0.78, 0.55],   # reachable: green
    [0.45, 0.45, 0.50],   # out of reach: dark grey
    [0.62, 0.42, 0.78],   # joint limits: violet
    [0.90, 0.35, 0.25],   # tool-workpiece: red
    [0.95, 0.70, 0.20],   # robot-obstacle: amber
    [0.30, 0.55, 0.90],   # self-collision: blue
    [0.60, 0.45, 0.32],   # the pedestal's join: clay brown
])


def reason_of_stage(stage: np.ndarray) -> np.ndarray:
    """Reason codes (int8) of the best stages reached (int): stage 5 is reachable (0), stage s < 5
    fails check s (code s + 1)."""
    stage = np.asarray(stage)
    return np.where(stage >= ALL_CHECKS, 0, stage + 1).astype(np.int8)


def stage_of_clearances(clearance: dict, margin: float) -> np.ndarray:
    """Stages (int8) of configurations inside the joint limits from their clearances per class
    (:func:`sculpt.robot.clearance.sphere_clearance_arrays`: ``workpiece``, ``obstacles``,
    ``self``; a class that is absent is clear)."""
    n = len(next(iter(clearance.values()))) if clearance else 0
    stage = np.full(n, IN_LIMITS, np.int8)
    ok = np.ones(n, bool)
    for name in ("workpiece", "obstacles", "self"):
        if name in clearance:
            ok &= clearance[name] >= margin
        stage += ok
    return stage


def area_summary(area: np.ndarray, reason: np.ndarray) -> dict:
    """Area (m^2) and fraction of the area per reason for faces of ``area`` (F,) and ``reason``
    (F,) codes; the fractions sum to 1 (all 0 for no area)."""
    by = np.bincount(reason.astype(np.int64), weights=area, minlength=len(REASONS))
    total = float(by.sum())    # (the sum of the parts, so that the fractions are at most 1 and sum to 1)
    return {"area_m2": total,
            "reachable_fraction": float(by[0] / total) if total > 0 else 0.0,
            "area_m2_by_reason": {name: float(by[k]) for k, name in enumerate(REASONS)},
            "fraction_by_reason": {name: float(by[k] / total) if total > 0 else 0.0
                                   for k, name in enumerate(REASONS)}}
