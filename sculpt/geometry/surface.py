"""Closest points and signed distances to a triangle mesh, in batch.

One :class:`SurfaceDistance` is built per mesh (a bounding-volume hierarchy
over its faces, plus angle-weighted vertex and edge pseudonormals) and then
queried with arrays of points. Every stage that snaps points to a surface or
measures clearance to the clay uses it.

Sign convention (the one used throughout sculpt): **negative inside**, i.e.
on the side opposite to the faces' normals (counter-clockwise winding seen
from outside). The sign comes from the pseudonormal of the closest feature
(Baerentzen & Aanaes 2005), which is exact for closed, consistently oriented
meshes and well defined near open ones.

The query is exact (the closest point of the closest face, in double
precision; it agrees with libigl's AABB ``squared_distance`` to ~1e-17 m):
a binary tree of axis-aligned boxes (faces split by the surface area
heuristic over binned centroids, at most 4 a leaf) traversed nearest box
first, the point-
triangle step by Voronoi regions (Ericson, Real-Time Collision Detection,
5.1.5), compiled with numba and run over the points in parallel; ``signed``
also takes the feature's pseudonormal, the sign and the gradient in the same
compiled loop. A box is skipped only when it is strictly farther than the
best face so far, and among faces at exactly the same distance the lowest
index wins, so every point's answer depends on that point alone: not on the
batch, its order or the number of threads (same inputs, same bytes).

``signed(P, cutoff=c)`` answers points farther than ``c`` outside the mesh's
bounding box with that box distance (a positive lower bound) without touching
the tree; distance penalties with a margin below ``c`` see no difference.
``hint=faces`` starts each point's search from a face likely to be its closest
(an earlier answer nearby: the optimiser's points move little between two
evaluations), which prunes the tree sooner and never changes the answer;
``closest(P, within=r)`` searches no farther than r.

Speed (81,920-face sphere of radius 70 mm, 70,000 loop-tool samples 2 mm
inside to 28 mm outside, 2 shared cores with one busy): ``signed`` 1.8 us
per point of CPU time (the tree search 1.6) against 5.7 us with libigl's
AABB (libigl 2.6, 3.9 us of it in its ``squared_distance``). The cost grows with the distance from a round surface:
more boxes are then about as near as the best face. The first call in a
process compiles the kernels (~15 s) or loads them from numba's on-disk cache
(~0.2 s). Numba's threading layer is a fork-safe one (:mod:`sculpt.core.jit`);
it must not be called from several Python threads at once.
"""

from __future__ import annotations

import numpy as np

from ..core.jit import njit, prange

LEAF_FACES = 4          # at most this many faces in a leaf of the tree
SPLIT_BINS = 12         # candidate splits per axis and node of the tree (surface area heuristic)
MAX_SAH_DEPTH = 48      # below this depth median splits: depth <= 48 + log2(F), the stacks hold 128
_NO_FACE = np.iinfo(np.int64).max


