"""Material removal: the region enclosed by the wire loop, swept between tool poses.

The loop lies in the tool's x = 0 plane and encloses the region of
:meth:`sculpt.tool.Tool.loop_polygon` (y, z); the wire adds its radius all
round. Moving the tool along its facing direction x cuts off the clay that
passes through that region (Section 3.1). Between two tool poses (a
*sub-step*, short enough that the rotation is small) a voxel at p has tool
frame coordinates u0 and u1 at the two ends; it crosses the loop plane where
x changes sign, at the fraction t* = x0 / (x0 - x1), and is removed when
(y, z) there lies in the loop region. The signed distance-like value

    s(p) = max(s_x, s_loop(y*, z*)) - r

(``r`` the wire radius, ``s_loop`` the exact 2-D signed distance to the loop
region) is negative inside the swept region and, near its boundary, close
to the true distance, so marching cubes on ``max(stock, -min over sub-steps
of s)`` gives sub-voxel grooves. Along the motion, s_x = min(|x0|, |x1|) for
a point the plane does not reach in this sub-step; for one it crosses,
-|x0| or -|x1| where the motion starts or ends with this sub-step, and
-infinity between two sub-steps of one motion (that plane is inside the swept
region): the depth of a gouge is then its true distance to the carved surface
rather than half a sub-step. For pure translation this is exact; sub-steps
bound the rotation (``max_turn``), the chord error of the loop's points and
the sideways motion in the loop plane (half a voxel each).

Limitation: a motion within the loop's own plane (a plunge along the
incline axis, a sideways drag, a loop rocking against a surface) removes the
slab it sweeps, wire-thick, over the whole loop region, where the wire itself
would cut only a kerf along its path and let the clay inside the loop pass
through: an overestimate of the slab's depth there. Such a point is not
treated as inside the plane of a continuing motion (its depth is bounded by
its distance to the plane, not the loop outline's; see ``PLANAR_SHARE``).
Still overestimated: a point the plane crosses where the motion along the
facing axis starts, stops or turns back within one continuing motion (a
plunge in the loop's plane, then the cut): that sub-step moves it faster
along x than PLANAR_SHARE, and it reads as deep as it lies inside the loop's
outline. On g-relief's plunges that reads up to 3 mm where the wire goes
0.13 mm deep. The exact bound is the point's extent along x over the whole
motion before and after the sub-step, not measured here.

Every sub-step touches only the band bricks in its bounding box whose
centre passes the same test with the brick radius as slack; a summed-volume
table of the band rejects sub-steps in the air at once.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from .. import log
from ..tool import Tool, loop_region_sdf, pose_matrices
from .grid import BrickGrid, local_offsets


#: the largest share of a point's motion in the tool frame along the facing axis x (sine of
#: the angle to the loop plane) at which the motion counts as within the plane (:meth:`LoopProfile.swept_parts`)
PLANAR_SHARE = 0.25


@dataclass(frozen=True)
class LoopProfile:
    """The region a loop tool encloses in its plane, with an exact signed distance.

    kind ``rect``: |y| <= half_width, 0 <= z <= depth. kind ``round``: the same
    above z = half_width, closed below by the half disc of radius half_width
    centred at (0, half_width). (The ``half`` tool is a narrower rect.)
    """

    kind: str
    half_width: float   #: (m)
    depth: float        #: (m)
    wire_radius: float  #: (m)

    @classmethod
    def from_tool(cls, tool: Tool) -> "LoopProfile":
        return cls(kind="round" if tool.profile == "round" else "rect", half_width=0.5 * tool.width,
                   depth=tool.depth, wire_radius=0.5 * tool.wire_diameter)

    def sdf(self, y: np.ndarray, z: np.ndarray) -> np.ndarray:
        """Signed distance (same shape as y) to the region enclosed by the wire's centre line, negative inside (m)."""
        return loop_region_sdf(self.kind == "round", self.half_width, self.depth, y, z)

    def corners(self) -> np.ndarray:
        """(8, 3) corners of the tool-frame box that holds the wire loop, wire included (m)."""
        r, hw, d = self.wire_radius, self.half_width, self.depth
        return np.array([[x, y, z] for x in (-r, r) for y in (-hw - r, hw + r) for z in (-r, d + r)])

    def swept(self, u0: np.ndarray, u1: np.ndarray, open_start: bool = False, open_end: bool = False) -> np.ndarray:
        """s (...) for tool-frame coordinates u0, u1 (..., 3) of points at the two ends of a sub-step (m).

        ``open_start`` / ``open_end``: the motion continues before / after this sub-step, so the
        loop plane there is no boundary of the swept region (see :meth:`swept_parts`).
        """
        return self.swept_parts(u0[..., 0], u0[..., 1], u0[..., 2], u1[..., 0], u1[..., 1], u1[..., 2],
                                open_start, open_end)

    def swept_parts(self, x0, y0, z0, x1, y1, z1, open_start: bool = False, open_end: bool = False) -> np.ndarray:
        """:meth:`swept` on the coordinates given one array each (same shape, float32 or float64);
        written with in-place operations, as it runs on every voxel near every sub-step.

        Along the motion, a point that crosses the loop plane in this sub-step is inside by
        its distance to the plane at the start or the end, but only where the motion begins or
        ends there: between two sub-steps of one continuous motion the plane is inside the
        swept region, so a point's depth is the loop profile's alone. (Taking the planes of
        every sub-step would cap the depth at half a sub-step: gouges would read too shallow.)
        Except for a point that moves within the plane (its motion in the tool frame less than
        PLANAR_SHARE along the facing axis): the plane only grazes it, and its depth is at most
        its distance to the plane at either end. (Otherwise a loop rocking on a bunny's ear, its
        plane sliding by microns across the surface, read as a gouge of 2.8 mm, the depth of the
        surface inside the loop's outline, where the wire went 0.1 mm deep.)
        """
        dx = x0 - x1
        if open_start and open_end:
            # a point moving (in the tool frame) within the loop plane only grazes it: the plane
            # it crosses is not inside the swept region, and this sub-step's slab bounds its depth
            in_plane = y1 - y0
            in_plane *= in_plane
            dz = z1 - z0
            dz *= dz
            in_plane += dz
            # dx^2 < share^2 (dx^2 + in_plane), squared lengths of the point's motion
            planar = dx * dx < in_plane * (PLANAR_SHARE ** 2 / (1.0 - PLANAR_SHARE ** 2))
        t = np.divide(x0, dx, out=np.full_like(x0, 0.5), where=np.abs(dx) > 1e-12)
        np.clip(t, 0.0, 1.0, out=t)
        y = y1 - y0
        y *= t
        y += y0
        z = z1 - z0
        z *= t
        z += z0
        s = self.sdf(y, z)
        ax0, ax1 = np.abs(x0), np.abs(x1)
        apart = np.minimum(ax0, ax1)                    # distance outside the slab, when not crossing
        crossing = (x0 >= 0) != (x1 > 0)
        if open_start and open_end:
            depth = np.where(planar, np.maximum(ax0, ax1), np.inf)
        elif open_start:
            depth = ax1
        elif open_end:
            depth = ax0
        else:
            depth = apart
        s_x = np.where(crossing, -depth, apart)
        np.maximum(s, s_x, out=s)
        s -= self.wire_radius
        return s


