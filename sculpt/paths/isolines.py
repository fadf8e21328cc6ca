"""Isolines of a piecewise-linear field: marching triangles, chaining, resampling, level choice.

A field z (n,) given at the vertices is linear on each triangle, so its
level set ``z = c`` crosses a triangle in one straight segment between two
edge points. A vertex counts as *above* when ``z >= c``; an edge is crossed
when its two ends differ, which handles levels through vertices without
special cases. Segments of neighbouring triangles share their edge point and
are chained into ordered polylines (open ones run boundary to boundary,
closed ones are loops). Every polyline point is stored with the face it lies
in and its barycentric coordinates there, so resampled points lie exactly on
the surface.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .defaults import DEFAULT_MAX_TURN
from .laplacian import face_gradient


@dataclass
class Curve:
    """One chained isoline.

    points : (k, 3) the chain's edge points (m)
    seg_face : (k - 1,) face of each segment
    seg_bary : (k - 1, 2, 3) barycentric coordinates of each segment's two
        ends in its face
    closed : the chain is a loop (``points[0] == points[-1]``)
    level : the field value
    """

    points: np.ndarray
    seg_face: np.ndarray
    seg_bary: np.ndarray
    closed: bool
    level: float

    @property
    def length(self) -> float:
        return float(np.linalg.norm(np.diff(self.points, axis=0), axis=1).sum())

    def reversed(self) -> "Curve":
        return Curve(self.points[::-1].copy(), self.seg_face[::-1].copy(), self.seg_bary[::-1, ::-1].copy(),
                     self.closed, self.level)

    def rolled(self, start: int) -> "Curve":
        """A closed curve restarted at point ``start`` (same loop, same direction)."""
        if not self.closed or start == 0:
            return self
        m = len(self.seg_face)
        idx = (np.arange(m) + start) % m
        pts = self.points[:-1][np.concatenate([idx, idx[:1]])]
        return Curve(pts, self.seg_face[idx], self.seg_bary[idx], True, self.level)


@dataclass
class Path:
    """A resampled path: points (k, 3), face (k,), bary (k, 3), value (k,), closed flag."""

    points: np.ndarray
    face: np.ndarray
    bary: np.ndarray
    value: np.ndarray
    closed: bool = False

    @property
    def length(self) -> float:
        return float(np.linalg.norm(np.diff(self.points, axis=0), axis=1).sum())

    def reversed(self) -> "Path":
        return Path(self.points[::-1].copy(), self.face[::-1].copy(), self.bary[::-1].copy(),
                    self.value[::-1].copy(), self.closed)


def unique_edges(F: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Undirected edges (e, 2) (sorted ends) and the edge id (m, 3) of face slot k = (F[:, k], F[:, k+1])."""
    F = np.asarray(F, dtype=np.int64)
    a, b = F.ravel(), np.roll(F, -1, axis=1).ravel()
    lo, hi = np.minimum(a, b), np.maximum(a, b)
    n = int(F.max()) + 1 if F.size else 1
    keys, inv = np.unique(lo * n + hi, return_inverse=True)   # one int64 key per edge: faster than axis=0
    return np.stack([keys // n, keys % n], axis=1), inv.reshape(-1, 3)


class Marcher:
    """Level sets of one field on one mesh (edge table built once, many levels)."""

    def __init__(self, V: np.ndarray, F: np.ndarray, z: np.ndarray):
        self.V = np.asarray(V, dtype=np.float64)
        self.F = np.asarray(F, dtype=np.int64)
        self.z = np.asarray(z, dtype=np.float64)
        self.E, self.face_edges = unique_edges(self.F)
        zf = self.z[self.F]
        self.zmin, self.zmax = zf.min(axis=1), zf.max(axis=1)

    def curves(self, level: float, min_length: float = 0.0) -> list[Curve]:
        """Chained isolines at ``level``, in a deterministic order.

        Open chains come first, each starting at its end with the smaller
        edge id, then loops starting at their smallest edge id. Chains
        shorter than ``min_length`` (m) are dropped.
        """
        c = float(level)
        faces = np.flatnonzero((self.zmin < c) & (self.zmax >= c))
        if len(faces) == 0:
            return []
        n1, n2, b1, b2, P, inc = self._crossings(c, faces)
        out = []
        for chain_nodes, cs, flip in _chains(n1, n2, inc):
            closed = len(chain_nodes) > 2 and chain_nodes[-1] == chain_nodes[0]
            bary = np.stack([b1[cs], b2[cs]], axis=1)
            bary[flip] = bary[flip][:, ::-1]
            curve = Curve(P[np.array(chain_nodes)], faces[cs], bary, closed, c)
            if curve.length >= min_length:
                out.append(curve)
        return out

    def _crossings(self, c: float, faces: np.ndarray):
        """The level-``c`` segments of the crossed ``faces`` (k,): their two end nodes n1, n2 (k,)
        (one node per crossed edge), the ends' bary in the face (k, 3) each, the node positions
        P (nodes, 3) and the incidence (nodes, 2) of nodes to segments (-1: none)."""
        tri = self.F[faces]
        above = self.z[tri] >= c                                    # (k, 3)
        cross = above != np.roll(above, -1, axis=1)                 # slot j: edge (j, j+1)
        # exactly two crossed slots per face; first and second
        s1 = np.argmax(cross, axis=1)
        s2 = 2 - np.argmax(cross[:, ::-1], axis=1)
        r = np.arange(len(faces))
        za = self.z[tri]

        def node(slot):
            a, b = slot, (slot + 1) % 3
            t = (c - za[r, a]) / (za[r, b] - za[r, a])
            bary = np.zeros((len(faces), 3))
            bary[r, a] = 1.0 - t
            bary[r, b] = t
            return self.face_edges[faces, slot], bary

        e1, b1 = node(s1)
        e2, b2 = node(s2)
        # node positions, one per crossed edge
        nodes, inv = np.unique(np.concatenate([e1, e2]), return_inverse=True)
        n1, n2 = inv[: len(faces)], inv[len(faces):]
        Ea = self.E[nodes]
        zt = self.z[Ea]
        t = (c - zt[:, 0]) / (zt[:, 1] - zt[:, 0])
        P = self.V[Ea[:, 0]] + t[:, None] * (self.V[Ea[:, 1]] - self.V[Ea[:, 0]])
        # incidence: each node has one or two segments
        inc = np.full((len(nodes), 2), -1, dtype=np.int64)
        ends = np.concatenate([n1, n2])
        segs = np.concatenate([r, r])
        order = np.argsort(ends, kind="stable")
        ends, segs = ends[order], segs[order]
        first = np.ones(len(ends), dtype=bool)
        first[1:] = ends[1:] != ends[:-1]
        inc[ends[first], 0] = segs[first]
        inc[ends[~first], 1] = segs[~first]
        return n1, n2, b1, b2, P, inc


def _chains(n1: np.ndarray, n2: np.ndarray, inc: np.ndarray):
    """Segments chained through their shared nodes: per chain its nodes (list), its segments (s,)
    in walk order and whether each is walked from n2 to n1 (s,) bool. Open chains first, each
    from its end with the smaller node id, then loops from their smallest node id."""
    deg = (inc >= 0).sum(axis=1)
    used = np.zeros(len(n1), dtype=bool)
    n1l, n2l, incl = n1.tolist(), n2.tolist(), inc.tolist()
    starts = np.concatenate([np.flatnonzero(deg == 1), np.flatnonzero(deg == 2)]).tolist()
    for start in starts:
        seg0 = incl[start][0]
        if used[seg0] and (incl[start][1] < 0 or used[incl[start][1]]):
            continue
        chain_nodes = [start]
        chain_segs = []
        chain_flip = []
        cur = start
        seg = seg0 if not used[seg0] else incl[start][1]
        while seg >= 0 and not used[seg]:
            used[seg] = True
            forward = n1l[seg] == cur
            nxt = n2l[seg] if forward else n1l[seg]
            chain_segs.append(seg)
            chain_flip.append(not forward)
            chain_nodes.append(nxt)
            cur = nxt
            a, b = incl[cur]
            seg = b if a == seg else a
        yield chain_nodes, np.array(chain_segs, dtype=np.int64), np.array(chain_flip, dtype=bool)


def _normal_angle(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Angles (k,) (rad) between the rows of two (k, 3) arrays of unit vectors (stable near 0 and pi)."""
    return np.arctan2(np.linalg.norm(np.cross(a, b), axis=1), np.einsum("ij,ij->i", a, b))


def resample(curve: Curve, step: float, normals: tuple[np.ndarray, np.ndarray] | None = None,
             max_turn: float = DEFAULT_MAX_TURN, min_step: float | None = None) -> Path:
    """Points evenly spaced by arc length, at most ``step`` (m) apart, both ends kept.

    Without ``normals`` the points divide the curve into equal arc lengths.
    With ``normals = (F, VN)`` (the faces the curve's ``seg_face`` index and
    unit vertex normals (n, 3)), the spacing also bounds the turn of the
    interpolated surface normal ``n = normalise(sum_i bary_i VN_i)`` between
    consecutive points by ``max_turn`` (rad), so the step shrinks where the
    normal turns fast (a crease of the mesh) -- but never below
    ``min_step`` (default ``step / 4``), where the turn is left larger.

    How: along a straight piece of a face, ``n`` is a normalised linear
    blend of its end normals, so it runs along the great circle between them
    and its total turn is their angle ``theta``. Every raw segment is split
    where that blend has turned by equal angles (``t = sin phi / (sin phi +
    sin(theta - phi))``, at most ``max_turn / 8`` per piece), and the curve
    is reparametrised by ``tau = s / step + phi / max_turn`` (arc length s,
    cumulative normal turn phi), its density capped at ``1 / min_step``.
    Points at equal steps of tau, ``n = ceil(tau_total)`` of them, are then
    at most ``step`` apart and turn by at most ``max_turn`` (up to the
    linearisation inside a piece), and at least ``min_step * tau_total / n``
    apart. A closed curve is resampled the same way (its seam is a point).

    Each point is interpolated inside its segment's face, so its barycentric
    coordinates reproduce it exactly (up to rounding).
    """
    P = curve.points
    seg = np.linalg.norm(np.diff(P, axis=0), axis=1)
    m = len(seg)
    min_step = 0.25 * step if min_step is None else min_step
    theta, pieces = _normal_turns(curve, normals, max_turn, m)
    j_node, t_node, s_node, phi_node = _piece_nodes(seg, theta, pieces, m)
    j, u, pts, n = _even_in_tau(P, j_node, t_node, s_node, phi_node, step, max_turn, min_step)
    bary = (1.0 - u)[:, None] * curve.seg_bary[j, 0] + u[:, None] * curve.seg_bary[j, 1]
    if curve.closed:       # the seam: the last point is the first, exactly
        pts[-1], bary[-1], j[-1] = pts[0], bary[0], j[0]
    return Path(pts, curve.seg_face[j].copy(), bary, np.full(n, curve.level), curve.closed)


#: Each raw segment is split into pieces turning the normal by at most this fraction of ``max_turn``.
PIECE_TURN_FRACTION = 8.0


def _normal_turns(curve: Curve, normals, max_turn: float, m: int) -> tuple[np.ndarray, np.ndarray]:
    """Turn (m,) rad of the interpolated normal along each of the curve's m segments, and the number
    of pieces (m,) each is split into (0 turn and one piece each without ``normals``)."""
    if normals is None or not m:
        return np.zeros(m), np.ones(m, dtype=np.int64)
    F, VN = normals
    NV = VN[F[curve.seg_face]]                                        # (m, 3, 3)
    n0 = np.einsum("ij,ijk->ik", curve.seg_bary[:, 0], NV)
    n1 = np.einsum("ij,ijk->ik", curve.seg_bary[:, 1], NV)
    n0 /= np.maximum(np.linalg.norm(n0, axis=1), 1e-300)[:, None]
    n1 /= np.maximum(np.linalg.norm(n1, axis=1), 1e-300)[:, None]
    theta = _normal_angle(n0, n1)
    pieces = np.maximum(1, np.ceil(theta / (max_turn / PIECE_TURN_FRACTION) - 1e-9)).astype(np.int64)
    return theta, pieces


def _piece_nodes(seg: np.ndarray, theta: np.ndarray, pieces: np.ndarray, m: int):
    """The nodes of the pieces: segment (p + 1,), parameter t in it (p + 1,), arc length (p + 1,) and
    cumulative normal turn (p + 1,); the first node of every piece, then the curve's end."""
    j_of = np.repeat(np.arange(m), pieces)
    i_in = np.arange(len(j_of)) - np.repeat(np.cumsum(pieces) - pieces, pieces)
    phi = theta[j_of] * i_in / pieces[j_of]
    th = theta[j_of]
    with np.errstate(invalid="ignore", divide="ignore"):
        t_node = np.where(th > 1e-12, np.sin(phi) / (np.sin(phi) + np.sin(th - phi)), i_in / pieces[j_of])
    t_node = np.concatenate([t_node, [1.0]])
    j_node = np.concatenate([j_of, [max(m - 1, 0)]])
    s_node = np.concatenate([[0.0], np.cumsum(seg)])[np.minimum(j_node, m)] if m else np.zeros(1)
    s_node = s_node + t_node * (seg[j_node] if m else 0.0)
    phi_node = np.concatenate([[0.0], np.cumsum(theta[j_of] / pieces[j_of])])
    return j_node, t_node, s_node, phi_node


def _even_in_tau(P, j_node, t_node, s_node, phi_node, step: float, max_turn: float, min_step: float):
    """Points at equal steps of tau = s / step + phi / max_turn (density capped at 1 / min_step):
    their segment j (n,), parameter u in it (n,), positions (n, 3) and count n."""
    ds, dphi = np.diff(s_node), np.diff(phi_node)
    s_cum = s_node
    straight = np.ones(len(ds))          # chord / arc of the output step each piece falls in
    for _ in range(2):
        # where a step bends round a crease its chord is shorter than its arc: the second round
        # lengthens such steps' arcs so the chord, too, stays at least about min_step
        dtau = np.minimum(ds / step + dphi / max_turn, ds * straight / min_step)
        tau = np.concatenate([[0.0], np.cumsum(dtau)])
        n = max(2, int(np.ceil(tau[-1] - 1e-9)) + 1)
        target = np.linspace(0.0, tau[-1], n)
        q = np.clip(np.searchsorted(tau, target, side="right") - 1, 0, len(dtau) - 1)
        w = np.clip((target - tau[q]) / np.where(dtau[q] > 0, dtau[q], 1.0), 0.0, 1.0)
        # a piece lies in one segment; its end node is segment j at t, or the next segment's start (t = 1 of j)
        j = j_node[q]
        t_end = np.where(j_node[q + 1] == j, t_node[q + 1], 1.0)
        u = np.clip(t_node[q] + w * (t_end - t_node[q]), 0.0, 1.0)
        pts = P[j] + u[:, None] * (P[j + 1] - P[j])
        arc = np.diff(s_cum[q] + w * (s_cum[q + 1] - s_cum[q]))
        chord = np.linalg.norm(np.diff(pts, axis=0), axis=1)
        ratio = np.where(arc > 0, chord / np.maximum(arc, 1e-300), 1.0)
        if n <= 2 or ratio[:-1].min() * arc[:-1].min() >= 0.999 * min_step or np.all(straight < 1):
            break
        bent = np.flatnonzero((ratio < 0.999) & (chord < min_step))
        for k in bent.tolist():            # few steps bend round creases; their pieces get the ratio
            straight[q[k]:q[k + 1] + 1] = np.minimum(straight[q[k]:q[k + 1] + 1], ratio[k])
        if not len(bent):
            break
    return j, u, pts, n


def levels_even(n: int, lo: float = 0.0, hi: float = 1.0) -> np.ndarray:
    """n levels at the middles of n equal slices of [lo, hi]: ``lo + (k + 1/2)(hi - lo)/n``."""
    return lo + (np.arange(n) + 0.5) * (hi - lo) / n


def levels_for_spacing(V: np.ndarray, F: np.ndarray, z: np.ndarray, spacing: float, lo: float = 0.0,
                       hi: float = 1.0, bins: int = 2048, max_levels: int = 5000) -> np.ndarray:
    """Levels whose isolines are at most ``spacing`` (m) apart everywhere (first-order estimate).

    Between levels c and c + dc two isolines are ``dc / |grad z|`` apart
    where they cross a face. With ``g(c)`` the smallest gradient magnitude
    among the faces whose value range meets a thin bin around c, the
    distance ``D(c) = int_lo^c dc' / g(c')`` bounds the spacing of any two
    isolines from above; levels are placed at equal steps of D, at most
    ``spacing`` apart, the first and last half a step from ``lo`` and ``hi``.
    The caller measures the real spacing afterwards (:mod:`.coverage`).
    """
    V = np.asarray(V, dtype=np.float64)
    F = np.asarray(F, dtype=np.int64)
    g = np.linalg.norm(face_gradient(V, F, z), axis=1)
    zf = z[F]
    zmin, zmax = zf.min(axis=1), zf.max(axis=1)
    ok = (g > 0) & (zmax > lo) & (zmin < hi)
    b0 = np.clip(np.floor((zmin[ok] - lo) / (hi - lo) * bins), 0, bins - 1).astype(np.int64)
    b1 = np.clip(np.floor((zmax[ok] - lo) / (hi - lo) * bins), 0, bins - 1).astype(np.int64)
    cnt = b1 - b0 + 1
    rep = np.repeat(np.arange(len(b0)), cnt)
    bin_of = b0[rep] + (np.arange(rep.size) - np.repeat(np.cumsum(cnt) - cnt, cnt))
    gmin = np.full(bins, np.inf)
    np.minimum.at(gmin, bin_of, g[ok][rep])
    # a bin no face meets (a plateau in z) adds no distance
    inv = np.where(np.isfinite(gmin), 1.0 / gmin, 0.0)
    dc = (hi - lo) / bins
    D = np.concatenate([[0.0], np.cumsum(inv * dc)])
    total = D[-1]
    n = int(min(max_levels, max(1, np.ceil(total / spacing - 1e-9))))
    targets = (np.arange(n) + 0.5) * total / n
    grid = lo + np.arange(bins + 1) * dc
    return np.interp(targets, D, grid)
