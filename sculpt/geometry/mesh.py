"""The target mesh: loading, placing it in the workpiece frame, and hygiene.

``load_mesh`` reads any file trimesh reads into plain arrays (no processing,
so vertex and face order stay as in the file). ``workpiece_transform`` builds
the 4x4 map from the mesh's own coordinates (in which design.json gives its
stroke and corner points) to the workpiece frame in metres: design ``units``,
``scale`` or ``fit_size``, the ``up`` axis turned onto +z and the ``base``
placement (bounding box centred over the origin in x, y, standing on z = 0).
``clean_mesh`` merges duplicate vertices, drops degenerate and duplicate
faces and unreferenced vertices, and reports what it did and what it found
(non-manifold edges, components, boundary loops) in a JSON-ready dict.

A mesh that cannot be used at all (unreadable, no faces, NaN or infinite
coordinates, face indices out of range) is refused with a ``UserError``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

from ..core.errors import UserError

#: metres per design unit
UNIT_METRES = {"mm": 1e-3, "cm": 1e-2, "m": 1.0}

#: rotation that turns the named mesh axis onto +z (a proper rotation, det = +1)
_UP_ROTATION = {
    "z": np.eye(3),
    "-z": np.array([[1.0, 0, 0], [0, -1, 0], [0, 0, -1]]),   # Rx(180)
    "y": np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]]),     # Rx(+90): y -> z, z -> -y
    "-y": np.array([[1.0, 0, 0], [0, 0, 1], [0, -1, 0]]),    # Rx(-90): -y -> z
    "x": np.array([[0.0, 0, -1], [0, 1, 0], [1, 0, 0]]),     # Ry(-90): x -> z
    "-x": np.array([[0.0, 0, 1], [0, 1, 0], [-1, 0, 0]]),    # Ry(+90): -x -> z
}


def load_mesh(path) -> tuple[np.ndarray, np.ndarray]:
    """Read a triangle mesh file: vertices (V, 3) float64 and faces (F, 3) int64, as stored.

    Scenes (GLB, multi-object OBJ) are concatenated in their stored order.
    Polygons are triangulated by trimesh. Raises ``UserError`` (naming the
    file) when the file is missing, unreadable, has no faces, non-finite
    coordinates or face indices out of range.
    """
    import trimesh

    from pathlib import Path

    path = Path(path)
    if not path.exists():
        raise UserError("mesh file not found", file=path)
    try:
        loaded = trimesh.load(str(path), force="mesh", process=False)
    except Exception as e:  # trimesh raises many types for unreadable files
        raise UserError(f"cannot read mesh: {e.__class__.__name__}: {e}", file=path) from None
    V = np.asarray(getattr(loaded, "vertices", np.zeros((0, 3))), dtype=np.float64).reshape(-1, 3)
    F = np.asarray(getattr(loaded, "faces", np.zeros((0, 3))), dtype=np.int64)
    if F.size == 0:
        raise UserError("mesh has no faces (a point cloud or an empty file cannot be carved)", file=path)
    F = F.reshape(-1, 3)
    check_usable(V, F, file=path)
    return np.ascontiguousarray(V), np.ascontiguousarray(F)


def check_usable(V: np.ndarray, F: np.ndarray, file=None) -> None:
    """Refuse arrays no stage can work with: no faces, non-finite vertices, bad indices."""
    if len(F) == 0:
        raise UserError("mesh has no faces", file=file)
    bad = ~np.isfinite(V).all(axis=1)
    if bad.any():
        raise UserError(f"mesh has {int(bad.sum())} vertices with NaN or infinite coordinates "
                        f"(first: vertex {int(np.argmax(bad))})", file=file)
    if F.min() < 0 or F.max() >= len(V):
        raise UserError(f"face indices out of range: expected 0..{len(V) - 1}, found {int(F.min())}..{int(F.max())}",
                        file=file)


def up_rotation(up: str) -> np.ndarray:
    """(3, 3) rotation turning the mesh axis ``up`` ('x', '-y', ...) onto +z."""
    return _UP_ROTATION[up].copy()


def workpiece_transform(V_raw: np.ndarray, units: str = "mm", scale: float = 1.0,
                        fit_size: float | None = None, up: str = "z", placement: str = "base",
                        base_height: float = 0.0, tilt_deg=(0.0, 0.0)) -> np.ndarray:
    """4x4 ``mesh_to_workpiece``: raw mesh coordinates -> workpiece frame (m).

    The ``up`` axis is turned onto +z, then the model tilted by ``tilt_deg`` (a, b): a degrees
    about the workpiece's x axis, then b about its y axis.

    ``fit_size`` (in ``units``) replaces ``scale``: the largest bounding-box
    extent of the raw mesh becomes ``fit_size``. ``placement='base'`` centres
    the bounding box of the rotated mesh over the origin in x and y and puts
    its lowest point ``base_height`` (m) above z = 0: the clay block under the
    model, which is not carved, keeps the tool clear of the turntable top.
    """
    V_raw = np.asarray(V_raw, dtype=np.float64)
    if fit_size is not None:
        extent = float(np.max(V_raw.max(axis=0) - V_raw.min(axis=0)))
        if not extent > 0:
            raise UserError("cannot apply fit_size to a mesh with zero extent", field="fit_size")
        s = float(fit_size) / extent
    else:
        s = float(scale)
    T = np.eye(4)
    a, b = np.radians(np.asarray(tilt_deg, dtype=np.float64))
    tilt = np.array([[np.cos(b), 0, np.sin(b)], [0, 1, 0], [-np.sin(b), 0, np.cos(b)]]) @ \
        np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])
    T[:3, :3] = UNIT_METRES[units] * s * tilt @ up_rotation(up)
    if placement == "base":
        P = V_raw @ T[:3, :3].T
        lo, hi = P.min(axis=0), P.max(axis=0)
        T[:3, 3] = [-0.5 * (lo[0] + hi[0]), -0.5 * (lo[1] + hi[1]), float(base_height) - lo[2]]
    elif placement != "none":
        raise UserError(f"expected placement 'base' or 'none', found {placement!r}", field="placement")
    return T


def apply_transform(T: np.ndarray, P: np.ndarray) -> np.ndarray:
    """Points (N, 3) mapped by a 4x4 transform."""
    P = np.asarray(P, dtype=np.float64).reshape(-1, 3)
    return P @ T[:3, :3].T + T[:3, 3]


# --------------------------------------------------------------------------
# topology helpers (shared with sculpt.decompose)


def unique_rows(A: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Unique rows of an integer array by one lexsort (much faster than ``np.unique(axis=0)``).

    Returns (first, inverse, counts): index of each unique row's first
    occurrence (unique rows in lexicographic order), the unique-row id of
    every row, and how often each occurs.
    """
    A = np.asarray(A)
    if len(A) == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0, np.int64)
    order = np.lexsort(A.T[::-1])                     # stable: ties keep row order
    S = A[order]
    new = np.ones(len(A), dtype=bool)
    new[1:] = np.any(S[1:] != S[:-1], axis=1)
    group = np.cumsum(new) - 1
    inverse = np.empty(len(A), dtype=np.int64)
    inverse[order] = group
    first = order[new]
    counts = np.diff(np.append(np.flatnonzero(new), len(A)))
    return first.astype(np.int64), inverse, counts.astype(np.int64)


