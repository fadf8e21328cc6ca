"""Finite-difference checks of every activation and energy term of the optimiser (eqs. 4-11).

For each term: its residual Jacobian against central differences of the
residual, the gradient of its energy against central differences of the
energy, and its banded Gauss-Newton Hessian against (a) J^T A J formed densely
and (b) central differences of the gradient of the Gauss-Newton model
sum w a(r0 + J0 dq), whose exact Hessian it is.
"""

from __future__ import annotations

import numpy as np
import pytest

import optimise_chain as chain
from sculpt.optimise import activations as act
from sculpt.optimise import joint_curve, terms
from sculpt.optimise.residuals import Activation, Assembly, Residual, lower_banded

H = 1e-6


# ----------------------------------------------------------------------------- activations


@pytest.mark.parametrize("fn", [
    lambda d: act.smooth_step(d, 0.3),
    lambda d: act.inverted_step(d, 0.05, 0.3),
    lambda d: act.one_sided(d, 0.1),
    lambda d: act.one_sided(d, -0.1),
    act.quadratic,
])
def test_activation_derivatives(fn):
    d = np.linspace(-0.6, 0.6, 97) + 1e-3  # avoid the kinks' exact locations
    v, d1, d2 = fn(d)
    vp, d1p, _ = fn(d + H)
    vm, d1m, _ = fn(d - H)
    np.testing.assert_allclose(d1, (vp - vm) / (2 * H), atol=1e-6)
    np.testing.assert_allclose(d2, (d1p - d1m) / (2 * H), atol=1e-5)


def test_activation_values():
    v, _, _ = act.smooth_step(np.array([0.0, 0.15, 0.3, 1.0, -0.15]), 0.3)
    np.testing.assert_allclose(v, [0.0, 0.5, 1.0, 1.0, 0.5])
    v, _, _ = act.inverted_step(np.array([-1.0, 0.05, 0.2, 0.35, 2.0]), 0.05, 0.3)
    np.testing.assert_allclose(v, [1.0, 1.0, 0.5, 0.0, 0.0])
    v, _, _ = act.one_sided(np.array([-0.1, 0.1, 0.3]), 0.1)
    np.testing.assert_allclose(v, [0.04, 0.0, 0.0])
    # P_lambda with a tolerance (lambda < 0) allows that much penetration
    v, _, _ = act.one_sided(np.array([-0.05, -0.2]), -0.1)
    np.testing.assert_allclose(v, [0.0, 0.01])


def test_smooth_step_of_norm():
    rng = np.random.default_rng(1)
    r = rng.standard_normal((40, 3)) * 0.1
    tau = 0.25
    v, g, Hs = act.smooth_step_of_norm(r, tau, psd=False)
    np.testing.assert_allclose(v, act.smooth_step(np.linalg.norm(r, axis=1), tau)[0])
    for k in range(3):
        e = np.zeros(3)
        e[k] = H
        vp, gp, _ = act.smooth_step_of_norm(r + e, tau, psd=False)
        vm, gm, _ = act.smooth_step_of_norm(r - e, tau, psd=False)
        np.testing.assert_allclose(g[:, k], (vp - vm) / (2 * H), atol=1e-6)
        np.testing.assert_allclose(Hs[:, :, k], (gp - gm) / (2 * H), atol=1e-5)
    _, _, Hp = act.smooth_step_of_norm(r, tau, psd=True)
    assert np.all(np.linalg.eigvalsh(Hp) >= -1e-12)


# ----------------------------------------------------------------------------- helpers


def _energy(res: Residual, activation: Activation, weight=1.7):
    w = np.ones(res.rows) if res.w is None else res.w
    return weight * float(np.dot(w, activation(res.r)[0]))


