"""Optimise the cuts of one patch, then of every patch in turn (Section 5).

:func:`optimise_patch` calls the steps of a patch solve in order, once each:

1. reach (:func:`reachable_cuts`): the cut points some configuration carries clear, in runs one
   configuration each carries (:mod:`.reach`);
2. layout and seed (:mod:`.layout`, :mod:`.seed`): the trajectory of Fig. 12 and its IK seed;
3. solve (:mod:`.solve`): phase 1, phase 2 and the turntable's grid;
4. repair (:mod:`.repair`): penalty continuation, then the rebuild around what still fails;

and :func:`optimise_patches` carves the workpiece after each patch (:class:`.geometry.Clay`), so
that later patches avoid the clay the earlier ones left; the parts of patches optimised apart
join in :mod:`.merge`.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace

import numpy as np

from ..core import log
from ..core.errors import UserError
from ..geometry.clay import Clay
from . import free_motion
from .clearances import free_clearance, seed_score
from .hard import failures
from .reach import body_clearance, reachable_runs, split_by_configuration, split_paths
from .repair import rebuild_rounds, repair
from .solve import PatchSolve, held_fixed, solve_phases
from .solver import single_blas_thread
from ..core.trajectory import CUT, FREE, KIND_NAMES
from .layout import Layout, build_layout, resample_path
from .seed import seed

#: a face normal shorter than this counts as zero (a degenerate face)
_TINY = 1e-300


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
        P = P + offset * nrm / np.maximum(np.linalg.norm(nrm, axis=1), _TINY)[:, None]
    return P, np.full(n, 1.0 / n)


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
    problem: object = None      #: the energy model of the last run (None: nothing to cut)


@dataclass
class Cuttable:
    """The reach step's answer: the runs of cut points to cut (path index, position (n, 3),
    rotation (n, 3, 3)), where each starts in its path, the seed's configuration hints per run,
    the cut points left out (path index, first, end), the paths cut in pieces, and the handle's
    clearance at every resampled point (m)."""

    paths: list
    run_starts: list
    hints: list
    dropped: list
    split: list
    clear: list
    first_path: int


def reachable_cuts(cell, tool, paths: list, clay: Clay, p: dict, label: str) -> Cuttable:
    """The cut points of ``paths`` (path index, position, rotation) resampled, without those whose
    handle and wrist meet an obstacle or the workpiece at every table angle and tilt, in runs one
    configuration (branch, table angle, tilt) each carries clear (:mod:`.reach`)."""
    paths = [(k, *resample_path(P, R, p["cut_point_spacing_m"])) for k, P, R in paths]
    clear = [body_clearance(cell, tool, clay, P, R, p["seed_tilt_deg"]) for _, P, R in paths]
    first_path = paths[0][0] if paths else -1
    paths, dropped, run_starts = reachable_runs(paths, [c >= 0.0 for c in clear])
    if dropped:
        n_drop = sum(b - a for _, a, b in dropped)
        log.warn(f"{label}: {n_drop} of {n_drop + sum(len(P) for _, P, _ in paths)} cut points left uncut: "
                 f"the handle and wrist would meet an obstacle or the workpiece at every turntable angle "
                 f"and tilt (first: path {dropped[0][0]}, points {dropped[0][1]}-{dropped[0][2] - 1})")
    n_runs = len(paths)
    paths, run_starts, hints, left = split_by_configuration(cell, tool, clay, paths, run_starts, p)
    split = split_paths(paths, run_starts)
    if len(paths) > n_runs or left:
        log.progress(f"{label}: {n_runs} cuts become {len(paths)}: no one IK branch, turntable angle and tilt "
                     f"carries each whole clear of the table, the workpiece and the robot itself"
                     + (f"; {sum(b - a for _, a, b in left)} cut points no configuration carries clear are left uncut"
                        if left else ""))
        dropped = sorted(dropped + left)
    return Cuttable(paths, run_starts, hints, dropped, split, clear, first_path)


def _nothing_to_cut(cell, cuts: Cuttable, q_start, t0) -> PatchResult:
    """The result of a patch none of whose cut points is reachable clear: a failure, not a quiet
    empty program."""
    rest = cell.rest_q if q_start is None else q_start
    lay = Layout(np.array([FREE], np.int8), np.array([-1], np.int64), np.full((1, 3), np.nan),
                 np.full((1, 3, 3), np.nan), np.array([True]), [])
    fail = {"constraint": "reach", "what": "no cut point reachable clear: the handle and wrist (or the whole "
            "robot, at every IK branch) meet an obstacle, the workpiece or the robot at every turntable angle "
            "and tilt", "term": None,
            "value": float(max((c.max() for c in cuts.clear if len(c)), default=-np.inf)), "limit": 0.0,
            "point": 0, "segment": "cut", "cut_id": int(cuts.first_path)}
    return PatchResult(np.asarray(rest, float)[None].copy(), lay, failures=[fail],
                       seconds=time.perf_counter() - t0, status="unreachable", dropped=cuts.dropped)


def optimise_patch(cell, tool, paths: list, clay: Clay, patch_faces: np.ndarray, params: dict,
                   label: str = "patch", q_start: np.ndarray | None = None) -> PatchResult:
    """Optimise one patch.

    paths : list of (path index, position (n, 3), rotation (n, 3, 3)) of its cuts, in order
    clay : target and current workpiece; patch_faces : faces of T* (this patch, with overlap)
    params : the cell's ``optimise`` section with defaults
    """
    t0 = time.perf_counter()
    p = params
    cuts = reachable_cuts(cell, tool, paths, clay, p, label)
    if not cuts.paths:
        return _nothing_to_cut(cell, cuts, q_start, t0)
    # enough clearance at the clearance margin: then smoothness and least travel decide the branch
    q, layout, unreachable = seed(cell, tool, build_layout(cuts.paths, p), p, q_start,
                                  score=seed_score(cell, tool, clay, p["clearance_margin_m"]),
                                  clearance=free_clearance(cell, tool, clay, p), hints=cuts.hints)
    layout = replace(layout, stop=free_motion.turn_stops(cell, tool, clay, q, layout))
    targets, weights = target_samples(clay.sd.V, clay.sd.F, patch_faces, int(p["match_samples"]), int(p["seed"]),
                                      offset=0.5 * tool.wire_diameter)
    log.info(f"{label}: {layout.T} trajectory points ({int((layout.segment == CUT).sum())} cut, "
             f"{len(layout.cuts)} cuts), {len(targets)} target samples")
    ps = PatchSolve(cell, tool, clay, targets, weights, p, label, shown_as=f"{label} ({layout.T} points)")
    ps.renew(layout, q)
    q = solve_phases(ps, q)
    q = repair(ps, q, held_fixed(cell, ps.layout))
    fig = ps.figures(q)
    fails = failures(fig, ps.layout, p)
    cut_paths = [(k, a, a + len(P_)) for (k, P_, _), a in zip(cuts.paths, cuts.run_starts)]   # (path, first, end)
    q, fig, fails, dropped_cuts = rebuild_rounds(ps, q, fig, fails, cut_paths)
    ps.progress.close()
    phases = ps.phases
    status = "infeasible" if fails else ("converged" if all(ph["status"] == "converged" for ph in phases)
                                         else phases[-1]["status"])
    return PatchResult(q, ps.layout, phases, {k: {"value": v[0], "point": v[1]} for k, v in sorted(fig.values.items())},
                       fails, unreachable, time.perf_counter() - t0, status, cuts.dropped, dropped_cuts, cuts.split,
                       problem=ps.model.with_weights(ps.weights))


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


def _patch_figures(res: PatchResult, tool, base: int, tau: float) -> dict:
    """The report's figures of one patch, its points counted from ``base`` in the joined
    trajectory, and how closely the swept surface matches the target samples."""
    lay = res.layout
    figs = {}
    for name, v in res.figures.items():
        t = v["point"]
        figs[name] = {"value": v["value"], "point": base + t, "segment": KIND_NAMES[int(lay.segment[t])],
                      "cut_id": int(lay.cut_id[t])}
    for name in [n for n in figs if n.startswith("neg_")]:    # figures kept as least values, told as largest
        f = figs.pop(name)
        figs[name[len("neg_"):]] = {**f, "value": -f["value"]}
    prob = res.problem
    dist = prob.sweep.closest(prob.cell.tool_positions(res.q, tool, prob.P_wire), prob.targets)[0] \
        if prob is not None and len(prob.sweep.F) else np.zeros(0)
    if len(dist):
        figs["match_distance_median_m"] = {"value": float(np.median(dist))}
        figs["match_within_tau_fraction"] = {"value": float(np.mean(dist < tau))}
    return figs


def _patch_report(name: str, res: PatchResult, roughing: bool, figs: dict, fails: list) -> dict:
    lay = res.layout
    return {
        "name": name, "status": res.status, "roughing": roughing, "trajectory_points": int(lay.T),
        "cut_points": int((lay.segment == CUT).sum()), "cuts": len(lay.cuts), "seconds": round(res.seconds, 3),
        "unreachable_seed_poses": [{"path": k, "index": i} for k, i in res.unreachable],
        "uncut_points": [{"path": k, "first": a, "end": b} for k, a, b in res.dropped],
        "dropped_cuts": res.dropped_cuts,
        "split_paths": res.split_paths,
        "phases": res.phases, "figures": figs, "failures": fails,
    }


def _patch_paths(poses: dict, pid: int, name: str, cell):
    """The tool and the paths (path index, position, rotation) of patch ``pid``, and whether they
    rough (ride on offsets of the target)."""
    off, pp = poses["path_offsets"], poses["path_patch"]
    ks = [k for k in range(len(pp)) if pp[k] == pid and off[k + 1] > off[k]]
    names = sorted({poses["path_tool_name"][k] for k in ks})
    if len(names) > 1:
        raise UserError(f"patch {name!r} mixes tools {names}: one tool per patch", field="path_tool")
    paths = [(k, poses["position"][off[k]:off[k + 1]], poses["rotation"][off[k]:off[k + 1]]) for k in ks]
    offsets = poses["path_offset"] if "path_offset" in poses else None
    roughing = offsets is not None and bool(np.any(np.asarray(offsets)[ks] > 0))
    return cell.tool(names[0]), paths, roughing


def optimise_patches(cell, V: np.ndarray, F: np.ndarray, face_label: np.ndarray, patch_faces: list,
                     patch_names: list, poses: dict, params: dict, only: list | None = None,
                     pedestal=None) -> JobResult:
    """Optimise every patch that has paths, in patch-id order, carving the workpiece after each.

    poses : dict with position (N, 3), rotation (N, 3, 3), path_offsets (P+1,), path_patch (P,),
        path_tool_name (list of P tool names), optionally path_offset (P,) m (roughing paths > 0:
        optimised without surface matching)
    only : patch ids to optimise (others are assumed cut in order before them and skipped)
    pedestal : the stem the model stands on (:class:`sculpt.geometry.pedestal.Pedestal`), part of the clay
    """
    t0 = time.perf_counter()
    clay = Clay(V, F, params["stock_thickness_m"], pedestal)
    rows_q, rows_seg, rows_cut, rows_patch, rows_tool, rows_stop, reports = [], [], [], [], [], [], []
    feasible = True
    for pid in sorted(set(int(x) for x in poses["path_patch"])):
        if only is not None and pid not in only:
            if only and pid < max(only):
                clay.carve(np.flatnonzero(face_label == pid))
            continue
        tool, paths, roughing = _patch_paths(poses, pid, patch_names[pid], cell)
        # roughing paths ride on offsets of the target (init-paths' rough style): matching the target
        # surface would drag them down to it, so they keep phase 1 (their poses, made feasible)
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
        fails = [{**f, "point": base + f["point"]} for f in res.failures]
        feasible &= not fails
        reports.append(_patch_report(patch_names[pid], res, roughing,
                                     _patch_figures(res, tool, base, params["match_tau_m"]), fails))
        clay.carve(np.flatnonzero(face_label == pid))
    if not rows_q:
        nq = cell.nq
        return JobResult(np.zeros((0, nq)), np.zeros(0, np.int8), np.zeros(0, np.int64), np.zeros(0, np.int64),
                         [], [], True, time.perf_counter() - t0, np.zeros(0, bool))
    return JobResult(np.concatenate(rows_q), np.concatenate(rows_seg).astype(np.int8), np.concatenate(rows_cut),
                     np.concatenate(rows_patch), rows_tool, reports, bool(feasible), time.perf_counter() - t0,
                     np.concatenate(rows_stop))