def edges_of(F: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Undirected edges of faces.

    Returns
    -------
    E : (E, 2) int64 unique edges, each sorted (low, high), in lexicographic order
    face_edge : (F, 3) int64 edge id of half-edge (F[:, k], F[:, (k+1) % 3]), k = 0, 1, 2
    count : (E,) int64 number of faces using each edge
    """
    F = np.asarray(F, dtype=np.int64)
    if len(F) == 0:
        return np.zeros((0, 2), np.int64), np.zeros((0, 3), np.int64), np.zeros(0, np.int64)
    he = np.stack([F, np.roll(F, -1, axis=1)], axis=2).reshape(-1, 2)   # (3F, 2) half-edges k -> k+1
    lo, hi = he.min(axis=1), he.max(axis=1)
    key = lo * (int(F.max()) + 1) + hi                 # one int64 per edge: 1-D unique is fast
    ukey, inv, count = np.unique(key, return_inverse=True, return_counts=True)
    n = int(F.max()) + 1
    E = np.stack([ukey // n, ukey % n], axis=1)
    return E.astype(np.int64), inv.reshape(-1, 3).astype(np.int64), count.astype(np.int64)


def face_pairs(face_edge: np.ndarray, count: np.ndarray | None = None) -> np.ndarray:
    """(k, 2) pairs of faces (i < j) sharing an edge, from ``face_edge`` of :func:`edges_of`.

    Manifold edges give one pair; an edge used by c > 2 faces gives all c(c-1)/2.
    """
    eid = face_edge.ravel()
    if len(eid) == 0:
        return np.zeros((0, 2), np.int64)
    fid = np.repeat(np.arange(len(face_edge)), 3)
    order = np.argsort(eid, kind="stable")
    e, f = eid[order], fid[order]
    count = np.bincount(eid) if count is None else count
    start = np.concatenate([[0], np.cumsum(count)[:-1]])
    two = np.flatnonzero(count == 2)
    pairs = [np.stack([f[start[two]], f[start[two] + 1]], axis=1)]
    for k in np.flatnonzero(count > 2).tolist():         # non-manifold edges: rare
        fs = f[start[k]:start[k] + count[k]]
        ii, jj = np.triu_indices(len(fs), 1)
        pairs.append(np.stack([fs[ii], fs[jj]], axis=1))
    P = np.concatenate(pairs).astype(np.int64)
    P = np.sort(P, axis=1)
    return P[P[:, 0] != P[:, 1]]


def face_adjacency(F: np.ndarray, n_faces: int | None = None) -> sp.csr_matrix:
    """(F, F) boolean symmetric matrix of faces sharing an edge (manifold or not)."""
    n = len(F) if n_faces is None else n_faces
    _, face_edge, count = edges_of(F)
    P = face_pairs(face_edge, count)
    return sp.csr_matrix((np.ones(2 * len(P), dtype=bool), (np.concatenate([P[:, 0], P[:, 1]]),
                                                            np.concatenate([P[:, 1], P[:, 0]]))), shape=(n, n))


def boundary_loop_count(F: np.ndarray, n_vertices: int, edges=None) -> tuple[int, int]:
    """(number of boundary edges, number of connected chains of boundary edges).

    ``edges`` may pass a ready ``(E, count)`` of :func:`edges_of`.
    """
    E, count = (edges_of(F)[0::2] if edges is None else edges)
    B = E[count == 1]
    if len(B) == 0:
        return 0, 0
    G = sp.csr_matrix((np.ones(len(B)), (B[:, 0], B[:, 1])), shape=(n_vertices, n_vertices))
    n, lab = connected_components(G, directed=False)
    return int(len(B)), int(len(np.unique(lab[np.unique(B)])))


# --------------------------------------------------------------------------
# hygiene


@dataclass
class CleanMesh:
    """A cleaned mesh and its hygiene report.

    ``vertex_map`` (V_in,) gives, for every input vertex, its index in the
    cleaned mesh (-1 when it was unreferenced and dropped).
    """

    vertices: np.ndarray
    faces: np.ndarray
    vertex_map: np.ndarray
    hygiene: dict


#: merge pitch, as a fraction of the bounding-box diagonal: far above the rounding error of
#: float64 coordinates (so one point written twice is one vertex), far below any modelled detail
MERGE_FRACTION = 1e-9
#: faces whose doubled area is below (this fraction of the diagonal)^2 have no usable normal
DEGENERATE_FRACTION = 1e-12


def _merge_vertices(V: np.ndarray, tol: float) -> tuple[np.ndarray, np.ndarray]:
    """Vertices on one grid cell of pitch ``tol`` become one, in first-occurrence order.

    Returns the merged vertices (Vm, 3) and, per input vertex, its merged index (V,).
    """
    keys = np.round((V - V.min(axis=0)) / tol).astype(np.int64)
    first, inv, _ = unique_rows(keys)
    order = np.argsort(first, kind="stable")            # unique groups by first occurrence
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    merged_of = rank[inv]                               # input vertex -> merged vertex
    return V[first[order]], merged_of


def _drop_bad_faces(Vm: np.ndarray, Fm: np.ndarray, diag: float) -> tuple[np.ndarray, np.ndarray, int]:
    """Faces (k, 3) without degenerate ones (repeated index or near-zero area) and without
    duplicates (same vertex set, either orientation: the first is kept); the (F,) degenerate
    mask and the number of duplicates removed."""
    repeated = (Fm[:, 0] == Fm[:, 1]) | (Fm[:, 1] == Fm[:, 2]) | (Fm[:, 2] == Fm[:, 0])
    area2 = np.linalg.norm(np.cross(Vm[Fm[:, 1]] - Vm[Fm[:, 0]], Vm[Fm[:, 2]] - Vm[Fm[:, 0]]), axis=1)
    degenerate = repeated | (area2 <= (DEGENERATE_FRACTION * diag) ** 2)
    Fm = Fm[~degenerate]
    first_face, _, _ = unique_rows(np.sort(Fm, axis=1))
    keep = np.zeros(len(Fm), dtype=bool)
    keep[first_face] = True
    return Fm[keep], degenerate, int(len(Fm) - keep.sum())


def _drop_unreferenced(Vm: np.ndarray, Fm: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Vertices used by a face (order kept), the faces re-indexed, and the (Vm,) new index of
    every vertex (-1 when dropped)."""
    used = np.zeros(len(Vm), dtype=bool)
    used[Fm.ravel()] = True
    new_index = np.full(len(Vm), -1, dtype=np.int64)
    new_index[used] = np.arange(int(used.sum()))
    return Vm[used], new_index[Fm], new_index


def _topology(V: np.ndarray, F: np.ndarray) -> dict:
    """What remains of the cleaned mesh: edges, non-manifold and inconsistently oriented edges,
    components (faces connected through edges), boundary edges and loops, Euler characteristic."""
    E, face_edge, count = edges_of(F)
    he = np.stack([F, np.roll(F, -1, axis=1)], axis=2).reshape(-1, 2)
    forward = he[:, 0] < he[:, 1]                       # direction of each half-edge along its edge
    fwd_count = np.bincount(face_edge.ravel(), weights=forward, minlength=len(E))
    inconsistent = int(np.sum((count == 2) & (fwd_count != 1)))
    P = face_pairs(face_edge, count)
    A = sp.csr_matrix((np.ones(len(P)), (P[:, 0], P[:, 1])), shape=(len(F), len(F)))
    n_comp, _ = connected_components(A, directed=False)
    n_bedges, n_loops = boundary_loop_count(F, len(V), edges=(E, count))
    return {
        "edges": int(len(E)),
        "non_manifold_edges": int(np.sum(count > 2)),
        "inconsistently_oriented_edges": inconsistent,
        "components": int(n_comp),
        "boundary_edges": n_bedges,
        "boundary_loops": n_loops,
        "euler_characteristic": int(len(V) - len(E) + len(F)),
    }


def clean_mesh(V: np.ndarray, F: np.ndarray, merge_tolerance: float | None = None,
               hole_fraction: float = 0.25) -> CleanMesh:
    """Merge duplicate vertices, remove degenerate/duplicate faces and unreferenced vertices.

    Parameters
    ----------
    V : (V, 3) float vertices (any unit)
    F : (F, 3) int faces
    merge_tolerance : vertices closer than this (same unit as V, on a grid of
        this pitch) are one vertex; default 1e-9 of the bounding-box diagonal.
    hole_fraction : holes smaller than this fraction of the part they bound are closed
        (:func:`fill_small_holes`); 0 keeps every hole.

    Vertices keep the order of their first occurrence, faces their order, so
    a clean mesh passes through unchanged. Degenerate faces are those with a
    repeated vertex (after merging) or an area below ``(1e-12 * diagonal)^2``.
    Holes smaller than ``hole_fraction`` of the part they bound are closed; faces wound
    inwards throughout (:func:`inside_out`) are turned outwards.
    The report counts what was removed and what remains: non-manifold edges
    (used by more than two faces), inconsistently oriented edges, components
    (faces connected through edges), boundary edges and boundary loops.
    """
    V = np.asarray(V, dtype=np.float64)
    F = np.asarray(F, dtype=np.int64)
    check_usable(V, F)
    diag = float(np.linalg.norm(V.max(axis=0) - V.min(axis=0)))
    if not diag > 0:
        raise UserError("mesh has zero extent: all vertices coincide")
    tol = merge_tolerance if merge_tolerance is not None else MERGE_FRACTION * diag
    n_in_v, n_in_f = len(V), len(F)

    Vm, merged_of = _merge_vertices(V, tol)
    Fm, degenerate, n_dup_faces = _drop_bad_faces(Vm, merged_of[F], diag)
    if len(Fm) == 0:
        raise UserError(f"mesh has no usable faces: all {n_in_f} faces are degenerate")
    Vc, Fc, new_index = _drop_unreferenced(Vm, Fm)
    vertex_map = new_index[merged_of]
    n_unreferenced = len(Vm) - len(Vc)
    Vc, Fc, n_holes = fill_small_holes(Vc, Fc, hole_fraction) if hole_fraction > 0 else (Vc, Fc, 0)

    # every later stage reads the outside of the target from the winding, so a mesh wound
    # inwards throughout (the file's convention, or an inverted export) is turned outwards
    flipped = inside_out(Vc, Fc)
    if flipped:
        Fc = np.ascontiguousarray(Fc[:, ::-1])

    topology = _topology(Vc, Fc)
    hygiene = {
        "input_vertices": int(n_in_v),
        "input_faces": int(n_in_f),
        "vertices": int(len(Vc)),
        "faces": int(len(Fc)),
        "edges": topology.pop("edges"),
        "merge_tolerance": float(tol),
        "duplicate_vertices_merged": int(n_in_v - len(Vm)),
        "unreferenced_vertices_removed": int(n_unreferenced),
        "degenerate_faces_removed": int(degenerate.sum()),
        "duplicate_faces_removed": n_dup_faces,
        "faces_turned_outward": flipped,
        "holes_filled": n_holes,
        **topology,
    }
    return CleanMesh(vertices=np.ascontiguousarray(Vc), faces=np.ascontiguousarray(Fc),
                     vertex_map=vertex_map, hygiene=hygiene)


def fill_small_holes(V: np.ndarray, F: np.ndarray, max_fraction: float = 0.25):
    """Close the boundary loops of (V, F) smaller than ``max_fraction`` of the bounding-box
    diagonal of the part they bound (their own box's diagonal against that of the faces connected
    to them): a fan from a new vertex at the loop's centroid, wound like the faces around it.
    Larger loops (a relief's rim, a bust's cut-off base) stay open, and so do loops through a
    vertex with more than one outgoing boundary edge.

    A small hole (a scan's eye sockets) leaves the surface open where the tool works: just past
    its rim the sign of the distance comes from one face seen edge-on and flips, and a clearance
    penalty jumps there. Returns (V', F', number of holes filled); V' appends the new vertices.
    """
    V = np.asarray(V, dtype=np.float64)
    F = np.asarray(F, dtype=np.int64)
    E, face_edge, count = edges_of(F)
    he = np.stack([F, np.roll(F, -1, axis=1)], axis=2).reshape(-1, 2)    # half-edges a -> b
    on_rim = np.flatnonzero(count[face_edge.ravel()] == 1)
    if not len(on_rim):
        return V, F, 0
    # the size a loop is measured against: its own component's (faces connected through edges)
    n_comp, comp = connected_components(face_adjacency(F), directed=False)
    lo = np.full((n_comp, 3), np.inf)
    hi = np.full((n_comp, 3), -np.inf)
    np.minimum.at(lo, np.repeat(comp, 3), V[F.ravel()])
    np.maximum.at(hi, np.repeat(comp, 3), V[F.ravel()])
    comp_diag = np.linalg.norm(hi - lo, axis=1)
    nxt, owner, clash = {}, {}, set()
    for k, (a_, b_) in zip(on_rim.tolist(), he[on_rim].tolist()):
        if a_ in nxt:
            clash.add(a_)
        nxt[a_] = b_
        owner[a_] = comp[k // 3]
    seen, new_V, new_F = set(), [], []
    for start in sorted(nxt):
        if start in seen:
            continue
        loop, v, ok = [], start, True
        while v not in seen:
            seen.add(v)
            loop.append(v)
            if v in clash or v not in nxt:
                ok = False
                break
            v = nxt[v]
        if not ok or v != start or len(loop) < 3:
            continue
        P = V[loop]
        if np.linalg.norm(P.max(axis=0) - P.min(axis=0)) > max_fraction * comp_diag[owner[start]]:
            continue
        c = len(V) + len(new_V)
        new_V.append(P.mean(axis=0))
        ring = np.array(loop)
        new_F.append(np.stack([np.roll(ring, -1), ring, np.full(len(ring), c)], axis=1))   # b -> a: the hole's side
    if not new_V:
        return V, F, 0
    return np.concatenate([V, np.array(new_V)]), np.concatenate([F] + new_F), len(new_V)


def winding_numbers(V: np.ndarray, F: np.ndarray, Q: np.ndarray) -> np.ndarray:
    """Generalised winding numbers (Q,) of the points Q (Q, 3) with respect to the triangle
    mesh (V, F): the solid angles of its faces seen from each point (Van Oosterom and
    Strackee), summed, over 4 pi. 1 inside a closed outward-oriented surface, 0 outside,
    fractional for open surfaces; it jumps by one across any face, from its front to its back."""
    Q = np.asarray(Q, dtype=np.float64)
    out = np.zeros(len(Q))
    for lo in range(0, len(Q), 64):                   # (64, F, 3) at a time
        q = Q[lo: lo + 64, None, :]
        A, B, C = V[F[:, 0]][None] - q, V[F[:, 1]][None] - q, V[F[:, 2]][None] - q
        a, b, c = (np.linalg.norm(x, axis=2) for x in (A, B, C))
        det = np.einsum("qfi,qfi->qf", A, np.cross(B, C))
        den = (a * b * c + np.einsum("qfi,qfi->qf", A, B) * c + np.einsum("qfi,qfi->qf", B, C) * a
               + np.einsum("qfi,qfi->qf", C, A) * b)
        out[lo: lo + 64] = 2.0 * np.arctan2(det, den).sum(axis=1) / (4.0 * np.pi)
    return out


def inside_out(V: np.ndarray, F: np.ndarray, n_probe: int = 200) -> bool:
    """True when the mesh's faces are consistently oriented *inwards*: the region they enclose
    has winding number -1 instead of 1. Probed just in front of and just behind up to
    ``n_probe`` faces: the two winding numbers sum to about 1 (outward: 1 behind, 0 in front),
    about -1 (inward: 0 behind, -1 in front) or about 0 for an open surface that encloses no
    side (a relief: +-1/2), which is left as it is."""
    V = np.asarray(V, dtype=np.float64)
    n = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    n /= np.maximum(np.linalg.norm(n, axis=1), 1e-300)[:, None]
    k = np.unique(np.linspace(0, len(F) - 1, min(n_probe, len(F))).astype(np.int64))
    c = V[F[k]].mean(axis=1)
    eps = 1e-4 * float(np.linalg.norm(V.max(axis=0) - V.min(axis=0)))
    w = winding_numbers(V, F, np.concatenate([c - eps * n[k], c + eps * n[k]]))
    return bool(np.median(w[: len(k)] + w[len(k):]) < -0.5)


def mean_edge_length(V: np.ndarray, F: np.ndarray) -> float:
    """Mean length of the unique edges (same unit as V)."""
    E, _, _ = edges_of(F)
    return float(np.mean(np.linalg.norm(V[E[:, 1]] - V[E[:, 0]], axis=1)))


def height_field_mesh(X: np.ndarray, Y: np.ndarray, Z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Triangulate a height field sampled on a regular grid.

    Parameters
    ----------
    X, Y, Z : (ny, nx) arrays of grid coordinates and heights (``np.meshgrid(..., indexing="xy")``)

    Returns
    -------
    V : (nx * ny, 3) vertices, row-major over the grid
    F : (2 (nx - 1)(ny - 1), 3) int64 triangles, two per grid cell, counter-clockwise seen from +z
        (normals up) when x and y increase along the grid's columns and rows
    """
    ny, nx = np.shape(Z)
    V = np.stack([np.ravel(X), np.ravel(Y), np.ravel(Z)], axis=1).astype(np.float64)
    idx = np.arange(nx * ny).reshape(ny, nx)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, 1:].ravel(), idx[1:, :-1].ravel()
    F = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)]).astype(np.int64)
    return V, F


# --------------------------------------------------------------------------
# boundary loops


def walk_loops(bhe: np.ndarray) -> list[np.ndarray]:
    """Chain directed boundary half-edges (k, 2) into vertex loops (see :func:`boundary_loops`)."""
    if len(bhe) == 0:
        return []
    bhe = bhe[np.lexsort((bhe[:, 1], bhe[:, 0]))]
    starts, ends = bhe[:, 0].tolist(), bhe[:, 1].tolist()
    used = [False] * len(bhe)
    first_of: dict[int, list[int]] = {}
    for i, v in enumerate(starts):
        first_of.setdefault(v, []).append(i)
    loops = []
    for i0 in range(len(bhe)):
        if used[i0]:
            continue
        loop, i = [], i0
        while True:
            used[i] = True
            loop.append(starts[i])
            nxt = [j for j in first_of.get(ends[i], ()) if not used[j]]
            if not nxt:
                break
            i = nxt[0]
        loops.append(np.asarray(loop, dtype=np.int64))
    loops.sort(key=lambda l: int(l.min()))
    return [np.roll(l, -int(np.argmin(l))) for l in loops]


def boundary_loops(F_sub: np.ndarray) -> list[np.ndarray]:
    """Ordered vertex loops of the boundary of a face set (F_sub (k, 3), global vertex ids).

    A boundary edge is used by exactly one face of the set. Loops follow the
    faces' orientation (the set lies to the left for counter-clockwise faces
    seen from outside); each starts at its smallest vertex id; loops are
    sorted by that vertex. Where orientation is inconsistent a walk may stop
    before it closes; the partial chain is returned as a loop of its own.
    """
    if len(F_sub) == 0:
        return []
    he = np.stack([F_sub, np.roll(F_sub, -1, axis=1)], axis=2).reshape(-1, 2)
    _, face_edge, count = edges_of(F_sub)
    return walk_loops(he[count[face_edge.ravel()] == 1])


def close_base(V: np.ndarray, F: np.ndarray, floor_z: float = 0.0, rim_fraction: float = 0.05):
    """The mesh closed by the clay block it stands on.

    Every boundary loop whose vertices all lie within ``rim_fraction`` of the mesh's height
    above its lowest point (a bust's cut-off base, a relief's rim) is walled straight down to
    ``floor_z`` (m; the turntable top in the workpiece frame) and capped there by a fan from the
    centroid of its footprint; where the lowest point is not above ``floor_z`` the loop is capped
    in place. Walls and caps are wound like the faces they join, so a closed, consistently
    oriented mesh stays one: past an open rim the pseudonormal sign of a distance comes from a
    face seen edge-on and flips as a point crosses that face's plane (a clearance penalty then
    jumps by twice the distance). Other loops stay open.

    Returns (V', F', number of loops closed): V' and F' append the new vertices and faces after
    the given ones, whose indices are unchanged.
    """
    V = np.asarray(V, dtype=np.float64)
    F = np.asarray(F, dtype=np.int64)
    if not len(F):
        return V, F, 0
    lo, hi = float(V[:, 2].min()), float(V[:, 2].max())
    band = rim_fraction * max(hi - lo, 0.0)
    walled = lo > floor_z
    newV, newF, n = [V], [F], 0
    base = len(V)
    for loop in boundary_loops(F):
        if len(loop) < 3 or len(np.unique(loop)) != len(loop) or V[loop, 2].max() > lo + band:
            continue
        nxt = np.roll(loop, -1)
        k = len(loop)
        if walled:
            foot = V[loop].copy()
            foot[:, 2] = floor_z
            down = base + np.arange(k)                 # loop vertex i -> its foot
            down_nxt = np.roll(down, -1)
            centre = base + k
            newV += [foot, foot.mean(axis=0)[None]]
            # the rim's half-edge i -> i+1 belongs to a mesh face: the wall runs it i+1 -> i
            newF += [np.stack([nxt, loop, down], 1), np.stack([nxt, down, down_nxt], 1),
                     np.stack([np.full(k, centre), down_nxt, down], 1)]
            base += k + 1
        else:
            newV.append(V[loop].mean(axis=0)[None])
            newF.append(np.stack([np.full(k, base), nxt, loop], 1))
            base += 1
        n += 1
    if not n:
        return V, F, 0
    return np.concatenate(newV), np.concatenate(newF), n
