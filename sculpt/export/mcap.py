"""``trajectory.mcap``: the timed job as an MCAP file to watch in Foxglove.

Topics (JSON messages; schemas as JSON Schema)

============================  =========================  ==================================================
topic                         schema                     content
============================  =========================  ==================================================
``/joint_states``             ``sculpt.JointState``      positions (rad), velocities (rad/s), accelerations
                                                         (rad/s^2) by joint name, segment kind, cut, patch
``/tool_pose``                ``foxglove.PoseInFrame``   the TCP relative to the workpiece (frame
                                                         ``workpiece``)
``/program/tool_pose``        ``foxglove.PoseInFrame``   with a program plan: the TCP at each motion
                                                         target as the programs command it
``/turntable``                ``sculpt.TurntableAngle``  planned angle and, when a program plan is given,
                                                         the commanded step and angle (deg)
``/tf``                       ``foxglove.FrameTransform`` ``world`` -> ``workpiece`` (turns with the table)
                                                         and ``workpiece`` -> ``tool``
``/scene``                    ``foxglove.SceneUpdate``   at the first time: the target mesh
                                                         (``TriangleListPrimitive``) and the tool path of
                                                         every cut (``LinePrimitive`` strips), in the
                                                         ``workpiece`` frame; the mounted tool's wire loop
                                                         and handle in the ``tool`` frame, again at every
                                                         tool change
============================  =========================  ==================================================

The Foxglove schemas are the ones Foxglove publishes, stored byte for byte
in ``sculpt/export/foxglove_schemas/``. Log and publish times are the retimed
sample times (ns), messages every ``1 / rate_hz`` seconds of trajectory time
(and the last sample). A metadata record ``sculpt`` carries the provenance.

Determinism: nothing of the wall clock enters the file. The MCAP header's
``library`` field is set to sculpt's version (not the mcap package's), JSON
is written with fixed separators and sorted keys, chunks are zstd-compressed
at a fixed size, so the same inputs give the same bytes.
"""

from __future__ import annotations

import io
import json
from functools import lru_cache
from pathlib import Path

import numpy as np

from .. import __version__
from ..core.trajectory import CUT, KIND_NAMES, runs

FOXGLOVE_SCHEMA_DIR = Path(__file__).resolve().parent / "foxglove_schemas"
WORKPIECE_FRAME, WORLD_FRAME, TOOL_FRAME = "workpiece", "world", "tool"

