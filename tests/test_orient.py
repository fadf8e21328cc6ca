"""sculpt orient: the mounting it proposes against an analytic oracle, its report, determinism and
bad options."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import trimesh

from sculpt.core.artefacts import load_json
from sculpt.core.config import load_design
from sculpt.reach.orient import Mounting, Outcome, best
from tests.conftest import write_json

EXAMPLE_CELL = Path(__file__).resolve().parents[1] / "examples" / "bunny" / "cell.json"
#: a bar of 80 x 30 x 30 mm, long along its x
BAR_MM = (80.0, 30.0, 30.0)
OPTIONS = ("--ups", "z,x", "--heights-mm", "20", "--diameters-mm", "12", "--spacing-mm", "8")


def _bar_folder(d: Path) -> Path:
    m = trimesh.creation.box(extents=BAR_MM)
    for _ in range(3):
        m = m.subdivide()
    m.export(d / "bar.ply")
    write_json(d / "cell.json", json.loads(EXAMPLE_CELL.read_text()))
    return write_json(d / "design.json", {"schema": "sculpt.design", "version": 1, "mesh": "bar.ply", "units": "mm",
                                          "tool": "rect-10"})


@pytest.fixture(scope="module")
def bar(tmp_path_factory):
    from stages.cli import main

    d = tmp_path_factory.mktemp("orient")
    _bar_folder(d)
    (d / "out").mkdir()
    assert main(["orient", "-q", "--design", str(d / "design.json"), "--cell", str(d / "cell.json"), *OPTIONS,
                 "-o", str(d / "out" / "design.json")]) == 0
    return d


def test_the_bar_stands_on_its_end(bar):
    """Oracle: the faces facing up and sideways are reached, only the face facing down 20 mm over
    the turntable is (mostly) out of reach, the table in the way: so the mounting with the smallest
    face down wins, standing on its 30 x 30 mm end (up x), not lying on an 80 x 30 mm side (up z),
    nor lying on the turntable as designed (where the sides' bottom band is blocked too)."""
    rep = load_json(bar / "out" / "orient-report.json", "sculpt.orient-report")
    own, lying, standing = rep["candidates"]
    assert own["own"] and own["up"] == "z" and own["pedestal"] is None
    assert (lying["up"], standing["up"]) == ("z", "x")
    assert rep["chosen"] == 2 and rep["after"] == standing["target_reachable_fraction"]
    assert rep["before"] == own["target_reachable_fraction"] < lying["target_reachable_fraction"]
    x, y, z = BAR_MM
    total = 2 * (x * y + x * z + y * z)
    join = np.pi * (6.0 + 2.0) ** 2                     # the 12 mm stem's footprint with its 2 mm band
    for row, down in ((lying, x * y), (standing, y * z)):
        blocked = (down - join) / (total - join)
        assert 0.0 < 1.0 - row["target_reachable_fraction"] <= blocked + 0.01
        assert row["fraction_by_reason"]["pedestal_join"] == pytest.approx(join / total, rel=0.25)
    assert standing["target_reachable_fraction"] > lying["target_reachable_fraction"] + 0.08


def test_the_written_design_carries_the_mounting(bar):
    d = load_design(bar / "out" / "design.json")
    assert d["up"] == "x"
    assert d["pedestal"]["height_mm"] == 20.0 and d["pedestal"]["diameter_mm"] == 12.0
    assert (bar / "out" / d["mesh"]).resolve() == (bar / "bar.ply").resolve()
    assert d["tool"] == "rect-10"


def test_orient_is_deterministic(bar):
    from stages.cli import main

    again = bar / "again"
    again.mkdir()
    assert main(["orient", "-q", "--design", str(bar / "design.json"), "--cell", str(bar / "cell.json"), *OPTIONS,
                 "-o", str(again / "design.json")]) == 0
    assert (again / "design.json").read_bytes() == (bar / "out" / "design.json").read_bytes()
    a = load_json(again / "orient-report.json", "sculpt.orient-report")
    b = load_json(bar / "out" / "orient-report.json", "sculpt.orient-report")
    for r in a["candidates"] + b["candidates"]:
        r.pop("seconds")
    assert a["candidates"] == b["candidates"] and a["chosen"] == b["chosen"]


def test_the_best_of_equals_is_the_own_then_the_lowest_stem_and_never_a_refused_one():
    def o(f, refused=None, h=20.0, own=False):
        return Outcome(Mounting("z", None if own else h, own), {}, {}, f, refused)

    assert best([o(0.5, own=True), o(0.7), o(0.7)]) == 1
    assert best([o(0.5, own=True), o(0.7, h=60.0), o(0.7, h=40.0), o(0.7, h=40.0)]) == 2
    assert best([o(0.7, own=True), o(0.7, h=20.0)]) == 0
    assert best([o(0.0, "no", own=True), o(0.2), o(0.9, "no")]) == 1
    assert best([o(0.0, "no", own=True), o(0.0, "no")]) == 0


@pytest.mark.parametrize("option, value, word", [("--ups", "z,up", "--ups"), ("--heights-mm", "20,-5", "--heights-mm"),
                                                 ("--diameters-mm", "a", "--diameters-mm"),
                                                 ("--spacing-mm", "0", "--spacing-mm")])
def test_bad_options_are_one_error_line(tmp_path, run_cli, option, value, word):
    _bar_folder(tmp_path)
    rc, _, err = run_cli("orient", "--design", tmp_path / "design.json", "--cell", tmp_path / "cell.json",
                         option, value, "-o", tmp_path / "out.json")
    assert rc == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("sculpt orient: error: ") and word in lines[0]
    assert not (tmp_path / "out.json").exists()


def test_help_explains(run_cli):
    with pytest.raises(SystemExit):
        run_cli("orient", "--help")


def test_a_tilt_turns_the_model_about_x_then_y():
    """Oracle: up z tilted 90 deg about x is up y (Rx(+90): y -> z), tilted -90 about y is up x."""
    from sculpt.geometry.mesh import workpiece_transform

    V = np.array([[1.0, 2.0, 3.0], [-4.0, 0.5, 2.0], [0.0, -1.0, 7.0]])
    for tilt, up in (((90.0, 0.0), "y"), ((0.0, -90.0), "x")):
        T = workpiece_transform(V, up="z", placement="base", tilt_deg=tilt)
        assert np.allclose(T, workpiece_transform(V, up=up, placement="base"), atol=1e-15)
    T = workpiece_transform(V, up="z", placement="none", tilt_deg=(30.0, 0.0))
    a = np.radians(30.0)
    assert np.allclose(T[:3, :3] / 1e-3, [[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])


def test_tilted_candidates_and_the_written_tilt(tmp_path):
    from sculpt.reach.orient import candidates
    from stages.cli import main

    c = candidates(["z", "x"], [20.0, 40.0], [30.0])
    assert len(c) == 1 + 2 * 5 * 2 and c[0].own
    assert {m.tilt_deg for m in c[1:]} == {(0.0, 0.0), (30.0, 0.0), (-30.0, 0.0), (0.0, 30.0), (0.0, -30.0)}
    # a bar tilted 90 deg about y stands on its end like up x
    _bar_folder(tmp_path)
    assert main(["orient", "-q", "--design", str(tmp_path / "design.json"), "--cell", str(tmp_path / "cell.json"),
                 "--ups", "z", "--tilts-deg", "90", "--heights-mm", "20", "--diameters-mm", "12", "--spacing-mm", "8",
                 "-o", str(tmp_path / "out.json")]) == 0
    d = load_design(tmp_path / "out.json")
    assert d["up"] == "z" and d["up_tilt_deg"] in ([0.0, 90.0], [0.0, -90.0])
