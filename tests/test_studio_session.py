"""The studio's controller without a browser: clicks as rays, live decompose, errors, paths, carving, save."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from sculpt.core import log
from sculpt.studio import pipeline as pl
from sculpt.studio.session import Session
from stages import studio

ROOT = Path(__file__).resolve().parent.parent
WAIT = 120.0          # s: the first decompose in a fresh checkout compiles the numba kernels


def plate(folder: Path) -> None:
    import trimesh

    from sculpt.geometry.mesh import height_field_mesh

    X, Y = np.meshgrid(np.linspace(-30, 30, 31), np.linspace(-20, 20, 21), indexing="xy")
    V, F = height_field_mesh(X, Y, 6.0 * np.exp(-(X ** 2 + Y ** 2) / 300.0))
    trimesh.Trimesh(V, F, process=False).export(folder / "plate.ply")


def start(folder: Path) -> tuple[Session, list]:
    log.set_level(-1)
    seen = []
    s = studio.open_session(folder, notify=seen.append)
    s.edited()
    assert s.worker.idle(WAIT)
    return s, seen


def click_down(s: Session, x_mm: float, y_mm: float) -> str | None:
    """A click straight down onto the workpiece at (x, y) mm of the workpiece frame."""
    return s.click(np.array([x_mm * 1e-3, y_mm * 1e-3, 1.0]), np.array([0.0, 0.0, -1.0]))


@pytest.fixture
def session(tmp_path):
    plate(tmp_path)
    s, seen = start(tmp_path)
    yield s, seen, tmp_path
    s.worker.stop()


def test_a_folder_with_only_a_mesh_starts_an_empty_design(session):
    s, seen, folder = session
    # the one setting a new design gets: a base under the model deep enough that the tools (the
    # tile cell's: 10 mm loops at the most) keep the optimiser's 5 mm from the turntable
    assert s.model.to_json() == {"schema": "sculpt.design", "version": 1, "mesh": "plate.ply",
                                 "base_height_mm": 15.0}
    assert s.dec.patch_names == ["all"] and s.dec_error is None
    assert any("tile example's cell" in text for _, text in s.messages)
    assert any("15 mm clay base (base_height_mm)" in text for _, text in s.messages)
    assert "patches" in seen and "paths" in seen
    assert s.paths is not None and len(s.paths.points) > 0


def test_clicks_add_move_and_delete_points_on_the_surface(session):
    s, seen, _ = session
    assert click_down(s, 0, 0) == "added"
    assert click_down(s, 100, 100) is None                     # off the mesh: nothing
    assert click_down(s, 10, 0) == "added"
    s.worker.idle(WAIT)
    pts = np.asarray(s.model.stroke_points(0))
    assert pts.shape == (2, 3)
    assert np.allclose(pts[0], [0, 0, 6.0], atol=0.05)          # snapped onto the swell's top (mesh mm)
    assert s.dec.patch_names == ["stroke-0"]
    s.new_stroke()
    click_down(s, -20, -10)
    assert len(s.model.strokes) == 2
    s.set_mode("move point")
    assert click_down(s, -20, -10) == "picked"
    assert click_down(s, -20, 10) == "moved"
    assert s.model.stroke_points(1)[0][1] == pytest.approx(10, abs=0.5)
    s.set_mode("delete point")
    assert click_down(s, -20, 10) == "deleted"
    assert len(s.model.strokes) == 1
    s.undo()
    assert len(s.model.strokes) == 2
    s.worker.idle(WAIT)
    assert s.dec_doc == s.model.to_json()


def test_a_failed_edit_keeps_the_last_good_state_and_is_not_saved(session):
    s, _, folder = session
    click_down(s, 0, 0)
    s.name_stroke("top")
    s.save()
    s.worker.idle(WAIT)
    good = (folder / "design.json").read_text()
    assert json.loads(good)["strokes"][0]["patch"] == "top"
    good_dec = s.dec
    s.model.add_stroke([0.0, 0.0, 50.0], patch="far")        # 44 mm off the surface: decompose refuses it
    s.edited()
    s.save()
    s.worker.idle(WAIT)
    assert s.dec is good_dec and s.dec_error
    assert "strokes[1]" in s.dec_error
    assert (folder / "design.json").read_text() == good
    assert any(level == "error" and "not saved" in text for level, text in s.messages)
    s.undo()
    s.worker.idle(WAIT)
    assert s.dec_error is None


def test_a_style_change_redraws_only_the_paths(session):
    s, seen, _ = session
    dec, first = s.dec, s.paths
    s.set_patch("style", {"kind": "contour"})
    s.worker.idle(WAIT)
    assert s.dec is dec, "patch settings do not decompose again"
    assert s.paths is not first and s.paths.report["style"] == "contour"
    s.set_patch("n_paths", 4)
    s.worker.idle(WAIT)
    assert len(s.paths.path_offsets) - 1 == 4
    assert s.model.to_json()["patches"] == {"all": {"n_paths": 4, "style": {"kind": "contour"}}}


def test_short_strokes_aligned_radially(session):
    s, _, _ = session
    s.set_style_kind("short-stroke")
    s.set_alignment("radial")
    s.worker.idle(WAIT)
    assert s.model.patch_entry("all")["style"] == {"kind": "short-stroke", "alignment": "radial"}
    assert s.paths.report["style"] == "short-stroke" and len(s.paths.path_offsets) > 3
    s.set_style_kind("isoline")
    s.set_alignment("field")                                   # isolines have none: said, not applied
    s.worker.idle(WAIT)
    assert s.messages[-1][0] == "error" and "no alignment" in s.messages[-1][1]
    assert s.model.patch_entry("all")["style"] == {"kind": "isoline"}


def test_the_carve_preview_of_the_patch(session):
    s, seen, _ = session
    s.request_preview()
    s.worker.idle(WAIT)
    assert "preview" in seen and s.preview is not None
    dev = s.preview.deviation_mm
    assert dev.shape == (len(s.dec.vertices),) and np.isfinite(dev).all()
    assert np.median(np.abs(dev)) < 2.0, "the isolines carve the plate close to the target"


def test_picked_corners_go_to_the_design(session):
    s, _, _ = session
    s.set_mode("pick corners")
    for x, y in ((-30, -20), (30, -20), (30, 20), (-30, 20)):
        click_down(s, 0.97 * x, 0.97 * y)
    s.worker.idle(WAIT)
    corners = s.model.patch_entry("all")["corners"]
    assert np.allclose(np.abs(corners)[:, :2], [[30, 20]] * 4, atol=1e-6)
    assert s.paths is not None and s.dec_error is None


def test_bad_folders_and_ports_are_one_line_errors(tmp_path):
    with pytest.raises(pl.UserError, match="no design.json and no mesh"):
        studio.files_of(tmp_path)
    (tmp_path / "design.json").write_text('{"schema": "sculpt.design", "version": 1, "mesh": "x.ply", "units": "in"}')
    with pytest.raises(pl.UserError, match="units"):
        studio.files_of(tmp_path)
    import socket

    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        with pytest.raises(pl.UserError, match="cannot serve"):
            studio.check_port("127.0.0.1", busy.getsockname()[1])


@pytest.mark.parametrize("radius_mm", [40.0, 5.5], ids=["40 mm", "5.5 mm: a tool width across"])
def test_a_closed_mesh_gets_a_proposal_of_disk_patches(tmp_path, radius_mm):
    import trimesh

    blob = trimesh.creation.icosphere(subdivisions=3, radius=radius_mm)
    blob.apply_scale([1.0, 0.8, 1.2])
    blob.export(tmp_path / "blob.ply")
    s, _ = start(tmp_path)
    try:
        assert not s.dec.patch_is_disk.all(), "a closed surface is not one disk"
        s.suggest()
        s.worker.idle(WAIT)
        assert len(s.model.strokes) >= 2 and s.dec.patch_is_disk.all()
        assert s.dec.patch_names == [st["patch"] for st in s.model.strokes]
        s.undo()
        assert not s.model.strokes
    finally:
        s.worker.stop()


def test_an_example_opens_with_its_patches(tmp_path):
    folder = tmp_path / "tile"
    shutil.copytree(ROOT / "examples" / "tile", folder)
    s, _ = start(folder)
    try:
        assert s.files.cell_note is None and s.dec.patch_names == ["all"]
        assert s.model.to_json() == json.loads((folder / "design.json").read_text())
    finally:
        s.worker.stop()


def test_a_failed_save_leaves_the_old_design_whole(session, monkeypatch):
    import errno
    import os

    s, _, folder = session
    click_down(s, 0, 0)
    s.save()
    s.worker.idle(WAIT)
    old = (folder / "design.json").read_bytes()
    s.name_stroke("top")
    s.worker.idle(WAIT)

    def full(fd):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(os, "fsync", full)
    s.save()
    s.worker.idle(WAIT)
    monkeypatch.undo()
    assert (folder / "design.json").read_bytes() == old
    assert sorted(p.name for p in folder.iterdir()) == ["design.json", "plate.ply"], "a temp file is left"
    level, text = s.messages[-1]
    assert level == "error" and "design.json" in text and "no space left" in text and "untouched" in text
    s.save()
    s.worker.idle(WAIT)
    assert json.loads((folder / "design.json").read_text())["strokes"][0]["patch"] == "top"


@pytest.mark.parametrize("case, args, words", [
    ("mesh that does not load", ["{f}"], ["plate.ply", "cannot read mesh"]),
    ("design.json failing its schema", ["{f}"], ["design.json", "units"]),
    ("not a folder", ["{f}/plate.ply"], ["plate.ply", "not a folder"]),
    ("port out of range", ["{f}", "--port", "70000"], ["--port", "65535"]),
    ("replay of another artefact", ["{f}", "--replay", "{f}/plate.ply"], ["plate.ply"]),
    ("port in use", ["{f}", "--port", "{busy}"], ["--port", "cannot serve", "in use"]),
])
def test_the_command_says_bad_input_in_one_line(case, args, words, tmp_path, capsys):
    """Exit 2, one line naming the file or option, nothing printed on stdout, nothing written. The
    port in use as a process: a studio that wrongly started would serve until the timeout."""
    import os
    import socket
    import subprocess
    import sys

    from stages.cli import main

    plate(tmp_path)
    if case == "mesh that does not load":
        (tmp_path / "plate.ply").write_bytes(b"ply\nformat ascii 1.0\nelement vertex 3\n")
    if case == "design.json failing its schema":
        (tmp_path / "design.json").write_text('{"schema": "sculpt.design", "version": 1, "mesh": "plate.ply", '
                                              '"units": "furlong"}')
    before = sorted(p.name for p in tmp_path.iterdir())
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        argv = [a.replace("{f}", str(tmp_path)).replace("{busy}", str(busy.getsockname()[1])) for a in args]
        if case == "port in use":
            done = subprocess.run([sys.executable, "-m", "stages.cli", "studio", "-q", *argv], capture_output=True,
                                  text=True, cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT)}, timeout=60)
            rc, out, err = done.returncode, done.stdout, done.stderr
        else:
            capsys.readouterr()
            try:
                rc = main(["studio", "-q", *argv])
            except SystemExit as e:
                rc = e.code
            out, err = capsys.readouterr()
    lines = [line for line in err.splitlines() if line.strip()]
    assert rc == 2 and len(lines) == 1, (case, rc, err)
    assert lines[0].startswith("sculpt studio: error: ") and all(w in lines[0] for w in words), lines[0]
    assert out == "", "no URL printed"
    assert sorted(p.name for p in tmp_path.iterdir()) == before
