"""The layout of a patch's trajectory (Fig. 12): which point is what, before any joint value.

Per patch: rest -> free -> inter (approach) -> cut 0 -> inter (retract) -> free
-> inter -> cut 1 -> ... -> inter (retract) -> free -> rest. Every point has a
segment kind (:data:`..core.trajectory.FREE`, ``INTER``, ``CUT``, as in trajectory.npz),
the cut it belongs to (-1 on free motion; = path index in poses.npz for inter and cut
points), and, on cut and inter points, a reference tool pose (the input toolpath for cut
points, a lead-in / lead-out joining the cut tangentially for inter points: :func:`lead_poses`).

The first step of a patch solve: the cuts' poses resampled (:func:`resample_path`), their leads
added (:func:`lead_poses`) and laid out in order (:func:`build_layout`). The seed
(:mod:`.seed`) then gives every point its joint values and the free runs their points.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..core.trajectory import CUT, FREE, INTER

#: the most a resampled path's steps may exceed ``spacing_m`` (relative) and still count as that
#: coarse already: arc lengths summed over a path carry rounding of this order, not more
SPACING_SLACK = 1.0001
#: m: steps shorter than this are repeated poses, dropped before interpolating by arc length
#: (the interpolation needs strictly increasing arc lengths)
REPEATED_POSE_M = 1e-12


@dataclass
class Layout:
    """Which trajectory point is what. All arrays have length T."""

    segment: np.ndarray            #: (T,) int8 FREE, INTER or CUT
    cut_id: np.ndarray             #: (T,) int64 path index of poses.npz, -1 on free motion
    ref_position: np.ndarray       #: (T, 3) reference TCP position (NaN on free points)
    ref_rotation: np.ndarray       #: (T, 3, 3) reference TCP rotation (NaN on free points)
    fixed: np.ndarray              #: (T,) bool: the rest poses at both ends
    cuts: list = field(default_factory=list)  #: per cut: (path index, first point, end point) of inter+cut+inter
    stop: np.ndarray | None = None  #: (T,) bool: free points where the arm rests while the table turns

    def __post_init__(self):
        if self.stop is None:
            self.stop = np.zeros(len(self.segment), bool)

    @property
    def T(self) -> int:
        return len(self.segment)

    def steps_within(self, kinds=(INTER, CUT)) -> np.ndarray:
        """Points i >= 1 such that i - 1 and i lie on the same cut's inter/cut run."""
        i = np.arange(1, self.T)
        same = (self.cut_id[i] == self.cut_id[i - 1]) & (self.cut_id[i] >= 0)
        ok = np.isin(self.segment[i], kinds) & np.isin(self.segment[i - 1], kinds)
        return i[same & ok]


class LayoutRows:
    """A Layout's rows appended in trajectory order: free points (no reference pose) and runs of
    a cut's inter + cut + inter points; :meth:`layout` fixes the two ends (the rest poses)."""

    def __init__(self):
        self.segment, self.cut_id, self.position, self.rotation = [], [], [], []
        self.stop, self.cuts = [], []

    def free(self, stop: bool = False) -> None:
        """One free point (``stop``: the arm rests there while the table turns)."""
        self.segment.append(FREE)
        self.cut_id.append(-1)
        self.position.append(np.full(3, np.nan))
        self.rotation.append(np.full((3, 3), np.nan))
        self.stop.append(bool(stop))

    def run(self, k: int, segment, cut_id, position, rotation) -> None:
        """The points of cut ``k`` (path index): segment kinds (n,), cut ids (n,), reference TCP
        positions (n, 3) and rotations (n, 3, 3)."""
        start = len(self.segment)
        self.segment += list(segment)
        self.cut_id += list(cut_id)
        self.position += list(position)
        self.rotation += list(rotation)
        self.stop += [False] * (len(self.segment) - start)
        self.cuts.append((k, start, len(self.segment)))

    def layout(self) -> Layout:
        T = len(self.segment)
        fixed = np.zeros(T, bool)
        fixed[[0, T - 1]] = True
        return Layout(np.array(self.segment, np.int8), np.array(self.cut_id, np.int64), np.array(self.position),
                      np.array(self.rotation), fixed, self.cuts, np.array(self.stop, bool))


