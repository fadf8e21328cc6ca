"""Patches grown from the strokes' distance fields (step 5) and their overlap (step 6) of :mod:`sculpt.decompose`."""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components, dijkstra

from .graph import MeshGraph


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


def overlap_patches(graph: MeshGraph, face_label: np.ndarray, n_patches: int, rings,
                    protected: np.ndarray | None = None, close: bool = True,
                    excluded: np.ndarray | None = None) -> list[np.ndarray]:
    """Sorted face ids (per patch) of each core patch grown by ``rings`` face rings.

    ``rings`` is one count for all patches or a sequence with one per patch.
    One ring adds every face that shares a vertex with the current set.
    Growing around a wiggly seam can enclose a few faces or leave two parts
    of the set touching at a single vertex; neither is meant by "overlap" and
    both would make a disk core a non-disk. So (``close``) each grown set is
    closed: pieces of the rest of the mesh that hold no ``protected`` face
    (the faces the strokes of the patches cross) are filled in, and every
    vertex where the set meets itself only at that vertex gets its whole fan
    of faces; repeated until nothing changes. ``excluded`` (F,) faces (the pedestal's join)
    belong to no patch: they are taken out of every grown set.
    """
    per_patch = np.broadcast_to(np.asarray(rings, dtype=np.int64), (n_patches,))
    out = []
    for p in range(n_patches):
        inside = graph.grow(face_label == p, int(per_patch[p]))
        if per_patch[p] > 0 and close:
            inside = graph.close(inside, protected)
        if excluded is not None:
            inside = inside & ~excluded
        out.append(np.flatnonzero(inside).astype(np.int64))
    return out


def largest_disk_overlap(graph: MeshGraph, core: np.ndarray, rings: int, protected: np.ndarray | None,
                         excluded: np.ndarray | None = None):
    """Rings r < ``rings`` of overlap that keep the disk ``core`` (F,) bool a disk, with r + 1 not.

    The core (r = 0) is a disk and ``rings`` rings are not; bisection between
    the two finds such an r (the largest one when disk-ness only changes
    once with r, the usual case of an overlap that starts to wrap around a
    hole). ``excluded`` faces are in no set (:func:`overlap_patches`). Returns (r, faces, loops, euler, is_disk).
    """
    sets = [core]
    for _ in range(rings - 1):
        sets.append(graph.grow(sets[-1], 1))

    def attempt(r):
        inside = graph.close(sets[r], protected) if r > 0 else sets[0]
        if excluded is not None:
            inside = inside & ~excluded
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
