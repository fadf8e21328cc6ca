"""H_tau of eq. 4: the smooth step the surface-matching activation and the clay's stock ramp share."""

from __future__ import annotations

import numpy as np


def smooth_step(d, tau: float):
    """H_tau(d) of eq. 4 (evenly extended to d < 0); tau > 0 (m)."""
    d = np.asarray(d, dtype=np.float64)
    x = np.abs(d) / tau
    inside = x < 1.0
    s = np.sign(d)
    v = np.where(inside, 3.0 * x**2 - 2.0 * x**3, 1.0)
    d1 = np.where(inside, s * (6.0 * x - 6.0 * x**2) / tau, 0.0)
    d2 = np.where(inside, (6.0 - 12.0 * x) / tau**2, 0.0)
    return v, d1, d2
