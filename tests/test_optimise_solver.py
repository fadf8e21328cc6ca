"""The damped Newton solver on small banded least-squares problems with known minimisers:
its answer, its statuses (converged, capped, stalled) and its fixed variables."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import least_squares

from sculpt.core.artefacts import schema_defaults
from sculpt.optimise.residuals import QUADRATIC, Assembly, Residual
from sculpt.optimise.solver import newton

T, NQ = 12, 2
PARAMS = {**schema_defaults("sculpt.cell", 1, "optimise"), "max_step_rad": 10.0}


def residuals(q):
    """A chain: springs between neighbours (rest length 0.1), and a nonlinear pull sin(q) -> 0.3
    on every point: r (2T - 1 rows of NQ) with their two-point Jacobians."""
    springs = q[1:] - q[:-1] - 0.1                                       # (T-1, NQ)
    pull = np.sin(q) - 0.3                                               # (T, NQ)
    return springs, pull


def energy(flat):
    s, p = residuals(flat.reshape(T, NQ))
    return np.concatenate([s.ravel(), p.ravel()])


def evaluate(q, derivatives=True, flip=False):
    s, p = residuals(q)
    asm = Assembly(T, NQ, bands=2)
    I = np.eye(NQ)
    i = np.arange(1, T)
    Js = np.stack([np.repeat(-I[None], T - 1, 0), np.repeat(I[None], T - 1, 0)], axis=1)   # (T-1, 2, NQ, NQ)
    asm.add("springs", 1.0, Residual(s, np.stack([i - 1, i], 1), Js), QUADRATIC, derivatives)
    Jp = (np.cos(q)[:, :, None] * I[None])[:, None]                                         # (T, 1, NQ, NQ)
    asm.add("pull", 1.0, Residual(p, np.arange(T)[:, None], Jp), QUADRATIC, derivatives)
    if flip and derivatives:
        asm.grad = -asm.grad                   # a wrong gradient: no descent direction exists
    return asm


def test_converges_to_the_least_squares_minimiser():
    q0 = np.zeros((T, NQ))
    fixed = np.zeros((T, NQ), bool)
    r = newton(evaluate, q0, fixed, PARAMS, max_iterations=50)
    ref = least_squares(energy, q0.ravel(), xtol=1e-15, ftol=1e-15, gtol=1e-15).x.reshape(T, NQ)
    assert r.status == "converged"
    np.testing.assert_allclose(r.q, ref, atol=1e-6)
    assert r.iterations < 20


def test_fixed_variables_stay_and_the_rest_is_optimal():
    q0 = np.zeros((T, NQ))
    q0[0] = [0.5, -0.5]
    fixed = np.zeros((T, NQ), bool)
    fixed[0] = True
    r = newton(evaluate, q0, fixed, PARAMS, max_iterations=50)
    assert np.array_equal(r.q[0], q0[0])

    def reduced(x):
        return energy(np.concatenate([q0[0], x]))

    ref = least_squares(reduced, np.zeros((T - 1) * NQ), xtol=1e-15, ftol=1e-15, gtol=1e-15).x
    np.testing.assert_allclose(r.q[1:].ravel(), ref, atol=1e-6)


def test_capped_and_stalled_statuses():
    q0 = np.full((T, NQ), 1.2)
    fixed = np.zeros((T, NQ), bool)
    capped = newton(evaluate, q0, fixed, PARAMS, max_iterations=1)
    assert capped.status == "capped" and capped.iterations == 1
    # near the minimiser, where the energy is convex, a reversed gradient points uphill only
    near = least_squares(energy, q0.ravel()).x.reshape(T, NQ) + 0.01
    stalled = newton(lambda q, d: evaluate(q, d, flip=True), near, fixed, PARAMS, max_iterations=50)
    assert stalled.status == "stalled"
    assert np.abs(stalled.q - near).max() < 1e-9             # nothing (but round-off) accepted


def test_trust_step_bounds_the_weak_variable_not_the_others():
    """Two decoupled variables, one nearly flat (curvature 1e-6, Newton step 1e4 rad), one well
    conditioned (Newton step -0.1): the trust-region step keeps every joint within max_step and
    the well-conditioned one near its own Newton step (scaling the whole step would have moved
    it 3e-6); a step already within the bound is the Newton step itself; fixed variables stay."""
    from sculpt.optimise.solver import _trust_step

    ab = np.zeros((2, 3))
    ab[0] = [1e-6, 1.0, 2.0]          # diagonal; the variables are decoupled (sub-diagonal 0)
    g = np.array([0.01, 0.1, 0.4])
    free = np.array([True, True, False])
    dx = _trust_step(ab, g * free, free, 0.3)
    assert np.abs(dx).max() <= 0.3 + 1e-12 and np.abs(dx[0]) > 0.1
    assert dx[1] == pytest.approx(-0.1, rel=0.1)
    assert dx[2] == 0.0 and float(g @ dx) < 0.0
    ok = _trust_step(ab, np.array([1e-8, 0.1, 0.0]), free, 0.3)
    assert np.allclose(ok, [-1e-2, -0.1, 0.0], rtol=1e-12)


def test_the_trust_radius_follows_the_steps_the_line_search_takes():
    """A wall the Gauss-Newton model cannot see before it is hit: E = sum (q - 1)^2 + w P_0(0.5 - q)
    (the one-sided penalty enters the model only once q > 0.5). From q = 0 the first full step
    lands past the wall and is shortened; the next step's radius is the length accepted, full
    steps then double it; the run ends at the analytic minimiser (1 + w / 2) / (1 + w)."""
    from sculpt.optimise.residuals import Activation
    from sculpt.optimise.solver import MIN_RADIUS_FRACTION, next_radius

    n, w = 3, 1e4

    def wall(q, derivatives=True):
        asm = Assembly(n, 1, bands=1)
        J = np.ones((n, 1, 1, 1))
        asm.add("pull", 1.0, Residual(q - 1.0, np.arange(n)[:, None], J), QUADRATIC, derivatives)
        asm.add("wall", w, Residual(0.5 - q, np.arange(n)[:, None], -J), Activation("one_sided", 0.0), derivatives)
        return asm

    params = {**PARAMS, "max_step_rad": 2.0}
    r = newton(wall, np.zeros((n, 1)), np.zeros((n, 1), bool), params, max_iterations=60)
    np.testing.assert_allclose(r.q, (1.0 + w / 2) / (1.0 + w), atol=1e-9)
    h = r.history
    assert h[0]["radius"] == 2.0 and h[0]["alpha"] < 1.0          # the first full step hits the wall
    for a, b in zip(h, h[1:]):
        assert b["radius"] == pytest.approx(next_radius(a["radius"], a["step"], a["alpha"] >= 1.0, 2.0))
    assert h[1]["radius"] == pytest.approx(h[0]["step"])
    assert next_radius(0.1, 0.08, True, 0.3) == pytest.approx(0.16)      # a full step: up to twice it
    assert next_radius(0.2, 0.3, True, 0.3) == 0.3                       # never past max_step
    assert next_radius(0.2, 0.0, False, 0.3) == MIN_RADIUS_FRACTION * 0.3


def test_box_bounds_hold_where_a_heavy_penalty_pulls_past_them():
    """The chain with its last point pulled to q = 2 by a weight 10 (a penalty heavier than the
    chain's), the box [-0.4, 0.5] on every variable (the joint limits): the run stays in the
    box, starts a seed outside it clipped into it, and ends at the bound-constrained least-squares
    minimiser (scipy's trust-region reflective, an independent solver); without the bounds the
    pull wins and the point leaves the box."""
    w = 10.0

    def pulled(q, derivatives=True):
        asm = evaluate(q, derivatives)
        J = np.ones((1, 1, NQ, NQ)) * np.eye(NQ)
        asm.add("heavy", w, Residual(q[-1:] - 2.0, np.array([[T - 1]]), J), QUADRATIC, derivatives)
        return asm

    def flat(x):
        return np.concatenate([energy(x), np.sqrt(w) * (x.reshape(T, NQ)[-1] - 2.0)])

    lo, hi = -0.4, 0.5
    q0 = np.zeros((T, NQ))
    q0[3] = [0.9, -0.7]                         # outside the box: clipped before the first step
    fixed = np.zeros((T, NQ), bool)
    r = newton(pulled, q0, fixed, PARAMS, max_iterations=60, bounds=(lo, hi))
    assert lo <= r.q.min() and r.q.max() <= hi
    assert all(h["energy"] <= a["energy"] for a, h in zip(r.history, r.history[1:]))
    ref = least_squares(flat, np.clip(q0, lo, hi).ravel(), bounds=(lo, hi), xtol=1e-15, ftol=1e-15,
                        gtol=1e-15).x.reshape(T, NQ)
    np.testing.assert_allclose(r.q, ref, atol=1e-6)
    assert np.allclose(r.q[-1], hi)             # the pulled point rests on its bound
    free_run = newton(pulled, q0, fixed, PARAMS, max_iterations=60)
    assert free_run.q[-1].min() > 1.0


def test_active_bounds_hold_only_what_the_descent_pushes_out():
    from sculpt.optimise.solver import active_bounds

    x = np.array([0.0, 0.0, 1.0, 1.0, 0.5])
    g = np.array([1.0, -1.0, -1.0, 1.0, 1.0])
    assert active_bounds(x, g, 0.0, 1.0).tolist() == [True, False, True, False, False]


def test_iterations_are_detail_for_verbose_and_progress_counts_them(capsys):
    """By default newton prints no line per iteration and tells its progress line of each one;
    with -v (level 1) every iteration has its line, and the progress line is not drawn."""
    from sculpt.core import log

    q0 = np.zeros((T, NQ))
    fixed = np.zeros((T, NQ), bool)
    try:
        for level in (0, 1):
            log.set_level(level)
            progress = log.Progress("chain", 0)
            progress.extend(50, "run")
            res = newton(evaluate, q0, fixed, PARAMS, "chain", 50, progress=progress)
            progress.close()
            err = capsys.readouterr().err
            lines = [x for x in err.splitlines() if " it " in x]
            assert progress.done == res.iterations > 0
            assert len(lines) == (res.iterations if level else 0)
            assert progress.shown == (level == 0)
    finally:
        log.set_level(0)


def _quartic(q, derivatives=True):
    """E = sum q^4: the residual q^2 per variable. Gauss-Newton halves q each step (q - q^2 / 2q),
    so the run converges only linearly: its gradient 4 q^3 falls by 8 a step."""
    asm = Assembly(len(q), 1, bands=1)
    J = (2.0 * q)[:, None, :, None]                                   # (n, 1, 1, 1)
    asm.add("quartic", 1.0, Residual(q * q, np.arange(len(q))[:, None], J), QUADRATIC, derivatives)
    return asm


def test_a_quadratic_converges_by_the_gradient_test_within_three_steps():
    """E = 2 |q - c|^2 (linear residuals): each damped Newton step leaves the fraction
    mu / (1 + mu) of the way to the minimiser (the damping mu (1 + diag H) starts at 1e-3 and
    shrinks after full steps), so after three the gradient is zero to round-off (reason gradient)."""
    c = np.linspace(-1.0, 1.0, T * NQ).reshape(T, NQ)

    def quadratic(q, derivatives=True):
        asm = Assembly(T, NQ, bands=1)
        J = np.repeat(np.eye(NQ)[None, None], T, 0)
        asm.add("spring", 2.0, Residual(q - c, np.arange(T)[:, None], J), QUADRATIC, derivatives)
        return asm

    r = newton(quadratic, np.zeros((T, NQ)), np.zeros((T, NQ), bool), PARAMS, max_iterations=50)
    assert (r.status, r.reason) == ("converged", "gradient")
    assert r.iterations <= 3
    np.testing.assert_allclose(r.q, c, atol=1e-9)
    # the model of a quadratic is the energy: its predicted decrease is the decrease
    energies = [2.0 * float((c * c).sum())] + [h["energy"] for h in r.history]
    for e0, h in zip(energies, r.history):
        assert h["predicted"] == pytest.approx(e0 - h["energy"], rel=1e-9, abs=1e-12)
    # every step is taken whole, so each iteration costs one evaluation: the point it reaches,
    # derivatives included, is where the next one starts
    assert all(h["alpha"] == 1.0 for h in r.history) and r.evaluations == r.iterations + 1
    calls = []
    newton(lambda q, d: calls.append(d) or quadratic(q, d), np.zeros((T, NQ)), np.zeros((T, NQ), bool), PARAMS,
           max_iterations=50)
    assert all(calls)


def test_each_stopping_test_converges_alone_with_its_reason():
    """The chain (nonlinear, its minimiser known from scipy), every test but one switched off by a
    tolerance no run reaches: each stops the run within a few iterations of Newton's quadratic
    convergence, near the minimiser, and says which test it was."""
    q0 = np.zeros((T, NQ))
    fixed = np.zeros((T, NQ), bool)
    ref = least_squares(energy, q0.ravel(), xtol=1e-15, ftol=1e-15, gtol=1e-15).x.reshape(T, NQ)
    off = {"grad_tol": 1e-300, "rel_tol": 1e-300, "step_tol_rad": 1e-300}
    for reason, tol in (("gradient", {"grad_tol": 1e-8}), ("decrease", {"rel_tol": 1e-10}),
                        ("step", {"step_tol_rad": 1e-6})):
        r = newton(evaluate, q0, fixed, {**PARAMS, **off, **tol}, max_iterations=50)
        assert (r.status, r.reason) == ("converged", reason)
        assert r.iterations < 15
        np.testing.assert_allclose(r.q, ref, atol=1e-5)
    # the step test counts whole steps of at most step_tol_rad: the last two were
    r = newton(evaluate, q0, fixed, {**PARAMS, **off, "step_tol_rad": 1e-6}, max_iterations=50)
    assert all(h["step"] < 1e-6 and h["alpha"] >= 1.0 for h in r.history[-2:])
    assert r.history[-3]["step"] >= 1e-6 or r.history[-3]["alpha"] < 1.0


def test_a_run_that_cannot_converge_within_its_cap_is_capped():
    """E = sum q^4 from q = 1: Gauss-Newton roughly halves q a step, so the gradient 4 q^3 reaches
    grad_tol only after about ten steps and the steps reach step_tol_rad after about fourteen; the
    relative decrease stays near 15/16 a step. Capped at five iterations, the run says so; with
    room it converges by the gradient."""
    q0 = np.ones((4, 1))
    fixed = np.zeros((4, 1), bool)
    capped = newton(_quartic, q0, fixed, PARAMS, max_iterations=5)
    assert (capped.status, capped.reason, capped.iterations) == ("capped", "cap", 5)
    ratios = [b["energy"] / a["energy"] for a, b in zip(capped.history, capped.history[1:])]
    assert all(0.03 < x < 0.1 for x in ratios)                   # about (1/2)^4 a step: linear
    room = newton(_quartic, q0, fixed, PARAMS, max_iterations=60)
    assert (room.status, room.reason) == ("converged", "gradient") and 5 < room.iterations < 20
    assert np.abs(room.q).max() < 0.01


def test_a_step_that_is_not_settled_does_not_converge():
    """The decrease and step tests count only where the caller's ``settled`` holds: with it never
    holding, the chain runs to its cap (the gradient test switched off), though it converges
    within a few iterations where it holds."""
    q0 = np.zeros((T, NQ))
    fixed = np.zeros((T, NQ), bool)
    params = {**PARAMS, "grad_tol": 1e-300}
    assert newton(evaluate, q0, fixed, params, max_iterations=30).reason in ("decrease", "step")
    r = newton(evaluate, q0, fixed, params, max_iterations=30, settled=lambda asm: False)
    assert (r.status, r.reason, r.iterations) == ("capped", "cap", 30)
