"""Material removal: the region enclosed by the wire loop, swept between tool poses.

The loop lies in the tool's x = 0 plane and encloses the region of
:meth:`sculpt.robot.tool.Tool.loop_polygon` (y, z); the wire adds its radius all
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
through: the model overestimates the slab's depth there.
Where the motion along the facing axis starts, stops or turns back within
one continuing motion (a plunge in the loop's plane, then the cut; a loop
rocking against a surface), the unbounded depth along x would read a point
the plane crosses as deep as it lies inside the loop's outline, far deeper
than the wire went; :func:`remeasure_depth` takes its depth along x
instead as its extent along x over the motion before and after the sub-step
while it stays inside the loop's outline, read at the sub-steps' ends (a
neighbouring sub-step that moves it a voxel or more along x counts as a cut
going on).

Every sub-step touches only the band bricks in its bounding box whose
centre passes the same test with the brick radius as slack; a summed-volume
table of the band rejects sub-steps in the air at once.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from ..core import log
from ..robot.tool import Tool, loop_region_sdf, pose_matrices
from ..geometry.grid import CUBE_CORNERS, BrickGrid, local_offsets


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
        swept region, and the depth along x is taken here as unbounded (the loop profile's
        alone). (Taking the planes of every sub-step would cap the depth at half a sub-step:
        gouges would read too shallow.) That holds only where the point goes on along x, before
        and after, at least that far; :func:`sweep` re-measures, with :func:`remeasure_depth`,
        the points it deepens that read deeper than this sub-step's own extent along x, against
        the point's extent along x over the whole motion: exact along x, up to the sub-step ends
        it samples. That also covers a point the motion carries within the plane (a loop rocking
        against a surface, its plane sliding by microns across it): the unbounded reading would be
        the depth of the surface inside the loop's outline, the re-measured one is how far the
        wire went plus its radius.
        """
        dx = x0 - x1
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
            depth = np.inf                              # re-measured by sweep(), see remeasure_depth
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
    for o in CUBE_CORNERS:
        x = np.where(o[0], b[:, 0], a[:, 0])
        y = np.where(o[1], b[:, 1], a[:, 1])
        z = np.where(o[2], b[:, 2], a[:, 2])
        out += (-1) ** (3 - sum(o)) * S[x, y, z]
    return out


#: the most sub-steps :func:`_x_extent` scans on either side of a sub-step. A scan ends far sooner on
#: its own (at the reading's depth, the motion's break, or where the point leaves the loop's outline
#: or crosses back); this only bounds the cost of a point carried along inside the outline for a
#: long motion without moving along x (a long in-plane drag). A point still undecided there keeps
#: the unbounded reading: never shallower than the motion's real extent.
MAX_SCAN = 1024
#: sub-steps swept between two updates of the progress line (a clock read each: a few per second)
PROGRESS_EVERY = 500


def _x_extent(prof: LoopProfile, P: np.ndarray, sig: np.ndarray, ext: np.ndarray, cap: np.ndarray,
              poses: np.ndarray, js: np.ndarray, sign: float, cut_short: bool) -> np.ndarray:
    """Grow ``ext``, in place, to the points' extent along x on side ``sign * sig`` of the loop
    plane over the tool poses ``poses[js]`` (in scan order), while the point's (y, z) there stays
    inside the loop's outline and on that side; a point stops once it reaches ``cap``, or at the
    end of ``js``: the motion's end, or (``cut_short``) the scan's limit :data:`MAX_SCAN`, where a
    point still going becomes unbounded (inf). Returns ``ext``.

    P : (m, 3) points (workpiece frame, m); sig : (m,) +1 or -1, the side each point approaches
    the plane from; ext, cap : (m,) float64 (m); poses : (K, 4, 4) tool poses; js : (j,) int
    indices into poses. The poses go in blocks of 2, 4, ... 64 (one matrix product each): most
    scans end within a few poses.
    """
    alive = np.flatnonzero(ext < cap)
    b0, n = 0, 2
    while b0 < len(js) and len(alive):
        J = js[b0:b0 + n]
        R = poses[J, :3, :3]                                                          # (j, 3, 3)
        U = (P[alive] @ R.transpose(1, 0, 2).reshape(3, -1)).reshape(len(alive), len(J), 3)
        U -= np.einsum("jk,jkl->jl", poses[J, :3, 3], R)[None]                        # tool frame (a, j, 3)
        v = sign * sig[alive, None] * U[..., 0]
        ok = np.logical_and.accumulate((prof.sdf(U[..., 1], U[..., 2]) <= 0) & (v >= 0), axis=1)
        ext[alive] = np.maximum(ext[alive], np.where(ok, v, -np.inf).max(axis=1))
        alive = alive[ok[:, -1] & (ext[alive] < cap[alive])]
        b0, n = b0 + n, min(2 * n, 64)
    if cut_short:
        ext[alive] = np.inf                               # the scan's limit, not the motion's end
    return ext


