"""Boundary loops, cutting points ("corners") and boundary values (Section 4.3, Fig. 9).

The four cutting points c0..c3 split a patch's boundary loop into four
segments, taken in loop order starting at c0:

==========  ===========  ==================================================
segment     from -> to   Dirichlet value
==========  ===========  ==================================================
A           c0 -> c1     ``d(s)``, s = arc-length fraction from c0 (0) to c1 (1)
B           c1 -> c2     1
C           c2 -> c3     ``d(s)``, s = arc-length fraction from c3 (0) to c2 (1)
D           c3 -> c0     0
==========  ===========  ==================================================

So B and D are the pair with values 1 and 0, and A and C the interpolated
pair; ``d`` is the user's distribution (:func:`distribution_values`). The
isolines of the harmonic field then run from segment A to segment C, i.e.
roughly parallel to D and B. When the corners are given against the loop's
direction, the loop is walked the other way, so the user's order c0..c3
always decides which segments are which.

Automatic corners (:func:`auto_corners`): c0 is the boundary vertex farthest
from the loop's arc-length centroid (first in loop order on ties); c1, c2, c3
are the boundary vertices nearest to a quarter, half and three quarters of
the loop's length from c0 along the loop. On a square this finds its
corners; on any loop it gives four well-spread points and segments of equal
length.
"""

from __future__ import annotations

import numpy as np

from ..core.artefacts import fill_defaults, load_schema
from ..core.config import DESIGN
from ..core.errors import UserError
from ..geometry.mesh import boundary_loops  # noqa: F401 - the loops a patch's corners lie on, walked in one place


def loop_arclength(V: np.ndarray, loop: np.ndarray) -> np.ndarray:
    """Cumulative arc length (k + 1,) along a closed loop; last entry is the loop length (m)."""
    P = np.asarray(V)[loop]
    seg = np.linalg.norm(np.roll(P, -1, axis=0) - P, axis=1)
    return np.concatenate([[0.0], np.cumsum(seg)])


def snap_corners(V: np.ndarray, loop: np.ndarray, points: np.ndarray, tolerance: float,
                 field: str = "corners") -> np.ndarray:
    """Loop positions (4,) of the boundary vertices nearest to four cutting points.

    Refuses (:class:`UserError` naming ``field[k]``) a point farther than
    ``tolerance`` (m) from every boundary vertex, and two points that snap to
    the same vertex.
    """
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    P = np.asarray(V)[loop]
    d2 = ((points[:, None, :] - P[None, :, :]) ** 2).sum(axis=2)
    pos = np.argmin(d2, axis=1)
    dist = np.sqrt(d2[np.arange(len(points)), pos])
    for k in range(len(points)):
        if dist[k] > tolerance:
            raise UserError(
                f"cutting point is {dist[k] * 1e3:.3g} mm from the patch boundary, more than the "
                f"tolerance of {tolerance * 1e3:.3g} mm", field=f"{field}[{k}]")
    for k in range(len(points)):
        for j in range(k):
            if pos[j] == pos[k]:
                raise UserError(f"cutting point snaps to the same boundary vertex as {field}[{j}]",
                                field=f"{field}[{k}]")
    return pos.astype(np.int64)


def auto_corners(V: np.ndarray, loop: np.ndarray) -> np.ndarray:
    """Four well-spread loop positions (4,), by the rule in the module docstring."""
    k = len(loop)
    if k < 4:
        raise UserError(f"a patch boundary needs at least 4 vertices, found {k}", field="corners")
    s = loop_arclength(V, loop)
    P = np.asarray(V)[loop]
    seg = np.diff(s)
    mid = 0.5 * (P + np.roll(P, -1, axis=0))
    centroid = (mid * seg[:, None]).sum(axis=0) / max(s[-1], 1e-300)
    r = np.linalg.norm(P - centroid, axis=1)
    # ties within a relative 1e-9 go to the first vertex in loop order (determinism on symmetric loops)
    start = int(np.flatnonzero(r >= r.max() * (1 - 1e-9))[0])
    length = s[-1]
    rel = (s[:-1] - s[start]) % length
    pos = [start]
    for frac in (0.25, 0.5, 0.75):
        d = np.abs(rel - frac * length)
        d = np.minimum(d, length - d)
        d[pos] = np.inf
        pos.append(int(np.argmin(d)))
    return np.array(pos, dtype=np.int64)


