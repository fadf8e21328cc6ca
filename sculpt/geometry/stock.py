"""The stock: the clay before fine sculpting, as a narrow-band voxel grid.

The paper roughs the clay block to an offset of the target before the fine
cuts (Section 6.1), close enough that every fine cut stays within the loop's
cutting depth. Here the stock is that offset surface, ``d_T(p) <= stock`` with
``d_T`` the signed distance to the target (negative inside), or a stock mesh
given by the user, intersected with the offset by the tool's cutting depth
(clay farther out than that no cut could remove in one pass).

Only the band ``-below <= d_T <= outer`` is stored (``outer`` = the stock
thickness, or the cutting depth for a stock mesh). The band is found by
octree-like refinement with the 1-Lipschitz bound on distances: a cell whose
centre distance is farther than its half diagonal from the band is all air
or all clay. The stock field inside a band brick is the trilinear
interpolation of exact signed distances at the brick corners (spacing
``brick * voxel``): the stock is a rough shape, and the error of this
interpolation is ``O(spacing**2 * curvature)``, far below a voxel for shapes
whose radius of curvature exceeds a few millimetres.
"""

from __future__ import annotations

import numpy as np

from ..core import log
from .surface import SurfaceDistance
from .grid import CUBE_CORNERS, EMPTY, SOLID, BrickGrid, local_offsets

BRICK = 4  #: voxels per brick edge
#: margin (in bricks) of the initial tool field beyond the band: a band brick reaches at most
#: one voxel plus its diagonal (sqrt(3) bricks) past the band's edge, so four bricks clear every
#: stock value stored
CLIP_BRICKS = 4


def _corner_weights(brick: int) -> np.ndarray:
    """(brick**3, 8) trilinear weights of the 8 brick corners (:data:`CUBE_CORNERS`) at each voxel slot."""
    f = local_offsets(brick) / brick
    w = np.empty((len(f), 8))
    for c in range(8):
        o = CUBE_CORNERS[c]
        w[:, c] = np.prod(np.where(o == 1, f, 1.0 - f), axis=1)
    return w


def _interpolate(d: np.ndarray, g: np.ndarray, brick: int, voxel: float) -> np.ndarray:
    """Distance (n, B**3) float32 at the voxels of bricks from values d (n, 8) and gradients g (n, 8, 3) at their corners.

    The mean of the trilinear interpolant of the values and the trilinear blend of the
    corners' first-order Taylor expansions: their second-order errors are equal and
    opposite, so the mean is third-order accurate where the distance is smooth. As
    matrices: ``d @ W.T + 0.5 * sum_k g[..., k] @ M_k.T`` with
    ``M_k[v, c] = W[v, c] * (L[v, k] - X[c, k])``.
    """
    W = _corner_weights(brick)                                       # (v, 8)
    L = voxel * local_offsets(brick).astype(np.float64)              # (v, 3) voxel offset in the brick
    X = voxel * brick * CUBE_CORNERS.astype(np.float64)         # (8, 3) corner offset
    out = d.astype(np.float32) @ W.T.astype(np.float32)
    for k in range(3):
        M = (0.5 * W * (L[:, k:k + 1] - X[None, :, k])).T.astype(np.float32)
        out += np.ascontiguousarray(g[:, :, k], dtype=np.float32) @ M
    return out


def _grid_box(target: SurfaceDistance, outer: float, h: float, B: int, bounds) -> tuple[tuple, np.ndarray]:
    """Brick-index shape (3 ints) and origin (3,) m of the grid: the given box, or the target's
    bounding box grown by the band's outer side and two bricks."""
    if bounds is None:
        lo, hi = target.V.min(axis=0), target.V.max(axis=0)
        margin = outer + 2 * B * h
    else:
        lo, hi = (np.asarray(b, dtype=np.float64) for b in bounds)
        margin = 0.0
    shape = tuple(int(s) for s in np.ceil((hi - lo + 2 * margin) / (B * h)).astype(np.int64) + 1)
    return shape, lo - margin


