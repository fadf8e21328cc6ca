"""The solve step of a patch: Newton runs on its energy, phase by phase (Section 5.1).

:class:`PatchSolve` is the explicit schedule of one patch's solve: the energy model of the
current layout, the :class:`~.energy.Weights` of the phase (and of the repair rounds), the
floor of configurations between points the final checks have raised (:func:`.energy.densify`),
the phases run so far and the patch's progress line. Each run builds the model it minimises
from these; no run changes a model another holds.

:func:`solve_phases` runs the two phases, then the turntable's quantisation:

1. phase 1: pose matching (quadratic on TCP position and rotation of the cut points against the
   input toolpath) plus every constraint and secondary term, until converged;
2. phase 2: the pose term is faded out over ``fade_factors`` while surface matching (eq. 4) is on;
   one Newton run per factor;
3. the turntable angle on its grid (one value per cut, held during the cut; the free motion
   rounded point by point), the constraints checked again and, where the rounding broke one, the
   trajectory re-solved with the turntable fixed.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from ..core import log
from .energy import CONSTRAINT_TERMS, EnergyModel, Weights, densify, evaluate
from .hard import failures
from .solver import newton
from ..core.trajectory import FREE
from .turntable import quantise_turntable

#: a run has settled when its penalties are all but zero: below what a 0.1 mm violation of one
#: row costs at the constraint weight ((1e-4 m)^2)
SETTLED_VIOLATION_M2 = 1e-8


def phase_doc(name, res) -> dict:
    """The report entry of one Newton run."""
    return {"phase": name, "status": res.status, "reason": res.reason, "iterations": res.iterations,
            "evaluations": res.evaluations, "seconds": round(res.seconds, 3),
            "energy": {k: float(v) for k, v in sorted(res.energy.items())}, "total_energy": res.total}


class PatchSolve:
    """The schedule of one patch's solve (see the module docstring).

    cell, tool, clay, targets (N, 3), target_weights (N,), params: as for :class:`.energy.EnergyModel`;
    label names the patch in messages, ``shown_as`` on its progress line (default: the label)."""

    def __init__(self, cell, tool, clay, targets, target_weights, params: dict, label: str,
                 shown_as: str | None = None):
        self.cell, self.tool, self.clay, self.p, self.label = cell, tool, clay, params, label
        self.targets, self.target_weights = targets, target_weights
        self.weights = Weights()
        self.floor: dict = {}
        self.phases: list = []
        self.model: EnergyModel | None = None
        self._checked: dict = {}
        self.progress = log.Progress(label if shown_as is None else shown_as, 0)

    def renew(self, layout, q_turns: np.ndarray, keep_floor: bool = False) -> None:
        """The energy of ``layout`` with the table's turns of q_turns from now on; the floor of
        between-point configurations is kept on the same layout, or with ``keep_floor`` (a layout
        with the same points, its stops moved: its intervals are the same)."""
        if self.model is None or not (keep_floor or layout is self.model.layout):
            self.floor = {}
        self.model = EnergyModel(self.cell, self.tool, layout, self.clay, self.targets, self.target_weights, self.p,
                                 q_turns=q_turns, weights=self.weights)

    @property
    def layout(self):
        return self.model.layout

    def _settled(self, weights: Weights):
        limit = SETTLED_VIOLATION_M2 * self.p["constraint_weight_per_m2"]

        def settled(asm):
            violation = sum(asm.energy[k] / weights.factor(k) for k in CONSTRAINT_TERMS if k in asm.energy)
            return violation < limit
        return settled

    def run(self, q: np.ndarray, fixed: np.ndarray, name: str, iterations: int, doc: str | None = None):
        """One Newton run from q (T, nq) with ``fixed`` (T, nq) held, on the energy at the current
        weights, its configurations between points planned for q's steps; with ``doc``, its report
        entry joins the phases. Returns the solver's result."""
        model = self.model.with_weights(self.weights).planned(q, self.floor)
        data = model.create_data()
        self.progress.extend(iterations, name)
        r = newton(lambda x, d: evaluate(model, data, x, d)[0], q, fixed, self.p, f"{self.label} {name}",
                   iterations, settled=self._settled(self.weights), bounds=(self.cell.lower, self.cell.upper),
                   progress=self.progress)
        self.progress.update(int(iterations) - r.iterations)      # the iterations the run did not need
        if doc is not None:
            self.phases.append(phase_doc(doc, r))
        return r

    def figures(self, q: np.ndarray):
        """The constraint figures at q, at the final check's dense plan; the intervals between points
        where it fails become as dense in the runs after (``fig.densified``: how many)."""
        ch = self._checked
        if ch and ch["model"] is self.model and np.array_equal(ch["q"], q):
            # q checked already on this energy (a quantisation that changed nothing, a repair with
            # nothing to repair): the same figures, and its intervals are dense already
            return replace(ch["fig"], densified=0)
        verdict = self.model.with_weights(self.weights).planned(q, verdict=True)
        fig = verdict.figures(q)
        self.floor, fig.densified = densify(self.floor, verdict.plan, fig.between_failing)
        self._checked = {"model": self.model, "q": q.copy(), "fig": fig}
        return fig