def orient_corners(loop: np.ndarray, pos: np.ndarray, field: str = "corners") -> tuple[np.ndarray, np.ndarray]:
    """(loop, positions) with the loop walked so that c0, c1, c2, c3 follow each other.

    Raises :class:`UserError` when the four points do not lie in cyclic order
    in either direction.
    """
    k = len(loop)
    rel = (pos - pos[0]) % k
    if rel[1] < rel[2] < rel[3]:
        return loop, pos
    if rel[1] > rel[2] > rel[3]:
        flipped = loop[::-1].copy()
        return flipped, (k - 1 - pos).astype(np.int64)
    raise UserError("the four cutting points must follow each other around the patch boundary "
                    "(c0, c1, c2, c3 in order, either way round)", field=field)


def distribution_defaults(dist: dict) -> dict:
    """``dist`` with the missing fields of its kind filled from design.v1's ``$defs.distribution``
    (no kind: linear)."""
    root = load_schema(DESIGN, 1)
    return fill_defaults({"kind": "linear", **dist}, root["$defs"]["distribution"], root)


def check_distribution(dist: dict, field: str = "distribution") -> None:
    """Refuse a distribution that is not a monotone map of [0, 1] into [0, 1] (:class:`UserError`)."""
    dist = distribution_defaults(dist)
    kind = dist["kind"]
    if kind == "linear":
        return
    if kind == "power":
        e = dist["exponent"]
        if not (isinstance(e, (int, float)) and np.isfinite(e) and e > 0):
            raise UserError(f"expected an exponent > 0, found {e!r}", field=f"{field}.exponent")
        return
    if kind == "breakpoints":
        pts = dist.get("points")
        if not isinstance(pts, list) or len(pts) < 2:
            raise UserError("expected at least 2 [s, value] pairs", field=f"{field}.points")
        arr = np.asarray(pts, dtype=np.float64)
        if arr.ndim != 2 or arr.shape[1] != 2 or not np.all(np.isfinite(arr)):
            raise UserError("expected [s, value] pairs of numbers", field=f"{field}.points")
        for i, (s, v) in enumerate(arr):
            if not (0.0 <= s <= 1.0):
                raise UserError(f"s must be in [0, 1], found {s:g}", field=f"{field}.points[{i}][0]")
            if not (0.0 <= v <= 1.0):
                raise UserError(f"value must be in [0, 1], found {v:g}", field=f"{field}.points[{i}][1]")
            if i and s <= arr[i - 1, 0]:
                raise UserError(f"s must increase, found {s:g} after {arr[i - 1, 0]:g}",
                                field=f"{field}.points[{i}][0]")
            if i and v < arr[i - 1, 1]:
                raise UserError(f"values must not decrease (monotone), found {v:g} after {arr[i - 1, 1]:g}",
                                field=f"{field}.points[{i}][1]")
        return
    raise UserError(f"unknown distribution kind {kind!r}", field=f"{field}.kind")


def distribution_values(dist: dict, s: np.ndarray) -> np.ndarray:
    """The distribution ``d(s)`` at arc-length fractions s in [0, 1] (validated by :func:`check_distribution`)."""
    s = np.clip(np.asarray(s, dtype=np.float64), 0.0, 1.0)
    dist = distribution_defaults(dist)
    kind = dist["kind"]
    if kind == "linear":
        return s
    if kind == "power":
        return s ** float(dist["exponent"])
    pts = np.asarray(dist["points"], dtype=np.float64)
    return np.interp(s, pts[:, 0], pts[:, 1])


def boundary_values(V: np.ndarray, loop: np.ndarray, pos: np.ndarray, dist: dict) -> np.ndarray:
    """Dirichlet values (k,) of the loop's vertices, per the table in the module docstring.

    ``loop`` and ``pos`` must be oriented (:func:`orient_corners`).
    """
    k = len(loop)
    s = loop_arclength(V, loop)
    length = s[-1]
    rel = (s[:-1] - s[pos[0]]) % length          # arc length from c0 along the loop, (k,)
    at = rel[pos]                                # arc length of c0..c3
    at[0] = 0.0
    z = np.empty(k)
    idx = (np.arange(k) - pos[0]) % k            # loop steps from c0
    step = (pos - pos[0]) % k
    segA = idx <= step[1]
    segB = (idx >= step[1]) & (idx <= step[2])
    segC = (idx >= step[2]) & (idx <= step[3])
    segD = ~(segA | segB | segC)
    z[segA] = distribution_values(dist, rel[segA] / max(at[1], 1e-300))
    z[segC] = distribution_values(dist, (at[3] - rel[segC]) / max(at[3] - at[2], 1e-300))
    # the corners belong to the constant segments: c1, c2 -> 1 and c3, c0 -> 0
    z[segB] = 1.0
    z[segD] = 0.0
    z[pos[[0, 3]]] = 0.0
    return z
