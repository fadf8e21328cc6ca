"""End-to-end benchmark of every example, beside the paper's Table 1.

For each ``examples/<name>/`` this runs ``make pipeline EXAMPLE=<name>`` from
a clean ``build/<name>/`` with every stage going through ``bench.record``
(time and peak memory per stage), then gathers the figures the reports give:
trajectory points per patch, optimiser iterations and status, fidelity, and
fabrication time (and its ratio to the paper's movej baseline). Writes
``bench/results/<name>.json`` and, from the same run, ``bench/results/optimise-<name>.json``
(per patch: points, iterations, seconds, final energies, constraint figures, peak memory), the
cut speed against the window beside fidelity (``cut_speed``: :mod:`bench.bench_cut_speed`), and
prints one table.

Run: ``python -m bench.bench_examples [name ...]`` (``make bench`` runs it with
the other benchmarks); ``SCULPT_BENCH_JOBS=2`` runs make with ``-j2`` (patches optimised
two at a time; per-stage seconds are still each run's own, ``wall_seconds`` the whole).
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from bench._harness import write_result
from bench.bench_cut_speed import figures as cut_speed_figures

ROOT = Path(__file__).resolve().parent.parent

#: The paper's Table 1 (i7-3770, C++): patches, trajectory points per patch,
#: optimisation and fabrication time in minutes.
PAPER = {
    "head": ("Face", 6, 445, 251, 26),
    "eye": ("Eye", 3, 624, 81, 16),
    "mobius": ("Möbius", 8, 339, 99, 31),
    "torso": ("Torso", 5, 334, 117, 7),
}


def _load(path: Path):
    try:
        return json.loads(path.read_text())
    except (FileNotFoundError, json.JSONDecodeError):
        return None


def run_example(name: str) -> dict:
    build = ROOT / "build" / name
    shutil.rmtree(build, ignore_errors=True)
    build.mkdir(parents=True)
    log = build / "bench-log.jsonl"
    env = dict(os.environ, SCULPT_BENCH_LOG=str(log))
    sculpt = f"{sys.executable} -m bench.record"
    jobs = int(os.environ.get("SCULPT_BENCH_JOBS", "1"))     # make -j: patches optimised side by side
    t0 = time.perf_counter()
    # -k: every patch is optimised (and benchmarked) even when an earlier one is infeasible
    proc = subprocess.run(["make", "--no-print-directory", "-k", f"-j{jobs}", "pipeline", f"EXAMPLE={name}",
                           f"SCULPT={sculpt}", "V=-q"], cwd=ROOT, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    stages = [json.loads(line) for line in log.read_text().splitlines()] if log.exists() else []
    doc: dict = {"example": name, "pipeline_exit": proc.returncode, "make_jobs": jobs,
                 "wall_seconds": round(wall, 3), "stages": stages,
                 "total_seconds": round(sum(s["seconds"] for s in stages), 3),
                 "peak_rss_mib": max((s["peak_rss_mib"] for s in stages), default=None)}
    if proc.returncode:
        doc["pipeline_stderr_tail"] = proc.stderr[-2000:]
    if (build / "patches.npz").exists():
        from sculpt.core.artefacts import load_npz

        doc["patch_names"] = list(load_npz(build / "patches.npz", "sculpt.patches").meta["patch_names"])
    traj = build / "trajectory.npz"
    if traj.exists():
        with np.load(traj, allow_pickle=False) as z:
            patch = z["patch_id"]
            doc["trajectory_points_per_patch"] = np.bincount(patch[patch >= 0]).tolist()
    opt = _load(build / "optimise-report.json")
    if opt:
        doc["optimise"] = {k: opt.get(k) for k in ("status", "seconds", "patches") if k in opt}
    else:   # no merge (a part was infeasible): the parts' own reports, in patch order
        parts = sorted((build / "optimise").glob("*-report.json"), key=lambda f: int(f.stem.split("-")[0]))
        patches = [x for f in parts for x in (_load(f) or {}).get("patches", [])]
        if patches:
            doc["optimise"] = {"status": "not merged", "seconds": round(sum(x["seconds"] for x in patches), 3),
                               "patches": patches}
            doc.setdefault("trajectory_points_per_patch", [x["trajectory_points"] for x in patches])
    # make optimises each patch as its own run, then merges: their seconds and peak memory apiece
    doc["optimise_runs"] = [{k: s.get(k) for k in ("step", "seconds", "peak_rss_mib", "exit")}
                            for s in stages if s["stage"] == "optimise"]
    ret = _load(build / "retime-report.json")
    if ret:
        doc["fabrication_s"] = ret.get("duration_s")
        doc["baseline_s"] = (ret.get("baseline") or {}).get("duration_s")
        doc["ratio_to_baseline"] = ret.get("ratio_to_baseline")
    for which in ("initial", "final"):
        fid = _load(build / which / "fidelity.json")
        if fid:
            doc[f"fidelity_{which}"] = fid.get("overall", fid)
    # the cut speed against the window (Section 3.3) beside fidelity, from timed.npz alone
    doc["cut_speed"] = cut_speed_figures(build, ROOT / "examples" / name / "cell.json")
    return doc


def optimise_doc(doc: dict) -> dict:
    """``optimise-<example>.json`` (issue 6's figures) from an example's run: per patch its
    trajectory points, iterations, seconds, final energies, constraint figures and failures, and
    the peak memory of its own optimise run."""
    runs = {r["step"]: r for r in doc.get("optimise_runs", [])}
    patches = (doc.get("optimise") or {}).get("patches") or []
    per_patch = []
    names = doc.get("patch_names") or []
    for i, p in enumerate(patches):
        run = runs.get(f"patch {names.index(p['name']) if p['name'] in names else i}") or {}
        per_patch.append({"name": p["name"], "status": p["status"], "trajectory_points": p["trajectory_points"],
                          "cut_points": p.get("cut_points"), "cuts": p.get("cuts"), "seconds": p["seconds"],
                          "uncut_points": sum(u["end"] - u["first"] for u in p.get("uncut_points", [])),
                          "dropped_cuts": len(p.get("dropped_cuts", [])),
                          "dropped_cut_points": sum(u["end"] - u["first"] for u in p.get("dropped_cuts", [])),
                          "split_paths": len(p.get("split_paths", [])),
                          "iterations": sum(ph["iterations"] for ph in p["phases"]),
                          "final_energy": p["phases"][-1]["energy"] if p["phases"] else {},
                          "phases": p["phases"], "figures": p["figures"], "failures": p["failures"],
                          "peak_rss_mib": run.get("peak_rss_mib")})
    secs = [p["seconds"] for p in per_patch]
    points = sum(p["trajectory_points"] for p in per_patch)
    return {"example": doc["example"], "feasible": bool(per_patch) and all(not p["failures"] for p in per_patch),
            "patches": per_patch, "seconds": round(float(np.sum(secs)), 3) if secs else None,
            "seconds_per_patch_max": max(secs) if secs else None,
            "seconds_per_100_points": round(100.0 * float(np.sum(secs)) / points, 3) if points else None,
            "trajectory_points": points, "make_jobs": doc.get("make_jobs"), "wall_seconds": doc.get("wall_seconds"),
            "goal": {"seconds_per_patch_of_450_points": 30.0, "six_patch_face_seconds": 180.0}}


def _minutes(s):
    return "-" if s is None else f"{s / 60:.1f}"


def table(results: list[dict]) -> str:
    rows = ["| example | patches | pts/patch | optimise (min) | fabrication (min) | paper: model | patches | pts/patch | optimise (min) | fabrication (min) |",
            "|---|---|---|---|---|---|---|---|---|---|"]
    for r in results:
        pts = r.get("trajectory_points_per_patch") or []
        opt_s = sum(s["seconds"] for s in r["stages"] if s["stage"] == "optimise") if r["stages"] else None
        p = PAPER.get(r["example"])
        paper = f"{p[0]} | {p[1]} | {p[2]} | {p[3]} | {p[4]}" if p else "- | - | - | - | -"
        rows.append(f"| {r['example']} | {len(pts) or '-'} | {int(np.mean(pts)) if pts else '-'} | "
                    f"{_minutes(opt_s)} | {_minutes(r.get('fabrication_s'))} | {paper} |")
    return "\n".join(rows)


def main(argv=None) -> int:
    names = list(sys.argv[1:] if argv is None else argv) or sorted(
        p.parent.name for p in (ROOT / "examples").glob("*/design.json"))
    results = []
    for name in names:
        print(f"bench: example {name}", file=sys.stderr, flush=True)
        doc = run_example(name)
        write_result(name, doc)
        write_result(f"optimise-{name}", optimise_doc(doc))
        results.append(doc)
    print(table(results))
    return 0 if all(r["pipeline_exit"] == 0 for r in results) else 1


if __name__ == "__main__":
    sys.exit(main())