def check_term(build, q0, activation, weight=1.7, bands=2, rtol=2e-5):
    """build(q) -> Residual with Jacobian; checks J, gradient, Hessian as described above."""
    T, nq = q0.shape
    res0 = build(q0)
    assert res0.rows > 0
    assert np.all(np.isfinite(res0.r)) and np.all(np.isfinite(res0.J))
    # dense residual Jacobian (M*m, T*nq)
    M, m = res0.r.shape
    Jd = np.zeros((M * m, T * nq))
    for k in range(res0.idx.shape[1]):
        for row in range(M):
            t = res0.idx[row, k]
            Jd[row * m:(row + 1) * m, t * nq:(t + 1) * nq] += res0.J[row, k]
    Jfd = np.zeros_like(Jd)
    for i in range(T * nq):
        e = np.zeros(T * nq)
        e[i] = H
        Jfd[:, i] = (build(q0 + e.reshape(T, nq)).r - build(q0 - e.reshape(T, nq)).r).ravel() / (2 * H)
    scale = max(1.0, np.abs(Jfd).max())
    np.testing.assert_allclose(Jd, Jfd, atol=rtol * scale)

    asm = Assembly(T, nq, bands)
    e0 = asm.add("t", weight, res0, activation)
    assert abs(e0 - _energy(res0, activation, weight)) < 1e-12 * max(1.0, abs(e0))
    gfd = np.zeros(T * nq)
    for i in range(T * nq):
        e = np.zeros(T * nq)
        e[i] = H
        gfd[i] = (_energy(build(q0 + e.reshape(T, nq)), activation, weight)
                  - _energy(build(q0 - e.reshape(T, nq)), activation, weight)) / (2 * H)
    gscale = max(1e-8, np.abs(gfd).max())
    np.testing.assert_allclose(asm.grad.ravel(), gfd, atol=rtol * gscale)

    # Gauss-Newton Hessian: dense J^T W A J, and FD of the GN model's gradient
    w = np.ones(M) if res0.w is None else res0.w
    _, _, A = activation(res0.r)
    Hd = np.zeros((T * nq, T * nq))
    for row in range(M):
        Jr = Jd[row * m:(row + 1) * m]
        Hd += weight * w[row] * Jr.T @ A[row] @ Jr
    Hb = asm.dense_hessian()
    hscale = max(1e-8, np.abs(Hd).max())
    np.testing.assert_allclose(Hb, Hd, atol=1e-10 * hscale)

    def model_grad(dq):
        r = res0.r + (Jd @ dq).reshape(M, m)
        _, g, _ = activation(r)
        return weight * Jd.T @ (w[:, None] * g).ravel()

    # exact on the model where the activation is piecewise quadratic; compare in that setting only
    if activation.kind in ("quadratic", "one_sided"):
        Hfd = np.zeros_like(Hd)
        for i in range(T * nq):
            e = np.zeros(T * nq)
            e[i] = 1e-7
            Hfd[:, i] = (model_grad(e) - model_grad(-e)) / 2e-7
        np.testing.assert_allclose(Hb, Hfd, atol=1e-5 * hscale)
    # the banded storage agrees with the dense matrix
    ab = lower_banded(asm.HB)
    for d in range(ab.shape[0]):
        np.testing.assert_allclose(ab[d, :T * nq - d], np.diag(Hb, -d))
    return asm


Q0 = chain.trajectory(6)
P_TOOL = chain.tool_samples(5)


# ----------------------------------------------------------------------------- terms


def test_chain_jacobians_are_exact():
    X, J = chain.points(Q0, P_TOOL)
    for k in range(chain.NQ):
        e = np.zeros(chain.NQ)
        e[k] = H
        Xp, _ = chain.points(Q0 + e, P_TOOL)
        Xm, _ = chain.points(Q0 - e, P_TOOL)
        np.testing.assert_allclose(J[..., k], (Xp - Xm) / (2 * H), atol=1e-8)


def test_pose_match():
    rng = np.random.default_rng(2)
    p_ref, R_ref, _, _ = chain.pose(Q0 + 0.05 * rng.standard_normal(Q0.shape))
    rows = np.array([1, 2, 3, 4])

    def build(q):
        p, R, Jv, Jw = chain.pose(q)
        return terms.pose_match(rows, p, R, Jv, Jw, p_ref[rows], R_ref[rows], 0.05)

    check_term(build, Q0, Activation("quadratic"))


def test_surface_match():
    rng = np.random.default_rng(3)
    M = 12
    t0 = rng.integers(0, len(Q0) - 1, M)
    s0 = rng.integers(0, P_TOOL.shape[0] - 1, M)
    # a triangle of the ruled quad (t, s), (t, s+1), (t+1, s)
    cp = np.stack([t0, t0, t0 + 1], axis=1)
    cs = np.stack([s0, s0 + 1, s0], axis=1)
    bary = rng.dirichlet(np.ones(3), M)
    X0, _ = chain.points(Q0, P_TOOL)
    targets = np.einsum("mk,mkx->mx", bary, X0[cp, cs]) + 0.004 * rng.standard_normal((M, 3))
    wts = rng.uniform(0.5, 1.0, M)

    def build(q):
        X, JX = chain.points(q, P_TOOL)
        return terms.surface_match(targets, cs, cp, bary, X, JX, wts)

    check_term(build, Q0, Activation("smooth_step_norm", 0.02))
    check_term(build, Q0, Activation("quadratic"))


