"""Tool frames along toolpaths: the facing / aligning / incline directions of
Section 4.4 (Fig. 10) and the curvature re-alignment of eq. 2 (Fig. 11).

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
towards aligning) before that conversion.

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

Curvature re-alignment (eq. 2): where the largest absolute principal
curvature at a path point exceeds ``threshold_per_m``, the facing direction is
replaced by the mean of the principal directions of the mesh vertices within
the sphere of radius ``r_near`` about the point (vertices facing away, i.e. on
the far side of a thin wall, are left out; the vertices are thinned to one
per cube of side r_near / 4, see :func:`direction_samples`). Principal
directions have no sign: each one is projected onto the point's tangent plane
and its sign aligned with the axis of the set (the leading eigenvector of their
second-moment tensor) before averaging. How well the set agrees is the
resultant length of the doubled angles (the axial mean resultant length:
1 where all directions agree, 0 for isotropic noise and for two equal
clusters at right angles, as where the largest and smallest curvature swap);
it must reach ``min_coherence``. (The length of the sign-aligned mean is no
such measure: it is 2/pi for isotropic axes and 0.71 for two orthogonal
clusters, so it passed both.) Where the two principal
curvatures are nearly equal in magnitude (an umbilic point: a sphere, where
every direction is principal and the estimated ones only echo the mesh) the
directions mean nothing: the point is not re-aligned unless the anisotropy
a = (|k_max| - |k_min|) / |k_max| reaches ``min_anisotropy``, and each sample
of eq. 2 is weighted by its own a (the plain 1/N mean where every sample is
well defined, as on a cylinder), so that samples near umbilics and near lines
where the two curvatures swap magnitude (a 90 deg switch of the "max"
direction) do not steer the tool.
The default principal direction is ``max`` (largest curvature magnitude): the
facing then runs across the bend, so the straight bottom blade (aligning,
perpendicular to facing) lies along the direction of least curvature, where a
straight edge of width w deviates least from the surface (sag w^2 k / 8); this
is the paper's "facing perpendicular to the averaged principal curvature
direction" read with the direction of least curvature. ``min`` swaps them.

Sign and size of the turn: the averaged axis is taken with the sign nearer
the path tangent (so it lies within 90 deg of the direction of travel), and
the turn towards it is capped by ``max_turn`` (default 45 deg) and tapers to 0
where the axis comes near perpendicular to the travel (:func:`capped_turn`):
a facing across the motion puts the loop plane along it, which only cuts a
slit (Section 5.2, orthogonal orientation, eq. 6). The turn therefore never
exceeds the cap, and it is a continuous function of the averaged axis (no
+-cap flip where the two signs are equally near). The turn is faded in and
out linearly over ``blend_mm`` of arc length outside each re-aligned stretch,
so the tool never snaps; gaps shorter than two blend lengths between
re-aligned stretches are bridged by interpolation. Per point the applied angle
(rad, positive from facing towards aligning, |angle| <= max_turn) and whether
any was applied are returned. Arc length does not wrap around closed paths: a
stretch at the seam fades out on both sides of it.

Roughing paths (Section 6.1; a path offset s > 0, the points on the level set
of the distance to the target at s, as init-paths' ``rough`` style makes them)
lie above the target, so the target's normal at the closest point (face/bary)
is not the surface the loop moves over: round a convex rim the layer is a
cylinder of radius s about it, whose normal turns with the path while the
interpolated target normal blends the two faces of the rim (up to 63 deg apart
on the head example). There the incline is the layer's normal (toolpaths
``normal``). Curvature re-alignment is not applied to them: eq. 2 fits the
straight blade to the finished surface, which a roughing layer is not (the
stock left on it takes up the blade's sag), and its principal directions would
be the target's at another place; their recorded curvature is the target's at
the closest point, for information only.

On finishing paths a turn rate can be set (the patch's ``max_frame_turn_deg_per_mm``, off by
default): the same limit, with the frames' turn bounded per unit of arc length instead of per
point. Where the relief's features are narrower than the loop (the blurred letter of the
g-relief example: the normal turns 35-60 deg from one 3 mm point to the next over a stroke's
ridge and at its foot) a frame that follows the normal swings the handle end by 10 cm between
two points, which no joint motion between them follows; the loop cannot follow such a feature
anyway, and the optimiser's surface matching (eq. 4) decides where the wire goes.

The layer's normal jumps at its concave creases (where two parts of the
target are equally near; up to 90 deg between neighbouring points on the
head's chin), and the path turns a corner there. On roughing paths the frames
are therefore limited to turn at most ``max_step`` (the patch's
``max_normal_turn_deg``, the turn init-paths keeps between consecutive points
by shortening the step where it can) from one point to the next, by
:func:`limit_frame_turns`: the frames are re-parametrised along their own
rotation path by cumulative turning angle, and that parameter is replaced by
its closest (max-norm) sequence that rises by at most ``max_step`` per point
(the mean of the largest such sequence below it and the smallest above), so a
jump is spread evenly over the points before and after it and less than half
of it is still missing at the crease itself (the tool stands near the
bisector there). A path whose frames turn by at most ``max_step`` everywhere
keeps them bit for bit, and so do the points beyond a jump's spread. The limit
acts on whole frames, so it also spreads the turn of the facing round a corner
of the path (which then leaves the path tangent by up to half the corner's
excess over the cap, a slightly wider swath for a roughing cut).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .geometry.curvature import Curvature, principal_curvatures
from .core.errors import UserError
from .geometry.surface import face_normals, vertex_normals

@dataclass(frozen=True)
class Realign:
    """Re-alignment settings of one patch, SI units (see the module docstring).

    The defaults equal those of design.v1.schema.json ``$defs.realign`` (tested);
    :meth:`from_config` takes defaults and bounds from the schema itself.
    """

    enabled: bool = True
    threshold_per_m: float = 40.0   #: 1/m
    r_near: float = 8e-3            #: m
    direction: str = "max"          #: "max" or "min"
    blend: float = 15e-3            #: m of arc length
    min_coherence: float = 0.5
    min_anisotropy: float = 0.3
    max_turn: float = np.pi / 4     #: rad, largest turn of the facing from the path tangent

    @classmethod
    def from_config(cls, cfg: dict | None, field_prefix: str = "realign") -> "Realign":
        """From a design.json ``realign`` object (millimetres), refusing values out of the schema's range."""
        from .core.artefacts import fill_defaults, load_schema

        root = load_schema("sculpt.design", 1)
        sch = root["$defs"]["realign"]
        props = sch["properties"]
        cfg = fill_defaults(dict(cfg or {}), sch, root)
        for key in sorted(cfg):
            if key not in props:
                raise UserError(f"unknown field (allowed: {', '.join(sorted(props))})", field=f"{field_prefix}.{key}")
        for key, p in props.items():
            v = cfg[key]
            if "enum" in p:
                if v not in p["enum"]:
                    raise UserError(f"expected one of {p['enum']}, found {v!r}", field=f"{field_prefix}.{key}")
                continue
            if p.get("type") == "boolean":
                if not isinstance(v, bool):
                    raise UserError(f"expected boolean, found {v!r}", field=f"{field_prefix}.{key}")
                continue
            ok = isinstance(v, (int, float)) and not isinstance(v, bool) and np.isfinite(v)
            ok = ok and not ("minimum" in p and v < p["minimum"])
            ok = ok and not ("exclusiveMinimum" in p and v <= p["exclusiveMinimum"])
            ok = ok and not ("maximum" in p and v > p["maximum"])
            if not ok:
                lo = (f"> {p['exclusiveMinimum']:g}" if "exclusiveMinimum" in p else f">= {p.get('minimum', 0):g}")
                raise UserError(f"expected a number {lo} and <= {p.get('maximum', np.inf):g}, found {v!r}",
                                field=f"{field_prefix}.{key}")
        return cls(enabled=cfg["enabled"], threshold_per_m=float(cfg["threshold_per_m"]),
                   r_near=float(cfg["r_near_mm"]) * 1e-3, direction=cfg["direction"],
                   blend=float(cfg["blend_mm"]) * 1e-3, min_coherence=float(cfg["min_coherence"]),
                   min_anisotropy=float(cfg["min_anisotropy"]),
                   max_turn=float(np.radians(cfg["max_turn_deg"])))


