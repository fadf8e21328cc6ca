"""Cut speed against the paper's window (Section 3.3: 3-8 cm/s) beside fidelity, per example.

From a build folder's ``timed.npz`` alone (tool positions relative to the workpiece, finite
differences at the sample period, so independent of retime's own velocities and reports): the
fraction of cut time with the tool inside the cell's cut-speed window, the share of it above
the window, how many cuts enter and leave the clay at the window's lower bound or faster, and
the median cut speed; from ``final/fidelity.json``: the fraction of the target within 1 mm and
the deepest gouge; from ``optimise-report.json`` the optimiser's time. Build folders side by
side (``--before`` / ``--after``) compare two versions of the pipeline on the same examples.

Run: ``python -m bench.bench_cut_speed [--before DIR] [--after DIR] [--result NAME] [name ...]``
(DIR holds one folder per example, as ``build/``; default: ``build/`` as after, no before). Writes
``bench/results/NAME.json`` (default ``cut-speed``) and prints one table. :func:`figures` is what
``bench.bench_examples`` records per example.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from bench._harness import write_result

ROOT = Path(__file__).resolve().parent.parent

CUT = 2
#: Relative slack of the window's upper bound (the cell's limit tolerance is 0.1 %)
ABOVE_RTOL = 1e-3


def _runs(mask: np.ndarray, key: np.ndarray) -> list[tuple[int, int]]:
    """Runs [a, b) of True in ``mask`` over which ``key`` is constant."""
    edges = np.flatnonzero(np.r_[True, (mask[1:] != mask[:-1]) | (key[1:] != key[:-1]), True])
    return [(int(a), int(b)) for a, b in zip(edges[:-1], edges[1:]) if mask[a]]


def cut_speed(timed_path: Path, window_mm_s) -> dict:
    """The cut-speed figures of one ``timed.npz`` (module docstring), window (lo, hi) in mm/s."""
    with np.load(timed_path, allow_pickle=False) as z:
        t, P, seg, cut_id = z["t"], z["tool_position"], z["segment"], z["cut_id"]
    lo, hi = window_mm_s[0] * 1e-3, window_mm_s[1] * 1e-3
    dt = np.diff(t)
    step = np.linalg.norm(np.diff(P, axis=0), axis=1) / dt           # (K-1,) speed over each interval
    cut = seg == CUT
    on = cut[:-1] & cut[1:]                                           # intervals inside a cut
    time = float(dt[on].sum())
    inside = on & (step >= lo) & (step <= hi * (1 + ABOVE_RTOL))
    above = on & (step > hi * (1 + ABOVE_RTOL))
    # at a sample: the central difference over the intervals beside it
    K = len(t)
    at = np.zeros(K)
    at[1:-1] = np.linalg.norm(P[2:] - P[:-2], axis=1) / (t[2:] - t[:-2])
    runs = _runs(cut, cut_id)
    entry = np.array([at[a] for a, _ in runs])
    exit_ = np.array([at[min(b, K - 1)] for _, b in runs])
    return {
        "cut_time_s": time,
        "cut_time_in_window_fraction": float(dt[inside].sum() / time) if time else 1.0,
        "cut_time_above_window_fraction": float(dt[above].sum() / time) if time else 0.0,
        "median_cut_speed_mm_s": float(np.median(step[on]) * 1e3) if on.any() else 0.0,
        "cuts": len(runs),
        "cuts_entering_at_speed": int(np.sum(entry >= lo)),
        "cuts_leaving_at_speed": int(np.sum(exit_ >= lo)),
        "fabrication_s": float(t[-1] - t[0]) if K else 0.0,
    }


def figures(build: Path, cell_path: Path) -> dict | None:
    """Cut speed (:func:`cut_speed`) and fidelity of one example's build folder; None without
    its timed.npz."""
    timed = build / "timed.npz"
    if not timed.exists():
        return None
    from sculpt.core.config import load_cell

    lim = load_cell(cell_path)["limits"]
    window = (lim["cut_speed_min_mm_s"], lim["cut_speed_max_mm_s"])
    out = {"window_mm_s": list(window), **cut_speed(timed, window)}
    fid = build / "final" / "fidelity.json"
    if fid.exists():
        overall = json.loads(fid.read_text()).get("overall", {})
        out["within_1mm_fraction"] = overall.get("within_fraction")
        out["gouge_max_mm"] = overall.get("gouge_max_mm")
        reach = overall.get("reach")
        if reach:
            out["reachable_fraction"] = reach["reachable_fraction"]
            out["within_1mm_of_reachable_fraction"] = reach["within_reachable_fraction"]
    rep = build / "optimise-report.json"
    if rep.exists():
        doc = json.loads(rep.read_text())
        out["optimise_s"] = doc.get("seconds")
        status = [p["status"] for p in doc.get("patches", [])]
        out["patches"] = len(status)
        out["patches_by_status"] = {s: status.count(s) for s in sorted(set(status))}
    return out


def table(doc: dict) -> str:
    cols = ["in window", "above", "entering", "leaving", "median mm/s", "within 1 mm", "gouge mm", "fab s",
            "optimise s"]
    rows = ["| example | run | " + " | ".join(cols) + " |", "|---|---|" + "---|" * len(cols)]
    for name, runs in doc["examples"].items():
        for which, f in runs.items():
            if f is None:
                rows.append(f"| {name} | {which} | " + " | ".join("-" for _ in cols) + " |")
                continue
            within = "-" if f.get("within_1mm_fraction") is None else f"{100 * f['within_1mm_fraction']:.1f} %"
            gouge = "-" if f.get("gouge_max_mm") is None else f"{f['gouge_max_mm']:.3f}"
            rows.append(f"| {name} | {which} | {100 * f['cut_time_in_window_fraction']:.1f} % | "
                        f"{100 * f['cut_time_above_window_fraction']:.2f} % | "
                        f"{f['cuts_entering_at_speed']}/{f['cuts']} | {f['cuts_leaving_at_speed']}/{f['cuts']} | "
                        f"{f['median_cut_speed_mm_s']:.0f} | {within} | {gouge} | {f['fabrication_s']:.1f} | "
                        f"{'-' if f.get('optimise_s') is None else format(f['optimise_s'], '.0f')} |")
    return "\n".join(rows)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--before", type=Path, help="folder of the examples' build folders to compare against")
    ap.add_argument("--after", type=Path, default=ROOT / "build", help="folder of the examples' build folders")
    ap.add_argument("--note", action="append", default=[],
                    help="a line recorded with the results (what before and after are, the machine's load)")
    ap.add_argument("--result", default="cut-speed",
                    help="name of the results file under bench/results (a comparison of other versions "
                         "beside the one recorded)")
    ap.add_argument("names", nargs="*")
    args = ap.parse_args(argv)
    names = args.names or sorted(p.name for p in (args.after.iterdir() if args.after.is_dir() else [])
                                 if (p / "timed.npz").exists() and (ROOT / "examples" / p.name).is_dir())
    runs = [("before", args.before), ("after", args.after)] if args.before else [("after", args.after)]
    doc = {"examples": {}, "notes": args.note}
    for name in names:
        cell = ROOT / "examples" / name / "cell.json"
        doc["examples"][name] = {which: figures(base / name, cell) for which, base in runs}
    write_result(args.result, doc)
    print(table(doc))
    return 0


if __name__ == "__main__":
    sys.exit(main())
