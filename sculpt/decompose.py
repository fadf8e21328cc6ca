"""Decomposition of the target surface into patches grown from strokes (paper Section 4.2, Fig. 8).

The sculptor draws strokes on the surface; each group of strokes seeds one
patch. The steps, each a function here:

1. :func:`snap_strokes` -- every stroke point (mesh coordinates, mapped to the
   workpiece frame) is moved to its closest surface point; a point farther
   than ``snap_tolerance_mm`` is refused, naming stroke and point.
2. :func:`densify_strokes` -- each stroke segment is sampled every half mean
   edge length and the samples are snapped again, so the stroke follows the
   surface and (nearly) every face it crosses holds a sample; where a chord
   leaves the surface across a gap, the gap is bridged along mesh edges.
3. :func:`group_strokes` -- strokes with the same ``patch`` name form one
   group, and so do strokes that *touch*: two strokes touch when some samples
   of the two are within one mean edge length of each other (they then share
   or neighbour a triangle, which is the finest contact the mesh can
   resolve). Touching strokes with two different names are refused.
4. :mod:`sculpt.geometry.geodesic` -- one distance field per group (Fig. 8 left).
5. :func:`grow_core_patches` -- the paper grows all patches at once with a
   priority queue keyed by these distances. Where the fields are geodesic
   distances the queue hands each face to the group that is nearest to it, so
   we compute that directly (argmin of the face's mean corner distance over
   the groups; the faces a stroke crosses keep its group), then repair what a
   queue would never produce: pieces of a label cut off from its strokes are
   given to the nearest connected patch by one multi-source Dijkstra over the
   face dual graph (``scipy.sparse.csgraph``, in C). Every face thus gets
   exactly one core label and each core patch is connected to its strokes
   (Fig. 8 middle). On the examples a literal heapq growth differs from this
   on at most 4 faces, all on seams (tests/test_decompose.py has it as an oracle).
6. :func:`overlap_patches` -- each patch grows ``overlap_rings`` rings of faces
   (a ring = all faces sharing a vertex with the set) across its seams
   (Fig. 8 right). A disk core whose overlap would stop being a disk (it
   wraps around a small hole of the mesh, or closes up) gets the most rings
   that keep it a disk, with a warning; ``patch_overlap_rings`` records it.
7. :func:`patch_topology` -- ordered boundary loops and the disk test (one
   boundary loop, Euler characteristic 1, no non-manifold edge) of each
   overlapped patch; init-paths needs disks.

No strokes: the whole mesh is one patch named ``"all"`` (distance field 0).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components, dijkstra
from scipy.spatial import cKDTree

from .core import log
from .core.errors import UserError
from .geometry.geodesic import distance_fields
from .geometry.mesh import (apply_transform, boundary_loops, clean_mesh, edges_of, face_pairs, walk_loops,
    workpiece_transform)
from .geometry.surface import SurfaceDistance

#: name of the single patch when the design has no strokes
WHOLE_MESH = "all"

#: design.json fields that shape the decomposition (recorded in params)
DESIGN_FIELDS = ("units", "scale", "fit_size", "up", "placement", "base_height_mm", "fill_holes_fraction",
                 "overlap_rings", "snap_tolerance_mm", "geodesic")


@dataclass
class Strokes:
    """Densified strokes on the surface (workpiece frame, m).

    points (N, 3), face (N,), bary (N, 3): all samples; offsets (S+1,):
    samples of stroke s are ``offsets[s]:offsets[s+1]``.
    """

    points: np.ndarray
    face: np.ndarray
    bary: np.ndarray
    offsets: np.ndarray

    def stroke_of_sample(self) -> np.ndarray:
        return np.repeat(np.arange(len(self.offsets) - 1), np.diff(self.offsets))


@dataclass
class Decomposition:
    """Everything patches.npz holds (arrays in SI units, workpiece frame)."""

    vertices: np.ndarray
    faces: np.ndarray
    mesh_to_workpiece: np.ndarray
    face_label: np.ndarray
    patch_faces: list
    distance: np.ndarray
    boundary: list
    boundary_patch: np.ndarray
    patch_is_disk: np.ndarray
    patch_euler: np.ndarray
    core_is_disk: np.ndarray
    core_euler: np.ndarray
    patch_rings: np.ndarray
    patch_names: list
    hygiene: dict
    strokes: Strokes
    stroke_patch: np.ndarray
    summary: dict = field(default_factory=dict)
    warnings: list = field(default_factory=list)


# --------------------------------------------------------------------------
# strokes


def snap_strokes(surface: SurfaceDistance, strokes: list[np.ndarray], tolerance: float) -> list[np.ndarray]:
    """Closest surface points (n_s, 3) of each stroke's points (workpiece frame, m).

    Raises ``UserError`` at field ``strokes[s].points[i]`` for the first point
    farther than ``tolerance`` (m) from the surface.
    """
    if not strokes:
        return []
    counts = [len(s) for s in strokes]
    P = np.concatenate(strokes, axis=0)
    C, _, _, dist = surface.snap(P)
    far = np.flatnonzero(dist > tolerance)
    if len(far):
        k = int(far[0])
        s = int(np.searchsorted(np.cumsum(counts), k, side="right"))
        i = k - int(np.sum(counts[:s]))
        raise UserError(f"stroke point is {dist[k] * 1e3:.3g} mm from the surface (after scaling), "
                        f"more than snap_tolerance_mm = {tolerance * 1e3:.3g} mm",
                        field=f"strokes[{s}].points[{i}]")
    return list(np.split(C, np.cumsum(counts)[:-1]))


def densify_strokes(surface: SurfaceDistance, snapped: list[np.ndarray], step: float) -> Strokes:
    """Sample each stroke polyline every ``step`` (m) or finer and snap the samples to the surface.

    Each segment a-b of length l gets ``ceil(l / step)`` sub-steps; the
    samples on the chord are projected to their closest surface points, so
    the stroke follows the surface wherever the chord stays near it. Where
    the chord leaves the surface so far that two successive samples land more
    than ``4 * step`` apart (a chord across a gap, e.g. between a bunny's ear
    and its head), the gap is bridged by the shortest path along mesh edges,
    so a stroke's samples always form one connected trail on the surface.
    """
    pieces = []
    for pts in snapped:
        if len(pts) == 1:
            pieces.append(pts)
            continue
        a, b = pts[:-1], pts[1:]
        n = np.maximum(1, np.ceil(np.linalg.norm(b - a, axis=1) / step).astype(np.int64))
        seg = np.repeat(np.arange(len(a)), n)
        start = np.repeat(np.cumsum(n) - n, n)
        u = (np.arange(int(n.sum())) - start) / np.repeat(n, n)
        chord = a[seg] + u[:, None] * (b - a)[seg]
        pieces.append(np.concatenate([chord, pts[-1:]], axis=0))
    if not pieces:
        return Strokes(np.zeros((0, 3)), np.zeros(0, np.int64), np.zeros((0, 3)), np.zeros(1, np.int64))
    counts = [len(p) for p in pieces]
    C, face, bary, _ = surface.snap(np.concatenate(pieces, axis=0))
    bary = np.clip(bary, 0.0, 1.0)
    bary /= bary.sum(axis=1, keepdims=True)
    parts = np.split(np.arange(len(C)), np.cumsum(counts)[:-1])
    V, F = surface.V, surface.F
    out_C, out_face, out_bary, lengths = [], [], [], []
    graph = None
    for s, idx in enumerate(parts):
        gap = np.flatnonzero(np.linalg.norm(np.diff(C[idx], axis=0), axis=1) > 4.0 * step)
        if len(gap) == 0:
            out_C.append(C[idx]), out_face.append(face[idx]), out_bary.append(bary[idx])
            lengths.append(len(idx))
            continue
        if graph is None:
            from .geometry.geodesic import edge_graph

            graph = edge_graph(V, F)
            vf = vertex_face_incidence(F, len(V)).T.tocsr()   # (V, F)
        log.info(f"stroke {s}: {len(gap)} chord gaps bridged along mesh edges")
        cs, fs, bs = [], [], []
        prev = 0
        for g in gap.tolist():
            cs.append(C[idx[prev:g + 1]]), fs.append(face[idx[prev:g + 1]]), bs.append(bary[idx[prev:g + 1]])
            i, j = idx[g], idx[g + 1]
            vi = F[face[i], np.argmax(bary[i])]
            vj = F[face[j], np.argmax(bary[j])]
            _, pred = dijkstra(graph, directed=False, indices=vi, return_predecessors=True)
            path = [vj]
            while path[-1] != vi and pred[path[-1]] >= 0:
                path.append(int(pred[path[-1]]))
            path = np.asarray(path[::-1], dtype=np.int64)
            if path[0] == vi:                                    # reachable: insert the edge path
                pf = vf.indices[vf.indptr[path]]                   # first face holding each path vertex
                pb = (F[pf] == path[:, None]).astype(np.float64)
                cs.append(V[path]), fs.append(pf.astype(np.int64)), bs.append(pb)
            prev = g + 1
        cs.append(C[idx[prev:]]), fs.append(face[idx[prev:]]), bs.append(bary[idx[prev:]])
        out_C.append(np.concatenate(cs)), out_face.append(np.concatenate(fs)), out_bary.append(np.concatenate(bs))
        lengths.append(len(out_C[-1]))
    offsets = np.concatenate([[0], np.cumsum(lengths)]).astype(np.int64)
    return Strokes(points=np.concatenate(out_C), face=np.concatenate(out_face).astype(np.int64),
                   bary=np.concatenate(out_bary), offsets=offsets)


def _union_find_labels(n: int, pairs: np.ndarray) -> np.ndarray:
    """Connected-component label (n,) of items joined by ``pairs`` (k, 2)."""
    if len(pairs) == 0:
        return np.arange(n)
    G = sp.csr_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
    _, lab = connected_components(G, directed=False)
    return lab


def group_strokes(names: list[str | None], strokes: Strokes, touch_distance: float):
    """Stroke groups: same patch name, or touching (samples within ``touch_distance``).

    Returns
    -------
    stroke_group : (S,) int64 group of each stroke; groups are numbered in the
        order of their first stroke in design.json
    group_names : list of str, one per group: the strokes' patch name, or
        ``stroke-<i>`` after the group's first stroke i when none is named
    touching : list of (s, t) stroke pairs found to touch (for the report)

    Raises ``UserError`` when touching strokes name different patches.
    """
    S = len(names)
    pairs = []
    by_name: dict[str, int] = {}
    for s, nm in enumerate(names):
        if nm is None:
            continue
        if nm in by_name:
            pairs.append((by_name[nm], s))
        else:
            by_name[nm] = s
    owner = strokes.stroke_of_sample()
    touching: set[tuple[int, int]] = set()
    if len(owner):
        tree = cKDTree(strokes.points)
        close = tree.query_pairs(touch_distance, output_type="ndarray")
        if len(close):
            st = np.sort(owner[close], axis=1)
            st = np.unique(st[st[:, 0] != st[:, 1]], axis=0)
            touching = {(int(a), int(b)) for a, b in st}
    for a, b in sorted(touching):
        if names[a] is not None and names[b] is not None and names[a] != names[b]:
            raise UserError(
                f"strokes {a} (patch {names[a]!r}) and {b} (patch {names[b]!r}) touch (closer than one mean "
                f"edge length, {touch_distance * 1e3:.3g} mm) but name different patches: touching strokes "
                f"form one patch; move them apart or give them one name", field=f"strokes[{b}]")
        pairs.append((a, b))
    lab = _union_find_labels(S, np.asarray(pairs, dtype=np.int64).reshape(-1, 2))
    # renumber by first appearance
    _, first = np.unique(lab, return_index=True)
    order = np.argsort(first, kind="stable")
    rank = np.empty(len(order), dtype=np.int64)
    rank[np.unique(lab)[order]] = np.arange(len(order))  # label value -> group id
    stroke_group = rank[lab] if S else np.zeros(0, np.int64)
    used = {nm for nm in names if nm is not None}
    group_names = []
    for g in range(len(order)):
        members = np.flatnonzero(stroke_group == g)
        named = sorted({names[s] for s in members if names[s] is not None})
        if len(named) > 1:  # cannot happen: touching different names refused above
            raise UserError(f"strokes {members.tolist()} join patches {named}", field="strokes")
        if named:
            group_names.append(named[0])
        else:
            nm, k = f"stroke-{int(members[0])}", 1
            while nm in used:
                nm, k = f"stroke-{int(members[0])}-{k}", k + 1
            used.add(nm)
            group_names.append(nm)
    return stroke_group.astype(np.int64), group_names, sorted(touching)


# --------------------------------------------------------------------------
# growing patches


def dual_graph(V: np.ndarray, F: np.ndarray, face_edge: np.ndarray | None = None,
               count: np.ndarray | None = None) -> sp.csr_matrix:
    """(F, F) face dual graph weighted by centroid distances (faces sharing an edge)."""
    if face_edge is None:
        _, face_edge, count = edges_of(F)
    P = face_pairs(face_edge, count)
    c = V[F].mean(axis=1)
    w = np.linalg.norm(c[P[:, 0]] - c[P[:, 1]], axis=1)
    w = np.maximum(w, 1e-300)  # explicit zeros would read as missing edges
    n = len(F)
    return sp.csr_matrix((np.concatenate([w, w]), (np.concatenate([P[:, 0], P[:, 1]]),
                                                   np.concatenate([P[:, 1], P[:, 0]]))), shape=(n, n))


def grow_core_patches(F: np.ndarray, distance: np.ndarray, seed_face: np.ndarray, seed_group: np.ndarray,
                      dual: sp.csr_matrix) -> np.ndarray:
    """Core label (F,) of every face from the groups' distance fields.

    Parameters
    ----------
    F : (F, 3) faces
    distance : (G, V) distance field of each group (m)
    seed_face, seed_group : (N,) faces crossed by strokes and their group
    dual : (F, F) face dual graph (:func:`dual_graph`)

    Returns labels in 0..G-1; -1 for faces no stroke can reach (a component
    without strokes).
    """
    nF = len(F)
    face_d = distance[:, F].mean(axis=2)                          # (G, F)
    label = np.argmin(face_d, axis=0).astype(np.int64)
    label[~np.isfinite(face_d.min(axis=0))] = -1
    label[seed_face] = seed_group                                 # strokes keep their own faces
    # keep the pieces of each label that hold one of its seed faces
    A = dual.tocoo()
    same = label[A.row] == label[A.col]
    S = sp.csr_matrix((np.ones(int(same.sum())), (A.row[same], A.col[same])), shape=(nF, nF))
    _, piece = connected_components(S, directed=False)
    anchored_piece = np.zeros(piece.max() + 1, dtype=bool)
    anchored_piece[piece[seed_face]] = True
    anchored = anchored_piece[piece] & (label >= 0)
    if anchored.all():
        return label
    # the rest goes to the nearest anchored face along the dual graph
    src = np.flatnonzero(anchored)
    _, _, nearest = dijkstra(dual, directed=False, indices=src, min_only=True, return_predecessors=True)
    out = np.where(anchored, label, -1)
    reach = ~anchored & (nearest >= 0)
    out[reach] = label[nearest[reach]]
    return out


def vertex_face_incidence(F: np.ndarray, n_vertices: int) -> sp.csr_matrix:
    """(F, V) 0/1 matrix: face f uses vertex v."""
    rows = np.repeat(np.arange(len(F)), 3)
    return sp.csr_matrix((np.ones(3 * len(F)), (rows, F.ravel())), shape=(len(F), n_vertices))


class MeshGraph:
    """Connectivity of one mesh, built once and shared by growth and topology of all patches.

    Attributes: ``F``; ``face_edge`` (F, 3) global edge id of each half-edge
    (F[:, k] -> F[:, (k+1) % 3]); ``n_edges``; ``inc`` (F, V) vertex-face
    incidence and its transpose; ``dual`` (F, F) face dual graph (centroid
    distances) and its edge list ``dual_rows``, ``dual_cols``.
    """

    def __init__(self, V: np.ndarray, F: np.ndarray):
        self.F = F
        self.n_vertices = len(V)
        E, self.face_edge, count = edges_of(F)
        self.n_edges = len(count)
        self.mean_edge = float(np.mean(np.linalg.norm(V[E[:, 1]] - V[E[:, 0]], axis=1)))
        self.half_edges = np.stack([F, np.roll(F, -1, axis=1)], axis=2)      # (F, 3, 2)
        self.inc = vertex_face_incidence(F, len(V))
        self.incT = self.inc.T.tocsr()
        self.dual = dual_graph(V, F, self.face_edge, count)
        d = self.dual.tocoo()
        self.dual_rows, self.dual_cols = d.row, d.col

    def pieces(self, mask: np.ndarray) -> tuple[int, np.ndarray]:
        """Edge-connected pieces of the faces in ``mask``: (count, piece label (F,)).

        Labels are component ids of the whole face set with the dual edges
        leaving ``mask`` cut (faces outside are singletons, ignore them).
        """
        keep = mask[self.dual_rows] & mask[self.dual_cols]
        n = len(self.F)
        S = sp.csr_matrix((np.ones(int(keep.sum())), (self.dual_rows[keep], self.dual_cols[keep])), shape=(n, n))
        n_lab, lab = connected_components(S, directed=False)
        return int(np.count_nonzero(np.bincount(lab[mask], minlength=n_lab))), lab.astype(np.int64)

    def grow(self, inside: np.ndarray, rings: int) -> np.ndarray:
        """``inside`` (F,) bool grown by ``rings`` vertex rings of faces."""
        for _ in range(rings):
            touched = (self.incT @ inside.astype(np.float64)) > 0
            inside = (self.inc @ touched.astype(np.float64)) > 0
        return inside

    def boundary_half_edges(self, inside: np.ndarray) -> np.ndarray:
        """(k, 2) directed half-edges of the set's faces whose edge only one face of the set uses."""
        fe = self.face_edge[inside]
        count = np.bincount(fe.ravel(), minlength=self.n_edges)
        return self.half_edges[inside][count[fe] == 1]

    def close(self, inside: np.ndarray, protected: np.ndarray | None, max_rounds: int = 20) -> np.ndarray:
        """Fill enclosed pieces and pinch vertices of a face set (see :func:`overlap_patches`)."""
        keep_out = np.zeros(len(self.F), dtype=bool)
        if protected is not None and len(protected):
            keep_out[protected] = True
        for _ in range(max_rounds):
            changed = False
            rest = ~inside
            if rest.any():
                _, piece = self.pieces(rest)
                guarded = np.zeros(len(self.F), dtype=bool)
                guarded[piece[rest & keep_out]] = True
                fill = rest & ~guarded[piece]
                if fill.any() and fill.sum() < rest.sum():
                    inside = inside | fill
                    changed = True
            starts = self.boundary_half_edges(inside)[:, 0]
            if len(starts):
                pinch = np.bincount(starts, minlength=self.n_vertices) > 1
                if pinch.any():
                    grown = inside | ((self.inc @ pinch.astype(np.float64)) > 0)
                    if (grown != inside).any():
                        inside = grown
                        changed = True
            if not changed:
                break
        return inside

    def topology(self, faces: np.ndarray) -> tuple[list[np.ndarray], int, bool]:
        """(ordered boundary loops, Euler characteristic, is_disk) of a face set; see :func:`patch_topology`."""
        inside = np.zeros(len(self.F), dtype=bool)
        inside[faces] = True
        if not inside.any():
            return [], 0, False
        fe = self.face_edge[inside]
        count = np.bincount(fe.ravel(), minlength=self.n_edges)
        n_v = int(np.count_nonzero(np.bincount(self.F[inside].ravel(), minlength=self.n_vertices)))
        chi = int(n_v - np.count_nonzero(count) + int(inside.sum()))
        loops = walk_loops(self.half_edges[inside][count[fe] == 1])
        simple = all(len(np.unique(l)) == len(l) for l in loops)     # no pinch vertex on the boundary
        is_disk = len(loops) == 1 and simple and chi == 1 and not np.any(count > 2)
        return loops, chi, bool(is_disk)