@dataclass
class SubSteps:
    """Tool motion cut into short sub-steps.

    start, end : (K, 4, 4) tool pose at the two ends of each sub-step (workpiece frame)
    segment : (K,) index i of the input pose pair (i, i + 1) each sub-step belongs to
    """

    start: np.ndarray
    end: np.ndarray
    segment: np.ndarray

    @property
    def breaks(self) -> np.ndarray:
        """(K,) bool: sub-step k does not continue the motion of sub-step k - 1."""
        g = self.segment
        if len(g) == 0:
            return np.zeros(0, dtype=bool)
        return np.r_[True, (g[1:] != g[:-1]) & (g[1:] != g[:-1] + 1)]


def substeps(poses: np.ndarray, breaks: np.ndarray, voxel: float, max_step: float, max_turn: float,
             reach: float, wire_radius: float = 0.5e-3, relevant: np.ndarray | None = None) -> SubSteps:
    """Cut the motion between consecutive poses into sub-steps (poses interpolated: positions
    linearly, rotations along the geodesic).

    A sub-step is short enough that (a) it moves at most ``max_step`` and turns at most
    ``max_turn``; (b) every loop point's path in the tool frame, an arc, stays within h / 2
    of its chord (the crossing test interpolates linearly): the chord error is about
    (reach theta^2 + 2 theta |d|) / 8 for turn theta and translation d; (c) a sideways drag
    of the wire in its own plane, which the crossing test sees only while a point is inside
    the wire's thickness, moves the loop at most h / 2 meanwhile.

    Parameters
    ----------
    poses : (N, 4, 4) tool poses in motion order
    breaks : (N,) bool, True where pose i does not continue the motion from pose i - 1
        (the start of a new path); no sub-steps are made across a break
    voxel : h (m)
    max_step : longest translation of a sub-step (m)
    max_turn : largest rotation of a sub-step (rad)
    reach : farthest point of the loop from the TCP (m)
    wire_radius : (m)
    relevant : optional (N - 1,) bool per pose pair; pairs that are not (far from the clay, see
        :func:`segments_near`) are kept as one sub-step whatever their motion
    """
    N = len(poses)
    if N < 2:
        e = np.zeros((0, 4, 4))
        return SubSteps(e, e.copy(), np.zeros(0, dtype=np.int64))
    seg = np.flatnonzero(~np.asarray(breaks, dtype=bool)[1:])
    A, Bp = poses[seg], poses[seg + 1]
    R0, R1 = A[:, :3, :3], Bp[:, :3, :3]
    delta = Bp[:, :3, 3] - A[:, :3, 3]
    rel = Rotation.from_matrix(np.einsum("kji,kjl->kil", R0, R1))
    rotvec = rel.as_rotvec()
    turn = np.linalg.norm(rotvec, axis=1)
    dist = np.linalg.norm(delta, axis=1)
    local = np.einsum("kji,kj->ki", R0, delta)           # translation in the start pose's tool frame
    sideways = np.linalg.norm(local[:, 1:], axis=1) * np.minimum(1.0, wire_radius / np.maximum(np.abs(local[:, 0]), 1e-12))
    bend = (reach * turn ** 2 + 2.0 * turn * dist) / 8.0
    n = np.maximum.reduce([
        np.ones(len(seg)),
        np.ceil(dist / max_step),
        np.ceil(turn / max_turn),
        np.ceil(np.sqrt(bend / (0.5 * voxel))),
        np.ceil(sideways / (0.5 * voxel)),
    ]).astype(np.int64)
    if relevant is not None:
        n = np.where(np.asarray(relevant, dtype=bool)[seg], n, 1)
    k = np.repeat(np.arange(len(seg)), n)
    j = np.arange(n.sum()) - np.repeat(np.cumsum(n) - n, n)
    t0, t1 = j / n[k], (j + 1) / n[k]

    def at(t):
        return pose_matrices(A[k, :3, 3] + t[:, None] * delta[k],
                             np.einsum("kij,kjl->kil", R0[k], Rotation.from_rotvec(rotvec[k] * t[:, None]).as_matrix()))

    return SubSteps(start=at(t0), end=at(t1), segment=seg[k])