def test_clearance_at_points_and_midpoints():
    # clearance to the plane z = 0.21 with normal +z (exact signed distance, fixed normal)
    n = np.array([0.0, 0.0, 1.0])

    def build_points(q):
        X, JX = chain.points(q, P_TOOL)
        T, S = X.shape[:2]
        d = X[..., 2].ravel() - 0.21
        t = np.repeat(np.arange(T), S)
        return terms.clearance(d, np.tile(n, (T * S, 1)), JX.reshape(T * S, 1, 3, -1), t)

    check_term(build_points, Q0, Activation("one_sided", 0.005))

    def build_mid(q):
        X, JX = chain.points(q, P_TOOL)
        T, S = X.shape[:2]
        mid = 0.5 * (X[1:] + X[:-1])
        d = mid[..., 2].ravel() - 0.21
        t = np.repeat(np.arange(1, T), S)
        pts = np.stack([t - 1, t], axis=1)
        JP = np.stack([JX[:-1], JX[1:]], axis=2).reshape(-1, 2, 3, chain.NQ)
        return terms.clearance(d, np.tile(n, (len(d), 1)), JP, pts, coef=np.full((len(d), 2), 0.5))

    check_term(build_mid, Q0, Activation("one_sided", 0.005))


def test_sphere_pairs():
    P = np.array([[0.0, 0.0, 0.0], [0.02, 0.01, 0.03], [0.0, 0.04, -0.01]])

    def build(q):
        X, JX = chain.points(q, P)
        T = len(q)
        a, b = np.array([0, 0, 1]), np.array([1, 2, 2])
        t = np.repeat(np.arange(T), 3)
        ca = X[:, a].reshape(-1, 3)
        cb = X[:, b].reshape(-1, 3)
        return terms.sphere_pairs(ca, cb, np.full(len(t), 0.015), np.full(len(t), 0.01),
                                  JX[:, a].reshape(-1, 3, chain.NQ), JX[:, b].reshape(-1, 3, chain.NQ), t)

    check_term(build, Q0, Activation("one_sided", 0.0))


def test_joint_limits():
    lower = np.array([-0.05, 0.0, -np.inf, -1.0])
    upper = np.array([0.6, 0.2, np.inf, 1.0])
    res = terms.joint_limits(Q0, lower, upper)
    assert res.rows == len(Q0) * 3 * 2
    check_term(lambda q: terms.joint_limits(q, lower, upper), Q0, Activation("one_sided", 0.02))


def test_orthogonal():
    rows = np.arange(1, len(Q0) - 1)
    rel = np.random.default_rng(4).uniform(0.2, 1.0, (len(rows), P_TOOL.shape[0]))

    def build(q):
        X, JX = chain.points(q, P_TOOL)
        _, R, _, Jw = chain.pose(q)
        return terms.orthogonal(X, JX, R, Jw, rows, rel)

    res = build(Q0)
    # the residual squared is l sin^4 of the angle between u and v (eq. 6), checked directly
    X, _ = chain.points(Q0, P_TOOL)
    _, R, _, _ = chain.pose(Q0)
    i, j = 2, 3
    vm, vp = X[i, j] - X[i - 1, j], X[i + 1, j] - X[i, j]
    v = 0.5 * (vm / np.linalg.norm(vm) + vp / np.linalg.norm(vp))
    ang = np.arccos(np.dot(R[i, :, 0], v) / np.linalg.norm(v))
    l = 0.5 * (np.linalg.norm(vm) + np.linalg.norm(vp))
    row = (i - 1) * P_TOOL.shape[0] + j
    assert abs(res.r[row, 0] ** 2 - l * np.sin(ang) ** 4) < 1e-12
    check_term(build, Q0, Activation("quadratic"))


def test_smoothness():
    rows = np.arange(1, len(Q0) - 1)
    rel = np.ones((len(rows), P_TOOL.shape[0]))

    def build(q):
        X, JX = chain.points(q, P_TOOL)
        return terms.smoothness(X, JX, rows, rel)

    res = build(Q0)
    X, _ = chain.points(Q0, P_TOOL)
    i, j = 3, 1
    vm, vp = X[i, j] - X[i - 1, j], X[i + 1, j] - X[i, j]
    alpha = np.arccos(np.dot(vm, vp) / np.linalg.norm(vm) / np.linalg.norm(vp))
    l = 0.5 * (np.linalg.norm(vm) + np.linalg.norm(vp))
    row = (i - 1) * P_TOOL.shape[0] + j
    assert abs(np.sum(res.r[row] ** 2) - l * 4 * np.sin(alpha / 2) ** 2) < 1e-12
    check_term(build, Q0, Activation("quadratic"))


