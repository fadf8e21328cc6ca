"""Checks and figures of a retimed trajectory's samples: the use of every limit, the samples that
break one, the stretches of cut slower than the cut-speed window with the limit that binds
there, where no timing could meet the window, and each cut's time in the window and speeds at
the clay's entry and exit (Section 3.3)."""

from __future__ import annotations

import numpy as np

from ..core.trajectory import runs as label_runs
from .algorithm import CHECK_RTOL, POSITION_TOL, Retimed
from .profile import PieceTiming
from .constraints import Limits
from .path import CUT, FREE, INTER

#: A limit "binds" at a sample when it is used to at least this fraction of (1 - margin).
BINDING_FRACTION = 0.9


def limit_usage(timed: Retimed, limits: Limits) -> dict:
    """Largest use of every limit over all samples (1.0 = at the limit).

    Returns a dict with ``joint_speed``, ``joint_accel`` (per joint lists and
    max), ``cut_tool_speed``, ``inter_tool_speed`` and ``free_tool_speed``
    (fractions of their caps), ``position_margin_rad`` (smallest distance to
    a position limit).
    """
    seg = timed["segment"]
    speed = np.linalg.norm(timed["tool_velocity"], axis=1)
    r_v = np.max(np.abs(timed["qd"]) / limits.joint_speed, axis=0, initial=0.0)
    r_a = np.max(np.abs(timed["qdd"]) / limits.joint_accel, axis=0, initial=0.0)
    cut = seg == CUT
    q = timed["q"]
    return {
        "joint_speed": {"max": float(r_v.max(initial=0.0)), "per_joint": r_v.tolist()},
        "joint_accel": {"max": float(r_a.max(initial=0.0)), "per_joint": r_a.tolist()},
        "cut_tool_speed": float(np.max(speed[cut], initial=0.0) / limits.cut_speed_max),
        "inter_tool_speed": float(np.max(speed[seg == INTER], initial=0.0) / limits.tool_speed_cap(INTER)),
        "free_tool_speed": float(np.max(speed[seg == FREE], initial=0.0) / limits.free_tool_speed),
        "position_margin_rad": float(np.min(np.minimum(q - limits.lower, limits.upper - q), initial=np.inf)),
    }


def violations(timed: Retimed, limits: Limits, rtol: float = CHECK_RTOL) -> list[dict]:
    """Every (limit, joint) that some sample breaks, with the first sample and the worst value."""
    out = []
    q, qd, qdd = timed["q"], timed["qd"], timed["qdd"]
    speed = np.linalg.norm(timed["tool_velocity"], axis=1)
    checks = [("position_low", limits.lower[None, :] - POSITION_TOL - q),
              ("position_high", q - limits.upper[None, :] - POSITION_TOL),
              ("joint_speed", np.abs(qd) - limits.joint_speed * (1 + rtol)),
              ("joint_accel", np.abs(qdd) - limits.joint_accel * (1 + rtol))]
    for name, excess in checks:
        for j in np.flatnonzero(np.any(excess > 0, axis=0)):
            k = np.flatnonzero(excess[:, j] > 0)
            out.append({"limit": name, "joint": limits.joint_names[j], "first_sample": int(k[0]),
                        "samples": int(len(k)), "worst_excess": float(excess[k, j].max())})
    for name, kind in (("cut_tool_speed", CUT), ("inter_tool_speed", INTER), ("free_tool_speed", FREE)):
        mask, cap = timed["segment"] == kind, limits.tool_speed_cap(kind)
        k = np.flatnonzero(mask & (speed > cap * (1 + rtol)))
        if len(k):
            out.append({"limit": name, "joint": None, "first_sample": int(k[0]), "samples": int(len(k)),
                        "worst_excess": float(speed[k].max() - cap)})
    return out


def grid_use(pt: PieceTiming, limits: Limits, s: np.ndarray) -> np.ndarray:
    """Use of every joint limit at the toppra gridpoints around path positions ``s`` (M,).

    toppra makes some constraint active at every gridpoint of a time-optimal
    profile; between gridpoints the sampled use can be lower. Returns (M, 2 nq):
    speed uses then acceleration uses (1 = at the limit), the larger of the
    interval's two ends, with the piece's time scaling applied.
    """
    i = np.clip(np.searchsorted(pt.s, s, side="right") - 1, 0, len(pt.u) - 1)
    f = pt.scale
    out = []
    for g in (i, i + 1):
        sg = pt.s[g]
        d1, d2 = pt.path(sg, 1), pt.path(sg, 2)
        sd, u = pt.sd[g][:, None] / f, pt.u[i][:, None] / f ** 2
        out.append(np.concatenate([np.abs(d1 * sd) / limits.joint_speed,
                                   np.abs(d2 * sd ** 2 + d1 * u) / limits.joint_accel], axis=1))
    return np.maximum(out[0], out[1])


