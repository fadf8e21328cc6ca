"""How fast the tool cut where: the cut speed at the clay's surface, against the cut-speed window.

Each point of the surface takes the tool speed of the nearest wire point of the cutting tool
poses (a cut pose's wire points, ``WIRE_POINTS`` along the loop): where the wire passes last
before a point is where it shaped it, and the nearest pass is that one wherever the cuts do not
cross. Points farther than ``reach`` from every cutting wire point were not cut (NaN). The
classes (:func:`speed_class`) say whether that speed was below, inside or above the window.
"""

from __future__ import annotations

import numpy as np

#: wire points per cutting pose whose speed a surface point can take
WIRE_POINTS = 24
#: the classes of :func:`speed_class`; NOT_CUT for points no cutting wire point came near
BELOW, INSIDE, ABOVE, NOT_CUT = 0, 1, 2, 3


class CutSpeedField:
    """The tool speed at the nearest cutting wire point, as a function of points (N, 3) (m, the
    poses' frame) -> speeds (N,) m/s (NaN where none lies within ``reach``).

    Parameters
    ----------
    poses : (K, 4, 4) tool poses (workpiece frame)
    speed : (K,) the tool's speed at each pose (m/s)
    cutting : (K,) bool, the poses that cut
    pose_tool : (K,) index into ``tools`` of each pose's tool
    tools : the tools (:class:`sculpt.robot.tool.Tool`)
    reach : m
    """

    def __init__(self, poses: np.ndarray, speed: np.ndarray, cutting: np.ndarray, pose_tool: np.ndarray,
                 tools: list, reach: float):
        from scipy.spatial import cKDTree

        k = np.flatnonzero(np.asarray(cutting, bool))
        points, speeds = [np.zeros((0, 3))], [np.zeros(0)]
        for ti in np.unique(np.asarray(pose_tool)[k]):
            sel = k[np.asarray(pose_tool)[k] == ti]
            W = tools[int(ti)].wire_points(WIRE_POINTS)                        # (S, 3) tool frame
            P = np.einsum("kij,sj->ksi", poses[sel, :3, :3], W) + poses[sel, None, :3, 3]
            points.append(P.reshape(-1, 3))
            speeds.append(np.repeat(np.asarray(speed, float)[sel], len(W)))
        self.points, self.speeds = np.concatenate(points), np.concatenate(speeds)
        self.reach = float(reach)
        self._tree = cKDTree(self.points) if len(self.points) else None

    def __call__(self, P: np.ndarray) -> np.ndarray:
        P = np.asarray(P, dtype=np.float64).reshape(-1, 3)
        out = np.full(len(P), np.nan)
        if self._tree is None or not len(P):
            return out
        d, i = self._tree.query(P, distance_upper_bound=self.reach)
        near = np.isfinite(d)
        out[near] = self.speeds[i[near]]
        return out


def speed_class(speed: np.ndarray, v_min: float, v_max: float, rtol: float = 1e-3) -> np.ndarray:
    """(N,) int8: BELOW, INSIDE or ABOVE the window [v_min, v_max] (m/s, ``rtol`` relative slack
    on both ends), NOT_CUT where ``speed`` is NaN."""
    speed = np.asarray(speed, dtype=np.float64)
    out = np.full(speed.shape, NOT_CUT, np.int8)
    cut = np.isfinite(speed)
    out[cut & (speed < v_min * (1 - rtol))] = BELOW
    out[cut & (speed >= v_min * (1 - rtol)) & (speed <= v_max * (1 + rtol))] = INSIDE
    out[cut & (speed > v_max * (1 + rtol))] = ABOVE
    return out
