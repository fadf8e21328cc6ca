"""A stand-in for the ``sculpt`` command that records each stage's cost.

``make pipeline SCULPT="python -m bench.record"`` runs every stage through
this wrapper: it starts the real command as a child, waits for it with
``os.wait4`` and appends ``{"stage", "step", "argv", "seconds", "peak_rss_mib",
"exit"}`` as one JSON line to the file named by ``$SCULPT_BENCH_LOG``. ``step``
tells the runs of one stage apart: ``"patch <id>"``, ``"merge"`` and ``"list-patches"`` for the
per-patch optimisation targets, else the stage name.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time


def step(argv: list) -> str:
    """What one run of a stage did: ``patch <id>`` / ``patch <name>`` / ``merge`` for optimise, else the stage."""
    for flag in ("--patch-id", "--patch"):
        if flag in argv[:-1]:
            return f"patch {argv[argv.index(flag) + 1]}"
    if "--merge" in argv:
        return "merge"
    if "--list-patches" in argv:
        return "list-patches"
    return argv[0] if argv else ""


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    t0 = time.perf_counter()
    proc = subprocess.Popen([sys.executable, "-m", "stages", *argv])
    _, status, usage = os.wait4(proc.pid, 0)
    seconds = time.perf_counter() - t0
    code = os.waitstatus_to_exitcode(status)
    log = os.environ.get("SCULPT_BENCH_LOG")
    if log:
        with open(log, "a") as f:
            f.write(json.dumps({"stage": argv[0] if argv else "", "step": step(argv), "argv": argv, "seconds": round(seconds, 3),
                                "peak_rss_mib": round(usage.ru_maxrss / 1024.0, 1), "exit": code}) + "\n")
    return code


if __name__ == "__main__":
    sys.exit(main())