def test_joint_step_tool_step_regularisation_hold():
    rows = np.arange(1, len(Q0))
    radius = np.array([0.8, 0.5, 0.2, 1.0])
    res = terms.joint_step(Q0, rows, radius)
    beta = Q0[2, 1] - Q0[1, 1]
    assert abs(res.r[1 * chain.NQ + 1, 0] - 0.5 * (1 - np.cos(beta / 2))) < 1e-15  # eq. 8
    check_term(lambda q: terms.joint_step(q, rows, radius), Q0, Activation("quadratic"), bands=1)

    def step(q):
        X, JX = chain.points(q, P_TOOL)
        return terms.tool_step(X, JX, rows)

    check_term(step, Q0, Activation("one_sided", -0.01), bands=1)

    def reg(q):
        X, JX = chain.points(q, P_TOOL)
        return terms.tool_regularisation(X, JX, rows)

    check_term(reg, Q0, Activation("quadratic"), bands=1)
    check_term(lambda q: terms.joint_hold(q, rows[1:], 3), Q0, Activation("quadratic"), bands=1)


def test_assembly_refuses_wide_coupling():
    res = Residual(np.zeros((1, 1)), np.array([[0, 3]]), np.zeros((1, 2, 1, 2)))
    with pytest.raises(ValueError):
        Assembly(5, 2, bands=2).add("x", 1.0, res, Activation("quadratic"))


def _assembled(rng, idx, m, nq, kind, T, bands):
    """Random rows on the points idx (M, K) (m components, weights per row) added with weight 1.7:
    (the Assembly, r, J, w, the activation)."""
    M, K = idx.shape
    r = rng.normal(scale=0.5, size=(M, m))
    J = rng.normal(size=(M, K, m, nq))
    w = rng.uniform(0.1, 2.0, size=M)
    activation = Activation(kind, 0.2)
    asm = Assembly(T, nq, bands=bands)
    asm.add("x", 1.7, Residual(r, idx, J, w), activation)
    return asm, r, J, w, activation


@pytest.mark.parametrize("m, kind", [(1, "one_sided"), (1, "quadratic"), (3, "quadratic"), (3, "smooth_step_norm")])
def test_assembly_sums_every_block_of_rows_with_repeated_points(m, kind):
    """The compiled accumulation against the dense sum of w J^T A J and w J^T g: rows whose
    points repeat (a row on one point twice) and come in any order, weights per row, 4 points."""
    rng = np.random.default_rng(7)
    T, nq, M, K = 9, 3, 40, 4
    start = rng.integers(0, T - 3, M)
    idx = start[:, None] + rng.integers(0, 4, size=(M, K))     # within 3 of the row's first point
    idx[:, 0] = start
    idx[::5, 1] = idx[::5, 0]                                   # repeats
    asm, r, J, w, activation = _assembled(rng, idx, m, nq, kind, T, bands=3)
    _, g, A = activation(r)
    Jd = np.zeros((M, m, T * nq))
    for row in range(M):
        for k in range(K):
            Jd[row, :, idx[row, k] * nq:(idx[row, k] + 1) * nq] += J[row, k]
    grad = 1.7 * np.einsum("r,ri,rin->n", w, g, Jd)
    H = 1.7 * np.einsum("r,ria,rij,rjb->ab", w, Jd, A, Jd)
    np.testing.assert_allclose(asm.grad.ravel(), grad, rtol=0, atol=1e-12 * np.abs(grad).max())
    np.testing.assert_allclose(asm.dense_hessian(), H, rtol=0, atol=1e-12 * np.abs(H).max())


