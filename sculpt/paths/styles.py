"""The toolpath generators of a patch (Section 4.3 and Section 7.1, Table 2; roughing, Section 6.1).

Every generator works on one :class:`PatchMesh` (the patch's own vertices and
faces, its boundary loop and cutting points) and returns a
:class:`PatchPaths`: resampled paths in cutting order whose points lie on
the patch's faces (face ids local to the patch), plus measures for the report.

- ``isoline``: isolines of the harmonic field of eq. (1) (:mod:`.harmonic`,
  :mod:`.boundary`), ``n_paths`` even levels or levels from a spacing with at
  least ``min_overlap`` of the tool width between neighbours (measured and
  tightened until it holds).
- ``contour``: long strokes along lines of equal geodesic distance from the
  patch boundary (heat method, :func:`.harmonic.boundary_distance`), spaced
  like isolines.
- ``stipple``: scoops of length ``ratio * width`` (about 1), centred on a
  Poisson-disk set over the patch, random or aligned directions.
- ``short-stroke``: straight strokes of ratio 1.5-3 along an alignment map:
  ``radial`` (away from a centre point), ``contour`` (along lines of equal
  boundary distance) or ``field`` (along the harmonic isolines).
  Strokes are *geodesic-straight*: straightest geodesics walked face by face
  from the centre both ways (:mod:`.trace`), exactly ``ratio * width`` of arc
  length, sliding back inside where the patch boundary stops one end. (A
  tangent-plane chord projected onto the surface by closest point, the
  earlier choice, jumps across concave or folded regions to another part of
  the surface and piles points up where it leaves the patch.)

Every path is resampled by arc length at most ``step`` apart and finer where
the surface normal turns faster than ``max_turn`` per step (down to step/4;
:func:`.isolines.resample`); isoline, contour and roughing paths shorter than
:data:`MIN_LENGTH_WIDTHS` tool widths, and strokes with less than half their
length, are dropped and counted (``info["dropped_paths"]``).
- ``rough``: parallel paths (isolines of the coordinate across ``direction_deg``
  in the xy plane) on the true offsets of the target (level sets of the
  distance to it, :mod:`.offset`) by ``stock_mm`` plus whole layers of the
  tool's cutting depth, above the patch, outermost layer first, clipped to
  the clay block. Their points lie on the layer, not on the target; their
  ``face``/``bary`` give each point's closest target point.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from ..core.errors import UserError
from ..geometry.surface import SurfaceDistance, vertex_normals
from . import boundary as bnd
from .coverage import densify, sample_surface, smallest_overlap
from .harmonic import HarmonicSolver, boundary_distance
from .isolines import MAX_TURN_DEG, Curve, Marcher, Path, levels_even, levels_for_spacing, resample
from .trace import Walk, face_adjacency, trace
from .laplacian import cotangent_laplacian, face_gradient, submesh
from .offset import in_block, layer_voxel, offset_layer, onto_level
from .order import order_paths

KINDS = ("isoline", "stipple", "short-stroke", "contour", "rough")
MIN_LENGTH_WIDTHS = 1.5   # isoline, contour and roughing paths shorter than this many tool widths are dropped


@dataclass
class PatchMesh:
    """One patch in its own numbering.

    V : (n, 3) vertices (m); F : (m, 3) faces; face_ids : (m,) global face ids;
    vertex_ids : (n,) global vertex ids; loop : (k,) boundary loop (local ids),
    walked so that corners c0..c3 follow each other; corners : (4,) positions
    of the cutting points in ``loop``; distribution : the boundary value
    distribution.
    """

    V: np.ndarray
    F: np.ndarray
    face_ids: np.ndarray
    vertex_ids: np.ndarray
    loop: np.ndarray
    corners: np.ndarray
    distribution: dict
    _cache: dict = field(default_factory=dict, repr=False)

    @classmethod
    def from_arrays(cls, V: np.ndarray, F: np.ndarray, face_ids: np.ndarray, loop: np.ndarray | None,
                    corner_points: np.ndarray | None = None, tolerance: float = 0.01,
                    distribution: dict | None = None, field_prefix: str = "",
                    normals: np.ndarray | None = None) -> "PatchMesh":
        """Build from the whole mesh (V, F), the patch's global face ids and its boundary loop (global ids).

        ``corner_points`` (4, 3) in the same frame as V, or None for
        automatic corners (:func:`.boundary.auto_corners`). ``loop`` None
        gives a patch without boundary values (enough for roughing).
        ``normals`` (len(V), 3): vertex normals of the whole mesh to use
        (default: the patch's own). Errors name ``<field_prefix>corners[k]``
        / ``<field_prefix>distribution``.
        """
        distribution = distribution or {"kind": "linear"}
        bnd.check_distribution(distribution, field=f"{field_prefix}distribution")
        face_ids = np.asarray(face_ids, dtype=np.int64)
        Fl, vids = submesh(F, face_ids)
        Vl = np.asarray(V, dtype=np.float64)[vids]
        cache = {} if normals is None else {"vn": np.asarray(normals, dtype=np.float64)[vids]}
        if loop is None:
            return cls(Vl, Fl, face_ids, vids, None, None, distribution, cache)
        loop = np.asarray(loop, dtype=np.int64)
        pos_in = np.searchsorted(vids, loop)
        if np.any(pos_in >= len(vids)) or np.any(vids[np.minimum(pos_in, len(vids) - 1)] != loop):
            raise UserError("boundary loop has vertices outside the patch", field=f"{field_prefix}boundary")
        loop_l = pos_in.astype(np.int64)
        if corner_points is None:
            pos = bnd.auto_corners(Vl, loop_l)
        else:
            pos = bnd.snap_corners(Vl, loop_l, corner_points, tolerance, field=f"{field_prefix}corners")
        loop_l, pos = bnd.orient_corners(loop_l, pos, field=f"{field_prefix}corners")
        return cls(Vl, Fl, face_ids, vids, loop_l, pos, distribution, cache)

    @property
    def corner_vertices(self) -> np.ndarray | None:
        """Global vertex ids (4,) of the cutting points c0..c3 (None without a boundary)."""
        return None if self.loop is None else self.vertex_ids[self.loop[self.corners]]

    @property
    def field(self) -> np.ndarray:
        """The harmonic field z (n,) of eq. (1) with this patch's boundary values."""
        if "field" not in self._cache:
            if self.loop is None:
                raise ValueError("this patch has no boundary loop, hence no harmonic field")
            L = self.laplacian
            zb = bnd.boundary_values(self.V, self.loop, self.corners, self.distribution)
            solver = HarmonicSolver(self.V, self.F, self.loop, L=L)
            self._cache["field"] = solver.solve(solver.values_for(self.loop, zb))
        return self._cache["field"]

    @property
    def laplacian(self):
        if "L" not in self._cache:
            self._cache["L"] = cotangent_laplacian(self.V, self.F)
        return self._cache["L"]

    @property
    def adjacency(self):
        """:func:`.trace.face_adjacency` of the patch's faces."""
        if "adj" not in self._cache:
            self._cache["adj"] = face_adjacency(self.F)
        return self._cache["adj"]

    @property
    def boundary_distance(self) -> np.ndarray:
        """Geodesic distance (n,) (m) from the boundary loop (heat method)."""
        if "dist" not in self._cache:
            self._cache["dist"] = boundary_distance(self.V, self.F, self.loop)
        return self._cache["dist"]

    @property
    def normals(self) -> np.ndarray:
        """Angle-weighted vertex normals (n, 3) of the patch."""
        if "vn" not in self._cache:
            self._cache["vn"] = vertex_normals(self.V, self.F)
        return self._cache["vn"]

    def point_normals(self, face: np.ndarray, bary: np.ndarray) -> np.ndarray:
        """Unit normals (k, 3) interpolated from the vertex normals at surface points."""
        n = np.einsum("ij,ijk->ik", bary, self.normals[self.F[face]])
        return n / np.maximum(np.linalg.norm(n, axis=1), 1e-300)[:, None]


@dataclass
class PatchPaths:
    """Generated paths of one patch.

    paths : resampled paths in cutting order (faces local to the patch)
    offset : (len(paths),) normal offset of each path above the target (m; rough only)
    group : (len(paths),) level / layer index of each path (neighbours for overlap)
    min_overlap : smallest neighbour overlap found (fraction of the width), None if not measured
    ratios : (len(paths),) length / tool width
    layers : rough only, the :class:`.offset.OffsetLayer` of each layer (outermost first)
    path_layer : rough only, (len(paths),) index into ``layers`` of each path
    normals : rough only, per path (k, 3) unit normals of its layer at its points
    target_faces : the paths' ``face`` are faces of the whole target mesh (rough with a
        ``target``), not of the patch
    info : generator-specific counts (levels, layers, centres, ...)
    """

    paths: list
    offset: np.ndarray
    group: np.ndarray
    min_overlap: float | None
    ratios: np.ndarray
    layers: list = field(default_factory=list)
    path_layer: np.ndarray | None = None
    normals: list | None = None
    target_faces: bool = False
    info: dict = field(default_factory=dict)


# --------------------------------------------------------------------------
# long strokes: isolines and contours


def _level_paths(V, F, z, levels, step, min_length, normals=None, max_turn=np.radians(MAX_TURN_DEG)):
    """Resampled isolines per level, and how many chains were shorter than ``min_length`` (dropped)."""
    marcher = Marcher(V, F, z)
    groups, dropped = [], 0
    for c in levels:
        curves = marcher.curves(c)
        kept = [cv for cv in curves if cv.length >= min_length]
        dropped += len(curves) - len(kept)
        groups.append([resample(cv, step, normals, max_turn) for cv in kept])
    return groups, dropped


def field_paths(V: np.ndarray, F: np.ndarray, z: np.ndarray, lo: float, hi: float, width: float,
                n_paths: int | None, spacing: float | None, min_overlap: float, step: float,
                min_length: float | None = None, max_rounds: int = 6, normals=None,
                max_turn: float = np.radians(MAX_TURN_DEG), inward_only: bool = False, keep=None):
    """Isolines of z between lo and hi, with levels from ``n_paths`` or a spacing; ``(groups, levels, overlap, dropped)``.

    With a spacing, the largest allowed gap is ``min(spacing, (1 - min_overlap) * width)``;
    levels come from :func:`.isolines.levels_for_spacing` and, while the
    measured overlap is below ``min_overlap``, the spacing is tightened by
    the measured excess and the levels chosen again (``max_rounds`` times).
    Chains shorter than ``min_length`` (default :data:`MIN_LENGTH_WIDTHS`
    tool widths: too short to cut a groove) are dropped and counted.
    ``normals = (F, VN)`` makes the resampling finer where the normal turns
    faster than ``max_turn`` per step (:func:`.isolines.resample`).
    ``inward_only``: z is a distance increasing inward, the overlap is
    measured from each level to the one before only
    (:func:`.coverage.smallest_overlap`); measured both ways, the ridges of a
    distance field made the tightening run away (431 levels on the head's chin).
    ``keep``: a function of a :class:`.isolines.Path` giving the (k,) bool mask
    of its points that are cut (roughing: above the patch, in the block); the
    overlap is then measured from the kept points of each level to the whole
    paths of its neighbours (:func:`kept_overlap`), so where the cut part
    ends on the surface, paths ending at different places are not taken for
    far apart.
    """
    min_length = MIN_LENGTH_WIDTHS * width if min_length is None else min_length
    if n_paths is not None:
        levels = levels_even(int(n_paths), lo, hi)
        groups, dropped = _level_paths(V, F, z, levels, step, min_length, normals, max_turn)
        ov = _overlap(groups, width, inward_only, keep)
        return groups, levels, ov, dropped
    gap = (1.0 - min_overlap) * width
    s = gap if spacing is None else min(spacing, gap)
    target = s
    for _ in range(max_rounds):
        levels = levels_for_spacing(V, F, z, s, lo, hi)
        groups, dropped = _level_paths(V, F, z, levels, step, min_length, normals, max_turn)
        ov = _overlap(groups, width, inward_only, keep)
        measured = (1.0 - ov) * width if ov is not None else 0.0
        if ov is None or measured <= target * (1 + 1e-9):
            break
        s *= 0.98 * target / measured
    return groups, levels, ov, dropped


def _overlap(groups, width, inward_only, keep):
    if keep is None:
        return smallest_overlap([[p.points for p in g] for g in groups if g], width, inward_only=inward_only)[0]
    return kept_overlap(groups, width, keep)


def kept_overlap(groups: list[list[Path]], width: float, keep, resolution: float | None = None) -> float | None:
    """Smallest overlap ``1 - gap / width`` of slicing levels, measured from their kept points.

    ``keep(path)`` -> (k,) bool: the points of a path that are cut. ``gap`` is
    the largest, over the kept points of every non-empty level, of the
    distance to the nearer of the two neighbouring levels (whole paths,
    densified to ``resolution``). Every cut point then has a path within the
    gap on one side. (Not on both: a slicing field has local extrema on a
    curved layer, where a level closes into a small loop round a bump and the
    next level beyond has no points nearby; measured both ways that gap is as
    large as the bump, and tightening the spacing only adds loops round it.)
    None when fewer than two levels are non-empty or none has kept points.
    """
    res = resolution or width / 50.0
    full = [g for g in groups if g]
    if len(full) < 2:
        return None
    trees = [cKDTree(densify([p.points for p in g], res)) for g in full]
    gap = None
    for k, g in enumerate(full):
        runs = []
        for p in g:
            idx = np.flatnonzero(np.asarray(keep(p), dtype=bool))
            if len(idx):
                runs += [p.points[r] for r in np.split(idx, np.flatnonzero(np.diff(idx) > 1) + 1)]
        if not runs:
            continue
        P = densify(runs, res)
        d = np.full(len(P), np.inf)
        for j in (k - 1, k + 1):
            if 0 <= j < len(full):
                d = np.minimum(d, trees[j].query(P)[0])
        gap = float(d.max()) if gap is None else max(gap, float(d.max()))
    return None if gap is None else 1.0 - gap / width


def isoline(patch: PatchMesh, width: float, n_paths=None, spacing=None, min_overlap=0.3, step=0.003,
            path_order="zigzag", max_turn=np.radians(MAX_TURN_DEG)) -> PatchPaths:
    """Isolines of the harmonic field (Section 4.3), in level order, directed per ``path_order``."""
    z = patch.field
    groups, levels, ov, dropped = field_paths(patch.V, patch.F, z, 0.0, 1.0, width, n_paths, spacing, min_overlap,
                                              step, normals=(patch.F, patch.normals), max_turn=max_turn)
    return _finish_long(patch, groups, ov, width, path_order, {"levels": len(levels), "dropped_paths": dropped})


def contour(patch: PatchMesh, width: float, n_paths=None, spacing=None, min_overlap=0.3, step=0.003,
            path_order="zigzag", max_turn=np.radians(MAX_TURN_DEG)) -> PatchPaths:
    """Lines of equal geodesic distance from the boundary (Fig. 22), outermost first."""
    d = patch.boundary_distance
    dmax = float(d.max())
    if dmax <= 0:
        raise UserError("patch has no interior: its boundary distance is zero everywhere", field="style")
    groups, levels, ov, dropped = field_paths(patch.V, patch.F, d, 0.0, dmax, width, n_paths, spacing, min_overlap,
                                              step, normals=(patch.F, patch.normals), max_turn=max_turn,
                                              inward_only=True)
    return _finish_long(patch, groups, ov, width, path_order,
                        {"levels": len(levels), "max_distance_m": dmax, "dropped_paths": dropped})


def _finish_long(patch, groups, ov, width, path_order, info):
    paths, group = [], []
    for k, g in enumerate(groups):
        paths += g
        group += [k] * len(g)
    normals = [patch.point_normals(p.face, p.bary) for p in paths]
    paths = order_paths(paths, normals, path_order)
    ratios = np.array([p.length / width for p in paths])
    return PatchPaths(paths, np.zeros(len(paths)), np.array(group, dtype=np.int64), ov, ratios, info=info)


# --------------------------------------------------------------------------
# short strokes: stipple and short-stroke


def poisson_disk(V: np.ndarray, F: np.ndarray, radius: float, seed: int = 0, density: float = 12.0):
    """Points on the surface no two closer than ``radius`` (m, straight-line): (points, face, bary).

    Dart throwing on area-uniform candidates (``density`` per disk of the
    radius), accepted greedily in random order: a candidate is kept unless
    a kept one lies within the radius. The result is maximal for the
    candidate set, so gaps are at most about 2 radii.
    """
    rng = np.random.default_rng(seed)
    P = np.asarray(V, dtype=np.float64)[F]
    area = 0.5 * np.linalg.norm(np.cross(P[:, 1] - P[:, 0], P[:, 2] - P[:, 0]), axis=1).sum()
    n = int(min(2_000_000, max(16, np.ceil(density * area / (np.pi * radius ** 2)))))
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
                     max_turn: float = np.radians(MAX_TURN_DEG)) -> tuple[list[Path], np.ndarray]:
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
            align: str, center=None, seed: int = 0, step: float = 0.003,
            max_turn: float = np.radians(MAX_TURN_DEG), min_fraction: float = 0.5) -> PatchPaths:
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


