"""The rough style (Section 6.1): parallel paths on true offsets of the target, layer by layer.

Parallel paths (isolines of the coordinate across ``direction_deg`` in the xy
plane) on the true offsets of the target (level sets of the distance to it,
:mod:`..offset`) by ``stock_mm`` plus whole layers of the tool's cutting
depth, above the patch, outermost layer first, clipped to the clay block:
the target's bounding box grown by the stock, except below (it stands on
z_min). Their points lie on the layer, not on the target; their
``face``/``bary`` give each point's closest target point. Roughing needs no
boundary loop, so any patch (disk or not) can be roughed.
"""

from __future__ import annotations

import numpy as np

from ...core.trajectory import runs
from ...geometry.surface import SurfaceDistance
from ..defaults import DEFAULT_MAX_TURN, DEFAULT_MIN_OVERLAP, DEFAULT_PATH_ORDER, DEFAULT_STEP
from ..isolines import Path
from ..levels import MIN_LENGTH_WIDTHS, field_paths
from ..offset import in_block, layer_voxel, offset_layer, onto_level
from ..order import order_paths
from ..patch import PatchMesh, PatchPaths
from .style import StyleInput, style

#: The clay above a patch is sampled on a lattice of the block at most this many layers apart.
CLAY_LATTICE_LAYERS = 0.25
#: At most this many lattice points per axis (the cost of the clay estimate is their cube).
CLAY_LATTICE_MAX_PER_AXIS = 64
#: A point where a roughing path turns by more than this (deg) doubles back over a crease of the
#: layer; a genuine corner of a slice over a crease turns by less.
REVERSAL_TURN_DEG = 150.0
#: Offsets (m) this close are one layer (the stock layer is found by its offset).
SAME_OFFSET = 1e-12


