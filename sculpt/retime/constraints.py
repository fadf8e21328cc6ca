"""The limits a timed trajectory must respect, and their toppra constraints.

toppra works on a path ``q(s)`` with path speed ``sd = ds/dt`` and path
acceleration ``sdd``; it bounds ``x = sd^2`` and ``u = sdd`` per gridpoint.
Joint speed and acceleration are toppra's own
:class:`~toppra.constraint.JointVelocityConstraint` and
:class:`~toppra.constraint.JointAccelerationConstraint`. The tool speed is a
first-order constraint of the same kind: the TCP moves relative to the
workpiece at ``v = J_v(q(s)) q'(s) sd`` (J_v: the linear rows of the tool
Jacobian), so ``v_min <= ||v|| <= v_max`` is the bound

    (v_min / ||J_v(q(s)) q'(s)||)^2 <= x = sd^2 <= (v_max / ||J_v(q(s)) q'(s)||)^2

at every gridpoint, which :class:`ToolSpeedConstraint` hands to toppra as
an ``xbound`` (a :class:`~toppra.constraint.LinearConstraint` with no
``a, b, c, F, g`` part, exactly like toppra's joint velocity constraint).
The bounds hold per gridpoint (:class:`SpeedBounds`), by the kind of the waypoint
interval there: on cut intervals the cut-speed window (Section 3.3: 3-8 cm/s, both
bounds: a piece holds a cut with its approach and retract, so the tool reaches the
window before it touches the clay), on inter intervals (approach and retract next to
the clay) the inter cap (default: the window's upper bound), on free ones the
free-motion cap. Where no timing within the joint limits meets the window's lower
bound, retime relaxes it there (:func:`sculpt.retime.profile.time_piece`).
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


class SpeedBounds:
    """Tool speed bounds (m/s) along one piece, from the kinds of its waypoint intervals.

    Parameters
    ----------
    s_waypoints : (n + 1,) path positions of the piece's waypoints (``JointPath.s_waypoints``)
    kinds : (n,) segment kind of each waypoint interval
    limits : Limits

    A gridpoint inside an interval takes that interval's bounds; one on a waypoint between two
    intervals the tighter upper bound of both, and the higher lower bound. A cut interval and
    the inter intervals next to it (the last step of the approach, the first of the retract)
    take the window, both bounds: the tool passes the clay's entry and exit at the window's
    speed, and the export checks every control interval that touches a cut against the window.
    The piece's two ends (at rest) have no lower bound.
    """

    def __init__(self, s_waypoints: np.ndarray, kinds: np.ndarray, limits: Limits):
        self.s_waypoints = np.asarray(s_waypoints, dtype=np.float64)
        self.kinds = np.asarray(kinds, dtype=np.int64)
        cap = np.array([limits.tool_speed_cap(k) for k in (FREE, INTER, CUT)])[self.kinds]
        cut = self.kinds == CUT
        near_cut = cut | np.r_[cut[1:], False] | np.r_[False, cut[:-1]]
        self.interval_max = np.where(near_cut, np.minimum(cap, limits.cut_speed_max), cap)
        # the leads' intervals next to the clay too: the wire touches the clay a little before
        # the cut's first point and leaves it a little after its last, and the tool is still at
        # the window's speed there (it gathers speed and sheds it farther out on the leads)
        self.interval_min = np.where(near_cut, limits.cut_speed_min, 0.0)

    @classmethod
    def uniform(cls, segment: int, length: float, limits: Limits) -> "SpeedBounds":
        """Bounds of a piece of one kind and path length ``length``."""
        return cls(np.array([0.0, length]), np.array([segment]), limits)

    @property
    def has_lower(self) -> bool:
        return bool(np.any(self.interval_min > 0.0))

    def intervals_at(self, s: np.ndarray):
        """The waypoint intervals before and after path positions ``s`` (N,): two (N,) int arrays
        (the same interval inside one)."""
        n = len(self.kinds)
        s = np.asarray(s, dtype=np.float64)
        left = np.clip(np.searchsorted(self.s_waypoints, s, side="left") - 1, 0, n - 1)
        right = np.clip(np.searchsorted(self.s_waypoints, s, side="right") - 1, 0, n - 1)
        return left, right

    def __call__(self, s: np.ndarray):
        """``(v_min, v_max)`` (N,) each at path positions ``s`` (N,), m/s."""
        left, right = self.intervals_at(s)
        v_max = np.minimum(self.interval_max[left], self.interval_max[right])
        v_min = np.maximum(self.interval_min[left], self.interval_min[right])
        s = np.asarray(s, dtype=np.float64)
        v_min[(s <= self.s_waypoints[0]) | (s >= self.s_waypoints[-1])] = 0.0
        return v_min, v_max


class ToolSpeedConstraint(LinearConstraint):
    """``v_min <= ||J_v q'|| sd <= v_max`` as toppra bounds on ``x = sd^2`` per gridpoint.

    Parameters
    ----------
    gain : callable ``s (N,) -> (N,)``
        Tool speed per unit path speed (:func:`tool_speed_gain`), m/s.
    v_max : float, or callable ``s (N,) -> (v_min (N,), v_max (N,))`` (a :class:`SpeedBounds`,
        scaled), m/s
    relaxed : callable ``s (N,) -> (N,) bool``, optional
        Gridpoints where the lower bound is dropped (no timing within the joint limits meets it).

    Where the tool does not move along the path (``gain * sqrt(X_UNBOUNDED) <= v``) no bound
    applies: the joint limits bound ``sd`` there.
    """

    def __init__(self, gain: Callable[[np.ndarray], np.ndarray], v_max, relaxed=None):
        super().__init__()
        self.gain = gain
        self.bounds = v_max if callable(v_max) else (lambda s, v=float(v_max): (np.zeros(len(s)), np.full(len(s), v)))
        self.relaxed = relaxed
        self.dof = -1  # any path
        self._format_string = "    Tool speed bounds\n" if callable(v_max) else f"    Tool speed limit: {v_max} m/s\n"

    def compute_constraint_params(self, path, gridpoints, *args, **kwargs):
        s = np.asarray(gridpoints)
        g = np.asarray(self.gain(s), dtype=np.float64)
        v_min, v_max = self.bounds(s)
        reach = g * np.sqrt(X_UNBOUNDED)
        x_max = np.full(g.shape, X_UNBOUNDED)
        x_min = np.zeros(g.shape)
        moving = reach > v_max
        x_max[moving] = (v_max[moving] / g[moving]) ** 2
        low = (v_min > 0.0) & (reach > v_min)
        if self.relaxed is not None:
            low &= ~self.relaxed(s)
        x_min[low] = (v_min[low] / g[low]) ** 2
        return None, None, None, None, None, None, np.stack([x_min, x_max], axis=1)


def joint_constraints(limits: Limits) -> list:
    """toppra's joint speed and acceleration constraints, lowered by ``limits.margin``.

    They do not depend on the path: build them once per trajectory (their
    constructors format the limits into strings, which is not free).
    """
    f = 1.0 - limits.margin
    return [JointVelocityConstraint(limits.joint_speed * f), JointAccelerationConstraint(limits.joint_accel * f)]


def planned_bounds(bounds: SpeedBounds, limits: Limits):
    """``bounds`` as toppra plans them: the upper ones lowered by ``limits.margin``, the lower ones
    raised by it (the rounding of a piece's duration to whole control periods slows it a little)."""
    up, down = 1.0 - limits.margin, 1.0 + limits.margin

    def planned(s):
        v_min, v_max = bounds(s)
        return v_min * down, v_max * up

    return planned


def piece_constraints(bounds: SpeedBounds, limits: Limits, gain, joint: list | None = None, relaxed=None) -> list:
    """toppra constraints of one piece: joint limits and its tool-speed bounds (:func:`planned_bounds`),
    the lower bound dropped where ``relaxed`` (s (N,) -> (N,) bool) says."""
    joint = joint_constraints(limits) if joint is None else joint
    return [*joint, ToolSpeedConstraint(gain, planned_bounds(bounds, limits), relaxed)]