def _coarse_band(target: SurfaceDistance, index: np.ndarray, origin: np.ndarray, h: float, B: int,
                 outer: float, below: float) -> tuple[np.ndarray, int]:
    """Coarse-to-fine band search over cells of 2**level bricks per axis.

    A cell whose centre distance is farther than its half diagonal from the band is all air
    or all clay: its bricks are marked EMPTY or SOLID in ``index`` (in place). Returns the
    (n, 3) brick coordinates left as band candidates and the number of distance queries.
    """
    shape = index.shape

    def centres(cells: np.ndarray, level: int) -> np.ndarray:
        n = 1 << level
        return origin + h * (cells * n * B + 0.5 * (n * B - 1))

    level = max(0, int(np.ceil(np.log2(max(shape)))) - 2)
    n = 1 << level
    cells = np.stack(np.meshgrid(*[np.arange(-(-s // n)) for s in shape], indexing="ij"), -1).reshape(-1, 3)
    queried = 0
    while level > 0:
        n = 1 << level
        d, *_ = target.signed(centres(cells, level))
        queried += len(cells)
        r = 0.5 * h * n * B * np.sqrt(3.0)
        keep = (d - r <= outer + h) & (d + r >= -below - h)
        for state, sel in ((EMPTY, ~keep & (d > outer)), (SOLID, ~keep & (d <= outer))):
            b = (cells[sel][:, None, :] * n + local_offsets(n)[None]).reshape(-1, 3)
            b = b[np.all(b < np.asarray(shape), axis=1)]
            index[b[:, 0], b[:, 1], b[:, 2]] = state
        kids = (cells[keep][:, None, :] * 2 + CUBE_CORNERS[None]).reshape(-1, 3)
        cells = kids[np.all(kids * (1 << (level - 1)) < np.asarray(shape), axis=1)]
        level -= 1
    return cells, queried


def _brick_corners(cells: np.ndarray, shape: tuple, origin: np.ndarray, h: float, B: int):
    """The corners of the bricks ``cells`` (n, 3), shared corners once: their positions (k, 3) m
    and, per brick, the (n, 8) indices of its corners among them."""
    corner = (cells[:, None, :] + CUBE_CORNERS[None]).reshape(-1, 3)
    key = (corner[:, 0] * (shape[1] + 1) + corner[:, 1]) * (shape[2] + 1) + corner[:, 2]
    ukey, inv = np.unique(key, return_inverse=True)
    nodes = np.stack([ukey // ((shape[1] + 1) * (shape[2] + 1)), (ukey // (shape[2] + 1)) % (shape[1] + 1),
                      ukey % (shape[2] + 1)], axis=1)
    return origin + h * B * nodes, inv.reshape(-1, 8)


def build_stock(target: SurfaceDistance, voxel: float, stock: float, below: float,
                stock_surface: SurfaceDistance | None = None, cut_depth: float | None = None,
                brick: int = BRICK, clip: float | None = None, bounds=None) -> BrickGrid:
    """The stock as a :class:`~sculpt.geometry.grid.BrickGrid`.

    Parameters
    ----------
    target : distance queries to the target mesh (workpiece frame, m)
    voxel : voxel edge h (m)
    stock : stock thickness: the stock is the target offset outward by this (m)
    below : depth under the target down to which removal is tracked (m); a negative value
        starts the band ``-below`` above the target (a thin band about an offset surface,
        as the roughing layers of :mod:`sculpt.paths.offset` use)
    stock_surface : optional distance queries to a closed stock mesh; then the stock is
        that mesh intersected with the offset of the target by ``cut_depth``
    cut_depth : the tool's cutting depth (m), needed with ``stock_surface``
    clip : initial value of the tool field (default: beyond every stock value in the band)
    bounds : optional ``(lo (3,), hi (3,))`` box (m) the grid covers; default the target's
        bounding box grown by the band and two bricks. Clay beyond the box is not stored
        (marching cubes closes the surface at the box's faces).
    """
    if stock_surface is not None:
        if cut_depth is None:
            raise ValueError("a stock mesh needs cut_depth")
        outer = float(cut_depth)
    else:
        outer = float(stock)
    h, B = float(voxel), int(brick)
    shape, origin = _grid_box(target, outer, h, B, bounds)
    index = np.full(shape, EMPTY, dtype=np.int32)
    cells, queried = _coarse_band(target, index, origin, h, B, outer, below)

    # exact distances and gradients at the corners of the candidate bricks
    node_pos, inv = _brick_corners(cells, shape, origin, h, B)
    dn, _, _, gn = target.signed(node_pos)
    queried += len(node_pos)
    d_vox = _interpolate(dn[inv], gn[inv], B, h)                  # (n, B**3) target distance
    vmin, vmax = d_vox.min(axis=1), d_vox.max(axis=1)
    # one voxel of slack on both sides: every grid edge that crosses the surface has both ends in the band
    band = (vmin <= outer + h) & (vmax >= -below - h)
    for state, sel in ((EMPTY, ~band & (vmin > outer + h)), (SOLID, ~band & (vmin <= outer + h))):
        c = cells[sel]
        index[c[:, 0], c[:, 1], c[:, 2]] = state
    d_vox = d_vox[band]
    if stock_surface is None:
        field = d_vox - stock
    else:
        ds, _, _, gs = stock_surface.signed(node_pos)
        field = np.maximum(_interpolate(ds[inv[band]], gs[inv[band]], B, h), d_vox - outer)
    coords = cells[band]
    order = np.lexsort((coords[:, 2], coords[:, 1], coords[:, 0]))   # C order of the brick index
    coords = coords[order]
    field = field[order]
    index[coords[:, 0], coords[:, 1], coords[:, 2]] = np.arange(len(coords), dtype=np.int32)
    # the tool field starts beyond every stock value, so that carved = stock where no tool came
    clip = float(clip if clip is not None else outer + below + CLIP_BRICKS * B * h)
    log.info(f"stock: {len(coords)} band bricks ({len(coords) * B ** 3 / 1e6:.2f} M voxels of "
             f"{np.prod(shape) * B ** 3 / 1e6:.1f} M), {queried} distance queries")
    return BrickGrid(origin=origin, voxel=h, brick=B, shape=shape, index=index, coords=coords.astype(np.int64),
                     stock=field.astype(np.float32), tool=np.full(field.shape, clip, dtype=np.float32), clip=clip)
