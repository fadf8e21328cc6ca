"""Optimise the cuts of one patch, then of every patch in turn (Section 5).

:func:`optimise_patch` runs the two phases of Section 5.1 on one patch:

1. phase 1: pose matching (quadratic on TCP position and rotation of the cut points against the
   input toolpath) plus every constraint and secondary term, until converged;
2. phase 2: the pose term is faded out over ``fade_factors`` while surface matching (eq. 4) is on;
   one Newton run per factor.

Then the turntable angle is quantised to its grid (one value per cut, held during the cut; the
free motion rounded point by point), the constraints are checked again and, where the rounding
broke one, the trajectory is re-solved with the turntable fixed. Where a hard constraint
still fails, up to ``repair_rounds`` more runs raise the weight of the failing constraints'
penalties tenfold each (penalty continuation): a penalty only approximates its constraint, by a
residual violation that shrinks as its weight grows. Only those: raising every penalty made the
soft bound of eq. 8 (``interpolation``, unsatisfiable where a cut turns fast) the bulk of the
energy, and the repair of a gouge then went to it.

:func:`optimise_patches` carves the workpiece after each patch (:class:`.geometry.Clay`), so that
later patches avoid the clay the earlier ones left.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace

import numpy as np

from ..core import log
from ..robot.tool import pose_matrices
from . import free_motion
from ..geometry.clay import Clay
from ..robot.clearance import sphere_clearance_arrays
from .problem import CONSTRAINT_TERMS, PatchProblem
from .reach import body_clearance, clean_runs, reachable_runs, split_by_configuration, split_paths
from .solver import newton, single_blas_thread
from ..core.trajectory import CUT, FREE, INTER
from .layout import Layout, build_layout, lead_poses, resample_path
from .seed import assemble, seed
from .turns import continuous, short_turns

KIND = {FREE: "free", INTER: "inter", CUT: "cut"}


def target_samples(V: np.ndarray, F: np.ndarray, faces: np.ndarray, n: int, seed_: int, offset: float = 0.0):
    """n area-uniform random points on the faces ``faces`` of (V, F), and their weights (n,) summing to 1.

    Every face's vertices are included too (so small patches are covered); seeded, deterministic.
    ``offset`` (m) moves each sample along its face's outward normal: surface matching (eq. 4) pulls
    the wire's centre line onto the samples, so offsetting them by the wire radius puts the wire's
    cutting edge, not its centre, on the target.
    """
    faces = np.asarray(faces, dtype=np.int64)
    tri = V[F[faces]]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    rng = np.random.default_rng(seed_)
    pick = rng.choice(len(faces), size=n, p=area / area.sum())
    u, v = rng.random(n), rng.random(n)
    flip = u + v > 1
    u[flip], v[flip] = 1 - u[flip], 1 - v[flip]
    t = tri[pick]
    P = t[:, 0] + u[:, None] * (t[:, 1] - t[:, 0]) + v[:, None] * (t[:, 2] - t[:, 0])
    if offset:
        nrm = np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])
        P = P + offset * nrm / np.maximum(np.linalg.norm(nrm, axis=1), 1e-300)[:, None]
    return P, np.full(n, 1.0 / n)


#: figure name -> (hard limit, what it is, the energy term that penalises it). A figure below its
#: limit is a hard-constraint failure.
HARD = {
    "joint_limit_margin_rad": (0.0, "joint limit", "limits"),
    "joint_limit_margin_between_rad": (0.0, "joint limit between points (on the joint curve retime follows)",
                                       "limits"),
    "self_m": (0.0, "robot self-collision", "self"),
    "robot_obstacle_m": (0.0, "robot vs obstacle", "obstacles"),
    "robot_workpiece_m": (0.0, "robot vs workpiece", "robot_workpiece"),
    "tool_obstacle_m": (0.0, "tool vs obstacle", "tool_obstacles"),
    "free_tool_workpiece_m": (0.0, "tool in free motion vs workpiece", "free_workpiece"),
    "gouge_m": (None, "tool penetrating the target", "gouge"),
    "free_tool_workpiece_between_m": (0.0, "tool in free motion vs workpiece, between points", "free_workpiece"),
    "turn_tool_workpiece_m": (0.0, "tool vs workpiece while the table turns", "free_workpiece"),
    "self_between_m": (0.0, "robot self-collision between points (off cuts, swinging cut steps)", "self"),
    "robot_obstacle_between_m": (0.0, "robot vs obstacle between points (off cuts, swinging cut steps)", "obstacles"),
    "robot_workpiece_between_m": (0.0, "robot vs workpiece between points (off cuts, swinging cut steps)", "robot_workpiece"),
    "gouge_between_m": (None, "tool penetrating the target, between points", "gouge"),
}


def hard_limit(name: str, params) -> float:
    """The least value figure ``name`` of :data:`HARD` may take (the gouge's from the settings)."""
    limit = HARD[name][0]
    return -params["gouge_tolerance_m"] if limit is None else limit


def failures(fig, layout, params) -> list[dict]:
    """Hard constraints that fail at the figures ``fig``: what, least value, where."""
    out = []
    for name, (_, what, term) in HARD.items():
        if name not in fig.values:
            continue
        lim = hard_limit(name, params)
        value, t = fig.values[name]
        if value < lim - 1e-9:
            out.append({"constraint": name, "what": what, "term": term, "value": value, "limit": lim, "point": t,
                        "segment": KIND[int(layout.segment[t])], "cut_id": int(layout.cut_id[t])})
    return out


@dataclass
class PatchResult:
    q: np.ndarray
    layout: object
    phases: list = field(default_factory=list)
    figures: dict = field(default_factory=dict)
    failures: list = field(default_factory=list)
    unreachable: list = field(default_factory=list)
    seconds: float = 0.0
    status: str = "converged"
    dropped: list = field(default_factory=list)   #: (path index, first, end) cut points no pose reaches clear
    dropped_cuts: list = field(default_factory=list)   #: cut points left out after failing: report dicts
    split_paths: list = field(default_factory=list)    #: paths cut in pieces one configuration each carries


def _phase_doc(name, res):
    return {"phase": name, "status": res.status, "iterations": res.iterations, "evaluations": res.evaluations,
            "seconds": round(res.seconds, 3),
            "energy": {k: float(v) for k, v in sorted(res.energy.items())}, "total_energy": res.total}


def optimise_patch(cell, tool, paths: list, clay: Clay, patch_faces: np.ndarray, params: dict,
                   label: str = "patch", q_start: np.ndarray | None = None) -> PatchResult:
    """Optimise one patch.

    paths : list of (path index, position (n, 3), rotation (n, 3, 3)) of its cuts, in order
    clay : target and current workpiece; patch_faces : faces of T* (this patch, with overlap)
    params : the cell's ``optimise`` section with defaults
    """
    t0 = time.perf_counter()
    p = params
    paths = [(k, *resample_path(P, R, p["cut_point_spacing_m"])) for k, P, R in paths]
    # points whose handle and wrist meet an obstacle or the workpiece at every table angle and tilt
    # are beyond any configuration (:mod:`.reach`): cut the rest, say which were left
    clear = [body_clearance(cell, tool, clay, P, R, p["seed_tilt_deg"]) for _, P, R in paths]
    first_path = paths[0][0] if paths else -1
    paths, dropped, run_starts = reachable_runs(paths, [c >= 0.0 for c in clear])
    if dropped:
        n_drop = sum(b - a for _, a, b in dropped)
        log.warn(f"{label}: {n_drop} of {n_drop + sum(len(P) for _, P, _ in paths)} cut points left uncut: "
                 f"the handle and wrist would meet an obstacle or the workpiece at every turntable angle "
                 f"and tilt (first: path {dropped[0][0]}, points {dropped[0][1]}-{dropped[0][2] - 1})")
    # a cut no one configuration (branch, table angle, tilt) carries clear is cut in pieces that one does
    n_runs = len(paths)
    paths, run_starts, hints, left = split_by_configuration(cell, tool, clay, paths, run_starts, p)
    split = split_paths(paths, run_starts)
    if len(paths) > n_runs or left:
        log.progress(f"{label}: {n_runs} cuts become {len(paths)}: no one IK branch, turntable angle and tilt "
                     f"carries each whole clear of the table, the workpiece and the robot itself"
                     + (f"; {sum(b - a for _, a, b in left)} cut points no configuration carries clear are left uncut"
                        if left else ""))
        dropped = sorted(dropped + left)
    if not paths:
        rest = cell.rest_q if q_start is None else q_start
        lay = Layout(np.array([FREE], np.int8), np.array([-1], np.int64), np.full((1, 3), np.nan),
                     np.full((1, 3, 3), np.nan), np.array([True]), [])
        # nothing of the patch can be cut: a failure, not a quiet empty program
        fail = {"constraint": "reach", "what": "no cut point reachable clear: the handle and wrist (or the whole "
                "robot, at every IK branch) meet an obstacle, the workpiece or the robot at every turntable angle "
                "and tilt", "term": None,
                "value": float(max((c.max() for c in clear if len(c)), default=-np.inf)), "limit": 0.0,
                "point": 0, "segment": "cut", "cut_id": int(first_path)}
        out = PatchResult(np.asarray(rest, float)[None].copy(), lay, failures=[fail],
                          seconds=time.perf_counter() - t0, status="unreachable", dropped=dropped)
        out.problem = None
        return out
    layout0 = build_layout(paths, p)
    cap = p["clearance_margin_m"]   # enough clearance: then smoothness and least travel decide the branch

    scored = {}     # the seed's tries often land on the same joints (posture seeds of one branch)

    # distances past the cap are not resolved: the score is min(cap, clearance) either way
    def many(runs):
        """min(cap, least clearance) of each run (N_r, nq), the runs not scored yet in one distance
        query (each configuration's clearance is its own, so a run's score is the same alone)."""
        todo = {r.tobytes(): r for r in runs if r.tobytes() not in scored}
        if todo:
            Q = list(todo.values())
            least = np.min(list(sphere_clearance_arrays(cell, tool, clay, np.concatenate(Q), cap).values()), axis=0)
            for key, v in zip(todo, np.split(least, np.cumsum([len(r) for r in Q])[:-1])):
                scored[key] = min(cap, float(v.min()))
        return [scored[r.tobytes()] for r in runs]

    def score(q_run):
        return many([q_run])[0]

    score.enough, score.many = cap, many
    q, layout, unreachable = seed(cell, tool, layout0, p, q_start, score=score,
                                  clearance=free_clearance(cell, tool, clay, p), hints=hints)
    layout.stop = free_motion.turn_stops(cell, tool, clay, q, layout)
    V, F = clay.sd.V, clay.sd.F
    targets, weights = target_samples(V, F, patch_faces, int(p["match_samples"]), int(p["seed"]),
                                      offset=0.5 * tool.wire_diameter)
    prob = PatchProblem(cell, tool, layout, clay, targets, weights, p, q_turns=q)
    fixed = np.repeat(layout.fixed[:, None], cell.nq, axis=1)
    if cell.has_turntable:
        # the cell turns the table only at the stops: on free motion it is the neighbouring cut's
        fixed[layout.segment == FREE, -1] = True
    log.progress(f"{label}: {layout.T} trajectory points ({int((layout.segment == CUT).sum())} cut, "
                 f"{len(layout.cuts)} cuts), {len(targets)} target samples")
    phases = []
    # phase 1
    prob.pose_weight, prob.match_weight = 1.0, 0.0
    ev = lambda x, d: prob.evaluate(x, d)[0]  # noqa: E731

    def settled(asm):
        # the penalties all but zero: below what a 0.1 mm violation of one row would cost
        violation = sum(asm.energy.get(k, 0.0) / prob.penalty_scale.get(k, 1.0) for k in CONSTRAINT_TERMS)
        return violation < 1e-8 * p["constraint_weight_per_m2"]

    def solve(q, fixed_, label_, iterations):
        prob.plan_between(q)
        return newton(ev, q, fixed_, p, label_, iterations, settled=settled, bounds=(cell.lower, cell.upper))

    checked = {}        # the problem and q of the last check, and its figures

    def figures(q):
        if checked and checked["prob"] is prob and np.array_equal(checked["q"], q):
            # q checked already on this problem (after a quantisation that changed nothing, a repair
            # with nothing to repair): the same figures, and its intervals are dense already
            return replace(checked["fig"], densified=0)
        prob.plan_between(q, verdict=True)      # the configurations between points for q's own steps
        fig = prob.figures(q)
        fig.densified = prob.densify(fig.between_failing)       # the next runs see what this check found
        checked.update(prob=prob, q=q.copy(), fig=fig)
        return fig

    def renewed(old, layout_, q_):
        """The problem of ``layout_`` with the table's turns of q_, the state ``old`` has gathered kept."""
        new = PatchProblem(cell, tool, layout_, clay, targets, weights, p, q_turns=q_)
        new.penalty_scale, new.pose_weight, new.match_weight = old.penalty_scale, old.pose_weight, old.match_weight
        if layout_ is old.layout:
            new.between_floor = old.between_floor
        return new

    r = solve(q, fixed, f"{label} phase 1", p["phase1_iterations"])
    phases.append(_phase_doc("1", r))
    q = r.q
    # phase 2: fade the pose term, match the surface
    r2_it, r2_s, r2_e, status2 = 0, 0.0, 0, "converged"
    for f in p["fade_factors"]:
        prob.pose_weight, prob.match_weight = float(f), 1.0
        r = solve(q, fixed, f"{label} phase 2 (pose x{f:g})", p["phase2_iterations"])
        q = r.q
        r2_it += r.iterations
        r2_s += r.seconds
        r2_e += r.evaluations
        status2 = r.status
    if p["fade_factors"]:
        doc = _phase_doc("2", r)
        doc["iterations"], doc["seconds"], doc["evaluations"] = r2_it, round(r2_s, 3), r2_e
        doc["status"] = status2
        phases.append(doc)
    # turntable quantisation, re-check, re-solve with it fixed where that broke something
    if cell.has_turntable:
        before = failures(figures(q), layout, p)
        qq = quantise_turntable(cell, q, layout, tool, clay)
        prob = renewed(prob, layout, qq)
        after = failures(figures(qq), layout, p)
        if len(after) > len(before) or (after and not before):
            fixed_tt = fixed.copy()
            fixed_tt[:, -1] = True
            r = solve(qq, fixed_tt, f"{label} re-solve (turntable on grid)", p["phase2_iterations"])
            doc = _phase_doc("quantised", r)
            phases.append(doc)
            qq = r.q
        q = qq
    # penalty continuation: while a hard constraint still fails, raise the weights of the failing
    # penalties tenfold and solve again (the turntable held on its grid)
    def repair(q, fixed_now, tag=""):
        last = {}            # term -> its violation when its weight was last raised
        for _ in range(int(p["repair_rounds"])):
            fig_now = figures(q)
            fails = failures(fig_now, layout, p)
            deficit = {}
            for f in fails:
                deficit[f["term"]] = max(deficit.get(f["term"], 0.0), f["limit"] - f["value"])
            if fails:
                log.info(f"{label}: still failing: " + "; ".join(
                    f"{f['constraint']} " + (f"{f['value']:.3g} rad" if f['constraint'].endswith("_rad")
                                             else f"{f['value'] * 1e3:.3g} mm")
                    + f" at point {f['point']} ({f['segment']})" for f in fails))
            failing = penalties_to_raise(deficit, last)
            # a failure between points where the energy checked fewer configurations than this
            # check is news to it, not a penalty too weak: solve again with those intervals dense
            # (the head's nose found a gouge between points at a new interval in each of three
            # rounds, and the third, compared with the second's, stopped the repair)
            fresh = fig_now.densified
            if deficit and not failing and not fresh:
                log.info(f"{label}: the repair stops: raising the weights of {', '.join(sorted(deficit))} "
                         f"did not shrink their violation")
            if not failing and not fresh:
                break
            last.update((t, deficit[t]) for t in failing)
            for term in failing:
                prob.penalty_scale[term] = 10.0 * prob.penalty_scale.get(term, 1.0)
            scales = " ".join(f"{k} x{v:g}" for k, v in sorted(prob.penalty_scale.items()))
            if not failing:
                scales += f", {fresh} intervals dense"
            r = solve(q, fixed_now, f"{label} {tag}repair ({scales})", p["phase2_iterations"])
            phases.append(_phase_doc(f"{tag}repair {scales}", r))
            q = r.q
        return q

    def held(layout_):
        f = np.repeat(layout_.fixed[:, None], cell.nq, axis=1)
        if cell.has_turntable:
            f[:, -1] = True
        return f

    q = repair(q, held(layout))
    fig = figures(q)
    fails = failures(fig, layout, p)
    dropped_cuts = []
    cut_paths = [(k, a, a + len(P_)) for (k, P_, _), a in zip(paths, run_starts)]   # (path, first, end) per cut
    for _ in range(int(p["rebuild_rounds"])):
        if not fails:
            break
        # what the penalties could not fix: cut the cuts that still fail on some of their own
        # points in the pieces that do not (leave out those with none), plan the free runs that
        # still fail again, and solve once more
        plan = rebuild(cell, tool, q, layout, fig, p, free_clearance(cell, tool, clay, p), cut_paths)
        if plan is None:
            break
        n_before = len(cut_paths)
        q, new_layout, cut_paths, gone = plan
        dropped_cuts += [{"path": int(k), "first": int(i), "end": int(j), "constraints": names}
                         for (k, i, j), names in gone]
        if gone:
            log.warn(f"{label}: {sum(j - i for (_, i, j), _ in gone)} cut points of {len({k for (k, _, _), _ in gone})} "
                     f"of {n_before} cuts left out ({len(cut_paths)} cuts now): they (or the free motion to them) still "
                     f"break a hard constraint ({', '.join(sorted({n for _, ns in gone for n in ns}))})")
        layout = new_layout
        if cell.has_turntable:            # planned free runs turn the table between grid angles
            q = quantise_turntable(cell, q, layout, tool, clay)
        prob = renewed(prob, layout, q)
        r = solve(q, held(layout), f"{label} rebuilt", p["phase2_iterations"])
        phases.append(_phase_doc("rebuilt", r))
        q = repair(r.q, held(layout), "rebuilt ")
        fig = figures(q)
        fails = failures(fig, layout, p)
    status = "infeasible" if fails else ("converged" if all(ph["status"] == "converged" for ph in phases)
                                         else phases[-1]["status"])
    out = PatchResult(q, layout, phases, {k: {"value": v[0], "point": v[1]} for k, v in sorted(fig.values.items())},
                      fails, unreachable, time.perf_counter() - t0, status, dropped, dropped_cuts, split)
    out.problem = prob
    return out


def penalties_to_raise(deficit: dict, last: dict) -> list:
    """The terms of ``deficit`` (term -> its worst violation beyond its hard limit, > 0) whose
    penalty weight the repair raises: those it has not raised yet (``last``: term -> the violation
    when it last did) and those whose violation shrank by a quarter since. A weight raised once
    that did not shrink its violation is not raised again: moving points does not clear it (a
    self-contact between two free points on the head's right cheek stayed at 1.8 mm from x10 to
    x1e12 while it pushed a joint 0.4 rad past its limit); the path has to change, which the
    rebuild does."""
    return sorted(t for t, d in deficit.items() if t not in last or d < 0.75 * last[t])


def failing_points(fig, params) -> dict:
    """Figure name of :data:`HARD` -> (T,) bool: the trajectory points where it fails at the
    figures ``fig`` (a between-point row counts at its interval's start, or at the free end of a
    step from a retract onto free motion); only the figures that fail somewhere."""
    masks = {name: fig.per_point[name] < hard_limit(name, params) - 1e-9 for name in HARD if name in fig.per_point}
    return {name: m for name, m in masks.items() if m.any()}


#: dropped_cuts' name for a cut left out because the planner found no clear free run to it
NO_CLEAR_RUN = "free_run_clearance"


def failing_cut_points(segment: np.ndarray, bad: np.ndarray) -> np.ndarray:
    """The cut points of one run (its inter + cut + inter points: ``segment`` (n,), ``bad`` (n,)
    bool, the points where a hard figure fails) to leave out: (m,) bool over its m cut points.

    A failing cut point goes, and so does the point after it: a between-point row counts at its
    interval's start, and a piece must not keep both ends of a failing interval. A failing approach
    takes the first cut point with it (the piece then starts one point on, with an approach of its
    own), a failing retract the last."""
    cut = np.flatnonzero(segment == CUT)
    m = bad[cut]
    drop = m | np.concatenate([[False], m[:-1]])
    if len(cut):
        drop[0] |= bool(bad[:cut[0]].any())
        drop[-1] |= bool(bad[cut[-1] + 1:].any())
    return drop


def split_failing_cuts(cell, tool, q: np.ndarray, layout, masks: dict, cut_paths: list, params: dict,
                       clearance, min_points: int = 2):
    """Each cut that fails on some of its points (``masks``: figure name -> (T,) bool, as
    :func:`failing_points` gives them) but keeps pieces of at least ``min_points`` clean cut points
    (:func:`failing_cut_points`), cut in those pieces instead of being left out whole: a wrist that
    swings through its singularity between two cut points, or a sweep that dips into the target
    over a few steps, costs those steps, not the cut.

    The pieces keep their points' configurations; a piece end that was not a cut end gets a new
    approach or retract (:func:`.structure.lead_poses`, its configurations by IK from the end's, on
    its turntable angle), and the free run between two pieces is planned (:func:`.free_motion.
    plan` with ``clearance``). The other cuts and the free runs between them keep their points.

    cut_paths : per cut of ``layout``, (path index, first, end) of its cut points in the path.
    Returns None when no cut splits, else (q' (T', nq), layout', masks' (the masks on the points
    of q' that came from q, False on the new ones), cut_paths', [((path, first, end), figure
    names)] of the cut points left out).
    """
    bad = np.logical_or.reduce(list(masks.values())) if masks else np.zeros(layout.T, bool)
    n_inter = int(params["inter_points"])
    lift, lead = params["inter_lift_m"], params["inter_lead_m"]
    ends, starts = (list(x) for x in zip(*free_motion.free_gaps(layout)))
    runs, origins, paths_out, left, split_after = [], [], [], [], []
    for c, (k, a, b) in enumerate(layout.cuts):
        seg = layout.segment[a:b]
        whole = (k, q[a:b], seg, layout.cut_id[a:b], layout.ref_position[a:b], layout.ref_rotation[a:b])
        if not bad[a:b].any():
            runs.append(whole), origins.append(np.arange(a, b)), paths_out.append(cut_paths[c])
            split_after.append(False)
            continue
        drop = failing_cut_points(seg, bad[a:b])
        pieces, dropped = clean_runs(~drop, min_points)
        if not pieces:                    # nothing clean enough is left: the rebuild leaves it out
            runs.append(whole), origins.append(np.arange(a, b)), paths_out.append(cut_paths[c])
            split_after.append(False)
            continue
        cut = np.flatnonzero(seg == CUT) + a
        path, first, end = cut_paths[c]
        names = sorted(name for name, m in masks.items() if m[a:b].any())
        for i0, i1 in pieces:
            P_cut, R_cut = layout.ref_position[cut[i0:i1]], layout.ref_rotation[cut[i0:i1]]
            # leads go on along the cut's travel; the seed may have half-turned the frames against it
            ahead = lead if float(R_cut[0][:, 0] @ (P_cut[-1] - P_cut[0])) >= 0.0 else -lead
            parts = []
            # the run's own approach where the piece starts the cut and the approach did not fail
            if i0 == 0 and not bad[a:cut[0]].any():
                parts.append((np.arange(a, cut[0]), None, None))
            else:
                P_in, R_in = lead_poses(P_cut[0], R_cut[0], n_inter, lift, ahead, into=True)
                parts.append((np.full(n_inter, -1), P_in, R_in))
            parts.append((cut[i0:i1], None, None))
            if i1 == len(cut) and not bad[cut[-1] + 1:b].any():
                parts.append((np.arange(cut[-1] + 1, b), None, None))
            else:
                P_out, R_out = lead_poses(P_cut[-1], R_cut[-1], n_inter, lift, ahead, into=False)
                parts.append((np.full(n_inter, -1), P_out, R_out))
            idx = np.concatenate([p[0] for p in parts])
            qs, Ps, Rs, segs = [], [], [], []
            for j, (where, P_new, R_new) in enumerate(parts):
                if P_new is None:
                    qs.append(q[where]), Ps.append(layout.ref_position[where])
                    Rs.append(layout.ref_rotation[where]), segs.append(layout.segment[where])
                    continue
                # IK from the cut end outward: the approach is solved backwards from the piece's first point
                q_end = q[cut[i0]] if j == 0 else q[cut[i1 - 1]]
                order = slice(None, None, -1) if j == 0 else slice(None)
                kw = {"turntable": float(q_end[-1])} if cell.has_turntable else {}
                q_new, ok = cell.ik(tool, pose_matrices(P_new[order], R_new[order]), q_seed=q_end, **kw)
                q_new = continuous(cell, np.asarray(q_new, dtype=float), q_end)
                q_new[~np.asarray(ok, bool)] = q_end          # unreached: the optimiser moves it from there
                qs.append(q_new[order]), Ps.append(P_new), Rs.append(R_new), segs.append(np.full(n_inter, INTER))
            runs.append((k, np.concatenate(qs), np.concatenate(segs).astype(np.int8), np.full(len(idx), k),
                         np.concatenate(Ps), np.concatenate(Rs)))
            origins.append(idx)
            paths_out.append((path, first + i0, first + i1))
            split_after.append(True)
        split_after[-1] = False           # the gap after the last piece is the cut's own
        left += [((path, first + i, first + j), names) for i, j in dropped]
    if not left:
        return None
    # the free runs: the old ones where both their ends are old, planned where two pieces of a cut
    # meet or a piece got a new approach or retract
    keep_free, gap_origin, g_old = [], [], 0
    for r in range(len(runs) + 1):
        if r > 0 and split_after[r - 1]:
            keep_free.append(None), gap_origin.append(None)
            continue
        g = g_old
        g_old += 1
        if (r > 0 and origins[r - 1][-1] < 0) or (r < len(runs) and origins[r][0] < 0):
            keep_free.append(None), gap_origin.append(None)
            continue
        keep_free.append((q[ends[g]:starts[g]], layout.stop[ends[g]:starts[g]]))
        gap_origin.append(np.arange(ends[g], starts[g]))
    q_new, lay_new = assemble(cell, tool, runs, q[0], params, clearance, keep_free)
    origin = np.full(lay_new.T, -1)
    origin[0], origin[-1] = 0, layout.T - 1
    for r, (_, a, b) in enumerate(lay_new.cuts):
        origin[a:b] = origins[r]
    for (e, s), o in zip(free_motion.free_gaps(lay_new), gap_origin):
        if o is not None:
            origin[e:s] = o
    masks_new = {name: np.where(origin >= 0, m[np.maximum(origin, 0)], False) for name, m in masks.items()}
    return q_new, lay_new, masks_new, paths_out, left


def rebuild(cell, tool, q: np.ndarray, layout, fig, params: dict, clearance, cut_paths: list):
    """The trajectory q (T, nq) with the cuts that fail on some of their own points cut in the
    pieces that do not (:func:`split_failing_cuts`), without the cuts that keep no such piece, and
    with the free runs that fail (or whose neighbours changed) planned again (:func:`.structure.
    assemble`); the other points keep their configurations. A failing free run for which the
    planner finds no clear way either takes the cut it leads to out too, and so does a run
    planned across left-out cuts (a bridge) that finds none.

    cut_paths : per cut, (path index, first, end) of its cut points in its path.
    Returns (q', layout', cut_paths' of its cuts, [((path, first, end), names of the failing
    figures)] of the cut points left out), or None when nothing would change or every cut fails."""
    masks = failing_points(fig, params)
    split = split_failing_cuts(cell, tool, q, layout, masks, cut_paths, params, clearance)
    left = []
    if split is not None:
        q, layout, masks, cut_paths, left = split
    bad = np.logical_or.reduce(list(masks.values())) if masks else np.zeros(layout.T, bool)
    n = len(layout.cuts)
    gone = []
    for c, (_, a, b) in enumerate(layout.cuts):
        names = sorted(k for k, m in masks.items() if m[a:b].any())
        if names:
            gone.append((c, names))
    if len(gone) == n:
        return None
    # free gap g lies before cut g (g = n: after the last), its points strictly between the runs
    ends, starts = (list(x) for x in zip(*free_motion.free_gaps(layout)))
    out = {c for c, _ in gone}
    replan = [bool(bad[ends[g]:starts[g]].any()) for g in range(n + 1)]
    # the failing free runs between two kept cuts, planned again; where the planner finds no
    # clear way either, the cut the run leads to (the last cut, for the run to the rest pose)
    # is left out, and the run from the cut before to the one after is planned instead
    plans = {}
    for g in range(n + 1):
        if not replan[g] or (g - 1) in out or g in out:
            continue
        q_from, q_to = q[ends[g] - 1], q[starts[g]]
        base = min(0.0, float(clearance(np.stack([q_from, q_to]))))
        plans[g] = free_motion.plan(cell, tool, q_from, q_to, q[0], clearance, params)
        if plans[g][1] < base - 1e-9:
            c = g if g < n else n - 1
            gone.append((c, sorted(k for k, m in masks.items() if m[ends[g]:starts[g]].any())))
            out.add(c)
    # a run across left-out cuts is planned here; where the planner finds no clear way, the cut
    # it leads to (the last kept cut, for the run to the rest pose) is left out too, and the run
    # from the cut before to the one after is planned instead (on the bunny's back the run that
    # bridged a left-out cut ran the wrist 39 mm into the upper arm, and the repair that followed
    # swung a joint 8.5 rad to get it out). The table turns the short way round between the kept
    # cuts (:func:`.structure.short_turns`): a kept cut may take its angle a whole turn on, and a
    # run whose two ends do not move by the same turn is planned again like a bridge
    def turned(x, t):
        x = np.array(x, dtype=float)
        if cell.has_turntable:
            x[..., -1] += t
        return x

    bridges = {}
    short = -1
    while short is not None and len(out) < n:
        kept, prev, short = [c for c in range(n) if c not in out], -1, None
        turn = dict(zip(kept, short_turns(cell, [q[a:b] for c, (_, a, b) in enumerate(layout.cuts) if c not in out],
                                          q[0], params["joint_limit_margin_rad"])))
        for c in kept + [n]:
            key = (prev, c, turn.get(prev, 0.0), turn.get(c, 0.0))
            if (c != prev + 1 or key[2] != key[3]) and key not in bridges:
                q_from, q_to = turned(q[ends[prev + 1] - 1], key[2]), turned(q[starts[c]], key[3])
                base = min(0.0, float(clearance(np.stack([q_from, q_to]))))
                bridges[key] = free_motion.plan(cell, tool, q_from, q_to, q[0], clearance, params)
                drop = c if c < n else prev       # (-1: rest to rest, nothing to leave out)
                if bridges[key][1] < base - 1e-9 and drop >= 0:
                    # named by what failed on the free points it bridges, else by the planner's verdict
                    span = slice(ends[prev + 1] - 1, starts[c] + 1)
                    free_pts = layout.segment[span] == FREE
                    gone.append((drop, sorted(k for k, m in masks.items() if (m[span] & free_pts).any())
                                 or [NO_CLEAR_RUN]))
                    out.add(drop)
                    short = drop
                    break
            prev = c
    gone.sort()
    if len(out) == n:
        return None
    kept = [c for c in range(n) if c not in out]
    if not out and not any(replan) and not any(turn.values()) and split is None:
        return None
    keep_free, prev = [], -1
    for c in kept + [n]:
        t = turn.get(c, 0.0)
        if c != prev + 1 or turn.get(prev, 0.0) != t:     # a bridge, or a run whose ends turned apart
            way, _, stop = bridges[prev, c, turn.get(prev, 0.0), t]
            run, at = free_motion.points(cell, tool, way, params, stop)
            keep_free.append((run, np.arange(len(run)) == (-1 if at is None else at)))
        elif not replan[c]:
            keep_free.append((turned(q[ends[c]:starts[c]], t), layout.stop[ends[c]:starts[c]]))
        else:                             # planned again, unless that is no clearer than what it has
            old = q[ends[c]:starts[c]]
            q_from, q_to = q[ends[c] - 1], q[starts[c]]
            way, clear, stop = plans[c]
            was = float(clearance(np.vstack([q_from[None], old, q_to[None]])))
            if clear >= min(0.0, was):
                run, at = free_motion.points(cell, tool, way, params, stop)
                keep_free.append((turned(run, t), np.arange(len(run)) == (-1 if at is None else at)))
            else:
                keep_free.append((turned(old, t), layout.stop[ends[c]:starts[c]]))
        prev = c
    runs = [(k, turned(q[a:b], turn[c]), layout.segment[a:b], layout.cut_id[a:b], layout.ref_position[a:b],
             layout.ref_rotation[a:b]) for c, (k, a, b) in enumerate(layout.cuts) if c not in out]
    q_new, lay_new = assemble(cell, tool, runs, q[0], params, clearance, keep_free)
    left = sorted(left + [(tuple(cut_paths[c]), names) for c, names in gone])
    return q_new, lay_new, [cut_paths[c] for c in kept], left


#: the robot's clearances in free motion are resolved up to this (m), beyond it reported as at
#: least it: the plans ask whether a run keeps its margin, and a near pair of links costs coal
#: calls on their primitives (:func:`.problem.sphere_clearance_arrays`)
FREE_RESOLVED_M = 0.02


def free_clearance(cell, tool, clay: Clay, params: dict):
    """clearance(q (N, nq)) -> least clearance minus margin (m) of configurations on a free run:
    the robot (its links' primitives, the handle's spheres) against obstacles, workpiece and
    itself, resolved up to FREE_RESOLVED_M, and 15 points along the wire against the workpiece W
    (the free-motion seed's test, :mod:`.free_motion`)."""
    lam, lam_f = params["clearance_margin_m"], params["free_workpiece_margin_m"]
    probe = free_motion.wire_probe(tool)
    r = 0.5 * tool.wire_diameter

    def per_config(q):
        spheres = np.min(list(sphere_clearance_arrays(cell, tool, clay, q, cutoff=FREE_RESOLVED_M).values()),
                         axis=0) - lam
        X = cell.tool_positions(q, tool, probe).reshape(-1, 3)
        dW = (clay.query(X, lam_f + r + 0.01)[1] - r).reshape(len(q), -1).min(axis=1)
        return np.minimum(spheres, dW - lam_f)

    def clearance(q):
        return float(per_config(q).min())

    clearance.per_config = per_config
    return clearance


def quantise_turntable(cell, q: np.ndarray, layout, tool=None, clay=None) -> np.ndarray:
    """q with the turntable (last joint) on its stepper grid: one value per cut run (the run's
    mean, rounded), free points held as the cell holds them (:func:`.free_motion.hold_table`:
    the previous cut's angle up to the run's stop, the next cut's after). With the ``clay``, a
    free run whose ends the rounding set apart gets a stop (``layout.stop`` is updated,
    :func:`.free_motion.turn_stops`). With the ``tool``, the arm then takes the tool back to
    where it was on the workpiece (:func:`hold_tool_poses`): a step of 1.8 deg moves the clay
    1.6 mm under a tool 10 cm from the axis, five times the gouge tolerance."""
    q0 = q
    q = q.copy()
    q[:, -1] = cell.clamp_turntable(q[:, -1])
    for _, a, b in layout.cuts:
        q[a:b, -1] = cell.clamp_turntable(np.mean(q[a:b, -1]))
    if tool is not None and clay is not None:
        layout.stop = free_motion.turn_stops(cell, tool, clay, q, layout)
    q = np.clip(free_motion.hold_table(q, layout), cell.lower, cell.upper)
    if tool is not None:
        held = hold_tool_poses(cell, tool, q0, q)
        move = ~layout.fixed                       # the rest poses stay as they are
        q[move] = held[move]
    return q


def hold_tool_poses(cell, tool, q_ref: np.ndarray, q: np.ndarray, iterations: int = 12) -> np.ndarray:
    """q (T, nq) with the arm's joints (all but the turntable) changed so that the TCP pose
    relative to the workpiece is that of q_ref (T, nq): Gauss-Newton on the six arm joints per
    point, from q (a small change of the turntable needs a small change of the arm). Points
    where that would leave the joint limits or the arm's Jacobian is singular keep q."""
    from scipy.spatial.transform import Rotation

    target = cell.tool_poses(q_ref, tool)
    arm = np.arange(cell.nq - 1)
    x = q.copy()
    for _ in range(iterations):
        pose, J = cell.tool_jacobians(x, tool)
        e = np.concatenate([target[:, :3, 3] - pose[:, :3, 3],
                            Rotation.from_matrix(target[:, :3, :3] @ np.swapaxes(pose[:, :3, :3], 1, 2)).as_rotvec()],
                           axis=1)
        if np.abs(e).max() < 1e-12:
            break
        Ja = J[:, :, arm]
        dq = np.einsum("tij,tj->ti", np.linalg.pinv(Ja, rcond=1e-6), e)
        # at most 0.1 rad a joint per iteration: near a singular arm a full step runs away
        dq *= np.minimum(1.0, 0.1 / np.maximum(np.abs(dq).max(axis=1, keepdims=True), 1e-300))
        x[:, arm] += dq
        if not np.isfinite(x).all():
            break
    bad = ~np.isfinite(x).all(axis=1)
    x[bad] = q[bad]
    pose = cell.tool_poses(x, tool)
    err = np.linalg.norm(pose[:, :3, 3] - target[:, :3, 3], axis=1)
    bad |= (err > 1e-7) | np.any((x < cell.lower) | (x > cell.upper), axis=1) | (np.abs(x - q).max(axis=1) > 0.2)
    x[bad] = q[bad]
    return x


WORKPIECE_MODEL = ("target offset outward by stock_thickness_m s where no patch is cut yet, the target itself "
                   "where the patches before have cut, the stock falling off over a ramp of width s between "
                   "(d_W = d_T - s (1 - H_1((d_U - |d_T|) / s)), d_U the distance to the faces not yet cut)")


@dataclass
class JobResult:
    q: np.ndarray
    segment: np.ndarray
    cut_id: np.ndarray
    patch_id: np.ndarray
    tool_name: list
    patches: list          # per patch: report dict
    feasible: bool
    seconds: float
    stop: np.ndarray       # (T,) bool: where the arm rests while the table turns


def optimise_patches(cell, V: np.ndarray, F: np.ndarray, face_label: np.ndarray, patch_faces: list,
                     patch_names: list, poses: dict, params: dict, only: list | None = None) -> JobResult:
    """Optimise every patch that has paths, in patch-id order, carving the workpiece after each.

    poses : dict with position (N, 3), rotation (N, 3, 3), path_offsets (P+1,), path_patch (P,),
        path_tool_name (list of P tool names), optionally path_offset (P,) m (roughing paths > 0:
        optimised without surface matching)
    only : patch ids to optimise (others are assumed cut in order before them and skipped)
    """
    t0 = time.perf_counter()
    clay = Clay(V, F, params["stock_thickness_m"])
    off, pp = poses["path_offsets"], poses["path_patch"]
    order = sorted(set(int(x) for x in pp))
    rows_q, rows_seg, rows_cut, rows_patch, rows_tool, rows_stop, reports = [], [], [], [], [], [], []
    feasible = True
    for pid in order:
        if only is not None and pid not in only:
            if only and pid < max(only):
                clay.carve(np.flatnonzero(face_label == pid))
            continue
        ks = [k for k in range(len(pp)) if pp[k] == pid and off[k + 1] > off[k]]
        names = sorted({poses["path_tool_name"][k] for k in ks})
        if len(names) > 1:
            from ..core.errors import UserError
            raise UserError(f"patch {patch_names[pid]!r} mixes tools {names}: one tool per patch", field="path_tool")
        tool = cell.tool(names[0])
        paths = [(k, poses["position"][off[k]:off[k + 1]], poses["rotation"][off[k]:off[k + 1]]) for k in ks]
        # roughing paths ride on offsets of the target (init-paths' rough style): matching the target
        # surface would drag them down to it, so they keep phase 1 (their poses, made feasible)
        offsets = poses.get("path_offset")
        roughing = offsets is not None and bool(np.any(np.asarray(offsets)[ks] > 0))
        p_patch = {**params, "fade_factors": []} if roughing else params
        # the energy's arrays are small per point: BLAS threads cost more than they give (and two
        # patches run side by side under make -j2)
        with single_blas_thread():
            res = optimise_patch(cell, tool, paths, clay, patch_faces[pid], p_patch, label=patch_names[pid])
        lay = res.layout
        start = 0 if not rows_q else 1          # consecutive patches share the rest point
        base = sum(len(x) for x in rows_q) - start
        rows_q.append(res.q[start:])
        rows_seg.append(lay.segment[start:])
        rows_cut.append(lay.cut_id[start:])
        rows_stop.append(lay.stop[start:])
        rows_patch.append(np.full(lay.T - start, pid, np.int64))
        rows_tool += [tool.name] * (lay.T - start)
        figs = {}
        for name, v in res.figures.items():
            t = v["point"]
            figs[name] = {"value": v["value"], "point": base + t, "segment": KIND[int(lay.segment[t])],
                          "cut_id": int(lay.cut_id[t])}
        for name in [n for n in figs if n.startswith("neg_")]:    # figures kept as least values, told as largest
            f = figs.pop(name)
            figs[name[len("neg_"):]] = {**f, "value": -f["value"]}
        prob = res.problem
        dist = prob.sweep.closest(prob.cell.tool_positions(res.q, tool, prob.P_wire), prob.targets)[0] \
            if prob is not None and len(prob.sweep.F) else np.zeros(0)
        if len(dist):
            figs["match_distance_median_m"] = {"value": float(np.median(dist))}
            figs["match_within_tau_fraction"] = {"value": float(np.mean(dist < params["match_tau_m"]))}
        fails = [{**f, "point": base + f["point"]} for f in res.failures]
        feasible &= not fails
        reports.append({
            "name": patch_names[pid], "status": res.status, "roughing": roughing, "trajectory_points": int(lay.T),
            "cut_points": int((lay.segment == CUT).sum()), "cuts": len(lay.cuts), "seconds": round(res.seconds, 3),
            "unreachable_seed_poses": [{"path": k, "index": i} for k, i in res.unreachable],
            "uncut_points": [{"path": k, "first": a, "end": b} for k, a, b in res.dropped],
            "dropped_cuts": res.dropped_cuts,
            "split_paths": res.split_paths,
            "phases": res.phases, "figures": figs, "failures": fails,
        })
        clay.carve(np.flatnonzero(face_label == pid))
    if not rows_q:
        nq = cell.nq
        return JobResult(np.zeros((0, nq)), np.zeros(0, np.int8), np.zeros(0, np.int64), np.zeros(0, np.int64),
                         [], [], True, time.perf_counter() - t0, np.zeros(0, bool))
    return JobResult(np.concatenate(rows_q), np.concatenate(rows_seg).astype(np.int8), np.concatenate(rows_cut),
                     np.concatenate(rows_patch), rows_tool, reports, bool(feasible), time.perf_counter() - t0,
                     np.concatenate(rows_stop))
