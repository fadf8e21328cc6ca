"""The joint curve between waypoints (sculpt.core.joint_path): what retime follows and optimise checks."""

import numpy as np
import pytest
from scipy.interpolate import PPoly

from sculpt.core.joint_path import chord_steps, polynomial_coefficients, stencils
from sculpt.retime import JointPath


def wavy(n=9, nq=4, seed=0):
    rng = np.random.default_rng(seed)
    return np.cumsum(rng.normal(size=(n, nq)) * rng.uniform(0.05, 2.0, size=(n, 1)), axis=0)


def curve(q):
    return PPoly(polynomial_coefficients(q), np.r_[0.0, np.cumsum(chord_steps(q))])


def test_curve_passes_through_waypoints_and_is_c2():
    q = wavy()
    c = curve(q)
    s = c.x
    np.testing.assert_allclose(c(s), q, atol=1e-12)
    for k in (1, 2):
        d = c.derivative(k)
        np.testing.assert_allclose(d(s[1:-1] - 1e-10), d(s[1:-1] + 1e-10), atol=1e-6)


def test_two_waypoints_are_a_straight_line():
    q = np.array([[0.0, 1.0, 2.0], [0.3, -0.2, 2.5]])
    c = curve(q)
    s = np.linspace(0.0, c.x[-1], 11)
    np.testing.assert_allclose(c(s), q[0] + (s / c.x[-1])[:, None] * (q[1] - q[0]), atol=1e-14)


def test_collinear_uneven_waypoints_move_at_unit_speed_without_overshoot():
    # over the chord length, waypoints on a line give q(s) = q_0 + s u exactly, however uneven
    u = np.array([1.0, 2.0, -2.0]) / 3.0
    s_way = np.cumsum([0.0, 1e-4, 5e-4, 0.03, 0.031, 0.2, 0.2001])
    q = s_way[:, None] * u
    c = curve(q)
    s = np.linspace(0.0, s_way[-1], 400)
    np.testing.assert_allclose(c(s), s[:, None] * u, atol=1e-12)


def test_stencils_are_the_curve():
    q = wavy(12)
    first, last = 3, 10
    f = np.array([0.25, 0.5, 0.8])
    start, idx, coef = stencils(q, first, last, f)
    assert idx.min() >= first and idx.max() <= last
    np.testing.assert_allclose(coef.sum(axis=1), 1.0, atol=1e-12)
    c = curve(q[first: last + 1])
    h = chord_steps(q)
    s = c.x[start - first] + np.tile(f, last - first) * h[start]
    np.testing.assert_allclose(np.einsum("mk,mkj->mj", coef, q[idx]), c(s), atol=1e-12)


def test_joint_path_is_the_shared_curve():
    q = wavy(7, nq=6)
    p = JointPath(q)
    s = np.linspace(0.0, p.length, 50)
    np.testing.assert_allclose(p(s), curve(q)(s), atol=1e-12)
    assert p.length == pytest.approx(chord_steps(q).sum())
