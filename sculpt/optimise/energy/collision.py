"""The clearance terms at the trajectory points (P_lambda of eq. 5): the robot's spheres against
each other, the obstacles O and the workpiece W; the tool's samples against O, against W in free
motion and against the target T where it engages (the gouge); the wire while the table turns.

Every term adds its rows below its margin (plus the penalty band) to the assembly, with their
q-Jacobians, and its least clearances to the figures.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ...robot.collision import self_clearances
from ...robot.model import Kinematics
from ...robot.primitives import primitive_distance
from .. import terms
from ..residuals import Residual
from ...core.trajectory import FREE, turn_configurations
from .figures import SPHERE_FIGURES
from .patch_geometry import EXACT_SLACK_M

#: the least tool-obstacle clearance a figure reports (m): farther is as good as clear
TOOL_OBSTACLE_FIGURE_CAP_M = 1.0


def workpiece_point_jacobians(model, kin, t: np.ndarray, P: np.ndarray) -> np.ndarray:
    """World velocity Jacobians (R, 3, nq) of world points P (R, 3) carried by the workpiece at
    configurations t (R,) of ``kin``: only the rows a term uses (for every tool sample of every
    point it would be a (T, S, 3, nq) array, tens of MB, for a few hundred rows)."""
    return model.cell.point_jacobian_world(Kinematics(None, kin.J[t]), model.cell.workpiece_joint, P[:, None])[:, 0]


def below_rows(model, D: bool, d, sel, lam, grad, J, t) -> Residual:
    """Residual of the rows ``sel`` of d whose value lies below lam (+ the penalty band), with their
    q-Jacobians grad . J (zeros without derivatives ``D``), at trajectory points t."""
    k = sel[d[sel] < lam + model.band]
    dq = np.einsum("mx,mxn->mn", grad[k], J[k]) if D else np.zeros((len(k), model.nq))
    return Residual(d[k, None], t[k, None], dq[:, None, None, :])


def _kinematics_of(model, cell_data, Q, D):
    cell = model.cell
    kin = cell.forward(Q, cell_data, jacobians=D)
    if D:
        C, radii, _, JC = cell.spheres(Q, tool=model.tool, kin=kin)
    else:
        (C, radii, _), JC = cell.sphere_centres(None, model.tool, kin=kin), None
    return kin, C, radii, JC, cell.world_to_workpiece(None, kin=kin)


def _self_rows(model, kin, C, radii, JC, D, below, least):
    cell = model.cell
    i, j = model.pairs[:, 0], model.pairs[:, 1]
    (t_, k_, gap), (tl, la, lb, dl, pa, pb, nl), low = self_clearances(
        cell.collision, kin.oMi, C, radii, model.sphere_link, model.pairs, model.sphere_prim, below, least=least)
    dq = None
    if D:
        kl = Kinematics(None, kin.J[tl])
        dq = np.concatenate([
            terms.sphere_pairs(C[t_, i[k_]], C[t_, j[k_]], radii[i[k_]], radii[j[k_]],
                               JC[t_, i[k_]], JC[t_, j[k_]], t_).J[:, 0, 0, :],
            terms.link_pairs(dl, nl, cell.point_jacobian_world(kl, la[:, None], pa[:, None])[:, 0],
                             cell.point_jacobian_world(kl, lb[:, None], pb[:, None])[:, 0], tl).J[:, 0, 0, :]])
    return np.concatenate([t_, tl]), np.concatenate([gap, dl]), dq, low


def _obstacle_rows(model, C, radii, JC, D, below, least, tK):
    M, K = C.shape[:2]
    Dob, Gob = primitive_distance(model.obstacles, C.reshape(-1, 3), model.cutoff + radii.max(), gradient=D)
    Dob = Dob - radii[np.tile(np.arange(K), M)][:, None]
    for o, ob in enumerate(model.obstacles):
        if ob.exclude_links:
            Dob[np.isin(np.tile(model.sphere_link, M), ob.exclude_links), o] = np.inf
    k_all, o_all = np.nonzero(Dob < below)
    dq = np.einsum("mx,mxn->mn", Gob[k_all, o_all], JC.reshape(M * K, 3, model.nq)[k_all]) if D else None
    low = None
    if least:
        low = np.full(M, np.inf)
        np.minimum.at(low, tK, Dob.min(axis=1))
    return tK[k_all], Dob[k_all, o_all], dq, low


def _workpiece_rows(model, kin, C, radii, JC, W, D, below, least, tK, key):
    M, K = C.shape[:2]
    # spheres in the workpiece frame, Jacobians relative to the workpiece
    Wi = np.linalg.inv(W)
    Cw = np.matmul(C, Wi[:, :3, :3].transpose(0, 2, 1)) + Wi[:, None, :3, 3]
    _, dW, _, g, _ = model.clay.query(Cw.reshape(-1, 3), model.cutoff + np.tile(radii, M), key=key)
    dW = dW - np.tile(radii, M)
    kk = np.flatnonzero(dW < below)
    dq = None
    if D:
        t_, k_ = np.divmod(kk, K)
        Jwp = workpiece_point_jacobians(model, kin, t_, C[t_, k_])
        # d(Cw) = R_W^T (JC - Jwp) dq, so d d_W = (R_W g) . (JC - Jwp) dq
        gw = np.einsum("mij,mj->mi", W[t_, :3, :3], g[kk])
        dq = np.einsum("mx,mxn->mn", gw, JC[t_, k_] - Jwp)
    low = None
    if least:
        low = np.full(M, np.inf)
        np.minimum.at(low, tK, dW)
    return tK[kk], dW[kk], dq, low


def sphere_rows(model, cell_data, Q: np.ndarray, kinematics, D: bool, below: float, least: bool = False,
                key: str = "spheres") -> dict:
    """The robot's spheres at configurations Q (M, nq) against each other, the obstacles and the
    workpiece W: per class (``self``, ``obstacles``, ``robot_workpiece``) the rows whose
    clearance is below ``below`` (m): (configuration (R,), clearance (R,), its gradient by the
    configuration's joints (R, nq) when ``D``, else None) and, with ``least``, the least
    clearance of each configuration (M,) (exact where below ``below``; else None).

    ``kinematics``: (kin, C, radii, JC, W) of Q when the caller has them, else None (computed
    with ``cell_data``); ``key`` names the workpiece query's cache (:meth:`.geometry.Clay.query`)."""
    kin, C, radii, JC, W = _kinematics_of(model, cell_data, Q, D) if kinematics is None else kinematics
    tK = np.repeat(np.arange(len(Q)), C.shape[1])
    out = {}
    if len(model.pairs[:, 0]):
        out["self"] = _self_rows(model, kin, C, radii, JC, D, below, least)
    if model.obstacles:
        out["obstacles"] = _obstacle_rows(model, C, radii, JC, D, below, least, tK)
    out["robot_workpiece"] = _workpiece_rows(model, kin, C, radii, JC, W, D, below, least, tK, key)
    return out


@dataclass(frozen=True)
class RobotSpheres:
    """``self``, ``obstacles``, ``robot_workpiece``: the robot's spheres at every point, P_lambda
    below ``clearance_margin_m``."""

    weight: float
    margin: float

    def add(self, model, data, asm, fig):
        D, q = data.derivatives, data.q
        rows = sphere_rows(model, data.cell_data, q, (data.kin, data.C, data.radii, data.JC, data.W), D,
                           self.margin + model.band, least=fig is not None)
        for name, (at, r, dq, least) in rows.items():
            asm.add(name, self.weight, Residual(r[:, None], at[:, None], dq[:, None, None, :] if D else None),
                    model.one_sided(self.margin), D)
            if fig is not None:
                fig.put(SPHERE_FIGURES[name][0], least, np.arange(model.T))


@dataclass(frozen=True)
class ToolObstacles:
    """``tool_obstacles``: the tool's samples against the obstacles O at every point."""

    weight: float
    margin: float

    def add(self, model, data, asm, fig):
        D, nq, T = data.derivatives, model.nq, model.T
        X, W, S = data.X, data.W, data.X.shape[1]
        tS = np.repeat(np.arange(T), S)
        # per trajectory point, a sphere bounds the tool samples: exact distances only where it is near
        centre = X.mean(axis=1)
        reach = np.linalg.norm(X - centre[:, None], axis=2).max(axis=1)
        Xw = np.matmul(X, W[:, :3, :3].transpose(0, 2, 1)) + W[:, None, :3, 3]
        cw = np.einsum("tij,tj->ti", W[:, :3, :3], centre) + W[:, :3, 3]
        near_t = (primitive_distance(model.obstacles, cw)[0].min(axis=1) - reach) < model.cutoff
        Dob = np.full((T * S, len(model.obstacles)), np.inf)
        Gob = np.zeros((T * S, len(model.obstacles), 3)) if D else None
        if near_t.any():
            rows = (np.flatnonzero(near_t)[:, None] * S + np.arange(S)).ravel()
            Dob[rows], G_ = primitive_distance(model.obstacles, Xw.reshape(-1, 3)[rows], model.cutoff, gradient=D)
            if D:
                Gob[rows] = G_
        Dob = Dob - model.wire_radius
        k_all, o_all = np.nonzero(Dob < self.margin + model.band)
        d = Dob[k_all, o_all]
        if D and len(d):
            # world velocity of a workpiece-frame point's world image: R_W JX + (what the workpiece does)
            t_, s_ = np.divmod(k_all, S)
            Jwp = workpiece_point_jacobians(model, data.kin, t_, Xw[t_, s_])
            gk = Gob[k_all, o_all]
            gwp = np.einsum("mji,mj->mi", W[t_, :3, :3], gk)
            dq = np.einsum("mx,mxn->mn", gwp, data.JX[t_, s_]) + np.einsum("mx,mxn->mn", gk, Jwp)
        else:
            dq = np.zeros((len(d), nq))
        asm.add("tool_obstacles", self.weight,
                Residual(d[:, None], tS[k_all, None], dq[:, None, None, :]), model.one_sided(self.margin), D)
        if fig is not None:
            fig.put("tool_obstacle_m", np.minimum(Dob.min(axis=1), TOOL_OBSTACLE_FIGURE_CAP_M), tS)


def tool_distances(model, data):
    """(d_T, d_W, grad d_T, grad d_W) of the tool's samples (T S,) at the q of ``data``, computed
    once per evaluation (the gouge, free-motion and secondary terms share them)."""
    if "tool" in data.shared:
        return data.shared["tool"]
    T, S = data.X.shape[:2]
    free = model.layout.segment[np.repeat(np.arange(T), S)] == FREE
    reach_sec = max(model.p["orthogonal_tolerance_m"] + model.p["orthogonal_tau_m"],
                    model.p["smooth_tolerance_m"] + model.p["smooth_tau_m"])
    if data.figures:
        need = max(model.cutoff, reach_sec)   # the figures' least clearances
    else:
        # exact only where a row may be active: the wire within its margin of W (free motion) or
        # of T (engaged), and the secondary terms' samples within their tolerance and width;
        # the rest keep a lower bound past that, and the clay's cache skips them while they
        # stay clear by more than they moved (most of the loop, most of the time)
        need = np.where(free, model.exact_reach(model.free_margin), model.exact_reach(model.gouge_lambda)).reshape(T, S)
        need[:, model.secondary] = np.maximum(need[:, model.secondary], reach_sec)
        need = need.reshape(-1)
    dT, dW, g, gW, _ = model.clay.query(data.X.reshape(-1, 3), need, key="tool")
    data.shared["tool"] = (dT, dW, g, gW)
    return data.shared["tool"]


@dataclass(frozen=True)
class ToolWorkpiece:
    """``free_workpiece``: the wire's surface against W in free motion; ``gouge``: against the
    target T where the tool engages, the wire's samples and the loop interior's."""

    weight: float

    def add(self, model, data, asm, fig):
        D, nq, T = data.derivatives, model.nq, model.T
        S = data.X.shape[1]
        tS = np.repeat(np.arange(T), S)
        free = model.layout.segment[tS] == FREE
        JXf = data.JX.reshape(T * S, 3, nq) if D else None
        dT, dW, g, gW = tool_distances(model, data)
        lam_f, lam_g = model.free_margin, model.gouge_lambda
        dWw = dW - model.wire_radius              # in free motion too, the wire's surface must clear W
        asm.add("free_workpiece", self.weight, below_rows(model, D, dWw, np.flatnonzero(free), lam_f, gW, JXf, tS),
                model.one_sided(lam_f), D)
        eng = np.flatnonzero(~free)
        dTw = dT - model.wire_radius              # the wire's surface, not its centre line, cuts the clay
        asm.add("gouge", self.weight, below_rows(model, D, dTw, eng, lam_g, g, JXf, tS), model.one_sided(lam_g), D)
        # the region the loop encloses cuts too: its points must stay out of the target
        te = model.engaged_points
        if len(model.P_in) and len(te):
            M = len(model.P_in)
            dTi, _, gi, _, _ = model.clay.query(data.Xi[te].reshape(-1, 3), max(model.band, 0.0) + EXACT_SLACK_M,
                                                key="interior")
            ti = np.repeat(te, M)
            JXi_ = data.JXi[te].reshape(-1, 3, nq) if D else None
            asm.add("gouge", self.weight, below_rows(model, D, dTi, np.arange(len(dTi)), lam_g, gi, JXi_, ti),
                    model.one_sided(lam_g), D)
            if fig is not None:
                fig.put("gouge_m", dTi, ti)
        if fig is not None:
            fig.put("free_tool_workpiece_m", dWw[free], tS[free])
            fig.put("gouge_m", dTw[eng], tS[eng])


@dataclass(frozen=True)
class TableTurns:
    """``free_workpiece`` while the table turns at a stop, the arm at the stop's configuration:
    the wire and the handle's spheres (``model.P_turn``, ``model.turn_radius``) as in free motion
    against W; the table column is the turn's (fixed by the model: the stop's own angle is only
    planned)."""

    weight: float

    def add(self, model, data, asm, fig):
        D, q, nq, cell = data.derivatives, data.q, model.nq, model.cell
        Q, tq = turn_configurations(q, model.turns)
        if D:
            Xt, JXt = cell.tool_points(Q, model.tool, model.P_turn, data=data.cell_data)
            JXt[..., -1] = 0.0
            JXt = JXt.reshape(-1, 3, nq)
        else:
            Xt, JXt = cell.tool_positions(Q, model.tool, model.P_turn, data=data.cell_data), None
        # a handle sphere's distance is exact as far out as a wire sample's, past its radius
        radius = np.tile(model.turn_radius, len(Q))
        _, dWt, _, gWt, _ = model.clay.query(Xt.reshape(-1, 3), model.cutoff + radius, key="turns")
        dWt = dWt - radius
        tt = np.repeat(tq, Xt.shape[1])
        lam_f = model.free_margin
        asm.add("free_workpiece", self.weight, below_rows(model, D, dWt, np.arange(len(dWt)), lam_f, gWt, JXt, tt),
                model.one_sided(lam_f), D)
        if fig is not None:
            # the verdict: the turns between the table angles q has now (the energy: the fixed ones)
            now = [(t, float(q[a, -1]), float(q[b, -1])) for t, a, b in model.turn_rows]
            if now != model.turns:
                Qn, tn = turn_configurations(q, now)
                Xn = cell.tool_positions(Qn, model.tool, model.P_turn, data=data.cell_data)
                radius = np.tile(model.turn_radius, len(Qn))
                dWt = model.clay.query(Xn.reshape(-1, 3), model.cutoff + radius)[1] - radius
                tt = np.repeat(tn, Xn.shape[1])
            fig.put("turn_tool_workpiece_m", dWt, tt)
