"""The energy E = E_prime + E_constr + E_sec (eq. 3) of one patch's trajectory, as an immutable
model (Pinocchio's Model: what the energy is) apart from the scratch of its evaluations
(:class:`~.data.EnergyData`).

An :class:`EnergyModel` is the patch's geometry (:class:`~.patch_geometry.PatchGeometry`), the
:class:`Weights` of the solve's phase and repair round, the :class:`~.between.BetweenPlan` of
the configurations between points, and the list of its terms, each a small object (its rows,
its weight, its activation) that adds itself to the banded assembly. A phase, a repair round or
a denser plan builds a new model (:meth:`EnergyModel.with_weights`, :meth:`EnergyModel.planned`);
none changes one behind its caller.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, field
from types import MappingProxyType

import numpy as np

from ..residuals import Assembly
from .collision import RobotSpheres, TableTurns, ToolObstacles, ToolWorkpiece
from .limits import CutTiming, JointLimits, LimitsBetween
from .matching import PoseMatch, SurfaceMatch
from .secondary import Interpolation, JointStep, Orthogonal, Regularisation, Smooth, ToolStep, TurntableHold
from .between import BetweenPlan, plan_between, stencils
from .between_rows import BetweenClearance
from .data import EnergyData
from .figures import Figures
from .patch_geometry import PatchGeometry

#: the penalty terms of the hard constraints (their energy is zero where every one holds)
CONSTRAINT_TERMS = ("limits", "self", "obstacles", "robot_workpiece", "tool_obstacles", "free_workpiece", "gouge",
                    "interpolation")
#: the Assembly keeps this many block bands: the between rows' stencils span four points
BANDS = 3
#: a repair round raises the weight of a failing constraint's penalty by this factor
PENALTY_RAISE = 10.0


@dataclass(frozen=True)
class Weights:
    """The factors of a solve's phase: on the pose term (phase 1: 1, faded in phase 2), on surface
    matching (phase 2: 1), and per penalty term (raised by the repair rounds)."""

    pose: float = 1.0
    match: float = 0.0
    scale: MappingProxyType = field(default_factory=lambda: MappingProxyType({}))

    def factor(self, name: str) -> float:
        """The repair's factor on term ``name``'s weight."""
        return self.scale[name] if name in self.scale else 1.0

    def raised(self, names) -> "Weights":
        """These weights with the penalties ``names`` PENALTY_RAISE times stronger."""
        scale = dict(self.scale)
        for name in names:
            scale[name] = PENALTY_RAISE * self.factor(name)
        return Weights(self.pose, self.match, MappingProxyType(scale))


def build_terms(g: PatchGeometry, w: Weights) -> tuple:
    """The terms of the geometry ``g`` at the weights ``w``, in the order they add to the assembly
    (the order of a sum of floating-point numbers is part of its value)."""
    p = g.p
    wc = p["constraint_weight_per_m2"]
    out = []
    if w.pose > 0 and len(g.pose_rows):
        out.append(PoseMatch(w.pose * p["pose_weight_per_m2"], g.pose_rows, g.pose_w,
                                      p["pose_rotation_length_m"]))
    out.append(JointLimits(p["joint_limit_weight_per_rad2"], p["joint_limit_margin_rad"]))
    out.append(RobotSpheres(wc, p["clearance_margin_m"]))
    if g.obstacles:
        out.append(ToolObstacles(wc, p["tool_obstacle_margin_m"]))
    out.append(ToolWorkpiece(wc))
    if g.turns:
        out.append(TableTurns(wc))
    if len(g.pieces):
        out.append(BetweenClearance(wc))
    out.append(LimitsBetween(p["joint_limit_weight_per_rad2"], p["joint_limit_margin_rad"]))
    if p["cut_timing_weight"] > 0 and (len(g.timing_points) or len(g.timing_steps)):
        out.append(CutTiming(p["cut_timing_weight"], p["cut_timing_margin"]))
    n_sec = len(g.secondary)
    if len(g.orth_rows) and p["orthogonal_weight_per_m"] > 0:
        out.append(Orthogonal(p["orthogonal_weight_per_m"] / n_sec, g.orth_rows,
                                        p["orthogonal_tolerance_m"], p["orthogonal_tau_m"]))
    if len(g.smooth_rows) and p["smooth_weight_per_m"] > 0:
        out.append(Smooth(p["smooth_weight_per_m"] / n_sec, g.smooth_rows, p["smooth_tolerance_m"],
                                    p["smooth_tau_m"]))
    out.append(JointStep(p["joint_step_weight_per_m2"]))
    eps = float(p["interpolation_error_m"])
    if eps > 0 and len(g.engaged_steps):
        out.append(Interpolation(wc, eps))
    out.append(ToolStep(p["tool_step_weight_per_m2"] / n_sec))
    out.append(Regularisation(p["regularisation_weight_per_m2"] / n_sec))
    if len(g.hold_rows):
        out.append(TurntableHold(p["turntable_hold_weight_per_rad2"]))
    if w.match > 0 and len(g.sweep.F):
        out.append(SurfaceMatch(w.match * p["match_weight"], p["match_tau_m"]))
    return tuple(out)


class EnergyModel(PatchGeometry):
    """The energy of one patch: its geometry (the parameters of :class:`PatchGeometry`), the
    ``weights`` of the phase, the ``plan`` of configurations between points (None: none yet,
    :meth:`planned` makes one) and ``terms``. Immutable once built."""

    def __init__(self, cell, tool, layout, clay, targets, target_weights, params, q_turns=None,
                 weights: Weights = Weights(), plan: BetweenPlan | None = None):
        super().__init__(cell, tool, layout, clay, targets, target_weights, params, q_turns)
        self.weights, self.plan = weights, plan
        self.terms = build_terms(self, weights)
        self._frozen = True

    def __setattr__(self, name, value):
        if getattr(self, "_frozen", False):
            raise AttributeError(f"an EnergyModel is immutable: build a new one (with_weights, planned), not {name}")
        super().__setattr__(name, value)

    def _replace(self, **fields) -> "EnergyModel":
        new = copy.copy(self)
        for k, v in fields.items():
            object.__setattr__(new, k, v)
        return new

    def with_weights(self, weights: Weights) -> "EnergyModel":
        """The same energy at other weights (its plan kept)."""
        return self._replace(weights=weights, terms=build_terms(self, weights))

    def with_plan(self, plan: BetweenPlan) -> "EnergyModel":
        return self._replace(plan=plan)

    def planned(self, q: np.ndarray, floor=None, verdict: bool = False) -> "EnergyModel":
        """The model with the configurations between points planned for the steps of q (T, nq)
        (:func:`.between.plan_between`)."""
        return self.with_plan(plan_between(self, q, floor, verdict))

    def require_plan(self) -> BetweenPlan:
        if self.plan is None:
            raise ValueError("the configurations between points are not planned: use model.planned(q)")
        return self.plan

    def stencils(self, q: np.ndarray, derivatives: bool = True, plan=None):
        """:func:`.between.stencils` at ``plan`` (start, first, last, fraction), or at the model's plan."""
        return stencils(self, q, derivatives, self.require_plan().stencil_plan if plan is None else plan)

    def create_data(self) -> EnergyData:
        return EnergyData(self)

    def evaluate(self, q: np.ndarray, derivatives: bool = True, figures: bool = False, data=None):
        """:func:`evaluate` with ``data`` (a fresh one when None)."""
        return evaluate(self, self.create_data() if data is None else data, q, derivatives, figures)

    def figures(self, q: np.ndarray, data=None) -> Figures:
        """The constraint figures at q (least clearances and where)."""
        return self.evaluate(q, derivatives=False, figures=True, data=data)[1]


def evaluate(model: EnergyModel, data: EnergyData, q: np.ndarray, derivatives: bool = True, figures: bool = False):
    """Energy of q (T, nq): an Assembly (energy per term, with gradient and Gauss-Newton Hessian
    when ``derivatives``) and, when ``figures``, the constraint Figures (else None)."""
    asm = Assembly(model.T, model.nq, bands=BANDS, scale=model.weights.scale)
    fig = Figures(model.T) if figures else None
    data.compute(model, q, derivatives, figures)
    for term in model.terms:
        term.add(model, data, asm, fig)
    return asm, fig
