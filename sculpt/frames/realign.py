"""Curvature re-alignment of the facing direction (eq. 2, Fig. 11).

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
clusters, so it would pass both.) Where the two principal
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

Every numeric field of :class:`Realign` takes its default and bounds from
design.v1.schema.json ``$defs.realign``: each realign setting in a design has
a range there, and every value read here is one the schema allows.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from ..core.artefacts import fill_defaults, load_schema, schema_defaults
from ..core.config import DESIGN
from ..core.errors import UserError
from ..geometry.curvature import Curvature
from .surface import frames_from, path_ids

_DEFAULTS = schema_defaults(DESIGN, 1, "realign")


@dataclass(frozen=True)
class Realign:
    """Re-alignment settings of one patch, SI units (see the module docstring).

    The defaults are those of design.v1.schema.json ``$defs.realign``;
    :meth:`from_config` takes defaults and bounds from the schema too.
    """

    enabled: bool = _DEFAULTS["enabled"]
    threshold_per_m: float = float(_DEFAULTS["threshold_per_m"])    #: 1/m
    r_near: float = float(_DEFAULTS["r_near_mm"]) * 1e-3            #: m
    direction: str = _DEFAULTS["direction"]                          #: "max" or "min"
    blend: float = float(_DEFAULTS["blend_mm"]) * 1e-3              #: m of arc length
    min_coherence: float = float(_DEFAULTS["min_coherence"])
    min_anisotropy: float = float(_DEFAULTS["min_anisotropy"])
    max_turn: float = float(np.radians(_DEFAULTS["max_turn_deg"]))   #: rad, largest turn of the facing from the path tangent

    @classmethod
    def from_config(cls, cfg: dict | None, field_prefix: str = "realign") -> "Realign":
        """From a design.json ``realign`` object (millimetres), refusing values out of the schema's range."""
        root = load_schema(DESIGN, 1)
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
                lo = f"> {p['exclusiveMinimum']:g}" if "exclusiveMinimum" in p else f">= {p['minimum']:g}"
                raise UserError(f"expected a number {lo} and <= {p['maximum']:g}, found {v!r}",
                                field=f"{field_prefix}.{key}")
        return cls(enabled=cfg["enabled"], threshold_per_m=float(cfg["threshold_per_m"]),
                   r_near=float(cfg["r_near_mm"]) * 1e-3, direction=cfg["direction"],
                   blend=float(cfg["blend_mm"]) * 1e-3, min_coherence=float(cfg["min_coherence"]),
                   min_anisotropy=float(cfg["min_anisotropy"]),
                   max_turn=float(np.radians(cfg["max_turn_deg"])))


def _anisotropy(curv: Curvature) -> np.ndarray:
    """(V,) (|k_max| - |k_min|) / |k_max| in [0, 1]: 0 where the principal directions are undefined."""
    mag = curv.magnitude
    return np.where(mag > 0, (mag - np.abs(curv.k_min)) / np.where(mag > 0, mag, 1.0), 0.0)


def point_curvature(curv: Curvature, F: np.ndarray, face: np.ndarray, bary: np.ndarray):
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
    pid = path_ids(path_offsets)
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