# --------------------------------------------------------------------------
# roughing


def rough(patch: PatchMesh, width: float, tool_depth: float, block_lo: np.ndarray, block_hi: np.ndarray,
          stock: float, layer: float | None = None, direction_deg: float = 0.0, spacing=None,
          min_overlap=0.3, step=0.003, path_order="zigzag", max_turn=np.radians(MAX_TURN_DEG),
          target: SurfaceDistance | None = None, voxel: float | None = None) -> PatchPaths:
    """Roughing (Section 6.1): parallel paths on true offsets of the target, layer by layer.

    Layer j is the level set ``d_T = stock + j * layer`` of the signed
    distance to the target (layer default: ``tool_depth``), the part of it
    above the patch (whose closest target points lie on the patch's faces)
    and inside the clay block [block_lo, block_hi] (axis-aligned, m): see
    :mod:`.offset` (it does not fold where the target is more concave than
    the offset, as moving vertices along their normals did). j runs from the
    outermost layer that still meets clay above the patch down to 0, the
    stock shape; the number of layers covers the thickest clay above the
    patch, ``max (d_T - stock)`` over the block, sampled on a lattice of the
    block (with its corners) at most a quarter layer apart. On each layer the
    paths are isolines of the coordinate across ``direction_deg`` (in the xy
    plane) on the layer mesh, spaced so neighbours overlap by
    ``min_overlap`` (:func:`field_paths`), then every point is moved onto the
    exact level set within its slicing plane (:func:`.offset.onto_level`),
    a thin loop round an extremum of the slicing coordinate is opened into
    one side (:func:`_open_sliver`), only the parts above the patch and
    inside the block are kept, and points thrown across a crease of the
    layer are dropped (:func:`_drop_reversals`). The layer is sliced with a rim
    of one tool width beyond that part, and the overlap is measured from the
    kept parts to the whole neighbouring paths (:func:`kept_overlap`).

    ``target``: distance queries to the whole target mesh (default: the
    patch's own faces); the paths' ``face``/``bary`` give the *closest target
    point* of each path point, on a face of ``target``'s mesh
    (``PatchPaths.target_faces``), and ``PatchPaths.normals`` the layer's
    unit normals, so ``point = foot + offset * normal``. ``voxel``: the grid
    of the layers (default :func:`.offset.layer_voxel`; at most a quarter of
    the layer's offset, for the band about it).
    """
    layer = tool_depth if layer is None else layer
    if target is None:
        target, faces = SurfaceDistance(patch.V, patch.F), np.arange(len(patch.F), dtype=np.int64)
    else:
        faces = np.asarray(patch.face_ids, dtype=np.int64)
    h = layer_voxel(width, step) if voxel is None else float(voxel)
    th = np.radians(direction_deg)
    across = np.array([-np.sin(th), np.cos(th), 0.0])
    lo, hi = np.asarray(block_lo, float), np.asarray(block_hi, float)
    reach = _clay_above(target, faces, lo, hi, 0.25 * layer) - stock
    n_layers = max(1, int(np.ceil(reach / layer - 1e-9)))
    paths, offsets, groups, layer_of, layers, normals_out = [], [], [], [], [], []
    ov_all = []
    g0 = dropped = 0
    for j in reversed(range(n_layers)):
        off = stock + j * layer
        L = offset_layer(target, faces, off, min(h, off / 4), lo, hi, margin=width)
        if len(L.F) == 0:
            continue
        f = L.V @ across
        lo_f, hi_f = float(f.min()), float(f.max())
        if hi_f - lo_f <= 0:
            continue
        core_face = np.all(L.core[L.F], axis=1)
        groups_j, _, ov, drop_j = field_paths(L.V, L.F, f, lo_f, hi_f, width, None, spacing, min_overlap, step,
                                              normals=(L.F, L.normal), max_turn=max_turn,
                                              keep=lambda p: core_face[p.face])
        dropped += drop_j
        kept_groups = []
        for g in groups_j:
            kept = []
            for p in g:
                on = onto_level(target, p.points, off, plane_normal=across)
                q = _open_sliver(Path(on.points, on.face, on.bary, on.points @ across, p.closed), 0.5 * width)
                cut = np.isin(q.face, faces) & in_block(q.points, lo, hi)
                pieces = [_drop_reversals(r) for r in _runs(q, cut, min_points=2)]
                long_enough = [r for r in pieces if r.length >= MIN_LENGTH_WIDTHS * width]
                dropped += len(pieces) - len(long_enough)
                kept += long_enough
            kept_groups.append(kept)
        if ov is not None and any(kept_groups):
            ov_all.append(ov)
        flat = [p for g in kept_groups for p in g]
        grp = [g0 + k for k, g in enumerate(kept_groups) for _ in g]
        g0 += len(kept_groups)
        flat = order_paths(flat, [layer_normals(target, p, off) for p in flat], path_order)
        flat_n = [layer_normals(target, p, off) for p in flat]
        li = len(layers)
        layers.append(L)
        paths += flat
        normals_out += flat_n
        offsets += [off] * len(flat)
        groups += grp
        layer_of += [li] * len(flat)
    ratios = np.array([p.length / width for p in paths])
    return PatchPaths(paths, np.array(offsets), np.array(groups, dtype=np.int64),
                      min(ov_all) if ov_all else None, ratios, layers=layers,
                      path_layer=np.array(layer_of, dtype=np.int64), normals=normals_out, target_faces=True,
                      info={"layers": n_layers, "layer_m": layer, "stock_m": stock, "voxel_m": h,
                            "dropped_paths": dropped})


