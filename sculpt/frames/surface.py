"""Frames on the surface along toolpaths: normals, tangents, the facing / aligning / incline
directions of Section 4.4 (Fig. 10), and lead and tilt.

Frame convention (the one of :mod:`sculpt.robot.tool`): a rotation ``R`` (3, 3) has
the columns

- ``R[:, 0]`` **facing** x: the path tangent projected onto the tangent plane
  (the direction the loop moves in, normal of the loop plane);
- ``R[:, 1]`` **aligning** y = incline x facing: along the bottom blade;
- ``R[:, 2]`` **incline** z: the outward surface normal, interpolated
  barycentrically from the angle-weighted vertex normals.

Those are the frames of the *blade* that cuts (:meth:`Tool.blade_frame`):
for the bottom blade they are the TCP frames, for the side blade the tool is
placed so that its +y leg lies in the tangent plane (``P_tool = P_blade @
inv(blade_frame)``). Lead and tilt turn the blade frame about its aligning
axis (lead: incline towards facing) and then its facing axis (tilt: incline

On the target the incline is the interpolated normal itself, not smoothed along the path:
on the examples the large steps of the normal between path points (> 30 deg)
are mostly tight bends sampled coarsely (the Moebius rim, radius ~3 mm at 3 mm
steps, no mesh edge sharper than 18 deg), where a smoothed incline would tilt
the loop off the surface by 10-20 deg without reducing the largest frame
steps (path corners); the remedy there is a finer path step.

Tangents are derivatives of the quadratic through three neighbouring points
(chord-length parameter): centred inside a path and the same quadratic's end
derivative at the first and last points, second-order accurate everywhere, so
the end frames carry no one-sided kink. Where a tangent is undefined (a
single-point path, a tangent along the normal) the nearest defined one of the
same path is used.
"""

from __future__ import annotations

import numpy as np

from ..core.errors import UserError
from ..geometry.surface import face_normals, vertex_normals

#: Consecutive points of a path closer than this fraction of the path's mean chord count as one
#: point for the tangent stencils (toolpaths can repeat a point, e.g. where a path is clipped).
DUPLICATE_CHORD = 1e-3


def unit_rows(v: np.ndarray, eps: float = 1e-12) -> tuple[np.ndarray, np.ndarray]:
    """Row-normalised copy of v (N, 3) and a mask of rows whose length exceeded eps."""
    n = np.linalg.norm(v, axis=-1)
    ok = n > eps
    return v / np.where(ok, n, 1.0)[..., None], ok


def path_ids(path_offsets: np.ndarray) -> np.ndarray:
    """(N,) path index of every point."""
    counts = np.diff(path_offsets)
    return np.repeat(np.arange(len(counts)), counts)


def check_offsets(path_offsets: np.ndarray, n: int) -> np.ndarray:
    """``path_offsets`` (P + 1,) as int64, refused unless they rise from 0 to ``n``."""
    off = np.asarray(path_offsets, dtype=np.int64)
    if off.ndim != 1 or len(off) < 1 or off[0] != 0 or off[-1] != n or np.any(np.diff(off) < 0):
        raise UserError(f"path offsets must rise from 0 to the number of points {n}", field="path_offsets")
    return off


