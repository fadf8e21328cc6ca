"""Scalar penalties (activations) of Section 5, vectorised.

Every function takes an array ``d`` and returns ``(value, first, second)``:
the penalty and its first and second derivative with respect to ``d``, all of
the shape of ``d``.

- :func:`smooth_step` -- H_tau of eq. 4, a quadratic near zero that turns into
  the constant 1 over a transition of width tau; used on (unsigned) distances
  of target samples to the swept tool surface so uncuttable regions saturate.
- :func:`inverted_step` -- H*_{a,tau}(d) = 1 - H_tau(d - a) (Section 5.2,
  eq. 6 and 7): 1 up to a tolerance a, falling to 0 at a + tau; a weight for
  "this point is in or near the clay".
- :func:`one_sided` -- P_lambda of eq. 5: (d - lambda)^2 below lambda, 0 above.
- :func:`quadratic` -- d^2.

H_tau is defined on d >= 0 by eq. 4; for d < 0 we extend it evenly (H(-d) =
H(d)) so that it stays C^1 at 0 and the saturation holds on both sides. Where
it is used on a distance that is the norm of a residual vector (surface
matching), :func:`smooth_step_of_norm` gives value, gradient and Hessian in
the residual space directly; that form is smooth at r = 0.
"""

from __future__ import annotations

import numpy as np

from ..core.smooth import smooth_step  # noqa: F401  (H_tau, one of the activations)


def inverted_step(d, a: float, tau: float):
    """H*_{a,tau}(d) = 1 - H_tau(d - a) for d >= a, and 1 below a (eqs. 6, 7).

    The even extension of H_tau is not wanted here: a point deep inside the
    clay (d << a) is as relevant as one at the surface, so the weight stays 1.
    """
    d = np.asarray(d, dtype=np.float64)
    e = np.maximum(d - a, 0.0)
    v, d1, d2 = smooth_step(e, tau)
    above = d > a
    return 1.0 - v, np.where(above, -d1, 0.0), np.where(above, -d2, 0.0)


def one_sided(d, lam: float):
    """P_lambda(d) of eq. 5: (d - lambda)^2 for d < lambda, else 0 (lambda in m or rad)."""
    d = np.asarray(d, dtype=np.float64)
    e = np.minimum(d - lam, 0.0)
    act = d < lam
    return e * e, 2.0 * e, np.where(act, 2.0, 0.0)


def quadratic(d):
    """d^2 with derivatives 2 d and 2."""
    d = np.asarray(d, dtype=np.float64)
    return d * d, 2.0 * d, np.full_like(d, 2.0)


def smooth_step_of_norm(r, tau: float, psd: bool = True):
    """H_tau(|r|) for residual vectors r (..., m): value (...), gradient (..., m), Hessian (..., m, m).

    With d = |r| and x = d / tau < 1: H = 3 x^2 - 2 x^3, grad = (6 / tau^2 - 6 d / tau^3) r,
    Hessian = (6 / tau^2 - 6 d / tau^3) I - (6 / (tau^3 d)) r r^T (smooth at r = 0, where it is
    6 / tau^2 I). With ``psd`` the Hessian is replaced by c I with c = H'(d) / d = 6 / tau^2 - 6 d / tau^3
    (0 beyond tau): the iteratively-reweighted-least-squares model, positive semi-definite and, since
    c >= H''(d), a majoriser of H_tau(|r|), so Newton steps on it do not overshoot the inflection at
    d = tau / 2 where the exact radial curvature vanishes.
    """
    r = np.asarray(r, dtype=np.float64)
    m = r.shape[-1]
    d = np.linalg.norm(r, axis=-1)
    x = d / tau
    inside = x < 1.0
    v = np.where(inside, 3.0 * x**2 - 2.0 * x**3, 1.0)
    c = np.where(inside, 6.0 / tau**2 - 6.0 * d / tau**3, 0.0)      # H'(d) / d
    g = c[..., None] * r
    rhat = r / np.where(d > 0, d, 1.0)[..., None]
    eye = np.eye(m)
    if psd:
        return v, g, c[..., None, None] * eye
    radial = np.where(inside, 6.0 / tau**2 - 12.0 * d / tau**3, 0.0)  # H''(d)
    outer = rhat[..., :, None] * rhat[..., None, :]
    H = c[..., None, None] * (eye - outer) + radial[..., None, None] * outer
    return v, g, H
