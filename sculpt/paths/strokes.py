"""Short strokes on a patch: Poisson-disk centres, stroke directions, geodesic-straight strokes
(the stipple and short-stroke styles of Section 7.1, Table 2).

Strokes are *geodesic-straight*: straightest geodesics walked face by face
from the centre both ways (:mod:`.trace`), exactly ``ratio * width`` of arc
length, sliding back inside where the patch boundary stops one end. A
tangent-plane chord projected onto the surface by closest point would jump
across concave or folded regions to another part of the surface and pile
points up where it leaves the patch.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from ..geometry.mesh import apply_transform
from .coverage import sample_surface
from .defaults import DEFAULT_MAX_TURN, DEFAULT_STEP
from .isolines import Curve, Path, resample
from .laplacian import face_gradient
from .patch import PatchMesh, PatchPaths
from .trace import Walk, trace

#: Candidates per disk of the Poisson radius: enough that the greedy set is maximal for practical
#: purposes (gaps at most about two radii).
CANDIDATES_PER_DISK = 12.0
#: Bounds on the number of candidates: a few on a tiny patch, and a memory cap on a huge one.
MIN_CANDIDATES, MAX_CANDIDATES = 16, 2_000_000
#: A stroke shorter than this fraction of its length (the patch leaves no room for it) is dropped.
MIN_STROKE_FRACTION = 0.5


def poisson_disk(V: np.ndarray, F: np.ndarray, radius: float, seed: int = 0,
                 density: float = CANDIDATES_PER_DISK):
    """Points on the surface no two closer than ``radius`` (m, straight-line): (points, face, bary).

    Dart throwing on area-uniform candidates (``density`` per disk of the
    radius), accepted greedily in random order: a candidate is kept unless
    a kept one lies within the radius. The result is maximal for the
    candidate set, so gaps are at most about 2 radii.
    """
    rng = np.random.default_rng(seed)
    P = np.asarray(V, dtype=np.float64)[F]
    area = 0.5 * np.linalg.norm(np.cross(P[:, 1] - P[:, 0], P[:, 2] - P[:, 0]), axis=1).sum()
    n = int(min(MAX_CANDIDATES, max(MIN_CANDIDATES, np.ceil(density * area / (np.pi * radius ** 2)))))
    pts, face, bary = sample_surface(V, F, n, rng)
    pairs = cKDTree(pts).query_pairs(radius, output_type="ndarray")
    # neighbour lists (CSR) of the candidate graph
    both = np.concatenate([pairs, pairs[:, ::-1]]) if len(pairs) else np.zeros((0, 2), dtype=np.int64)
    order = np.argsort(both[:, 0], kind="stable")
    both = both[order]
    offs = np.searchsorted(both[:, 0], np.arange(n + 1))
    nb = both[:, 1].tolist()
    offs_l = offs.tolist()
    blocked = np.zeros(n, dtype=bool)
    keep = []
    for i in range(n):  # candidates are already in random order
        if blocked[i]:
            continue
        keep.append(i)
        blocked[nb[offs_l[i]:offs_l[i + 1]]] = True
    keep = np.array(keep, dtype=np.int64)
    return pts[keep], face[keep], bary[keep]


def alignment_directions(patch: PatchMesh, face: np.ndarray, bary: np.ndarray, kind: str,
                         center: np.ndarray | None = None) -> np.ndarray:
    """Unit tangent directions (k, 3) of an alignment map at surface points.

    ``field``: along the harmonic isolines (normal x grad z); ``contour``:
    along lines of equal boundary distance (normal x grad d); ``radial``:
    away from ``center`` (default: the patch's area centroid), projected into
    the tangent plane. Where a map vanishes the field direction is used.
    """
    normals = patch.point_normals(face, bary)
    if kind in ("field", "contour"):
        f = patch.field if kind == "field" else patch.boundary_distance
        g = face_gradient(patch.V, patch.F, f)[face]
        d = np.cross(normals, g)
    elif kind == "radial":
        pts = np.einsum("ij,ijk->ik", bary, patch.V[patch.F[face]])
        if center is None:
            P = patch.V[patch.F]
            a = 0.5 * np.linalg.norm(np.cross(P[:, 1] - P[:, 0], P[:, 2] - P[:, 0]), axis=1)
            center = (P.mean(axis=1) * a[:, None]).sum(axis=0) / a.sum()
        r = pts - np.asarray(center, dtype=np.float64)
        d = r - np.einsum("ij,ij->i", r, normals)[:, None] * normals
    else:
        raise ValueError(f"unknown alignment {kind!r}")
    norm = np.linalg.norm(d, axis=1)
    bad = norm < 1e-12
    if bad.any() and kind != "field":
        d[bad] = alignment_directions(patch, face[bad], bary[bad], "field")
        norm[bad] = 1.0
    return d / np.maximum(norm, 1e-300)[:, None]


def random_directions(normals: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Uniformly random unit tangent directions (k, 3) at points with the given normals."""
    a = np.where(np.abs(normals[:, :1]) < 0.9, np.array([[1.0, 0, 0]]), np.array([[0, 1.0, 0]]))
    e1 = np.cross(normals, a)
    e1 /= np.linalg.norm(e1, axis=1)[:, None]
    e2 = np.cross(normals, e1)
    th = rng.random(len(normals)) * 2 * np.pi
    return np.cos(th)[:, None] * e1 + np.sin(th)[:, None] * e2


def straight_strokes(patch: PatchMesh, centres_face: np.ndarray, centres_bary: np.ndarray,
                     directions: np.ndarray, length: float, step: float,
                     max_turn: float = DEFAULT_MAX_TURN) -> tuple[list[Path], np.ndarray]:
    """Geodesic-straight strokes of arc length ``length`` (m) through surface points along ``directions``.

    From each centre (face (k,), bary (k, 3)) a straightest geodesic
    (:func:`.trace.trace`) is walked ``length / 2`` forwards and backwards;
    where the patch boundary stops one half, the other walks on by what was
    missing, so a stroke slides back inside the patch instead of being cut
    (only a patch narrower than the stroke shortens it). The walked pieces
    are resampled like isolines (:func:`.isolines.resample`: at most
    ``step`` apart, finer where the normal turns fast); ``value`` is the
    arc-length fraction along the stroke (0 to 1).

    Returns the strokes and their walked arc lengths (k,) (m).
    """
    k = len(centres_face)
    if k == 0:
        return [], np.zeros(0)
    adj = patch.adjacency
    half = np.full(2 * k, 0.5 * float(length))
    face2 = np.concatenate([centres_face, centres_face])
    bary2 = np.concatenate([centres_bary, centres_bary])
    dir2 = np.concatenate([directions, -directions])
    w1 = trace(patch.V, patch.F, adj, face2, bary2, dir2, half)
    # the half that was not stopped walks on by what the other half missed
    miss = w1.short.reshape(2, k)[::-1].ravel()
    more = np.flatnonzero((miss > 0) & (w1.short == 0))
    walks = [w1]
    if len(more):
        w2 = trace(patch.V, patch.F, adj, w1.face[more], w1.bary[more], w1.direction[more], miss[more],
                   entry=w1.entry[more])
        walks.append(Walk(more[w2.seg_walker], w2.seg_face, w2.seg_bary, w2.face, w2.bary, w2.direction,
                          w2.entry, w2.short))
    sw = np.concatenate([w.seg_walker for w in walks])
    sf = np.concatenate([w.seg_face for w in walks])
    sb = np.concatenate([w.seg_bary for w in walks])
    order = np.argsort(sw, kind="stable")            # per walker: first walk, then its continuation
    sw, sf, sb = sw[order], sf[order], sb[order]
    bounds = np.searchsorted(sw, np.arange(2 * k + 1))
    walked = half - w1.short
    if len(more):
        walked[more] += miss[more] - walks[1].short
    walked = walked.reshape(2, k).sum(axis=0)
    normals = (patch.F, patch.normals)
    out = []
    for i in range(k):
        fw, bw = slice(bounds[i], bounds[i + 1]), slice(bounds[k + i], bounds[k + i + 1])
        # backward half reversed (pieces in reverse, their ends swapped), then the forward half
        faces = np.concatenate([sf[bw][::-1], sf[fw]])
        bar = np.concatenate([sb[bw][::-1, ::-1], sb[fw]])
        if len(faces) == 0:
            faces, bar = centres_face[i:i + 1], np.stack([centres_bary[i], centres_bary[i]])[None]
        ends = np.einsum("sej,sjk->sek", bar, patch.V[patch.F[faces]])
        pts = np.concatenate([ends[:, 0], ends[-1:, 1]])
        p = resample(Curve(pts, faces, bar, False, 0.0), step, normals, max_turn)
        s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(p.points, axis=0), axis=1))])
        p.value = s / max(s[-1], 1e-300)
        out.append(p)
    return out, walked


