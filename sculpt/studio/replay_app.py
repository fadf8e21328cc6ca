"""Replay mode: a timed trajectory played back in the browser (viser), in the robot's world frame.

The robot is drawn as the chain of its joint origins (from the project's
URDF and forward kinematics), the workpiece turns with the turntable, the
tool's loop follows the TCP, and the cut paths (the TCP in the workpiece
frame) are coloured by segment kind or by speed. A timeline slider, play /
pause and a speed choice drive it; the export report's figures are shown.
"""

from __future__ import annotations

import threading
import time

import numpy as np

from . import pipeline as pl
from . import scene as sc
from .server import ViserView

#: segment kind colours (free motion, approach / retract, cut)
KIND_COLOURS = {"free": (170, 170, 170), "inter": (60, 110, 220), "cut": (220, 40, 40)}
#: playback speeds offered (x real time)
SPEEDS = ("0.5", "1", "2", "5", "10", "30")
#: redraws per second while playing
FRAME_RATE = 10.0
ROBOT_THICKNESS = 0.01
#: the carved clay's colour, and its opacity (the target shows through where clay is left)
CARVED_CLAY = (190, 120, 80)
CARVED_CLAY_OPACITY = 0.6
#: how far right of the motion's middle the camera looks, in motion widths
PANEL_SHIFT = 0.2



def _wxyz(R: np.ndarray) -> tuple:
    import viser.transforms as vtf

    return tuple(vtf.SO3.from_matrix(R).wxyz)


