"""Generate the eye: a concave eye socket with an eyeball and two lids (paper Fig. 15).

The case where toolpaths made by CAD software collide: the socket is a deep
bowl, so a loop tool following the surface normal near the rim would drive its
handle into the brow. A smooth height field over an 80 mm square (1 mm grid),
written as ``eye.ply`` beside this script. Units: millimetres.
Run: ``python examples/eye/generate.py``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import trimesh

from sculpt.geometry.mesh import height_field_mesh

SIZE_MM = 80.0
GRID = 81
SOCKET_DEPTH_MM = 16.0
EYEBALL_RADIUS_MM = 13.0


def smooth_max(a: np.ndarray, b: np.ndarray, k: float = 1.0) -> np.ndarray:
    """A max with a fillet of about k millimetres (log-sum-exp)."""
    m = np.maximum(a, b)
    return m + k * np.log(np.exp((a - m) / k) + np.exp((b - m) / k))


def height(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Surface height z (mm) over the plane: socket bowl, eyeball, upper and lower lid."""
    r2 = (x / 32.0) ** 2 + (y / 24.0) ** 2
    socket = -SOCKET_DEPTH_MM * np.clip(1.0 - r2, 0.0, None) ** 2
    R = EYEBALL_RADIUS_MM
    eyeball = np.sqrt(np.clip(R ** 2 - x ** 2 - y ** 2, 0.0, None)) - SOCKET_DEPTH_MM - 2.0
    eyeball = np.where(x ** 2 + y ** 2 < R ** 2, eyeball, -1e3)
    z = smooth_max(socket, eyeball, k=1.0)
    window = np.exp(-(x / 20.0) ** 4)
    upper = 5.0 * window * np.exp(-((y - (11.0 - 0.012 * x ** 2)) / 3.5) ** 2)
    lower = 3.0 * window * np.exp(-((y + (11.0 - 0.010 * x ** 2)) / 3.0) ** 2)
    return z + upper + lower


def eye_mesh() -> trimesh.Trimesh:
    xs = np.linspace(-SIZE_MM / 2, SIZE_MM / 2, GRID)
    X, Y = np.meshgrid(xs, xs, indexing="xy")
    return trimesh.Trimesh(*height_field_mesh(X, Y, height(X, Y)), process=False)


if __name__ == "__main__":
    out = Path(__file__).resolve().parent / "eye.ply"
    eye_mesh().export(out, encoding="binary")
    print(f"wrote {out}")
