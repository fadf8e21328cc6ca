"""What the studio does on each user action, apart from any widget: the controller of one design folder.

A :class:`Session` owns the :class:`~sculpt.studio.model.DesignModel`, runs
the pipeline's steps on a :class:`~sculpt.studio.worker.Worker` (decompose on
every edit, one patch's paths and poses, the carve preview, saving) and keeps
the last good result of each: a step that fails leaves its message in
``messages`` and the previous result in place. The view (sculpt.studio.app)
is told what changed through ``notify(what)``, what being one of
:data:`CHANGES`; it reads the session's fields under ``session.lock``.

Scene coordinates are the workpiece frame in metres; the model stores design
points in the mesh's own coordinates, and :attr:`Session.mesh_to_workpiece`
maps between them.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from . import pipeline as pl
from .model import DesignModel
from .worker import Worker

#: what a notification says has changed
CHANGES = ("strokes", "patches", "paths", "preview", "messages")
#: click modes of the 3D view
CLICK_MODES = ("add point", "move point", "delete point", "pick corners")
#: a click within this distance (m) of a stroke point picks that point (move / delete)
PICK_RADIUS = 0.01
#: design fields that change paths but not patches
SETTINGS_ONLY = ("patches", "patch_order", "tool")
#: most messages kept in the panel
MAX_MESSAGES = 12


@dataclass
class StudioFiles:
    """The files of one design folder (chosen by the command, not here)."""

    folder: Path
    design: Path            #: design.json, written on save (may not exist yet)
    mesh: Path
    cell: Path
    cell_note: str | None = None     #: why this cell.json (e.g. the folder has none)


def _shaping(doc: dict) -> dict:
    """The fields of a design that shape its patches (all but the per-patch settings)."""
    return {k: v for k, v in doc.items() if k not in SETTINGS_ONLY}


class Session:
    """One design being edited: the model, the last good step results and the messages."""

    def __init__(self, files: StudioFiles, model: DesignModel, V_raw: np.ndarray, F_raw: np.ndarray, cell: dict,
                 write_file, notify=None, worker: Worker | None = None):
        """``write_file(path, data)``: how design.json is written (the command's output machinery:
        the old file stays whole when a write fails, which raises a UserError)."""
        self.files, self.model, self.cell = files, model, cell
        self.write_file = write_file
        self.V_raw, self.F_raw = V_raw, F_raw
        self.notify = notify or (lambda what: None)
        self.worker = worker or Worker()
        self.lock = threading.RLock()
        self.curvature = pl.CurvatureCache()
        self.messages: list[tuple[str, str]] = []          # (level, text), newest last
        self.status = "starting"
        self.mode = CLICK_MODES[0]
        self.active_stroke: int | None = None              # the stroke a click extends; None: a new one
        self.selected_point: tuple[int, int] | None = None
        self.corner_picks: list[int] = []                  # vertex ids picked so far (pick corners)
        self.selected_patch: str | None = None
        self.dec = None                                    # last good decomposition
        self.dec_doc: dict | None = None                   # the document it was made from
        self.dec_error: str | None = None                  # why the current document does not decompose
        self.dec_seconds = None
        self.paths: pl.PatchToolpaths | None = None
        self.paths_seconds = None
        self.preview: pl.CarvePreview | None = None
        self.preview_seconds = None
        self.saved_text: str | None = None
        self._query = None                                 # (surface vertices, their SurfaceDistance)
        resolved = pl.resolve_design(model.to_json(), files.folder)
        self.mesh_to_workpiece = pl.placed_mesh(V_raw, F_raw, resolved)
        self.surface = (pl.to_workpiece(self.mesh_to_workpiece, V_raw), np.asarray(F_raw, dtype=np.int64))
        if files.cell_note:
            self.say("note", files.cell_note)

    # ------------------------------------------------------------------ messages

    def say(self, level: str, text: str) -> None:
        with self.lock:
            self.messages.append((level, text))
            del self.messages[:-MAX_MESSAGES]
        self.notify("messages")

    def _set_status(self, text: str) -> None:
        self.status = text
        self.notify("messages")

    # ------------------------------------------------------------------ steps

    def edited(self) -> None:
        """The document changed: decompose it (off the event loop; a burst of edits runs once), or
        only redraw the selected patch's paths when what changed are patch settings."""
        self.notify("strokes")
        doc = self.model.to_json()
        with self.lock:
            same_patches = (self.dec is not None and self.dec_error is None and self.dec_doc is not None
                            and _shaping(doc) == _shaping(self.dec_doc))
            if same_patches:
                self.dec_doc = doc
        if same_patches:
            self.request_paths()
            return
        self._set_status("decomposing ...")
        self.worker.submit("decompose", lambda: self._decompose(doc), self._decomposed, self._decompose_failed)

    def _decompose(self, doc: dict):
        t0 = time.perf_counter()
        design = pl.resolve_design(doc, self.files.folder)
        dec = pl.decompose_design(self.V_raw, self.F_raw, design)
        return doc, design, dec, time.perf_counter() - t0

    def _decomposed(self, out) -> None:
        doc, design, dec, seconds = out
        with self.lock:
            if doc != self.model.to_json():
                return                       # a newer edit is on its way
            self.dec, self.dec_doc, self.dec_error, self.dec_seconds = dec, doc, None, seconds
            self.mesh_to_workpiece = dec.mesh_to_workpiece
            self.surface = (dec.vertices, dec.faces)
            if self.selected_patch not in dec.patch_names:
                self.selected_patch = dec.patch_names[0]
            self.paths, self.preview = None, None
        n_disk = int(dec.patch_is_disk.sum())
        self._set_status(f"{len(dec.patch_names)} patches ({n_disk} disks), decomposed in {seconds:.2f} s")
        for w in dec.warnings:
            self.say("warning", w)
        self.notify("patches")
        self.request_paths()

    def _decompose_failed(self, e: BaseException) -> None:
        with self.lock:
            self.dec_error = str(e)
        self._set_status("the last edit does not decompose; showing the last good patches")
        self.say("error", str(e))

    def request_paths(self) -> None:
        """init-paths and tool-directions of the selected patch."""
        with self.lock:
            dec, name = self.dec, self.selected_patch
            if dec is None or name is None or self.dec_error is not None:
                return
            design = pl.resolve_design(self.model.to_json(), self.files.folder)
        self._set_status(f"paths of {name!r} ...")

        def job():
            t0 = time.perf_counter()
            return dec, pl.patch_paths(dec, design, self.cell, name, self.curvature), time.perf_counter() - t0

        self.worker.submit("paths", job, self._paths_done, self._step_failed(f"paths of {name!r}"))

    def _paths_done(self, out) -> None:
        dec, paths, seconds = out
        with self.lock:
            if dec is not self.dec or paths.patch != self.selected_patch:
                return
            self.paths, self.paths_seconds, self.preview = paths, seconds, None
        self._set_status(f"patch {paths.patch!r}: {len(paths.path_offsets) - 1} paths, "
                         f"{len(paths.points)} poses in {seconds:.2f} s")
        for w in paths.warnings:
            self.say("warning", w)
        self.notify("paths")

    def request_preview(self) -> None:
        """The simulated carving of the selected patch's poses."""
        with self.lock:
            dec, paths = self.dec, self.paths
        if dec is None or paths is None:
            self.say("error", "no paths to carve yet: select a patch whose paths are drawn")
            return
        self._set_status(f"carving {paths.patch!r} ...")

        def job():
            t0 = time.perf_counter()
            return paths, pl.carve_preview(dec, paths, self.cell), time.perf_counter() - t0

        self.worker.submit("preview", job, self._preview_done, self._step_failed("carve preview"))

    def _preview_done(self, out) -> None:
        paths, preview, seconds = out
        with self.lock:
            if paths is not self.paths:
                return
            self.preview, self.preview_seconds = preview, seconds
        o = preview.figures["overall"]
        self._set_status(f"carve preview of {paths.patch!r} in {seconds:.2f} s: within "
                         f"{100 * o['within_fraction']:.1f} % of the target")
        self.notify("preview")

    def _step_failed(self, what: str):
        def failed(e: BaseException) -> None:
            self._set_status(f"{what} failed; the last good result stays")
            self.say("error", f"{what}: {e}")
        return failed

    def save(self) -> None:
        """Write design.json, after the decompose of the current document (queued before) succeeded."""
        def job():
            with self.lock:
                doc, text = self.model.to_json(), self.model.dumps()
                if self.dec_error is not None or self.dec_doc != doc:
                    raise pl.UserError(f"not saved: the design does not decompose ({self.dec_error or 'pending'}); "
                                       f"{self.files.design} is left as it was")
            self.write_file(self.files.design, pl.design_bytes(self.files.design, doc, text))
            return text

        def done(text):
            self.saved_text = text
            self.say("note", f"saved {self.files.design}")

        self.worker.submit("save", job, done, self._step_failed("save"))

    def suggest(self) -> None:
        """Propose strokes that split a design without strokes into disk patches (one undo step)."""
        from .suggest import suggest_strokes

        with self.lock:
            if self.model.strokes:
                self.say("error", "a proposal starts a design without strokes: undo or delete them first")
                return
            doc = self.model.to_json()
        self._set_status("proposing strokes ...")

        def job():
            design = pl.resolve_design(doc, self.files.folder)
            return suggest_strokes(self.V_raw, self.F_raw, design, pl.design_tool_width(self.cell, design))

        def done(out):
            strokes, dec = out
            if not strokes:
                self.say("note", "the mesh is one disk patch already: no strokes needed")
                self._set_status("one disk patch")
                return
            with self.lock:
                if self.model.strokes or self.model.to_json() != doc:
                    return                   # the user drew meanwhile: their strokes win
                self.model.replace_strokes(strokes)
            n_disk = int(dec.patch_is_disk.sum())
            self.say("note", f"proposed {len(strokes)} strokes: {n_disk} of {len(dec.patch_names)} patches are disks")
            self.edited()

        self.worker.submit("suggest", job, done, self._step_failed("proposal"))

    # ------------------------------------------------------------------ edits

    def undo(self) -> None:
        with self.lock:
            ok = self.model.undo()
            self.active_stroke = self.selected_point = None
        if ok:
            self.edited()

    def redo(self) -> None:
        with self.lock:
            ok = self.model.redo()
        if ok:
            self.edited()

    def new_stroke(self) -> None:
        """The next click in add mode starts a new stroke."""
        with self.lock:
            self.active_stroke = None
            self.mode = CLICK_MODES[0]
        self.notify("strokes")

    def name_stroke(self, name: str) -> None:
        """Name the patch of the active stroke (the last one drawn when none is active)."""
        with self.lock:
            s = self.active_stroke if self.active_stroke is not None else len(self.model.strokes) - 1
            if s < 0:
                self.say("error", "no stroke to name: draw one first")
                return
            try:
                self.model.name_patch(s, name.strip() or None)
            except ValueError as e:
                self.say("error", str(e))
                return
        self.edited()

    def select_patch(self, name: str) -> None:
        with self.lock:
            if self.selected_patch == name:
                return
            self.selected_patch, self.paths, self.preview, self.corner_picks = name, None, None, []
        self.notify("paths")
        self.request_paths()

    def set_patch(self, key: str, value, name: str | None = None) -> None:
        """Change one setting of the selected patch (None: back to its default)."""
        with self.lock:
            name = name or self.selected_patch
            if name is None:
                return
            if key == "style":
                self.model.set_style(name, **value)
            else:
                self.model.set_patch(name, key, value)
        self.edited()

    def set_style_kind(self, kind: str) -> None:
        """The selected patch's style kind (see DesignModel.set_style_kind)."""
        with self.lock:
            name = self.selected_patch
            if name is None:
                return
            self.model.set_style_kind(name, kind)
        self.edited()

    def set_alignment(self, alignment: str | None) -> None:
        """How the selected patch's strokes or scoops align (None: the style's default)."""
        with self.lock:
            name = self.selected_patch
            if name is None:
                return
            try:
                self.model.set_alignment(name, alignment)
            except ValueError as e:
                self.say("error", str(e))
                return
        self.edited()

    def set_mode(self, mode: str) -> None:
        with self.lock:
            self.mode = mode
            self.corner_picks, self.selected_point = [], None
        self.notify("strokes")

    def click(self, origin, direction) -> str | None:
        """A click in the 3D view (ray in the workpiece frame): what it did, or None off the mesh."""
        with self.lock:
            V, F = self.surface
            hit = pl.ray_hit(V, F, origin, direction)
            if hit is None:
                return None
            point = self._snap(hit[0])
            done = {"add point": self._add, "move point": self._move, "delete point": self._delete,
                    "pick corners": self._corner}[self.mode](point)
        if done and done != "picked":
            self.edited()
        else:
            self.notify("strokes")
        return done

    def _snap(self, point: np.ndarray) -> np.ndarray:
        """The surface point closest to ``point``, by the surface query decompose snaps strokes with."""
        V, F = self.surface
        if self._query is None or self._query[0] is not V:
            self._query = (V, pl.SurfaceDistance(V, F))
        return self._query[1].snap(np.asarray(point, dtype=np.float64).reshape(1, 3))[0][0]

    def _mesh_point(self, point: np.ndarray) -> list[float]:
        return [round(float(c), 6) for c in pl.to_mesh_coords(self.mesh_to_workpiece, point)[0]]

    def nearest_point(self, point: np.ndarray) -> tuple[int, int] | None:
        pts = self.model.all_points()
        if not pts:
            return None
        P = pl.to_workpiece(self.mesh_to_workpiece, [p for _, _, p in pts])
        d = np.linalg.norm(P - point, axis=1)
        k = int(np.argmin(d))
        return (pts[k][0], pts[k][1]) if d[k] <= PICK_RADIUS else None

    def _add(self, point) -> str:
        p = self._mesh_point(point)
        if self.active_stroke is None or self.active_stroke >= len(self.model.strokes):
            self.active_stroke = self.model.add_stroke(p)
        else:
            self.model.add_point(self.active_stroke, p)
        return "added"

    def _move(self, point) -> str | None:
        near = self.nearest_point(point)
        if self.selected_point is None or (near is not None and near != self.selected_point):
            self.selected_point = near
            return "picked" if near else None
        self.model.move_point(*self.selected_point, self._mesh_point(point))
        self.selected_point = None
        return "moved"

    def _delete(self, point) -> str | None:
        near = self.nearest_point(point)
        if near is None:
            return None
        self.model.delete_point(*near)
        self.active_stroke = None
        return "deleted"

    def _corner(self, point) -> str | None:
        dec, name = self.dec, self.selected_patch
        if dec is None or name is None:
            return None
        p = dec.patch_names.index(name)
        loops = [b for b, k in zip(dec.boundary, dec.boundary_patch.tolist()) if k == p]
        if not loops:
            self.say("error", f"patch {name!r} has no boundary to put corners on")
            return None
        loop = np.asarray(loops[0], dtype=np.int64)
        v = int(loop[np.argmin(np.linalg.norm(dec.vertices[loop] - point, axis=1))])
        self.corner_picks.append(v)
        if len(self.corner_picks) < 4:
            return "picked"
        corners = [self._mesh_point(dec.vertices[i]) for i in self.corner_picks]
        self.corner_picks = []
        self.model.set_corners(name, corners)
        return "corners"