def phase_fixed(cell, layout) -> np.ndarray:
    """(T, nq) bool: what the phases hold: the rest poses, and the table on free motion (the cell
    turns it only at the stops: on free motion it is the neighbouring cut's)."""
    fixed = np.repeat(layout.fixed[:, None], cell.nq, axis=1)
    if cell.has_turntable:
        fixed[layout.segment == FREE, -1] = True
    return fixed


def held_fixed(cell, layout) -> np.ndarray:
    """(T, nq) bool: what the repair holds: the rest poses, and the table on its grid everywhere."""
    f = np.repeat(layout.fixed[:, None], cell.nq, axis=1)
    if cell.has_turntable:
        f[:, -1] = True
    return f


def _phase_two(ps: PatchSolve, q, fixed):
    """Fade the pose term over ``fade_factors`` with surface matching on: one run per factor, one
    report entry for them all."""
    p = ps.p
    iterations, seconds, evaluations, status, r = 0, 0.0, 0, "converged", None
    for f in p["fade_factors"]:
        ps.weights = Weights(float(f), 1.0, ps.weights.scale)
        r = ps.run(q, fixed, f"phase 2 (pose x{f:g})", p["phase2_iterations"])
        q = r.q
        iterations += r.iterations
        seconds += r.seconds
        evaluations += r.evaluations
        status = r.status
    if p["fade_factors"]:
        doc = phase_doc("2", r)
        doc["iterations"], doc["seconds"], doc["evaluations"] = iterations, round(seconds, 3), evaluations
        doc["status"] = status
        ps.phases.append(doc)
    return q


def _quantised(ps: PatchSolve, q, fixed):
    """q with the turntable on its grid; re-solved with it fixed where the rounding broke a hard
    constraint that held (or broke more of them)."""
    cell, p, layout = ps.cell, ps.p, ps.layout
    before = failures(ps.figures(q), layout, p)
    qq, layout = quantise_turntable(cell, q, layout, ps.tool, ps.clay)
    ps.renew(layout, qq, keep_floor=True)
    after = failures(ps.figures(qq), layout, p)
    if len(after) > len(before) or (after and not before):
        fixed_tt = fixed.copy()
        fixed_tt[:, -1] = True
        qq = ps.run(qq, fixed_tt, "re-solve (turntable on grid)", p["phase2_iterations"], doc="quantised").q
    return qq


def solve_phases(ps: PatchSolve, q: np.ndarray) -> np.ndarray:
    """Phase 1, phase 2 and the turntable's quantisation from the seed q (T, nq); the result."""
    fixed = phase_fixed(ps.cell, ps.layout)
    ps.progress.expect(ps.p["phase1_iterations"] + len(ps.p["fade_factors"]) * ps.p["phase2_iterations"])
    ps.weights = Weights(1.0, 0.0, ps.weights.scale)
    q = ps.run(q, fixed, "phase 1", ps.p["phase1_iterations"], doc="1").q
    q = _phase_two(ps, q, fixed)
    if ps.cell.has_turntable:
        q = _quantised(ps, q, fixed)
    return q
