"""The studio's web app on viser: binds a :class:`~sculpt.studio.session.Session` to a 3D scene and panels.

Nothing here computes: widget events call the session's methods, and the
session's notifications redraw the scene from its fields. Widget events that
the server itself causes (filling a widget from the model) carry no client
and are ignored, so that showing a value never edits the design.
"""

from __future__ import annotations

import numpy as np

from . import pipeline as pl
from . import scene as sc
from .server import ViserView
from .session import CLICK_MODES, Session

#: the world frame's up axis in the browser (the workpiece frame's z)
UP = (0.0, 0.0, 1.0)
#: drawn sizes (m)
STROKE_POINT_SIZE = 0.003
LINE_THICKNESS = 0.0008
NO_SHADOWS = {"cast_shadow": False, "receive_shadow": False}
#: choice meaning "no value set: the default applies"
DEFAULT = "(default)"
#: half-range of the deviation colours at least this (mm): a good carving looks pale
MIN_DEVIATION_SCALE_MM = 1.0


def _user(event) -> bool:
    """True for a widget event a user caused in a browser (not the server filling the widget)."""
    return event.client is not None


class StudioApp(ViserView):
    """The viser server of one session: scene, panels, and their bindings."""

    def __init__(self, session: Session, host: str, port: int):
        self.session = session
        self._serve("sculpt studio", host, port)
        self._patch_handles: list = []
        self._build_gui()
        self._draw_cell()
        self._draw_target()
        self._aim_camera()
        session.notify = self._changed
        self._changed("messages")

    def stop(self) -> None:
        self.session.worker.stop()
        super().stop()

    # ------------------------------------------------------------------ panels

    def _build_gui(self) -> None:
        gui, s = self.server.gui, self.session
        self.status = gui.add_markdown("starting")
        self.messages = gui.add_markdown("")
        with gui.add_folder("Strokes"):
            self.mode = gui.add_dropdown("Click", CLICK_MODES, initial_value=s.mode)
            self.mode.on_update(lambda e: _user(e) and s.set_mode(self.mode.value))
            self.new_stroke = gui.add_button("New stroke")
            self.new_stroke.on_click(lambda e: s.new_stroke())
            self.stroke_name = gui.add_text("Patch name", initial_value="")
            self.name_button = gui.add_button("Name stroke")
            self.name_button.on_click(lambda e: s.name_stroke(self.stroke_name.value))
            self.suggest = gui.add_button("Suggest strokes")
            self.suggest.on_click(lambda e: s.suggest())
            self.undo = gui.add_button("Undo")
            self.undo.on_click(lambda e: s.undo())
            self.redo = gui.add_button("Redo")
            self.redo.on_click(lambda e: s.redo())
        with gui.add_folder("Patch"):
            self.patch = gui.add_dropdown("Patch", ("-",))
            self.patch.on_update(lambda e: _user(e) and self.patch.value in (s.dec.patch_names if s.dec else ())
                                 and s.select_patch(self.patch.value))
            self.style = gui.add_dropdown("Style", pl.style_kinds())
            self.style.on_update(lambda e: _user(e) and s.set_style_kind(self.style.value))
            self.alignment = gui.add_dropdown("Alignment", (DEFAULT, *pl.alignment_maps()))
            self.alignment.on_update(lambda e: _user(e) and (s.set_alignment(
                None if self.alignment.value == DEFAULT else self.alignment.value), self._fill_patch_widgets()))
            self.n_paths = gui.add_number("Paths (0: auto)", 0, min=0, step=1)
            self.n_paths.on_update(lambda e: _user(e) and s.set_patch("n_paths", int(self.n_paths.value) or None))
            self.spacing = gui.add_number("Spacing mm (0: auto)", 0.0, min=0.0, step=0.5)
            self.spacing.on_update(lambda e: _user(e) and s.set_patch("spacing_mm",
                                                                          float(self.spacing.value) or None))
            self.tool = gui.add_dropdown("Tool", (DEFAULT, *pl.tool_names(s.cell)))
            self.tool.on_update(lambda e: _user(e) and s.set_patch("tool", None if self.tool.value == DEFAULT
                                                                    else self.tool.value))
            self.blade = gui.add_dropdown("Blade", (DEFAULT, "bottom", "side"))
            self.blade.on_update(lambda e: _user(e) and s.set_patch("blade", None if self.blade.value == DEFAULT
                                                                     else self.blade.value))
            self.lead = gui.add_number("Lead deg", 0.0, min=-60.0, max=60.0, step=1.0)
            self.lead.on_update(lambda e: _user(e) and s.set_patch("lead_deg", float(self.lead.value) or None))
            self.tilt = gui.add_number("Tilt deg", 0.0, min=-60.0, max=60.0, step=1.0)
            self.tilt.on_update(lambda e: _user(e) and s.set_patch("tilt_deg", float(self.tilt.value) or None))
            self.auto_corners = gui.add_button("Automatic corners")
            self.auto_corners.on_click(lambda e: s.set_patch("corners", None))
            self.pose = gui.add_slider("Tool at pose", min=0, max=1, step=1, initial_value=0)
            self.pose.on_update(lambda e: self._draw_tool())
            self.carve = gui.add_button("Carve preview")
            self.carve.on_click(lambda e: s.request_preview())
            self.show_preview = gui.add_checkbox("Show carve preview", True)
            self.show_preview.on_update(lambda e: self._draw_preview())
        self.save = gui.add_button("Save design.json")
        self.save.on_click(lambda e: s.save())

    def _fill_patch_widgets(self) -> None:
        """Show the selected patch's own settings (what the user set; defaults show as such)."""
        s = self.session
        name = s.selected_patch
        if name is None:
            return
        entry = s.model.patch_entry(name)
        style = entry.get("style") or s.model.patch_entry("*").get("style") or {"kind": "isoline"}
        self.style.value = style["kind"]
        self.alignment.value = s.model.alignment(name) or DEFAULT
        self.n_paths.value = entry.get("n_paths") or 0
        self.spacing.value = entry.get("spacing_mm") or 0.0
        self.tool.value = entry.get("tool", DEFAULT)
        self.blade.value = entry.get("blade", DEFAULT)
        self.lead.value = entry.get("lead_deg") or 0.0
        self.tilt.value = entry.get("tilt_deg") or 0.0

    # ------------------------------------------------------------------ notifications

    def _changed(self, what: str) -> None:
        s = self.session
        with s.lock:
            if what == "messages":
                self._show_messages()
            elif what == "strokes":
                self._draw_strokes()
            elif what == "patches":
                self._draw_target()
                self._draw_strokes()
                self._draw_paths()
            elif what == "paths":
                self._fill_patch_widgets()
                self._draw_paths()
            elif what == "preview":
                self._draw_preview()

    def _show_messages(self) -> None:
        s = self.session
        self.status.content = f"**{s.status}**" + (f"  \nerror: {s.dec_error}" if s.dec_error else "")
        icon = {"error": "✖", "warning": "⚠", "note": "•"}
        self.messages.content = "  \n".join(f"{icon.get(level, '•')} {text}" for level, text in s.messages[-6:])

    # ------------------------------------------------------------------ scene

    def _aim_camera(self) -> None:
        V = self.session.surface[0]
        lo, hi = V.min(axis=0), V.max(axis=0)
        centre, size = 0.5 * (lo + hi), float(np.max(hi - lo))
        cam = self.server.initial_camera
        cam.look_at = tuple(centre)
        cam.position = tuple(centre + sc.DESIGN_CAMERA_OFFSET * size)
        cam.up = UP

    def _draw_cell(self) -> None:
        """The turntable, the stock block and the robot's reach, in the workpiece frame."""
        cell, V = self.session.cell, self.session.surface[0]
        tt = cell.get("turntable")
        W = pl.cell_pose(cell.get("workpiece", {}).get("pose"))
        to_work = np.linalg.inv(W)
        if tt:
            Vc, Fc = sc.cylinder(tt["radius_mm"] * 1e-3, -tt["height_mm"] * 1e-3, -1e-4)
            self.scene.add_mesh_simple("/cell/turntable", pl.to_workpiece(to_work, Vc), Fc, color=(120, 120, 130),
                                       **NO_SHADOWS)
            to_work = np.linalg.inv(pl.cell_pose(tt["pose"]) @ W)
        stock = cell["simulate"]["stock_mm"] * 1e-3
        lo, hi = V.min(axis=0) - [stock, stock, 0.0], V.max(axis=0) + stock
        self.scene.add_line_segments("/cell/stock", sc.box_segments(lo, hi), (150, 110, 70),
                                     thickness=LINE_THICKNESS)
        base = to_work[:3, 3]
        self.scene.add_line_segments("/cell/reach", sc.loop_segments(sc.circle(base[:2], sc.UR5_REACH, 0.0)),
                                     (90, 160, 90), thickness=2 * LINE_THICKNESS)
        self.scene.add_frame("/cell/robot_base", position=tuple(base), axes_length=0.1, axes_radius=0.003)

    def _draw_target(self) -> None:
        """The target: grey before the first decomposition, then one coloured mesh per patch."""
        s = self.session
        for h in self._patch_handles:
            h.remove()
        self._patch_handles = []
        V, F = s.surface
        if s.dec is None:
            parts = [("/target/mesh", F, sc.NEUTRAL)]
        else:
            parts = [(f"/target/patch-{k}", F[s.dec.face_label == k], sc.patch_colour(k))
                     for k in range(len(s.dec.patch_names))]
            parts.append(("/target/pedestal-join", F[s.dec.face_label < 0], sc.PEDESTAL))
            self._draw_stem(s.dec.pedestal)
            self.patch.options = tuple(s.dec.patch_names)
            if s.selected_patch:
                self.patch.value = s.selected_patch
            self._fill_patch_widgets()
            loops = [V[np.asarray(b)] for b in s.dec.boundary]
            seams = np.concatenate([sc.loop_segments(P) for P in loops]) if loops else np.zeros((0, 2, 3))
            colours = np.concatenate([np.tile(np.array(sc.patch_colour(k), np.uint8), (len(P), 2, 1))
                                      for P, k in zip(loops, s.dec.boundary_patch.tolist())]) if loops else None
            if len(seams):
                self.scene.add_line_segments("/target/seams", seams, colours, thickness=LINE_THICKNESS)
        for name, faces, colour in parts:
            if not len(faces):
                continue
            h = self.scene.add_mesh_simple(name, V, faces, color=colour, side="double", **NO_SHADOWS)
            h.on_click(self._clicked)
            self._patch_handles.append(h)

    def _draw_stem(self, stem) -> None:
        """A pedestal's stem under the model (none without one)."""
        if stem is None:
            self.scene.remove_by_name("/target/stem")
            return
        Vs, Fs = sc.stem_mesh(stem)
        self.scene.add_mesh_simple("/target/stem", Vs, Fs, color=sc.PEDESTAL, side="double", **NO_SHADOWS)

    def _clicked(self, event) -> None:
        self.session.click(np.asarray(event.ray_origin), np.asarray(event.ray_direction))

    def _draw_strokes(self) -> None:
        s = self.session
        pts = s.model.all_points()
        if not pts:
            for name in ("/strokes/points", "/strokes/lines", "/strokes/corners"):
                self.scene.remove_by_name(name)
            return
        P = pl.to_workpiece(s.mesh_to_workpiece, [p for _, _, p in pts])
        stroke = np.array([k for k, _, _ in pts])
        colours = np.tile(np.array(sc.STROKE, np.uint8), (len(P), 1))
        if s.active_stroke is not None:
            colours[stroke == s.active_stroke] = (255, 120, 0)
        if s.selected_point is not None:
            sel = [j for j, (k, i, _) in enumerate(pts) if (k, i) == s.selected_point]
            colours[sel] = sc.SELECTED
        self.scene.add_point_cloud("/strokes/points", P, colours, point_size=STROKE_POINT_SIZE, point_shape="circle",
                                   precision="float32")
        offsets = np.r_[0, np.cumsum(np.bincount(stroke, minlength=len(s.model.strokes)))]
        lines = sc.polyline_segments(P, offsets)
        if len(lines):
            self.scene.add_line_segments("/strokes/lines", lines, sc.STROKE, thickness=LINE_THICKNESS)
        else:
            self.scene.remove_by_name("/strokes/lines")
        if s.corner_picks and s.dec is not None:
            self.scene.add_point_cloud("/strokes/corners", s.dec.vertices[s.corner_picks],
                                       np.tile(np.array(sc.SELECTED, np.uint8), (len(s.corner_picks), 1)),
                                       point_size=1.5 * STROKE_POINT_SIZE, precision="float32")
        else:
            self.scene.remove_by_name("/strokes/corners")

    def _draw_paths(self) -> None:
        s = self.session
        paths = s.paths
        if paths is None or len(paths.points) < 2:
            self.scene.remove_by_name("/paths/lines")
            self.scene.remove_by_name("/paths/tool")
            self._draw_preview()
            return
        off = paths.path_offsets
        seg = sc.polyline_segments(paths.points, off)
        path_of_point = np.repeat(np.arange(len(off) - 1), np.diff(off))
        starts = np.ones(len(paths.points) - 1, bool)
        starts[(off[1:-1] - 1)[off[1:-1] > 0]] = False
        colour = sc.ramp(path_of_point[:-1][starts] / max(len(off) - 2, 1))
        self.scene.add_line_segments("/paths/lines", seg, np.repeat(colour[:, None], 2, axis=1),
                                     thickness=sc.PATH_THICKNESS)
        self.pose.max = max(len(paths.points) - 1, 1)
        self.pose.value = min(self.pose.value, len(paths.points) - 1)
        self._draw_tool()
        self._draw_preview()

    def _draw_tool(self) -> None:
        paths = self.session.paths
        if paths is None or not len(paths.points):
            return
        i = int(min(self.pose.value, len(paths.points) - 1))
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = paths.rotation[i], paths.position[i]
        tool = paths.tool
        seg = sc.tool_segments(tool.centreline(), tool.depth + tool.handle_length, T)
        self.scene.add_line_segments("/paths/tool", seg, (20, 20, 20), thickness=tool.wire_diameter)

    def _draw_preview(self) -> None:
        s = self.session
        pv = s.preview
        if pv is None or not self.show_preview.value:
            self.scene.remove_by_name("/preview/deviation")
            for h in self._patch_handles:
                h.visible = True
            return
        import trimesh

        scale = max(MIN_DEVIATION_SCALE_MM, float(np.percentile(np.abs(pv.deviation_mm), 95)))
        V, F = s.surface
        mesh = trimesh.Trimesh(V, F, vertex_colors=sc.deviation_colours(pv.deviation_mm, scale), process=False)
        h = self.scene.add_mesh_trimesh("/preview/deviation", mesh, **NO_SHADOWS)
        h.on_click(self._clicked)
        for p in self._patch_handles:
            p.visible = False
