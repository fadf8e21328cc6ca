"""Benchmark of the studio's edit -> redraw latency on the head example (issue goals on 2 cores).

The studio's session and its viser app (serving on a free port, no browser)
on a copy of examples/head: the time from an edit to the notification the
scene is redrawn on, server side (the step and the scene messages), for

- decompose redraw: a stroke point moved (goal <= 1 s);
- one patch's init-paths + tool-directions redraw: the forehead's n_paths changed (goal <= 3 s);
- the carve preview of that patch (goal <= 5 s).

Each is measured REPEAT times after a warm-up (numba kernels compiled, curvature cached); the best
and all times are recorded with the load average (the machine is shared).
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
import threading
import time
from pathlib import Path

from bench._harness import write_result

ROOT = Path(__file__).resolve().parent.parent
EXAMPLE = ROOT / "examples" / "head"
REPEAT = 3
GOALS = {"decompose_redraw_s": 1.0, "patch_paths_redraw_s": 3.0, "carve_preview_s": 5.0}
PATCH = "forehead"
#: the moved stroke point's shift (mesh units, mm): small enough to stay on the surface
NUDGE = 0.05


class Timer:
    """Times from an edit to the session's notification of ``what``."""

    def __init__(self, session):
        self.events: dict[str, threading.Event] = {}
        inner = session.notify

        def notify(what):
            inner(what)
            ev = self.events.get(what)
            if ev is not None:
                ev.set()

        session.notify = notify

    def time(self, what: str, edit) -> float:
        ev = self.events[what] = threading.Event()
        t0 = time.perf_counter()
        edit()
        if not ev.wait(120):
            raise RuntimeError(f"no {what!r} redraw within 120 s")
        return time.perf_counter() - t0


def main() -> None:
    from sculpt.core import log
    from sculpt.studio.app import StudioApp
    from stages.studio import open_session

    log.set_level(-1)
    doc = {"goal_seconds": GOALS, "repeat": REPEAT, "load_average_before": list(os.getloadavg())}
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp) / "head"
        shutil.copytree(EXAMPLE, folder)
        session = open_session(folder)
        app = StudioApp(session, "127.0.0.1", 0)
        timer = Timer(session)
        try:
            session.edited()
            session.worker.idle(600)
            session.select_patch(PATCH)
            session.worker.idle(600)
            session.request_preview()             # warm-up: the carving kernels
            session.worker.idle(600)
            p0 = list(session.model.stroke_points(0)[0])
            runs = {k: [] for k in GOALS}
            steps = {"decompose_s": [], "patch_paths_s": [], "carve_preview_s": []}
            for i in range(REPEAT):
                moved = [p0[0] + NUDGE * (1 - 2 * (i % 2)), p0[1], p0[2]]
                runs["decompose_redraw_s"].append(timer.time("patches", lambda: (
                    session.model.move_point(0, 0, moved), session.edited())))
                session.worker.idle(600)
                runs["patch_paths_redraw_s"].append(timer.time("paths", lambda: session.set_patch(
                    "n_paths", 14 + i % 2, name=PATCH)))
                session.worker.idle(600)
                runs["carve_preview_s"].append(timer.time("preview", session.request_preview))
                session.worker.idle(600)
                steps["decompose_s"].append(session.dec_seconds)
                steps["patch_paths_s"].append(session.paths_seconds)
                steps["carve_preview_s"].append(session.preview_seconds)
        finally:
            app.stop()
    doc["seconds_all"] = runs
    doc["seconds"] = {k: min(v) for k, v in runs.items()}
    doc["meets_goal"] = {k: bool(doc["seconds"][k] <= GOALS[k]) for k in GOALS}
    # the steps alone (in the worker), without the notification and the scene messages
    doc["step_seconds_all"] = steps
    doc["mesh"] = {"source": "examples/head/head.off", "faces": int(len(session.dec.faces))}
    doc["patch"] = {"name": PATCH, "faces": int((session.dec.face_label == session.dec.patch_names.index(PATCH)).sum()),
                    "paths": int(len(session.paths.path_offsets) - 1), "poses": int(len(session.paths.points))}
    doc["load_average_after"] = list(os.getloadavg())
    write_result("studio", doc)
    print(json.dumps(doc["seconds"], indent=1))


if __name__ == "__main__":
    main()
