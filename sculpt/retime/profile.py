"""toppra's time-optimal profile of one piece: ``sd(s)`` under joint speed, joint acceleration
and tool speed bounds (:mod:`sculpt.retime.constraints`: on cut intervals the cut-speed window,
its lower bound too), on explicit gridpoints, rest to rest.

Where no timing within the joint limits keeps the tool at the window's lower bound
(toppra finds the bounded problem infeasible), the piece is timed under the upper
bounds alone. That profile is the largest feasible one at every gridpoint (TOPPRA's
greedy forward pass takes the top of the reachable and controllable set at every
stage, and every feasible profile lies in those sets), so it is the best timing of
the piece, and its gridpoints below the window are exactly those where the lower
bound cannot hold: they are kept (``PieceTiming.relaxed``) and reported with the
joint limit that binds there (:func:`sculpt.retime.checks.window_relaxations`).

toppra's discretisation has a constant path acceleration ``u_i`` on each grid
interval, so ``sd^2`` is linear in ``s`` there; :meth:`PieceTiming.sample` evaluates the profile
exactly on the geometric path (never through a re-fitted spline in time).

TOPPRA's two passes are run here (:func:`toppra_profile`, on toppra's own LP solver, the same
profile bit for bit, in a third of the time).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from toppra.algorithm.algorithm import ParameterizationReturnCode
from toppra.constants import MAX_TRIES, SMALL, TINY
from toppra.solverwrapper import seidelWrapper

from ..core.errors import InfeasibleError
from .constraints import Limits, SpeedBounds, ToolJacobians, piece_constraints, tool_speed_gain
from .path import KIND_NAMES, JointPath, Piece

#: toppra's retry grid, where its forward pass fails numerically on the first: this many times finer
RETRY_GRID_FACTOR = 4
#: Relative slack of comparing a gridpoint's tool speed with the window's lower bound (floating point)
LOWER_BOUND_RTOL = 1e-9


@dataclass
class PieceTiming:
    """toppra's profile of one piece and its sampling.

    Attributes
    ----------
    piece : Piece
    path : JointPath
    s, sd : (N+1,) gridpoints (rad of joint-space chord length) and path speed (1/s) at them
    u : (N,) path acceleration on each grid interval (1/s^2)
    t : (N+1,) time at each gridpoint of toppra's profile (s, before scaling)
    duration_toppra : float, s (toppra's optimum)
    scale : float >= 1, time scaling applied (rounding to the period and limit fixes)
    n_periods : int, duration = n_periods * control period
    fix_scalings : int, how many times samples broke a limit and the piece was slowed
    refinements : int, how many times gridpoints were added where samples broke a limit
    bounds : SpeedBounds, the piece's tool speed bounds
    labels : (n, 4) int64, labels (segment, cut, patch, tool) of the path's waypoint intervals
    relaxed : (R,) int64, gridpoints where no timing within the joint limits meets the window's
        lower bound (indices into ``s``); the profile there is the fastest the limits allow
    relaxed_speed : (R,) m/s, the tool speed of toppra's profile there (before scaling)
    """

    piece: Piece
    path: JointPath
    s: np.ndarray
    sd: np.ndarray
    u: np.ndarray
    t: np.ndarray
    duration_toppra: float
    scale: float = 1.0
    n_periods: int = 0
    fix_scalings: int = 0
    refinements: int = 0
    bounds: SpeedBounds | None = None
    labels: np.ndarray | None = None
    relaxed: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    relaxed_speed: np.ndarray = field(default_factory=lambda: np.zeros(0))

    def sample(self, local_t: np.ndarray):
        """Path position, speed, acceleration at times ``local_t`` (s, scaled) -> 3 x (M,)."""
        f = self.scale
        tau_all = np.asarray(local_t, dtype=np.float64) / f
        i = np.clip(np.searchsorted(self.t, tau_all, side="right") - 1, 0, len(self.u) - 1)
        tau = tau_all - self.t[i]
        s = self.s[i] + self.sd[i] * tau + 0.5 * self.u[i] * tau ** 2
        s = np.clip(s, 0.0, self.path.length)
        sd = np.maximum(self.sd[i] + self.u[i] * tau, 0.0) / f
        return s, sd, self.u[i] / f ** 2


def time_piece(piece: Piece, path: JointPath, limits: Limits, kinematics: ToolJacobians,
               joint: list | None = None, grid: np.ndarray | None = None,
               gain_values: np.ndarray | None = None, bounds: SpeedBounds | None = None) -> PieceTiming:
    """toppra's time-optimal rest-to-rest profile of one piece.

    ``joint``: prebuilt joint constraints; ``grid``: gridpoints (default: the
    path's waypoints, subdivided as ``limits.grid_subdivisions`` says);
    ``gain_values``: the tool-speed gain (:func:`.constraints.tool_speed_gain`) at
    those gridpoints when already known (:func:`retime` computes them for many pieces
    in one kinematics call); ``bounds``: the tool speed bounds along the path (default:
    the piece's kind's all along). Where the window's lower bound cannot be met, the
    profile under the upper bounds alone (the module docstring says why that is the best).
    """
    bounds = SpeedBounds.uniform(piece.segment, path.length, limits) if bounds is None else bounds
    if path.length == 0.0:
        z = np.zeros(2)
        return PieceTiming(piece, path, np.zeros(2), z, np.zeros(1), z.copy(), 0.0, bounds=bounds)
    first = path.gridpoints(limits.grid_subdivisions) if grid is None else grid
    gain = tool_speed_gain(path, kinematics, piece.tool_index)
    if gain_values is not None:
        gain = _known_gain(gain, first, gain_values)
    # with the window's lower bound on the first grid only: where it fails, it is infeasible, not
    # numerically stuck (the upper bounds alone have a timing from rest on any grid)
    tries = [(None, False), (_no_lower, True)] if bounds.has_lower else [(None, True)]
    for relaxed, retry in tries:
        constraints = piece_constraints(bounds, limits, gain, joint, relaxed)
        grid, sd, code = _profile(constraints, path, first, limits, retry)
        if sd is not None:
            break
    else:
        raise InfeasibleError(
            f"toppra found no timing for waypoints {piece.first}..{piece.last} "
            f"({KIND_NAMES[piece.segment]}, cut {piece.cut_id}): {code}",
            field="q")
    sd = np.maximum(np.asarray(sd, dtype=np.float64), 0.0)
    below, speed = np.zeros(0, np.int64), np.zeros(0)
    if relaxed is not None:
        v_min = constraints[-1].bounds(grid)[0]
        speed = sd * gain(grid)
        below = np.flatnonzero((v_min > 0.0) & (speed < v_min * (1.0 - LOWER_BOUND_RTOL)))
        speed = speed[below]
    ds = np.diff(grid)
    dt = 2.0 * ds / np.maximum(sd[:-1] + sd[1:], 1e-300)
    t = np.r_[0.0, np.cumsum(dt)]
    # u consistent with the stored x = sd^2 (toppra nudges x after each step)
    u = (sd[1:] ** 2 - sd[:-1] ** 2) / (2.0 * ds)
    return PieceTiming(piece, path, grid, sd, u, t, float(t[-1]), bounds=bounds, relaxed=below,
                       relaxed_speed=speed)


def _no_lower(s):
    """Every gridpoint relaxed: the lower bound dropped along the whole piece."""
    return np.ones(len(s), bool)


def _profile(constraints: list, path: JointPath, grid: np.ndarray, limits: Limits, retry: bool = True):
    """:func:`toppra_profile` on ``grid``, and (``retry``) once more on a finer grid where it fails
    (toppra's forward pass can fail numerically): ``(grid, sd, None)`` or ``(grid, None, return code)``."""
    for g in (grid, None) if retry else (grid,):
        if g is None:
            g = path.gridpoints(RETRY_GRID_FACTOR * limits.grid_subdivisions)
        sd, code = toppra_profile(constraints, path, g)
        if sd is not None:
            return g, sd, None
    return g, None, code


def _known_gain(gain, s_known: np.ndarray, values: np.ndarray):
    """``gain``, answered from ``values`` when asked at exactly the path positions ``s_known``."""
    def known(s):
        s = np.asarray(s)
        return values if s.shape == s_known.shape and np.array_equal(s, s_known) else gain(s)
    return known


def toppra_profile(constraints: list, path, grid: np.ndarray):
    """toppra's TOPPRA, rest to rest, on ``grid``: ``(sd (N+1,), None)``, or ``(None, return code)``.

    The two passes of ``toppra.algorithm.TOPPRA(constraints, path, gridpoints=grid,
    solver_wrapper="seidel").compute_parameterization(0, 0)``, driven here on the same LP
    solver (``toppra.solverwrapper.seidelWrapper``, built as TOPPRA builds it) with the same
    calls in the same order (the solver warm-starts from its previous call) and toppra's own
    safeguards (its constants): the controllable sets backwards, x = 0 at the start, then the
    greedy forward pass, which nudges x down by ``TINY`` (at most ``MAX_TRIES`` times) where a
    stage's LP fails and keeps each next x just inside the controllable set. The profile is
    TOPPRA's, bit for bit (tests/test_retime.py compares them), in a third of the time: TOPPRA's
    own loops around the compiled solver spend most of theirs in per-stage Python (temporary
    arrays, NaN checks, logging guards; and a solver look-up on the import path per instance).
    """
    grid = np.asarray(grid, dtype=np.float64)
    if grid[0] != path.path_interval[0] or grid[-1] != path.path_interval[1] or np.any(np.diff(grid) <= 0):
        raise ValueError("bad gridpoints: not increasing from the path's start to its end")
    solver = seidelWrapper(constraints, path, grid, solve_lp1d=True)
    solve = solver.solve_stagewise_optim
    N = solver.get_no_stages()
    deltas = solver.get_deltas()
    nan = float("nan")
    # controllable sets K[i] = [x_lo, x_hi], from rest at the end
    K = np.zeros((N + 1, 2))
    g_max, g_min = np.array([1e-9, -1.0]), np.array([-1e-9, 1.0])
    lo = hi = 0.0
    for i in range(N - 1, -1, -1):
        x_hi = solve(i, None, g_max, nan, nan, lo, hi)[1]
        x_lo = solve(i, None, g_min, nan, nan, lo, hi)[1]
        if x_lo < 0:
            x_lo = 0.0
        if x_lo != x_lo or x_hi != x_hi:
            return None, ParameterizationReturnCode.FailUncontrollable
        K[i, 0], K[i, 1] = lo, hi = x_lo, x_hi
    if SMALL < K[0, 0] or K[0, 1] + SMALL < 0.0:   # rest at the start is not controllable
        return None, ParameterizationReturnCode.FailUncontrollable
    # forward: the largest path acceleration that stays controllable
    xs = np.zeros(N + 1)
    g = np.array([0.0, -1.0])
    x, tries, i = 0.0, 0, 0
    while i < N:
        g[0] = -2 * deltas[i]
        k_lo, k_hi = K[i + 1, 0], K[i + 1, 1]
        u = solve(i, None, g, x, x, k_lo, k_hi)[0]
        if u != u:
            if tries >= MAX_TRIES:
                return None, ParameterizationReturnCode.ErrUnknown
            x = max(x - TINY, 0.999 * x)
            xs[i] = x
            tries += 1
            continue
        tries = 0
        x_next = x + 2 * deltas[i] * u
        x_next = max(x_next - TINY, 0.9999 * x_next)
        x = min(k_hi, max(k_lo, x_next))
        xs[i + 1] = x
        i += 1
    return np.sqrt(xs), None