def overlap_patches(graph: MeshGraph, face_label: np.ndarray, n_patches: int, rings,
                    protected: np.ndarray | None = None, close: bool = True) -> list[np.ndarray]:
    """Sorted face ids (per patch) of each core patch grown by ``rings`` face rings.

    ``rings`` is one count for all patches or a sequence with one per patch.
    One ring adds every face that shares a vertex with the current set.
    Growing around a wiggly seam can enclose a few faces or leave two parts
    of the set touching at a single vertex; neither is meant by "overlap" and
    both would make a disk core a non-disk. So (``close``) each grown set is
    closed: pieces of the rest of the mesh that hold no ``protected`` face
    (the faces the strokes of the patches cross) are filled in, and every
    vertex where the set meets itself only at that vertex gets its whole fan
    of faces; repeated until nothing changes.
    """
    per_patch = np.broadcast_to(np.asarray(rings, dtype=np.int64), (n_patches,))
    out = []
    for p in range(n_patches):
        inside = graph.grow(face_label == p, int(per_patch[p]))
        if per_patch[p] > 0 and close:
            inside = graph.close(inside, protected)
        out.append(np.flatnonzero(inside).astype(np.int64))
    return out


def largest_disk_overlap(graph: MeshGraph, core: np.ndarray, rings: int, protected: np.ndarray | None):
    """Rings r < ``rings`` of overlap that keep the disk ``core`` (F,) bool a disk, with r + 1 not.

    The core (r = 0) is a disk and ``rings`` rings are not; bisection between
    the two finds such an r (the largest one when disk-ness only changes
    once with r, the usual case of an overlap that starts to wrap around a
    hole). Returns (r, faces, loops, euler, is_disk).
    """
    sets = [core]
    for _ in range(rings - 1):
        sets.append(graph.grow(sets[-1], 1))

    def attempt(r):
        inside = graph.close(sets[r], protected) if r > 0 else sets[0]
        faces = np.flatnonzero(inside).astype(np.int64)
        return (r, faces) + graph.topology(faces)

    good, lo, hi = attempt(0), 0, rings                 # lo: a disk, hi: not a disk
    while hi - lo > 1:
        mid = (lo + hi) // 2
        trial = attempt(mid)
        if trial[4]:
            good, lo = trial, mid
        else:
            hi = mid
    return good