def rough(patch: PatchMesh, width: float, tool_depth: float, block_lo: np.ndarray, block_hi: np.ndarray,
          stock: float, layer: float | None = None, direction_deg: float = 0.0, spacing=None,
          min_overlap=DEFAULT_MIN_OVERLAP, step=DEFAULT_STEP, path_order=DEFAULT_PATH_ORDER, max_turn=DEFAULT_MAX_TURN,
          target: SurfaceDistance | None = None, voxel: float | None = None) -> PatchPaths:
    """Roughing (Section 6.1): parallel paths on true offsets of the target, layer by layer.

    Layer j is the level set ``d_T = stock + j * layer`` of the signed
    distance to the target (layer default: ``tool_depth``), the part of it
    above the patch (whose closest target points lie on the patch's faces)
    and inside the clay block [block_lo, block_hi] (axis-aligned, m): see
    :mod:`.offset` (it does not fold where the target is more concave than
    the offset, as moving vertices along their normals would). j runs from the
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
    reach = _clay_above(target, faces, lo, hi, CLAY_LATTICE_LAYERS * layer) - stock
    n_layers = max(1, int(np.ceil(reach / layer - 1e-9)))
    paths, offsets, groups, layer_of, layers, normals_out = [], [], [], [], [], []
    ov_all = []
    g0 = dropped = 0
    for j in reversed(range(n_layers)):
        off = stock + j * layer
        L = offset_layer(target, faces, off, min(h, off / 4), lo, hi, margin=width)
        sliced = _slice_layer(target, faces, L, off, across, lo, hi, width, spacing, min_overlap, step, max_turn)
        if sliced is None:
            continue
        kept_groups, ov, drop_j = sliced
        dropped += drop_j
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


def _slice_layer(target: SurfaceDistance, faces: np.ndarray, L, offset: float, across: np.ndarray,
                 lo: np.ndarray, hi: np.ndarray, width: float, spacing, min_overlap: float, step: float,
                 max_turn: float):
    """The cut paths of one offset layer ``L``, per slicing level: (groups, overlap, dropped), or
    None when the layer is empty or flat across the slicing direction."""
    if len(L.F) == 0:
        return None
    f = L.V @ across
    lo_f, hi_f = float(f.min()), float(f.max())
    if hi_f - lo_f <= 0:
        return None
    core_face = np.all(L.core[L.F], axis=1)
    groups_j, _, ov, dropped = field_paths(L.V, L.F, f, lo_f, hi_f, width, None, spacing, min_overlap, step,
                                           normals=(L.F, L.normal), max_turn=max_turn,
                                           keep=lambda p: core_face[p.face])
    kept_groups = []
    for g in groups_j:
        kept = []
        for p in g:
            pieces, drop_p = _cut_pieces(target, p, offset, across, faces, lo, hi, width)
            dropped += drop_p
            kept += pieces
        kept_groups.append(kept)
    return kept_groups, ov, dropped


def _cut_pieces(target: SurfaceDistance, p: Path, offset: float, across: np.ndarray, faces: np.ndarray,
                lo: np.ndarray, hi: np.ndarray, width: float) -> tuple[list[Path], int]:
    """The pieces of one slicing path that are cut, and how many pieces were too short to keep.

    The path's points are moved onto the exact level set within their slicing
    plane, a thin loop is opened into one side (half a tool width: both sides
    cut the same clay), the parts above the patch and inside the block are
    kept and points thrown across a crease are dropped.
    """
    on = onto_level(target, p.points, offset, plane_normal=across)
    q = _open_sliver(Path(on.points, on.face, on.bary, on.points @ across, p.closed), 0.5 * width)
    cut = np.isin(q.face, faces) & in_block(q.points, lo, hi)
    pieces = [_drop_reversals(r) for r in _runs(q, cut, min_points=2)]
    long_enough = [r for r in pieces if r.length >= MIN_LENGTH_WIDTHS * width]
    return long_enough, len(pieces) - len(long_enough)


def _clay_above(target: SurfaceDistance, faces: np.ndarray, lo: np.ndarray, hi: np.ndarray,
                spacing: float, max_per_axis: int = CLAY_LATTICE_MAX_PER_AXIS) -> float:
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


def _drop_reversals(p: Path, max_turn_deg: float = REVERSAL_TURN_DEG) -> Path:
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
    return [Path(p.points[a:b], p.face[a:b], p.bary[a:b], p.value[a:b], False)
            for a, b in runs(mask) if b - a >= min_points]


def stock_layer(res: PatchPaths, core: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
    """The stock layer (offset ``stock_m``) of a roughing result above the faces ``core`` (global
    target faces) and in the clay block: its vertices, the triangles whose three vertices' closest
    target points lie on them, and its index in ``res.layers`` (-1 and no triangles when it has none)."""
    for li, L in enumerate(res.layers):
        if abs(L.offset - res.info["stock_m"]) <= SAME_OFFSET:
            on_core = np.isin(L.foot_face, core) & L.core     # (L.core: in the clay block)
            return L.V, L.F[np.all(on_core[L.F], axis=1)], li
    return np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64), -1


def stock_coverage_surface(res: PatchPaths, V: np.ndarray, F: np.ndarray, core: np.ndarray):
    """Roughing's coverage surface: the stock layer (the innermost one) above the core faces, covered by
    the paths on it. Returns (vertices, faces, polylines)."""
    Vc, Fc, li_stock = stock_layer(res, core)
    return Vc, Fc, [p.points for p, li in zip(res.paths, res.path_layer) if li == li_stock]


@style("rough", needs_boundary=False, warn_overlap=True, coverage_surface=stock_coverage_surface)
def rough_paths(job: StyleInput) -> PatchPaths:
    s = job.style
    stock = s["stock_mm"] * 1e-3
    layer = None if s["layer_mm"] is None else s["layer_mm"] * 1e-3
    block_lo = job.target.lo - np.array([stock, stock, 0.0])      # the clay block stands on z_min
    block_hi = job.target.hi + stock
    return rough(job.patch, job.width, job.tool_depth, block_lo, block_hi, stock, layer, s["direction_deg"],
                 job.spacing, job.min_overlap, job.step, job.path_order, job.max_turn, target=job.target.distance)