_TIME = {"type": "object", "title": "time", "properties": {
    "sec": {"type": "integer", "minimum": 0}, "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999}}}

#: sculpt's own message types (Foxglove publishes none for joint states or a scalar angle)
JOINT_STATE_SCHEMA = {
    "title": "sculpt.JointState",
    "description": "Joint positions, velocities and accelerations of the robot cell at one time (turntable last).",
    "type": "object",
    "required": ["timestamp", "name", "position", "velocity", "acceleration", "segment", "cut_id", "patch"],
    "additionalProperties": False,
    "properties": {
        "timestamp": {**_TIME, "description": "Trajectory time"},
        "name": {"type": "array", "items": {"type": "string"}, "description": "Joint names"},
        "position": {"type": "array", "items": {"type": "number"}, "description": "Joint positions (rad)"},
        "velocity": {"type": "array", "items": {"type": "number"}, "description": "Joint velocities (rad/s)"},
        "acceleration": {"type": "array", "items": {"type": "number"}, "description": "Joint accelerations (rad/s^2)"},
        "segment": {"enum": ["free", "inter", "cut"], "description": "Kind of motion"},
        "cut_id": {"type": "integer", "description": "Cut (path) index, -1 off cut"},
        "patch": {"type": "string", "description": "Patch name"},
    },
}
TURNTABLE_SCHEMA = {
    "title": "sculpt.TurntableAngle",
    "description": "The turntable's planned angle and the angle the program commands (on the stepper grid).",
    "type": "object",
    "required": ["timestamp", "angle_deg"],
    "additionalProperties": False,
    "properties": {
        "timestamp": {**_TIME, "description": "Trajectory time"},
        "angle_deg": {"type": "number", "description": "Planned angle of the timed trajectory (deg)"},
        "commanded_step": {"type": "integer", "description": "Step index the program holds the table at"},
        "commanded_deg": {"type": "number", "description": "commanded_step times the step angle (deg)"},
    },
}


@lru_cache(maxsize=None)
def foxglove_schema_bytes(name: str) -> bytes:
    """The stored bytes of Foxglove's published JSON Schema ``foxglove.<name>``."""
    return (FOXGLOVE_SCHEMA_DIR / f"{name}.json").read_bytes()


def foxglove_schema(name: str) -> dict:
    return json.loads(foxglove_schema_bytes(name))


def _schema_bytes(doc: dict) -> bytes:
    return json.dumps(doc, indent=2, sort_keys=False).encode() + b"\n"


#: topic -> (schema name, schema bytes)
TOPICS = {
    "/joint_states": ("sculpt.JointState", lambda: _schema_bytes(JOINT_STATE_SCHEMA)),
    "/tool_pose": ("foxglove.PoseInFrame", lambda: foxglove_schema_bytes("PoseInFrame")),
    "/program/tool_pose": ("foxglove.PoseInFrame", lambda: foxglove_schema_bytes("PoseInFrame")),
    "/turntable": ("sculpt.TurntableAngle", lambda: _schema_bytes(TURNTABLE_SCHEMA)),
    "/tf": ("foxglove.FrameTransform", lambda: foxglove_schema_bytes("FrameTransform")),
    "/scene": ("foxglove.SceneUpdate", lambda: foxglove_schema_bytes("SceneUpdate")),
}


def topic_schema(topic: str) -> dict:
    """The JSON Schema (dict) of a topic's messages."""
    return json.loads(TOPICS[topic][1]())


# --------------------------------------------------------------------------
# message helpers


def _stamp(ns: int) -> dict:
    return {"sec": int(ns // 1_000_000_000), "nsec": int(ns % 1_000_000_000)}


def _vec(p) -> dict:
    return {"x": float(p[0]), "y": float(p[1]), "z": float(p[2])}


def quaternions(R: np.ndarray) -> np.ndarray:
    """(T, 4) unit quaternions (x, y, z, w) of rotations (T, 3, 3), w >= 0 (one sign per rotation)."""
    from scipy.spatial.transform import Rotation

    Q = Rotation.from_matrix(np.asarray(R, float).reshape(-1, 3, 3)).as_quat()
    return np.where(Q[:, 3:4] < 0, -Q, Q)


def _q(Q) -> dict:
    return {"x": float(Q[0]), "y": float(Q[1]), "z": float(Q[2]), "w": float(Q[3])}


def _pose(T, Q) -> dict:
    return {"position": _vec(T[:3, 3]), "orientation": _q(Q)}


def _encode(msg: dict) -> bytes:
    return json.dumps(msg, sort_keys=True, separators=(",", ":"), allow_nan=False).encode()


_PALETTE = np.array([[0.89, 0.10, 0.11], [0.22, 0.49, 0.72], [0.30, 0.69, 0.29], [0.60, 0.31, 0.64],
                     [1.00, 0.50, 0.00], [0.65, 0.34, 0.16], [0.97, 0.51, 0.75], [0.50, 0.50, 0.50]])


def scene_update(ns: int, tool_position: np.ndarray, segment: np.ndarray, cut_id: np.ndarray,
                 patch_id: np.ndarray, mesh: tuple | None, patch_names: list) -> dict:
    """The ``/scene`` message: target mesh (triangles) and one line strip per cut (workpiece frame).

    tool_position : (K, 3) TCP in the workpiece frame (m); mesh : (V (n,3), F (m,3)) or None.
    """

    stamp = _stamp(ns)
    ident = {"position": _vec([0.0, 0.0, 0.0]), "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}}
    entities = []
    if mesh is not None:
        V, F = np.asarray(mesh[0], float), np.asarray(mesh[1], np.int64)
        entities.append({
            "timestamp": stamp, "frame_id": WORKPIECE_FRAME, "id": "target", "lifetime": {"sec": 0, "nsec": 0},
            "frame_locked": True, "metadata": [{"key": "faces", "value": str(len(F))}],
            "arrows": [], "cubes": [], "spheres": [], "cylinders": [], "lines": [], "texts": [], "models": [],
            "triangles": [{"pose": ident, "points": [_vec(p) for p in V], "indices": F.ravel().tolist(),
                           "color": {"r": 0.80, "g": 0.62, "b": 0.48, "a": 0.85}, "colors": []}],
        })
    lines = []
    for a, b in runs(segment == CUT, cut_id):
        pid = int(patch_id[a])
        r, g, bl = _PALETTE[pid % len(_PALETTE)]
        lines.append({"type": 0, "pose": ident, "thickness": 2.0, "scale_invariant": True,
                      "points": [_vec(p) for p in tool_position[a:b]], "color": {"r": r, "g": g, "b": bl, "a": 1.0},
                      "colors": [], "indices": []})
    entities.append({
        "timestamp": stamp, "frame_id": WORKPIECE_FRAME, "id": "toolpaths", "lifetime": {"sec": 0, "nsec": 0},
        "frame_locked": True, "metadata": [{"key": "cuts", "value": str(len(lines))}],
        "arrows": [], "cubes": [], "spheres": [], "cylinders": [], "triangles": [], "texts": [], "models": [],
        "lines": lines,
    })
    return {"deletions": [], "entities": entities}


def tool_update(ns: int, tool) -> dict:
    """A ``/scene`` message that shows ``tool``'s wire loop (centre line, and its handle axis) in the
    moving ``tool`` frame; it replaces the tool entity of an earlier update (tool changes)."""
    stamp = _stamp(ns)
    ident = {"position": _vec([0.0, 0.0, 0.0]), "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}}
    wire = tool.centreline(16)
    top = tool.depth + tool.handle_length
    lines = [
        {"type": 0, "pose": ident, "thickness": max(tool.wire_diameter, 1e-4), "scale_invariant": False,
         "points": [_vec(p) for p in wire], "color": {"r": 0.75, "g": 0.75, "b": 0.80, "a": 1.0},
         "colors": [], "indices": []},
        {"type": 2, "pose": ident, "thickness": tool.handle_section, "scale_invariant": False,
         "points": [_vec([0.0, 0.0, tool.depth]), _vec([0.0, 0.0, top])],
         "color": {"r": 0.35, "g": 0.25, "b": 0.15, "a": 1.0}, "colors": [], "indices": []},
    ]
    return {"deletions": [], "entities": [{
        "timestamp": stamp, "frame_id": TOOL_FRAME, "id": "tool", "lifetime": {"sec": 0, "nsec": 0},
        "frame_locked": True, "metadata": [{"key": "tool", "value": str(tool.name)}],
        "arrows": [], "cubes": [], "spheres": [], "cylinders": [], "triangles": [], "texts": [], "models": [],
        "lines": lines}]}


# --------------------------------------------------------------------------
# the file


class _Log:
    """An MCAP writer with one JSON channel per topic of :data:`TOPICS` and per-topic sequence numbers."""

    def __init__(self, buf):
        from mcap.writer import CompressionType, Writer

        self.w = Writer(buf, chunk_size=1 << 20, compression=CompressionType.ZSTD, enable_crcs=True,
                        enable_data_crcs=True)
        self.w.start(profile="", library=f"sculpt {__version__}")
        self.channels = {}
        for topic in sorted(TOPICS):
            name, data_fn = TOPICS[topic]
            sid = self.w.register_schema(name=name, encoding="jsonschema", data=data_fn())
            self.channels[topic] = self.w.register_channel(topic=topic, message_encoding="json", schema_id=sid,
                                                           metadata={})
        self.seq = {topic: 0 for topic in TOPICS}

    def put(self, topic: str, t_ns: int, msg: dict) -> None:
        self.w.add_message(channel_id=self.channels[topic], log_time=int(t_ns), publish_time=int(t_ns),
                           data=_encode(msg), sequence=self.seq[topic])
        self.seq[topic] += 1


def mcap_bytes(timed, cell, tools: dict, provenance: dict, mesh: tuple | None = None,
               commanded_step: np.ndarray | None = None, step_deg: float | None = None,
               rate_hz: float = 50.0, cell_name: str = "cell", program: tuple | None = None) -> bytes:
    """The bytes of ``trajectory.mcap`` for a timed trajectory.

    Parameters
    ----------
    timed : :class:`sculpt.core.trajectory.Timed`
    cell : the robot cell (FK: ``tool_poses``, ``world_to_workpiece``)
    tools : tool name -> Tool
    provenance : role -> sha256, written as metadata
    mesh : (V, F) target mesh in the workpiece frame, or None
    commanded_step : (K,) turntable step the program holds at each sample, or None
    rate_hz : message rate in trajectory time (the last sample is always logged)
    program : (targets (N,), q_cmd (K, nq), tool_at (K,)) of the export plan, or None: the TCP
        the programs command at each motion target (table held at its commanded angle) goes to
        ``/program/tool_pose``, to compare with ``/tool_pose``
    """
    K = timed.K
    period = float(np.median(np.diff(timed.t))) if K > 1 else 1.0
    stride = max(1, int(round(1.0 / (rate_hz * period))))
    idx = np.unique(np.concatenate([np.arange(0, K, stride), [K - 1]]))
    ns = np.rint((timed.t - timed.t[0]) * 1e9).astype(np.int64)
    data = cell.make_data() if hasattr(cell, "make_data") else None
    # forward kinematics of every sample (for the cut strips) with the tool each sample uses
    T_tool = np.zeros((K, 4, 4))
    for ti in np.unique(timed.tool_index):
        sel = np.flatnonzero(timed.tool_index == ti)
        T_tool[sel] = cell.tool_poses(timed.q[sel], tools[timed.tool_names[ti]], data=data)

    buf = io.BytesIO()
    log = _Log(buf)
    names = [str(n) for n in cell.joint_names]
    patch_names = list(timed.patch_names)
    log.put("/scene", int(ns[0]), scene_update(int(ns[0]), T_tool[:, :3, 3], timed.segment, timed.cut_id,
                                               timed.patch_id, mesh, patch_names))
    # the mounted tool, shown in the tool frame: at the start and wherever the tool index changes
    changes = np.concatenate([[0], np.flatnonzero(np.diff(timed.tool_index) != 0) + 1])
    for k in changes:
        log.put("/scene", int(ns[k]), tool_update(int(ns[k]), tools[timed.tool_names[timed.tool_index[k]]]))
    _put_samples(log, timed, cell, idx, ns, T_tool, names, patch_names, commanded_step, step_deg)
    if program is not None:
        _put_program_poses(log, timed, cell, tools, ns, program, data)
    meta = {"sculpt_version": __version__, "cell": str(cell_name), "joint_names": json.dumps(names),
            "patch_names": json.dumps(patch_names), "samples": str(K), "logged_samples": str(idx.size),
            "rate_hz": repr(float(rate_hz))}
    meta.update({f"sha256.{role}": str(sha) for role, sha in sorted(provenance.items())})
    log.w.add_metadata(name="sculpt", data=dict(sorted(meta.items())))
    log.w.finish()
    return buf.getvalue()


def _put_samples(log: _Log, timed, cell, idx: np.ndarray, ns: np.ndarray, T_tool: np.ndarray, names: list,
                 patch_names: list, commanded_step, step_deg) -> None:
    """The logged samples ``idx``: joint states, tool pose, frames and the turntable's angle."""
    T_wp = cell.world_to_workpiece(timed.q[idx]) if hasattr(cell, "world_to_workpiece") else None
    Q_tool = quaternions(T_tool[idx, :3, :3])
    Q_wp = quaternions(T_wp[:, :3, :3]) if T_wp is not None else None
    has_table = bool(getattr(cell, "has_turntable", timed.q.shape[1] > 6))
    for n, k in enumerate(idx):
        t_ns = int(ns[k])
        stamp = _stamp(t_ns)
        pid = int(timed.patch_id[k])
        log.put("/joint_states", t_ns, {
            "timestamp": stamp, "name": names, "position": timed.q[k].tolist(), "velocity": timed.qd[k].tolist(),
            "acceleration": timed.qdd[k].tolist(), "segment": KIND_NAMES.get(int(timed.segment[k]), "free"),
            "cut_id": int(timed.cut_id[k]),
            "patch": patch_names[pid] if 0 <= pid < len(patch_names) else str(pid)})
        log.put("/tool_pose", t_ns, {"timestamp": stamp, "frame_id": WORKPIECE_FRAME,
                                     "pose": _pose(T_tool[k], Q_tool[n])})
        if T_wp is not None:
            log.put("/tf", t_ns, {"timestamp": stamp, "parent_frame_id": WORLD_FRAME,
                                  "child_frame_id": WORKPIECE_FRAME, "translation": _vec(T_wp[n, :3, 3]),
                                  "rotation": _q(Q_wp[n])})
        log.put("/tf", t_ns, {"timestamp": stamp, "parent_frame_id": WORKPIECE_FRAME, "child_frame_id": TOOL_FRAME,
                              "translation": _vec(T_tool[k, :3, 3]), "rotation": _q(Q_tool[n])})
        if has_table:
            msg = {"timestamp": stamp, "angle_deg": float(np.degrees(timed.q[k, 6]))}
            if commanded_step is not None and step_deg is not None:
                msg["commanded_step"] = int(commanded_step[k])
                msg["commanded_deg"] = float(commanded_step[k] * step_deg)
            log.put("/turntable", t_ns, msg)


def _put_program_poses(log: _Log, timed, cell, tools: dict, ns: np.ndarray, program: tuple, data) -> None:
    """``/program/tool_pose``: the TCP at every motion target as the programs command it."""
    targets, q_cmd, tool_at = program
    targets = np.asarray(targets)
    T_cmd = np.zeros((targets.size, 4, 4))
    for ti in np.unique(tool_at[targets]):
        sel = np.flatnonzero(tool_at[targets] == ti)
        T_cmd[sel] = cell.tool_poses(q_cmd[targets[sel]], tools[timed.tool_names[ti]], data=data)
    Q_cmd = quaternions(T_cmd[:, :3, :3])
    for n, k in enumerate(targets):
        log.put("/program/tool_pose", int(ns[k]), {"timestamp": _stamp(int(ns[k])), "frame_id": WORKPIECE_FRAME,
                                                   "pose": _pose(T_cmd[n], Q_cmd[n])})


def message_counts(data: bytes) -> dict:
    """Topic -> number of messages, from the summary of an MCAP file's bytes."""
    from mcap.reader import make_reader

    summary = make_reader(io.BytesIO(data)).get_summary()
    return {summary.channels[cid].topic: int(n)
            for cid, n in sorted(summary.statistics.channel_message_counts.items())}
