"""The constraint figures of one evaluation: least clearances and where they are."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

#: the figures of each robot-sphere class: at the points, and between them in free motion
SPHERE_FIGURES = {"self": ("self_m", "self_between_m"),
                  "obstacles": ("robot_obstacle_m", "robot_obstacle_between_m"),
                  "robot_workpiece": ("robot_workpiece_m", "robot_workpiece_between_m")}


@dataclass
class Figures:
    """Constraint figures at one q: least value of each clearance and where it is, and the least
    value at each trajectory point (between-point rows count at their interval's start)."""

    T: int
    values: dict = field(default_factory=dict)   # name -> (least value, trajectory point)
    per_point: dict = field(default_factory=dict)   # name -> (T,) least value at each point
    #: starts of the intervals between points where a between-point check fails its hard limit
    between_failing: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    #: how many of those intervals the energy checked more sparsely (set by the caller's densify)
    densified: int = 0

    def put(self, name: str, d: np.ndarray, t: np.ndarray):
        if len(d) == 0:
            return
        k = int(np.argmin(d))
        old = self.values.get(name)
        if old is None or d[k] < old[0]:
            self.values[name] = (float(d[k]), int(t[k]))
        np.minimum.at(self.per_point.setdefault(name, np.full(self.T, np.inf)), t, d)
