"""Damped Newton's method on banded systems (Section 5, "Optimization Problem").

Each iteration solves (H + mu I) dx = -g with H the Gauss-Newton Hessian of
:mod:`.residuals` in LAPACK banded storage (O(T) Cholesky,
:func:`scipy.linalg.solveh_banded`), within a trust radius on the joints (:func:`_trust_step`),
then backtracks along dx (quadratic interpolation, safeguarded) until the Armijo condition
holds. mu (Levenberg-Marquardt) shrinks after full steps and grows after short or failed ones.
The trust radius follows the steps taken (:func:`next_radius`): a step the line search had to
shorten sets it to the length accepted, a full step lets it double, up to ``max_step_rad``.
Stops by the first of these tests (the reason goes to :attr:`SolveResult.reason`):

- ``converged``, reason ``gradient``: before a step, the largest entry of the projected gradient
  (the free variables not held on a bound) is below ``grad_tol``: a stationary point;
- ``converged``, reason ``decrease``: the energy's relative decrease (E_old - E) / E of each of
  the last ``SMALL_STEPS_TO_CONVERGE`` accepted steps is below ``rel_tol``;
- ``converged``, reason ``step``: each of the last ``SMALL_STEPS_TO_CONVERGE`` accepted steps was
  taken whole (the line search did not shorten it, so it is the damped Newton step, the model's
  own estimate of the way to its minimum) and changed no joint by more than ``step_tol_rad``;
- ``stalled``, reason ``no decrease``: no step decreases the energy even with the largest damping;
- ``capped``, reason ``cap``: the iteration cap is reached first.

The decrease and step tests count a step only where the caller's ``settled`` holds (the hard
constraints' penalties all but zero): a run that slows down while a constraint is still violated
is not converged, it goes on to its cap, where the caller's repair can take over. The gradient
test needs no such guard: a stationary point stays one, whatever the penalties cost there.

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
    reason: str = "cap"           #: the stopping test that ended the run (see the module docstring)

    @property
    def total(self) -> float:
        return float(sum(self.energy.values()))


def _fmt(energy: dict) -> str:
    return " ".join(f"{k}={v:.3g}" for k, v in energy.items() if v != 0.0)


#: banded solves the trust-region search may spend on one step
TRUST_SOLVES = 6
#: the trust search's damping grows by this factor until the step is bounded
TRUST_GROWTH = 10.0
#: with no unbounded damping known yet, the search tries this fraction of the least bounding one
TRUST_FIRST_BELOW = 0.01
#: the least damping the trust search starts from (a zero gradient has no scale)
TRUST_MIN_DAMPING = 1e-12
#: the relative decrease divides by at least this energy (an energy of zero)
TINY_ENERGY = 1e-30


def _trust_step(A: np.ndarray, g: np.ndarray, free: np.ndarray, max_step: float) -> np.ndarray:
    """The damped Newton step (A + lam I) dx = -g (A lower banded) whose largest joint change is
    at most ``max_step`` (rad), lam >= 0 as small as a few solves find.

    A trust region on the joints (no joint jumps a turn). Scaling the whole step down to it
    would let one badly conditioned variable throttle all the others: where the energy is
    nearly flat in a joint (the last wrist joint, the table, at a few free points) the Newton
    step asks tens of radians of it, and every other point would move by a hundredth of its
    own step. An additive (Levenberg) term lam shortens the steps of the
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
    lo, hi = 0.0, max(gmax / max_step, TRUST_MIN_DAMPING)
    best = None
    for _ in range(TRUST_SOLVES):
        lam = hi if best is None else (np.sqrt(lo * hi) if lo > 0 else TRUST_FIRST_BELOW * hi)
        d = solve(lam)
        if float(np.abs(d).max()) <= max_step:
            hi, best = lam, d
        elif best is None:                  # not yet bounded: more
            lo, hi = lam, TRUST_GROWTH * lam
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
    with a fixed radius the next one asks as much again and is shortened again: keeping the
    radius at the accepted length saves those evaluations and lets the run go further."""
    if full:
        return min(max_step, max(radius, 2.0 * taken))
    return max(taken, MIN_RADIUS_FRACTION * max_step)


#: a variable this close to its bound (in its own unit) counts as on it
BOUND_TOL = 1e-10


def active_bounds(x: np.ndarray, g: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> np.ndarray:
    """(n,) bool: the variables x (n,) on a bound of [lower, upper] that the descent direction
    -g would push out of the box (projected Newton: they are held for the step)."""
    return ((x <= lower + BOUND_TOL) & (g > 0.0)) | ((x >= upper - BOUND_TOL) & (g < 0.0))


#: the Armijo condition's fraction of the first-order decrease a step must achieve
ARMIJO = 1e-4
#: the damping never shrinks below this
MIN_DAMPING = 1e-9
#: the damping grows by DAMPING_UP after a failed solve or line search and by DAMPING_SHORT after a
#: shortened step, and shrinks by DAMPING_DOWN (a divisor) after a full one
DAMPING_UP, DAMPING_SHORT, DAMPING_DOWN = 10.0, 2.0, 3.0
#: a line search's next step lies within these fractions of the last (a big overshoot shrinks at once);
#: a trial with a non-finite energy is cut by NONFINITE_CUT
BACKTRACK_LOW, BACKTRACK_HIGH, NONFINITE_CUT = 0.25, 0.5, 0.1
#: accepted steps in a row that the decrease or the step test must pass to converge
SMALL_STEPS_TO_CONVERGE = 2


def _held_system(HB: np.ndarray, moving: np.ndarray) -> np.ndarray:
    """The Hessian's lower banded storage with the rows and columns of the held variables zeroed
    and 1 on their diagonal (entry ab[d, j] is H[j + d, j])."""
    ab = lower_banded(HB)
    ab[:, ~moving] = 0.0
    for d in range(1, ab.shape[0]):
        rows = np.arange(ab.shape[1] - d) + d
        ab[d, :ab.shape[1] - d] *= moving[rows]
    ab[0, ~moving] = 1.0
    return ab


def model_decrease(ab: np.ndarray, g: np.ndarray, s: np.ndarray) -> float:
    """The decrease -(g . s + s . A s / 2) the quadratic model of the energy (its Hessian A in lower
    banded storage ab, gradient g) predicts for the step s."""
    quad = float(ab[0] @ (s * s))
    for d in range(1, ab.shape[0]):
        quad += 2.0 * float(ab[d, :len(s) - d] @ (s[:len(s) - d] * s[d:]))
    return -(float(g @ s) + 0.5 * quad)


def _line_search(evaluate, x, dx, g, E, project, shape, steps: int):
    """Backtrack along dx from x (energy E, gradient g) until the Armijo condition holds:
    (accepted, alpha, trial point, its evaluation with derivatives or None).

    The whole step is evaluated with derivatives: most steps are taken whole, and the next
    iteration then starts from that evaluation instead of computing the point again."""
    slope = float(g @ dx)
    alpha = 1.0
    for _ in range(steps):
        trial = project(x + alpha * dx)
        asm = evaluate(trial.reshape(shape), alpha >= 1.0)
        E_new = asm.total
        # Armijo along the projected step: its first-order decrease g . (trial - x). A step
        # that changes nothing passes it when its predicted decrease is below the energy's
        # round-off: taken whole, the point is a minimum to round-off; shortened, the line
        # search would run into round-off on a direction that does not descend
        if np.isfinite(E_new) and E_new <= E + ARMIJO * float(g @ (trial - x)) and (E_new < E or alpha >= 1.0):
            return True, alpha, trial, asm if alpha >= 1.0 else None
        # backtrack to the minimiser of the quadratic through E, the slope and E(alpha)
        if np.isfinite(E_new):
            curv = E_new - E - slope * alpha
            a_q = -slope * alpha * alpha / (2.0 * curv) if curv > 0 else 0.5 * alpha
            alpha = float(np.clip(a_q, BACKTRACK_LOW * alpha, BACKTRACK_HIGH * alpha))
        else:
            alpha *= NONFINITE_CUT
    return False, alpha, None, None


def _damped_step(ab, g, moving, mu: float, mu_max: float, radius: float, search):
    """A step the line search ``search(dx) -> (accepted, alpha, trial, evaluation)`` accepts, the
    damping mu raised until one is found (or past mu_max): (accepted, alpha, dx, mu after it,
    the accepted point, its evaluation with derivatives or None)."""
    while True:
        A = ab.copy()
        A[0, moving] += mu * (1.0 + A[0, moving])
        try:
            dx = _trust_step(A, g, moving, radius)
        except (LinAlgError, ValueError):
            mu *= DAMPING_UP
            if mu > mu_max:
                return False, 0.0, None, mu, None, None
            continue
        accepted, alpha, trial, asm = search(dx)
        if accepted:
            mu = max(mu / DAMPING_DOWN, MIN_DAMPING) if alpha >= 1.0 else min(mu * DAMPING_SHORT, mu_max)
            return True, alpha, dx, mu, trial, asm
        mu *= DAMPING_UP
        if mu > mu_max:
            return False, alpha, dx, mu, None, None


class _Counted:
    """The caller's energy function, its calls counted."""

    def __init__(self, evaluate):
        self.inner, self.calls = evaluate, 0

    def __call__(self, x, derivatives):
        self.calls += 1
        return self.inner(x, derivatives)


