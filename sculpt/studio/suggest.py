"""A first set of strokes for a mesh that has none: patches that are disks of a size the tool suits.

A closed scan cannot be one patch (init-paths needs disks). The proposal
spreads seeds over the surface by farthest-point sampling, as many as the
area needs for patches about :data:`PATCH_WIDTHS` tool widths across, and
puts one short stroke at each seed (the seed and a point a tool width
away, less on a mesh small for the tool), named ``patch-<k>``. The decomposition grows one patch per stroke;
while some patch is not a disk, the seeds are made denser. The strokes are
ordinary strokes the user then moves, names, deletes or adds to.
"""

from __future__ import annotations

import numpy as np

from . import pipeline as pl

#: target patch size across, in tool widths: wide enough for several paths, small enough that a
#: patch on a curved scan stays a disk and within the tool's reach from one turntable angle
PATCH_WIDTHS = 8.0
#: times the seeds are made denser when some patch is not a disk
MAX_ROUNDS = 4
#: seed density growth per round
GROWTH = 1.5
#: longest stroke, in seed spacings (the square root of the area per seed)
STROKE_SPACING_FRACTION = 0.2
#: fewest patches of a closed surface (one patch of it is never a disk)
MIN_CLOSED = 2


def farthest_points(P: np.ndarray, k: int, first: int = 0) -> np.ndarray:
    """Indices (k,) of k points of P (n, 3) spread by farthest-point sampling from ``first``."""
    k = min(k, len(P))
    chosen = [first]
    d = np.linalg.norm(P - P[first], axis=1)
    for _ in range(k - 1):
        i = int(np.argmax(d))
        chosen.append(i)
        d = np.minimum(d, np.linalg.norm(P - P[i], axis=1))
    return np.asarray(chosen, dtype=np.int64)


def surface_area(V: np.ndarray, F: np.ndarray) -> float:
    return float(0.5 * np.linalg.norm(np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]]), axis=1).sum())


def seed_count(area: float, tool_width: float, closed: bool) -> int:
    """Patches for a surface of ``area`` (m^2) cut by a tool ``tool_width`` (m) wide."""
    n = int(np.ceil(area / (PATCH_WIDTHS * tool_width) ** 2))
    return max(n, MIN_CLOSED if closed else 1)


def strokes_at(V: np.ndarray, seeds: np.ndarray, T: np.ndarray, step: float) -> list[dict]:
    """One two-point stroke per seed vertex: the seed and the nearest vertex at least ``step`` (m) away
    (mesh coordinates, as design.json stores them)."""
    out = []
    for k, i in enumerate(seeds.tolist()):
        d = np.linalg.norm(V - V[i], axis=1)
        far = np.flatnonzero(d >= step)
        pts = [V[i]] if not len(far) else [V[i], V[far[np.argmin(d[far])]]]
        mesh = pl.to_mesh_coords(T, np.asarray(pts))
        out.append({"patch": f"patch-{k}", "points": np.round(mesh, 6).tolist()})
    return out


def suggest_strokes(V_raw: np.ndarray, F_raw: np.ndarray, design: dict, tool_width: float) -> tuple[list, object]:
    """Strokes (design.json form) whose patches are all disks, and their decomposition.

    ``design``: resolved (defaults filled) and without strokes; tool_width in m. The last round's
    strokes are returned even when some patch is still not a disk (the decomposition's warnings
    say which).
    """
    base = {**design, "strokes": []}
    dec = pl.decompose_design(V_raw, F_raw, base)
    V, F, T = dec.vertices, dec.faces, dec.mesh_to_workpiece
    if dec.patch_is_disk.all():
        return [], dec
    closed = not len(dec.boundary)
    n = seed_count(surface_area(V, F), tool_width, closed)
    # start at the highest point: the top of a scan is where a sculptor looks first
    first = int(np.argmax(V[:, 2]))
    area = surface_area(V, F)
    strokes = []
    for _ in range(MAX_ROUNDS):
        # a stroke a tool width long, but far shorter than the seeds' spacing on a small mesh, so
        # that no two strokes touch (touching strokes would have to name one patch)
        step = min(tool_width, STROKE_SPACING_FRACTION * np.sqrt(area / n))
        strokes = strokes_at(V, farthest_points(V, n, first), T, step)
        dec = pl.decompose_design(V_raw, F_raw, {**design, "strokes": strokes})
        if dec.patch_is_disk.all():
            break
        n = int(np.ceil(n * GROWTH))
    return strokes, dec
