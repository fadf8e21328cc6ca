"""The repair step of a patch solve: what still fails after the phases.

Penalty continuation (:func:`repair`): while a hard constraint still fails, up to ``repair_rounds``
more runs raise the weight of the failing constraints' penalties tenfold each: a penalty only
approximates its constraint, by a residual violation that shrinks as its weight grows. Only
those: raising every penalty would make the soft bound of eq. 8 (``interpolation``,
unsatisfiable where a cut turns fast) the bulk of the energy, and the repair of a gouge would go
to it. What the penalties cannot fix, the rebuild rounds (:func:`rebuild_rounds`) take out of the
trajectory (:mod:`.rebuild`) before solving again.
"""

from __future__ import annotations

from ..core import log
from .clearances import free_clearance
from .hard import failures
from .rebuild import rebuild
from .solve import PatchSolve, held_fixed
from .turntable import quantise_turntable

#: a raised weight whose violation shrank by less than this factor since is not raised again
SHRINK_TO_RAISE = 0.75


def penalties_to_raise(deficit: dict, last: dict) -> list:
    """The terms of ``deficit`` (term -> its worst violation beyond its hard limit, > 0) whose
    penalty weight the repair raises: those it has not raised yet (``last``: term -> the violation
    when it last did) and those whose violation shrank by a quarter since. A weight raised once
    that did not shrink its violation is not raised again: moving points does not clear it (a
    self-contact between two free points can stay put while its raised weight pushes a joint past
    its limit); the path has to change, which the rebuild does."""
    return sorted(t for t, d in deficit.items() if t not in last or d < SHRINK_TO_RAISE * last[t])


def _deficits(fails: list) -> dict:
    """term -> the worst violation beyond its hard limit among ``fails``."""
    deficit = {}
    for f in fails:
        d = f["limit"] - f["value"]
        deficit[f["term"]] = max(deficit[f["term"]], d) if f["term"] in deficit else max(0.0, d)
    return deficit


def _describe(fails: list) -> str:
    return "; ".join(f"{f['constraint']} " + (f"{f['value']:.3g} rad" if f['constraint'].endswith("_rad")
                                              else f"{f['value'] * 1e3:.3g} mm")
                     + f" at point {f['point']} ({f['segment']})" for f in fails)


def repair(ps: PatchSolve, q, fixed, tag: str = ""):
    """Penalty continuation from q (T, nq) with ``fixed`` held (the turntable on its grid): raise
    the failing penalties (:func:`penalties_to_raise`) and solve again, while something fails and
    raising helps, or the final check found intervals between points the energy checked more
    sparsely (news to it, not a penalty too weak: solve again with those intervals dense)."""
    p, label = ps.p, ps.label
    last = {}            # term -> its violation when its weight was last raised
    for _ in range(int(p["repair_rounds"])):
        fig_now = ps.figures(q)
        fails = failures(fig_now, ps.layout, p)
        deficit = _deficits(fails)
        if fails:
            log.info(f"{label}: still failing: " + _describe(fails))
        failing = penalties_to_raise(deficit, last)
        fresh = fig_now.densified
        if deficit and not failing and not fresh:
            log.info(f"{label}: the repair stops: raising the weights of {', '.join(sorted(deficit))} "
                     f"did not shrink their violation")
        if not failing and not fresh:
            break
        last.update((t, deficit[t]) for t in failing)
        ps.weights = ps.weights.raised(failing)
        scales = " ".join(f"{k} x{v:g}" for k, v in sorted(ps.weights.scale.items()))
        if not failing:
            scales += f", {fresh} intervals dense"
        q = ps.run(q, fixed, f"{tag}repair ({scales})", p["phase2_iterations"], doc=f"{tag}repair {scales}").q
    return q


def rebuild_rounds(ps: PatchSolve, q, fig, fails: list, cut_paths: list):
    """Up to ``rebuild_rounds`` times while a hard constraint fails: rebuild the trajectory around
    its failing points (:func:`.rebuild.rebuild`: split or leave out the failing cuts, plan the
    failing free runs again), solve and repair again. Returns (q, figures, failures, the report
    entries of the cut points left out)."""
    cell, tool, p, label = ps.cell, ps.tool, ps.p, ps.label
    dropped_cuts = []
    for _ in range(int(p["rebuild_rounds"])):
        if not fails:
            break
        plan = rebuild(cell, tool, q, ps.layout, fig, p, free_clearance(cell, tool, ps.clay, p), cut_paths)
        if plan is None:
            break
        n_before = len(cut_paths)
        q, layout, cut_paths, gone = plan
        dropped_cuts += [{"path": int(k), "first": int(i), "end": int(j), "constraints": names}
                         for (k, i, j), names in gone]
        if gone:
            log.warn(f"{label}: {sum(j - i for (_, i, j), _ in gone)} cut points of {len({k for (k, _, _), _ in gone})} "
                     f"of {n_before} cuts left out ({len(cut_paths)} cuts now): they (or the free motion to them) still "
                     f"break a hard constraint ({', '.join(sorted({n for _, ns in gone for n in ns}))})")
        if cell.has_turntable:            # planned free runs turn the table between grid angles
            q, layout = quantise_turntable(cell, q, layout, tool, ps.clay)
        ps.renew(layout, q)
        r = ps.run(q, held_fixed(cell, layout), "rebuilt", p["phase2_iterations"], doc="rebuilt")
        q = repair(ps, r.q, held_fixed(cell, layout), "rebuilt ")
        fig = ps.figures(q)
        fails = failures(fig, layout, p)
    return q, fig, fails, dropped_cuts
