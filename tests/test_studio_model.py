"""The studio's design model: editing, undo and a lossless design.json, without a browser."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from sculpt.studio import pipeline as pl
from sculpt.studio.model import TOP_LEVEL_ORDER, DesignModel
from stages.studio import write_design

ROOT = Path(__file__).resolve().parent.parent
EXAMPLES = sorted(p.parent for p in (ROOT / "examples").glob("*/design.json"))


@pytest.mark.parametrize("folder", EXAMPLES, ids=lambda p: p.name)
def test_examples_reopen_losslessly(folder, tmp_path):
    doc = json.loads((folder / "design.json").read_text())
    model = DesignModel.from_json(pl.read_design(folder / "design.json"))
    assert model.to_json() == doc
    out = tmp_path / "design.json"
    write_design(out, pl.design_bytes(out, model.to_json(), model.dumps()))
    again = DesignModel.from_json(pl.read_design(out))
    assert again.dumps() == model.dumps()
    keys = list(again.to_json())
    assert keys == [k for k in TOP_LEVEL_ORDER if k in keys]


def test_empty_design_writes_only_what_the_user_set(tmp_path):
    m = DesignModel.empty("blob.ply")
    assert m.to_json() == {"schema": "sculpt.design", "version": 1, "mesh": "blob.ply"}
    m.add_stroke([0, 0, 1], patch="top")
    m.set_style("top", "short-stroke", ratio=2.5, seed=None)
    m.set_patch("top", "n_paths", 7)
    doc = m.to_json()
    assert doc["strokes"] == [{"patch": "top", "points": [[0.0, 0.0, 1.0]]}]
    assert doc["patches"] == {"top": {"n_paths": 7, "style": {"kind": "short-stroke", "ratio": 2.5}}}
    assert list(doc["patches"]["top"]) == ["n_paths", "style"]      # schema order, not insertion order
    write_design(tmp_path / "design.json", pl.design_bytes(tmp_path / "design.json", doc, m.dumps()))
    assert pl.read_design(tmp_path / "design.json") == doc


def test_style_kind_and_alignment_keep_what_the_user_set():
    m = DesignModel.empty("m.ply")
    m.set_style("p", "short-stroke", ratio=2.5)
    m.set_style_kind("p", "short-stroke")                  # the same kind again: its parameters stay
    assert m.patch_entry("p")["style"] == {"kind": "short-stroke", "ratio": 2.5}
    m.set_alignment("p", "radial")
    assert m.patch_entry("p")["style"] == {"kind": "short-stroke", "ratio": 2.5, "alignment": "radial"}
    assert m.alignment("p") == "radial"
    m.set_style_kind("p", "stipple")                       # another kind: the alignment carries over
    assert m.patch_entry("p")["style"] == {"kind": "stipple", "direction": "aligned", "align": "radial"}
    m.set_alignment("p", None)
    assert m.patch_entry("p")["style"] == {"kind": "stipple"} and m.alignment("p") is None
    m.set_style_kind("p", "contour")
    with pytest.raises(ValueError, match="contour"):
        m.set_alignment("p", "field")
    m.set_alignment("p", None)
    assert m.patch_entry("p")["style"] == {"kind": "contour"}
    doc = m.to_json()
    pl.resolve_design(doc, ".")                            # valid against the schema


def test_stroke_edits_and_undo():
    m = DesignModel.empty("m.ply")
    s = m.add_stroke([0, 0, 0])
    m.add_point(s, [1, 0, 0])
    m.add_point(s, [0.5, 0, 0], at=1)
    assert m.stroke_points(s) == [[0, 0, 0], [0.5, 0, 0], [1, 0, 0]]
    m.move_point(s, 2, [2, 0, 0])
    m.name_patch(s, "left")
    assert m.strokes[s]["patch"] == "left" and list(m.strokes[s]) == ["patch", "points"]
    m.delete_point(s, 0)
    assert m.stroke_points(s) == [[0.5, 0, 0], [2, 0, 0]]
    m.rename_patch("left", "right")
    assert m.strokes[s]["patch"] == "right"
    m.undo()
    assert m.strokes[s]["patch"] == "left"
    m.undo()
    assert m.stroke_points(s)[0] == [0, 0, 0]
    m.redo()
    assert m.stroke_points(s)[0] == [0.5, 0, 0]
    m.delete_stroke(s)
    assert "strokes" not in m.to_json()
    while m.undo():
        pass
    assert m.to_json() == DesignModel.empty("m.ply").to_json()
    assert not m.can_undo and m.can_redo


def test_deleting_the_last_point_removes_the_stroke():
    m = DesignModel.empty("m.ply")
    m.add_stroke([0, 0, 0])
    m.add_stroke([1, 1, 1])
    m.delete_point(0, 0)
    assert m.strokes == [{"points": [[1.0, 1.0, 1.0]]}]


def test_settings_removed_fall_back_to_defaults():
    m = DesignModel.empty("m.ply")
    m.set_patch("*", "blade", "side")
    m.set_corners("a", [[0, 0, 0]] * 4)
    assert m.to_json()["patches"] == {"*": {"blade": "side"}, "a": {"corners": [[0.0, 0.0, 0.0]] * 4}}
    m.set_corners("a", None)
    m.set_patch("*", "blade", None)
    assert "patches" not in m.to_json()
    m.set_field("tool", "rect-10")
    m.set_field("overlap_rings", 3)
    assert list(m.to_json())[-2:] == ["overlap_rings", "tool"]
    with pytest.raises(KeyError):
        m.set_field("strokes", [])
    with pytest.raises(KeyError):
        m.set_patch("a", "colour", 1)
    m.add_stroke([0, 0, 0])
    with pytest.raises(ValueError):
        m.name_patch(0, "*")


def test_a_schema_error_is_refused_on_save(tmp_path):
    m = DesignModel.empty("m.ply")
    m.set_patch("a", "n_paths", 0)          # the schema wants >= 1
    out = tmp_path / "design.json"
    out.write_text("good")
    with pytest.raises(pl.UserError, match="n_paths"):
        pl.design_bytes(out, m.to_json(), m.dumps())
    assert out.read_text() == "good"

def test_mesh_coordinates_round_trip():
    V, F = pl.load_mesh(ROOT / "examples/head/head.off")
    design = pl.resolve_design(pl.read_design(ROOT / "examples/head/design.json"), ROOT / "examples/head")
    T = pl.placed_mesh(V, F, design)
    P = V[:5]
    assert np.allclose(pl.to_mesh_coords(T, pl.to_workpiece(T, P)), P)


def test_replay_figures_per_program_of_the_golden_case():
    golden = ROOT / "tests" / "golden"
    cell = pl.load_cell(golden / "case" / "cell.json")
    replay = pl.load_replay(golden / "expected" / "timed.npz", golden / "expected" / "patches.npz", cell,
                            golden / "expected" / "export-report.json", max_frames=100)
    report = json.loads((golden / "expected" / "export-report.json").read_text())
    (fig,) = pl.program_figures(replay)
    (prog,) = report["programs"]
    timed = np.load(golden / "expected" / "timed.npz")
    assert fig["targets"] == prog["targets"] and fig["tools"] == prog["tools"]
    assert fig["start_s"] == pytest.approx(timed["t"][prog["first_sample"]])
    assert fig["end_s"] == pytest.approx(timed["t"][prog["last_sample"]])
    assert len(replay.t) <= 100 and replay.sample[0] == 0 and replay.sample[-1] == len(timed["t"]) - 1
