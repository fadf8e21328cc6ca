"""What one patch's energy is made on: the tool's samples, the points and steps each term applies
to, the motion between points, the collision sets and the margins (from the cell's ``optimise``
section, its defaults filled from the cell schema by ``sculpt.core.config.load_cell``)."""

from __future__ import annotations

import numpy as np

from ...core.joint_path import LIMIT_CHECK_POINTS, split_pieces
from ...robot.clearance import _wire_points
from .. import free_motion
from ..residuals import Activation
from ...core.trajectory import CUT, FREE, INTER
from ..layout import Layout
from ..swept_surface import SweptSurface
from .between import held, intervals

#: distances are exact a millimetre past where a row may become active (m)
EXACT_SLACK_M = 1e-3
#: m: steps of a cut's run shorter than this are repeated poses, no travel to time
MIN_TIMED_STEP_M = 1e-9
#: The cut-timing rows take a step's length as at least this fraction of the plan's: points run
#: together bound a row by what that floor gives instead of sending it to infinity.
TIMING_STEP_FLOOR = 0.25
#: where inside a step of a cut's run the cut-timing rows look at the joint curve too (fractions
#: of the step): the tool's travel along the curve is least even a quarter from either end, and
#: five rows a step hold the eye's lids in the window where three do not
TIMING_BETWEEN_FRACTIONS = (1 / 6, 2 / 6, 3 / 6, 4 / 6, 5 / 6)
#: the distance cutoff exceeds every margin (plus the penalty band) by this factor: distances are
#: exact only within it
CUTOFF_OVER_MARGINS = 1.5