def _rows_in_turn(idx, J, wg, A, T, bands):
    """The assembly one scalar row at a time in plain Python floats: for each row r and component
    i, grad += wg_ri J_rki and HB[o, t] += J_rli (A_r J_rki) for the pairs (k, l) in turn."""
    M, K, m, nq = J.shape
    grad = [[0.0] * nq for _ in range(T)]
    HB = [[[[0.0] * nq for _ in range(nq)] for _ in range(T)] for _ in range(bands + 1)]
    for r in range(M):
        for i in range(m):
            w, a_r = float(wg[r, i]), float(A[r])
            AJ = [[a_r * float(J[r, k, i, b]) for b in range(nq)] for k in range(K)]
            for k in range(K):
                for a in range(nq):
                    grad[idx[r, k]][a] += w * float(J[r, k, i, a])
            for k in range(K):
                for l in range(K):
                    o = idx[r, l] - idx[r, k]
                    if o < 0:
                        continue
                    blk = HB[o][idx[r, k]]
                    for a in range(nq):
                        x = float(J[r, l, i, a])
                        for b in range(nq):
                            blk[a][b] += x * AJ[k][b]
    return np.array(grad), np.array(HB)


@pytest.mark.parametrize("m, kind, nq", [(1, "one_sided", 7), (3, "quadratic", 7), (1, "quadratic", 9),
                                         (3, "quadratic", 3)])
def test_assembly_of_runs_is_the_row_by_row_sum_to_the_bit(m, kind, nq):
    """Rows come in runs on the same points (a trajectory point's samples): the compiled assembly
    gives each element the same products in the same order as one scalar row at a time (so an
    evaluation's energy, gradient and Hessian do not depend on how its rows are grouped), whatever
    the run's length (1 to 140), with points repeated within a row, for several nq."""
    rng = np.random.default_rng(11)
    T, K = 12, 3
    lengths = [1, 2, 3, 5, 28, 140, 4, 1, 9]
    rows = []
    for n_run in lengths:
        start = int(rng.integers(0, T - 2))
        pts = start + rng.integers(0, 3, size=K)
        pts[0] = start
        if rng.random() < 0.4:
            pts[1] = pts[0]                                 # a repeated point
        rows += [pts] * n_run
    idx = np.array(rows, dtype=np.int64)
    asm, r, J, w, activation = _assembled(rng, idx, m, nq, kind, T, bands=2)
    ww = 1.7 * w
    _, g, A = activation(r)
    a_diag = 2.0 * ww if kind == "quadratic" else ww * A[:, 0, 0]
    grad, HB = _rows_in_turn(idx, J, ww[:, None] * g, a_diag, T, 2)
    assert np.array_equal(asm.grad, grad)
    assert np.array_equal(asm.HB, HB)


def test_stencil_terms_without_jacobians():
    """Zero-width Jacobians (an evaluation without derivatives) give the same residuals."""
    X, JX = chain.points(Q0, P_TOOL)
    _, R, _, Jw = chain.pose(Q0)
    rows = np.arange(1, len(Q0) - 1)
    rel = np.random.default_rng(5).uniform(0.2, 1.0, (len(rows), P_TOOL.shape[0]))
    JX0, Jw0 = JX[..., :0], Jw[..., :0]
    pairs = [(terms.orthogonal(X, JX, R, Jw, rows, rel), terms.orthogonal(X, JX0, R, Jw0, rows, rel)),
             (terms.smoothness(X, JX, rows, rel), terms.smoothness(X, JX0, rows, rel)),
             (terms.tool_step(X, JX, rows), terms.tool_step(X, JX0, rows)),
             (terms.tool_regularisation(X, JX, rows), terms.tool_regularisation(X, JX0, rows))]
    for full, bare in pairs:
        assert np.array_equal(full.r, bare.r) and np.array_equal(full.idx, bare.idx)
        assert bare.J.shape == full.J.shape[:-1] + (0,)
        assert (full.w is None and bare.w is None) or np.array_equal(full.w, bare.w)


def test_stencil_terms_refuse_points_outside_the_trajectory():
    X, JX = chain.points(Q0, P_TOOL)
    rel = np.ones((1, P_TOOL.shape[0]))
    with pytest.raises(IndexError):
        terms.smoothness(X, JX, np.array([len(Q0) - 1]), rel)
    with pytest.raises(IndexError):
        terms.tool_step(X, JX, np.array([len(Q0)]))


