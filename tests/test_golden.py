"""Golden-artefact regression: the small case of tests/golden/case/ through every stage, compared
with tests/golden/expected/ (tolerances in tests/golden/compare.py). When a change of the output
is intended, `make golden` regenerates the golden files and prints what changed."""

from __future__ import annotations

import json
import re
import shutil

import numpy as np
import pytest

from sculpt.core.artefacts import encode_npz
from tests.golden.compare import ARTEFACTS, GEOMETRY, NUMERIC, compare, compare_file, read_npz
from tests.golden.refresh import EXPECTED, run_case


@pytest.fixture(scope="module")
def case_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("golden")
    run_case(out)  # every stage via stages.cli.main, in-process; raises on a non-zero exit status
    return out


def test_case_matches_golden_artefacts(case_run):
    diffs = compare(case_run, EXPECTED)
    assert not diffs, ("the golden case's artefacts changed (if intended: `make golden`, then commit "
                       "tests/golden/expected/):\n  " + "\n  ".join(diffs))


def test_case_is_a_real_job(case_run):
    """The golden case is worth comparing: 6 DoF, a few cuts, a feasible trajectory that carves the patch."""
    meta, traj = read_npz(case_run / "trajectory.npz")
    assert traj["q"].shape[1] == 6 and meta["feasible"] is True
    assert 2 <= len(np.unique(traj["cut_id"][traj["segment"] == 2])) <= 4
    fidelity = json.loads((case_run / "final" / "fidelity.json").read_text())
    assert fidelity["removed_volume_cm3"] > 0.5 and fidelity["overall"]["within_fraction"] > 0.5
    assert (case_run / "program.script").read_text().count("servoj(") > 10


# --------------------------------------------------------------------------
# the comparison itself can fail


@pytest.fixture
def golden_copy(tmp_path):
    if not EXPECTED.exists():
        pytest.fail(f"no golden files in {EXPECTED}: run `make golden`")
    copy = tmp_path / "copy"
    shutil.copytree(EXPECTED, copy)
    assert compare(copy, EXPECTED) == []
    return copy


def _rewrite_npz(path, edit):
    meta, arrays = read_npz(path)
    edit(meta, arrays)
    path.write_bytes(encode_npz(meta, arrays))


def test_comparison_catches_a_changed_array(golden_copy):
    def nudge(meta, arrays):
        arrays["q"] = arrays["q"].copy()
        arrays["q"][3, 2] += 1e-4            # 100 x the optimise tolerance
    _rewrite_npz(golden_copy / "trajectory.npz", nudge)
    diffs = compare(golden_copy, EXPECTED)
    assert len(diffs) == 1 and diffs[0].startswith("trajectory.npz: q: 1 of ") and "[3, 2]" in diffs[0]

    def relabel(meta, arrays):
        arrays["face_label"] = arrays["face_label"].copy()
        arrays["face_label"][7] += 1         # integer arrays are exact
    _rewrite_npz(golden_copy / "patches.npz", relabel)
    assert any(d.startswith("patches.npz: face_label: 1 of 800 values differ (exact)")
               for d in compare(golden_copy, EXPECTED))


def test_comparison_tolerates_last_bit_noise_and_ignored_meta(golden_copy):
    def noise(meta, arrays):
        arrays["position"] = arrays["position"] * (1 + 1e-12)   # within the geometry tolerance
        meta["sculpt_version"] = "99.0.0"                       # ignored
        meta["inputs"] = {k: "0" * 64 for k in meta["inputs"]}  # ignored: hashes of upstream files
    _rewrite_npz(golden_copy / "poses.npz", noise)
    assert compare(golden_copy, EXPECTED) == []
    report = json.loads((golden_copy / "optimise-report.json").read_text())
    report["seconds"] = report["seconds"] + 100.0                # wall clock: ignored
    report["written"] = "/elsewhere/trajectory.npz"
    (golden_copy / "optimise-report.json").write_text(json.dumps(report))
    assert compare(golden_copy, EXPECTED) == []


def test_comparison_catches_a_changed_meta_field(golden_copy):
    def rename(meta, arrays):
        meta["patch_names"] = ["renamed"]
        meta["mesh_sha256"] = "0" * 64    # the mesh hash is kept, unlike file hashes
    _rewrite_npz(golden_copy / "poses.npz", rename)
    diffs = compare(golden_copy, EXPECTED)
    assert any("poses.npz: meta.patch_names[0]" in d for d in diffs)
    assert any("poses.npz: meta.mesh_sha256" in d for d in diffs)

    report = json.loads((golden_copy / "retime-report.json").read_text())
    report["duration_s"] += 0.008                                # one control period
    (golden_copy / "retime-report.json").write_text(json.dumps(report))
    assert any(d.startswith("retime-report.json.duration_s:") for d in compare(golden_copy, EXPECTED))


def test_comparison_catches_a_changed_script_number(golden_copy):
    path = golden_copy / "program.script"
    lines = path.read_text().splitlines(keepends=True)
    k = next(i for i, line in enumerate(lines) if line.strip().startswith("servoj(["))
    # the last printed digit may move (rounding), more may not
    number = re.search(r"-?\d+\.\d{6}", lines[k]).group()
    last_digit = f"{float(number) + 1e-6:.6f}"
    lines_ok = lines[:k] + [lines[k].replace(number, last_digit, 1)] + lines[k + 1:]
    path.write_text("".join(lines_ok))
    assert compare(golden_copy, EXPECTED) == []
    changed = f"{float(number) + 1e-3:.6f}"
    path.write_text("".join(lines[:k] + [lines[k].replace(number, changed, 1)] + lines[k + 1:]))
    diffs = compare(golden_copy, EXPECTED)
    assert len(diffs) == 1 and diffs[0].startswith(f"program.script: line {k + 1}: number 1 is {changed}")
    path.write_text("".join(lines[:k] + lines[k + 1:]))          # a dropped line
    assert any("lines, expected" in d for d in compare(golden_copy, EXPECTED))


def test_comparison_reports_missing_and_extra(golden_copy, tmp_path):
    (golden_copy / "final" / "fidelity.json").unlink()
    assert compare(golden_copy, EXPECTED) == ["final/fidelity.json: not produced"]
    def extra(meta, arrays):
        arrays["extra"] = np.zeros(3)
        del arrays["t"]
    _rewrite_npz(golden_copy / "timed.npz", extra)
    diffs = compare_file(golden_copy / "timed.npz", EXPECTED / "timed.npz", NUMERIC)
    assert "timed.npz: array 't' missing" in diffs and any("unexpected array 'extra'" in d for d in diffs)
    assert compare_file(golden_copy / "poses.npz", tmp_path / "none.npz", GEOMETRY)[0].endswith("no golden copy "
                                                                                             "(run `make golden`)")
    assert set(ARTEFACTS) >= {"patches.npz", "toolpaths.npz", "poses.npz", "trajectory.npz", "timed.npz",
                              "program.script", "optimise-report.json", "retime-report.json",
                              "export-report.json", "toolpaths-report.json", "final/fidelity.json"}


def test_case_mesh_is_its_generator_output():
    """surface.ply is make_mesh.py's height field (float32 in the PLY), so the case can be regenerated."""
    import trimesh

    from tests.golden.case.make_mesh import height_field
    from tests.golden.refresh import CASE

    V, F = height_field()
    mesh = trimesh.load(CASE / "surface.ply", process=False)
    assert len(F) == 800 and np.array_equal(np.asarray(mesh.faces), F)
    assert np.allclose(np.asarray(mesh.vertices), V, atol=1e-5)
