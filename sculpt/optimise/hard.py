"""The hard constraints of a patch's trajectory: which figures of the energy (:class:`.energy.Figures`)
must hold, their limits, and where they fail."""

from __future__ import annotations

import numpy as np

from ..core.trajectory import KIND_NAMES

#: a figure this far below its limit (in its own unit) fails; closer is round-off
FAIL_TOL = 1e-9

#: figure name -> (hard limit, what it is, the energy term that penalises it). A figure below its
#: limit is a hard-constraint failure.
HARD = {
    "joint_limit_margin_rad": (0.0, "joint limit", "limits"),
    "joint_limit_margin_between_rad": (0.0, "joint limit between points (on the joint curve retime follows)",
                                       "limits"),
    "self_m": (0.0, "robot self-collision", "self"),
    "robot_obstacle_m": (0.0, "robot vs obstacle", "obstacles"),
    "robot_workpiece_m": (0.0, "robot vs workpiece", "robot_workpiece"),
    "tool_obstacle_m": (0.0, "tool vs obstacle", "tool_obstacles"),
    "free_tool_workpiece_m": (0.0, "tool in free motion vs workpiece", "free_workpiece"),
    "gouge_m": (None, "tool penetrating the target", "gouge"),
    "free_tool_workpiece_between_m": (0.0, "tool in free motion vs workpiece, between points", "free_workpiece"),
    "turn_tool_workpiece_m": (0.0, "tool vs workpiece while the table turns", "free_workpiece"),
    "self_between_m": (0.0, "robot self-collision between points (off cuts, swinging cut steps)", "self"),
    "robot_obstacle_between_m": (0.0, "robot vs obstacle between points (off cuts, swinging cut steps)", "obstacles"),
    "robot_workpiece_between_m": (0.0, "robot vs workpiece between points (off cuts, swinging cut steps)", "robot_workpiece"),
    "gouge_between_m": (None, "tool penetrating the target, between points", "gouge"),
}


def hard_limit(name: str, params) -> float:
    """The least value figure ``name`` of :data:`HARD` may take (the gouge's from the settings)."""
    limit = HARD[name][0]
    return -params["gouge_tolerance_m"] if limit is None else limit


def failures(fig, layout, params) -> list[dict]:
    """Hard constraints that fail at the figures ``fig``: what, least value, where."""
    out = []
    for name, (_, what, term) in HARD.items():
        if name not in fig.values:
            continue
        lim = hard_limit(name, params)
        value, t = fig.values[name]
        if value < lim - FAIL_TOL:
            out.append({"constraint": name, "what": what, "term": term, "value": value, "limit": lim, "point": t,
                        "segment": KIND_NAMES[int(layout.segment[t])], "cut_id": int(layout.cut_id[t])})
    return out


def failing_points(fig, params) -> dict:
    """Figure name of :data:`HARD` -> (T,) bool: the trajectory points where it fails at the
    figures ``fig`` (a between-point row counts at its interval's start, or at the free end of a
    step from a retract onto free motion); only the figures that fail somewhere."""
    masks = {name: fig.per_point[name] < hard_limit(name, params) - FAIL_TOL
             for name in HARD if name in fig.per_point}
    return {name: m for name, m in masks.items() if m.any()}


def any_failing(masks: dict, T: int) -> np.ndarray:
    """(T,) bool: the points where any of the ``masks`` (as :func:`failing_points` gives them) fails."""
    return np.logical_or.reduce(list(masks.values())) if masks else np.zeros(T, bool)