def slow_cut_runs(timed: Retimed, limits: Limits) -> list[dict]:
    """Stretches of consecutive cut samples slower than the cut window's lower bound, and why.

    A stretch is a run of consecutive slow samples of one piece. Each slow
    sample gets the limit that binds there: the joint speed or acceleration
    limit with the highest use at the toppra gridpoints around it
    (:func:`grid_use`), when that use is at least ``BINDING_FRACTION * (1 -
    margin)``. For each stretch: the cut/patch, sample and time range, the
    slowest speed, where in its cut it lies (``start``: from the cut's first
    sample, where the tool enters the clay; ``end``: to its last, where it
    leaves; ``interior``; or the ``whole`` cut), the
    limit binding at most of its samples, the count of samples per binding
    limit, and a sentence saying why.
    """
    seg, piece = timed["segment"], timed["piece"]
    speed = np.linalg.norm(timed["tool_velocity"], axis=1)
    idx = np.flatnonzero((seg == CUT) & (speed < limits.cut_speed_min))
    if len(idx) == 0:
        return []
    nq = limits.nq
    new_stretch = np.r_[True, (np.diff(idx) > 1) | (np.diff(piece[idx]) != 0)]
    first_of_piece = np.r_[0, np.flatnonzero(np.diff(piece)) + 1]
    last_of_piece = np.r_[first_of_piece[1:] - 1, len(piece) - 1]
    cut_runs = label_runs(seg == CUT, piece * (1 << 32) + timed["cut_id"])
    cut_first = np.array([a for a, _ in cut_runs], np.int64)
    cut_last = np.array([b - 1 for _, b in cut_runs], np.int64)
    runs = []
    for run in np.split(idx, np.flatnonzero(new_stretch)[1:]):
        p = int(piece[run[0]])
        pt = timed.pieces[p]
        c = int(np.searchsorted(cut_first, run[0], side="right") - 1)
        at_start, at_end = run[0] == cut_first[c], run[-1] == cut_last[c]
        from_rest, to_rest = cut_first[c] == first_of_piece[p], cut_last[c] == last_of_piece[p]
        where = "whole" if at_start and at_end else "start" if at_start else "end" if at_end else "interior"
        use = grid_use(pt, limits, timed.path_s[run])
        best = np.argmax(use, axis=1)
        best_use = use[np.arange(len(run)), best]
        binding = np.where(best_use >= BINDING_FRACTION * (1.0 - limits.margin), best, -1)

        def name(b):
            if b < 0:
                return "none"
            return f"{'joint_speed' if b < nq else 'joint_accel'} {limits.joint_names[b % nq]}"

        counts = {name(int(b)): int(c) for b, c in zip(*np.unique(binding, return_counts=True))}
        b = int(max(np.unique(binding), key=lambda x: (np.count_nonzero(binding == x), x >= 0)))
        if b >= 0:
            kind, j = ("joint_speed", b) if b < nq else ("joint_accel", b - nq)
            u = float(best_use[binding == b].max())
            why = f"the {kind.replace('_', ' ')} limit of {limits.joint_names[j]} binds ({100 * u:.1f} % used)"
            if where in ("start", "end") and kind == "joint_accel":
                rest = from_rest if where == "start" else to_rest
                if rest:
                    why = f"{'accelerating from' if where == 'start' else 'braking to'} rest at the cut's {where}: " + why
                else:
                    why = f"{'entering' if where == 'start' else 'leaving'} the clay: " + why
            bind = {"limit": kind, "joint": limits.joint_names[j], "use": u}
        else:
            free = np.flatnonzero(binding < 0)
            m = free[np.argmax(best_use[free])]
            k = int(best[m])
            kind, j = ("joint speed", k) if k < nq else ("joint acceleration", k - nq)
            why = (f"no joint limit binds (highest: {kind} of {limits.joint_names[j]} at "
                   f"{100 * best_use[m]:.1f} %); the piece was slowed by {100 * (pt.scale - 1):.2f} % "
                   f"to whole control periods and the sample check")
            bind = None
        runs.append({
            "cut_id": pt.piece.cut_id, "patch_id": pt.piece.patch_id,
            "samples": [int(run[0]), int(run[-1])],
            "t_s": [float(timed["t"][run[0]]), float(timed["t"][run[-1]])],
            "n_samples": int(len(run)), "min_speed_mm_s": float(speed[run].min() * 1000.0),
            "where": where, "binding": bind, "bindings": dict(sorted(counts.items())), "why": why,
        })
    return runs


