"""Benchmark of ``sculpt reach`` (the reach map) on the bunny and the Moebius ring.

Each example is decomposed (its design.json), then the whole stage runs in-process in a forked
child (read patches.npz and cell.json, search, write reach.npz, reach-report.json and
reach.png; wall and CPU seconds): the modules are imported before the fork, as a process that
runs ``sculpt reach`` imports them once. Recorded: the reachable fraction and the area per
reason. Goal: at most 15 s on the bunny, 2 cores. The load average is recorded because the
machine is shared: wall time on a busy machine is longer than the CPU time.
"""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path

from bench._harness import measure, write_result

ROOT = Path(__file__).resolve().parent.parent
EXAMPLES = ("bunny", "mobius")
GOAL_SECONDS = 15.0


def run_stage(example: str, patches: Path, out: Path) -> dict:
    """The stage in-process; its exit code and the CPU seconds it used."""
    import time

    from stages.cli import main

    c0 = time.process_time()
    d = ROOT / "examples" / example
    rc = main(["reach", "-q", "--patches", str(patches), "--cell", str(d / "cell.json"), "--design",
               str(d / "design.json"), "-o", str(out)])
    return {"exit_code": rc, "cpu_seconds": time.process_time() - c0}


def main():
    import stages.reach  # noqa: F401  (imported before the fork, see the module docstring)
    from stages.cli import main as sculpt

    results = {}
    with tempfile.TemporaryDirectory() as tmp:
        for example in EXAMPLES:
            folder = Path(tmp) / example
            folder.mkdir()
            patches = folder / "patches.npz"
            assert sculpt(["decompose", "-q", "--design", str(ROOT / "examples" / example / "design.json"),
                           "-o", str(patches)]) == 0
            r = measure(run_stage, example, patches, folder / "reach.npz")
            assert r["value"]["exit_code"] == 0, r
            report = json.loads((folder / "reach-report.json").read_text())
            o = report["overall"]
            results[example] = {
                "seconds": r["seconds"], "cpu_seconds": r["value"]["cpu_seconds"], "peak_rss_mib": r["peak_rss_mib"],
                "faces": o["faces"], "samples": o["samples"], "reachable_fraction": o["reachable_fraction"],
                "area_cm2": 1e4 * o["area_m2"],
                "area_cm2_by_reason": {k: 1e4 * v for k, v in o["area_m2_by_reason"].items()},
                "fraction_by_reason": o["fraction_by_reason"], "search": report["search"]}
    write_result("reach", {
        "what": "sculpt reach on the example's patches.npz, cell.json and design.json (whole stage, imports excluded)",
        "examples": results, "goal": {"bunny_seconds": GOAL_SECONDS},
        "meets_goal": bool(results["bunny"]["seconds"] <= GOAL_SECONDS),
        "load_average": os.getloadavg()[0],
    })


if __name__ == "__main__":
    main()
