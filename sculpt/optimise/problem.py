"""The energy E = E_prime + E_constr + E_sec (eq. 3) of one patch's trajectory on a robot cell.

:class:`PatchProblem` wires the terms of :mod:`.terms` to the cell's kinematics
(``sculpt.robot.Cell``: tool pose, tool samples and collision spheres with
their Jacobians relative to the workpiece, turntable included) and to the
distances of :mod:`.geometry`. ``evaluate(q)`` returns an
:class:`~.residuals.Assembly` (energy per term, gradient, banded Gauss-Newton
Hessian) plus the constraint figures of the report.

Terms and where they apply (segment kinds of :mod:`.structure`):

=================  ==============================================  =============================
name               what (equation)                                 points
=================  ==============================================  =============================
pose               phase-1 match of TCP pose to the input (5.1)    cut (inter at a fraction)
match              H_tau of target-sample distance to S_cut (4)    target samples of T*
limits             P_lambda on joint angles (5)                    all, and between them (where
                                                                   retime checks the curve)
self               P_lambda on sphere-pair distances (5)           all, and between them in free motion
obstacles          P_lambda robot spheres vs obstacles O (5)       all, and between them in free motion
robot_workpiece    P_lambda robot spheres vs workpiece W (5)       all, and between them in free motion
tool_obstacles     P_lambda tool samples vs O (5)                  all
free_workpiece     P_lambda tool samples vs W (5)                  free, and between them
gouge              P_lambda tool samples and loop interior vs T (5) inter, cut, and between
                   them on the joint curve (S_cut, S_inter vs T)     them (swept_samples)
orthogonal         l sin^4 H*(d_W) (6)                             interior inter/cut
smooth             l alpha^2 H*(d_T) (7)                           interior points
joint_step         (r_k (1 - cos(beta / 2)))^2 (8, 9)              consecutive pairs
interpolation      P_lambda on r_k (1 - cos(beta / 2)) (8, 5)      consecutive inter/cut pairs
tool_step          P_{-delta}(-|c_i - c_i-1|) (10)                 consecutive pairs
regularisation     |c_i - c_i-1|^2 (11)                            consecutive pairs
turntable_hold     (theta_i - theta_i-1)^2                          within each cut's run
=================  ==============================================  =============================

The joint limits themselves are box bounds the solver keeps by projection
(:func:`.solver.newton`); the ``limits`` penalty keeps the margin inside them and the
curve between the points.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..core.joint_path import LIMIT_CHECK_POINTS, interval_stencils, split_pieces
from ..robot.collision import self_clearances
from ..robot.model import Kinematics
from . import activations as act
from . import free_motion
from . import terms
from ..geometry.clay import Clay
from ..robot.clearance import _wire_points
from ..robot.primitives import primitive_distance
from .swept_surface import SweptSurface
from .residuals import QUADRATIC, Activation, Assembly, Residual
from ..core.trajectory import CUT, FREE, INTER
from .layout import Layout

#: most configurations checked inside one interval between points (plan_between), and in the final check
MAX_BETWEEN = 24
#: the figures of each robot-sphere class: at the points, and between them in free motion
SPHERE_FIGURES = {"self": ("self_m", "self_between_m"),
                  "obstacles": ("robot_obstacle_m", "robot_obstacle_between_m"),
                  "robot_workpiece": ("robot_workpiece_m", "robot_workpiece_between_m")}
VERDICT_BETWEEN = 256
#: largest turn (rad) of an arm joint between two configurations the energy checks in free motion
BETWEEN_JOINT_STEP_RAD = 0.1

CONSTRAINT_TERMS = ("limits", "self", "obstacles", "robot_workpiece", "tool_obstacles", "free_workpiece", "gouge",
                    "interpolation")


@dataclass
class Figures:
    """Constraint figures at one q: least value of each clearance and where it is, and the least
    value at each trajectory point (between-point rows count at their interval's start)."""

    T: int
    values: dict = field(default_factory=dict)   # name -> (least value, trajectory point)
    per_point: dict = field(default_factory=dict)   # name -> (T,) least value at each point
    #: starts of the intervals between points where a between-point check fails its hard limit
    between_failing: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    #: how many of those intervals the energy checked more sparsely (set by the caller's densify)
    densified: int = 0

    def put(self, name: str, d: np.ndarray, t: np.ndarray):
        if len(d) == 0:
            return
        k = int(np.argmin(d))
        old = self.values.get(name)
        if old is None or d[k] < old[0]:
            self.values[name] = (float(d[k]), int(t[k]))
        np.minimum.at(self.per_point.setdefault(name, np.full(self.T, np.inf)), t, d)


def _intervals(pieces) -> tuple:
    """(start, first, last) (M,) int of every interval [start, start + 1] of the pieces, with the
    end waypoints of its piece."""
    if not pieces:
        return tuple(np.zeros(0, np.int64) for _ in range(3))
    return (np.concatenate([np.arange(pc.first, pc.last) for pc in pieces]),
            np.concatenate([np.full(pc.last - pc.first, pc.first) for pc in pieces]),
            np.concatenate([np.full(pc.last - pc.first, pc.last) for pc in pieces]))


def _stencil_residual(r: np.ndarray, m: np.ndarray, G, stencil, nq: int) -> Residual:
    """Rows r (R,) at configurations between points m (R,) (rows of the stencil plan ``stencil``
    = (idx (M, 4), coef (M, 4), dcoef (M, 4, 3), values (M, 4, nq)) of
    :meth:`PatchProblem.stencils`), with G (R, nq) their gradients by the configuration's joints
    (None: no derivatives), as a residual of the four stencil points, through the weights too
    (they depend on the step lengths)."""
    idx, coef, dcoef, values = stencil
    if G is None or not len(m):
        return Residual(r[:, None], idx[m], np.zeros((len(m), 4, 1, nq)))
    J = coef[m][:, :, None, None] * G[:, None, None, :]
    # through the weights: d q_between / d h_j = sum_k dcoef_kj q_k, h_j = |q_j+1 - q_j|
    qs = values[m]                                                        # (R, 4, nq)
    sj = np.einsum("rn,rkj,rkn->rj", G, dcoef[m], qs)                      # (R, 3)
    du = qs[:, 1:] - qs[:, :-1]
    u = du / np.maximum(np.linalg.norm(du, axis=2, keepdims=True), 1e-300)
    J[:, :3, 0] -= sj[:, :, None] * u
    J[:, 1:, 0] += sj[:, :, None] * u
    return Residual(r[:, None], idx[m], J)


class PatchProblem:
    """Energy of one patch's trajectory.

    Parameters
    ----------
    cell : sculpt.robot.Cell
    tool : sculpt.robot.tool.Tool (one of the cell's)
    layout : structure.Layout of the trajectory
    clay : geometry.Clay (target and current workpiece)
    targets, target_weights : (N, 3) samples of T* and their area weights (sum 1)
    params : the cell's ``optimise`` section (defaults filled)
    q_turns : (T, nq) trajectory whose table angles before and after each stop of the layout are
        the ends of the turn made there: the energy keeps the wire clear of W over those turns
        (fixed, so the term depends on the stop's own configuration only); the figures measure
        the turns between the angles of the q they are taken at. None: no turn term.
    """

    def __init__(self, cell, tool, layout: Layout, clay: Clay, targets: np.ndarray, target_weights: np.ndarray,
                 params: dict, q_turns: np.ndarray | None = None):
        self.cell, self.tool, self.layout, self.clay, self.p = cell, tool, layout, clay, params
        self.targets, self.target_w = np.asarray(targets, float), np.asarray(target_weights, float)
        self.data = cell.make_data()
        self.T, self.nq = layout.T, cell.nq
        n = int(params.get("collision_samples") or tool.n_samples)
        self.P_coll = tool.samples() if n == tool.n_samples else _wire_points(tool, n)
        self.P_wire = _wire_points(tool, int(params["match_wire_points"]))
        spacing = float(params["gouge_interior_spacing_m"])
        self.P_in = tool.loop_interior(spacing) if spacing > 0 else np.zeros((0, 3))
        n_sec = min(int(params["secondary_samples"]), len(self.P_coll))
        self.secondary = np.unique(np.round(np.linspace(0, len(self.P_coll) - 1, n_sec)).astype(np.int64))
        self.wire_radius = 0.5 * tool.wire_diameter
        seg = layout.segment
        runs = []
        for _, a, b in layout.cuts:
            idx = np.arange(a, b)
            runs.append(idx[seg[idx] == CUT])
        self.sweep = SweptSurface(runs, len(self.P_wire))
        # the motion between points: configurations on the joint curve retime will follow
        n_sw = int(params["swept_samples"])
        zeros = np.zeros(layout.T, np.int64)
        curve = [pc for pc in split_pieces(seg, layout.cut_id, zeros, zeros, layout.stop) if pc.last > pc.first]
        self.pieces = curve if n_sw else []
        # where retime checks the curve against the joint limits (a joint leaving them there is
        # interpolated monotonically instead: a motion no other check sees), the limits hold here
        inner = np.linspace(0.0, 1.0, LIMIT_CHECK_POINTS)[1:-1]
        self.limit_plan = tuple(np.repeat(a, len(inner)) for a in _intervals(curve)) \
            + (np.tile(inner, sum(pc.last - pc.first for pc in curve)),)
        self.plan = None       # the configurations between points checked: plan_between
        self.plan_spheres = None   # (M,) bool: those of them where the robot's spheres are checked
        self.verdict_n = {}    # interval start -> configurations the final check puts in it
        self.between_floor = {}   # interval start -> at least this many (densify)
        self.pose_rows = np.flatnonzero(np.isin(seg, (INTER, CUT)))
        self.pose_w = np.where(seg[self.pose_rows] == CUT, 1.0, float(params["inter_pose_factor"]))
        steps = np.arange(1, self.T)
        self.steps = steps
        # the steps onto a stop: the table turns there once the arm is at rest, so the tool's
        # travel relative to the workpiece over such a step is not a motion to smooth or bound
        self.stops = np.flatnonzero(layout.stop) if cell.has_turntable else np.zeros(0, np.int64)
        self.travel_steps = steps[~np.isin(steps, self.stops)]
        engaged = (seg[self.travel_steps] != FREE) & (seg[self.travel_steps - 1] != FREE)
        self.step_delta = np.where(engaged, params["tool_step_max_m"], params["free_tool_step_max_m"])
        self.engaged_steps = steps[(seg[steps] != FREE) & (seg[steps - 1] != FREE)]
        self.engaged_points = np.flatnonzero(seg != FREE)
        inner = np.arange(1, self.T - 1)
        same = (layout.cut_id[inner - 1] == layout.cut_id[inner]) & (layout.cut_id[inner + 1] == layout.cut_id[inner])
        self.orth_rows = inner[same & (layout.cut_id[inner] >= 0) & (seg[inner] == CUT)]
        self.smooth_rows = inner[~np.isin(inner, np.concatenate([self.stops - 1, self.stops]))]
        self.hold_rows = layout.steps_within() if cell.has_turntable else np.zeros(0, np.int64)
        self.pairs = cell.collision.self_pairs(tool)
        self.sphere_prim = cell.collision.sphere_primitives(tool)
        self.obstacles = cell.collision.obstacles
        _, _, self.sphere_link = cell.collision.sphere_set(tool)
        # r~_k of eq. 8: six arm joints, then the turntable (used when the cell has one)
        self.radius = np.asarray(params["joint_step_radius_m"], float)[: self.nq]
        # the table's turn at a stop (both its ends held) is no step of the motion: bounding it
        # only added a constant (1.5e3 on the head's chin) to every energy
        self.step_radius = np.repeat(self.radius[None], len(steps), axis=0)
        self.step_radius[np.isin(steps, self.stops), -1] = 0.0
        self.pose_weight = 1.0
        self.match_weight = 0.0
        # term name -> factor on its weight: raised by the repair rounds of .patch for the
        # constraints that still fail
        self.penalty_scale: dict = {}
        # the table turns at the stops with the arm held there: (stop, last point before its free
        # run, first point after it) per stop, whose table angles are the turn's ends
        self.turn_rows = free_motion.turn_rows(layout) if cell.has_turntable and q_turns is not None else []
        self.turns = [(t, float(q_turns[a, -1]), float(q_turns[b, -1])) for t, a, b in self.turn_rows]
        # the gouge penalty's lambda: from a quarter of the tolerance the hard check allows, as the
        # sweep between the points dips deeper than they do (from half of it, every patch of the
        # head needed repair runs)
        self.gouge_lambda = -0.25 * float(params["gouge_tolerance_m"])
        # how far from the clay a wire sample between points is looked at: the deeper of the gouge
        # penalty and the free-motion margin, with the band and a millimetre
        self.between_reach = max(-self.gouge_lambda, float(params["free_workpiece_margin_m"])) \
            + max(float(params["penalty_band_m"]), 0.0) + 1e-3
        # distances are exact only within the cutoff: it must exceed every margin (plus the penalty band)
        self.cutoff = max(float(params["distance_cutoff_m"]),
                          1.5 * (max(params["clearance_margin_m"], params["tool_obstacle_margin_m"],
                                     params["free_workpiece_margin_m"]) + params["penalty_band_m"]))

    # ------------------------------------------------------------------ kinematics

    def _kinematics(self, q, derivatives: bool):
        cell, tool = self.cell, self.tool
        kin = cell.forward(q, self.data, jacobians=derivatives)
        if derivatives:
            pose, Jt = cell.tool_jacobians(q, tool, kin=kin)
            X, JX = cell.tool_points(q, tool, self.P_coll, tcp=(pose, Jt))
            Xm, JXm = cell.tool_points(q, tool, self.P_wire, tcp=(pose, Jt))
            Xi, JXi = cell.tool_points(q, tool, self.P_in, tcp=(pose, Jt))
            C, radii, link, JC = cell.spheres(q, tool=tool, kin=kin)
        else:
            pose = cell.tool_poses(q, tool, kin=kin)
            Jt = JX = JXm = JXi = JC = None
            X, Xm, Xi = (cell.tool_positions(q, tool, P, poses=pose)
                         for P in (self.P_coll, self.P_wire, self.P_in))
            C, radii, _ = cell.sphere_centres(None, tool, kin=kin)
        W = cell.world_to_workpiece(None, kin=kin)
        return kin, pose, Jt, X, JX, Xm, JXm, Xi, JXi, C, radii, JC, W

    # ------------------------------------------------------------------ energy

    def evaluate(self, q: np.ndarray, derivatives: bool = True, figures: bool = False):
        """Energy of q (T, nq): an Assembly (with gradient and GN Hessian when ``derivatives``)
        and, when ``figures``, the constraint Figures."""
        p, T, nq, lay = self.p, self.T, self.nq, self.layout
        asm = Assembly(T, nq, bands=3, scale=self.penalty_scale)   # the swept rows' stencils span four points
        wc = p["constraint_weight_per_m2"]
        band = p["penalty_band_m"]

        def one_sided(lam):
            return Activation("one_sided", lam, band)

        fig = Figures(T) if figures else None
        kin, pose, Jt, X, JX, Xm, JXm, Xi, JXi, C, radii, JC, W = self._kinematics(q, derivatives)
        S = X.shape[1]
        D = derivatives
        zeros_J = lambda *shape: np.zeros(shape)  # noqa: E731

        # --- phase 1: pose matching
        if self.pose_weight > 0 and len(self.pose_rows):
            Jv = Jt[:, :3] if D else np.zeros((T, 3, 0))
            Jw = Jt[:, 3:] if D else np.zeros((T, 3, 0))
            res = terms.pose_match(self.pose_rows, pose[:, :3, 3], pose[:, :3, :3], Jv, Jw,
                                   lay.ref_position[self.pose_rows], lay.ref_rotation[self.pose_rows],
                                   p["pose_rotation_length_m"])
            res.w = self.pose_w
            asm.add("pose", self.pose_weight * p["pose_weight_per_m2"], res, QUADRATIC, D)

        # --- joint limits (eq. 5 on q)
        res = terms.joint_limits(q, self.cell.lower, self.cell.upper)
        lam = p["joint_limit_margin_rad"]
        asm.add("limits", p["joint_limit_weight_per_rad2"], res.select(res.r[:, 0] < lam),
                Activation("one_sided", lam), D)
        if fig is not None:
            fig.put("joint_limit_margin_rad", res.r[:, 0], res.idx[:, 0])

        # --- robot spheres: self, obstacles, workpiece
        lam = p["clearance_margin_m"]
        rows = self._sphere_rows(q, (kin, C, radii, JC, W), D, lam + band, least=fig is not None)
        for name, (at, r, dq, least) in rows.items():
            asm.add(name, wc, Residual(r[:, None], at[:, None], dq[:, None, None, :] if D else None),
                    one_sided(lam), D)
            if fig is not None:
                fig.put(SPHERE_FIGURES[name][0], least, np.arange(T))
        cutoff = self.cutoff

        # --- tool samples: obstacles (all), workpiece (free), target (inter, cut)
        tS = np.repeat(np.arange(T), S)
        segS = lay.segment[tS]
        JXf = JX.reshape(T * S, 3, nq) if D else None
        # per trajectory point, a sphere bounds the tool samples: exact distances only where it is near
        centre = X.mean(axis=1)
        reach = np.linalg.norm(X - centre[:, None], axis=2).max(axis=1)
        if self.obstacles:
            Xw = np.matmul(X, W[:, :3, :3].transpose(0, 2, 1)) + W[:, None, :3, 3]
            cw = np.einsum("tij,tj->ti", W[:, :3, :3], centre) + W[:, :3, 3]
            near_t = (primitive_distance(self.obstacles, cw)[0].min(axis=1) - reach) < cutoff
            Dob = np.full((T * S, len(self.obstacles)), np.inf)
            Gob = np.zeros((T * S, len(self.obstacles), 3)) if D else None
            if near_t.any():
                rows = (np.flatnonzero(near_t)[:, None] * S + np.arange(S)).ravel()
                Dob[rows], G_ = primitive_distance(self.obstacles, Xw.reshape(-1, 3)[rows], cutoff, gradient=D)
                if D:
                    Gob[rows] = G_
            Dob = Dob - self.wire_radius
            lam_o = p["tool_obstacle_margin_m"]
            k_all, o_all = np.nonzero(Dob < lam_o + band)
            d = Dob[k_all, o_all]
            if D and len(d):
                # world velocity of a workpiece-frame point's world image: R_W JX + (what the workpiece does)
                t_, s_ = np.divmod(k_all, S)
                Jwp = self._workpiece_point_jacobians(kin, t_, Xw[t_, s_])
                gk = Gob[k_all, o_all]
                gwp = np.einsum("mji,mj->mi", W[t_, :3, :3], gk)
                dq = np.einsum("mx,mxn->mn", gwp, JX[t_, s_]) + np.einsum("mx,mxn->mn", gk, Jwp)
            else:
                dq = np.zeros((len(d), nq))
            asm.add("tool_obstacles", wc,
                    Residual(d[:, None], tS[k_all, None], dq[:, None, None, :]), one_sided(lam_o), D)
            if fig is not None:
                fig.put("tool_obstacle_m", np.minimum(Dob.min(axis=1), 1.0), tS)
        a_orth, tau_orth = p["orthogonal_tolerance_m"], p["orthogonal_tau_m"]
        a_sm, tau_sm = p["smooth_tolerance_m"], p["smooth_tau_m"]
        free = segS == FREE
        lam_f = p["free_workpiece_margin_m"]
        lam_g = self.gouge_lambda
        if fig is not None:
            need = max(cutoff, a_orth + tau_orth, a_sm + tau_sm)   # the figures' least clearances
        else:
            # exact only where a row may be active: the wire within its margin of W (free motion) or
            # of T (engaged), and the secondary terms' samples within their tolerance and width;
            # the rest keep a lower bound past that, and the clay's cache skips them while they
            # stay clear by more than they moved (most of the loop, most of the time)
            need = np.where(free, self._exact_reach(lam_f, band), self._exact_reach(lam_g, band)).reshape(T, S)
            need[:, self.secondary] = np.maximum(need[:, self.secondary], max(a_orth + tau_orth, a_sm + tau_sm))
            need = need.reshape(-1)
        dT, dW, g, gW, _ = self.clay.query(X.reshape(-1, 3), need, key="tool")

        def rows(d, sel, lam, grad, J, t):
            """Residual of the rows ``sel`` of d whose value lies below lam (+ band), with q-Jacobians."""
            k = sel[d[sel] < lam + band]
            dq = np.einsum("mx,mxn->mn", grad[k], J[k]) if D else np.zeros((len(k), nq))
            return Residual(d[k, None], t[k, None], dq[:, None, None, :])

        dWw = dW - self.wire_radius              # in free motion too, the wire's surface must clear W
        asm.add("free_workpiece", wc,
                rows(dWw, np.flatnonzero(free), lam_f, gW, JXf, tS), one_sided(lam_f), D)
        eng = np.flatnonzero(~free)
        dTw = dT - self.wire_radius              # the wire's surface, not its centre line, cuts the clay
        asm.add("gouge", wc, rows(dTw, eng, lam_g, g, JXf, tS), one_sided(lam_g), D)
        # the region the loop encloses cuts too: its points must stay out of the target
        te = self.engaged_points
        if len(self.P_in) and len(te):
            M = len(self.P_in)
            dTi, _, gi, _, _ = self.clay.query(Xi[te].reshape(-1, 3), max(band, 0.0) + 1e-3, key="interior")
            ti = np.repeat(te, M)
            JXi_ = JXi[te].reshape(-1, 3, nq) if D else None
            asm.add("gouge", wc, rows(dTi, np.arange(len(dTi)), lam_g, gi, JXi_, ti),
                    one_sided(lam_g), D)
            if fig is not None:
                fig.put("gouge_m", dTi, ti)
        if fig is not None:
            fig.put("free_tool_workpiece_m", dWw[free], tS[free])
            fig.put("gouge_m", dTw[eng], tS[eng])
        if self.turns:
            # the wire while the table turns at a stop, the arm at the stop's configuration: as free
            # motion against W; the table column is the turn's (the stop's own angle is only planned)
            Q, tq = free_motion.turn_configurations(q, self.turns)
            if D:
                Xt, JXt = self.cell.tool_points(Q, self.tool, self.P_coll, data=self.data)
                JXt[..., -1] = 0.0
                JXt = JXt.reshape(-1, 3, nq)
            else:
                Xt, JXt = self.cell.tool_positions(Q, self.tool, self.P_coll, data=self.data), None
            _, dWt, _, gWt, _ = self.clay.query(Xt.reshape(-1, 3), cutoff, key="turns")
            dWt = dWt - self.wire_radius
            tt = np.repeat(tq, Xt.shape[1])
            asm.add("free_workpiece", wc, rows(dWt, np.arange(len(dWt)), lam_f, gWt, JXt, tt), one_sided(lam_f), D)
            if fig is not None:
                # the verdict: the turns between the table angles q has now (the energy: the fixed ones)
                now = [(t, float(q[a, -1]), float(q[b, -1])) for t, a, b in self.turn_rows]
                if now != self.turns:
                    Qn, tn = free_motion.turn_configurations(q, now)
                    Xn = self.cell.tool_positions(Qn, self.tool, self.P_coll, data=self.data)
                    dWt = self.clay.query(Xn.reshape(-1, 3), cutoff)[1] - self.wire_radius
                    tt = np.repeat(tn, Xn.shape[1])
                fig.put("turn_tool_workpiece_m", dWt, tt)
        if len(self.pieces):
            self._between(q, asm, fig, wc, one_sided, band, lam_g, lam_f, D)
        self._limits_between(q, asm, fig, D)

        # --- secondary terms, on an evenly spread subset of the tool samples
        sub = self.secondary
        Xs = X[:, sub]
        JXz = JX[:, sub] if D else np.zeros(Xs.shape + (0,))   # value only: zero-width Jacobians cost nothing
        dTs, dWs = dT.reshape(T, S)[:, sub], dW.reshape(T, S)[:, sub]
        S = len(sub)
        # both weigh a point's samples by their nearness to the clay (the inverted smooth step):
        # the points with no sample near it (most of free motion) have no row to compute
        if len(self.orth_rows) and p["orthogonal_weight_per_m"] > 0:
            rel = act.inverted_step(dWs[self.orth_rows], a_orth, tau_orth)[0]
            live = (rel > 0).any(axis=1)
            Jw = Jt[:, 3:] if D else np.zeros((T, 3, 0))
            res = terms.orthogonal(Xs, JXz, pose[:, :3, :3], Jw, self.orth_rows[live], rel[live])
            asm.add("orthogonal", p["orthogonal_weight_per_m"] / S, res.select(res.w > 0), QUADRATIC, D)
        if len(self.smooth_rows) and p["smooth_weight_per_m"] > 0:
            rel = act.inverted_step(dTs[self.smooth_rows], a_sm, tau_sm)[0]
            live = (rel > 0).any(axis=1)
            res = terms.smoothness(Xs, JXz, self.smooth_rows[live], rel[live])
            asm.add("smooth", p["smooth_weight_per_m"] / S, res.select(res.w > 0), QUADRATIC, D)
        asm.add("joint_step", p["joint_step_weight_per_m2"], terms.joint_step(q, self.steps, self.step_radius),
                QUADRATIC, D)
        # eq. 8 as a constraint where the tool engages: between trajectory points the robot
        # interpolates its joints, and a large step swings the tool off the checked poses
        eps = float(p["interpolation_error_m"])
        if eps > 0 and len(self.engaged_steps):
            res = terms.joint_step(q, self.engaged_steps, self.radius)
            res.r, res.J = -res.r, -res.J
            asm.add("interpolation", wc, res.select(res.r[:, 0] < -eps + band), one_sided(-eps), D)
            if fig is not None:
                fig.put("neg_largest_interpolation_error_m", res.r[:, 0], res.idx[:, 1])
        # eq. 10 with delta on inter/cut steps and a larger one on steps touching free motion;
        # the residual is shifted so that one activation P_0 serves both
        res = terms.tool_step(Xs, JXz, self.travel_steps)
        res.r = res.r + np.repeat(self.step_delta, S)[:, None]
        asm.add("tool_step", p["tool_step_weight_per_m2"] / S, res.select(res.r[:, 0] < 0.0),
                Activation("one_sided", 0.0), D)
        asm.add("regularisation", p["regularisation_weight_per_m2"] / S,
                terms.tool_regularisation(Xs, JXz, self.travel_steps), QUADRATIC, D)
        if len(self.hold_rows):
            asm.add("turntable_hold", p["turntable_hold_weight_per_rad2"],
                    terms.joint_hold(q, self.hold_rows, self.nq - 1), QUADRATIC, D)
        if fig is not None:
            steps = np.abs(np.diff(q, axis=0))
            steps[self.stops - 1, -1] = 0.0            # the table's turn at a stop is no step of the motion
            fig.put("neg_largest_joint_step_rad", -steps.max(axis=1), np.arange(1, T))

        # --- phase 2: surface matching (eq. 4)
        if self.match_weight > 0 and len(self.sweep.F):
            tau = p["match_tau_m"]
            dist, cp, cs, bc = self.sweep.closest(Xm, self.targets)
            near = dist < tau
            wname = self.match_weight * p["match_weight"]
            e_far = wname * float(self.target_w[~near].sum())
            asm.energy["match"] = asm.energy.get("match", 0.0) + e_far
            JXm_ = JXm if D else np.zeros(Xm.shape + (0,))
            res = terms.surface_match(self.targets[near], cs[near], cp[near], bc[near], Xm, JXm_,
                                      self.target_w[near])
            asm.add("match", wname, res, Activation("smooth_step_norm", tau), D)
            if fig is not None:
                self.last_match = dist
        return asm, fig

    def _exact_reach(self, lam: float, band: float, wire: bool = True) -> float:
        """How far from the clay (m, on d_W's scale) a sample's distance must be exact for a row
        of activation ``lam`` (+ ``band``) on it: the wire's surface (``wire``: the sample lies
        on its centre line) or the sample itself, with a millimetre to spare. Past it the clay
        query's lower bound is enough: the row is inactive."""
        return max(lam + max(band, 0.0) + 1e-3 + (self.wire_radius if wire else 0.0), 0.0)

    def _sphere_rows(self, Q: np.ndarray, kinematics, D: bool, below: float, least: bool = False,
                     key: str = "spheres") -> dict:
        """The robot's spheres at configurations Q (M, nq) against each other, the obstacles and the
        workpiece W: per class (``self``, ``obstacles``, ``robot_workpiece``) the rows whose
        clearance is below ``below`` (m): (configuration (R,), clearance (R,), its gradient by the
        configuration's joints (R, nq) when ``D``, else None) and, with ``least``, the least
        clearance of each configuration (M,) (exact where below ``below``; else None).

        ``kinematics``: (kin, C, radii, JC, W) of Q when the caller has them, else None; ``key``
        names the workpiece query's cache (:meth:`.geometry.Clay.query`)."""
        cell, nq, cutoff = self.cell, self.nq, self.cutoff
        M = len(Q)
        if kinematics is None:
            kin = cell.forward(Q, self.data, jacobians=D)
            if D:
                C, radii, _, JC = cell.spheres(Q, tool=self.tool, kin=kin)
            else:
                (C, radii, _), JC = cell.sphere_centres(None, self.tool, kin=kin), None
            W = cell.world_to_workpiece(None, kin=kin)
        else:
            kin, C, radii, JC, W = kinematics
        K = C.shape[1]
        tK = np.repeat(np.arange(M), K)
        out = {}
        i, j = self.pairs[:, 0], self.pairs[:, 1]
        if len(i):
            (t_, k_, gap), (tl, la, lb, dl, pa, pb, nl), low = self_clearances(
                cell.collision, kin.oMi, C, radii, self.sphere_link, self.pairs, self.sphere_prim, below, least=least)
            dq = None
            if D:
                kl = Kinematics(None, kin.J[tl])
                dq = np.concatenate([
                    terms.sphere_pairs(C[t_, i[k_]], C[t_, j[k_]], radii[i[k_]], radii[j[k_]],
                                       JC[t_, i[k_]], JC[t_, j[k_]], t_).J[:, 0, 0, :],
                    terms.link_pairs(dl, nl, cell.point_jacobian_world(kl, la[:, None], pa[:, None])[:, 0],
                                     cell.point_jacobian_world(kl, lb[:, None], pb[:, None])[:, 0], tl).J[:, 0, 0, :]])
            out["self"] = (np.concatenate([t_, tl]), np.concatenate([gap, dl]), dq, low)
        if self.obstacles:
            Dob, Gob = primitive_distance(self.obstacles, C.reshape(-1, 3), cutoff + radii.max(), gradient=D)
            Dob = Dob - radii[np.tile(np.arange(K), M)][:, None]
            for o, ob in enumerate(self.obstacles):
                if ob.exclude_links:
                    Dob[np.isin(np.tile(self.sphere_link, M), ob.exclude_links), o] = np.inf
            k_all, o_all = np.nonzero(Dob < below)
            dq = np.einsum("mx,mxn->mn", Gob[k_all, o_all], JC.reshape(M * K, 3, nq)[k_all]) if D else None
            low = None
            if least:
                low = np.full(M, np.inf)
                np.minimum.at(low, tK, Dob.min(axis=1))
            out["obstacles"] = (tK[k_all], Dob[k_all, o_all], dq, low)
        # spheres in the workpiece frame, Jacobians relative to the workpiece
        Wi = np.linalg.inv(W)
        Cw = np.matmul(C, Wi[:, :3, :3].transpose(0, 2, 1)) + Wi[:, None, :3, 3]
        _, dW, _, g, _ = self.clay.query(Cw.reshape(-1, 3), cutoff + np.tile(radii, M), key=key)
        dW = dW - np.tile(radii, M)
        kk = np.flatnonzero(dW < below)
        dq = None
        if D:
            t_, k_ = np.divmod(kk, K)
            Jwp = self._workpiece_point_jacobians(kin, t_, C[t_, k_])
            # d(Cw) = R_W^T (JC - Jwp) dq, so d d_W = (R_W g) . (JC - Jwp) dq
            gw = np.einsum("mij,mj->mi", W[t_, :3, :3], g[kk])
            dq = np.einsum("mx,mxn->mn", gw, JC[t_, k_] - Jwp)
        low = None
        if least:
            low = np.full(M, np.inf)
            np.minimum.at(low, tK, dW)
        out["robot_workpiece"] = (tK[kk], dW[kk], dq, low)
        return out

    def _workpiece_point_jacobians(self, kin, t: np.ndarray, P: np.ndarray) -> np.ndarray:
        """World velocity Jacobians (R, 3, nq) of world points P (R, 3) carried by the workpiece at
        configurations t (R,) of ``kin``: only the rows a term uses (for every tool sample of every
        point it was a (T, S, 3, nq) array, 65 MB on the chin, for a few hundred rows)."""
        return self.cell.point_jacobian_world(Kinematics(None, kin.J[t]), self.cell.workpiece_joint,
                                              P[:, None])[:, 0]

    def plan_between(self, q: np.ndarray, verdict: bool = False) -> None:
        """Choose the configurations between points that the between rows check, for the steps of
        q (T, nq): ``swept_samples`` inside every interval, or as many more as keep the wire's
        travel between two checked configurations under ``between_spacing_m`` (a step touching
        free motion may carry the wire 5 cm, or turn the table 30 degrees: one midpoint can miss
        the clay it sweeps through), at most MAX_BETWEEN. Fixed until the next call (the caller
        plans before each Newton run), so that the energy of a run is smooth in q.

        Only intervals that can reach the clay get more: one whose ends are clear of the
        workpiece by more than twice the wire's travel (its joint curve may bulge past the chord)
        plus what the rows look at cannot touch it; in free motion (where the robot's spheres are
        checked between points too) as many more as keep every arm joint's turn between two
        checked configurations under BETWEEN_JOINT_STEP_RAD. ``verdict``: the plan of the final check,
        four times denser and up to VERDICT_BETWEEN (a gouge between two checked configurations
        up to half their spacing deep goes unseen, and the exporter's check of the timed motion
        is that dense)."""
        n_sw = int(self.p["swept_samples"])
        start, first, last = _intervals(self.pieces)
        n = np.full(len(start), n_sw)
        spacing = float(self.p["between_spacing_m"]) / (4.0 if verdict else 1.0)
        seg = self.layout.segment
        qh = self.held(q)          # a step onto a stop ends there on the old table angle (:meth:`stencils`)
        arm = np.abs(qh[start + 1, :6] - q[start, :6]).max(axis=1) if len(start) else np.zeros(0)
        # a cut's step that swings the arm as a free one does (a wrist flip between two cut points:
        # the bunny's back swung a joint 0.9 rad there, and the export found the arm 2.4 mm into
        # itself between them) gets the free motion's checks
        big = arm > BETWEEN_JOINT_STEP_RAD
        spheres = (seg[start] != CUT) | (seg[start + 1] != CUT) | big
        if len(start) and spacing > 0:
            X = self.cell.tool_positions(q, self.tool, self.P_coll)
            X_end = X[start + 1]
            into = np.flatnonzero(np.isin(start + 1, self.stops))
            if len(into):
                X_end[into] = self.cell.tool_positions(qh[start[into] + 1], self.tool, self.P_coll)
            travel = np.linalg.norm(X_end - X[start], axis=2).max(axis=1)
            looks = self.between_reach
            # exact only as far as an adjacent interval's test needs (beyond: a lower bound, also far)
            adj = np.zeros(len(X))
            np.maximum.at(adj, start, travel)
            np.maximum.at(adj, start + 1, travel)
            reach = np.repeat(looks + self.wire_radius + 2.0 * adj, X.shape[1])
            d = self.clay.query(X.reshape(-1, 3), reach)[1].reshape(len(X), -1).min(axis=1) - self.wire_radius
            near = np.minimum(d[start], d[start + 1]) - 2.0 * travel < looks
            cap = VERDICT_BETWEEN if verdict else MAX_BETWEEN
            more = np.clip(np.ceil(travel / spacing).astype(np.int64) - 1, n_sw, cap)
            n = np.where(near, more, n_sw)
            # where the arm moves freely its links swing past each other and the table: enough
            # configurations that no joint of the arm turns more than BETWEEN_JOINT_STEP_RAD (a
            # quarter of it for the verdict) between two checked ones
            free = (seg[start] == FREE) | (seg[start + 1] == FREE) | big
            swing = np.ceil(arm / (BETWEEN_JOINT_STEP_RAD / (4.0 if verdict else 1.0))).astype(np.int64) - 1
            n = np.where(free, np.maximum(n, np.minimum(swing, cap)), n)
            if verdict:
                self.verdict_n = dict(zip(start.tolist(), n.tolist()))
            elif self.between_floor:
                floor = np.array([self.between_floor.get(s_, 0) for s_ in start.tolist()], np.int64)
                n = np.maximum(n, np.minimum(floor, VERDICT_BETWEEN))
        reps = np.repeat(np.arange(len(start)), n)
        k = np.arange(len(reps)) - np.repeat(np.cumsum(n) - n, n)          # 0 .. n - 1 in each interval
        self.plan = (start[reps], first[reps], last[reps], (k + 1.0) / (n[reps] + 1.0))
        self.plan_spheres = spheres[reps]

    def densify(self, starts) -> int:
        """From the next plan on, check the intervals starting at ``starts`` as densely as the final
        check did (where it found what the energy's sparser configurations did not see). Returns
        how many of them the energy now checks more densely than before."""
        raised = 0
        for s_ in np.asarray(starts, np.int64).tolist():
            floor = max(self.between_floor.get(s_, 0), self.verdict_n.get(s_, 0))
            raised += floor > self.between_floor.get(s_, 0)
            self.between_floor[s_] = floor
        return raised

    def stencils(self, q: np.ndarray, derivatives: bool = True, plan=None):
        """Configurations between the trajectory points q (T, nq), on the joint curve of each piece
        (``sculpt.core.joint_path``), at ``plan`` = (start, first, last, fraction) (M,) each, or at the
        plan of :meth:`plan_between` (made from q when there is none): interval start (M,),
        stencil points (M, 4), weights (M, 4), with ``derivatives`` their derivatives by the three
        steps (M, 4, 3) (else None), and the stencil points' configurations (M, 4, nq).

        A piece that ends at a stop sees the table there at its angle before the stop: the arm
        comes to rest on it first, and the table turns after (:meth:`held`)."""
        if plan is None:
            if self.plan is None:
                self.plan_between(q)
            plan = self.plan
        start, first, last, frac = plan
        out = list(interval_stencils(q, start, first, last, frac, derivatives=derivatives))
        if not derivatives:
            out.append(None)
        values = q[out[1]]
        qh = self.held(q)
        if qh is not q:
            h = self.layout.stop[last]
            if h.any():
                oh = interval_stencils(qh, start[h], first[h], last[h], frac[h], derivatives=derivatives)
                for k in range(1, len(oh)):
                    out[k][h] = oh[k]
                values[h] = qh[out[1][h]]
        return (*out, values)

    def held(self, q: np.ndarray) -> np.ndarray:
        """q with the table at each stop on the angle of the point before it (q itself when the
        layout has no stop)."""
        if not len(self.stops):
            return q
        qh = q.copy()
        qh[self.stops, -1] = q[self.stops - 1, -1]
        return qh

    def _limits_between(self, q, asm, fig, D):
        """Joint limits on the joint curve between points, where retime checks it
        (``LIMIT_CHECK_POINTS`` per interval): retime follows this curve, except that a joint whose
        curve leaves its limits is interpolated monotonically instead, a motion no check here sees
        (Mobius's ring-3b swung its wrist 8.8 rad between two points, the quintic overshot 2 pi by
        0.23 rad, and the arm ran 9.9 mm into itself). Rows through the stencil weights, as
        :meth:`_between`'s; only the configurations near a limit get derivatives."""
        start = self.limit_plan[0]
        if not len(start):
            return
        nq, seg = self.nq, self.layout.segment
        _, idx, coef, _, values = self.stencils(q, derivatives=False, plan=self.limit_plan)
        qb = np.einsum("mk,mkj->mj", coef, values)
        lower, upper = self.cell.lower, self.cell.upper
        fin = np.isfinite(lower) & np.isfinite(upper)
        margin = np.minimum(qb[:, fin] - lower[fin], upper[fin] - qb[:, fin]).min(axis=1) \
            if fin.any() else np.full(len(qb), np.inf)
        lam_q = self.p["joint_limit_margin_rad"]
        near = np.flatnonzero(margin < lam_q)          # rows for these configurations only
        res = terms.joint_limits(qb[near], lower, upper)
        k = np.flatnonzero(res.r[:, 0] < lam_q)
        m = res.idx[k, 0]
        if D and len(k):
            sub = tuple(a[near] for a in self.limit_plan)
            stencil = self.stencils(q, derivatives=True, plan=sub)[1:]
            rows = _stencil_residual(res.r[k, 0], m, res.J[k, 0, 0, :], stencil, nq)
        else:
            rows = _stencil_residual(res.r[k, 0], near[m], None, (idx, coef, None, values), nq)
        asm.add("limits", self.p["joint_limit_weight_per_rad2"], rows, Activation("one_sided", lam_q), D)
        if fig is not None:
            # the step from a retract onto free motion belongs to the free run, as in _between
            at = np.where((seg[start] != FREE) & (seg[start + 1] == FREE), start + 1, start)
            fig.put("joint_limit_margin_between_rad", margin, at)

    def _between(self, q, asm, fig, wc, one_sided, band, lam_g, lam_f, D):
        """Gouge (vs T) and free-motion workpiece (vs W) rows at configurations between points:
        the tool's wire samples (and, where the tool engages, its loop interior) there, each row a
        function of the four points of its stencil, through the weights too (they depend on the
        step lengths)."""
        cell, tool, nq, seg = self.cell, self.tool, self.nq, self.layout.segment
        start, idx, coef, dcoef, values = self.stencils(q, derivatives=D)
        qb = np.einsum("mk,mkj->mj", coef, values)
        poses = cell.tool_poses(qb, tool, data=self.data)
        # an interval whose either end engages is checked against the target: the step from
        # free motion onto an approach ends in the clay
        engaged = (seg[start] != FREE) | (seg[start + 1] != FREE)
        nw = len(self.P_coll)
        M = len(qb)
        # exact only where a row may be active (the wire within its margin, as at the points); the
        # figures' least clearances a little farther
        wide = self.between_reach
        cut = np.repeat(np.where(engaged, self._exact_reach(lam_g, band), self._exact_reach(lam_f, band)), nw) \
            if fig is None else wide
        X = cell.tool_positions(qb, tool, self.P_coll, poses=poses)              # (M, nw, 3)
        dT, dW, gT, gW, _ = self.clay.query(X.reshape(-1, 3), cut, key="between")
        r = np.where(engaged[:, None], dT.reshape(M, nw), dW.reshape(M, nw)) - self.wire_radius
        g = np.where(engaged[:, None, None], gT.reshape(M, nw, 3), gW.reshape(M, nw, 3))
        if len(self.P_in):
            # the loop interior sweeps clay only where the tool engages, as at the points
            e = np.flatnonzero(engaged)
            Xi = cell.tool_positions(qb[e], tool, self.P_in, poses=poses[e])
            cut_i = self._exact_reach(lam_g, band, wire=False) if fig is None else wide
            dTi, _, gi, _, _ = self.clay.query(Xi.reshape(-1, 3), cut_i, key="between_interior")
            ri = np.full((M, len(self.P_in)), np.inf)
            ri[e] = dTi.reshape(len(e), -1)
            gin = np.zeros((M, len(self.P_in), 3))
            gin[e] = gi.reshape(len(e), -1, 3)
            r, g = np.concatenate([r, ri], axis=1), np.concatenate([g, gin], axis=1)
        lam = np.where(engaged, lam_g, lam_f)
        m_, s_ = np.nonzero(r < lam[:, None] + band)
        if fig is not None:
            least = r.min(axis=1)
            # the step from a retract onto free motion belongs to the free run (rebuild plans it again)
            at = np.where((seg[start] != FREE) & (seg[start + 1] == FREE), start + 1, start)
            hard = np.where(engaged, -self.p["gouge_tolerance_m"], 0.0)
            fig.between_failing = np.unique(start[least < hard - 1e-9])
            fig.put("gouge_between_m", least[engaged], at[engaged])
            fig.put("free_tool_workpiece_between_m", least[~engaged], at[~engaged])
        P = np.concatenate([self.P_coll, self.P_in])
        stencil = (idx, coef, dcoef, values)
        for name, sel, lam_k in (("gouge", engaged[m_], lam_g), ("free_workpiece", ~engaged[m_], lam_f)):
            mm, ss = m_[sel], s_[sel]
            G = None
            if D and len(mm):
                rows, inv = np.unique(mm, return_inverse=True)
                pose_a, Jt = cell.tool_jacobians(qb[rows], tool, data=self.data)
                _, JX = cell.tool_points(qb[rows], tool, P, tcp=(pose_a, Jt))  # (R, S, 3, nq)
                G = np.einsum("mx,mxn->mn", g[mm, ss], JX[inv.ravel(), ss])     # d r / d q_between
            asm.add(name, wc, _stencil_residual(r[mm, ss], mm, G, stencil, nq), one_sided(lam_k), D)
        # the robot's spheres off the cuts (free motion, approach and retract) and on a cut's steps
        # that swing the arm (plan_between): a step that swings a link through another (or the
        # table) between two clear points is seen only here (the export refused the head's chin
        # for a retract 1.15 mm into an obstacle between its points); a cut's other steps (a
        # millimetre or so of tool travel) move the arm too little to matter
        fm = np.flatnonzero(self.plan_spheres)
        if len(fm):
            lam_c = self.p["clearance_margin_m"]
            rows = self._sphere_rows(qb[fm], None, False, lam_c + band, least=fig is not None, key="between_spheres")
            # derivatives only at the configurations with a row (few: most are far from everything)
            live = np.unique(np.concatenate([v[0] for v in rows.values()]))
            grads = self._sphere_rows(qb[fm[live]], None, True, lam_c + band, key="between_spheres_live") \
                if D and len(live) else None
            for name, (c_, r_, _, low) in rows.items():
                G = None
                if grads is not None:
                    c_, r_, G, _ = grads[name]
                    c_ = live[c_]
                asm.add(name, wc, _stencil_residual(r_, fm[c_], G, stencil, nq), one_sided(lam_c), D)
                if fig is not None:
                    fig.put(SPHERE_FIGURES[name][1], low, at[fm])
                    fig.between_failing = np.union1d(fig.between_failing, start[fm[low < -1e-9]])

    def figures(self, q):
        """The constraint figures at q (least clearances and where)."""
        return self.evaluate(q, derivatives=False, figures=True)[1]
