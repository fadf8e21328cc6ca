"""Damped Newton's method on banded systems (Section 5, "Optimization Problem").

Each iteration solves (H + mu I) dx = -g with H the Gauss-Newton Hessian of
:mod:`.residuals` in LAPACK banded storage (O(T) Cholesky,
:func:`scipy.linalg.solveh_banded`), within a trust radius on the joints (:func:`_trust_step`),
then backtracks along dx (quadratic interpolation, safeguarded) until the Armijo condition
holds. mu (Levenberg-Marquardt) shrinks after full steps and grows after short or failed ones.
The trust radius follows the steps taken (:func:`next_radius`): a step the line search had to
shorten sets it to the length accepted, a full step lets it double, up to ``max_step_rad``.
Stops as

- ``converged``: the relative energy decrease of two accepted steps in a row is below
  ``rel_tol`` (where the caller's ``settled`` holds), or the largest gradient entry is below
  ``grad_tol``;
- ``stalled``: no step decreases the energy even with the largest damping;
- ``capped``: the iteration cap is reached first.

Fixed variables (the rest poses, a quantised turntable) are kept by zeroing
their rows and columns and putting 1 on the diagonal.

Box bounds (the joint limits) are kept by projection (:func:`active_bounds`): a variable on
its bound whose gradient pushes it out is held for the step, and every trial point is clipped
into the box, so a limit holds whatever the weights of the penalties it competes with.
"""

from __future__ import annotations

import ctypes
import time
from contextlib import contextmanager
from dataclasses import dataclass, field

import numpy as np
from scipy.linalg import LinAlgError, solveh_banded

from ..core import log
from .residuals import lower_banded


def _openblas_threads():
    """(get, set) of the loaded OpenBLAS's thread count, or None (no threadpoolctl needed)."""
    try:
        with open("/proc/self/maps") as f:
            libs = sorted({line.split()[-1] for line in f if "openblas" in line.lower() and ".so" in line})
    except OSError:
        return None
    for path in libs:
        try:
            lib = ctypes.CDLL(path)
        except OSError:
            continue
        for get, set_ in (("scipy_openblas_get_num_threads64_", "scipy_openblas_set_num_threads64_"),
                          ("openblas_get_num_threads64_", "openblas_set_num_threads64_"),
                          ("openblas_get_num_threads", "openblas_set_num_threads")):
            if hasattr(lib, get) and hasattr(lib, set_):
                g, s = getattr(lib, get), getattr(lib, set_)
                g.restype = ctypes.c_int
                s.argtypes = [ctypes.c_int]
                return g, s
    return None


_BLAS = None


@contextmanager
def single_blas_thread():
    """Run the block with OpenBLAS limited to one thread (small banded solves get slower with more)."""
    global _BLAS
    if _BLAS is None:
        _BLAS = _openblas_threads() or False
    if not _BLAS:
        yield
        return
    get, set_ = _BLAS
    n = get()
    set_(1)
    try:
        yield
    finally:
        set_(n)


@dataclass
class SolveResult:
    q: np.ndarray
    status: str
    iterations: int
    seconds: float
    energy: dict
    history: list = field(default_factory=list)
    evaluations: int = 0          #: energy evaluations (with and without derivatives)

    @property
    def total(self) -> float:
        return float(sum(self.energy.values()))


def _fmt(energy: dict) -> str:
    return " ".join(f"{k}={v:.3g}" for k, v in energy.items() if v != 0.0)


#: banded solves the trust-region search may spend on one step
TRUST_SOLVES = 6


