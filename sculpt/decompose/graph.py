"""The connectivity of the target mesh: vertex-face incidence, the face dual graph, growth by
rings of faces, and the topology of a face set (boundary loops, Euler characteristic, disk test)."""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

from ..geometry.mesh import boundary_loops, edges_of, face_pairs, walk_loops

#: Most rounds of filling enclosed pieces and pinch vertices of a grown face set (each round only
#: adds faces; the bound ends a set that keeps changing).
CLOSE_ROUNDS = 20


def vertex_face_incidence(F: np.ndarray, n_vertices: int) -> sp.csr_matrix:
    """(F, V) 0/1 matrix: face f uses vertex v."""
    rows = np.repeat(np.arange(len(F)), 3)
    return sp.csr_matrix((np.ones(3 * len(F)), (rows, F.ravel())), shape=(len(F), n_vertices))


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

    def close(self, inside: np.ndarray, protected: np.ndarray | None, max_rounds: int = CLOSE_ROUNDS) -> np.ndarray:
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
        return loops, chi, is_disk(loops, chi, count)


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
    return loops, chi, is_disk(loops, chi, count)


def is_disk(loops: list[np.ndarray], chi: int, edge_use: np.ndarray) -> bool:
    """A face set is a disk: one boundary loop that visits no vertex twice (no pinch vertex),
    Euler characteristic 1 and no edge used by more than two of its faces (``edge_use`` per edge)."""
    simple = all(len(np.unique(l)) == len(l) for l in loops)
    return bool(len(loops) == 1 and simple and chi == 1 and not np.any(edge_use > 2))