def cut_speed_figures(segment, cut_id, patch_id, speed, weight, v_min: float, v_max: float,
                      rtol: float = CHECK_RTOL) -> list[dict]:
    """Per cut (each run of consecutive cut samples of one cut): its time, the fraction of it with
    the tool inside the window, and its speeds at the clay's entry and exit.

    Parameters
    ----------
    segment, cut_id, patch_id : (K,) sample labels
    speed : (K,) tool speed relative to the workpiece, m/s
    weight : (K,) time each sample stands for, s
    v_min, v_max : the window, m/s; ``rtol`` its relative slack

    The entry speed is the speed of the run's first sample; the exit speed that of the sample
    after its last (where the tool has passed the cut's last point; the last sample when there
    is none). A cut timed rest to rest enters and leaves at 0.
    """
    segment, speed, weight = np.asarray(segment), np.asarray(speed, float), np.asarray(weight, float)
    cut_id, patch_id = np.asarray(cut_id), np.asarray(patch_id)
    inside = (speed >= v_min * (1 - rtol)) & (speed <= v_max * (1 + rtol))
    out = []
    for a, b in label_runs(segment == CUT, cut_id):
        time = float(weight[a:b].sum())
        out.append({
            "cut_id": int(cut_id[a]), "patch_id": int(patch_id[a]), "samples": [int(a), int(b - 1)],
            "time_s": time,
            "time_in_window_fraction": float(weight[a:b][inside[a:b]].sum() / time) if time > 0 else 1.0,
            "entry_speed_mm_s": float(speed[a] * 1000.0),
            "exit_speed_mm_s": float(speed[min(b, len(speed) - 1)] * 1000.0),
        })
    return out


def window_relaxations(timed: Retimed, limits: Limits) -> list[dict]:
    """Where no timing within the joint limits meets the cut window's lower bound, so retime relaxed
    it there (``PieceTiming.relaxed``): per stretch of consecutive relaxed gridpoints of a piece,
    the cut and patch, the trajectory waypoints and times it spans, the fastest speed the limits
    allow there, and the joint limit that binds (highest use at those gridpoints, :func:`grid_use`).
    """
    out = []
    first_of_piece = np.r_[0, np.flatnonzero(np.diff(timed["piece"])) + 1] if len(timed["piece"]) else []
    dt = limits.control_period_s
    nq = limits.nq
    for k, pt in enumerate(timed.pieces):
        if not len(pt.relaxed):
            continue
        t0 = first_of_piece[k] * dt
        for run, fastest in zip(*(np.split(a, np.flatnonzero(np.diff(pt.relaxed) > 1) + 1)
                                  for a in (pt.relaxed, pt.relaxed_speed))):
            s = pt.s[run]
            # the limit that binds may be at a neighbouring gridpoint (the one the profile brakes for)
            around = pt.s[np.clip(np.r_[run[0] - 1, run, run[-1] + 1], 0, len(pt.s) - 1)]
            use = grid_use(pt, limits, around).max(axis=0)
            b = int(np.argmax(use))
            kind = "joint_speed" if b < nq else "joint_accel"
            way = pt.piece.first + pt.path.waypoint_index[np.clip(
                np.searchsorted(pt.path.s_waypoints, s, side="right") - 1, 0, len(pt.path.waypoint_index) - 1)]
            out.append({
                "cut_id": pt.piece.cut_id, "patch_id": pt.piece.patch_id,
                "waypoints": [int(way.min()), int(way.max())],
                "t_s": [float(t0 + pt.t[run[0]] * pt.scale), float(t0 + pt.t[run[-1]] * pt.scale)],
                "max_speed_mm_s": float(fastest.max() / pt.scale * 1000.0),
                "binding": {"limit": kind, "joint": limits.joint_names[b % nq], "use": float(use[b])},
            })
    return out

