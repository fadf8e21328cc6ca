"""Limits on how fast the tool frames turn along a path (roughing layers; an optional turn rate on
finishing paths).

The layer's normal jumps at its concave creases (where two parts of the
target are equally near; up to 90 deg between neighbouring points on the
head's chin), and the path turns a corner there. On roughing paths the frames
are therefore limited to turn at most ``max_step`` (the patch's
``max_normal_turn_deg``, the turn init-paths keeps between consecutive points
by shortening the step where it can) from one point to the next, by
:func:`limit_frame_turns`: the frames are re-parametrised along their own
rotation path by cumulative turning angle, and that parameter is replaced by
its closest (max-norm) sequence that rises by at most ``max_step`` per point
(the mean of the largest such sequence below it and the smallest above), so a
jump is spread evenly over the points before and after it and less than half
of it is still missing at the crease itself (the tool stands near the
bisector there). A path whose frames turn by at most ``max_step`` everywhere
keeps them bit for bit, and so do the points beyond a jump's spread. The limit
acts on whole frames, so it also spreads the turn of the facing round a corner
of the path (which then leaves the path tangent by up to half the corner's
excess over the cap, a slightly wider swath for a roughing cut).

On finishing paths a turn rate can be set (the patch's ``max_frame_turn_deg_per_mm``, off by
default): the same limit, with the frames' turn bounded per unit of arc length instead of per
point. Where the relief's features are narrower than the loop (the blurred letter of the
g-relief example: the normal turns 35-60 deg from one 3 mm point to the next over a stroke's
ridge and at its foot) a frame that follows the normal swings the handle end by 10 cm between
two points, which no joint motion between them follows; the loop cannot follow such a feature
anyway, and the optimiser's surface matching (eq. 4) decides where the wire goes.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from .surface import check_offsets, path_ids

#: A point farther than this (m) from its closest point on the target (face/bary) lies on an offset
#: layer (the toolpaths' points on the target are on their faces to rounding, 1e-9 m by contract).
ON_TARGET = 1e-9


def path_layer_offsets(points: np.ndarray, face: np.ndarray, bary: np.ndarray, path_offsets: np.ndarray,
                       V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """(P,) largest distance (m) of a path's points from their closest target points ``face``/``bary``;
    0 for paths on the target (within :data:`ON_TARGET`) and for empty ones."""
    off = check_offsets(path_offsets, len(points))
    foot = np.einsum("nk,nkd->nd", bary, V[F[face]])
    d = np.linalg.norm(points - foot, axis=1)
    out = np.zeros(len(off) - 1)
    np.maximum.at(out, path_ids(off), d)
    return np.where(out > ON_TARGET, out, 0.0)


def lipschitz_midpoint(phi: np.ndarray, step: float, at: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The sequence closest to the non-decreasing ``phi`` (n,) in the max norm whose consecutive
    values differ by at most ``step``: the mean of the largest such sequence below it,
    min_j (phi_j + step |i - j|), and the smallest above it, max_j (phi_j - step |i - j|). Returns it
    and a mask (n,) of the entries that are ``phi`` itself (bit for bit), which is every entry where
    ``phi`` already rises by at most ``step`` on both sides. With positions ``at`` (n,) increasing
    (e.g. arc length), ``|i - j|`` is ``|at_i - at_j|``: a bound on the rate, ``step`` per unit."""
    phi = np.asarray(phi, dtype=np.float64)
    ramp = step * (np.arange(len(phi)) if at is None else np.asarray(at, dtype=np.float64))
    g = phi - ramp                 # phi non-decreasing: only j <= i can bind the min, only j >= i the max
    below = np.minimum.accumulate(g)
    above = np.maximum.accumulate(g[::-1])[::-1]
    same = (below == g) & (above == g)
    return np.where(same, phi, ramp + 0.5 * (below + above)), same


def limit_frame_turns(R: np.ndarray, path_offsets: np.ndarray, paths: np.ndarray,
                      max_step: np.ndarray | float, points: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Frames (N, 3, 3) of the paths ``paths`` (P,) bool turned so that consecutive frames of a path
    differ by at most ``max_step`` (scalar or (P,) rad, > 0) and a mask (N,) of the frames changed.
    With the path ``points`` (N, 3), ``max_step`` is a rate (rad per unit of arc length): two
    frames a step h apart then differ by at most ``max_step * h``.

    Each path's frames are a polyline on SO(3); phi (its cumulative rotation angle) is replaced by
    :func:`lipschitz_midpoint` and the frames by the polyline's point at that parameter (geodesic
    interpolation between the two frames around it), so the rotation between consecutive results
    is at most their difference of parameter (triangle inequality), i.e. ``max_step``. Frames whose
    parameter stays are returned bit for bit. Other paths are not touched.
    """
    off = check_offsets(path_offsets, len(R))
    cap = np.broadcast_to(np.asarray(max_step, dtype=np.float64), (len(off) - 1,))
    out = R.copy()
    changed = np.zeros(len(R), dtype=bool)
    for k in np.flatnonzero(np.asarray(paths, dtype=bool)):
        a, b = int(off[k]), int(off[k + 1])
        if b - a < 2:
            continue
        Rk = R[a:b]
        rel = Rotation.from_matrix(np.swapaxes(Rk[:-1], 1, 2) @ Rk[1:]).as_rotvec()   # (n-1, 3)
        turn = np.linalg.norm(rel, axis=1)
        # the gap between consecutive frames: one step, or the arc length between their points
        h = np.ones(b - a - 1) if points is None else np.linalg.norm(np.diff(points[a:b], axis=0), axis=1)
        if np.all(turn <= cap[k] * h):
            continue
        at = np.concatenate([[0.0], np.cumsum(h)])
        phi = np.concatenate([[0.0], np.cumsum(turn)])
        psi, same = lipschitz_midpoint(phi, float(cap[k]), at)
        move = np.flatnonzero(~same)
        seg = np.clip(np.searchsorted(phi, psi[move], side="right") - 1, 0, len(turn) - 1)
        with np.errstate(invalid="ignore", divide="ignore"):
            frac = np.where(turn[seg] > 0, (psi[move] - phi[seg]) / np.where(turn[seg] > 0, turn[seg], 1.0), 0.0)
        frac = np.clip(frac, 0.0, 1.0)
        out[a + move] = Rk[seg] @ Rotation.from_rotvec(frac[:, None] * rel[seg]).as_matrix()
        changed[a + move] = True
    return out, changed
