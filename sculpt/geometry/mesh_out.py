"""The carved surface: marching cubes over the band, and a deterministic binary PLY.

Marching cubes (scikit-image, Lewiner's variant) runs on dense blocks of
``SUPER`` bricks per axis plus a one-voxel skirt from the next block, so
that every cube of the grid is in exactly one block; blocks without a sign
change are skipped. A vertex on a face shared by two blocks comes out of
both for the same grid edge, and vertices are welded by their edge.
"""

from __future__ import annotations

import numpy as np

from ..core.artefacts import atomic_write_bytes
from .grid import CUBE_CORNERS, EMPTY, BrickGrid

SUPER = 8  #: bricks per axis of one marching-cubes block


def _dense_block(grid: BrickGrid, field_ext: np.ndarray, index_pad: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Dense values of block c: (SUPER * B + 1,)**3, bricks beyond the band filled with +-fill."""
    B, S = grid.brick, SUPER
    s = c * S
    idx = index_pad[s[0]:s[0] + S + 1, s[1]:s[1] + S + 1, s[2]:s[2] + S + 1]
    vals = field_ext[idx].reshape(S + 1, S + 1, S + 1, B, B, B)
    dense = vals.transpose(0, 3, 1, 4, 2, 5).reshape((S + 1) * B, (S + 1) * B, (S + 1) * B)
    return dense[:S * B + 1, :S * B + 1, :S * B + 1]


def extract_surface(grid: BrickGrid, field: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The zero level set of a band field (default: the carved clay) as a triangle mesh.

    Returns
    -------
    V : (n, 3) float64 vertices, workpiece frame (m), sorted by the grid edge they lie on
    F : (m, 3) int64 triangles, counter-clockwise seen from outside the clay (normals outward)
    """
    from skimage.measure import marching_cubes

    if field is None:
        field = grid.carved()
    B, S = grid.brick, SUPER
    nb = grid.n_bricks
    fill = np.float32(grid.fill)
    # values at (or within float32 noise of) the level put a vertex on a grid point from several
    # edges at once; nudged into the air by 1/100 voxel every vertex lies strictly inside its edge,
    # far enough from its ends to tell in float32 (the vertex moves by at most 1/100 voxel)
    eps = np.float32(1e-2 * grid.voxel)
    field = np.where(np.abs(field) < eps, eps, field).astype(np.float32)
    field_ext = np.concatenate([field,
                                np.full((1, B ** 3), fill, np.float32),     # EMPTY -> nb
                                np.full((1, B ** 3), -fill, np.float32)])   # SOLID -> nb + 1
    remap = np.where(grid.index >= 0, grid.index, np.where(grid.index == EMPTY, nb, nb + 1)).astype(np.int64)
    nsup = -(-np.asarray(grid.shape) // S)
    index_pad = np.full(tuple(nsup * S + 1), nb, dtype=np.int64)
    index_pad[:grid.shape[0], :grid.shape[1], :grid.shape[2]] = remap
    # a block holds cubes up to the first voxel of the next block: band bricks b touch blocks b // S and (b - 1) // S
    cand = np.concatenate([(grid.coords - o) // S for o in CUBE_CORNERS])
    cand = cand[np.all(cand >= 0, axis=1)]
    ckey = np.unique((cand[:, 0] * nsup[1] + cand[:, 1]) * nsup[2] + cand[:, 2])
    cand = np.stack([ckey // (nsup[1] * nsup[2]), (ckey // nsup[2]) % nsup[1], ckey % nsup[2]], axis=1)
    verts, faces, nv = [], [], 0
    for c in cand:
        block = _dense_block(grid, field_ext, index_pad, c)
        if not (block.min() < 0.0 < block.max()):
            continue
        v, f, _, _ = marching_cubes(block, level=0.0, allow_degenerate=False)
        verts.append(v.astype(np.float64) + c * S * B)
        faces.append(f.astype(np.int64) + nv)
        nv += len(v)
    if not verts:
        return np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64)
    Vg = np.concatenate(verts)
    F = np.concatenate(faces)
    # a vertex lies strictly inside one grid edge, or (Lewiner's extra vertex of an ambiguous
    # case) inside one cube: weld edge vertices by their edge (lower grid point and axis), one
    # int64 key each, since two blocks give the same edge the same vertex; cube vertices are
    # never shared (a cube is in one block) and keep their own keys, after all edge keys
    lower = np.floor(Vg).astype(np.int64)
    frac = Vg - lower
    axis = np.argmax(frac, axis=1)
    nz = np.count_nonzero(frac, axis=1)
    if np.any((nz != 1) & (nz != 3)):
        raise RuntimeError("marching cubes gave a vertex on a grid point or a cube face")
    dims = np.asarray(grid.shape, dtype=np.int64) * B + 1
    key = ((lower[:, 0] * dims[1] + lower[:, 1]) * dims[2] + lower[:, 2]) * 3 + axis
    inner = np.flatnonzero(nz == 3)
    key[inner] = 3 * int(np.prod(dims)) + np.arange(len(inner))
    ukey, first, inv = np.unique(key, return_index=True, return_inverse=True)
    Vu = Vg[first]
    F = inv.ravel()[F]
    F = F[(F[:, 0] != F[:, 1]) & (F[:, 1] != F[:, 2]) & (F[:, 0] != F[:, 2])]
    # with values negative inside, skimage's default ('descent') winding is already outward
    return grid.origin + grid.voxel * Vu, F


def encode_ply(V: np.ndarray, F: np.ndarray) -> bytes:
    """Binary little-endian PLY bytes of a triangle mesh (float32 vertices, int32 indices)."""
    header = ("ply\nformat binary_little_endian 1.0\ncomment sculpt carved surface, metres\n"
              f"element vertex {len(V)}\nproperty float x\nproperty float y\nproperty float z\n"
              f"element face {len(F)}\nproperty list uchar int vertex_indices\nend_header\n").encode("ascii")
    fv = np.zeros(len(F), dtype=[("n", "u1"), ("i", "<i4", (3,))])
    fv["n"] = 3
    fv["i"] = F
    return header + np.ascontiguousarray(V, dtype="<f4").tobytes() + fv.tobytes()


def write_ply(path, V: np.ndarray, F: np.ndarray) -> None:
    """Write a binary PLY atomically."""
    atomic_write_bytes(path, encode_ply(V, F))
