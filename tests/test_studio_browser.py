"""The studio in a real browser: Debian's chromium driven by Playwright, headless, software WebGL.

On a mesh that is not among the examples (a wavy plate written here, no
design.json, no cell.json), in the browser only: the page loads and the canvas
draws the mesh; clicks on the mesh draw two strokes (one named in the panel)
that the server's model sees, snapped onto the surface, and decompose into two
disk patches; a style change redraws the paths; the carve preview colours the
target; Save writes a design.json that every stage runs on to a program.
Replay plays the golden case's timed trajectory. Set
STUDIO_SCREENSHOTS to a folder to keep the screenshots (docs/studio/ holds the
README's).
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent
CHROMIUM = Path("/usr/bin/chromium")
CHROMIUM_ARGS = ["--use-gl=swiftshader", "--enable-unsafe-swiftshader", "--no-sandbox",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync", "--no-first-run"]
VIEWPORT = {"width": 900, "height": 600}
#: the notice that WebGL runs in software covers part of the view
HIDE_NOTICES = ".mantine-Notification-root { display: none !important; }"
#: ms for one browser action: software WebGL on a busy machine renders a frame in seconds
ACTION_TIMEOUT = 90_000

pytest.importorskip("viser", reason="viser is not installed (pip install -e '.[test]')")
sync_api = pytest.importorskip("playwright.sync_api", reason="playwright is not installed (pip install -e '.[test]')")
if not CHROMIUM.exists():
    pytest.skip(f"no browser: {CHROMIUM} is not installed (apt-get install chromium)", allow_module_level=True)


def wait_for(cond, timeout: float = 30.0, what: str = "condition"):
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        out = cond()
        if out:
            return out
        time.sleep(0.1)
    raise AssertionError(f"timed out after {timeout:g} s waiting for {what}")


def write_plate(folder: Path) -> Path:
    """A 60 x 40 mm plate with a 6 mm swell (mm units, z up), as PLY."""
    import trimesh

    from sculpt.geometry.mesh import height_field_mesh

    X, Y = np.meshgrid(np.linspace(-30, 30, 31), np.linspace(-20, 20, 21), indexing="xy")
    Z = 6.0 * np.exp(-(X ** 2 + Y ** 2) / 300.0)
    V, F = height_field_mesh(X, Y, Z)
    path = folder / "plate.ply"
    trimesh.Trimesh(V, F, process=False).export(path)
    return path


def screenshot(page, folder: Path, name: str) -> np.ndarray:
    from PIL import Image

    path = folder / f"{name}.png"
    page.screenshot(path=str(path))
    keep = os.environ.get("STUDIO_SCREENSHOTS")
    if keep:
        Path(keep).mkdir(parents=True, exist_ok=True)
        shutil.copy(path, Path(keep) / path.name)
    return np.asarray(Image.open(path).convert("RGB")).astype(np.int16)


def canvas_changed(a: np.ndarray, b: np.ndarray, threshold: int = 30) -> int:
    """Pixels of the 3D view (left of the panel) that differ between two screenshots."""
    left = slice(0, int(0.7 * a.shape[1]))
    return int((np.abs(a[:, left] - b[:, left]).max(axis=2) > threshold).sum())


@pytest.fixture(scope="module")
def studio(tmp_path_factory):
    """The studio app in this process (so the test sees the server's model) on a new plate folder."""
    from sculpt.core import log
    from sculpt.studio.app import StudioApp
    from stages.studio import open_session

    log.set_level(-1)
    folder = tmp_path_factory.mktemp("plate")
    write_plate(folder)
    session = open_session(folder)
    app = StudioApp(session, "127.0.0.1", 0)
    session.edited()
    assert session.worker.idle(120), "the first decomposition did not finish"
    yield app, session, folder
    app.stop()


@pytest.fixture(scope="module")
def browser():
    """One headless chromium for the module (one Playwright per thread: its sync API runs a loop)."""
    with sync_api.sync_playwright() as p:
        browser = p.chromium.launch(executable_path=str(CHROMIUM), headless=True, args=CHROMIUM_ARGS)
        yield browser
        browser.close()


@pytest.fixture(scope="module")
def page(studio, browser):
    app = studio[0]
    page = browser.new_page(viewport=VIEWPORT)
    page.set_default_timeout(ACTION_TIMEOUT)
    page.goto(app.url)
    page.wait_for_selector("canvas")
    page.get_by_text("Save design.json").wait_for()
    page.add_style_tag(content=HIDE_NOTICES)
    wait_for(lambda: app.server.get_clients(), what="the browser's connection")
    time.sleep(1.0)          # the first frames with the meshes
    yield page
    page.close()


def screen_point(app, P) -> tuple[float, float]:
    """Pixel (x, y) of the browser's view where the workpiece point P (m) shows (the client's camera,
    OpenCV convention: +z forward, +y down)."""
    import viser.transforms as vtf

    cam = next(iter(app.server.get_clients().values())).camera
    R = vtf.SO3(np.asarray(cam.wxyz)).as_matrix()
    x, y, z = R.T @ (np.asarray(P, dtype=np.float64) - np.asarray(cam.position))
    f = 0.5 * cam.image_height / np.tan(0.5 * cam.fov)
    return 0.5 * cam.image_width + f * x / z, 0.5 * cam.image_height + f * y / z


def text_input(page, label: str):
    """The text field of a viser panel row (its label is not tied to the input for a screen reader)."""
    return page.locator(f"xpath=//label[text()='{label}']/ancestor::div[.//input][1]//input")


def choose(page, label: str, option: str) -> None:
    """Pick ``option`` of the panel's dropdown ``label``."""
    page.get_by_role("combobox", name=label).click()
    page.get_by_role("option", name=option, exact=True).click()


def click_at(page, app, point_mm) -> None:
    """A click in the browser on the plate's point (mm, workpiece frame)."""
    x, y = screen_point(app, np.asarray(point_mm) * 1e-3)
    page.mouse.click(x, y)


def test_the_canvas_draws_the_mesh(studio, page, tmp_path):
    app, session, _ = studio
    shown = screenshot(page, tmp_path, "design-start")
    assert len(np.unique(shown.reshape(-1, 3), axis=0)) > 50, "the page is blank"
    for h in app._patch_handles:
        h.visible = False
    time.sleep(0.5)
    hidden = screenshot(page, tmp_path, "design-hidden")
    for h in app._patch_handles:
        h.visible = True
    time.sleep(0.5)
    assert canvas_changed(shown, hidden) > 2000, "no mesh pixels in the 3D view"


def test_clicks_on_the_mesh_draw_named_strokes_and_patches(studio, page, tmp_path):
    """Two strokes drawn and one named in the browser: the server's model has them, snapped onto the
    plate, and the decomposition's two patches are drawn."""
    app, session, folder = studio
    before = screenshot(page, tmp_path, "before-click")
    top = session.surface[0][np.argmax(session.surface[0][:, 2])] * 1e3
    click_at(page, app, top)
    wait_for(lambda: session.model.strokes, what="a stroke point in the server's model")
    p = np.asarray(session.model.strokes[0]["points"][0])
    assert np.linalg.norm(p[:2]) < 3 and abs(p[2] - 6.0) < 0.1, f"the point {p} is not on the swell's top (mm)"
    text_input(page, "Patch name").fill("swell")
    page.get_by_role("button", name="Name stroke").click()
    wait_for(lambda: session.model.strokes[0].get("patch") == "swell", what="the stroke's patch name")
    page.get_by_role("button", name="New stroke").click()
    wait_for(lambda: session.active_stroke is None, what="a new stroke")
    click_at(page, app, [-22.0, 0.0, 0.0])
    click_at(page, app, [-22.0, 10.0, 0.0])
    wait_for(lambda: len(session.model.strokes) == 2 and len(session.model.strokes[1]["points"]) == 2,
             what="the second stroke's two points")
    assert session.worker.idle(60)
    wait_for(lambda: session.dec is not None and session.dec.patch_names == ["swell", "stroke-1"],
             what="the two patches")
    assert session.dec.patch_is_disk.all() and session.dec_error is None
    time.sleep(0.5)
    after = screenshot(page, tmp_path, "studio-design")
    assert canvas_changed(before, after) > 1000, "the strokes and their patches are not drawn"


def test_a_style_change_redraws_the_paths(studio, page, tmp_path):
    app, session, _ = studio
    wait_for(lambda: session.paths is not None and session.paths.patch == "swell", what="the paths of 'swell'")
    assert session.worker.idle(30)
    first = session.paths
    before = screenshot(page, tmp_path, "before-style")
    choose(page, "Style", "contour")
    wait_for(lambda: session.model.patch_entry("swell").get("style") == {"kind": "contour"},
             what="the style in the model")
    wait_for(lambda: session.paths is not None and session.paths is not first, what="new paths")
    assert session.paths.report["style"] == "contour" and len(session.paths.points) > 10
    time.sleep(0.5)
    after = screenshot(page, tmp_path, "studio-paths")
    assert canvas_changed(before, after) > 100, "the new paths are not drawn"
    # the other patch: short strokes aligned radially
    choose(page, "Patch", "stroke-1")
    wait_for(lambda: session.paths is not None and session.paths.patch == "stroke-1", what="the paths of 'stroke-1'")
    choose(page, "Style", "short-stroke")
    choose(page, "Alignment", "radial")
    wait_for(lambda: session.model.patch_entry("stroke-1").get("style") == {"kind": "short-stroke",
                                                                            "alignment": "radial"},
             what="the second patch's style in the model")
    assert session.worker.idle(30)
    assert session.paths.patch == "stroke-1" and session.paths.report["style"] == "short-stroke"
    choose(page, "Patch", "swell")
    wait_for(lambda: session.paths is not None and session.paths.patch == "swell", what="the paths of 'swell' again")


def test_the_carve_preview_colours_the_target(studio, page, tmp_path):
    app, session, _ = studio
    before = screenshot(page, tmp_path, "before-carve")
    page.get_by_role("button", name="Carve preview").click()
    wait_for(lambda: session.preview is not None, timeout=60, what="the carve preview")
    time.sleep(0.5)
    after = screenshot(page, tmp_path, "studio-carve")
    assert canvas_changed(before, after) > 1000, "the deviation colours are not drawn"


def test_save_writes_a_design_the_stages_run_on(studio, page, tmp_path):
    """Save in the browser; every stage runs on it (the tile's cell, as the studio used) to a
    program that carves the plate."""
    from stages.cli import main

    app, session, folder = studio
    page.get_by_role("button", name="Save design.json").click()
    design = folder / "design.json"
    wait_for(design.exists, what="design.json")
    doc = json.loads(design.read_text())
    assert doc["mesh"] == "plate.ply"
    assert doc["patches"] == {"swell": {"style": {"kind": "contour"}},
                              "stroke-1": {"style": {"kind": "short-stroke", "alignment": "radial"}}}
    assert [s.get("patch") for s in doc["strokes"]] == ["swell", None]
    cell = ROOT / "examples" / "tile" / "cell.json"
    assert main(["decompose", "-q", "--design", str(design), "-o", str(tmp_path / "patches.npz")]) == 0
    assert main(["init-paths", "-q", "--patches", str(tmp_path / "patches.npz"), "--design", str(design),
                 "--cell", str(cell), "-o", str(tmp_path / "toolpaths.npz")]) == 0
    report = json.loads((tmp_path / "toolpaths-report.json").read_text())
    assert report["patches"]["swell"]["style"] == "contour"
    assert report["patches"]["stroke-1"]["style"] == "short-stroke"
    # and on to a program, as make pipeline runs it: the plate on its base is carved
    assert doc["base_height_mm"] == 15.0
    t = {name: str(tmp_path / name) for name in ("toolpaths.npz", "poses.npz", "trajectory.npz", "timed.npz",
                                                   "program.script", "patches.npz")}
    for argv in (["tool-directions", "--toolpaths", t["toolpaths.npz"], "--design", str(design), "-o", t["poses.npz"]],
                 ["optimise", "--patches", t["patches.npz"], "--poses", t["poses.npz"], "-o", t["trajectory.npz"]],
                 ["retime", "--trajectory", t["trajectory.npz"], "-o", t["timed.npz"]],
                 ["export-urscript", "--timed", t["timed.npz"], "--patches", t["patches.npz"], "-o", t["program.script"]],
                 ["simulate", "--patches", t["patches.npz"], "--timed", t["timed.npz"],
                  "-o", str(tmp_path / "final" / "carved.ply")]):
        assert main([argv[0], "-q", "--cell", str(cell), *argv[1:]]) == 0, argv[0]
    assert (tmp_path / "program.script").read_text().startswith("def ")
    fidelity = json.loads((tmp_path / "final" / "fidelity.json").read_text())["overall"]
    assert fidelity["within_fraction"] > 0.95, fidelity


def test_the_command_prints_its_url_and_stops_on_sigterm(tmp_path):
    write_plate(tmp_path)
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen([sys.executable, "-m", "stages.cli", "studio", str(tmp_path), "--port", "0"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env, cwd=ROOT)
    try:
        url = proc.stdout.readline().strip()
        assert url.startswith("http://localhost:"), url
        import urllib.request

        with urllib.request.urlopen(url, timeout=10) as r:
            assert r.status == 200
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=20) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
    assert not (tmp_path / "design.json").exists()


def test_replay_plays_a_timed_trajectory(browser, tmp_path):
    """Replay of the golden case's timed.npz (a small tile): the page draws the cell, Play advances time,
    the carved clay grows along it."""
    from sculpt.studio import pipeline as pl
    from sculpt.studio.replay_app import ReplayApp
    from stages.studio import replay_carving

    golden = ROOT / "tests" / "golden"
    cell = pl.load_cell(golden / "case" / "cell.json")
    replay = pl.load_replay(golden / "expected" / "timed.npz", golden / "expected" / "patches.npz", cell,
                            golden / "expected" / "export-report.json")
    app = ReplayApp(replay, cell, "127.0.0.1", 0)
    app.carve(replay_carving(replay, golden / "expected" / "timed.npz", cell))
    try:
        page = browser.new_page(viewport=VIEWPORT)
        page.set_default_timeout(ACTION_TIMEOUT)
        page.goto(app.url)
        page.get_by_role("button", name="Play / pause").wait_for()
        page.add_style_tag(content=HIDE_NOTICES)
        time.sleep(0.5)
        first = screenshot(page, tmp_path, "replay-start")
        assert len(np.unique(first.reshape(-1, 3), axis=0)) > 20, "the page is blank"
        app.speed.value = "2"
        page.get_by_role("button", name="Play / pause").click()
        wait_for(lambda: app.frame > len(replay.t) // 2, timeout=30, what="the playback to advance")
        wait_for(lambda: len(app.carved) == pl.CARVING_STAGES, timeout=30, what="the carved clay")
        assert app._carved_shown >= 0, "no carved clay shown halfway"
        app.playing.clear()          # pause here (a click waits for a busy software renderer)
        time.sleep(0.5)
        later = screenshot(page, tmp_path, "studio-replay")
        assert canvas_changed(first, later) > 100, "the robot did not move on the screen"
        page.close()
    finally:
        app.stop()
