"""The joint path the robot follows between trajectory waypoints, shared by optimise and retime.

A trajectory is a list of joint waypoints with labels; runs of equal labels are cut into
**pieces** (:func:`split_pieces`), each executed rest to rest. A cut and its approach and
retract (inter runs on either side of it) are one piece: the tool passes the clay's entry and
exit moving, along the lead-in and lead-out that join the cut tangentially
(:func:`sculpt.optimise.layout.lead_poses`), so that it cuts at the window's speed from its first
millimetre to its last (Section 3.3). The arm rests where free motion meets the leads, and where
the table turns.

Within a piece the joints follow a curve that is C2 and local: the quintic Hermite interpolant
through the waypoints ``q_i`` over their cumulative joint-space chord length ``s_i`` (rad; steps
``h_i = |q_{i+1} - q_i|``), with the three-point finite-difference velocity and acceleration at
each waypoint,

    m_i = (h_{i-1} d_i + h_i d_{i-1}) / (h_{i-1} + h_i),   a_i = 2 (d_i - d_{i-1}) / (h_{i-1} + h_i)

(``d_i = (q_{i+1} - q_i) / h_i``), and ``m = d``, ``a = 0`` at the piece's two ends. A piece of
two waypoints is the straight line between them; quadratics are reproduced. C2, so joint
accelerations are continuous (through the clay's entry and exit too) and toppra's gridpoint
constraints hold between gridpoints too; over the chord length, ``|dq/ds|`` stays near 1 however
unevenly the waypoints are spaced.

Why this curve: it is *local*. Every point of the interval ``[s_i, s_{i+1}]`` is a combination
of at most four waypoints, ``q(s_i + f h_i) = sum_k c_k q_{i-1+k}`` (:func:`stencils`), with
weights that depend on the steps ``h`` only, so the optimiser checks the motion the robot will
make between its points (tool samples at those configurations against the target), and retime
follows exactly that motion. A global spline (not-a-knot) depends on every waypoint of the
piece, so the optimiser could not see where it goes.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .trajectory import CUT, INTER


@dataclass(frozen=True)
class Piece:
    """Waypoints ``first..last`` (inclusive) of the trajectory, with one label."""

    first: int
    last: int
    segment: int
    cut_id: int
    patch_id: int
    tool_index: int

    @property
    def n_waypoints(self) -> int:
        return self.last - self.first + 1


def split_pieces(segment, cut_id, patch_id, tool_index, stops=None) -> list[Piece]:
    """Cut a labelled waypoint list into pieces that share their end waypoints.

    Parameters
    ----------
    segment, cut_id, patch_id, tool_index : (T,) int arrays
        Labels of the waypoints (segment kind 0 free / 1 inter / 2 cut).
    stops : optional (T,) bool
        Waypoints inside a run where the arm comes to rest as well (the trajectory's ``stop``:
        where the table turns between cuts); a piece ends there and the next starts there.

    Returns
    -------
    list of Piece
        Consecutive pieces; piece ``k`` ends on the waypoint where piece ``k+1`` starts, so
        together they cover waypoints ``0..T-1`` once. The waypoint interval between two runs
        belongs to the run of the lower segment kind (the motion from a cut's last point to the
        next free point is free motion, not cutting); ties go to the earlier run. A cut run and
        the inter runs right before and after it (same patch and tool) are one piece (labelled
        as the cut: ``segment`` CUT, the cut's ``cut_id``): its labels change inside it, and
        :func:`interval_labels` gives them per waypoint interval.
    """
    labels = np.stack([np.asarray(a, dtype=np.int64) for a in (segment, cut_id, patch_id, tool_index)], 1)
    T = labels.shape[0]
    if T == 0:
        return []
    change = np.flatnonzero(np.any(labels[1:] != labels[:-1], axis=1)) + 1
    starts = np.r_[0, change]
    ends = np.r_[change - 1, T - 1]
    # boundary waypoint between run r and r+1: b_r (interval to r+1) or a_{r+1} (interval to r)
    bounds = [0]
    for r in range(len(starts) - 1):
        to_next = labels[starts[r + 1], 0] < labels[starts[r], 0]
        bounds.append(int(ends[r]) if to_next else int(starts[r + 1]))
    bounds.append(T - 1)
    pieces = []
    for group in _lead_groups(labels[starts]):
        first, last = bounds[group[0]], bounds[group[-1] + 1]
        s, k, p, t = (int(x) for x in labels[starts[max(group, key=lambda g: labels[starts[g], 0])]])
        pieces.append(Piece(first, last, s, k, p, t))
    if stops is None:
        return pieces
    stops = np.flatnonzero(np.asarray(stops, bool))
    out = []
    for pc in pieces:
        cuts = stops[(stops > pc.first) & (stops < pc.last)]
        for a, b in zip(np.r_[pc.first, cuts], np.r_[cuts, pc.last]):
            out.append(Piece(int(a), int(b), pc.segment, pc.cut_id, pc.patch_id, pc.tool_index))
    return out


def _lead_groups(run_labels: np.ndarray) -> list[list[int]]:
    """The runs (labels (R, 4) of each: segment, cut, patch, tool) grouped into pieces: a cut run
    with the inter runs next to it (same patch and tool) is one group, every other run its own."""
    groups: list[list[int]] = []
    for r, (kind, _, patch, tool) in enumerate(run_labels):
        if groups:
            prev = run_labels[groups[-1][-1]]
            has_cut = any(run_labels[g, 0] == CUT for g in groups[-1])
            joins = {int(prev[0]), int(kind)} == {INTER, CUT} and prev[2] == patch and prev[3] == tool
            if joins and not (kind == CUT and has_cut):
                groups[-1].append(r)
                continue
        groups.append([r])
    return groups


def interval_labels(segment, cut_id, patch_id, tool_index, first: int, last: int) -> np.ndarray:
    """Labels of the waypoint intervals ``first..last`` (one piece): (last - first, 4) int64 rows
    (segment, cut, patch, tool), each the labels of the interval's end waypoint of the lower
    segment kind (of its start waypoint on a tie), as :func:`split_pieces` gives intervals
    between runs to the lower kind."""
    labels = np.stack([np.asarray(a, dtype=np.int64)[first: last + 1] for a in
                       (segment, cut_id, patch_id, tool_index)], 1)
    a, b = labels[:-1], labels[1:]
    return np.where((b[:, 0] < a[:, 0])[:, None], b, a)


#: Quintic Hermite basis on [0, 1] as polynomial coefficients (rows: the weights of
#: q_i, h m_i, h^2 a_i, h^2 a_{i+1}, h m_{i+1}, q_{i+1}; columns: t^0 .. t^5).
HERMITE5 = np.array([
    [1.0, 0.0, 0.0, -10.0, 15.0, -6.0],
    [0.0, 1.0, 0.0, -6.0, 8.0, -3.0],
    [0.0, 0.0, 0.5, -1.5, 1.5, -0.5],
    [0.0, 0.0, 0.0, 0.5, -1.0, 0.5],
    [0.0, 0.0, 0.0, -4.0, 7.0, -3.0],
    [0.0, 0.0, 0.0, 10.0, -15.0, 6.0],
])

#: Steps shorter than this (rad) are divided by it instead (a repeated waypoint).
MIN_STEP = 1e-12
#: Points per waypoint interval (ends included, evenly spread in chord length) at which a curve
#: is checked against the joint position limits: by retime, before it follows the curve, and by
#: optimise, whose points must give a curve that passes
LIMIT_CHECK_POINTS = 17


def chord_steps(q: np.ndarray) -> np.ndarray:
    """Joint-space steps h (n - 1,) between consecutive waypoints q (n, nq), rad."""
    return np.linalg.norm(np.diff(np.asarray(q, dtype=np.float64), axis=0), axis=1)


def _fd_weights(hl, hr):
    """Velocity and acceleration at a waypoint between steps hl, hr (M,) as weights (M, 3) on
    its neighbours (j-1, j, j+1): three-point finite differences, exact for quadratics."""
    il, ir = 1.0 / np.maximum(hl, MIN_STEP), 1.0 / np.maximum(hr, MIN_STEP)
    H = np.maximum(hl + hr, MIN_STEP)
    al = hl / H                                   # weight of the right difference
    m = np.stack([-(1 - al) * il, (1 - al) * il - al * ir, al * ir], axis=1)
    a = 2.0 / H[:, None] * np.stack([il, -(il + ir), ir], axis=1)
    return m, a


def _weights(T: np.ndarray, hl, hc, hr, at_first, at_last) -> np.ndarray:
    """Weights (M, P, 4) on waypoints (i-1 .. i+2) of the rows T (M, P, 6) of Hermite basis
    values (or of its polynomial coefficients) on intervals i of steps hc (M,), whose
    neighbouring steps are hl, hr (M,); ``at_first``/``at_last`` (M,) mark intervals that
    start/end a piece (one-sided velocity, zero acceleration there; hl/hr unused)."""
    M = len(hc)
    ic = 1.0 / np.maximum(hc, MIN_STEP)
    ma, aa = _fd_weights(hl, hc)
    mb, ab = _fd_weights(hc, hr)
    ma[at_first], aa[at_first] = np.stack([np.zeros(M), -ic, ic], 1)[at_first], 0.0
    mb[at_last], ab[at_last] = np.stack([-ic, ic, np.zeros(M)], 1)[at_last], 0.0
    h1, h2 = hc[:, None, None], (hc * hc)[:, None, None]
    W = np.zeros(T.shape[:2] + (4,))
    W[..., 1] += T[..., 0]
    W[..., 2] += T[..., 5]
    W[..., 0:3] += T[..., 1, None] * h1 * ma[:, None] + T[..., 2, None] * h2 * aa[:, None]   # m_i, a_i
    W[..., 1:4] += T[..., 4, None] * h1 * mb[:, None] + T[..., 3, None] * h2 * ab[:, None]   # m_i+1, a_i+1
    return W


def _interval_steps(h: np.ndarray, start: np.ndarray, first, last):
    """Steps (h_{i-1}, h_i, h_{i+1}) and end flags of the intervals ``start`` (M,) between the
    waypoints with steps h, each in a piece ``first..last`` (scalars or (M,))."""
    at_first, at_last = start == first, start + 1 == last
    hl = np.where(at_first, 0.0, h[np.maximum(start - 1, 0)])
    hr = np.where(at_last, 0.0, h[np.minimum(start + 1, len(h) - 1)])
    return hl, h[start], hr, at_first, at_last


def polynomial_coefficients(q: np.ndarray) -> np.ndarray:
    """The curve of one piece's waypoints q (n >= 2, nq, no repeats) as ``scipy.interpolate.PPoly``
    coefficients (6, n - 1, nq) over the breakpoints ``s = [0, cumsum(chord_steps(q))]``
    (highest power first)."""
    q = np.asarray(q, dtype=np.float64)
    n = len(q)
    h = chord_steps(q)
    local = np.arange(n - 1)
    B = np.broadcast_to(HERMITE5.T, (n - 1, 6, 6))                 # (interval, power, basis)
    W = _weights(B, *_interval_steps(h, local, 0, n - 1))          # (interval, power, stencil)
    idx = np.clip(local[:, None] + np.arange(-1, 3), 0, n - 1)
    c = np.einsum("ips,isj->pij", W, q[idx])                       # powers of t = (s - s_i) / h_i
    c /= np.maximum(h, MIN_STEP)[None, :, None] ** np.arange(6)[:, None, None]
    return c[::-1]


def stencils(q: np.ndarray, first: int, last: int, fractions, derivatives: bool = False):
    """The curve's points inside every interval of the piece ``first..last`` as waypoint stencils.

    Parameters
    ----------
    q : (T, nq) the trajectory's waypoints (their steps give the weights)
    first, last : the piece's end waypoints (last > first)
    fractions : (F,) positions inside each interval, 0 < f < 1, as fractions of its chord length
    derivatives : also return the weights' derivatives with respect to the three steps

    Returns :func:`interval_stencils` of every interval of the piece at every fraction
    (M = intervals x F rows, interval by interval).
    """
    f = np.asarray(fractions, dtype=np.float64)
    n = last - first
    start = np.repeat(np.arange(first, last), len(f))
    return interval_stencils(q, start, np.full(len(start), first), np.full(len(start), last), np.tile(f, n),
                             derivatives)


def interval_stencils(q: np.ndarray, start, first, last, fractions, derivatives: bool = False):
    """Points on the curve inside given intervals, of any pieces, as waypoint stencils.

    Parameters
    ----------
    q : (T, nq) the trajectory's waypoints (their steps give the weights)
    start : (M,) int, the interval ``[start, start + 1]`` of each point
    first, last : (M,) int, the end waypoints of its piece (first <= start < last)
    fractions : (M,) its position inside the interval, 0 < f < 1, as a fraction of the chord length
    derivatives : also return the weights' derivatives with respect to the three steps

    Returns
    -------
    start : (M,) int, as given
    idx : (M, 4) int, the waypoints of its stencil (clipped at the piece's ends: repeats allowed)
    coef : (M, 4) float, ``q(s_start + f h_start) = sum_k coef[:, k] q[idx[:, k]]`` (rows sum to 1)
    dcoef : (M, 4, 3), with ``derivatives``: d coef / d (h_{i-1}, h_i, h_{i+1}), the steps
        between stencil points (0, 1), (1, 2), (2, 3) (zero for a step outside the piece)
    """
    start = np.asarray(start, dtype=np.int64)
    first, last = np.asarray(first, dtype=np.int64), np.asarray(last, dtype=np.int64)
    f = np.asarray(fractions, dtype=np.float64)
    steps = _interval_steps(chord_steps(q), start, first, last)
    at_first, at_last = steps[3], steps[4]
    Hv = (np.vander(f, 6, increasing=True) @ HERMITE5.T)[:, None, :]     # (M, 1, 6)
    coef = _weights(Hv, *steps)[:, 0]
    idx = np.clip(start[:, None] + np.arange(-1, 3), first[:, None], last[:, None])
    if not derivatives:
        return start, idx, coef
    # central differences in each step: the weights are smooth rational functions of them
    dcoef = np.zeros(coef.shape + (3,))
    for j in range(3):
        eps = 1e-6 * np.maximum(steps[j], MIN_STEP)
        hi, lo = list(steps), list(steps)
        hi[j], lo[j] = steps[j] + eps, steps[j] - eps
        dcoef[..., j] = (_weights(Hv, *hi)[:, 0] - _weights(Hv, *lo)[:, 0]) / (2 * eps[:, None])
    dcoef[at_first, :, 0] = 0.0
    dcoef[at_last, :, 2] = 0.0
    return start, idx, coef, dcoef