def remeasure_depth(prof: LoopProfile, steps: SubSteps, k: int, first: int, last: int, bo: np.ndarray,
                    offsets: np.ndarray, a0: np.ndarray, l0: np.ndarray, a1: np.ndarray, l1: np.ndarray,
                    s: np.ndarray, old: np.ndarray, h: float) -> None:
    """Correct, in place, the readings ``s`` of sub-step k (inside one continuing motion, both
    ends open) where :meth:`LoopProfile.swept_parts` took the depth along x as unbounded but the
    motion along x starts, stops or turns back nearby (an in-plane plunge, then the cut).

    Only the voxels this sub-step deepens (s < old) that cross the plane and read deeper than the
    sub-step's own extent along x (s + r < -max(|x0|, |x1|)) are re-measured. Their depth along x
    is min(past, future): past, the largest sigma x the point had at the starts of the earlier
    sub-steps of the motion (``first`` .. k - 1) while its (y, z) stayed inside the loop's outline
    and on its approach side sigma; future, likewise -sigma x at the ends of the later ones
    (k + 1 .. ``last``). A scan stops at the reading's own depth (-s_loop: no deeper reading is
    possible), at the motion's bounds, or where the point leaves the outline or crosses back. A
    neighbouring sub-step that moves the point by a voxel or more along x (towards the plane
    before, away after) continues a real cut: that side stays unbounded without a scan.
    The new reading is max(-min(past, future), s_loop) - r.

    bo : (n, 3) brick origins (workpiece frame, m); offsets : (b, 3) voxel offsets in a brick (m);
    a0, a1 : (n, 3) float32 brick origins in the tool frame at the sub-step's start and end (m);
    l0, l1 : (b, 3) float32 offsets in those frames (m); s : (n, b) float32 readings (m, updated);
    old : (n, b) the field before this sub-step (m); h : voxel (m).
    """
    r = prof.wire_radius
    bi, vi = np.nonzero(s < old)
    x0 = a0[bi, 0] + l0[vi, 0]
    x1 = a1[bi, 0] + l1[vi, 0]
    sv = s[bi, vi]
    sel = ((x0 >= 0) != (x1 > 0)) & (sv + r < -np.maximum(np.abs(x0), np.abs(x1)))
    if not sel.any():
        return
    bi, vi, x0, x1 = bi[sel], vi[sel], x0[sel].astype(np.float64), x1[sel].astype(np.float64)
    P = bo[bi] + offsets[vi]
    sig = np.where(x0 >= 0, 1.0, -1.0)
    cap = -(sv[sel].astype(np.float64) + r)                       # -s_loop at the crossing
    past, fut = np.abs(x0), np.abs(x1)
    Rp, op = steps.start[k - 1, :3, :3], steps.start[k - 1, :3, 3]
    past[sig * ((P - op) @ Rp[:, 0]) - past >= h] = np.inf
    Rn, on = steps.end[k + 1, :3, :3], steps.end[k + 1, :3, 3]
    fut[-sig * ((P - on) @ Rn[:, 0]) - fut >= h] = np.inf
    past = _x_extent(prof, P, sig, past, cap, steps.start, np.arange(k - 1, max(first, k - MAX_SCAN) - 1, -1),
                     1.0, k - MAX_SCAN > first)
    fut = _x_extent(prof, P, sig, fut, np.minimum(cap, past), steps.end,
                    np.arange(k + 1, min(last, k + MAX_SCAN) + 1), -1.0, k + MAX_SCAN < last)
    s[bi, vi] = np.maximum(-np.minimum(past, fut), -cap) - r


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
    idx = np.arange(K)
    first = np.maximum.accumulate(np.where(brk, idx, 0))                          # first sub-step of k's motion
    last = np.minimum.accumulate(np.where(np.r_[brk[1:], True], idx, K - 1)[::-1])[::-1]    # and its last
    active = np.flatnonzero(live)
    log.info(f"sweep: {K} sub-steps, {len(active)} near the clay")
    bar = log.Progress("sweep", len(active))
    for n_done, k in enumerate(active):
        if n_done % PROGRESS_EVERY == 0 and n_done:
            bar.update(PROGRESS_EVERY, "sub-steps")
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
        if open_start[k] and open_end[k]:
            remeasure_depth(prof, steps, k, first[k], last[k], bo, offsets, a0, l0, a1, l1, s, old, h)
        removed[k] = int(np.count_nonzero((s <= 0) & (old > 0) & (grid.stock[ids] < 0)))
        grid.tool[ids] = np.minimum(old, s)
    bar.close()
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
