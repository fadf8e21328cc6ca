"""The secondary terms E_sec: orthogonality (eq. 6) and smoothness (eq. 7) of the tool against
the clay, the joint step (eqs. 8, 9) and its bound where the tool engages (``interpolation``),
the tool step (eq. 10), the regularisation (eq. 11) and the turntable held within a cut.

The terms on tool samples use an evenly spread subset of them (``secondary_samples``), their
weights divided by its size."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .. import activations as act
from .. import terms
from ..residuals import QUADRATIC, Activation
from .collision import tool_distances


def secondary_samples(model, data):
    """(Xs (T, S', 3), JXs (T, S', 3, nq), or zero-width without derivatives): the subset of the
    tool samples the secondary terms use, taken once per evaluation."""
    if "secondary" not in data.shared:
        Xs = data.X[:, model.secondary]
        # value only: zero-width Jacobians cost nothing
        JXs = data.JX[:, model.secondary] if data.derivatives else np.zeros(Xs.shape + (0,))
        data.shared["secondary"] = Xs, JXs
    return data.shared["secondary"]


def _subset_distance(model, data, which: int):
    """d_T (which 0) or d_W (which 1) of the secondary samples (T, S')."""
    d = tool_distances(model, data)[which]
    return d.reshape(model.T, -1)[:, model.secondary]


# Both weigh a point's samples by their nearness to the clay (the inverted smooth step): the
# points with no sample near it (most of free motion) have no row to compute.
@dataclass(frozen=True)
class Orthogonal:
    """``orthogonal``: l sin^4 of the tool against the workpiece W near it (eq. 6), at ``rows``."""

    weight: float
    rows: np.ndarray
    tolerance: float
    tau: float

    def add(self, model, data, asm, fig):
        D, T = data.derivatives, model.T
        Xs, JXs = secondary_samples(model, data)
        rel = act.inverted_step(_subset_distance(model, data, 1)[self.rows], self.tolerance, self.tau)[0]
        live = (rel > 0).any(axis=1)
        Jw = data.Jt[:, 3:] if D else np.zeros((T, 3, 0))
        res = terms.orthogonal(Xs, JXs, data.pose[:, :3, :3], Jw, self.rows[live], rel[live])
        asm.add("orthogonal", self.weight, res.select(res.w > 0), QUADRATIC, D)


@dataclass(frozen=True)
class Smooth:
    """``smooth``: l alpha^2 of the tool samples near the target T (eq. 7), at ``rows``."""

    weight: float
    rows: np.ndarray
    tolerance: float
    tau: float

    def add(self, model, data, asm, fig):
        Xs, JXs = secondary_samples(model, data)
        rel = act.inverted_step(_subset_distance(model, data, 0)[self.rows], self.tolerance, self.tau)[0]
        live = (rel > 0).any(axis=1)
        res = terms.smoothness(Xs, JXs, self.rows[live], rel[live])
        asm.add("smooth", self.weight, res.select(res.w > 0), QUADRATIC, data.derivatives)


@dataclass(frozen=True)
class JointStep:
    """``joint_step``: (r_k (1 - cos(beta / 2)))^2 over consecutive pairs (eqs. 8, 9); the figures
    get the largest joint step (the table's turn at a stop is no step of the motion)."""

    weight: float

    def add(self, model, data, asm, fig):
        q = data.q
        asm.add("joint_step", self.weight, terms.joint_step(q, model.steps, model.step_radius), QUADRATIC,
                data.derivatives)
        if fig is not None:
            steps = np.abs(np.diff(q, axis=0))
            steps[model.stops - 1, -1] = 0.0
            fig.put("neg_largest_joint_step_rad", -steps.max(axis=1), np.arange(1, model.T))


@dataclass(frozen=True)
class Interpolation:
    """``interpolation``: eq. 8 as a constraint where the tool engages, P_lambda on the tool's
    deviation r_k (1 - cos(beta / 2)) below ``error`` (m): between trajectory points the robot
    interpolates its joints, and a large step swings the tool off the checked poses."""

    weight: float
    error: float

    def add(self, model, data, asm, fig):
        res = terms.joint_step(data.q, model.engaged_steps, model.radius)
        res.r, res.J = -res.r, -res.J
        asm.add("interpolation", self.weight, res.select(res.r[:, 0] < -self.error + model.band),
                model.one_sided(-self.error), data.derivatives)
        if fig is not None:
            fig.put("neg_largest_interpolation_error_m", res.r[:, 0], res.idx[:, 1])


@dataclass(frozen=True)
class ToolStep:
    """``tool_step``: P_{-delta}(-|c_i - c_i-1|) (eq. 10), delta on inter/cut steps and a larger one
    on steps touching free motion; the residual is shifted so that one activation P_0 serves both."""

    weight: float

    def add(self, model, data, asm, fig):
        Xs, JXs = secondary_samples(model, data)
        res = terms.tool_step(Xs, JXs, model.travel_steps)
        res.r = res.r + np.repeat(model.step_delta, Xs.shape[1])[:, None]
        asm.add("tool_step", self.weight, res.select(res.r[:, 0] < 0.0), Activation("one_sided", 0.0),
                data.derivatives)


@dataclass(frozen=True)
class Regularisation:
    """``regularisation``: |c_i - c_i-1|^2 over the travel steps (eq. 11)."""

    weight: float

    def add(self, model, data, asm, fig):
        Xs, JXs = secondary_samples(model, data)
        asm.add("regularisation", self.weight, terms.tool_regularisation(Xs, JXs, model.travel_steps), QUADRATIC,
                data.derivatives)


@dataclass(frozen=True)
class TurntableHold:
    """``turntable_hold``: (theta_i - theta_i-1)^2 within each cut's run."""

    weight: float

    def add(self, model, data, asm, fig):
        asm.add("turntable_hold", self.weight, terms.joint_hold(data.q, model.hold_rows, model.nq - 1), QUADRATIC,
                data.derivatives)