# --------------------------------------------------------------------------
# topology


def patch_topology(F: np.ndarray, faces: np.ndarray) -> tuple[list[np.ndarray], int, bool]:
    """(ordered boundary loops, Euler characteristic, is_disk) of the face set ``faces``.

    A disk has one boundary loop that visits no vertex twice, Euler
    characteristic V - E + F = 1 and no edge used by more than two of its faces.
    """
    sub = F[faces]
    if len(sub) == 0:
        return [], 0, False
    E, _, count = edges_of(sub)
    chi = int(len(np.unique(sub)) - len(E) + len(sub))
    loops = boundary_loops(sub)
    simple = all(len(np.unique(l)) == len(l) for l in loops)     # no pinch vertex on the boundary
    is_disk = len(loops) == 1 and simple and chi == 1 and not np.any(count > 2)
    return loops, chi, bool(is_disk)


# --------------------------------------------------------------------------
# the whole stage


def decompose(V_raw: np.ndarray, F_raw: np.ndarray, design: dict) -> Decomposition:
    """Decompose a raw mesh by the strokes of a design (defaults filled, see sculpt.core.config).

    Parameters
    ----------
    V_raw : (V, 3) vertices in the mesh's own coordinates and ``design['units']``
    F_raw : (F, 3) faces
    design : dict with the fields of :data:`DESIGN_FIELDS` and ``strokes``

    Raises ``UserError`` (field paths into design.json) for stroke points off
    the surface, touching strokes of different names, or faces no stroke reaches.
    """
    T = workpiece_transform(V_raw, design["units"], design["scale"], design["fit_size"], design["up"],
                            design["placement"], design["base_height_mm"] * 1e-3)
    clean = clean_mesh(apply_transform(T, V_raw), F_raw, hole_fraction=design["fill_holes_fraction"])
    V, F = clean.vertices, clean.faces
    log.debug("decompose: mesh cleaned")
    graph = MeshGraph(V, F)
    log.debug("decompose: mesh graph built")
    h = graph.mean_edge
    log.info(f"mesh: {len(V)} vertices, {len(F)} faces, mean edge {h * 1e3:.3g} mm; hygiene {clean.hygiene}")
    warnings = []
    hy = clean.hygiene
    fixed = [f"{hy[k]} {what}" for k, what in (("duplicate_vertices_merged", "duplicate vertices merged"),
                                               ("degenerate_faces_removed", "degenerate faces removed"),
                                               ("duplicate_faces_removed", "duplicate faces removed"),
                                               ("unreferenced_vertices_removed", "unused vertices removed"),
                                               ("holes_filled", "small holes closed"))
             if hy[k]]
    if hy.get("faces_turned_outward"):
        fixed.append("faces wound inwards turned outwards")
    if fixed:
        log.progress(f"decompose: mesh hygiene: {', '.join(fixed)}")
    if hy["non_manifold_edges"]:
        warnings.append(f"mesh has {hy['non_manifold_edges']} non-manifold edges; patches containing them "
                        f"are not disks")
    if hy["inconsistently_oriented_edges"]:
        warnings.append(f"mesh has {hy['inconsistently_oriented_edges']} inconsistently oriented edges")

    strokes_in = design.get("strokes", [])
    dual = graph.dual
    if strokes_in:
        surface = SurfaceDistance(V, F)
        log.debug("decompose: surface tree built")
        raw = [apply_transform(T, np.asarray(s["points"], dtype=np.float64)) for s in strokes_in]
        snapped = snap_strokes(surface, raw, design["snap_tolerance_mm"] * 1e-3)
        strokes = densify_strokes(surface, snapped, 0.5 * h)
        names = [s.get("patch") for s in strokes_in]
        for i, nm in enumerate(names):
            if nm == "*":
                raise UserError("'*' is reserved for the defaults in 'patches'; name the patch",
                                field=f"strokes[{i}].patch")
        stroke_group, patch_names, touching = group_strokes(names, strokes, h)
        G = len(patch_names)
        sample_group = stroke_group[strokes.stroke_of_sample()]
        log.progress(f"decompose: {len(strokes_in)} strokes -> {G} groups; "
                     f"{design['geodesic']} distance fields on {len(V)} vertices")
        sources = [(strokes.face[sample_group == g], strokes.bary[sample_group == g]) for g in range(G)]
        distance = distance_fields(V, F, sources, design["geodesic"])
        log.debug("decompose: distance fields done")
        label = grow_core_patches(F, distance, strokes.face, sample_group, dual)
        log.debug("decompose: core patches grown")
        if np.any(label < 0):
            lost = np.flatnonzero(label < 0)
            _, comp = connected_components(dual, directed=False)
            c = comp[lost[0]]
            size = int(np.sum(comp == c))
            where = np.round(V[F[lost[0]]].mean(axis=0) * 1e3, 1).tolist()
            raise UserError(f"{len(lost)} faces cannot be reached from any stroke: a mesh component of "
                            f"{size} faces (e.g. near {where} mm in the workpiece frame) has no stroke; "
                            f"add a stroke on it or remove it from the mesh", field="strokes")
    else:
        strokes = Strokes(np.zeros((0, 3)), np.zeros(0, np.int64), np.zeros((0, 3)), np.zeros(1, np.int64))
        stroke_group, patch_names, touching = np.zeros(0, np.int64), [WHOLE_MESH], []
        G = 1
        distance = np.zeros((1, len(V)))
        label = np.zeros(len(F), dtype=np.int64)
        log.progress("decompose: no strokes: the whole mesh is one patch 'all'")

    for key in sorted(design.get("patches", {})):
        if key != "*" and key not in patch_names:
            warnings.append(f"design.json patches.{key}: no stroke grows a patch of that name "
                            f"(patches: {', '.join(patch_names)}); its settings are unused")
    for name in design.get("patch_order", []) or []:
        if name not in patch_names:
            warnings.append(f"design.json patch_order names {name!r}, which no stroke grows "
                            f"(patches: {', '.join(patch_names)})")

    rings = int(design["overlap_rings"])
    patch_rings = np.full(G, rings, dtype=np.int64)
    patch_faces = overlap_patches(graph, label, G, patch_rings, protected=strokes.face)
    log.debug("decompose: overlap grown")
    boundary, boundary_patch, is_disk, euler, core_disk, core_euler = [], [], [], [], [], []
    for p in range(G):
        core = np.flatnonzero(label == p)
        loops, chi, disk = graph.topology(patch_faces[p])
        _, cchi, cdisk = graph.topology(core)
        if cdisk and not disk:
            # the overlap wraps the patch around a hole of the mesh (or closes it up): use as
            # many rings as keep it a disk; the core itself is one
            r, faces_r, loops_r, chi_r, disk_r = largest_disk_overlap(graph, label == p, rings, strokes.face)
            warnings.append(f"patch {patch_names[p]!r}: {rings} overlap rings would make it a non-disk "
                            f"({len(loops)} boundary loops, Euler characteristic {chi}: it wraps around a "
                            f"hole or closes up); using {r} rings for this patch")
            patch_faces[p], loops, chi, disk, patch_rings[p] = faces_r, loops_r, chi_r, disk_r, r
        boundary.extend(loops)
        boundary_patch.extend([p] * len(loops))
        is_disk.append(disk)
        euler.append(chi)
        core_disk.append(cdisk)
        core_euler.append(cchi)
        core_pieces, _ = graph.pieces(label == p)
        if core_pieces > 1:
            warnings.append(f"patch {patch_names[p]!r} falls into {core_pieces} separate pieces: strokes of that "
                            f"name lie apart with other patches between them, or a stroke crosses the mesh "
                            f"only through vertices; draw its strokes so that they touch")
        if not disk:
            if len(loops) == 0:
                hint = "it is a closed surface: add strokes to split it into several patches"
            else:
                hint = "add a stroke that cuts it (across a hole or a handle, or from a hole to the boundary)"
            warnings.append(f"patch {patch_names[p]!r} is not a topological disk ({len(loops)} boundary loops, "
                            f"Euler characteristic {chi}); init-paths needs disks: {hint}")
    log.debug("decompose: topology done")
    summary = {
        "count": len(strokes_in),
        "samples": int(len(strokes.points)),
        "sample_step_m": 0.5 * h,
        "touch_distance_m": h,
        "touching": [list(p) for p in touching],
        "groups": [{"patch": patch_names[g], "strokes": np.flatnonzero(stroke_group == g).tolist()}
                   for g in range(len(patch_names))] if strokes_in else [],
    }
    for w in warnings:
        log.warn(w)
    return Decomposition(
        vertices=V, faces=F, mesh_to_workpiece=T, face_label=label, patch_faces=patch_faces,
        distance=distance, boundary=boundary, boundary_patch=np.asarray(boundary_patch, dtype=np.int64),
        patch_is_disk=np.asarray(is_disk, dtype=bool), patch_euler=np.asarray(euler, dtype=np.int64),
        core_is_disk=np.asarray(core_disk, dtype=bool), core_euler=np.asarray(core_euler, dtype=np.int64),
        patch_rings=patch_rings,
        patch_names=list(patch_names), hygiene=clean.hygiene, strokes=strokes,
        stroke_patch=stroke_group.astype(np.int64), summary=summary, warnings=warnings)


