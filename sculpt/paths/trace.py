"""Straightest geodesics on a triangle mesh, traced face by face (for the short strokes of Section 7.1).

A walker starts at a surface point (face, barycentric coordinates) with a
tangent direction and walks a given arc length in a straight line: inside a
face along the face plane; across an edge it carries on in the neighbouring
face with the direction *unfolded* about the shared edge (same component
along the edge, same magnitude across it), which is the straightest
geodesic of Polthier & Schmies (1998) away from vertices. A walker that
reaches an edge without a neighbour (the patch boundary) stops there and
keeps the arc length it could not walk. Every recorded piece lies in one
face, so its points are exact surface points, consecutive pieces share
their edge point (no jumps), and the arc length walked is exactly the one
asked for (or what the boundary allowed).

All walkers advance together, one face crossing per round (vectorised over
walkers; the rounds are bounded by the longest walk in faces).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .isolines import unique_edges


def face_adjacency(F: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Neighbour face (m, 3) across face slot j = edge (F[:, j], F[:, j+1]) (-1 on the boundary) and its slot there."""
    F = np.asarray(F, dtype=np.int64)
    _, fe = unique_edges(F)
    flat = fe.ravel()
    order = np.argsort(flat, kind="stable")
    e_sorted = flat[order]
    nb_face = np.full(flat.size, -1, dtype=np.int64)
    nb_slot = np.full(flat.size, -1, dtype=np.int64)
    pair = np.flatnonzero(e_sorted[1:] == e_sorted[:-1])     # manifold edges: exactly two face slots
    a, b = order[pair], order[pair + 1]
    nb_face[a], nb_slot[a] = b // 3, b % 3
    nb_face[b], nb_slot[b] = a // 3, a % 3
    return nb_face.reshape(-1, 3), nb_slot.reshape(-1, 3)


@dataclass
class Walk:
    """Result of :func:`trace` for k walkers.

    seg_walker, seg_face : (s,) walker and face of every recorded piece, grouped by walker in walk order
    seg_bary : (s, 2, 3) barycentric coordinates of each piece's two ends in its face
    face, bary, direction : (k,), (k, 3), (k, 3) the walkers' end states (to walk on)
    entry : (k,) slot of the vertex opposite the edge each walker last came in by (-1: none)
    short : (k,) arc length (m) a walker could not walk (it reached the boundary), else 0
    """

    seg_walker: np.ndarray
    seg_face: np.ndarray
    seg_bary: np.ndarray
    face: np.ndarray
    bary: np.ndarray
    direction: np.ndarray
    entry: np.ndarray
    short: np.ndarray


#: A walker that makes no progress in this many face crossings is stuck at a vertex: it stops there
#: as at the boundary.
STUCK_CROSSINGS = 64


def trace(V: np.ndarray, F: np.ndarray, adjacency, face: np.ndarray, bary: np.ndarray, direction: np.ndarray,
          length: np.ndarray, entry: np.ndarray | None = None, max_rounds: int = 100000) -> Walk:
    """Walk ``length`` (k,) m from the points (face (k,), bary (k, 3)) along ``direction`` (k, 3).

    ``direction`` is projected into the starting face's plane. ``adjacency``
    is :func:`face_adjacency` of F. A walker stuck at a vertex (no progress
    in :data:`STUCK_CROSSINGS` crossings) stops there like at the boundary.
    """
    V = np.asarray(V, dtype=np.float64)
    F = np.asarray(F, dtype=np.int64)
    nb_face, nb_slot = adjacency
    f, b, r, ent, d = _start(V, F, face, bary, direction, length, entry)
    k = len(f)
    short = np.zeros(k)
    stuck = np.zeros(k, dtype=np.int64)
    active = np.flatnonzero(r > 0)
    rec_w, rec_f, rec_b = [], [], []
    for _ in range(max_rounds):
        if len(active) == 0:
            break
        fa, ba, ra = f[active], b[active], r[active]
        i_out, walk, b_end, cross = _walk_in_face(V, F, fa, ba, d[active], ra, ent[active])
        rec_w.append(active)
        rec_f.append(fa)
        rec_b.append(np.stack([ba, b_end], axis=1))
        r[active] = ra - walk
        b[active] = b_end
        stuck[active] = np.where(walk > 1e-12, 0, stuck[active] + 1)
        # crossings: the edge opposite vertex i_out is slot (i_out + 1) % 3
        cw = active[cross]
        slot = (i_out[cross] + 1) % 3
        g = nb_face[f[cw], slot]
        gs = nb_slot[f[cw], slot]
        at_boundary = (g < 0) | (stuck[cw] > STUCK_CROSSINGS)
        short[cw[at_boundary]] = r[cw[at_boundary]]
        r[cw[at_boundary]] = 0.0
        go = ~at_boundary
        if go.any():
            _cross_edges(V, F, f, b, d, ent, cw[go], slot[go], g[go], gs[go])
        active = active[r[active] > 0]
    else:                                   # rounds exhausted: whatever is left is short
        short[active] += r[active]
        r[active] = 0.0
    return Walk(*_pieces_by_walker(rec_w, rec_f, rec_b), f, b, d, ent, short)