def tour(centres: np.ndarray, start_value: np.ndarray) -> np.ndarray:
    """Greedy nearest-neighbour order (k,) of stroke centres, from the one with the smallest ``start_value``."""
    k = len(centres)
    if k == 0:
        return np.zeros(0, dtype=np.int64)
    left = np.ones(k, dtype=bool)
    cur = int(np.argmin(start_value))
    order = [cur]
    left[cur] = False
    for _ in range(k - 1):
        d = np.linalg.norm(centres - centres[cur], axis=1)
        d[~left] = np.inf
        cur = int(np.argmin(d))
        order.append(cur)
        left[cur] = False
    return np.array(order, dtype=np.int64)


def strokes(patch: PatchMesh, width: float, ratio: float, spacing: float | None, direction: str,
            align: str, center=None, seed: int = 0, step: float = DEFAULT_STEP,
            max_turn: float = DEFAULT_MAX_TURN,
            min_fraction: float = MIN_STROKE_FRACTION) -> PatchPaths:
    """Stipple or short strokes: Poisson-disk centres, geodesic-straight strokes of ``ratio * width``.

    direction ``random`` or ``aligned`` (with alignment map ``align``). Cut
    in a greedy nearest-neighbour tour starting at the smallest field value.
    A stroke the patch leaves no room for (shorter than ``min_fraction`` of
    its length, in a patch narrower than the stroke) is dropped and counted
    in ``info["dropped_paths"]``.
    """
    radius = width if spacing is None else spacing
    length = ratio * width
    rng = np.random.default_rng(seed)
    c, face, bary = poisson_disk(patch.V, patch.F, radius, seed=int(rng.integers(2 ** 31)))
    if direction == "random":
        d = random_directions(patch.point_normals(face, bary), rng)
    else:
        d = alignment_directions(patch, face, bary, align, center)
    zc = np.einsum("ij,ij->i", bary, patch.field[patch.F[face]])
    order = tour(c, zc)
    paths, walked = straight_strokes(patch, face[order], bary[order], d[order], length, step, max_turn)
    keep = walked >= min_fraction * length
    paths = [p for p, k in zip(paths, keep) if k]
    ratios = np.array([p.length / width for p in paths])
    return PatchPaths(paths, np.zeros(len(paths)), np.arange(len(paths), dtype=np.int64), None, ratios,
                      info={"centres": int(len(order)), "radius_m": radius, "dropped_paths": int((~keep).sum())})


def centre_spacing(spacing_mm: float | None, width: float, min_overlap: float) -> float:
    """Poisson-disk radius (m) of stroke centres: ``spacing_mm``, or by default ``(1 - min_overlap)``
    tool widths, which leaves no uncut gaps between strokes."""
    return (1.0 - min_overlap) * width if spacing_mm is None else spacing_mm * 1e-3


def workpiece_centre(center, mesh_to_workpiece: np.ndarray) -> np.ndarray | None:
    """A style's ``center`` (a design point, mesh coordinates) in the workpiece frame (3,) m, or None."""
    return None if center is None else apply_transform(mesh_to_workpiece, center)[0]
