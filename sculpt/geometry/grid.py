"""A sparse voxel grid stored in bricks: only the narrow band where clay can be.

The grid samples space at voxel centres ``origin + voxel * (i, j, k)``. Voxels
are grouped in cubic bricks of ``brick`` voxels per axis; brick ``b`` (integer
coordinates (3,)) holds the voxels ``b * brick + (0 .. brick-1)`` on each axis.
Only the bricks of the *band* (between ``below`` under the target and the
outside of the stock) are stored; every other brick is either all ``EMPTY``
(air, outside the stock) or all ``SOLID`` (clay deep inside the target that no
cut may reach), recorded in a dense coarse array :attr:`BrickGrid.index` of
one int32 per brick. A 150 mm model at 0.5 mm is 27 M voxels dense; its band
of 5 + 3 mm is a few million.

Fields live per brick as ``(n_bricks, brick**3)`` float32 arrays, flattened in
C order of the local (i, j, k) index.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

EMPTY = -1  #: index value of a brick of air
SOLID = -2  #: index value of a brick of clay below the tracked band

#: (8, 3) int64 offsets (i, j, k) of the corners of a unit cube: corner c = (c >> 2, c >> 1, c) & 1
CUBE_CORNERS = np.array([[(c >> 2) & 1, (c >> 1) & 1, c & 1] for c in range(8)], dtype=np.int64)
CUBE_CORNERS.setflags(write=False)


def local_offsets(brick: int) -> np.ndarray:
    """(brick**3, 3) int64 local voxel index (i, j, k) of each slot of a brick, C order."""
    r = np.arange(brick)
    return np.stack(np.meshgrid(r, r, r, indexing="ij"), axis=-1).reshape(-1, 3)


@dataclass
class BrickGrid:
    """The band of the voxel grid (see the module docstring).

    Attributes
    ----------
    origin : (3,) world position of voxel (0, 0, 0) (m)
    voxel : voxel edge h (m)
    brick : voxels per brick edge B
    shape : (3,) bricks per axis of the whole grid
    index : (shape) int32 band brick number, or EMPTY / SOLID
    coords : (n, 3) int64 brick coordinates of the band bricks (C order of ``index``)
    stock : (n, B**3) float32 signed distance-like value of the stock, negative in clay (m)
    tool : (n, B**3) float32 least signed distance to the region swept by the wire,
        negative where the tool removed material; starts at ``clip`` (m)
    clip : the value ``tool`` starts at (far from any tool, m)
    """

    origin: np.ndarray
    voxel: float
    brick: int
    shape: tuple
    index: np.ndarray
    coords: np.ndarray
    stock: np.ndarray
    tool: np.ndarray
    clip: float

    @property
    def n_bricks(self) -> int:
        return len(self.coords)

    @property
    def n_voxels(self) -> int:
        return self.n_bricks * self.brick ** 3

    @property
    def fill(self) -> float:
        """Magnitude of the value of a voxel outside the band (one brick edge, m)."""
        return self.brick * self.voxel

    def carved(self) -> np.ndarray:
        """(n, B**3) float32 the carved clay: stock minus swept region (CSG max), negative in clay."""
        return np.maximum(self.stock, -self.tool)

    def brick_origins(self, ids=None) -> np.ndarray:
        """(n, 3) world position of voxel (0, 0, 0) of each band brick (m)."""
        c = self.coords if ids is None else self.coords[ids]
        return self.origin + self.voxel * self.brick * c.astype(np.float64)

    def brick_centres(self, ids=None) -> np.ndarray:
        """(n, 3) world centre of the voxel samples of each band brick (m)."""
        return self.brick_origins(ids) + 0.5 * self.voxel * (self.brick - 1)

    @property
    def brick_radius(self) -> float:
        """Distance from a brick's centre to its farthest voxel sample (m)."""
        return 0.5 * self.voxel * (self.brick - 1) * np.sqrt(3.0)

    def voxel_points(self, ids) -> np.ndarray:
        """(len(ids), B**3, 3) world positions of the voxels of band bricks ``ids`` (m)."""
        return self.brick_origins(ids)[:, None, :] + self.voxel * local_offsets(self.brick)[None]

    def lookup(self, ijk: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Band brick number (or EMPTY / SOLID) and local slot of global voxel indices ijk (N, 3)."""
        B = self.brick
        b = np.floor_divide(ijk, B)
        inside = np.all((b >= 0) & (b < np.asarray(self.shape)), axis=1)
        bid = np.full(len(ijk), EMPTY, dtype=np.int64)
        bc = b[inside]
        bid[inside] = self.index[bc[:, 0], bc[:, 1], bc[:, 2]]
        loc = ijk - b * B
        slot = (loc[:, 0] * B + loc[:, 1]) * B + loc[:, 2]
        return bid, slot

    def sample(self, field: np.ndarray, P: np.ndarray, empty: float, solid: float) -> np.ndarray:
        """Trilinear interpolation of a band field (n, B**3) at points P (N, 3).

        Voxels outside the band take the value ``empty`` (air) or ``solid``.
        """
        P = np.atleast_2d(np.asarray(P, dtype=np.float64))
        g = (P - self.origin) / self.voxel
        i0 = np.floor(g).astype(np.int64)
        fr = g - i0
        out = np.zeros(len(P))
        for corner in range(8):
            o = CUBE_CORNERS[corner]
            bid, slot = self.lookup(i0 + o)
            val = np.where(bid == EMPTY, empty, solid).astype(np.float64)
            band = bid >= 0
            val[band] = field[bid[band], slot[band]]
            w = np.prod(np.where(o == 1, fr, 1.0 - fr), axis=1)
            out += w * val
        return out