def _clay_above(target: SurfaceDistance, faces: np.ndarray, lo: np.ndarray, hi: np.ndarray,
                spacing: float, max_per_axis: int = 64) -> float:
    """Largest distance to the target (m) of the block's points whose closest target point is on ``faces``.

    Sampled on a lattice of the block [lo, hi] with its corners, at most
    ``spacing`` apart (at most ``max_per_axis`` points per axis); 0 when no
    lattice point lies above the faces.
    """
    axes = [np.linspace(a, b, int(min(max_per_axis, max(2, np.ceil((b - a) / spacing) + 1))))
            for a, b in zip(lo, hi)]
    X = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    d, face, _, _ = target.signed(X)
    above = np.isin(face, faces) & (d > 0)
    return float(d[above].max()) if above.any() else 0.0


def layer_normals(target: SurfaceDistance, p: Path, offset: float) -> np.ndarray:
    """Unit normals (k, 3) of a roughing path's layer at its points: ``(point - foot) / offset``,
    with the foot (closest target point) given by the path's target face and barycentric coordinates."""
    foot = np.einsum("ij,ijk->ik", p.bary, target.V[target.F[p.face]])
    n = p.points - foot
    return n / np.maximum(np.linalg.norm(n, axis=1), 1e-300)[:, None]


