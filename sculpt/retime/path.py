"""Geometric paths to retime: the trajectory's joint waypoints cut into pieces.

A trajectory (``trajectory.npz``) is one list of joint waypoints ``q`` (T, nq)
with a label per waypoint (segment kind 0 free / 1 inter / 2 cut, cut id,
patch id, tool index). Runs of equal labels become **pieces**
(:func:`sculpt.core.joint_path.split_pieces`): a free run, or a cut with its
approach and retract (the inter runs beside it). Each piece is its own curve
``q(s)``, retimed rest to rest (zero speed at both ends). The curve is the C2
quintic interpolant of :mod:`sculpt.core.joint_path`, over the waypoint chord
length: the same curve the optimiser checks between its points, so the motion
retimed here is the motion that was checked. The labels change inside a cut's
piece; every waypoint interval keeps its own (:func:`path_interval_labels`),
which give its samples their labels and its tool speed bounds
(:class:`sculpt.retime.constraints.SpeedBounds`).

Why the cut and its leads are one piece, resting only where free motion meets
them:

- The tool must be inside the cut-speed window (Section 3.3) where it touches
  the clay and where it leaves it: a piece that starts or ends on the cut's end
  starts or ends there at rest. The approach and retract join the cut
  tangentially (:func:`sculpt.optimise.layout.lead_poses`), so the C2 curve
  through them passes the entry and exit without a corner to round into the clay.
- A single curve through the free motion too would let the free motion's
  waypoints bend the approach near the join, off the optimised, collision-checked
  path; the far ends of the leads are out of the clay, where a rest costs nothing
  in surface quality. Joins there are corners (free motion arrives from anywhere),
  which no timing passes at speed.
- Each piece is a small independent toppra problem.

The paper's own movej program stops at every waypoint.
"""

from __future__ import annotations

import numpy as np
from scipy.interpolate import PchipInterpolator, PPoly
from toppra.interpolator import AbstractGeometricPath

from ..core.joint_path import LIMIT_CHECK_POINTS, Piece, interval_labels, polynomial_coefficients, split_pieces
from ..core.trajectory import CUT, FREE, INTER, KIND_NAMES

#: Segment kinds, as stored in ``segment`` arrays.

#: Consecutive waypoints closer than this in joint space (rad) are one point.
DUPLICATE_TOL = 1e-12
#: Slack of that check (rad).
LIMIT_TOL = 1e-9

__all__ = ["CUT", "FREE", "INTER", "KIND_NAMES", "JointPath", "Piece", "path_interval_labels", "split_pieces"]


def path_interval_labels(piece: Piece, path: "JointPath", labels) -> np.ndarray:
    """Labels (segment, cut, patch, tool) of the waypoint intervals of ``path`` (the piece's curve,
    repeated waypoints dropped): (n, 4) int64, n = its intervals (1 for a path that does not move).

    ``labels``: the trajectory's (segment, cut_id, patch_id, tool_index) arrays (T,). A path
    interval that spans repeated waypoints takes the labels of the last of them, where the
    motion is (:func:`sculpt.core.joint_path.interval_labels`)."""
    rows = interval_labels(*labels, piece.first, piece.last)
    if len(rows) == 0:
        return np.array([[piece.segment, piece.cut_id, piece.patch_id, piece.tool_index]], np.int64)
    if len(path.s_waypoints) < 2:
        return rows[-1:]
    return rows[path.waypoint_index[1:] - 1]


