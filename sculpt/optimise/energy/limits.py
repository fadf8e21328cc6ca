"""Joint limits (P_lambda of eq. 5 on q): at the points, and on the joint curve between them where
retime checks it. The limits themselves are box bounds the solver keeps by projection
(:func:`..solver.newton`); these penalties keep the margin inside them, and the curve between
the points."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .. import terms
from ..joint_curve import joint_curvature_per_length, joint_rate_per_length
from ..residuals import Activation
from .between import stencil_residual, stencils
from .between_rows import figure_points


@dataclass(frozen=True)
class JointLimits:
    """``limits`` at every point: each joint's distance to its nearer limit, below ``margin`` (rad)."""

    weight: float
    margin: float

    def add(self, model, data, asm, fig):
        res = terms.joint_limits(data.q, model.cell.lower, model.cell.upper)
        asm.add("limits", self.weight, res.select(res.r[:, 0] < self.margin), Activation("one_sided", self.margin),
                data.derivatives)
        if fig is not None:
            fig.put("joint_limit_margin_rad", res.r[:, 0], res.idx[:, 0])


@dataclass(frozen=True)
class LimitsBetween:
    """``limits`` on the joint curve between points, where retime checks it (``LIMIT_CHECK_POINTS``
    per interval): retime follows this curve, except that a joint whose curve leaves its limits is
    interpolated monotonically instead, a motion no check here sees. Only the configurations near
    a limit get derivatives."""

    weight: float
    margin: float

    def add(self, model, data, asm, fig):
        plan = model.limit_plan
        start = plan[0]
        if not len(start):
            return
        nq, D, q = model.nq, data.derivatives, data.q
        _, idx, coef, _, values = stencils(model, q, False, plan)
        qb = np.einsum("mk,mkj->mj", coef, values)
        lower, upper = model.cell.lower, model.cell.upper
        fin = np.isfinite(lower) & np.isfinite(upper)
        margin = np.minimum(qb[:, fin] - lower[fin], upper[fin] - qb[:, fin]).min(axis=1) \
            if fin.any() else np.full(len(qb), np.inf)
        near = np.flatnonzero(margin < self.margin)          # rows for these configurations only
        res = terms.joint_limits(qb[near], lower, upper)
        k = np.flatnonzero(res.r[:, 0] < self.margin)
        m = res.idx[k, 0]
        if D and len(k):
            sub = tuple(a[near] for a in plan)
            stencil = stencils(model, q, True, sub)[1:]
            rows = stencil_residual(res.r[k, 0], m, res.J[k, 0, 0, :], stencil, nq)
        else:
            rows = stencil_residual(res.r[k, 0], near[m], None, (idx, coef, None, values), nq)
        asm.add("limits", self.weight, rows, Activation("one_sided", self.margin), D)
        if fig is not None:
            fig.put("joint_limit_margin_between_rad", margin, figure_points(model, start))


@dataclass(frozen=True)
class CutTiming:
    """``cut_timing``: P_lambda on how far the joint curve bends and runs per metre of tool travel
    on the cuts, against what the joint acceleration and speed limits allow at the cut-speed
    window's lower bound (:meth:`..patch_geometry.PatchGeometry._cut_timing` says where and why).
    A row is ``1 - |x| / bound``, ``x`` a joint's q''(s) at a point or q'(s) over a step, s the
    tool's own travel relative to the workpiece (its points may slide along the cut, away from
    the plan's spacing, and bunched points are a joint curve the tool cannot run at speed); it
    enters below ``margin``: the fraction of the bound kept clear, since retime plans below the
    limits and follows a C2 curve between the points, which bends more there than the
    differences over the points say."""

    weight: float
    margin: float

    def add(self, model, data, asm, fig):
        q, D = data.q, data.derivatives
        act = Activation("one_sided", self.margin)
        p, Jv = data.pose[:, :3, 3], (data.Jt[:, :3] if D else None)
        if len(model.timing_points):
            res = joint_curvature_per_length(q, model.timing_points, p, Jv, model.curvature_per_length,
                                                   model.timing_points_floor_m)
            asm.add("cut_timing", self.weight, res.select(res.r[:, 0] < self.margin), act, D)
        if len(model.timing_steps):
            res = joint_rate_per_length(q, model.timing_steps, p, Jv, model.rate_per_length,
                                              model.timing_steps_floor_m)
            asm.add("cut_timing", self.weight, res.select(res.r[:, 0] < self.margin), act, D)
        if len(model.timing_between[0]):
            res = between_bend(model, data, p, Jv)
            asm.add("cut_timing", self.weight, res.select(res.r[:, 0] < self.margin), act, D)


def between_bend(model, data, p: np.ndarray, Jv):
    """The cut-timing rows at configurations inside the steps (``model.timing_between``): the
    three-point q''(s) over (start point, configuration on the joint curve, end point), the tool's
    travel between them its own, as a residual of the interval's four stencil points (through the
    stencil weights too)."""
    cell, tool, nq, D, q = model.cell, model.tool, model.nq, data.derivatives, data.q
    start, idx, coef, dcoef, values = stencils(model, q, D, model.timing_between)
    qb = np.einsum("mk,mkj->mj", coef, values)
    if D:
        pose_b, Jt_b = cell.tool_jacobians(qb, tool, data=data.cell_data)
        Js = np.stack([Jv[start], Jt_b[:, :3], Jv[start + 1]], axis=1).reshape(-1, 3, nq)
    else:
        pose_b, Js = cell.tool_poses(qb, tool, data=data.cell_data), None
    M = len(start)
    Qs = np.stack([q[start], qb, q[start + 1]], axis=1).reshape(-1, nq)
    Ps = np.stack([p[start], pose_b[:, :3, 3], p[start + 1]], axis=1).reshape(-1, 3)
    res = joint_curvature_per_length(Qs, 3 * np.arange(M) + 1, Ps, Js, model.curvature_per_length,
                                           model.timing_between_floor_m)
    m = np.repeat(np.arange(M), nq)
    out = stencil_residual(res.r[:, 0], m, res.J[:, 1, 0] if D else None, (idx, coef, dcoef, values), nq)
    if D:
        # the stencil's second and third points are the interval's ends
        out.J[:, 1, 0] += res.J[:, 0, 0]
        out.J[:, 2, 0] += res.J[:, 2, 0]
    return out
