"""The limits a timed trajectory must respect, and their toppra constraints.

toppra works on a path ``q(s)`` with path speed ``sd = ds/dt`` and path
acceleration ``sdd``; it bounds ``x = sd^2`` and ``u = sdd`` per gridpoint.
Joint speed and acceleration are toppra's own
:class:`~toppra.constraint.JointVelocityConstraint` and
:class:`~toppra.constraint.JointAccelerationConstraint`. The tool speed is a
first-order constraint of the same kind: the TCP moves relative to the
workpiece at ``v = J_v(q(s)) q'(s) sd`` (J_v: the linear rows of the tool
Jacobian), so ``||v|| <= v_max`` is the bound

    x = sd^2 <= (v_max / ||J_v(q(s)) q'(s)||)^2

at every gridpoint, which :class:`ToolSpeedConstraint` hands to toppra as
an ``xbound`` (a :class:`~toppra.constraint.LinearConstraint` with no
``a, b, c, F, g`` part, exactly like toppra's joint velocity constraint).
On cut pieces ``v_max`` is the upper bound of the cut-speed window (Section
3.3: 3-8 cm/s), on inter pieces (approach and retract next to the clay) the
inter cap (default: the window's upper bound), on free pieces the free-motion
cap. The window's lower bound is
not a constraint (a rest-to-rest piece must start at zero speed); it is
checked and reported.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np
from toppra.constraint import JointAccelerationConstraint, JointVelocityConstraint, LinearConstraint

from ..core.errors import UserError
from .path import CUT, FREE, INTER

#: Largest bound on x = sd^2 handed to toppra where the tool does not move
#: along the path (J_v q' = 0); joint limits bound sd there.
X_UNBOUNDED = 1e8


@dataclass(frozen=True)
class Limits:
    """Every limit of the cell that timing must respect, in SI units.

    Attributes
    ----------
    joint_names : tuple of str
    lower, upper : (nq,) rad
        Joint position limits.
    joint_speed : (nq,) rad/s
    joint_accel : (nq,) rad/s^2
    cut_speed_min, cut_speed_max : float, m/s
        The cut-speed window (Section 3.3).
    free_tool_speed : float, m/s
        Tool speed cap on free motion.
    inter_tool_speed : float, m/s
        Tool speed cap on approach and retract (inter) motion.
    control_period_s : float
        Sampling period of the timed trajectory (the controller's).
    margin : float
        Fraction below every speed/acceleration limit that toppra plans at.
    grid_subdivisions : int
        toppra gridpoints per waypoint interval.
    baseline_joint_speed, baseline_joint_accel : float
        Leading-axis speed (rad/s) and acceleration (rad/s^2) of the movej baseline.
    """

    joint_names: tuple
    lower: np.ndarray
    upper: np.ndarray
    joint_speed: np.ndarray
    joint_accel: np.ndarray
    cut_speed_min: float
    cut_speed_max: float
    free_tool_speed: float
    control_period_s: float
    inter_tool_speed: float | None = None
    margin: float = 0.01
    grid_subdivisions: int = 2
    baseline_joint_speed: float = 1.0
    baseline_joint_accel: float = 1.4

    @property
    def nq(self) -> int:
        return len(self.joint_names)

    def tool_speed_cap(self, segment: int) -> float:
        """Upper tool speed (m/s) on a piece of kind ``segment``."""
        if segment == CUT:
            return self.cut_speed_max
        if segment == INTER:
            return self.cut_speed_max if self.inter_tool_speed is None else self.inter_tool_speed
        return self.free_tool_speed

    @classmethod
    def from_cell(cls, cell_cfg: dict, robot) -> "Limits":
        """Limits from a loaded cell.json (defaults filled) and its robot model.

        Parameters
        ----------
        cell_cfg : dict
            ``sculpt.core.config.load_cell`` output (cut window, free cap, margin, baseline).
        robot : Cell, or any object with ``joint_names``, ``lower``, ``upper``,
            ``velocity_limit``, ``acceleration_limit`` ((nq,) rad, rad/s, rad/s^2)
            and ``control_period`` (s). The Cell applies ``limits.joint_speed_rad_s``
            / ``joint_accel_rad_s2`` and the controller's period itself; they
            are taken from it, not parsed twice.
        """
        lim = cell_cfg["limits"]
        file = cell_cfg.get("_path")
        if lim["cut_speed_min_mm_s"] >= lim["cut_speed_max_mm_s"]:
            raise UserError(
                f"the cut-speed window is empty: cut_speed_min_mm_s {lim['cut_speed_min_mm_s']} >= "
                f"cut_speed_max_mm_s {lim['cut_speed_max_mm_s']}", file=file, field="limits.cut_speed_min_mm_s")
        return cls(
            joint_names=tuple(robot.joint_names),
            lower=np.asarray(robot.lower, dtype=np.float64).copy(),
            upper=np.asarray(robot.upper, dtype=np.float64).copy(),
            joint_speed=np.asarray(robot.velocity_limit, dtype=np.float64).copy(),
            joint_accel=np.asarray(robot.acceleration_limit, dtype=np.float64).copy(),
            cut_speed_min=lim["cut_speed_min_mm_s"] / 1000.0,
            cut_speed_max=lim["cut_speed_max_mm_s"] / 1000.0,
            free_tool_speed=lim["free_tool_speed_mm_s"] / 1000.0,
            inter_tool_speed=(None if lim.get("inter_tool_speed_mm_s") is None
                              else lim["inter_tool_speed_mm_s"] / 1000.0),
            control_period_s=float(robot.control_period),
            margin=float(lim["retime_margin"]), grid_subdivisions=int(lim["retime_grid_subdivisions"]),
            baseline_joint_speed=float(lim["baseline_joint_speed_rad_s"]),
            baseline_joint_accel=float(lim["baseline_joint_accel_rad_s2"]),
        )

    def describe(self) -> dict:
        """The limits as a JSON dict (units in the names), for reports and meta."""
        return {
            "joint_names": list(self.joint_names),
            "lower_rad": self.lower.tolist(), "upper_rad": self.upper.tolist(),
            "joint_speed_rad_s": self.joint_speed.tolist(), "joint_accel_rad_s2": self.joint_accel.tolist(),
            "cut_speed_window_mm_s": [self.cut_speed_min * 1000.0, self.cut_speed_max * 1000.0],
            "free_tool_speed_mm_s": self.free_tool_speed * 1000.0,
            "inter_tool_speed_mm_s": self.tool_speed_cap(INTER) * 1000.0,
            "control_period_s": self.control_period_s, "margin": self.margin,
            "grid_subdivisions": self.grid_subdivisions,
        }


#: The function timing asks for the tool's motion, ``kinematics(q (T,nq), tool_index) -> (poses
#: (T,4,4), J (T,6,nq))``: the TCP of tool ``tool_index`` relative to the workpiece and its
#: Jacobian ([linear; angular], workpiece coordinates), as ``Cell.tool_jacobians``.
ToolJacobians = Callable[[np.ndarray, int], tuple]


def tool_speed_gain(path, kinematics: ToolJacobians, tool_index: int) -> Callable[[np.ndarray], np.ndarray]:
    """``s (N,) -> ||J_v(q(s)) q'(s)|| (N,)``: tool speed (m/s) per unit path speed."""

    def gain(s):
        _, J = kinematics(path(s), tool_index)
        return np.linalg.norm(np.einsum("nij,nj->ni", J[:, :3, :], path(s, 1)), axis=1)

    return gain


class ToolSpeedConstraint(LinearConstraint):
    """``||J_v q'|| sd <= v_max`` as toppra bounds on ``x = sd^2`` per gridpoint.

    Parameters
    ----------
    gain : callable ``s (N,) -> (N,)``
        Tool speed per unit path speed (:func:`tool_speed_gain`), m/s.
    v_max : float, m/s
    """

    def __init__(self, gain: Callable[[np.ndarray], np.ndarray], v_max: float):
        super().__init__()
        self.gain, self.v_max = gain, float(v_max)
        self.dof = -1  # any path
        self._format_string = f"    Tool speed limit: {self.v_max} m/s\n"

    def compute_constraint_params(self, path, gridpoints, *args, **kwargs):
        g = np.asarray(self.gain(np.asarray(gridpoints)), dtype=np.float64)
        moving = g * np.sqrt(X_UNBOUNDED) > self.v_max
        x_max = np.full(g.shape, X_UNBOUNDED)
        x_max[moving] = (self.v_max / g[moving]) ** 2
        xbound = np.stack([np.zeros_like(x_max), x_max], axis=1)
        return None, None, None, None, None, None, xbound


def joint_constraints(limits: Limits) -> list:
    """toppra's joint speed and acceleration constraints, lowered by ``limits.margin``.

    They do not depend on the path: build them once per trajectory (their
    constructors format the limits into strings, which is not free).
    """
    f = 1.0 - limits.margin
    return [JointVelocityConstraint(limits.joint_speed * f), JointAccelerationConstraint(limits.joint_accel * f)]


def piece_constraints(segment: int, limits: Limits, gain, joint: list | None = None) -> list:
    """toppra constraints of one piece: joint limits and its tool-speed cap, lowered by ``limits.margin``."""
    joint = joint_constraints(limits) if joint is None else joint
    return [*joint, ToolSpeedConstraint(gain, limits.tool_speed_cap(segment) * (1.0 - limits.margin))]
