"""The golden case run twice, in other folders and under other hash seeds: every primary artefact
byte-identical, reports equal up to their timing fields.

:func:`golden_outputs` (one run per test session, in a subprocess) is also the valid artefact set
the bad-input campaign and the fault tests start from.
"""

from __future__ import annotations

import hashlib
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent

#: The primary artefact of every stage of the golden case (make's targets).
PRIMARIES = ("patches.npz", "toolpaths.npz", "poses.npz", "trajectory.npz", "timed.npz", "program.script",
             "initial/carved.ply", "final/carved.ply")
#: The files written beside a primary (reports, the program index and the MCAP log).
SECONDARIES = ("toolpaths-report.json", "optimise-report.json", "retime-report.json", "export-report.json",
               "program-index.json", "trajectory.mcap", "initial/fidelity.json", "final/fidelity.json")
PREVIEWS = ("initial/preview.png", "final/preview.png")
#: Report fields that measure the run, not its result.
TIMING_KEYS = ("seconds", "wall_s", "elapsed_s", "timings")
#: Report fields that name where the run wrote (optimise-report's ``written``: the output path).
WHERE_KEYS = ("written",)


def run_golden(out: Path, hash_seed: str) -> None:
    """Run every stage of the golden case into ``out`` in a fresh interpreter."""
    env = {**os.environ, "PYTHONHASHSEED": hash_seed, "PYTHONPATH": str(ROOT)}
    code = "import sys; from tests.golden.refresh import run_case; run_case(sys.argv[1])"
    done = subprocess.run([sys.executable, "-c", code, str(out)], cwd=out.parent, env=env, capture_output=True,
                          text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]


def golden_outputs(tmp_path_factory) -> Path:
    """The golden case's artefacts, made once per test session (shared by the modules that import this)."""
    out = tmp_path_factory.getbasetemp() / "golden-run" / "case"
    if not (out.parent / "DONE").exists():
        out.mkdir(parents=True, exist_ok=True)
        run_golden(out, "0")
        (out.parent / "DONE").write_text("")
    return out


def sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def without_timings(doc):
    if isinstance(doc, dict):
        return {k: without_timings(v) for k, v in doc.items() if k not in TIMING_KEYS}
    if isinstance(doc, list):
        return [without_timings(v) for v in doc]
    return doc


@pytest.fixture(scope="module")
def two_runs(tmp_path_factory):
    first = golden_outputs(tmp_path_factory)
    second = tmp_path_factory.mktemp("elsewhere") / "another-name"
    second.mkdir()
    run_golden(second, "12345")
    return first, second


def test_primaries_are_byte_identical(two_runs):
    a, b = two_runs
    differ = [name for name in PRIMARIES if sha(a / name) != sha(b / name)]
    assert not differ, f"primary artefacts differ between two runs: {differ}"


def test_secondaries_differ_only_in_timings(two_runs):
    a, b = two_runs
    for name in SECONDARIES:
        if name.endswith(".json"):
            da, db = ({k: v for k, v in without_timings(json.loads((d / name).read_text())).items()
                       if k not in WHERE_KEYS} for d in (a, b))
            assert da == db, name
        else:
            assert sha(a / name) == sha(b / name), name


def test_reports_name_the_set_they_were_written_with(two_runs):
    a, _ = two_runs
    from stages._outputs import check_manifest

    for report, primary in (("toolpaths-report.json", "toolpaths.npz"), ("retime-report.json", "timed.npz"),
                            ("optimise-report.json", "trajectory.npz"), ("export-report.json", "program.script"),
                            ("initial/fidelity.json", "initial/carved.ply"), ("final/fidelity.json", "final/carved.ply")):
        doc = json.loads((a / report).read_text())
        assert doc["outputs_sha256"]["output"] == sha(a / primary), report
        check_manifest(a / report, doc, a / primary)


def test_previews_do_not_depend_on_the_folder(two_runs):
    a, b = two_runs
    differ = [name for name in PREVIEWS if sha(a / name) != sha(b / name)]
    assert not differ, f"the previews differ between the two folders: {differ}"
