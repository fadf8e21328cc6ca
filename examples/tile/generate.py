"""Generate the tile: a small wavy relief, the quick default example.

A 60 x 40 mm height field with a gentle swell (4 mm) on a 1 mm grid, written
as ``tile.ply`` beside this script. One patch, a handful of isoline cuts: the
whole pipeline, mesh to URScript, in about two minutes on a 2-core machine.
Units: millimetres. Run: ``python examples/tile/generate.py``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import trimesh

from sculpt.geometry.mesh import height_field_mesh

SIZE_MM = (60.0, 40.0)
SPACING_MM = 1.0
SWELL_MM = 4.0
BASE_MM = 12.0   # the relief sits on a slab of clay this thick, clear of the turntable top


def height(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Surface height z (mm) above the turntable top: a swell, highest in the middle."""
    return BASE_MM + SWELL_MM * np.cos(np.pi * x / SIZE_MM[0]) ** 2 * np.cos(np.pi * y / SIZE_MM[1]) ** 2


def tile_mesh() -> trimesh.Trimesh:
    nx, ny = (int(round(s / SPACING_MM)) + 1 for s in SIZE_MM)
    X, Y = np.meshgrid(np.linspace(-SIZE_MM[0] / 2, SIZE_MM[0] / 2, nx),
                       np.linspace(-SIZE_MM[1] / 2, SIZE_MM[1] / 2, ny), indexing="xy")
    return trimesh.Trimesh(*height_field_mesh(X, Y, height(X, Y)), process=False)


if __name__ == "__main__":
    out = Path(__file__).resolve().parent / "tile.ply"
    tile_mesh().export(out, encoding="binary")
    print(f"wrote {out}")