def face_normals(V: np.ndarray, F: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit face normals (F, 3) and face areas (F,)."""
    n = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    a = np.linalg.norm(n, axis=1)
    return n / np.where(a > 0, a, 1.0)[:, None], 0.5 * a


def corner_angles(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """Interior angle (F, 3) at each corner of each triangle (rad)."""
    out = np.empty(F.shape, dtype=np.float64)
    for k in range(3):
        a = V[F[:, (k + 1) % 3]] - V[F[:, k]]
        b = V[F[:, (k + 2) % 3]] - V[F[:, k]]
        cos = np.einsum("ij,ij->i", a, b) / np.maximum(np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1), 1e-300)
        out[:, k] = np.arccos(np.clip(cos, -1.0, 1.0))
    return out


def vertex_normals(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """Angle-weighted unit vertex normals (V, 3) (the vertex pseudonormals)."""
    fn, _ = face_normals(V, F)
    w = corner_angles(V, F)
    vn = np.zeros_like(V, dtype=np.float64)
    for k in range(3):
        np.add.at(vn, F[:, k], fn * w[:, k:k + 1])
    n = np.linalg.norm(vn, axis=1)
    return vn / np.where(n > 0, n, 1.0)[:, None]


def barycentric(P: np.ndarray, A: np.ndarray, B: np.ndarray, C: np.ndarray) -> np.ndarray:
    """Barycentric coordinates (N, 3) of points P in triangles (A, B, C), each (N, 3)."""
    v0, v1, v2 = B - A, C - A, P - A
    d00 = np.einsum("ij,ij->i", v0, v0)
    d01 = np.einsum("ij,ij->i", v0, v1)
    d11 = np.einsum("ij,ij->i", v1, v1)
    d20 = np.einsum("ij,ij->i", v2, v0)
    d21 = np.einsum("ij,ij->i", v2, v1)
    den = d00 * d11 - d01 * d01
    den = np.where(np.abs(den) > 0, den, 1.0)
    v = (d11 * d20 - d01 * d21) / den
    w = (d00 * d21 - d01 * d20) / den
    return np.stack([1.0 - v - w, v, w], axis=1)


def morton_key(P: np.ndarray, lo: np.ndarray, hi: np.ndarray, bits: int = 10) -> np.ndarray:
    """Morton (z-order) keys (N,) uint64 of points P (N, 3) quantised in the box [lo, hi]
    (``bits`` <= 21 per axis)."""
    g = np.clip((P - lo) / np.maximum(hi - lo, 1e-12), 0.0, 1.0 - 1e-9)
    c = (g * (1 << bits)).astype(np.uint64)
    # spread each coordinate's bits three apart (bit b goes to bit 3b), then interleave the axes
    for shift, mask in ((32, 0x1F00000000FFFF), (16, 0x1F0000FF0000FF), (8, 0x100F00F00F00F00F),
                        (4, 0x10C30C30C30C30C3), (2, 0x1249249249249249)):
        c = (c | (c << np.uint64(shift))) & np.uint64(mask)
    return c[:, 0] | (c[:, 1] << np.uint64(1)) | (c[:, 2] << np.uint64(2))


@njit(cache=True)
def _node_bounds(order, a, b, tri_lo, tri_hi, centroid, box, node, clo, chi):
    """The box of the faces ``order[a:b]`` into ``box[node]`` [lo, hi], and the bounds of their
    centroids into ``clo``, ``chi`` (3,)."""
    for k in range(3):
        lo, hi, clo[k], chi[k] = np.inf, -np.inf, np.inf, -np.inf
        for i in range(a, b):
            f = order[i]
            lo = min(lo, tri_lo[f, k])
            hi = max(hi, tri_hi[f, k])
            clo[k] = min(clo[k], centroid[f, k])
            chi[k] = max(chi[k], centroid[f, k])
        box[node, k], box[node, 3 + k] = lo, hi


@njit(cache=True)
def _sah_split(order, a, b, k, clo, chi, tri_lo, tri_hi, centroid, bin_box, bin_count, left_area, left_count):
    """The cheapest split of the faces ``order[a:b]`` across axis k at a boundary of
    ``len(bin_count)`` centroid bins: (cost, split coordinate), cost inf when no split has
    faces on both sides. Cost = area x faces, summed over both sides; the bin arrays are
    scratch."""
    n_bins = len(bin_count)
    best_cost, best_split = np.inf, 0.0
    extent = chi[k] - clo[k]
    if not extent > 0.0:
        return best_cost, best_split
    bin_box[:, :3], bin_box[:, 3:], bin_count[:] = np.inf, -np.inf, 0
    for i in range(a, b):
        f = order[i]
        j = min(n_bins - 1, int((centroid[f, k] - clo[k]) / extent * n_bins))
        bin_count[j] += 1
        for q in range(3):
            bin_box[j, q] = min(bin_box[j, q], tri_lo[f, q])
            bin_box[j, 3 + q] = max(bin_box[j, 3 + q], tri_hi[f, q])
    # areas of the boxes left of each bin boundary (a sweep from the left) ...
    l0, l1, l2, h0, h1, h2, c = np.inf, np.inf, np.inf, -np.inf, -np.inf, -np.inf, 0
    for j in range(n_bins - 1):
        l0, l1, l2 = min(l0, bin_box[j, 0]), min(l1, bin_box[j, 1]), min(l2, bin_box[j, 2])
        h0, h1, h2 = max(h0, bin_box[j, 3]), max(h1, bin_box[j, 4]), max(h2, bin_box[j, 5])
        c += bin_count[j]
        e0, e1, e2 = h0 - l0, h1 - l1, h2 - l2
        left_area[j], left_count[j] = (e0 * e1 + e1 * e2 + e2 * e0) if c > 0 else 0.0, c
    # ... and right of it (from the right)
    l0, l1, l2, h0, h1, h2, c = np.inf, np.inf, np.inf, -np.inf, -np.inf, -np.inf, 0
    for j in range(n_bins - 1, 0, -1):
        l0, l1, l2 = min(l0, bin_box[j, 0]), min(l1, bin_box[j, 1]), min(l2, bin_box[j, 2])
        h0, h1, h2 = max(h0, bin_box[j, 3]), max(h1, bin_box[j, 4]), max(h2, bin_box[j, 5])
        c += bin_count[j]
        if c == 0 or left_count[j - 1] == 0:
            continue
        e0, e1, e2 = h0 - l0, h1 - l1, h2 - l2
        cost = left_area[j - 1] * left_count[j - 1] + (e0 * e1 + e1 * e2 + e2 * e0) * c
        if cost < best_cost:
            best_cost, best_split = cost, clo[k] + extent * j / n_bins
    return best_cost, best_split


@njit(cache=True)
def _partition(order, a, b, centroid, axis, has_split, split):
    """Sort the faces ``order[a:b]`` by centroid along ``axis`` (in place, stable) and return
    the first slot whose centroid is at or beyond ``split`` (without ``has_split``, or when one
    side would be empty: the median slot)."""
    part = order[a:b].copy()
    order[a:b] = part[np.argsort(centroid[part, axis], kind="mergesort")]
    m = a
    if has_split:
        while m < b and centroid[order[m], axis] < split:
            m += 1
    if m == a or m == b:
        m = (a + b) // 2
    return m


@njit(cache=True)
def _build_tree(tri_lo, tri_hi, centroid, leaf_faces, n_bins):
    """Box tree over faces, split by the surface area heuristic over ``n_bins`` bins of face
    centroids per axis (the median when that finds no split). Per node: its box (M, 6) [lo, hi],
    ``first`` (M,) (internal: index of the left child, the right one is next to it; leaf: first
    slot in ``order``), ``count`` (M,) faces of a leaf (0 for internal nodes); and ``order`` (F,)
    the faces in leaf order."""
    n = len(centroid)
    order = np.arange(n)
    box = np.empty((2 * n, 6))
    first = np.empty(2 * n, np.int64)
    count = np.zeros(2 * n, np.int64)
    st_node = np.empty(256, np.int64)
    st_a = np.empty(256, np.int64)
    st_b = np.empty(256, np.int64)
    st_depth = np.empty(256, np.int64)
    bin_box = np.empty((n_bins, 6))
    bin_count = np.empty(n_bins, np.int64)
    left_area = np.empty(n_bins)
    left_count = np.empty(n_bins, np.int64)
    clo = np.empty(3)
    chi = np.empty(3)
    st_node[0], st_a[0], st_b[0], st_depth[0] = 0, 0, n, 0
    sp, used = 1, 1
    while sp > 0:
        sp -= 1
        node, a, b, depth = st_node[sp], st_a[sp], st_b[sp], st_depth[sp]
        _node_bounds(order, a, b, tri_lo, tri_hi, centroid, box, node, clo, chi)
        if b - a <= leaf_faces:
            first[node], count[node] = a, b - a
            continue
        best_cost, best_axis, best_split = np.inf, -1, 0.0
        for k in range(3 if depth < MAX_SAH_DEPTH else 0):   # deeper: median splits, depth stays bounded
            cost, split = _sah_split(order, a, b, k, clo, chi, tri_lo, tri_hi, centroid,
                                     bin_box, bin_count, left_area, left_count)
            if cost < best_cost:
                best_cost, best_axis, best_split = cost, k, split
        axis = best_axis if best_axis >= 0 else int(np.argmax(chi - clo))
        m = _partition(order, a, b, centroid, axis, best_axis >= 0, best_split)
        first[node] = used
        st_node[sp], st_a[sp], st_b[sp], st_depth[sp] = used + 1, m, b, depth + 1
        st_node[sp + 1], st_a[sp + 1], st_b[sp + 1], st_depth[sp + 1] = used, a, m, depth + 1
        sp += 2
        used += 2
    return box[:used].copy(), first[:used].copy(), count[:used].copy(), order


@njit(cache=True)
def _refit_boxes(T, box, first, count):
    """Boxes of the tree of :func:`_build_tree` around the faces T (F, 9) (corners in leaf order),
    in place: children come after their parent, so one pass from the last node up suffices."""
    for node in range(len(box) - 1, -1, -1):
        if count[node] > 0:
            for k in range(3):
                lo, hi = np.inf, -np.inf
                for j in range(first[node], first[node] + count[node]):
                    for c in range(3):
                        x = T[j, 3 * c + k]
                        lo = min(lo, x)
                        hi = max(hi, x)
                box[node, k], box[node, 3 + k] = lo, hi
        else:
            a = first[node]
            for k in range(3):
                box[node, k] = min(box[a, k], box[a + 1, k])
                box[node, 3 + k] = max(box[a, 3 + k], box[a + 1, 3 + k])


@njit(cache=True, inline="always")
def _box_sq(box, node, p0, p1, p2):
    """Squared distance of point (p0, p1, p2) to the box of ``node`` (0 inside)."""
    d = 0.0
    t = max(box[node, 0] - p0, p0 - box[node, 3], 0.0)
    d += t * t
    t = max(box[node, 1] - p1, p1 - box[node, 4], 0.0)
    d += t * t
    t = max(box[node, 2] - p2, p2 - box[node, 5], 0.0)
    return d + t * t


@njit(cache=True, inline="always")
def _segment_point(p0, p1, p2, a0, a1, a2, b0, b1, b2):
    """Closest point of segment ab to p (for degenerate triangles)."""
    e0, e1, e2 = b0 - a0, b1 - a1, b2 - a2
    ee = e0 * e0 + e1 * e1 + e2 * e2
    t = 0.0
    if ee > 0.0:
        t = min(1.0, max(0.0, ((p0 - a0) * e0 + (p1 - a1) * e1 + (p2 - a2) * e2) / ee))
    return a0 + t * e0, a1 + t * e1, a2 + t * e2


@njit(cache=True, inline="always")
def _triangle_point(p0, p1, p2, T, j):
    """Closest point (x0, x1, x2) of triangle ``T[j]`` (corners a, b, c flattened) to p, by the
    Voronoi region of p (vertex, edge or face), and its squared distance."""
    a0, a1, a2, b0, b1, b2, c0, c1, c2 = T[j, 0], T[j, 1], T[j, 2], T[j, 3], T[j, 4], T[j, 5], T[j, 6], T[j, 7], T[j, 8]
    ab0, ab1, ab2 = b0 - a0, b1 - a1, b2 - a2
    ac0, ac1, ac2 = c0 - a0, c1 - a1, c2 - a2
    ap0, ap1, ap2 = p0 - a0, p1 - a1, p2 - a2
    d1 = ab0 * ap0 + ab1 * ap1 + ab2 * ap2
    d2 = ac0 * ap0 + ac1 * ap1 + ac2 * ap2
    bp0, bp1, bp2 = p0 - b0, p1 - b1, p2 - b2
    d3 = ab0 * bp0 + ab1 * bp1 + ab2 * bp2
    d4 = ac0 * bp0 + ac1 * bp1 + ac2 * bp2
    cp0, cp1, cp2 = p0 - c0, p1 - c1, p2 - c2
    d5 = ab0 * cp0 + ab1 * cp1 + ab2 * cp2
    d6 = ac0 * cp0 + ac1 * cp1 + ac2 * cp2
    vc = d1 * d4 - d3 * d2
    vb = d5 * d2 - d1 * d6
    va = d3 * d6 - d5 * d4
    if d1 <= 0.0 and d2 <= 0.0:                                     # vertex a
        x0, x1, x2 = a0, a1, a2
    elif d3 >= 0.0 and d4 <= d3:                                    # vertex b
        x0, x1, x2 = b0, b1, b2
    elif vc <= 0.0 and d1 >= 0.0 and d3 <= 0.0:                     # edge ab
        v = d1 / (d1 - d3)
        x0, x1, x2 = a0 + v * ab0, a1 + v * ab1, a2 + v * ab2
    elif d6 >= 0.0 and d5 <= d6:                                    # vertex c
        x0, x1, x2 = c0, c1, c2
    elif vb <= 0.0 and d2 >= 0.0 and d6 <= 0.0:                     # edge ac
        w = d2 / (d2 - d6)
        x0, x1, x2 = a0 + w * ac0, a1 + w * ac1, a2 + w * ac2
    elif va <= 0.0 and d4 - d3 >= 0.0 and d5 - d6 >= 0.0:           # edge bc
        w = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        x0, x1, x2 = b0 + w * (c0 - b0), b1 + w * (c1 - b1), b2 + w * (c2 - b2)
    elif va + vb + vc > 0.0:                                        # inside the face
        v = vb / (va + vb + vc)
        w = vc / (va + vb + vc)
        x0, x1, x2 = a0 + ab0 * v + ac0 * w, a1 + ab1 * v + ac1 * w, a2 + ab2 * v + ac2 * w
    else:                                                           # degenerate: nearest of its edges
        x0, x1, x2 = _segment_point(p0, p1, p2, a0, a1, a2, b0, b1, b2)
        best = (p0 - x0) ** 2 + (p1 - x1) ** 2 + (p2 - x2) ** 2
        for u0, u1, u2, w0, w1, w2 in ((b0, b1, b2, c0, c1, c2), (c0, c1, c2, a0, a1, a2)):
            y0, y1, y2 = _segment_point(p0, p1, p2, u0, u1, u2, w0, w1, w2)
            dy = (p0 - y0) ** 2 + (p1 - y1) ** 2 + (p2 - y2) ** 2
            if dy < best:
                x0, x1, x2, best = y0, y1, y2, dy
    e0, e1, e2 = p0 - x0, p1 - x1, p2 - x2
    return x0, x1, x2, e0 * e0 + e1 * e1 + e2 * e2


@njit(cache=True, inline="always")
def _search(p0, p1, p2, T, box, first, count, order, stack, stack_sq, hint, bound):
    """Closest face of point p in the tree: (squared distance, face, x0, x1, x2 closest point).

    ``hint``: a leaf slot (of ``order``) whose face is likely the closest (the answer of a
    nearby earlier query), or -1. Its distance starts the search as the bound to beat, so that
    fewer boxes are opened; the answer is the same (boxes as near as the bound are still
    searched, and ties still go to the lowest face index). ``bound``: a squared distance past
    which no face is wanted (inf: none); where no face is that near, face ``_NO_FACE``."""
    best, best_face = bound, _NO_FACE
    c0, c1, c2 = 0.0, 0.0, 0.0
    if hint >= 0:
        h0, h1, h2, dh = _triangle_point(p0, p1, p2, T, hint)
        if dh <= best:
            c0, c1, c2, best, best_face = h0, h1, h2, dh, order[hint]
    stack[0], stack_sq[0], sp = 0, 0.0, 1
    while sp > 0:
        sp -= 1
        node = stack[sp]
        if stack_sq[sp] > best:           # only strictly farther boxes are skipped (ties)
            continue
        if count[node] > 0:
            for j in range(first[node], first[node] + count[node]):
                x0, x1, x2, d = _triangle_point(p0, p1, p2, T, j)
                f = order[j]
                if d < best or (d == best and f < best_face):
                    best, best_face, c0, c1, c2 = d, f, x0, x1, x2
        else:
            left = first[node]
            dl = _box_sq(box, left, p0, p1, p2)
            dr = _box_sq(box, left + 1, p0, p1, p2)
            if dl <= dr:                  # push the nearer child last: it is searched first
                near, near_sq, far, far_sq = left, dl, left + 1, dr
            else:
                near, near_sq, far, far_sq = left + 1, dr, left, dl
            if far_sq <= best:
                stack[sp], stack_sq[sp] = far, far_sq
                sp += 1
            if near_sq <= best:
                stack[sp], stack_sq[sp] = near, near_sq
                sp += 1
    return best, best_face, c0, c1, c2


@njit(cache=True, parallel=True)
def _closest_in_tree(P, visit, hint, T, box, first, count, order, bound):
    """Closest face of each point P[i]: squared distance sq (N,), face (N,), closest point C (N, 3).
    The points are searched in the order ``visit`` (N,) (nearby points in a row share the tree's
    boxes in the cache); ``hint`` (N,): a leaf slot per point to start from, or -1; ``bound``
    (N,) squared distances (see ``_search``)."""
    N = len(P)
    sq = np.empty(N)
    face = np.empty(N, np.int64)
    C = np.empty((N, 3))
    for j in prange(N):
        i = visit[j]
        stack = np.empty(128, np.int64)
        stack_sq = np.empty(128)
        sq[i], face[i], C[i, 0], C[i, 1], C[i, 2] = _search(P[i, 0], P[i, 1], P[i, 2], T, box, first, count,
                                                            order, stack, stack_sq, hint[i], bound[i])
    return sq, face, C


@njit(cache=True, parallel=True)
def _signed_in_tree(P, visit, hint, T, box, first, count, order, V, F, fn, vn, en, tol):
    """Signed distance d (N,), face (N,), closest point C (N, 3) and gradient (N, 3) of each point,
    searched in the order ``visit`` from the leaf slots ``hint`` (as ``_closest_in_tree``).

    The sign is that of (P - C) . n with n the pseudonormal of the feature holding C: the edge
    whose opposite barycentric coordinate is the one below ``tol``, the vertex when two are
    (face normals fn (F, 3), vertex normals vn (V, 3), edge normals en (F, 3 edges, 3))."""
    N = len(P)
    out_d = np.empty(N)
    face = np.empty(N, np.int64)
    C = np.empty((N, 3))
    grad = np.empty((N, 3))
    for j in prange(N):
        i = visit[j]
        stack = np.empty(128, np.int64)
        stack_sq = np.empty(128)
        p0, p1, p2 = P[i, 0], P[i, 1], P[i, 2]
        sq, f, x0, x1, x2 = _search(p0, p1, p2, T, box, first, count, order, stack, stack_sq, hint[i], np.inf)
        ia, ib, ic = F[f, 0], F[f, 1], F[f, 2]
        # barycentric coordinates of C in face f (the formula of ``barycentric``)
        v00, v01, v02 = V[ib, 0] - V[ia, 0], V[ib, 1] - V[ia, 1], V[ib, 2] - V[ia, 2]
        v10, v11, v12 = V[ic, 0] - V[ia, 0], V[ic, 1] - V[ia, 1], V[ic, 2] - V[ia, 2]
        v20, v21, v22 = x0 - V[ia, 0], x1 - V[ia, 1], x2 - V[ia, 2]
        d00 = v00 * v00 + v01 * v01 + v02 * v02
        d01 = v00 * v10 + v01 * v11 + v02 * v12
        d11 = v10 * v10 + v11 * v11 + v12 * v12
        d20 = v20 * v00 + v21 * v01 + v22 * v02
        d21 = v20 * v10 + v21 * v11 + v22 * v12
        den = d00 * d11 - d01 * d01
        if not abs(den) > 0.0:
            den = 1.0
        bv = (d11 * d20 - d01 * d21) / den
        bw = (d00 * d21 - d01 * d20) / den
        bu = 1.0 - bv - bw
        zu, zv, zw = bu < tol, bv < tol, bw < tol
        nz = int(zu) + int(zv) + int(zw)
        if nz == 1:                       # on the edge opposite the zero coordinate
            k = 0 if zu else (1 if zv else 2)
            n0, n1, n2 = en[f, k, 0], en[f, k, 1], en[f, k, 2]
        elif nz >= 2:                     # on the vertex of the (first) non-zero coordinate
            vtx = ia if not zu else (ib if not zv else (ic if not zw else ia))
            n0, n1, n2 = vn[vtx, 0], vn[vtx, 1], vn[vtx, 2]
        else:
            n0, n1, n2 = fn[f, 0], fn[f, 1], fn[f, 2]
        e0, e1, e2 = p0 - x0, p1 - x1, p2 - x2
        dist = np.sqrt(sq)
        d = -dist if e0 * n0 + e1 * n1 + e2 * n2 < 0.0 else dist
        out_d[i], face[i], C[i, 0], C[i, 1], C[i, 2] = d, f, x0, x1, x2
        if dist > 1e-12:
            grad[i, 0], grad[i, 1], grad[i, 2] = e0 / d, e1 / d, e2 / d
        else:                             # on the surface: the pseudonormal
            grad[i, 0], grad[i, 1], grad[i, 2] = n0, n1, n2
    return out_d, face, C, grad


class SurfaceDistance:
    """Batch closest-point and signed-distance queries against one triangle mesh.

    Parameters
    ----------
    V : (n, 3) float array, vertices (m)
    F : (m, 3) int array, triangles (at least one)
    """

    def __init__(self, V: np.ndarray, F: np.ndarray):
        self.V = np.ascontiguousarray(V, dtype=np.float64)
        self.F = np.ascontiguousarray(F, dtype=np.int64)
        if self.F.ndim != 2 or self.F.shape[1] != 3 or len(self.F) == 0:
            raise ValueError(f"SurfaceDistance needs (m, 3) triangles with m >= 1, got shape {self.F.shape}")
        tri = self.V[self.F]                                          # (F, 3 corners, 3)
        self._box, self._first, self._count, self._order = _build_tree(
            tri.min(axis=1), tri.max(axis=1), tri.mean(axis=1), LEAF_FACES, SPLIT_BINS)
        self._tri = np.ascontiguousarray(tri[self._order].reshape(-1, 9))   # corners in leaf order
        self._slot = np.empty(len(self.F), np.int64)                     # face -> its leaf slot
        self._slot[self._order] = np.arange(len(self.F))
        self.bounds = (self.V.min(axis=0), self.V.max(axis=0))   # (3,), (3,) axis-aligned box (m)
        from .mesh import edges_of

        E, self._face_edge, _ = edges_of(self.F)
        self._n_edges = len(E)
        self._normals()

    def _normals(self) -> None:
        """Face, vertex and edge pseudonormals of the current vertices (the signed query's)."""
        self.fn, self.area = face_normals(self.V, self.F)
        self.vn = vertex_normals(self.V, self.F)
        # edge pseudonormal: sum of the (up to two) adjacent face normals
        en = np.zeros((self._n_edges, 3))
        np.add.at(en, self._face_edge.ravel(), np.repeat(self.fn, 3, axis=0))
        n = np.linalg.norm(en, axis=1)
        en /= np.where(n > 0, n, 1.0)[:, None]
        # slot k holds the edge opposite corner k, i.e. half-edge (k+1 -> k+2)
        self._edge_normal = en[self._face_edge[:, [1, 2, 0]]]  # (F, 3 edges, 3)
        self._stale_normals = False

    def refit(self, V: np.ndarray) -> None:
        """Move the vertices to V (n, 3) (same triangles): the tree keeps its structure and its
        boxes are refitted bottom-up, O(F) against a build's O(F log F). Answers stay exact (the
        boxes bound their faces); only the search slows if the mesh deforms far from the shape
        the tree was built on. The pseudonormals (``fn``, ``area``, ``vn``) are recomputed when a
        signed query needs them; until then they are the old mesh's."""
        V = np.ascontiguousarray(V, dtype=np.float64)
        if V.shape != self.V.shape:
            raise ValueError(f"refit needs vertices of shape {self.V.shape}, got {V.shape}")
        self.V = V
        self._tri = np.ascontiguousarray(V[self.F[self._order]].reshape(-1, 9))
        _refit_boxes(self._tri, self._box, self._first, self._count)
        self.bounds = (V.min(axis=0), V.max(axis=0))
        self._stale_normals = True

    def _run(self, kernel, P: np.ndarray, hint, *extra):
        """``kernel`` over points P (N, 3) visited in spatial order (``extra``: per-point arrays
        in P's order); its outputs in P's order. ``hint``: None or a face per point (N,) to
        start its search from (-1: none)."""
        P = np.ascontiguousarray(np.atleast_2d(P), dtype=np.float64).reshape(-1, 3)
        if not np.isfinite(P).all():
            raise ValueError(f"{np.count_nonzero(~np.isfinite(P).all(axis=1))} query points are not finite")
        visit = self._spatial_order(P)               # nearby points in a row: cache-friendly
        if hint is None:
            slots = np.full(len(P), -1, np.int64)
        else:
            hint = np.asarray(hint, dtype=np.int64)
            ok = (hint >= 0) & (hint < len(self._slot))
            slots = np.where(ok, self._slot[np.where(ok, hint, 0)], -1)
        return kernel(P, visit, slots, self._tri, self._box, self._first, self._count, self._order, *extra)

    def closest(self, P: np.ndarray, hint=None, within=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Unsigned query: distance (N,), closest face (N,), closest point (N, 3). Among faces at
        exactly the same distance (a shared edge or vertex) the lowest index is returned.

        ``hint`` (N,): a face per point likely to be its closest, e.g. the answer of an earlier
        query at a point nearby (-1: none). It speeds the search up and never changes the answer.
        ``within`` (m, a number or one per point): the faces farther than this are not searched;
        where none is as near, the distance is inf, the face -1 and the point NaN."""
        P = np.ascontiguousarray(np.atleast_2d(P), dtype=np.float64).reshape(-1, 3)
        bound = np.full(len(P), np.inf) if within is None else \
            np.square(np.broadcast_to(np.asarray(within, dtype=np.float64), (len(P),)))
        sq, face, C = self._run(_closest_in_tree, P, hint, np.ascontiguousarray(bound))
        none = face == _NO_FACE
        if none.any():
            sq[none], face[none], C[none] = np.inf, -1, np.nan
        return np.sqrt(sq), face, C

    def _spatial_order(self, P: np.ndarray) -> np.ndarray:
        """Permutation (N,) visiting P along a Morton (z-order) curve over the mesh's box."""
        if len(P) < 64:
            return np.arange(len(P))
        return np.argsort(morton_key(P, *self.bounds), kind="stable")

    def box_distance(self, P: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Distance (N,) of points P to the mesh's bounding box (0 inside) and the box point (N, 3)."""
        lo, hi = self.bounds
        Q = np.clip(P, lo, hi)
        return np.linalg.norm(P - Q, axis=1), Q

    def signed(self, P: np.ndarray, cutoff=None, hint=None):
        """Signed query (negative inside).

        The sign is that of (P - C) . n, n the pseudonormal of the feature holding the closest
        point C: the face; an edge where the barycentric coordinate opposite it is below 1e-9;
        a vertex where two are.

        ``cutoff`` (m, a number or one per point (N,)): points farther than this outside the
        bounding box get the box distance instead (positive, a lower bound of the true
        distance), face -1, the box point as C and the box distance's gradient; every other
        point is answered exactly. None answers every point exactly. ``hint``: as in :meth:`closest`.

        Returns
        -------
        d : (N,) signed distance (m)
        face : (N,) closest face
        C : (N, 3) closest point
        grad : (N, 3) gradient of d with respect to P: the unit vector (P - C) / d,
            or the feature pseudonormal where P lies on the surface
        """
        P = np.ascontiguousarray(np.atleast_2d(P), dtype=np.float64)
        if cutoff is not None:
            cutoff = np.broadcast_to(np.asarray(cutoff, dtype=float), (len(P),))
            db, Q = self.box_distance(P)
            far = db > cutoff
            if far.any():
                d, face, C = db.copy(), np.full(len(P), -1, dtype=np.int64), Q
                grad = (P - Q) / np.maximum(db, 1e-300)[:, None]
                near = ~far
                if near.any():
                    d[near], face[near], C[near], grad[near] = self.signed(
                        P[near], hint=None if hint is None else np.asarray(hint)[near])
                return d, face, C, grad
        if self._stale_normals:
            self._normals()
        return self._run(_signed_in_tree, P, hint, self.V, self.F, self.fn, self.vn, self._edge_normal, 1e-9)

    def snap(self, P: np.ndarray):
        """Closest surface points with their face and barycentric coordinates: (C, face, bary, dist)."""
        dist, face, C = self.closest(P)
        tri = self.F[face]
        bc = barycentric(C, self.V[tri[:, 0]], self.V[tri[:, 1]], self.V[tri[:, 2]])
        return C, face, bc, dist