def resample_path(position: np.ndarray, rotation: np.ndarray, spacing_m: float):
    """A path's poses resampled to at most ``spacing_m`` apart by arc length (slerp for rotations).

    Paths already that coarse are returned unchanged; ``spacing_m`` <= 0 disables resampling.
    """
    from scipy.spatial.transform import Rotation, Slerp

    n = len(position)
    if spacing_m <= 0 or n < 2:
        return position, rotation
    seg = np.linalg.norm(np.diff(position, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    if s[-1] <= 0:
        return position[:1], rotation[:1]
    m = max(2, int(np.ceil(s[-1] / spacing_m)) + 1)
    if m >= n and seg.max() <= spacing_m * SPACING_SLACK:
        return position, rotation
    keep = np.concatenate([[True], seg > REPEATED_POSE_M])
    s, position, rotation = s[keep], position[keep], rotation[keep]
    t = np.linspace(0.0, s[-1], m)
    P = np.stack([np.interp(t, s, position[:, k]) for k in range(3)], axis=1)
    R = Slerp(s, Rotation.from_matrix(rotation))(t).as_matrix()
    return P, R


def lead_poses(position: np.ndarray, rotation: np.ndarray, n: int, lift_m: float, lead_m: float,
               into: bool, tangent: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """n inter poses on a lead-in to (``into``) or a lead-out from a cut end, excluding the end itself.

    The lead is the parabola ``p(f) = end -+ f lead_m t + f^2 lift_m n`` (0 < f < 1 from the cut
    end outward): it leaves the cut end along the cut's direction of travel ``t`` (``tangent``,
    unit; default: the tool's facing axis) and rises along ``n``, the tool's incline axis (up out of
    the clay) made orthogonal to ``t``, to its far end ``lift_m`` up and ``lead_m`` before the start
    / past the end of the cut. Why a parabola and not the straight line to the far end: it joins
    the cut tangentially, as a CAM lead-in arc does, so the tool reaches the clay already moving
    along the cut and passes the entry (and the exit) without a corner, at the cut-speed window
    (Section 3.3), and the joint curve through the lead and the cut (one piece, C2) bends no more
    there than along the cut; it rises quadratically, steeper than any surface the cut's loop
    follows curves away, so it stays above the clay it does not cut, and the stroke keeps the ends
    the sculptor designed. Rotation is the cut end's, held. The points are even in ``f``: their
    spacing grows from ``lead_m / (n + 1)`` at the cut, about the cut's own point spacing.
    """
    u, z = rotation[:, 0], rotation[:, 2]
    t = u if tangent is None else np.asarray(tangent, dtype=np.float64)
    t = t / np.linalg.norm(t)
    up = z - (z @ t) * t
    up = up / np.linalg.norm(up)
    f = np.arange(1, n + 1) / (n + 1)                 # 0 < f < 1, from the cut end outward
    if into:
        f = f[::-1]
    P = position + f[:, None] * ((-lead_m if into else lead_m) * t) + (f ** 2)[:, None] * (lift_m * up)
    return P, np.repeat(rotation[None], n, axis=0)


def end_tangents(position: np.ndarray, rotation: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The cut's direction of travel (3,) at its first and last point: along its first and last
    step, or the facing axis where the cut has a single point."""
    if len(position) < 2:
        return rotation[0][:, 0], rotation[-1][:, 0]
    steps = np.diff(position, axis=0)
    length = np.linalg.norm(steps, axis=1)
    moving = np.flatnonzero(length > REPEATED_POSE_M)
    if not len(moving):
        return rotation[0][:, 0], rotation[-1][:, 0]
    return steps[moving[0]] / length[moving[0]], steps[moving[-1]] / length[moving[-1]]


def build_layout(paths: list, params: dict) -> Layout:
    """Layout of one patch from its cuts.

    paths : list of (path index, position (n, 3), rotation (n, 3, 3)) in cutting order, already
        resampled. ``params`` (the cell's optimise section) gives inter_points, inter_lift_m,
        inter_lead_m. Free runs get their points later (:func:`.seed.seed`), here one placeholder
        each.
    """
    n_inter = int(params["inter_points"])
    rows = LayoutRows()
    rows.free()
    for k, pos, rot in paths:
        rows.free()
        t_in, t_out = end_tangents(pos, rot)
        a_p, a_r = lead_poses(pos[0], rot[0], n_inter, params["inter_lift_m"], params["inter_lead_m"], into=True,
                              tangent=t_in)
        b_p, b_r = lead_poses(pos[-1], rot[-1], n_inter, params["inter_lift_m"], params["inter_lead_m"],
                              into=False, tangent=t_out)
        rows.run(k, [INTER] * n_inter + [CUT] * len(pos) + [INTER] * n_inter, [k] * (2 * n_inter + len(pos)),
                 [*a_p, *pos, *b_p], [*a_r, *rot, *b_r])
    rows.free()
    rows.free()
    return rows.layout()


def _axis_rotation(axis: int, angle: float) -> np.ndarray:
    """(3, 3) rotation by ``angle`` (rad) about the coordinate axis ``axis`` (0 x, 1 y, 2 z)."""
    c, s = np.cos(angle), np.sin(angle)
    i, j = [k for k in range(3) if k != axis]
    R = np.eye(3)
    R[i, i], R[i, j], R[j, i], R[j, j] = c, -s, s, c
    return R


def tilt_rotations(tilt_deg) -> list[np.ndarray]:
    """Identity, then rolls about the facing axis and pitches about the aligning axis by each of
    ``tilt_deg`` (the cell's ``seed_tilt_deg``): (3, 3) rotations applied to tool frames on the
    right, in the order the seed tries them."""
    return [np.eye(3)] + [_axis_rotation(ax, np.radians(d)) for ax in (0, 1) for d in tilt_deg]
