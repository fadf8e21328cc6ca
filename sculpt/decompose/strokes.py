"""The sculptor's strokes on the surface: snapped, densified, grouped (steps 1-3 of :mod:`sculpt.decompose`)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components, dijkstra
from scipy.spatial import cKDTree

from ..core import log
from ..core.errors import UserError
from ..geometry.geodesic import edge_graph
from ..geometry.surface import SurfaceDistance
from .graph import vertex_face_incidence

#: Two successive stroke samples farther apart than this many sample steps lie across a gap the
#: chord leaves the surface over (e.g. between a bunny's ear and its head): bridged along mesh edges.
GAP_STEPS = 4.0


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


def no_strokes() -> Strokes:
    """The strokes of a design without any."""
    return Strokes(np.zeros((0, 3)), np.zeros(0, np.int64), np.zeros((0, 3)), np.zeros(1, np.int64))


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
    than :data:`GAP_STEPS` steps apart (a chord across a gap, e.g. between a bunny's ear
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
        return no_strokes()
    counts = [len(p) for p in pieces]
    C, face, bary, _ = surface.snap(np.concatenate(pieces, axis=0))
    bary = np.clip(bary, 0.0, 1.0)
    bary /= bary.sum(axis=1, keepdims=True)
    parts = np.split(np.arange(len(C)), np.cumsum(counts)[:-1])
    V, F = surface.V, surface.F
    out_C, out_face, out_bary, lengths = [], [], [], []
    graph = None
    for s, idx in enumerate(parts):
        gap = np.flatnonzero(np.linalg.norm(np.diff(C[idx], axis=0), axis=1) > GAP_STEPS * step)
        if len(gap) == 0:
            out_C.append(C[idx]), out_face.append(face[idx]), out_bary.append(bary[idx])
            lengths.append(len(idx))
            continue
        if graph is None:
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
