"""Regenerate the golden artefacts: ``python -m tests.golden.refresh`` (``make golden``).

Runs the case of ``tests/golden/case/`` through every stage twice into a
temporary folder, refuses if the two runs differ (a stage is not deterministic: it
names the files; every file must be byte-identical, reports up to their
wall-clock seconds), prints what changed against
``tests/golden/expected/`` (:func:`tests.golden.compare.compare`) and then
replaces the golden files with the new ones. ``--check`` only prints the
differences and exits 1 when there are any.

The chain is the Makefile's (decompose, init-paths, tool-directions, optimise,
retime, export-urscript, simulate of the initial poses and of the timed
trajectory), run in-process through :func:`stages.cli.main`, without the reach
map (its own tests have analytic oracles; simulate's split by it is tested apart).
"""

from __future__ import annotations

import argparse
import filecmp
import shutil
import sys
import tempfile
import time
from pathlib import Path

from tests.golden.compare import ARTEFACTS, Tolerance, compare, compare_file

HERE = Path(__file__).resolve().parent
CASE = HERE / "case"
EXPECTED = HERE / "expected"

#: files the case writes that are not golden: checked for determinism by refresh, never stored
#: (the PNG and MCAP are larger than everything else together; carved.ply is summarised by fidelity.json)
UNSTORED = ("initial/carved.ply", "initial/preview.png", "final/carved.ply", "final/preview.png", "trajectory.mcap")


class CaseFailed(RuntimeError):
    """A stage of the golden case exited non-zero or raised."""


def stage_commands(out: Path, case: Path = CASE) -> list[list[str]]:
    """The CLI arguments of every stage of the case, in pipeline order (outputs under ``out``)."""
    d, c = str(case / "design.json"), str(case / "cell.json")
    o = {name: str(out / name) for name in ("patches.npz", "toolpaths.npz", "poses.npz", "trajectory.npz",
                                             "timed.npz", "program.script")}
    return [
        ["decompose", "--design", d, "-o", o["patches.npz"]],
        ["init-paths", "--patches", o["patches.npz"], "--design", d, "--cell", c, "-o", o["toolpaths.npz"]],
        ["tool-directions", "--toolpaths", o["toolpaths.npz"], "--design", d, "--cell", c, "-o", o["poses.npz"]],
        ["optimise", "--patches", o["patches.npz"], "--poses", o["poses.npz"], "--cell", c,
         "-o", o["trajectory.npz"]],
        ["retime", "--trajectory", o["trajectory.npz"], "--cell", c, "-o", o["timed.npz"]],
        ["export-urscript", "--timed", o["timed.npz"], "--cell", c, "-o", o["program.script"]],
        ["simulate", "--patches", o["patches.npz"], "--cell", c, "--poses", o["poses.npz"],
         "-o", str(out / "initial" / "carved.ply")],
        ["simulate", "--patches", o["patches.npz"], "--cell", c, "--timed", o["timed.npz"],
         "-o", str(out / "final" / "carved.ply")],
    ]


def run_case(out, case: Path = CASE, quiet: bool = True) -> dict[str, float]:
    """Run every stage of the case into ``out``; returns seconds per stage. Raises :class:`CaseFailed`."""
    from stages.cli import main

    out = Path(out)
    (out / "initial").mkdir(parents=True, exist_ok=True)
    (out / "final").mkdir(parents=True, exist_ok=True)
    seconds = {}
    for argv in stage_commands(out, case):
        label = argv[0] if argv[0] != "simulate" else f"simulate {argv[argv.index('-o') + 1].split('/')[-2]}"
        start = time.perf_counter()
        try:
            rc = main([argv[0], "-q" if quiet else "-v", *argv[1:]])
        except Exception as e:  # a crash inside a stage: name the stage, keep the traceback chained
            raise CaseFailed(f"sculpt {label} crashed: {e.__class__.__name__}: {e}") from e
        seconds[label] = time.perf_counter() - start
        if rc != 0:
            raise CaseFailed(f"sculpt {' '.join(argv)} failed with exit status {rc}")
    return seconds


def run_differences(a, b, names) -> list[str]:
    """Files (relative names) that differ between two runs of the case in folders ``a`` and ``b``.

    Every file must be byte-identical, except the JSON reports, which must be equal
    apart from wall-clock seconds and the path they were written to
    (:data:`~tests.golden.compare.IGNORED_KEYS`, at zero tolerance).
    """
    exact = Tolerance(0.0, 0.0)
    return [n for n in names
            if (compare_file(Path(a) / n, Path(b) / n, exact, n) if n.endswith(".json")
                else not filecmp.cmp(Path(a) / n, Path(b) / n, shallow=False))]


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m tests.golden.refresh", description=__doc__.split("\n\n")[0])
    parser.add_argument("--check", action="store_true", help="only print the differences (exit 1 if any)")
    parser.add_argument("--once", action="store_true", help="run the case once (skip the determinism check)")
    args = parser.parse_args(argv)

    with tempfile.TemporaryDirectory(prefix="sculpt-golden-") as tmp:
        first, second = Path(tmp) / "a", Path(tmp) / "b"
        try:
            seconds = run_case(first)
            if not args.once:
                run_case(second)
        except CaseFailed as e:
            print(f"the golden case failed, nothing replaced: {e}", file=sys.stderr)
            return 2
        print("case ran in " + ", ".join(f"{k} {v:.1f} s" for k, v in seconds.items())
              + f" (total {sum(seconds.values()):.1f} s)")
        if not args.once:
            unstable = run_differences(first, second, [*ARTEFACTS, *UNSTORED])
            if unstable:
                print("NOT DETERMINISTIC: two runs of the case differ in " + ", ".join(unstable), file=sys.stderr)
                for n in unstable:  # which arrays / fields, at zero tolerance
                    if n in ARTEFACTS:
                        for d in compare_file(second / n, first / n, Tolerance(0.0, 0.0), n):
                            print("  " + d, file=sys.stderr)
                return 2
            print("deterministic: two runs are byte-identical in every file (reports: but for wall-clock seconds)")
        diffs = compare(first, EXPECTED)
        if not diffs:
            print(f"no differences against {EXPECTED}")
        else:
            print(f"{len(diffs)} differences against {EXPECTED}:")
            for d in diffs:
                print("  " + d)
        if args.check:
            return 1 if diffs else 0
        if EXPECTED.exists():
            shutil.rmtree(EXPECTED)
        for rel in ARTEFACTS:
            (EXPECTED / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(first / rel, EXPECTED / rel)
        print(f"wrote {len(ARTEFACTS)} golden files to {EXPECTED}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
