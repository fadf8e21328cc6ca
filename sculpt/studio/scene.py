"""What the studio draws, as plain arrays: colours, polylines as segments, the cell's parts.

Everything here is in the workpiece frame (m) and independent of viser, so
that it can be tested and reused by the replay view.
"""

from __future__ import annotations

import numpy as np

#: patch colours (RGB 0-255), distinct and light enough for the paths drawn over them
PALETTE = np.array([[141, 211, 199], [255, 255, 179], [190, 186, 218], [251, 128, 114], [128, 177, 211],
                    [253, 180, 98], [179, 222, 105], [252, 205, 229], [217, 217, 217], [188, 128, 189],
                    [204, 235, 197], [255, 237, 111]], dtype=np.uint8)
#: the target before it is decomposed
NEUTRAL = (200, 200, 200)
#: a pedestal's stem and the target faces it joins (no patch)
PEDESTAL = (176, 132, 96)
STROKE = (220, 30, 30)
SELECTED = (30, 30, 220)
#: thickness of drawn toolpaths (m)
PATH_THICKNESS = 0.0006
#: where the design view's camera starts, from the model's centre, in model sizes (front right, above)
DESIGN_CAMERA_OFFSET = np.array([0.8, -1.2, 0.8])
#: the direction the replay's camera looks from, at the middle of the motion, as far as the motion is wide
REPLAY_CAMERA_OFFSET = np.array([0.5, -1.2, 0.7])
#: segments drawn around a circle
CIRCLE_SEGMENTS = 96
#: reach of the UR5 from its shoulder axis (m, Universal Robots' data sheet)
UR5_REACH = 0.85


def patch_colour(k: int) -> tuple[int, int, int]:
    return tuple(int(c) for c in PALETTE[k % len(PALETTE)])


def polyline_segments(P: np.ndarray, offsets: np.ndarray | None = None) -> np.ndarray:
    """(S, 2, 3) segments of polylines: P (N, 3), polyline k is ``P[offsets[k]:offsets[k+1]]``."""
    P = np.asarray(P, dtype=np.float64).reshape(-1, 3)
    if offsets is None:
        offsets = np.array([0, len(P)])
    offsets = np.asarray(offsets, dtype=np.int64)
    ok = np.ones(max(len(P) - 1, 0), bool)
    ok[(offsets[1:-1] - 1)[(offsets[1:-1] > 0) & (offsets[1:-1] <= len(ok))]] = False
    idx = np.flatnonzero(ok)
    return np.stack([P[idx], P[idx + 1]], axis=1) if len(idx) else np.zeros((0, 2, 3))


def loop_segments(P: np.ndarray) -> np.ndarray:
    """(n, 2, 3) segments of a closed loop through P (n, 3)."""
    P = np.asarray(P, dtype=np.float64)
    return np.stack([P, np.roll(P, -1, axis=0)], axis=1)


def ramp(t: np.ndarray) -> np.ndarray:
    """(N, 3) uint8 colours from dark blue (t = 0) to yellow (t = 1): the order of paths."""
    t = np.clip(np.asarray(t, dtype=np.float64), 0, 1)[:, None]
    lo, hi = np.array([40, 40, 150.0]), np.array([250, 200, 20.0])
    return (lo + (hi - lo) * t).astype(np.uint8)


def deviation_colours(dev_mm: np.ndarray, scale_mm: float) -> np.ndarray:
    """(N, 3) uint8: blue for clay cut below the target, white within, red for clay left above it."""
    t = np.clip(np.asarray(dev_mm, dtype=np.float64) / max(scale_mm, 1e-9), -1, 1)[:, None]
    white = np.array([245, 245, 245.0])
    red, blue = np.array([200, 30, 30.0]), np.array([30, 60, 200.0])
    out = np.where(t >= 0, white + (red - white) * t, white + (blue - white) * (-t))
    return out.astype(np.uint8)


def circle(centre, radius: float, z: float) -> np.ndarray:
    a = np.linspace(0, 2 * np.pi, CIRCLE_SEGMENTS, endpoint=False)
    c = np.asarray(centre, dtype=np.float64)
    return np.stack([c[0] + radius * np.cos(a), c[1] + radius * np.sin(a), np.full_like(a, z)], axis=1)


def cylinder(radius: float, z0: float, z1: float) -> tuple[np.ndarray, np.ndarray]:
    """A closed cylinder about the z axis from z0 to z1: vertices (2n + 2, 3), faces (4n, 3)."""
    n = CIRCLE_SEGMENTS
    ring = circle((0, 0), radius, 0.0)
    V = np.vstack([ring + [0, 0, z0], ring + [0, 0, z1], [[0, 0, z0], [0, 0, z1]]])
    i = np.arange(n)
    j = (i + 1) % n
    side = np.concatenate([np.stack([i, j, n + j], 1), np.stack([i, n + j, n + i], 1)])
    bottom = np.stack([np.full(n, 2 * n), j, i], 1)
    top = np.stack([np.full(n, 2 * n + 1), n + i, n + j], 1)
    return V, np.concatenate([side, bottom, top])


def stem_mesh(stem) -> tuple[np.ndarray, np.ndarray]:
    """A pedestal's stem (:class:`sculpt.geometry.pedestal.Pedestal`, workpiece frame) as a closed
    mesh from the turntable top to the stem's top: vertices (n, 3), faces (m, 3)."""
    if stem.shape == "cylinder":
        V, F = cylinder(stem.half_width, 0.0, stem.top)
    else:
        h = stem.half_width
        V = np.array([[x, y, z] for z in (0.0, stem.top) for x, y in ((-h, -h), (h, -h), (h, h), (-h, h))])
        i = np.arange(4)
        j = (i + 1) % 4
        F = np.concatenate([np.stack([i, j, 4 + j], 1), np.stack([i, 4 + j, 4 + i], 1),
                            [[0, 2, 1], [0, 3, 2], [4, 5, 6], [4, 6, 7]]])
    return V + [stem.centre[0], stem.centre[1], 0.0], F


def box_segments(lo, hi) -> np.ndarray:
    """(12, 2, 3) edges of an axis-aligned box."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    c = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    edges = [(0, 1), (2, 3), (4, 5), (6, 7), (0, 2), (1, 3), (4, 6), (5, 7), (0, 4), (1, 5), (2, 6), (3, 7)]
    return np.stack([c[[a for a, _ in edges]], c[[b for _, b in edges]]], axis=1)


def tool_segments(centreline: np.ndarray, handle_top: float, pose: np.ndarray) -> np.ndarray:
    """The loop (its centreline, tool frame) and the handle's axis up to ``handle_top`` (m), at ``pose`` (4, 4)."""
    top = centreline[np.argmax(centreline[:, 2])][2]
    handle = np.array([[0, 0, top], [0, 0, handle_top]])
    seg = np.concatenate([polyline_segments(centreline), handle[None]])
    return seg @ pose[:3, :3].T + pose[:3, 3]