class PatchGeometry:
    """The fixed geometry of one patch's energy.

    Parameters
    ----------
    cell : sculpt.robot.Cell
    tool : sculpt.robot.tool.Tool (one of the cell's)
    layout : layout.Layout of the trajectory
    clay : geometry.Clay (target and current workpiece)
    targets, target_weights : (N, 3) samples of T* and their area weights (sum 1)
    params : the cell's ``optimise`` section (defaults filled)
    q_turns : (T, nq) trajectory whose table angles before and after each stop of the layout are
        the ends of the turn made there: the energy keeps the wire clear of W over those turns
        (fixed, so the term depends on the stop's own configuration only); the figures measure
        the turns between the angles of the q they are taken at. None: no turn term.
    """

    def __init__(self, cell, tool, layout: Layout, clay, targets: np.ndarray, target_weights: np.ndarray,
                 params: dict, q_turns: np.ndarray | None = None):
        self.cell, self.tool, self.layout, self.clay, self.p = cell, tool, layout, clay, params
        self.targets, self.target_w = np.asarray(targets, float), np.asarray(target_weights, float)
        self.T, self.nq = layout.T, cell.nq
        self._tool_samples(tool, params)
        self._motion(layout, params)
        self._point_rows(cell, layout, params)
        self._cut_timing(cell, layout)
        self._collision_sets(cell, tool)
        self.turn_rows = free_motion.turn_rows(layout) if cell.has_turntable and q_turns is not None else []
        self.turns = [(t, float(q_turns[a, -1]), float(q_turns[b, -1])) for t, a, b in self.turn_rows]
        self._margins(params)

    def _tool_samples(self, tool, params):
        """The tool's collision samples, the swept surface's wire points, the loop interior, the
        secondary terms' subset."""
        n = int(params["collision_samples"] or tool.n_samples)
        self.P_coll = tool.samples() if n == tool.n_samples else _wire_points(tool, n)
        self.P_wire = _wire_points(tool, int(params["match_wire_points"]))
        spacing = float(params["gouge_interior_spacing_m"])
        self.P_in = tool.loop_interior(spacing) if spacing > 0 else np.zeros((0, 3))
        n_sec = min(int(params["secondary_samples"]), len(self.P_coll))
        self.secondary = np.unique(np.round(np.linspace(0, len(self.P_coll) - 1, n_sec)).astype(np.int64))
        self.wire_radius = 0.5 * tool.wire_diameter
        # what must clear W while the table turns under the resting arm: the wire and the handle
        # (the exported program checks both against the target there)
        handle = tool.handle_spheres()
        self.P_turn = np.vstack([self.P_coll, handle[:, :3]])
        self.turn_radius = np.r_[np.full(len(self.P_coll), self.wire_radius), handle[:, 3]]

    def _motion(self, layout, params):
        """The swept surface's cut runs, the joint-curve pieces between points and where retime
        checks the curve against the joint limits."""
        seg = layout.segment
        runs = []
        for _, a, b in layout.cuts:
            idx = np.arange(a, b)
            runs.append(idx[seg[idx] == CUT])
        self.sweep = SweptSurface(runs, len(self.P_wire))
        # the motion between points: configurations on the joint curve retime will follow
        zeros = np.zeros(layout.T, np.int64)
        curve = [pc for pc in split_pieces(seg, layout.cut_id, zeros, zeros, layout.stop) if pc.last > pc.first]
        self.pieces = curve if int(params["swept_samples"]) else []
        self.curve_pieces = curve
        # where retime checks the curve against the joint limits (a joint leaving them there is
        # interpolated monotonically instead: a motion no other check sees), the limits hold here
        inner = np.linspace(0.0, 1.0, LIMIT_CHECK_POINTS)[1:-1]
        self.limit_plan = tuple(np.repeat(a, len(inner)) for a in intervals(curve)) \
            + (np.tile(inner, sum(pc.last - pc.first for pc in curve)),)

    def _point_rows(self, cell, layout, params):
        """The points and steps each term applies to."""
        seg = layout.segment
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
        # r~_k of eq. 8: six arm joints, then the turntable (used when the cell has one)
        self.radius = np.asarray(params["joint_step_radius_m"], float)[: self.nq]
        # the table's turn at a stop (both its ends held) is no step of the motion: bounding it
        # would add a constant to every energy
        self.step_radius = np.repeat(self.radius[None], len(steps), axis=0)
        self.step_radius[np.isin(steps, self.stops), -1] = 0.0

    def _cut_timing(self, cell, layout):
        """Where the joint curve must let retime hold the tool at the cut-speed window's lower
        bound v_min, and how far it may bend and run per metre of tool travel s there.

        At tool speed v, qdd = q''(s) v^2 + q'(s) s_dd and qd = q'(s) v: through a cut at v_min
        (s_dd = 0) the joint limits hold where |q''(s)| <= a_max / v_min^2 and |q'(s)| <=
        qd_max / v_min, per joint. Faster than v_min is retime's choice, capped by the window's
        upper bound and these limits; it needs nothing more of the curve. The steps and the
        triples of points are those of a cut's run (its approach, cut and retract) that touch a
        cut point or a lead's point next to one: the entry and the exit are where the window
        starts to bind. The arc length of
        a step is the tool's own travel (:class:`..energy.limits.CutTiming`): in phase 2 the
        points slide along the cut, off the plan's spacing; the plan's steps (the reference tool
        positions of the layout) choose the rows and give each step's floor."""
        seg, cid, T = layout.segment, layout.cut_id, layout.T
        v_min = float(cell.config["limits"]["cut_speed_min_mm_s"]) / 1000.0
        self.rate_per_length = np.asarray(cell.velocity_limit, float) / v_min
        self.curvature_per_length = np.asarray(cell.acceleration_limit, float) / v_min ** 2
        h = np.linalg.norm(np.diff(layout.ref_position, axis=0), axis=1) if T > 1 else np.zeros(0)
        engaged = (seg != FREE) & (cid >= 0)
        # step onto point i is h[i - 1]; a step within one cut's run of a measurable length
        within = engaged[1:] & engaged[:-1] & (cid[1:] == cid[:-1]) & (np.nan_to_num(h) > MIN_TIMED_STEP_M)
        # a cut's points and the leads' points next to them: the curve at the clay's entry and
        # exit follows the lead's next point too (its stencils span four points)
        cut = seg == CUT
        cut = cut | np.r_[cut[1:], False] | np.r_[False, cut[:-1]]
        steps = np.flatnonzero(within & (cut[1:] | cut[:-1])) + 1
        self.timing_steps = steps
        self.timing_steps_floor_m = TIMING_STEP_FLOOR * h[steps - 1]
        mid = np.arange(1, T - 1)
        keep = within[mid - 1] & within[mid] & (cut[mid - 1] | cut[mid] | cut[mid + 1]) if T > 2 else mid > 0
        self.timing_points = mid[keep]
        self.timing_points_floor_m = TIMING_STEP_FLOOR * np.stack([h[self.timing_points - 1],
                                                                   h[self.timing_points]], axis=1)
        # the same bend between the points, on the curve retime follows: there the tool's travel
        # along the joint curve speeds up and slows down within a step (the curve interpolates in
        # joint space), which the differences over the points alone do not see
        start, first, last = intervals(self.curve_pieces)
        inside = np.isin(start, steps - 1)
        frac = np.asarray(TIMING_BETWEEN_FRACTIONS, float)
        n = int(inside.sum())
        self.timing_between = tuple(np.repeat(a[inside], len(frac)) for a in (start, first, last)) \
            + (np.tile(frac, n),)
        hb, fb = h[self.timing_between[0]], self.timing_between[3]
        self.timing_between_floor_m = TIMING_STEP_FLOOR * np.stack([fb * hb, (1.0 - fb) * hb], axis=1)

    def _collision_sets(self, cell, tool):
        self.pairs = cell.collision.self_pairs(tool)
        self.sphere_prim = cell.collision.sphere_primitives(tool)
        self.obstacles = cell.collision.obstacles
        _, _, self.sphere_link = cell.collision.sphere_set(tool)

    def _margins(self, p):
        """The penalties' lambdas and how far from the clay distances must be exact."""
        self.band = p["penalty_band_m"]
        self.free_margin = p["free_workpiece_margin_m"]
        # the gouge penalty starts at the target's surface, well short of the hard check's
        # tolerance: a penalty settles past its lambda, and the wire dips deeper between the
        # checked configurations than at them
        self.gouge_lambda = 0.0
        # how far from the clay a wire sample between points is looked at: the deeper of the gouge
        # penalty and the free-motion margin, with the band and a millimetre
        self.between_reach = max(-self.gouge_lambda, float(p["free_workpiece_margin_m"])) \
            + max(float(p["penalty_band_m"]), 0.0) + EXACT_SLACK_M
        self.cutoff = max(float(p["distance_cutoff_m"]),
                          CUTOFF_OVER_MARGINS * (max(p["clearance_margin_m"], p["tool_obstacle_margin_m"],
                                                     p["free_workpiece_margin_m"]) + p["penalty_band_m"]))

    def exact_reach(self, lam: float, wire: bool = True) -> float:
        """How far from the clay (m, on d_W's scale) a sample's distance must be exact for a row
        of activation ``lam`` (+ the penalty band) on it: the wire's surface (``wire``: the sample
        lies on its centre line) or the sample itself, with a millimetre to spare. Past it the
        clay query's lower bound is enough: the row is inactive."""
        return max(lam + max(self.band, 0.0) + EXACT_SLACK_M + (self.wire_radius if wire else 0.0), 0.0)

    def one_sided(self, lam: float) -> Activation:
        """P_lambda with the penalty band (rows just above lambda enter the Gauss-Newton model)."""
        return Activation("one_sided", lam, self.band)

    def held(self, q: np.ndarray) -> np.ndarray:
        """q with the table at each stop on the angle of the point before it (:func:`.between.held`)."""
        return held(self, q)