def _fill_invalid(values: np.ndarray, ok: np.ndarray, path_offsets: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Replace rows of ``values`` where not ``ok`` by the nearest ok row of the same path
    (previous one preferred over the next); returns the values and the rows still undefined."""
    n = len(ok)
    pid = path_ids(path_offsets)
    start = path_offsets[:-1][pid]
    end = path_offsets[1:][pid] - 1
    idx = np.arange(n)
    prev = np.maximum.accumulate(np.where(ok, idx, -1)) if n else idx
    nxt = (np.minimum.accumulate(np.where(ok, idx, n)[::-1])[::-1]) if n else idx
    has_prev = prev >= start
    has_next = (nxt <= end) & (nxt < n)
    use_prev = has_prev & (~has_next | (idx - prev <= nxt - idx))
    src = np.where(use_prev, prev, np.where(has_next, nxt, idx))
    out = values[np.clip(src, 0, max(n - 1, 0))]
    return out, ~(ok | has_prev | has_next)


def interpolated_normals(V: np.ndarray, F: np.ndarray, face: np.ndarray, bary: np.ndarray,
                         hint: np.ndarray | None = None, vn: np.ndarray | None = None) -> np.ndarray:
    """Unit outward normals (N, 3): barycentric interpolation of the angle-weighted vertex normals.

    ``hint`` (N, 3), e.g. the normals carried by toolpaths.npz, only fixes the
    orientation: an interpolated normal pointing against it is flipped. Where
    interpolation cancels out (a crease between opposite faces) the face normal
    is used.
    """
    vn = vertex_normals(V, F) if vn is None else vn
    tri = F[face]
    n = np.einsum("nk,nkd->nd", bary, vn[tri])
    n, ok = unit_rows(n, 1e-9)
    if not ok.all():
        fn, _ = face_normals(V, F[face[~ok]])
        n[~ok] = fn
    if hint is not None:
        flip = np.einsum("nd,nd->n", n, hint) < 0
        n[flip] *= -1.0
    return n


def path_tangents(points: np.ndarray, path_offsets: np.ndarray,
                  closed: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Unit tangents (N, 3) of polyline paths and a mask of where they are defined.

    The derivative of the quadratic (in chord length) through three
    neighbouring *distinct* points: centred at inner points, the end
    derivative of the first / last three points at the ends; a two-point path
    uses its chord. A closed path (``closed`` (P,) bool; its last point
    repeats its first) wraps around instead, so its seam is centred like any
    other point.

    Repeated points (a chord shorter than ``DUPLICATE_CHORD`` times the path's
    mean chord, or 1e-12 m) are merged with the point before them for the
    stencil and get its tangent: a zero chord would divide by zero in the
    quadratic's weights, and a chord far below the point spacing only carries
    the rounding of the points, not the path's direction.
    """
    P = np.asarray(points, dtype=np.float64)
    n = len(P)
    off = check_offsets(path_offsets, n)
    if n == 0:
        return np.zeros((0, 3)), np.zeros(0, dtype=bool)
    pid = path_ids(off)
    chord = np.zeros(n)
    chord[1:] = np.linalg.norm(np.diff(P, axis=0), axis=1)
    first = np.arange(n) == off[:-1][pid]
    chord[first] = 0.0
    counts = np.diff(off)
    mean_chord = np.bincount(pid, weights=chord, minlength=len(counts)) / np.maximum(counts - 1, 1)
    keep = first | (chord > np.maximum(DUPLICATE_CHORD * mean_chord[pid], 1e-12))
    if keep.all():
        return _distinct_tangents(P, off, pid, closed)
    kept_counts = np.bincount(pid[keep], minlength=len(counts))
    off_kept = np.concatenate([[0], np.cumsum(kept_counts)]).astype(np.int64)
    T, ok = _distinct_tangents(P[keep], off_kept, pid[keep], closed)
    rep = np.cumsum(keep) - 1                           # each point's kept representative
    return T[rep], ok[rep]


#: Gaussian weights farther than this many sigmas along the path are dropped.
SMOOTHING_REACH = 3.0


def smooth_tangents(points: np.ndarray, tangents: np.ndarray, tangent_ok: np.ndarray, path_offsets: np.ndarray,
                    sigma: np.ndarray | float, closed: np.ndarray | None = None) -> np.ndarray:
    """Path tangents (N, 3) averaged along each path, with Gaussian weights of width ``sigma``
    (scalar or (P,), m; 0: the path keeps its own) in arc length, and normalised.

    Why: the facing of the tool frame is the tangent, and the wrist turns the tool with it. An
    isoline of a field that is linear per face turns at every edge it crosses; at the path's step
    those corners come irregularly, and the facing they give swings the wrist to and fro faster than
    its acceleration allows at the cut speed (the corners of a 3 mm isoline on a coarse mesh
    differ by 20 deg and more from step to step). Averaged over a few steps the facing keeps the
    path's own turn and loses the corners. On an open path the width narrows to 0 at its ends
    (the window, ``SMOOTHING_REACH`` widths either side, never passes an end), so the ends keep
    their own tangents. ``tangent_ok`` (N,) marks the tangents to average (the
    others get the average of their neighbours, or stay as they are without any); a closed path
    (``closed`` (P,) bool, its last point its first) averages across its seam."""
    P = np.asarray(points, dtype=np.float64)
    T = np.asarray(tangents, dtype=np.float64)
    out = T.copy()
    off = check_offsets(path_offsets, len(P))
    n_paths = len(off) - 1
    sig = np.broadcast_to(np.asarray(sigma, dtype=np.float64), (n_paths,))
    closed = np.zeros(n_paths, dtype=bool) if closed is None else np.asarray(closed, dtype=bool)
    w_ok = np.asarray(tangent_ok, dtype=np.float64)
    for k in np.flatnonzero(sig > 0):
        a, b = off[k], off[k + 1]
        if b - a < 3:
            continue
        s = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(P[a:b], axis=0), axis=1))]
        gap = np.abs(s[:, None] - s[None, :])
        if closed[k]:
            gap = np.minimum(gap, s[-1] - gap)
            width = np.full(b - a, sig[k])
        else:
            # narrower towards the ends, none at them: each window stays symmetric about its point
            # and inside the path, and the end keeps its own tangent, the one the lead-in and the
            # lead-out join the cut along
            width = np.minimum(sig[k], np.minimum(s, s[-1] - s) / SMOOTHING_REACH)
        width = np.maximum(width, 1e-12)[:, None]
        W = np.exp(-0.5 * (gap / width) ** 2) * (gap <= SMOOTHING_REACH * width) * w_ok[None, a:b]
        if closed[k]:
            W[:, -1] = 0.0                      # the seam's point once, not twice
        avg, ok = unit_rows(W @ T[a:b], 1e-9)
        out[a:b] = np.where(ok[:, None], avg, T[a:b])
        if closed[k]:
            out[b - 1] = out[a]
    return out