def _trust_step(A: np.ndarray, g: np.ndarray, free: np.ndarray, max_step: float) -> np.ndarray:
    """The damped Newton step (A + lam I) dx = -g (A lower banded) whose largest joint change is
    at most ``max_step`` (rad), lam >= 0 as small as a few solves find.

    A trust region on the joints (no joint jumps a turn). Scaling the whole step down to it
    would let one badly conditioned variable throttle all the others: on the head's right
    cheek the Newton step asked 40-120 rad of the last wrist joint and the table at a few
    free points, where the energy is nearly flat in them, and every other point then moved by
    a hundredth of its own step. An additive (Levenberg) term lam shortens the steps of the
    variables whose curvature is small against lam and leaves the well-conditioned ones nearly
    at their Newton step. lam starts at |g|_max / max_step (grown tenfold until the step is
    bounded), then is bisected in log scale towards the least that bounds it; a step still too
    long after TRUST_SOLVES solves is scaled down to the bound."""
    def solve(lam):
        B = A.copy()
        B[0, free] += lam
        with single_blas_thread():
            dx = solveh_banded(B, -g, lower=True, check_finite=False)
        return dx * free

    dx = solve(0.0)
    big = float(np.abs(dx).max()) if dx.size else 0.0
    if big <= max_step:
        return dx
    gmax = float(np.abs(g).max())
    lo, hi = 0.0, max(gmax / max_step, 1e-12)
    best = None
    for _ in range(TRUST_SOLVES):
        lam = hi if best is None else (np.sqrt(lo * hi) if lo > 0 else 0.01 * hi)
        d = solve(lam)
        if float(np.abs(d).max()) <= max_step:
            hi, best = lam, d
        elif best is None:                  # not yet bounded: ten times more
            lo, hi = lam, 10.0 * lam
        else:
            lo = lam
    if best is None:
        best = d
    big = float(np.abs(best).max())
    return best * (max_step / big) if big > max_step else best


#: the trust radius never shrinks below this fraction of ``max_step_rad``
MIN_RADIUS_FRACTION = 1e-3


def next_radius(radius: float, taken: float, full: bool, max_step: float) -> float:
    """The trust radius (rad) of the next step after one of largest joint change ``taken`` (rad):
    that length where the line search shortened the step (``full`` False), else up to twice it.

    A penalty a step runs into (a tool sample entering the clay, active only once it is in)
    is outside the Gauss-Newton model: the step it stops is shortened by the line search, and
    with a fixed radius the next one asks as much again and is shortened again. Measured on
    the head's forehead, keeping the radius at the accepted length cut the evaluations of a
    patch from 246 to 175 and its final energy from 323 to 9."""
    if full:
        return min(max_step, max(radius, 2.0 * taken))
    return max(taken, MIN_RADIUS_FRACTION * max_step)


#: a variable this close to its bound (in its own unit) counts as on it
BOUND_TOL = 1e-10


