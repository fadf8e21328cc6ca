"""Rows at configurations between the trajectory points (the plan of :mod:`.between`): the
tool's wire (and, where it engages, the loop interior) against the target (``gouge``) and W
(``free_workpiece``), and the robot's spheres where the arm swings. Each row is a function of the four points of its stencil, through the
stencil weights too (they depend on the step lengths)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..hard import FAIL_TOL
from ...core.trajectory import FREE
from .between import stencil_residual, stencils
from .collision import sphere_rows
from .figures import SPHERE_FIGURES


def figure_points(model, start):
    """The trajectory point a between-point figure counts at: its interval's start, but the step
    from a retract onto free motion belongs to the free run (the rebuild plans it again)."""
    seg = model.layout.segment
    return np.where((seg[start] != FREE) & (seg[start + 1] == FREE), start + 1, start)


def _wire_distances(model, data, qb, poses, engaged, fig):
    """Distances r (M, S') of the wire samples (then the loop interior's) at configurations qb
    (M, nq) to the target where the interval engages, else to W, and their gradients g (M, S', 3)."""
    cell, tool = model.cell, model.tool
    nw, M = len(model.P_coll), len(qb)
    # exact only where a row may be active (the wire within its margin, as at the points); the
    # figures' least clearances a little farther
    wide = model.between_reach
    cut = np.repeat(np.where(engaged, model.exact_reach(model.gouge_lambda), model.exact_reach(model.free_margin)),
                    nw) if fig is None else wide
    X = cell.tool_positions(qb, tool, model.P_coll, poses=poses)              # (M, nw, 3)
    dT, dW, gT, gW, _ = model.clay.query(X.reshape(-1, 3), cut, key="between")
    r = np.where(engaged[:, None], dT.reshape(M, nw), dW.reshape(M, nw)) - model.wire_radius
    g = np.where(engaged[:, None, None], gT.reshape(M, nw, 3), gW.reshape(M, nw, 3))
    if len(model.P_in):
        # the loop interior sweeps clay only where the tool engages, as at the points
        e = np.flatnonzero(engaged)
        Xi = cell.tool_positions(qb[e], tool, model.P_in, poses=poses[e])
        cut_i = model.exact_reach(model.gouge_lambda, wire=False) if fig is None else wide
        dTi, _, gi, _, _ = model.clay.query(Xi.reshape(-1, 3), cut_i, key="between_interior")
        ri = np.full((M, len(model.P_in)), np.inf)
        ri[e] = dTi.reshape(len(e), -1)
        gin = np.zeros((M, len(model.P_in), 3))
        gin[e] = gi.reshape(len(e), -1, 3)
        r, g = np.concatenate([r, ri], axis=1), np.concatenate([g, gin], axis=1)
    return r, g


@dataclass(frozen=True)
class BetweenClearance:
    """``gouge``, ``free_workpiece`` and the robot's sphere classes at the configurations of the
    model's :class:`~.between.BetweenPlan`."""

    weight: float

    def add(self, model, data, asm, fig):
        cell, tool, nq, D = model.cell, model.tool, model.nq, data.derivatives
        seg, q = model.layout.segment, data.q
        start, idx, coef, dcoef, values = stencils(model, q, D, model.require_plan().stencil_plan)
        qb = np.einsum("mk,mkj->mj", coef, values)
        poses = cell.tool_poses(qb, tool, data=data.cell_data)
        # an interval whose either end engages is checked against the target: the step from
        # free motion onto an approach ends in the clay
        engaged = (seg[start] != FREE) | (seg[start + 1] != FREE)
        r, g = _wire_distances(model, data, qb, poses, engaged, fig)
        lam_g, lam_f = model.gouge_lambda, model.free_margin
        lam = np.where(engaged, lam_g, lam_f)
        m_, s_ = np.nonzero(r < lam[:, None] + model.band)
        at = figure_points(model, start)
        if fig is not None:
            least = r.min(axis=1)
            hard = np.where(engaged, -model.p["gouge_tolerance_m"], 0.0)
            fig.between_failing = np.unique(start[least < hard - FAIL_TOL])
            fig.put("gouge_between_m", least[engaged], at[engaged])
            fig.put("free_tool_workpiece_between_m", least[~engaged], at[~engaged])
        P = np.concatenate([model.P_coll, model.P_in])
        stencil = (idx, coef, dcoef, values)
        for name, sel, lam_k in (("gouge", engaged[m_], lam_g), ("free_workpiece", ~engaged[m_], lam_f)):
            mm, ss = m_[sel], s_[sel]
            G = None
            if D and len(mm):
                rows, inv = np.unique(mm, return_inverse=True)
                pose_a, Jt = cell.tool_jacobians(qb[rows], tool, data=data.cell_data)
                _, JX = cell.tool_points(qb[rows], tool, P, tcp=(pose_a, Jt))  # (R, S, 3, nq)
                G = np.einsum("mx,mxn->mn", g[mm, ss], JX[inv.ravel(), ss])     # d r / d q_between
            asm.add(name, self.weight, stencil_residual(r[mm, ss], mm, G, stencil, nq), model.one_sided(lam_k), D)
        self._spheres(model, data, asm, fig, qb, start, at, stencil)

    def _spheres(self, model, data, asm, fig, qb, start, at, stencil):
        """The robot's spheres off the cuts (free motion, approach and retract) and on a cut's
        steps that swing the arm (the plan's ``spheres``): a step that swings a link through
        another (or the table) between two clear points is seen only here; a cut's other steps
        (a millimetre or so of tool travel) move the arm too little to matter."""
        D = data.derivatives
        fm = np.flatnonzero(model.plan.spheres)
        if not len(fm):
            return
        lam_c = model.p["clearance_margin_m"]
        below = lam_c + model.band
        rows = sphere_rows(model, data.cell_data, qb[fm], None, False, below, least=fig is not None,
                           key="between_spheres")
        # derivatives only at the configurations with a row (few: most are far from everything)
        live = np.unique(np.concatenate([v[0] for v in rows.values()]))
        grads = sphere_rows(model, data.cell_data, qb[fm[live]], None, True, below, key="between_spheres_live") \
            if D and len(live) else None
        for name, (c_, r_, _, low) in rows.items():
            G = None
            if grads is not None:
                c_, r_, G, _ = grads[name]
                c_ = live[c_]
            asm.add(name, self.weight, stencil_residual(r_, fm[c_], G, stencil, model.nq), model.one_sided(lam_c), D)
            if fig is not None:
                fig.put(SPHERE_FIGURES[name][1], low, at[fm])
                fig.between_failing = np.union1d(fig.between_failing, start[fm[low < -FAIL_TOL]])