def _start(V, F, face, bary, direction, length, entry):
    """The walkers' start state: face (k,), bary (k, 3), length left (k,), entry slot (k,) and unit
    direction (k, 3) in the starting face's plane (copies, advanced in place by :func:`trace`)."""
    k = len(face)
    f = np.asarray(face, dtype=np.int64).copy()
    b = np.asarray(bary, dtype=np.float64).copy()
    r = np.asarray(length, dtype=np.float64).copy()
    ent = np.full(k, -1, dtype=np.int64) if entry is None else np.asarray(entry, dtype=np.int64).copy()
    T = V[F[f]]
    n = np.cross(T[:, 1] - T[:, 0], T[:, 2] - T[:, 0])
    n /= np.maximum(np.linalg.norm(n, axis=1), 1e-300)[:, None]
    d = np.asarray(direction, dtype=np.float64)
    d = d - np.einsum("ij,ij->i", d, n)[:, None] * n
    d /= np.maximum(np.linalg.norm(d, axis=1), 1e-300)[:, None]
    return f, b, r, ent, d


def _walk_in_face(V, F, fa, ba, da, ra, ea):
    """One straight walk inside the current faces ``fa`` (a,) from ``ba`` (a, 3) along ``da`` (a, 3):
    up to the length left ``ra`` (a,) or the first edge the walker leaves by (not the one it came
    in by, opposite slot ``ea``). Returns the slot of the vertex opposite that edge (a,), the arc
    length walked (a,), the end bary (a, 3) and whether the walker crosses the edge (a,)."""
    rows = np.arange(3)
    T = V[F[fa]]
    e1, e2 = T[:, 1] - T[:, 0], T[:, 2] - T[:, 0]
    g11, g12, g22 = (np.einsum("ij,ij->i", e1, e1), np.einsum("ij,ij->i", e1, e2),
                     np.einsum("ij,ij->i", e2, e2))
    r1, r2 = np.einsum("ij,ij->i", da, e1), np.einsum("ij,ij->i", da, e2)
    det = np.maximum(g11 * g22 - g12 * g12, 1e-300)
    c1, c2 = (g22 * r1 - g12 * r2) / det, (g11 * r2 - g12 * r1) / det
    gam = np.stack([-(c1 + c2), c1, c2], axis=1)                    # d(bary)/ds (1/m)
    scale = np.abs(gam).max(axis=1, keepdims=True)
    leaving = (gam < -1e-12 * scale) & (rows[None, :] != ea[:, None])
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(leaving, np.maximum(ba, 0.0) / np.where(leaving, -gam, 1.0), np.inf)
    i_out = np.argmin(t, axis=1)
    t_out = t[np.arange(len(fa)), i_out]
    done = ra <= t_out
    walk = np.where(done, ra, t_out)
    b_end = ba + walk[:, None] * gam
    cross = ~done
    b_end[np.flatnonzero(cross), i_out[cross]] = 0.0
    b_end = np.maximum(b_end, 0.0)
    b_end /= b_end.sum(axis=1, keepdims=True)
    return i_out, walk, b_end, cross


def _cross_edges(V, F, f, b, d, ent, cw, slot, g, gs):
    """Move the walkers ``cw`` across the edge of their face's ``slot`` into the neighbour faces ``g``
    (where that edge is slot ``gs``), in place: the face, the bary of the edge point there, the
    direction unfolded about the edge (same component along it, same magnitude across it into
    ``g``) and the entry slot."""
    idx = np.arange(len(cw))
    fo = F[f[cw]]
    bo = b[cw]
    u_id, v_id = fo[idx, slot], fo[idx, (slot + 1) % 3]
    wu, wv = bo[idx, slot], bo[idx, (slot + 1) % 3]
    # in g the same edge is slot gs, walked the other way: (v, u); its opposite vertex is (gs + 2) % 3
    nb = np.zeros((len(cw), 3))
    nb[idx, gs] = wv
    nb[idx, (gs + 1) % 3] = wu
    opp = (gs + 2) % 3
    Pu, Pv = V[u_id], V[v_id]
    Pw = V[F[g, opp]]
    e = Pv - Pu
    e /= np.maximum(np.linalg.norm(e, axis=1), 1e-300)[:, None]
    dd = d[cw]
    de = np.einsum("ij,ij->i", dd, e)
    across = np.linalg.norm(dd - de[:, None] * e, axis=1)
    mg = (Pw - Pu) - np.einsum("ij,ij->i", Pw - Pu, e)[:, None] * e
    mg /= np.maximum(np.linalg.norm(mg, axis=1), 1e-300)[:, None]
    dn = de[:, None] * e + across[:, None] * mg
    d[cw] = dn / np.maximum(np.linalg.norm(dn, axis=1), 1e-300)[:, None]
    f[cw], b[cw], ent[cw] = g, nb, opp


def _pieces_by_walker(rec_w, rec_f, rec_b):
    """The recorded pieces (walker, face, bary of both ends) of all rounds, grouped by walker, rounds in order."""
    if not rec_w:
        return np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros((0, 2, 3))
    w = np.concatenate(rec_w)
    sf = np.concatenate(rec_f)
    sb = np.concatenate(rec_b)
    order = np.argsort(w, kind="stable")
    return w[order], sf[order], sb[order]