class JointPath(AbstractGeometricPath):
    """The piece's joint curve ``q(s)``: the local C2 quintic of :mod:`sculpt.core.joint_path`.

    Parameters
    ----------
    waypoints : (n, nq) array, rad
        Consecutive duplicates are dropped. ``s`` is the cumulative joint-space chord
        length (rad) at the waypoints; the curve passes through
        every waypoint, and each interval depends on its four nearest waypoints only. Two
        distinct points give a straight line.
    lower, upper : (nq,) arrays, rad, optional
        Joint position limits. A joint whose curve leaves them between two waypoints
        (checked at ``LIMIT_CHECK_POINTS`` points per interval) is interpolated by a
        monotone piecewise cubic (PCHIP, Fritsch-Carlson) instead, which never leaves the
        range of the two waypoints of an interval; ``monotone_joints`` lists them. PCHIP is
        only C1, so those joints' accelerations jump at waypoints (toppra and the sample
        check see both sides). (The
        optimiser keeps its points a margin inside the limits, so this is rare; the
        export re-checks the motion either way.)
    """

    def __init__(self, waypoints: np.ndarray, lower=None, upper=None):
        q = np.asarray(waypoints, dtype=np.float64)
        step = np.linalg.norm(np.diff(q, axis=0), axis=1)
        keep = np.r_[True, step > DUPLICATE_TOL]
        self.waypoint_index = np.flatnonzero(keep)
        self.q_waypoints = q[keep]
        self.s_waypoints = np.r_[0.0, np.cumsum(step[keep[1:]])]
        self._dof = q.shape[1]
        self.monotone_joints = np.zeros(0, dtype=np.int64)
        if len(self.s_waypoints) >= 2:
            spline = PPoly(polynomial_coefficients(self.q_waypoints), self.s_waypoints)
            if lower is not None and upper is not None:
                frac = np.linspace(0.0, 1.0, LIMIT_CHECK_POINTS)
                ss = (self.s_waypoints[:-1, None] + np.diff(self.s_waypoints)[:, None] * frac).ravel()
                Q = spline(ss)
                out = np.any((Q < np.asarray(lower) - LIMIT_TOL) | (Q > np.asarray(upper) + LIMIT_TOL), axis=0)
                if out.any():
                    c = spline.c.copy()
                    cubic = PchipInterpolator(self.s_waypoints, self.q_waypoints).c   # (4, n - 1, nq)
                    c[:, :, out] = 0.0
                    c[2:, :, out] = cubic[:, :, out]
                    spline = PPoly(c, spline.x)
                    self.monotone_joints = np.flatnonzero(out)
            self._spline = spline
            self._d1 = self._spline.derivative(1)
            self._d2 = self._spline.derivative(2)

    @property
    def dof(self) -> int:
        return self._dof

    @property
    def length(self) -> float:
        """Chord length in joint space (rad); 0 for a piece that does not move."""
        return float(self.s_waypoints[-1])

    @property
    def path_interval(self) -> np.ndarray:
        return np.array([0.0, self.length])

    def __call__(self, s, order: int = 0) -> np.ndarray:
        """q (order 0), dq/ds (1) or d2q/ds2 (2) at ``s``: (N,) -> (N, nq)."""
        s = np.asarray(s, dtype=np.float64)
        if self.length == 0.0:
            out = np.zeros(s.shape + (self.dof,))
            return out + self.q_waypoints[0] if order == 0 else out
        return (self._spline, self._d1, self._d2)[order](s)

    def gridpoints(self, subdivisions: int, min_intervals: int = 8, end_levels: int = 10) -> np.ndarray:
        """toppra gridpoints: the waypoints, each interval split into equal parts.

        Every interval gets ``subdivisions`` parts, more where the piece has
        few waypoints so that the grid has at least ``min_intervals``
        intervals (a rest-to-rest profile needs at least two). The first and
        the last part are split again geometrically (``end_levels`` halvings
        towards the piece's ends): the ramps from and to rest are often far
        shorter than one waypoint interval, and toppra's profile (constant
        path acceleration per grid interval) loses up to one grid interval's
        travel time at each end otherwise.
        """
        n = len(self.s_waypoints) - 1
        k = np.full(n, max(int(subdivisions), -(-min_intervals // max(n, 1))))
        s0, ds = self.s_waypoints[:-1], np.diff(self.s_waypoints)
        owner = np.repeat(np.arange(n), k)
        frac = (np.arange(len(owner)) - np.repeat(np.cumsum(k) - k, k)) / k[owner]
        grid = np.r_[s0[owner] + ds[owner] * frac, self.length]
        first, last = grid[1] - grid[0], grid[-1] - grid[-2]
        halvings = 0.5 ** np.arange(end_levels, 0, -1)
        ends = np.r_[first * halvings, self.length - last * halvings]
        return np.unique(np.r_[grid, ends])