@dataclass
class Frames:
    """Result of :func:`tool_frames` for N path points."""

    position: np.ndarray        #: (N, 3) TCP positions (m)
    rotation: np.ndarray        #: (N, 3, 3) TCP rotations, columns facing, aligning, incline of the tool
    blade_rotation: np.ndarray  #: (N, 3, 3) blade frames on the surface (after lead/tilt)
    normal: np.ndarray          #: (N, 3) unit outward normal at each point
    tangent: np.ndarray         #: (N, 3) unit path tangent projected on the tangent plane (before re-alignment)
    realign_angle: np.ndarray   #: (N,) rad, rotation of the facing direction about the normal, |.| <= max_turn
    realigned: np.ndarray       #: (N,) bool, True where a non-zero re-alignment weight applies
    curvature: np.ndarray       #: (N,) largest absolute principal curvature at the point (1/m)
    turn_limited: np.ndarray | None = None  #: (N,) bool, frames moved by :func:`limit_frame_turns`


# ----------------------------------------------------------------------------- helpers


def _unit(v: np.ndarray, eps: float = 1e-12) -> tuple[np.ndarray, np.ndarray]:
    """Row-normalised copy of v (N, 3) and a mask of rows whose length exceeded eps."""
    n = np.linalg.norm(v, axis=-1)
    ok = n > eps
    return v / np.where(ok, n, 1.0)[..., None], ok