def _box(q: np.ndarray, free: np.ndarray, bounds):
    """(lower, upper) (T nq,) of ``bounds`` broadcast to q, or None; the free entries of q clipped
    into them in place."""
    if bounds is None:
        return None
    lower = np.broadcast_to(np.asarray(bounds[0], float), q.shape).reshape(-1)
    upper = np.broadcast_to(np.asarray(bounds[1], float), q.shape).reshape(-1)
    x = q.reshape(-1)
    x[free] = np.clip(x[free], lower[free], upper[free])
    return lower, upper


def newton(evaluate, q0: np.ndarray, fixed: np.ndarray, params: dict, label: str = "",
           max_iterations: int | None = None, settled=None, bounds=None, progress=None) -> SolveResult:
    """Minimise the energy from q0 (T, nq).

    evaluate(q, derivatives) -> Assembly; ``fixed`` (T, nq) bool mask of variables held.
    ``settled(asm) -> bool``: a small relative decrease or a short step counts towards convergence
    only where it holds (see the module docstring).
    params: the optimise section (``rel_tol``, ``grad_tol``, ``step_tol_rad``, ``lm_damping_initial``,
    ``lm_damping_max``, ``line_search_steps``, ``max_iterations``, ``max_step_rad``).
    ``bounds``: (lower, upper), each broadcastable to (T, nq), kept by projection; the free
    variables of q0 outside them start clipped into them (the joint limits: a penalty on them
    competes with the others, and raised penalty weights could trade a joint past its limit
    against a contact).
    ``progress``: a :class:`sculpt.core.log.Progress` told of every iteration (each iteration's
    figures go to ``log.info``).
    """
    t0 = time.perf_counter()
    evaluate = _Counted(evaluate)
    q = np.array(q0, dtype=float)
    T, nq = q.shape
    free = ~fixed.reshape(-1)
    box = _box(q, free, bounds)

    def project(x):
        return x if box is None else np.clip(x, *box)

    def search(dx):
        return _line_search(evaluate, x, dx, g, E, project, (T, nq), int(params["line_search_steps"]))

    mu, mu_max = float(params["lm_damping_initial"]), float(params["lm_damping_max"])
    cap = int(max_iterations if max_iterations is not None else params["max_iterations"])
    rel_tol, grad_tol, step_tol = float(params["rel_tol"]), float(params["grad_tol"]), float(params["step_tol_rad"])
    asm = evaluate(q, True)
    E = asm.total
    history, status, reason, it = [], "capped", "cap", 0
    small_decrease = small_step = 0          # accepted steps in a row that pass the test
    max_step = float(params["max_step_rad"])
    radius = max_step
    while it < cap:
        x = q.reshape(-1)
        g = asm.grad.reshape(-1) * free
        moving = free if box is None else free & ~active_bounds(x, g, *box)
        g = g * moving
        if (float(np.abs(g).max()) if g.size else 0.0) < grad_tol:
            status, reason = "converged", "gradient"
            break
        ab = _held_system(asm.HB, moving)
        accepted, alpha, dx, mu, trial, asm_trial = _damped_step(ab, g, moving, mu, mu_max, radius, search)
        it += 1
        if not accepted:
            status, reason = "stalled", "no decrease"
            history.append({"iteration": it, "energy": E, "step": 0.0, "damping": mu})
            log.info(f"{label} it {it:3d} stalled: no decrease (damping {mu:.2g})")
            break
        step_x = trial - x
        q = trial.reshape(T, nq)
        asm = asm_trial if asm_trial is not None else evaluate(q, True)
        E_old, E = E, asm.total
        step = float(np.abs(step_x).max())
        predicted = model_decrease(ab, g, step_x)
        history.append({"iteration": it, "energy": E, "step": step, "damping": mu, "alpha": alpha,
                        "radius": radius, "predicted": predicted})
        log.info(f"{label} it {it:3d} E={E:.6g} [{_fmt(asm.energy)}] step={step:.3g} rad alpha={alpha:.3g} "
                 f"radius={radius:.3g} damping={mu:.2g} decrease={E_old - E:.3g} (model {predicted:.3g}) "
                 f"{time.perf_counter() - t0:.2f}s")
        if progress is not None:
            progress.update(1, f"E={E:.4g}")
        radius = next_radius(radius, step, alpha >= 1.0, max_step)
        rel = (E_old - E) / max(abs(E_old), TINY_ENERGY)
        holds = settled is None or settled(asm)
        small_decrease = small_decrease + 1 if holds and rel < rel_tol else 0
        small_step = small_step + 1 if holds and alpha >= 1.0 and step < step_tol else 0
        passed = next((name for name, n in (("decrease", small_decrease), ("step", small_step))
                       if n >= SMALL_STEPS_TO_CONVERGE), None)
        if passed is not None:
            status, reason = "converged", passed
            break
    if status != "stalled":
        log.info(f"{label} {status} ({reason}) after {it} iterations")
    return SolveResult(q, status, it, time.perf_counter() - t0, dict(asm.energy), history, evaluate.calls, reason)
