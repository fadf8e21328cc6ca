"""Checks and figures of a retimed trajectory's samples: the use of every limit, the samples that
break one, and the stretches of cut slower than the cut-speed window with the limit that binds
there (Section 3.3)."""

from __future__ import annotations

import numpy as np

from .algorithm import CHECK_RTOL, POSITION_TOL, PieceTiming, Retimed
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
    slowest speed, where in its piece it lies (``start``: the ramp from rest,
    ``end``: the ramp to rest, ``interior``, or the ``whole`` piece), the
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
    runs = []
    for run in np.split(idx, np.flatnonzero(new_stretch)[1:]):
        p = int(piece[run[0]])
        pt = timed.pieces[p]
        at_start, at_end = run[0] == first_of_piece[p], run[-1] == last_of_piece[p]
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
                why = f"{'accelerating from' if where == 'start' else 'braking to'} rest at the cut's {where}: " + why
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