def active_bounds(x: np.ndarray, g: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> np.ndarray:
    """(n,) bool: the variables x (n,) on a bound of [lower, upper] that the descent direction
    -g would push out of the box (projected Newton: they are held for the step)."""
    return ((x <= lower + BOUND_TOL) & (g > 0.0)) | ((x >= upper - BOUND_TOL) & (g < 0.0))


def newton(evaluate, q0: np.ndarray, fixed: np.ndarray, params: dict, label: str = "",
           max_iterations: int | None = None, settled=None, bounds=None) -> SolveResult:
    """Minimise the energy from q0 (T, nq).

    evaluate(q, derivatives) -> Assembly; ``fixed`` (T, nq) bool mask of variables held.
    ``settled(asm) -> bool``: a small relative decrease counts towards convergence only where it
    holds (e.g. the penalties are all but zero: a run that slows down while a constraint is still
    violated goes on to its cap, where the caller's repair can take over).
    params: the optimise section (``rel_tol``, ``grad_tol``, ``lm_damping_initial``,
    ``lm_damping_max``, ``line_search_steps``, ``max_iterations``).
    ``bounds``: (lower, upper), each broadcastable to (T, nq), kept by projection; the free
    variables of q0 outside them start clipped into them (the joint limits: a penalty on them
    competes with the others, and the repair's raised weights once traded a joint 0.7 rad
    past its limit against a self-contact).
    """
    t0 = time.perf_counter()
    calls = [0]
    inner = evaluate

    def evaluate(x, derivatives):  # noqa: F811 - the caller's function, counted
        calls[0] += 1
        return inner(x, derivatives)

    q = np.array(q0, dtype=float)
    T, nq = q.shape
    free = ~fixed.reshape(-1)
    if bounds is not None:
        lower = np.broadcast_to(np.asarray(bounds[0], float), q.shape).reshape(-1)
        upper = np.broadcast_to(np.asarray(bounds[1], float), q.shape).reshape(-1)
        x = q.reshape(-1)
        x[free] = np.clip(x[free], lower[free], upper[free])

    def project(x):
        return x if bounds is None else np.clip(x, lower, upper)
    mu = float(params["lm_damping_initial"])
    mu_max = float(params["lm_damping_max"])
    cap = int(max_iterations if max_iterations is not None else params["max_iterations"])
    rel_tol, grad_tol = float(params["rel_tol"]), float(params["grad_tol"])
    asm = evaluate(q, True)
    E = asm.total
    history = []
    status = "capped"
    it = 0
    small = 0
    max_step = float(params["max_step_rad"])
    radius = max_step
    while it < cap:
        x = q.reshape(-1)
        g = asm.grad.reshape(-1) * free
        moving = free if bounds is None else free & ~active_bounds(x, g, lower, upper)
        g = g * moving
        gmax = float(np.abs(g).max()) if g.size else 0.0
        if gmax < grad_tol:
            status = "converged"
            break
        ab = lower_banded(asm.HB)
        ab[:, ~moving] = 0.0
        # zero the held rows too: entry ab[d, j] is H[j + d, j]
        for d in range(1, ab.shape[0]):
            rows = np.arange(ab.shape[1] - d) + d
            ab[d, :ab.shape[1] - d] *= moving[rows]
        ab[0, ~moving] = 1.0
        accepted = False
        while not accepted:
            A = ab.copy()
            A[0, moving] += mu * (1.0 + A[0, moving])
            try:
                dx = _trust_step(A, g, moving, radius)
            except (LinAlgError, ValueError):
                mu *= 10.0
                if mu > mu_max:
                    break
                continue
            slope = float(g @ dx)
            alpha, E_new = 1.0, np.inf
            alpha0 = alpha
            for _ in range(int(params["line_search_steps"])):
                trial = project(x + alpha * dx)
                E_new = evaluate(trial.reshape(T, nq), False).total
                # Armijo along the projected step: its first-order decrease g . (trial - x). A step
                # that changes nothing passes it when its predicted decrease is below the energy's
                # round-off: taken whole, the point is a minimum to round-off; shortened, the line
                # search ran into round-off on a direction that does not descend (it passed, and two
                # such steps counted as converged, on an uphill direction)
                if np.isfinite(E_new) and E_new <= E + 1e-4 * float(g @ (trial - x)) and \
                        (E_new < E or alpha >= alpha0):
                    accepted = True
                    break
                # backtrack to the minimiser of the quadratic through E, the slope and E(alpha),
                # kept within [alpha / 4, alpha / 2] (a big overshoot shrinks the step at once)
                if np.isfinite(E_new):
                    curv = E_new - E - slope * alpha
                    a_q = -slope * alpha * alpha / (2.0 * curv) if curv > 0 else 0.5 * alpha
                    alpha = float(np.clip(a_q, 0.25 * alpha, 0.5 * alpha))
                else:
                    alpha *= 0.1
            if accepted:
                mu = max(mu / 3.0, 1e-9) if alpha >= alpha0 else min(mu * 2.0, mu_max)
            else:
                mu *= 10.0
                if mu > mu_max:
                    break
        it += 1
        if not accepted:
            status = "stalled"
            history.append({"iteration": it, "energy": E, "step": 0.0, "damping": mu})
            log.progress(f"{label} it {it:3d} stalled: no decrease (damping {mu:.2g})")
            break
        step_x = project(x + alpha * dx) - x
        q = (x + step_x).reshape(T, nq)
        asm = evaluate(q, True)
        E_old, E = E, asm.total
        step = float(np.abs(step_x).max())
        history.append({"iteration": it, "energy": E, "step": step, "damping": mu, "alpha": alpha,
                        "radius": radius})
        log.progress(f"{label} it {it:3d} E={E:.6g} [{_fmt(asm.energy)}] step={step:.3g} rad alpha={alpha:.3g} "
                     f"radius={radius:.3g} damping={mu:.2g} {time.perf_counter() - t0:.2f}s")
        radius = next_radius(radius, step, alpha >= 1.0, max_step)
        rel = (E_old - E) / max(abs(E_old), 1e-30)
        small = small + 1 if rel < rel_tol and (settled is None or settled(asm)) else 0
        if small >= 2:
            status = "converged"
            break
    return SolveResult(q, status, it, time.perf_counter() - t0, dict(asm.energy), history, calls[0])
