"""The turntable on its stepper grid: one angle per cut, the free motion held as the cell holds it,
and the arm moved to keep the tool where it was on the workpiece."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
from scipy.spatial.transform import Rotation

from . import free_motion

#: most change of an arm joint (rad) per Gauss-Newton iteration of :func:`hold_tool_poses`
HOLD_STEP_RAD = 0.1
#: pose error (m, rad) at which :func:`hold_tool_poses` has converged
HOLD_CONVERGED = 1e-12
#: a held point whose TCP is farther than this (m) from its old pose keeps its configuration
HOLD_TOLERANCE_M = 1e-7
#: a held point whose joints would change by more than this (rad) keeps its configuration: a
#: small change of the table needs a small change of the arm, a larger one is another branch
HOLD_MAX_CHANGE_RAD = 0.2


def quantise_turntable(cell, q: np.ndarray, layout, tool=None, clay=None):
    """(q', layout'): q with the turntable (last joint) on its stepper grid: one value per cut run
    (the run's mean, rounded), free points held as the cell holds them (:func:`.free_motion.
    hold_table`: the previous cut's angle up to the run's stop, the next cut's after). With the
    ``clay``, a free run whose ends the rounding set apart gets a stop (layout' is the layout with
    the stops of :func:`.free_motion.turn_stops`; else the layout itself). With the ``tool``, the
    arm then takes the tool back to where it was on the workpiece (:func:`hold_tool_poses`): a
    step of 1.8 deg moves the clay 1.6 mm under a tool 10 cm from the axis, five times the gouge
    tolerance."""
    q0 = q
    q = q.copy()
    q[:, -1] = cell.clamp_turntable(q[:, -1])
    for _, a, b in layout.cuts:
        q[a:b, -1] = cell.clamp_turntable(np.mean(q[a:b, -1]))
    if tool is not None and clay is not None:
        layout = replace(layout, stop=free_motion.turn_stops(cell, tool, clay, q, layout))
    q = np.clip(free_motion.hold_table(q, layout), cell.lower, cell.upper)
    if tool is not None:
        held = hold_tool_poses(cell, tool, q0, q)
        move = ~layout.fixed                       # the rest poses stay as they are
        q[move] = held[move]
    return q, layout


def hold_tool_poses(cell, tool, q_ref: np.ndarray, q: np.ndarray, iterations: int = 12) -> np.ndarray:
    """q (T, nq) with the arm's joints (all but the turntable) changed so that the TCP pose
    relative to the workpiece is that of q_ref (T, nq): Gauss-Newton on the six arm joints per
    point, from q (a small change of the turntable needs a small change of the arm). Points
    where that would leave the joint limits or the arm's Jacobian is singular keep q."""
    target = cell.tool_poses(q_ref, tool)
    arm = np.arange(cell.nq - 1)
    x = q.copy()
    for _ in range(iterations):
        pose, J = cell.tool_jacobians(x, tool)
        e = np.concatenate([target[:, :3, 3] - pose[:, :3, 3],
                            Rotation.from_matrix(target[:, :3, :3] @ np.swapaxes(pose[:, :3, :3], 1, 2)).as_rotvec()],
                           axis=1)
        if np.abs(e).max() < HOLD_CONVERGED:
            break
        Ja = J[:, :, arm]
        dq = np.einsum("tij,tj->ti", np.linalg.pinv(Ja, rcond=1e-6), e)
        # a bounded turn per iteration: near a singular arm a full step runs away
        dq *= np.minimum(1.0, HOLD_STEP_RAD / np.maximum(np.abs(dq).max(axis=1, keepdims=True), 1e-300))
        x[:, arm] += dq
        if not np.isfinite(x).all():
            break
    bad = ~np.isfinite(x).all(axis=1)
    x[bad] = q[bad]
    pose = cell.tool_poses(x, tool)
    err = np.linalg.norm(pose[:, :3, 3] - target[:, :3, 3], axis=1)
    bad |= (err > HOLD_TOLERANCE_M) | np.any((x < cell.lower) | (x > cell.upper), axis=1) \
        | (np.abs(x - q).max(axis=1) > HOLD_MAX_CHANGE_RAD)
    x[bad] = q[bad]
    return x
