"""The numbers of a retimed trajectory that a user reads: durations, cut speeds, baseline."""

from __future__ import annotations

from collections import Counter

import numpy as np

from .algorithm import Retimed
from .checks import cut_speed_figures, limit_usage, slow_cut_runs, violations, window_relaxations
from .constraints import Limits
from .path import CUT, FREE, INTER, KIND_NAMES


def summarise(timed: Retimed, limits: Limits, baseline: dict, patch_names=()) -> dict:
    """Report body of ``retime-report.json`` (without the meta fields).

    Every sample stands for one control period of motion (the last one for
    none), so durations are sample counts times the period.
    """
    dt = limits.control_period_s
    seg, patch = timed["segment"], timed["patch_id"]
    weight = np.full(len(seg), dt)
    if len(weight):
        weight[-1] = 0.0
    speed = np.linalg.norm(timed["tool_velocity"], axis=1)
    cut = seg == CUT
    cut_time = float(weight[cut].sum())
    inside = cut & (speed >= limits.cut_speed_min) & (speed <= limits.cut_speed_max * (1 + 1e-9))
    runs = slow_cut_runs(timed, limits)
    cuts = cut_speed_figures(seg, timed["cut_id"], patch, speed, weight, limits.cut_speed_min, limits.cut_speed_max)
    reasons: Counter[str] = Counter()
    for r in runs:
        for name, n in r["bindings"].items():
            reasons[f"{r['where']}: {name}"] += n
    patches = []
    for p in sorted(set(int(x) for x in patch)):
        m = patch == p
        patches.append({
            "patch_id": p,
            "name": patch_names[p] if 0 <= p < len(patch_names) else None,
            "duration_s": float(weight[m].sum()),
            "cut_s": float(weight[m & cut].sum()),
            "cuts": int(len(set(timed["cut_id"][m & cut].tolist()))),
        })
    total = float(weight.sum())
    pts = timed.pieces
    return {
        "duration_s": total,
        "n_samples": int(len(seg)),
        "control_period_s": dt,
        "by_kind_s": {name: float(weight[seg == k].sum()) for k, name in sorted(KIND_NAMES.items())},
        "patches": patches,
        "cut": {
            "window_mm_s": [limits.cut_speed_min * 1000.0, limits.cut_speed_max * 1000.0],
            "peak_speed_mm_s": float(np.max(speed[cut], initial=0.0) * 1000.0),
            "mean_speed_mm_s": float((speed[cut] * weight[cut]).sum() / cut_time * 1000.0) if cut_time else 0.0,
            "time_s": cut_time,
            "time_in_window_fraction": float(weight[inside].sum() / cut_time) if cut_time else 1.0,
            "slow_samples": int(sum(r["n_samples"] for r in runs)),
            "slow_samples_by_reason": dict(sorted(reasons.items())),
            "slow_runs": runs,
            "cuts": cuts,
            "entered_at_speed": sum(c["entry_speed_mm_s"] >= limits.cut_speed_min * 1000.0 * (1 - 1e-9) for c in cuts),
            "left_at_speed": sum(c["exit_speed_mm_s"] >= limits.cut_speed_min * 1000.0 * (1 - 1e-9) for c in cuts),
            "window_relaxed": window_relaxations(timed, limits),
        },
        "free_peak_tool_speed_mm_s": float(np.max(speed[seg == FREE], initial=0.0) * 1000.0),
        "inter_peak_tool_speed_mm_s": float(np.max(speed[seg == INTER], initial=0.0) * 1000.0),
        "limit_usage": limit_usage(timed, limits),
        "violations": violations(timed, limits),
        "pieces": {
            "count": len(pts),
            "toppra_duration_s": float(sum(p.duration_toppra for p in pts)),
            "grid_refined": int(sum(p.refinements > 0 for p in pts)),
            "slowed_by_sample_check": int(sum(p.fix_scalings > 0 for p in pts)),
            "max_time_scale": float(max((p.scale for p in pts if p.n_periods), default=1.0)),
        },
        "baseline": baseline,
        "ratio_to_baseline": float(total / baseline["duration_s"]) if baseline["duration_s"] > 0 else None,
        "limits": limits.describe(),
    }