class ReplayApp(ViserView):
    """The viser server showing one :class:`~sculpt.studio.pipeline.Replay`."""

    def __init__(self, replay: pl.Replay, cell: dict, host: str, port: int):
        self.replay, self.cell = replay, cell
        self._serve("sculpt replay", host, port)
        self.frame = 0
        self.carved: list = []               #: (t, vertices, faces) of the carved clay, as computed
        self._carved_shown = -1
        self._carving_note = ""
        self._drawing = threading.Lock()     # the player and the carving both redraw
        self.playing = threading.Event()
        self._stopped = threading.Event()
        self._build_gui()
        self._draw_static()
        self.show(0)
        self._aim_camera()
        self._player = threading.Thread(target=self._play_loop, name="replay-player", daemon=True)
        self._player.start()

    def carve(self, stages) -> None:
        """Compute the carved clay along the trajectory off the event loop: ``stages`` yields
        (t, vertices, faces) as the sweep advances (sculpt.studio.pipeline.replay_carving)."""
        def run():
            self._carving_note = "carving the clay ..."
            try:
                for stage in stages:
                    if self._stopped.is_set():
                        return
                    self.carved.append(stage)
                    self._carving_note = f"carved clay: {len(self.carved)} stages"
                    self.show(self.frame)
            except Exception as e:          # shown in the panel; the replay plays on without it
                self._carving_note = f"carving failed: {e}"
            self.show(self.frame)

        self._carver = threading.Thread(target=run, name="replay-carving", daemon=True)
        self._carver.start()

    def stop(self) -> None:
        self._stopped.set()
        self.playing.clear()
        super().stop()

    # ------------------------------------------------------------------ panels

    def _build_gui(self) -> None:
        gui, r = self.server.gui, self.replay
        self.status = gui.add_markdown("")
        self.time = gui.add_slider("Time s", min=0.0, max=max(float(r.t[-1]), 1e-3), step=0.01, initial_value=0.0)
        self.time.on_update(lambda e: self.show(int(np.searchsorted(r.t, self.time.value, side="right") - 1)))
        self.play = gui.add_button("Play / pause")
        self.play.on_click(lambda e: self.playing.clear() if self.playing.is_set() else self.playing.set())
        self.speed = gui.add_dropdown("Speed x", SPEEDS, initial_value="5")
        self.colour_by = gui.add_dropdown("Colour paths by", ("kind", "speed"))
        self.colour_by.on_update(lambda e: self._draw_paths())
        gui.add_markdown(self._figures())

    def _figures(self) -> str:
        """The motion's times by segment kind, the export's tool changes and pauses, and a table of
        its programs (markdown)."""
        r = self.replay
        kinds = {name: float(np.sum(np.diff(r.t)[r.segment[:-1] == code])) for code, name in r.kinds.items()}
        lines = [f"**{r.t[-1]:.1f} s** of motion: " + ", ".join(f"{n} {s:.1f} s" for n, s in kinds.items())]
        rep = r.report or {}
        for key in ("tool_changes", "pauses"):
            if isinstance(rep.get(key), (int, float)):
                lines.append(f"{key.replace('_', ' ')}: {rep[key]}")
        text = "  \n".join(lines)
        programs = pl.program_figures(r)
        if programs:
            rows = ["| program | from s | time s | targets | patches | tools |", "|---|---|---|---|---|---|"]
            rows += [f"| {p['name']} | {p['start_s']:.1f} | {p['seconds']:.1f} | {p['targets']} | "
                     f"{', '.join(str(i) for i in p['patches'])} | {', '.join(p['tools'])} |" for p in programs]
            text += "\n\n" + "\n".join(rows)
        return text

    # ------------------------------------------------------------------ scene

    def _aim_camera(self) -> None:
        """The whole motion in view (every joint at every sample and the workpiece), from the front right."""
        r = self.replay
        P = np.concatenate([r.joints.reshape(-1, 3), r.workpiece[:, :3, 3]])
        lo, hi = P.min(axis=0), P.max(axis=0)
        centre, size = 0.5 * (lo + hi), max(float(np.linalg.norm(hi - lo)), 0.3)
        back = sc.REPLAY_CAMERA_OFFSET / np.linalg.norm(sc.REPLAY_CAMERA_OFFSET)
        right = np.cross(-back, [0.0, 0.0, 1.0])
        # the panel covers the view's right side: look a little right of the middle, so the motion
        # shows left of the panel
        aim = centre + PANEL_SHIFT * size * right / np.linalg.norm(right)
        cam = self.server.initial_camera
        cam.look_at = tuple(aim)
        cam.position = tuple(aim + back * size)
        cam.up = (0.0, 0.0, 1.0)

    def _draw_static(self) -> None:
        tt = self.cell.get("turntable")
        if tt:
            T = pl.cell_pose(tt["pose"])
            V, F = sc.cylinder(tt["radius_mm"] * 1e-3, -tt["height_mm"] * 1e-3, -1e-4)
            self.scene.add_mesh_simple("/turntable", V, F, color=(120, 120, 130), wxyz=_wxyz(T[:3, :3]),
                                       position=tuple(T[:3, 3]), cast_shadow=False, receive_shadow=False)
        V, F = self.replay.target
        self.workpiece = self.scene.add_frame("/workpiece", show_axes=False)
        self.scene.add_mesh_simple("/workpiece/target", V, F, color=(215, 190, 160), side="double",
                                   cast_shadow=False, receive_shadow=False)
        if tt:
            # a mark on the table top, so that its turning shows
            r = tt["radius_mm"] * 1e-3
            self.scene.add_line_segments("/workpiece/mark", np.array([[[0.6 * r, 0, 0], [r, 0, 0]]]), (30, 30, 30),
                                         thickness=0.004)
        self._draw_paths()

    def _draw_paths(self) -> None:
        r = self.replay
        seg = sc.polyline_segments(r.tool_position)
        if not len(seg):
            return
        if self.colour_by.value == "speed":
            top = max(float(np.percentile(r.speed, 99)), 1e-9)
            c = sc.ramp(r.speed[:-1] / top)
        else:
            c = np.array([KIND_COLOURS[r.kinds[int(k)]] for k in r.segment[1:]], dtype=np.uint8)
        self.scene.add_line_segments("/workpiece/paths", seg, np.repeat(c[:, None], 2, axis=1),
                                     thickness=sc.PATH_THICKNESS)

    def show(self, k: int) -> None:
        """Draw sample k: the turntable's turn, the robot, the tool."""
        with self._drawing:
            self._show(k)

    def _show(self, k: int) -> None:
        r = self.replay
        k = int(np.clip(k, 0, len(r.t) - 1))
        self.frame = k
        W = r.workpiece[k]
        with self.server.atomic():
            self.workpiece.wxyz, self.workpiece.position = _wxyz(W[:3, :3]), tuple(W[:3, 3])
            J = r.joints[k]
            self.scene.add_line_segments("/robot", np.stack([J[:-1], J[1:]], axis=1), (80, 80, 90),
                                         thickness=ROBOT_THICKNESS)
            tool = r.tools[k]
            loop = sc.tool_segments(tool.centreline(), tool.depth + tool.handle_length, r.tool_pose[k])
            self.scene.add_line_segments("/workpiece/tool", loop, (20, 20, 20), thickness=tool.wire_diameter)
        self._show_carved(float(r.t[k]))
        kind = r.kinds[int(r.segment[k])]
        self.status.content = (f"t = {r.t[k]:.2f} s, {kind}, TCP speed {1e3 * r.speed[k]:.0f} mm/s"
                               + (f"  \n{self._carving_note}" if self._carving_note else ""))

    def _show_carved(self, t: float) -> None:
        """The carved clay of the last stage at or before time t (the target alone before the first)."""
        stages = list(self.carved)
        j = max((i for i, (ts, _, _) in enumerate(stages) if ts <= t + 1e-9), default=-1)
        if j == self._carved_shown:
            return
        self._carved_shown = j
        if j < 0:
            self.scene.remove_by_name("/workpiece/carved")
            return
        _, V, F = stages[j]
        self.scene.add_mesh_simple("/workpiece/carved", V, F, color=CARVED_CLAY, side="double",
                                   opacity=CARVED_CLAY_OPACITY, cast_shadow=False, receive_shadow=False)

    def _play_loop(self) -> None:
        while not self._stopped.is_set():
            if not self.playing.wait(0.2):
                continue
            t0, w0 = time.monotonic(), float(self.time.value)
            while self.playing.is_set() and not self._stopped.is_set():
                t = w0 + (time.monotonic() - t0) * float(self.speed.value)
                if t >= self.replay.t[-1]:
                    self.time.value = float(self.replay.t[-1])
                    self.playing.clear()
                    break
                self.time.value = t
                time.sleep(1.0 / FRAME_RATE)
