"""Offset surfaces of the target for roughing (Section 6.1): level sets of the distance to it.

A roughing layer at offset ``s`` is the surface ``{x : d_T(x) = s}`` with
``d_T`` the signed distance to the target mesh (negative inside, so the
layer is the *outward* offset even on an open mesh). Unlike moving vertices
along their normals (``V + s N``), which folds into a self-intersecting sheet
wherever a concave radius of curvature is below ``s``, this level set never
intersects itself: it is the boundary of ``{d_T <= s}``, rounded (radius
``>= s``) over convex parts and creased where concave parts meet.

The layer is built with the simulator's narrow-band machinery
(:func:`sculpt.geometry.stock.build_stock`, a band of a few voxels about
``d_T = s`` inside a given box; :func:`sculpt.geometry.mesh_out.extract_surface`,
blocked marching cubes with welded vertices), then every vertex is moved onto
the exact level set along the distance gradient, ``x <- C(x) + s (x - C(x)) / |x - C(x)|``
with ``C`` the closest target point (the distance grows at unit rate along
that ray, so this is exact wherever the closest point does not jump; marching
cubes leaves the vertices within a small fraction of a voxel of it). The part
*above the patch* (vertices whose closest target point lies on one of the
patch's faces, inside the clay block) is the *core* that is cut; the layer
keeps a rim of a given width around it, so that the spacing of neighbouring
paths can be measured up to the edge of the core (the edges of the core are
no edges of the surface: measured on a layer cut there, paths that end at
different places along an oblique edge look far apart and the spacing would
be tightened without end).

The voxel edge: :func:`layer_voxel` (``min(step, width / 4) / 2``). The
level set must resolve the path spacing (at most ``(1 - overlap) * width``,
7 mm for a 10 mm tool) and the path step, with a few triangles across each, so
that the slicing isolines on the layer mesh are smooth to well below a step;
half the smaller of the step and a quarter width gives that (1.25 mm for a
10 mm tool at 3 mm steps). Only a band of a few voxels about the layer,
inside the patch's box grown by the offset, is sampled: the head example's
chin layer is 25 k triangles and the whole 150 mm head's 54 k, built in
a few tenths of a second.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from ..geometry.mesh_out import extract_surface
from ..geometry.stock import build_stock
from ..geometry.surface import SurfaceDistance


@dataclass
class OffsetLayer:
    """The part of one offset level set above a patch.

    V : (n, 3) vertices on the level set (m); F : (m, 3) triangles, outward winding;
    normal : (n, 3) unit outward normals, the distance gradient ``(V - foot) / offset``;
    foot : (n, 3) closest target points; foot_face : (n,) their target faces;
    core : (n,) bool, the vertex lies above the patch and in the box (the part to cut;
    the others form the rim of :func:`offset_layer`'s ``margin``);
    offset : the level (m); voxel : grid voxel edge used (m)
    """

    V: np.ndarray
    F: np.ndarray
    normal: np.ndarray
    foot: np.ndarray
    foot_face: np.ndarray
    core: np.ndarray
    offset: float
    voxel: float


BOX_TOLERANCE = 1e-9   #: m; a point this close outside the clay block counts as in it (a flat top on its face)


def in_block(P: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """(k,) bool: points P (k, 3) in the box [lo, hi], up to :data:`BOX_TOLERANCE`."""
    return np.all((P >= np.asarray(lo) - BOX_TOLERANCE) & (P <= np.asarray(hi) + BOX_TOLERANCE), axis=1)


def layer_voxel(width: float, step: float) -> float:
    """Voxel edge (m) of the roughing layers for a tool ``width`` and path ``step`` (module docstring)."""
    return 0.5 * min(float(step), 0.25 * float(width))


@dataclass
class LayerPoints:
    """Points put onto the exact level set (all (k, ...)): the moved points, the target face and
    barycentric coordinates of their closest target point, the unit outward normal of the
    level set, and each point's distance to the target before the move (m)."""

    points: np.ndarray
    face: np.ndarray
    bary: np.ndarray
    normal: np.ndarray
    distance: np.ndarray


def onto_level(target: SurfaceDistance, P: np.ndarray, offset: float, plane_normal: np.ndarray | None = None,
               iterations: int = 3) -> LayerPoints:
    """Points P (k, 3) outside the target moved onto the level set ``d_T = offset``.

    Without ``plane_normal``: along the distance gradient,
    ``x <- C + offset * (x - C) / |x - C|`` (exact in one step). With a unit
    ``plane_normal`` a (3,): within the plane through each point normal to a
    (the slicing plane of a roughing path, so the path stays in it), by
    Newton steps along the gradient's projection t = n - (n.a) a,
    ``x <- x + (offset - d) t / (t.n)`` (``iterations`` of them; the start is a
    small fraction of a voxel off the level, so they converge to rounding);
    where the level set is nearly tangent to the plane (t.n < 0.1) the
    gradient step is taken instead. Returns the moved points, the target face
    and barycentric coordinates of their closest point C, the unit outward
    normal of the level set there ``(x - C) / |x - C|``, and each input
    point's distance to the target.
    """
    P = np.atleast_2d(np.asarray(P, dtype=np.float64))
    s = float(offset)
    C, face, bary, dist = target.snap(P)
    dist0 = dist
    X = P
    for _ in range(iterations if plane_normal is not None else 0):
        n = (X - C) / np.maximum(dist, 1e-300)[:, None]
        a = np.asarray(plane_normal, dtype=np.float64)
        t = n - (n @ a)[:, None] * a
        tn = np.einsum("ij,ij->i", t, n)
        flat = tn < 0.1
        step = np.where(flat[:, None], n, t / np.maximum(tn, 1e-300)[:, None])
        X = X + (s - dist)[:, None] * step
        C, face, bary, dist = target.snap(X)
    # the foot as its barycentric coordinates give it, so that point = foot + offset * normal to rounding
    C = np.einsum("ij,ijk->ik", bary, target.V[target.F[face]])
    n = X - C
    n /= np.maximum(np.linalg.norm(n, axis=1), 1e-300)[:, None]
    return LayerPoints(C + s * n, face, bary, n, dist0)


def offset_layer(target: SurfaceDistance, patch_faces: np.ndarray, offset: float, voxel: float,
                 lo: np.ndarray, hi: np.ndarray, margin: float = 0.0) -> OffsetLayer:
    """The level set ``d_T = offset`` above ``patch_faces`` (target face ids) inside the box [lo, hi].

    Parameters
    ----------
    target : distance queries to the whole target mesh (m)
    patch_faces : (k,) faces of the patch; a vertex is *core* when its closest target point
        lies on one of them and it lies in the box
    offset : the level (m, > 3 voxels)
    voxel : grid voxel edge (m); :func:`layer_voxel`
    lo, hi : (3,) the box (the clay block, m)
    margin : the layer keeps the triangles whose vertices are all within this distance (m)
        of a core vertex (0: core vertices only), and the grid covers the box grown by it:
        a rim around the part that is cut, so that neighbouring paths can be measured
        against each other up to its edge

    Returns an :class:`OffsetLayer` (empty arrays when the layer misses the box).
    """
    h, s, m = float(voxel), float(offset), float(margin)
    if not s > 3 * h:
        raise ValueError(f"offset {s} must exceed three voxels ({3 * h}) for the band about it")
    lo, hi = np.asarray(lo, dtype=np.float64), np.asarray(hi, dtype=np.float64)
    patch_faces = np.unique(np.asarray(patch_faces, dtype=np.int64))
    P = target.V[target.F[patch_faces]].reshape(-1, 3)
    g_lo = np.maximum(P.min(axis=0) - s, lo) - m - 2 * h
    g_hi = np.minimum(P.max(axis=0) + s, hi) + m + 2 * h
    empty = OffsetLayer(np.zeros((0, 3)), np.zeros((0, 3), np.int64), np.zeros((0, 3)), np.zeros((0, 3)),
                        np.zeros(0, np.int64), np.zeros(0, bool), s, h)
    if np.any(g_hi <= g_lo):
        return empty
    # a band from 3 voxels inside the level to the level (+ the builder's one voxel of slack each side)
    grid = build_stock(target, h, s, -(s - 3 * h), bounds=(g_lo, g_hi))
    V, F = extract_surface(grid, grid.stock)
    if len(F) == 0:
        return empty
    on = onto_level(target, V, s)
    in_box = in_block(on.points, lo, hi)
    core = in_box & np.isin(on.face, patch_faces)
    if not core.any():
        return empty
    # caps where the level set leaves the grid's box lie off the level: keep faces on it
    near = np.abs(on.distance - s) <= h
    if m > 0:
        d_core, _ = cKDTree(on.points[core]).query(on.points, distance_upper_bound=m * (1 + 1e-9))
        rim = d_core <= m
    else:
        rim = core
    keep = np.all(near[F] & rim[F], axis=1)
    F = F[keep]
    used = np.unique(F)
    remap = np.full(len(V), -1, dtype=np.int64)
    remap[used] = np.arange(len(used))
    foot = on.points[used] - s * on.normal[used]
    return OffsetLayer(on.points[used], remap[F], on.normal[used], foot, on.face[used], core[used], s, h)