def test_stencil_terms_of_a_subset_of_the_samples():
    """X[:, sub] (as the problem takes the secondary terms' samples) has the samples outermost in
    memory, which the kernels walk in tiles of points: the same residuals as from a contiguous
    copy, over more points than a tile."""
    q = chain.trajectory(40, seed=3)
    X, JX = chain.points(q, chain.tool_samples(9))
    _, R, _, Jw = chain.pose(q)
    sub = np.array([0, 2, 3, 7, 8])
    Xs, JXs = X[:, sub], JX[:, sub]
    assert not JXs.flags["C_CONTIGUOUS"]
    Xc, JXc = np.ascontiguousarray(Xs), np.ascontiguousarray(JXs)
    rows = np.arange(1, len(q) - 1)
    rel = np.random.default_rng(6).uniform(0.2, 1.0, (len(rows), len(sub)))
    for build in (lambda X_, J_: terms.orthogonal(X_, J_, R, Jw[..., :J_.shape[-1]], rows, rel),
                  lambda X_, J_: terms.smoothness(X_, J_, rows, rel),
                  lambda X_, J_: terms.tool_step(X_, J_, rows),
                  lambda X_, J_: terms.tool_regularisation(X_, J_, rows)):
        for width in (chain.NQ, 0):
            a, b = build(Xs, JXs[..., :width]), build(Xc, JXc[..., :width])
            assert np.array_equal(a.r, b.r) and np.array_equal(a.idx, b.idx) and np.array_equal(a.J, b.J)


def test_joint_curve_per_length():
    """The three-point second difference on the uneven grid of the tool's travel is exact on a
    parabola in arc length (its q''), the two-point one on a line; a step shorter than its floor
    counts as the floor; both rows' Jacobians (through the tool's travel too) against finite
    differences, active or not, and the value-only form gives the same rows."""
    T, nq = Q0.shape
    rng = np.random.default_rng(11)
    h = rng.uniform(0.002, 0.004, T - 1)
    s = np.r_[0.0, np.cumsum(h)]
    # the tool runs along a line at these arc lengths: only the steps' lengths matter
    p = 0.1 + s[:, None] * np.array([0.6, 0.0, 0.8])[None]
    curv = np.array([3.0, -40.0, 7.0, 0.5])
    parabola = 0.5 * curv[None] * s[:, None] ** 2 + 0.1 * s[:, None]
    rows = np.arange(1, T - 1)
    floors = np.full((len(rows), 2), 1e-4)
    bound = np.array([10.0, 20.0, 5.0, 100.0])
    res = joint_curve.joint_curvature_per_length(parabola, rows, p, None, bound, floors)
    np.testing.assert_allclose(res.r[:, 0], np.tile(1.0 - np.abs(curv) / bound, len(rows)), rtol=1e-9)
    assert res.J.shape[-1] == 0
    line = 0.3 + s[:, None] * np.array([1.0, -2.0, 0.5, 4.0])[None]
    steps = np.arange(1, T)
    rate_bound = np.array([2.0, 2.0, 1.0, 8.0])
    res = joint_curve.joint_rate_per_length(line, steps, p, None, rate_bound, np.full(T - 1, 1e-4))
    np.testing.assert_allclose(res.r[:, 0], np.tile([0.5, 0.0, 0.5, 0.5], T - 1), atol=1e-12)
    # the tool standing still over a step while the joints move: the step counts as its floor
    still = p.copy()
    still[2] = still[1]
    res = joint_curve.joint_rate_per_length(line, np.array([2]), still, None, rate_bound, np.array([1e-3]))
    np.testing.assert_allclose(res.r[:, 0], 1.0 - np.abs(line[2] - line[1]) / 1e-3 / rate_bound, rtol=1e-12)

    # on the chain's own tool travel, with bounds at which some rows are past them and some not
    q0 = Q0 + 0.01 * rng.standard_normal(Q0.shape)

    def live(q):
        p_, _, Jv, _ = chain.pose(q)
        return p_, Jv

    step = np.linalg.norm(np.diff(live(q0)[0], axis=0), axis=1)
    floors = 0.25 * np.stack([step[rows - 1], step[rows]], axis=1)
    bend = 1.0 - joint_curve.joint_curvature_per_length(q0, rows, live(q0)[0], None, np.ones(nq), floors).r[:, 0]
    bound = np.full(nq, 2.0 * np.median(bend))
    check_term(lambda q: joint_curve.joint_curvature_per_length(q, rows, *live(q), bound, floors), q0,
               Activation("one_sided", 0.2))
    value_only = joint_curve.joint_curvature_per_length(q0, rows, live(q0)[0], None, bound, floors)
    np.testing.assert_array_equal(value_only.r,
                                  joint_curve.joint_curvature_per_length(q0, rows, *live(q0), bound, floors).r)
    rate_bound = np.full(nq, 2.0 * np.median(np.abs(np.diff(q0, axis=0)) / step[:, None]))
    check_term(lambda q: joint_curve.joint_rate_per_length(q, steps, *live(q), rate_bound, 0.25 * step), q0,
               Activation("one_sided", 0.2), bands=1)