def arrays_of(d: Decomposition) -> dict[str, np.ndarray]:
    """The arrays of patches.npz (see schemas/patches.v1.schema.json)."""
    from .core.artefacts import ragged

    pf, pf_off = ragged(d.patch_faces)
    bd, bd_off = ragged(d.boundary) if d.boundary else (np.zeros(0), np.zeros(1, np.int64))
    return {
        "vertices": np.asarray(d.vertices, dtype=np.float64),
        "faces": np.asarray(d.faces, dtype=np.int64),
        "mesh_to_workpiece": np.asarray(d.mesh_to_workpiece, dtype=np.float64),
        "face_label": np.asarray(d.face_label, dtype=np.int64),
        "patch_faces": np.asarray(pf, dtype=np.int64),
        "patch_faces_offsets": pf_off.astype(np.int64),
        "distance": np.asarray(d.distance, dtype=np.float64),
        "boundary": np.asarray(bd, dtype=np.int64),
        "boundary_offsets": np.asarray(bd_off, dtype=np.int64),
        "boundary_patch": np.asarray(d.boundary_patch, dtype=np.int64),
        "patch_is_disk": np.asarray(d.patch_is_disk, dtype=bool),
        "patch_euler": np.asarray(d.patch_euler, dtype=np.int64),
        "core_is_disk": np.asarray(d.core_is_disk, dtype=bool),
        "core_euler": np.asarray(d.core_euler, dtype=np.int64),
        "patch_overlap_rings": np.asarray(d.patch_rings, dtype=np.int64),
        "stroke_points": np.asarray(d.strokes.points, dtype=np.float64),
        "stroke_points_offsets": np.asarray(d.strokes.offsets, dtype=np.int64),
        "stroke_face": np.asarray(d.strokes.face, dtype=np.int64),
        "stroke_patch": np.asarray(d.stroke_patch, dtype=np.int64),
    }