def _path_ids(path_offsets: np.ndarray) -> np.ndarray:
    """(N,) path index of every point."""
    counts = np.diff(path_offsets)
    return np.repeat(np.arange(len(counts)), counts)


def _check_offsets(path_offsets: np.ndarray, n: int) -> np.ndarray:
    off = np.asarray(path_offsets, dtype=np.int64)
    if off.ndim != 1 or len(off) < 1 or off[0] != 0 or off[-1] != n or np.any(np.diff(off) < 0):
        raise UserError(f"path offsets must rise from 0 to the number of points {n}", field="path_offsets")
    return off


def _fill_invalid(values: np.ndarray, ok: np.ndarray, path_offsets: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Replace rows of ``values`` where not ``ok`` by the nearest ok row of the same path
    (previous one preferred over the next); returns the values and the rows still undefined."""
    n = len(ok)
    pid = _path_ids(path_offsets)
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


# ----------------------------------------------------------------------------- normals, tangents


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
    n, ok = _unit(n, 1e-9)
    if not ok.all():
        fn, _ = face_normals(V, F[face[~ok]])
        n[~ok] = fn
    if hint is not None:
        flip = np.einsum("nd,nd->n", n, hint) < 0
        n[flip] *= -1.0
    return n


#: Consecutive points of a path closer than this fraction of the path's mean chord count as one
#: point for the tangent stencils (toolpaths can repeat a point, e.g. where a path is clipped).
DUPLICATE_CHORD = 1e-3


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
    off = _check_offsets(path_offsets, n)
    if n == 0:
        return np.zeros((0, 3)), np.zeros(0, dtype=bool)
    pid = _path_ids(off)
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
    return _unit(T, 1e-12)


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
    f, ok = _unit(f, 1e-6)
    ok &= tangent_ok
    projected = f.copy()
    if not ok.all():
        filled, none = _fill_invalid(f, ok, path_offsets)
        f = np.where(ok[:, None], f, filled)
        if none.any():
            ref = np.where((np.abs(nrm[none, 0]) < 0.9)[:, None], [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
            f[none] = ref
        f = f - np.einsum("nd,nd->n", f, nrm)[:, None] * nrm
        f, _ = _unit(f, 1e-12)
    return frames_from(f, nrm), projected


def frames_from(facing: np.ndarray, incline: np.ndarray) -> np.ndarray:
    """(N, 3, 3) right-handed rotations with columns facing, incline x facing, incline.

    ``facing`` must be unit and perpendicular to the unit ``incline``; the
    result is re-orthonormalised so every rotation is exact to rounding.
    """
    z, _ = _unit(incline)
    x = facing - np.einsum("nd,nd->n", facing, z)[:, None] * z
    x, _ = _unit(x)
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


# ----------------------------------------------------------------------------- re-alignment (eq. 2)


def _anisotropy(curv: Curvature) -> np.ndarray:
    """(V,) (|k_max| - |k_min|) / |k_max| in [0, 1]: 0 where the principal directions are undefined."""
    mag = curv.magnitude
    return np.where(mag > 0, (mag - np.abs(curv.k_min)) / np.where(mag > 0, mag, 1.0), 0.0)


def _point_curvature(curv: Curvature, F: np.ndarray, face: np.ndarray, bary: np.ndarray):
    """(N,) largest absolute principal curvature at path points and (N,) its anisotropy
    (see :func:`_anisotropy`), both interpolated barycentrically over the face's vertices."""
    mag = curv.magnitude
    aniso = _anisotropy(curv)
    tri = F[face]
    return np.einsum("nk,nk->n", bary, mag[tri]), np.einsum("nk,nk->n", bary, aniso[tri])


def direction_samples(V: np.ndarray, curv: Curvature, cell: float) -> np.ndarray:
    """Vertex ids (K,) whose principal directions are the samples of eq. 2: the vertices with an
    estimate, thinned to the first of each cube of side ``cell`` (m). Thinning makes the samples
    roughly uniform per area (a mean over raw vertices leans towards densely meshed parts) and
    keeps the cost of eq. 2 independent of the mesh resolution."""
    vid = np.flatnonzero(curv.valid)
    if cell > 0 and len(vid):
        key = np.floor(V[vid] / cell).astype(np.int64)
        _, first = np.unique(key, axis=0, return_index=True)
        vid = vid[np.sort(first)]
    return vid


def _principal_axis_angles(P: np.ndarray, R: np.ndarray, r_near: np.ndarray, use_max: np.ndarray,
                           V: np.ndarray, vn: np.ndarray, curv: Curvature):
    """Eq. 2 at points P (M, 3) with frames R (M, 3, 3): angle (M,) of the sign-aligned mean
    principal direction from the facing (rad, towards aligning), its coherence (M,) in [0, 1]
    (axial mean resultant length, see the module docstring)
    and the number N of directions averaged (M,)."""
    from scipy.spatial import cKDTree

    m = len(P)
    theta, coh, count = np.zeros(m), np.zeros(m), np.zeros(m, dtype=np.int64)
    if m == 0:
        return theta, coh, count
    vid = direction_samples(V, curv, 0.25 * float(r_near.min()))
    if len(vid) == 0:
        return theta, coh, count
    # single precision per pair: directions are averaged, 1e-7 is far below their own error
    f32 = np.float32
    pairs = cKDTree(P).sparse_distance_matrix(cKDTree(V[vid]), float(r_near.max()), output_type="ndarray")
    i, j = pairs["i"], pairs["j"]
    if np.ptp(r_near) > 0:
        keep = pairs["v"] <= r_near[i]
        i, j = i[keep], j[keep]
    del pairs
    nrm = R[:, :, 2].astype(f32)
    front = np.einsum("kd,kd->k", vn[vid].astype(f32)[j], nrm[i]) > 0.0    # not the far side of a thin wall
    i, j = i[front], j[front]
    if use_max.all() or not use_max.any():
        D = curv.direction("max" if use_max[0] else "min")[vid].astype(f32)[j]
    else:
        D = np.where(use_max[i][:, None], curv.d_max[vid].astype(f32)[j], curv.d_min[vid].astype(f32)[j])
    c = np.einsum("kd,kd->k", D, R[:, :, 0].astype(f32)[i])      # components along (facing, aligning)
    s = np.einsum("kd,kd->k", D, R[:, :, 1].astype(f32)[i])
    del D
    w = _anisotropy(curv)[vid].astype(f32)[j]
    ln = np.hypot(c, s)
    ok = (ln > 1e-6) & (w > 0)
    if not ok.all():
        i, c, s, ln, w = i[ok], c[ok], s[ok], ln[ok], w[ok]
    c /= ln
    s /= ln
    count = np.bincount(i, minlength=m)
    wsum = np.bincount(i, weights=w, minlength=m)
    # axis of the set: doubled-angle mean (leading eigenvector of the 2x2 second-moment tensor)
    c2 = np.bincount(i, weights=w * (c * c - s * s), minlength=m)
    s2 = np.bincount(i, weights=w * 2.0 * c * s, minlength=m)
    axis = 0.5 * np.arctan2(s2, c2)                   # in (-pi/2, pi/2]: the representative nearer the facing
    flip = c * np.cos(axis).astype(f32)[i] + s * np.sin(axis).astype(f32)[i] < 0.0
    c[flip] *= -1.0
    s[flip] *= -1.0
    mc = np.bincount(i, weights=w * c, minlength=m)
    ms = np.bincount(i, weights=w * s, minlength=m)
    theta = np.arctan2(ms, mc)
    coh = np.hypot(c2, s2) / np.where(wsum > 0, wsum, 1.0)
    return theta, coh, count


def capped_turn(theta: np.ndarray, cap: np.ndarray | float) -> np.ndarray:
    """Turn (N,) rad of the facing towards a principal axis at ``theta`` (N,) rad from it.

    ``theta`` is defined modulo pi (the axis has no sign): it is reduced to
    [-pi/2, pi/2), the sign of the axis nearer the facing. The turn follows it
    up to ``cap`` (0 <= cap <= pi/2) and falls linearly to 0 at +-pi/2:

        turn = sign(t) * min(|t|, cap, s * (pi/2 - |t|)),  s = max(1, cap / (pi/2 - cap)),

    so for caps up to 45 deg the turn is held at the cap until the axis is
    within the cap of perpendicular, and falls with slope 1 after. At +-pi/2
    both signs of the axis are equally near the facing and a facing across the
    motion would put the loop plane along it (a slit, Section 5.2, eq. 6); the
    taper makes the turn a continuous function of the axis there (0), where a
    plain clip would flip from +cap to -cap on noise. The turn never changes
    faster than ``s`` times the axis itself. ``cap = pi/2`` is eq. 2 unmodified.
    """
    t = np.mod(np.asarray(theta, dtype=np.float64) + 0.5 * np.pi, np.pi) - 0.5 * np.pi
    cap = np.broadcast_to(np.asarray(cap, dtype=np.float64), t.shape)
    a = np.abs(t)
    room = 0.5 * np.pi - cap
    with np.errstate(divide="ignore"):
        slope = np.where(room > 0, np.maximum(1.0, cap / np.where(room > 0, room, 1.0)), np.inf)
    fall = np.where(np.isinf(slope), np.where(a < 0.5 * np.pi, np.inf, 0.0), slope * (0.5 * np.pi - a))
    return np.sign(t) * np.minimum(np.minimum(a, cap), fall)


def realignment(points: np.ndarray, R: np.ndarray, point_curvature: np.ndarray, point_anisotropy: np.ndarray,
                path_offsets: np.ndarray,
                settings: list[Realign], path_setting: np.ndarray, V: np.ndarray, vn: np.ndarray,
                curv: Curvature) -> tuple[np.ndarray, np.ndarray]:
    """Rotation angle (N,) of the facing about the normal from eq. 2, blended, and the mask (N,) of
    points where it applies. ``settings`` lists distinct settings, ``path_setting`` (P,) indexes it."""
    n = len(points)
    angle = np.zeros(n)
    if n == 0:
        return angle, np.zeros(0, dtype=bool)
    pid = _path_ids(path_offsets)
    sid = np.asarray(path_setting, dtype=np.int64)[pid]
    enabled = np.array([s.enabled for s in settings])[sid]
    thr = np.array([s.threshold_per_m for s in settings])[sid]
    r_near = np.array([s.r_near for s in settings])[sid]
    blend = np.array([s.blend for s in settings])[sid]
    min_coh = np.array([s.min_coherence for s in settings])[sid]
    min_aniso = np.array([s.min_anisotropy for s in settings])[sid]
    max_turn = np.array([s.max_turn for s in settings])[sid]
    use_max = np.array([s.direction == "max" for s in settings])[sid]
    cand = np.flatnonzero(enabled & (point_curvature > thr) & (point_anisotropy >= min_aniso))
    if len(cand) == 0:
        return angle, np.zeros(n, dtype=bool)
    theta, coh, count = _principal_axis_angles(points[cand], R[cand], r_near[cand], use_max[cand], V, vn, curv)
    good = (count > 0) & (coh >= min_coh[cand])
    core = cand[good]
    theta = capped_turn(theta[good], max_turn[core])
    if len(core) == 0:
        return angle, np.zeros(n, dtype=bool)

    # arc length along the paths (continuing across path starts, which never interact below)
    chord = np.zeros(n)
    chord[1:] = np.linalg.norm(np.diff(points, axis=0), axis=1)
    start = path_offsets[:-1][pid]
    chord[np.arange(n) == start] = 0.0
    s = np.cumsum(chord)
    # core points interact (interpolation) when closer than two blend lengths; the fades of
    # different groups then never overlap, so every angle stays within the cap
    ramp = blend[core]
    pc = pid[core]
    new_group = np.concatenate([[True], (np.diff(s[core]) > ramp[1:] + ramp[:-1] + 1e-12) | (pc[1:] != pc[:-1])])
    group = np.cumsum(new_group) - 1
    gap = s[-1] + 2.0 * float(ramp.max()) + 1.0
    sg = s + pid * gap                                 # paths far apart on one axis
    sc = sg[core]

    # every point: the core points before and after it
    k_next = np.searchsorted(sc, sg, side="left")
    k_prev = k_next - 1
    has_prev = k_prev >= 0
    has_next = k_next < len(core)
    kp, kn = np.clip(k_prev, 0, len(core) - 1), np.clip(k_next, 0, len(core) - 1)
    d_prev = np.where(has_prev, sg - sc[kp], np.inf)
    d_next = np.where(has_next, sc[kn] - sg, np.inf)
    same = has_prev & has_next & (group[kp] == group[kn])

    def fade(k, d):
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(ramp[k] > 0, np.clip(1.0 - d / np.where(ramp[k] > 0, ramp[k], 1.0), 0.0, 1.0),
                            (d == 0).astype(float))

    w_prev, w_next = fade(kp, d_prev), fade(kn, d_next)
    with np.errstate(invalid="ignore", divide="ignore"):
        u = np.where(same, d_prev / np.maximum(d_prev + d_next, 1e-300), 0.0)
    # inside a group: interpolate between its core points; outside: the fading tails of the
    # stretches on either side add up (each one continuous and zero beyond its fade length)
    angle = np.where(same, (1 - u) * theta[kp] + u * theta[kn], w_prev * theta[kp] + w_next * theta[kn])
    angle[core] = theta
    realigned = same | (w_prev > 0) | (w_next > 0)
    realigned[core] = True
    return angle, realigned


def rotate_facing(R: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """Frames (N, 3, 3) turned about their incline axis by ``angle`` (N,) rad (facing towards aligning)."""
    ca, sa = np.cos(angle), np.sin(angle)
    f = ca[:, None] * R[:, :, 0] + sa[:, None] * R[:, :, 1]
    return frames_from(f, R[:, :, 2])


# ----------------------------------------------------------------------------- roughing layers

#: A point farther than this (m) from its closest point on the target (face/bary) lies on an offset
#: layer (the toolpaths' points on the target are on their faces to rounding, 1e-9 m by contract).
ON_TARGET = 1e-9


def path_layer_offsets(points: np.ndarray, face: np.ndarray, bary: np.ndarray, path_offsets: np.ndarray,
                       V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """(P,) largest distance (m) of a path's points from their closest target points ``face``/``bary``;
    0 for paths on the target (within :data:`ON_TARGET`) and for empty ones."""
    off = _check_offsets(path_offsets, len(points))
    foot = np.einsum("nk,nkd->nd", bary, V[F[face]])
    d = np.linalg.norm(points - foot, axis=1)
    out = np.zeros(len(off) - 1)
    np.maximum.at(out, _path_ids(off), d)
    return np.where(out > ON_TARGET, out, 0.0)


def lipschitz_midpoint(phi: np.ndarray, step: float, at: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The sequence closest to the non-decreasing ``phi`` (n,) in the max norm whose consecutive
    values differ by at most ``step``: the mean of the largest such sequence below it,
    min_j (phi_j + step |i - j|), and the smallest above it, max_j (phi_j - step |i - j|). Returns it
    and a mask (n,) of the entries that are ``phi`` itself (bit for bit), which is every entry where
    ``phi`` already rises by at most ``step`` on both sides. With positions ``at`` (n,) increasing
    (e.g. arc length), ``|i - j|`` is ``|at_i - at_j|``: a bound on the rate, ``step`` per unit."""
    phi = np.asarray(phi, dtype=np.float64)
    ramp = step * (np.arange(len(phi)) if at is None else np.asarray(at, dtype=np.float64))
    g = phi - ramp                 # phi non-decreasing: only j <= i can bind the min, only j >= i the max
    below = np.minimum.accumulate(g)
    above = np.maximum.accumulate(g[::-1])[::-1]
    same = (below == g) & (above == g)
    return np.where(same, phi, ramp + 0.5 * (below + above)), same


def limit_frame_turns(R: np.ndarray, path_offsets: np.ndarray, paths: np.ndarray,
                      max_step: np.ndarray | float, points: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Frames (N, 3, 3) of the paths ``paths`` (P,) bool turned so that consecutive frames of a path
    differ by at most ``max_step`` (scalar or (P,) rad, > 0) and a mask (N,) of the frames changed.
    With the path ``points`` (N, 3), ``max_step`` is a rate (rad per unit of arc length): two
    frames a step h apart then differ by at most ``max_step * h``.

    Each path's frames are a polyline on SO(3); phi (its cumulative rotation angle) is replaced by
    :func:`lipschitz_midpoint` and the frames by the polyline's point at that parameter (geodesic
    interpolation between the two frames around it), so the rotation between consecutive results
    is at most their difference of parameter (triangle inequality), i.e. ``max_step``. Frames whose
    parameter stays are returned bit for bit. Other paths are not touched.
    """
    from scipy.spatial.transform import Rotation

    off = _check_offsets(path_offsets, len(R))
    cap = np.broadcast_to(np.asarray(max_step, dtype=np.float64), (len(off) - 1,))
    out = R.copy()
    changed = np.zeros(len(R), dtype=bool)
    for k in np.flatnonzero(np.asarray(paths, dtype=bool)):
        a, b = int(off[k]), int(off[k + 1])
        if b - a < 2:
            continue
        Rk = R[a:b]
        rel = Rotation.from_matrix(np.swapaxes(Rk[:-1], 1, 2) @ Rk[1:]).as_rotvec()   # (n-1, 3)
        turn = np.linalg.norm(rel, axis=1)
        # the gap between consecutive frames: one step, or the arc length between their points
        h = np.ones(b - a - 1) if points is None else np.linalg.norm(np.diff(points[a:b], axis=0), axis=1)
        if np.all(turn <= cap[k] * h):
            continue
        at = np.concatenate([[0.0], np.cumsum(h)])
        phi = np.concatenate([[0.0], np.cumsum(turn)])
        psi, same = lipschitz_midpoint(phi, float(cap[k]), at)
        move = np.flatnonzero(~same)
        seg = np.clip(np.searchsorted(phi, psi[move], side="right") - 1, 0, len(turn) - 1)
        with np.errstate(invalid="ignore", divide="ignore"):
            frac = np.where(turn[seg] > 0, (psi[move] - phi[seg]) / np.where(turn[seg] > 0, turn[seg], 1.0), 0.0)
        frac = np.clip(frac, 0.0, 1.0)
        out[a + move] = Rk[seg] @ Rotation.from_rotvec(frac[:, None] * rel[seg]).as_matrix()
        changed[a + move] = True
    return out, changed


# ----------------------------------------------------------------------------- everything


def tool_frames(points: np.ndarray, face: np.ndarray, bary: np.ndarray, path_offsets: np.ndarray,
                V: np.ndarray, F: np.ndarray, *, normals: np.ndarray | None = None,
                blade_frames: np.ndarray | None = None, lead: np.ndarray | float = 0.0,
                tilt: np.ndarray | float = 0.0, realign: list[Realign] | Realign | None = None,
                path_setting: np.ndarray | None = None, curvature: Curvature | None = None,
                closed: np.ndarray | None = None, path_offset: np.ndarray | None = None,
                max_step: np.ndarray | float | None = None,
                max_turn_rate: np.ndarray | float | None = None) -> Frames:
    """TCP poses for every point of every path (Section 4.4).

    Parameters
    ----------
    points : (N, 3) path points on the surface (m), paths in cutting order
    face, bary : (N,), (N, 3) the face holding each point and its barycentric coordinates
    path_offsets : (P + 1,) points of path k are ``points[path_offsets[k]:path_offsets[k + 1]]``
    V, F : (n, 3), (m, 3) the mesh (m), outward winding
    normals : (N, 3) optional outward normals; on the target only their orientation is used (see
        :func:`interpolated_normals`); on roughing paths they are the layer's normals, the incline
        (required there)
    blade_frames : (P, 4, 4) blade frame in the tool frame per path (``Tool.blade_frame``);
        default the bottom blade (identity)
    lead, tilt : scalar or (P,) rad
    realign : one :class:`Realign` or a list of them indexed by ``path_setting`` (P,);
        default no re-alignment
    curvature : precomputed :func:`principal_curvatures` of (V, F), else computed here
        when re-alignment is enabled for some path
    closed : (P,) bool, paths that are closed loops (last point = first); their tangents wrap
    path_offset : (P,) m, height of each path above the target (toolpaths ``path_offset``); > 0 marks
        a roughing path (see the module docstring); default measured from the points
        (:func:`path_layer_offsets`)
    max_step : scalar or (P,) rad, largest turn between consecutive frames of a roughing path;
        default the design schema's ``max_normal_turn_deg``
    max_turn_rate : scalar or (P,) rad/m (inf: none), largest turn of the frames of a finishing
        path per unit of its length (see the module docstring); default none

    Returns
    -------
    :class:`Frames`; ``position``/``rotation`` are TCP poses ``P_blade @ inv(blade_frame)``.
    """
    points = np.asarray(points, dtype=np.float64)
    V = np.asarray(V, dtype=np.float64)
    F = np.asarray(F, dtype=np.int64)
    face = np.asarray(face, dtype=np.int64)
    bary = np.asarray(bary, dtype=np.float64)
    n = len(points)
    off = _check_offsets(path_offsets, n)
    n_paths = len(off) - 1
    pid = _path_ids(off)

    if path_offset is None:
        path_offset = path_layer_offsets(points, face, bary, off, V, F) if n else np.zeros(n_paths)
    rough_path = np.asarray(path_offset, dtype=np.float64) > 0
    rough = rough_path[pid]
    if rough.any() and normals is None:
        raise ValueError("roughing paths (path_offset > 0) need their layer normals")

    vn = vertex_normals(V, F)
    nrm = interpolated_normals(V, F, face, bary, hint=normals, vn=vn)
    if rough.any():
        nrm[rough], _ = _unit(np.asarray(normals, dtype=np.float64)[rough])
    T, t_ok = path_tangents(points, off, closed)
    R0, projected = surface_frames(nrm, T, t_ok, off)

    if realign is None:
        realign = [Realign(enabled=False)]
    if isinstance(realign, Realign):
        realign = [realign]
    path_setting = np.zeros(n_paths, dtype=np.int64) if path_setting is None else np.asarray(path_setting, np.int64)
    if rough_path.any():                                # no eq. 2 on roughing layers (module docstring)
        realign = list(realign) + [Realign(enabled=False)]
        path_setting = np.where(rough_path, len(realign) - 1, path_setting)
    need_curv = any(s.enabled for s in realign) or curvature is not None
    if curvature is None and need_curv and n:
        curvature = principal_curvatures(V, F)
    kappa, aniso = _point_curvature(curvature, F, face, bary) if curvature is not None and n else (np.zeros(n),) * 2
    if curvature is not None and n:
        angle, realigned = realignment(points, R0, kappa, aniso, off, realign, path_setting, V, vn, curvature)
    else:
        angle, realigned = np.zeros(n), np.zeros(n, dtype=bool)
    Rb = rotate_facing(R0, angle) if realigned.any() else R0
    limited = np.zeros(n, dtype=bool)
    if rough_path.any():
        if max_step is None:
            from .core.artefacts import schema_defaults

            max_step = np.radians(schema_defaults("sculpt.design", 1, "patch")["max_normal_turn_deg"])
        Rb, limited = limit_frame_turns(Rb, off, rough_path, max_step)
    if max_turn_rate is not None and n:
        rate = np.broadcast_to(np.asarray(max_turn_rate, dtype=np.float64), (n_paths,))
        finite = np.isfinite(rate) & ~rough_path
        if finite.any():
            Rb, lim_f = limit_frame_turns(Rb, off, finite, np.where(finite, rate, 1.0), points)
            limited |= lim_f

    lead_p = np.broadcast_to(np.asarray(lead, dtype=np.float64), (n_paths,))[pid]
    tilt_p = np.broadcast_to(np.asarray(tilt, dtype=np.float64), (n_paths,))[pid]
    Rb = lead_tilt(Rb, lead_p, tilt_p)

    if blade_frames is None:
        R_tool, p_tool = Rb, points.copy()
    else:
        B = np.asarray(blade_frames, dtype=np.float64)[pid]         # (N, 4, 4)
        BR = B[:, :3, :3]
        R_tool = Rb @ np.swapaxes(BR, 1, 2)
        p_tool = points - np.einsum("nij,nj->ni", R_tool, B[:, :3, 3])
    return Frames(position=p_tool, rotation=R_tool, blade_rotation=Rb, normal=nrm, tangent=projected,
                  realign_angle=angle, realigned=realigned, curvature=kappa, turn_limited=limited)
