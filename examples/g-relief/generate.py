"""Generate the G relief: a height field of the letter "G" (paper Section 7, Fig. 18).

The letter is rendered with Pillow's own bundled font (no system fonts), blurred
into a smooth height field and triangulated as a 100 mm square relief surface
(8 mm high letter on a flat ground), written as ``g-relief.ply`` beside this
script. Units: millimetres. Run: ``python examples/g-relief/generate.py``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import trimesh
from PIL import Image, ImageDraw, ImageFilter, ImageFont

from sculpt.geometry.mesh import height_field_mesh

SIZE_MM = 100.0      # side of the square relief
HEIGHT_MM = 8.0      # height of the letter above the ground
GRID = 101           # vertices per side (1 mm spacing)
BASE_MM = 12.0       # the relief sits on a slab of clay this thick, clear of the turntable top


def letter_height(grid: int = GRID) -> np.ndarray:
    """(grid, grid) heights in [0, 1] of a blurred "G", row 0 at the top of the letter."""
    res = 400
    img = Image.new("L", (res, res), 0)
    font = ImageFont.load_default(size=int(res * 0.9))
    draw = ImageDraw.Draw(img)
    l, t, r, b = draw.textbbox((0, 0), "G", font=font)
    draw.text(((res - (r - l)) / 2 - l, (res - (b - t)) / 2 - t), "G", fill=255, font=font)
    img = img.filter(ImageFilter.GaussianBlur(radius=res / 60))
    img = img.resize((grid, grid), Image.Resampling.BILINEAR)
    h = np.asarray(img, dtype=np.float64) / 255.0
    return np.clip((h - 0.1) / 0.8, 0.0, 1.0)  # flat ground, flat top, smooth flanks


def relief_mesh() -> trimesh.Trimesh:
    h = letter_height()[::-1]  # image rows run downwards; mesh y runs upwards
    xs = np.linspace(-SIZE_MM / 2, SIZE_MM / 2, GRID)
    X, Y = np.meshgrid(xs, xs, indexing="xy")
    return trimesh.Trimesh(*height_field_mesh(X, Y, BASE_MM + HEIGHT_MM * h), process=False)


if __name__ == "__main__":
    out = Path(__file__).resolve().parent / "g-relief.ply"
    relief_mesh().export(out, encoding="binary")
    print(f"wrote {out}")