@dataclass
class SweepResult:
    """What the sweep did, per sub-step.

    removed : (K,) int64 voxels of clay removed by each sub-step
    steps : the sub-steps
    """

    removed: np.ndarray
    steps: SubSteps

    def segment_removed(self, n_poses: int) -> np.ndarray:
        """(N - 1,) voxels removed between input poses i and i + 1."""
        return np.bincount(self.steps.segment, weights=self.removed, minlength=max(n_poses - 1, 0)).astype(np.int64)


def _band_table(grid: BrickGrid) -> np.ndarray:
    """Summed-volume table of band bricks: S[i, j, k] = band bricks in [0, i) x [0, j) x [0, k)."""
    band = (grid.index >= 0).astype(np.int64)
    S = np.zeros(tuple(s + 1 for s in band.shape), dtype=np.int64)
    S[1:, 1:, 1:] = band.cumsum(0).cumsum(1).cumsum(2)
    return S


def _box_count(S: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Band bricks in the inclusive brick ranges [lo, hi] (K, 3) via the table S."""
    a, b = lo, hi + 1
    out = np.zeros(len(lo), dtype=np.int64)
    for c in range(8):
        o = [(c >> 2) & 1, (c >> 1) & 1, c & 1]
        x = np.where(o[0], b[:, 0], a[:, 0])
        y = np.where(o[1], b[:, 1], a[:, 1])
        z = np.where(o[2], b[:, 2], a[:, 2])
        out += (-1) ** (3 - sum(o)) * S[x, y, z]
    return out


def sweep(grid: BrickGrid, profile, steps: SubSteps, near: float | None = None,
          tool_of_step: np.ndarray | None = None) -> SweepResult:
    """Remove the swept loop region of every sub-step from ``grid`` (in place, in order).

    Parameters
    ----------
    grid : the stock; ``grid.tool`` becomes the least s over all sub-steps where that is at
        most ``near`` (default: 1 mm or two voxels); farther values stay at or above ``near``
    profile : a :class:`LoopProfile`, or a list of them indexed by ``tool_of_step``
    steps : the sub-steps, in motion order
    tool_of_step : (K,) int, the profile of each sub-step (when ``profile`` is a list)

    Returns the voxels of clay each sub-step removed (its contact with the clay).
    """
    K = len(steps.segment)
    removed = np.zeros(K, dtype=np.int64)
    if K == 0 or grid.n_bricks == 0:
        return SweepResult(removed, steps)
    profiles = list(profile) if isinstance(profile, (list, tuple)) else [profile]
    which = np.zeros(K, dtype=np.int64) if tool_of_step is None else np.asarray(tool_of_step, dtype=np.int64)
    h, B = grid.voxel, grid.brick
    near = float(near if near is not None else max(1e-3, 2 * h))
    shape = np.asarray(grid.shape)
    box = np.stack([p.corners() for p in profiles])[which]                      # (K, 8, 3)
    ends = np.concatenate([np.einsum("kij,kmj->kmi", steps.start[:, :3, :3], box) + steps.start[:, None, :3, 3],
                           np.einsum("kij,kmj->kmi", steps.end[:, :3, :3], box) + steps.end[:, None, :3, 3]], axis=1)
    pad = h + near
    lo = np.floor((ends.min(axis=1) - pad - grid.origin) / h).astype(np.int64) // B
    hi = np.floor((ends.max(axis=1) + pad - grid.origin) / h).astype(np.int64) // B
    lo, hi = np.clip(lo, 0, shape - 1), np.clip(hi, 0, shape - 1)
    live = np.all(hi >= lo, axis=1)
    live[live] = _box_count(_band_table(grid), lo[live], hi[live]) > 0
    offsets = h * local_offsets(B).astype(np.float64)            # (B**3, 3)
    slack = grid.brick_radius + near + h
    brk = steps.breaks
    open_start = ~brk
    open_end = np.r_[~brk[1:], False]
    active = np.flatnonzero(live)
    log.info(f"sweep: {K} sub-steps, {len(active)} near the clay")
    for n_done, k in enumerate(active):
        if n_done % 5000 == 0 and n_done:
            log.progress(f"sweep: sub-step {n_done}/{len(active)}")
        prof = profiles[which[k]]
        ids = grid.index[lo[k, 0]:hi[k, 0] + 1, lo[k, 1]:hi[k, 1] + 1, lo[k, 2]:hi[k, 2] + 1].ravel()
        ids = ids[ids >= 0]
        R0, o0 = steps.start[k, :3, :3], steps.start[k, :3, 3]
        R1, o1 = steps.end[k, :3, :3], steps.end[k, :3, 3]
        c = grid.brick_centres(ids)
        sc = prof.swept((c - o0) @ R0, (c - o1) @ R1, open_start[k], open_end[k])
        ids = ids[sc <= slack]
        if len(ids) == 0:
            continue
        bo = grid.brick_origins(ids)
        a0, a1 = ((bo - o0) @ R0).astype(np.float32), ((bo - o1) @ R1).astype(np.float32)     # (n, 3)
        l0, l1 = (offsets @ R0).astype(np.float32), (offsets @ R1).astype(np.float32)          # (B**3, 3)
        s = prof.swept_parts(*(a[:, j, None] + l[None, :, j] for a, l in ((a0, l0), (a1, l1)) for j in range(3)),
                             open_start[k], open_end[k])
        old = grid.tool[ids]
        removed[k] = int(np.count_nonzero((s <= 0) & (old > 0) & (grid.stock[ids] < 0)))
        grid.tool[ids] = np.minimum(old, s)
    return SweepResult(removed, steps)


def segments_near(grid: BrickGrid, poses: np.ndarray, corners: np.ndarray, reach: float, pad: float) -> np.ndarray:
    """(N - 1,) bool: may the loop come within ``pad`` of a band brick between poses i and i + 1?

    Conservative: the box of the loop's corners (N, 8, 3, tool frame) at both poses, grown by
    the sagitta ``reach * (1 - cos(turn / 2))`` of the rotation between them and by ``pad``.
    """
    if len(poses) < 2 or grid.n_bricks == 0:
        return np.zeros(max(len(poses) - 1, 0), dtype=bool)
    W = np.einsum("nij,nmj->nmi", poses[:, :3, :3], corners) + poses[:, None, :3, 3]      # (N, 8, 3)
    lo = np.minimum(W[:-1].min(axis=1), W[1:].min(axis=1))
    hi = np.maximum(W[:-1].max(axis=1), W[1:].max(axis=1))
    rel = np.einsum("kji,kjl->kil", poses[:-1, :3, :3], poses[1:, :3, :3])
    turn = np.arccos(np.clip(0.5 * (np.trace(rel, axis1=1, axis2=2) - 1.0), -1.0, 1.0))
    grow = (reach * (1.0 - np.cos(0.5 * turn)) + pad)[:, None]
    h, B = grid.voxel, grid.brick
    shape = np.asarray(grid.shape)
    blo = np.clip(np.floor((lo - grow - grid.origin) / h).astype(np.int64) // B, 0, shape - 1)
    bhi = np.clip(np.floor((hi + grow - grid.origin) / h).astype(np.int64) // B, 0, shape - 1)
    out = np.all(bhi >= blo, axis=1)
    out[out] = _box_count(_band_table(grid), blo[out], bhi[out]) > 0
    return out


def thin_poses(poses: np.ndarray, keep: np.ndarray, step: float, turn: float) -> np.ndarray:
    """Indices of a subset of densely sampled poses (a timed trajectory) that still describes
    the motion: a pose is kept where the travelled length crosses a multiple of ``step`` (m)
    or the accumulated rotation a multiple of ``turn`` (rad), and wherever ``keep`` (N,) is True
    (path starts and ends, tool changes), and the last pose.
    """
    N = len(poses)
    if N <= 2:
        return np.arange(N)
    d = np.linalg.norm(np.diff(poses[:, :3, 3], axis=0), axis=1)
    rel = np.einsum("kji,kjl->kil", poses[:-1, :3, :3], poses[1:, :3, :3])
    ang = np.arccos(np.clip(0.5 * (np.trace(rel, axis1=1, axis2=2) - 1.0), -1.0, 1.0))
    s = np.floor(np.concatenate([[0.0], np.cumsum(d)]) / step)
    a = np.floor(np.concatenate([[0.0], np.cumsum(ang)]) / turn)
    k = np.asarray(keep, dtype=bool).copy()
    k[0] = k[-1] = True
    k[1:] |= (s[1:] != s[:-1]) | (a[1:] != a[:-1])
    k[:-1] |= np.asarray(keep, dtype=bool)[1:]        # the pose before a kept break ends the motion there
    return np.flatnonzero(k)