def _distinct_tangents(P: np.ndarray, off: np.ndarray, pid: np.ndarray,
                       closed: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    """:func:`path_tangents` of paths whose consecutive points are distinct."""
    n = len(P)
    start, end = off[:-1][pid], off[1:][pid] - 1
    length = end - start + 1
    idx = np.arange(n)
    b = np.clip(idx, start + 1, end - 1)                # stencil centre
    a, c = b - 1, b + 1
    if closed is not None:
        wrap = np.asarray(closed, dtype=bool)[pid] & (length >= 4)
        wrap &= np.all(np.abs(P[start] - P[end]) <= 1e-12 * (1.0 + np.abs(P[start])), axis=1)
        b = np.where(wrap, idx, b)
        a = np.where(wrap, np.where(idx == start, end - 1, idx - 1), a)
        c = np.where(wrap, np.where(idx == end, start + 1, idx + 1), c)
    three = length >= 3
    T = np.zeros((n, 3))
    if three.any():
        i, ia, ib, ic = idx[three], a[three], b[three], c[three]
        # local chord-length parameters: a at -h1, b at 0, c at h2; evaluated at the point itself
        h1 = np.linalg.norm(P[ib] - P[ia], axis=1)
        h2 = np.linalg.norm(P[ic] - P[ib], axis=1)
        se = np.where(i == ia, -h1, np.where(i == ic, h2, 0.0))
        sa, sc = -h1, h2                                # h1, h2 > 0: the points are distinct
        wa = (2 * se - sc) / (sa * (sa - sc))
        wb = (2 * se - sa - sc) / (sa * sc)
        wc = (2 * se - sa) / ((sc - sa) * sc)
        T[three] = wa[:, None] * P[ia] + wb[:, None] * P[ib] + wc[:, None] * P[ic]
    two = length == 2
    if two.any():
        T[two] = P[end[two]] - P[start[two]]
    return unit_rows(T, 1e-12)


def surface_frames(normals: np.ndarray, tangents: np.ndarray, tangent_ok: np.ndarray,
                   path_offsets: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rotations (N, 3, 3) [facing, aligning, incline] from normals and path tangents.

    The facing is the tangent projected onto the tangent plane; where that is
    undefined the nearest defined facing of the path is projected instead, and
    for a path with none at all the world x (or y) axis. Returns the rotations
    and the projected facing (N, 3) before any fallback replaced it.
    """
    nrm = normals
    f = tangents - np.einsum("nd,nd->n", tangents, nrm)[:, None] * nrm
    f, ok = unit_rows(f, 1e-6)
    ok &= tangent_ok
    projected = f.copy()
    if not ok.all():
        filled, none = _fill_invalid(f, ok, path_offsets)
        f = np.where(ok[:, None], f, filled)
        if none.any():
            ref = np.where((np.abs(nrm[none, 0]) < 0.9)[:, None], [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
            f[none] = ref
        f = f - np.einsum("nd,nd->n", f, nrm)[:, None] * nrm
        f, _ = unit_rows(f, 1e-12)
    return frames_from(f, nrm), projected


def frames_from(facing: np.ndarray, incline: np.ndarray) -> np.ndarray:
    """(N, 3, 3) right-handed rotations with columns facing, incline x facing, incline.

    ``facing`` must be unit and perpendicular to the unit ``incline``; the
    result is re-orthonormalised so every rotation is exact to rounding.
    """
    z, _ = unit_rows(incline)
    x = facing - np.einsum("nd,nd->n", facing, z)[:, None] * z
    x, _ = unit_rows(x)
    y = np.cross(z, x)
    return np.stack([x, y, z], axis=2)


def lead_tilt(R: np.ndarray, lead: np.ndarray, tilt: np.ndarray) -> np.ndarray:
    """Turn frames (N, 3, 3) by ``lead`` (N,) rad about their aligning axis (incline towards facing),
    then by ``tilt`` (N,) rad about their facing axis (incline towards aligning)."""
    lead = np.broadcast_to(np.asarray(lead, dtype=np.float64), R.shape[:1])
    tilt = np.broadcast_to(np.asarray(tilt, dtype=np.float64), R.shape[:1])
    if not (np.any(lead) or np.any(tilt)):
        return R
    cl, sl, ct, st = np.cos(lead), np.sin(lead), np.cos(tilt), np.sin(tilt)
    z0, o1 = np.zeros_like(cl), np.ones_like(cl)
    Ry = np.stack([np.stack([cl, z0, sl], -1), np.stack([z0, o1, z0], -1), np.stack([-sl, z0, cl], -1)], 1)
    # Rx(-tilt): z -> (0, sin tilt, cos tilt)
    Rx = np.stack([np.stack([o1, z0, z0], -1), np.stack([z0, ct, st], -1), np.stack([z0, -st, ct], -1)], 1)
    return R @ Ry @ Rx