def _open_sliver(p: Path, thickness: float) -> Path:
    """A closed path thinner than ``thickness`` (m) across its long axis, opened into one of its sides.

    A slicing level just past a local extremum of the across-coordinate closes
    into a thin loop (on the head's chin: 10 mm long, 0.6 mm wide) that
    doubles back on itself, turning the tool round by 180 deg at each end. Its
    two sides are less than ``thickness`` apart, so one side, from one end of
    the long axis to the other (the side with more points), cuts the same
    clay. Other paths are returned as they are.
    """
    if not p.closed or len(p.points) < 4:
        return p
    q = p.points[:-1]
    c = q - q.mean(axis=0)
    _, _, Vt = np.linalg.svd(c, full_matrices=False)
    if np.ptp(c @ Vt[1]) >= thickness:
        return p
    i, j = sorted((int(np.argmin(c @ Vt[0])), int(np.argmax(c @ Vt[0]))))
    m = len(q)
    a = np.arange(i, j + 1)
    b = np.concatenate([np.arange(j, m), np.arange(0, i + 1)])
    idx = a if len(a) >= len(b) else b
    return Path(q[idx], p.face[:-1][idx], p.bary[:-1][idx], p.value[:-1][idx], False)


def _drop_reversals(p: Path, max_turn_deg: float = 150.0) -> Path:
    """The path without its points where it doubles back (turns by more than ``max_turn_deg``).

    Over a concave crease of the layer the points of a slicing curve, moved
    onto the level set one by one, can land on the far side of the crease
    from their neighbours: a step forward and back (or the tip of a hairpin)
    that would turn the tool round on the spot. Such points are removed (the
    ends stay) until no turn exceeds the limit; a genuine corner of the slice
    over a crease turns by less.
    """
    keep = np.ones(len(p.points), dtype=bool)
    cos_lim = np.cos(np.radians(max_turn_deg))
    while keep.sum() > 2:
        idx = np.flatnonzero(keep)
        d = np.diff(p.points[idx], axis=0)
        d /= np.maximum(np.linalg.norm(d, axis=1), 1e-300)[:, None]
        c = np.einsum("ij,ij->i", d[:-1], d[1:])
        bad = np.flatnonzero(c < cos_lim)
        if not len(bad):
            break
        keep[idx[1 + bad[np.argmin(c[bad])]]] = False       # the sharpest first, one at a time
    if keep.all():
        return p
    return Path(p.points[keep], p.face[keep], p.bary[keep], p.value[keep], p.closed)


def _runs(p: Path, mask: np.ndarray, min_points: int = 2) -> list[Path]:
    """The runs of a path's points where ``mask`` (k,) holds, as separate open paths (of at least ``min_points``)."""
    if mask.all():
        return [p]
    out = []
    idx = np.flatnonzero(mask)
    if len(idx) == 0:
        return out
    breaks = np.flatnonzero(np.diff(idx) > 1)
    for run in np.split(idx, breaks + 1):
        if len(run) >= min_points:
            out.append(Path(p.points[run], p.face[run], p.bary[run], p.value[run], False))
    return out
