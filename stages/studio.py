"""Design a sculpture in the browser: draw strokes on the mesh, see patches, styles, paths and the carving.

Serves a local web app (viser: a 3D view and panels) on one design folder:
FOLDER holds the target mesh and, when they exist, design.json and cell.json.
A folder with only a mesh starts an empty design; without cell.json the tile
example's cell is used (the panel says so). Clicks on the mesh add stroke
points (snapped onto the surface); every edit decomposes again; the selected
patch's paths and tool poses are redrawn; the carve preview simulates them.
Only design.json is written (on Save), checked against its schema, so the
stages run on what the studio saves. Prints the app's URL on stdout once it
serves; Ctrl-C or SIGTERM stops it.

With --replay TIMED the app plays a timed trajectory instead: the robot, the
turning workpiece, the tool, the cut paths and the simulated clay as it is
carved, along a timeline with play/pause and speed (FOLDER gives the cell;
patches.npz and export-report.json are read from beside TIMED).

Example: make studio EXAMPLE=head (examples/head on port 8080), or
  sculpt studio examples/mine --port 8081
  sculpt studio examples/tile --replay build/tile/timed.npz
"""

from __future__ import annotations

import dataclasses
import signal
import socket
import sys
import threading
from pathlib import Path

from sculpt.core.errors import UserError

from stages._outputs import OutputSet

NAME = "studio"
SUMMARY = "design in the browser: strokes, patches, styles, paths and the carve preview (a local web app)"
ORDER = 200

DESIGN_FILE = "design.json"
CELL_FILE = "cell.json"
MESH_SUFFIXES = (".off", ".obj", ".stl", ".ply", ".glb")
#: the cell used when the folder has none
FALLBACK_CELL = Path(__file__).resolve().parent.parent / "examples" / "tile" / CELL_FILE


def configure(parser) -> None:
    parser.add_argument("folder", metavar="FOLDER", help="design folder: the mesh, design.json and cell.json "
                                                         "(the last two when they exist; only design.json is written)")
    parser.add_argument("--host", default="127.0.0.1", help="address to serve on (0.0.0.0: every interface)")
    parser.add_argument("--port", type=int, default=8080, help="TCP port to serve on (0: any free one)")
    parser.add_argument("--replay", metavar="TIMED", help="replay mode: play timed.npz (from retime; or a build "
                                                          "folder holding it) of FOLDER's cell; patches.npz and "
                                                          "export-report.json are read from beside it")


def files_of(folder: Path):
    """The studio's files in FOLDER: design.json (may be new), the mesh, cell.json or the fallback."""
    from sculpt.studio import pipeline as pl
    from sculpt.studio.model import DesignModel
    from sculpt.studio.session import StudioFiles

    if not folder.exists():
        raise UserError("folder not found", file=folder)
    if not folder.is_dir():
        raise UserError("not a folder (FOLDER is the folder of the mesh and design.json)", file=folder)
    design_path = folder / DESIGN_FILE
    if design_path.exists():
        model = DesignModel.from_json(pl.read_design(design_path))
        mesh = folder / model.doc["mesh"]
        if not mesh.exists():
            raise UserError(f"the mesh {model.doc['mesh']!r} is not in the folder", file=design_path, field="mesh")
    else:
        meshes = sorted(p for p in folder.iterdir() if p.suffix.lower() in MESH_SUFFIXES)
        if not meshes:
            raise UserError(f"no design.json and no mesh ({', '.join(MESH_SUFFIXES)}) in the folder", file=folder)
        mesh = meshes[0]
        model = DesignModel.empty(mesh.name)
    cell, note = folder / CELL_FILE, None
    if not cell.exists():
        cell, note = FALLBACK_CELL, (f"no cell.json in {folder.name}/: using the tile example's cell "
                                     f"(examples/tile/cell.json; copy it there for make pipeline)")
    return StudioFiles(folder, design_path, mesh, cell, note), model


def write_design(path: Path, data: bytes) -> None:
    """design.json written as a stage writes its output: checked first, through a temp file and a
    rename, a failure one UserError with the old file whole."""
    outputs = OutputSet(path)
    outputs.add(path, data)
    outputs.commit()


def open_session(folder, notify=None):
    """The studio's session of design folder ``folder`` (the mesh and cell loaded; see files_of)."""
    from sculpt.studio import pipeline as pl
    from sculpt.studio.session import Session

    files, model = files_of(Path(folder))
    V, F = pl.load_mesh(files.mesh)
    cell = pl.load_cell(files.cell)
    if not files.design.exists() and "base_height_mm" not in model.doc:
        h = pl.clear_base_height_mm(cell)
        model.doc["base_height_mm"] = h
        note = (f"new design: the model stands on a {h:g} mm clay base (base_height_mm) so that the tools clear "
                f"the turntable at its bottom")
        files = dataclasses.replace(files, cell_note="; ".join(n for n in (files.cell_note, note) if n))
    return Session(files, model, V, F, cell, write_design, notify=notify)


def check_port(host: str, port: int) -> None:
    """A port in use is an error here (the web server would quietly take the next one)."""
    if port == 0:
        return
    if not 0 < port < 65536:
        raise UserError(f"expected a port in 1..65535 (or 0), found {port}", field="--port")
    with socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET, socket.SOCK_STREAM) as s:
        # as the web server binds: a port whose last connections are closing (TIME_WAIT) is free
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind((host, port))
        except OSError as e:
            raise UserError(f"cannot serve on {host}:{port}: {e.strerror or e}", field="--port") from None


def _design_app(args):
    from sculpt.studio.app import StudioApp

    session = open_session(args.folder)
    check_port(args.host, args.port)
    return StudioApp(session, args.host, args.port), session.edited


def _replay_app(args):
    from sculpt.studio import pipeline as pl
    from sculpt.studio.replay_app import ReplayApp

    folder, timed = Path(args.folder), Path(args.replay)
    if timed.is_dir():                   # a build folder
        timed = timed / "timed.npz"
    cell_path = folder / CELL_FILE if (folder / CELL_FILE).exists() else FALLBACK_CELL
    cell = pl.load_cell(cell_path)
    replay = pl.load_replay(timed, timed.parent / "patches.npz", cell, timed.parent / "export-report.json")
    carving = replay_carving(replay, timed, cell)
    check_port(args.host, args.port)
    app = ReplayApp(replay, cell, args.host, args.port)
    return app, lambda: app.carve(carving)


def replay_carving(replay, timed: Path, cell: dict):
    """The clay the replayed trajectory carves, as it grows (the simulate stage's motion of timed.npz)."""
    from sculpt.core.artefacts import load_npz
    from sculpt.robot.tool import tools_from_cell
    from sculpt.studio import pipeline as pl
    from stages.simulate import motion

    art = load_npz(timed, "sculpt.timed")
    poses, breaks, pose_tool, tools, _ = motion("timed", art, timed, cell, tools_from_cell(cell))
    return pl.replay_carving(replay, art["t"], (poses, breaks, pose_tool, tools), cell)


def run(args) -> int:
    app, start = (_replay_app if args.replay else _design_app)(args)
    if args.port and app.port != args.port:
        app.stop()
        raise UserError(f"port {args.port} was taken while the studio started", field="--port")
    stop = threading.Event()
    previous = signal.signal(signal.SIGTERM, lambda *_: stop.set())
    try:
        print(app.url, flush=True)
        start()
        while not stop.wait(0.5):
            pass
    except KeyboardInterrupt:
        pass
    finally:
        signal.signal(signal.SIGTERM, previous)
        app.stop()
        print(f"sculpt {NAME}: stopped", file=sys.stderr)
    return 0
