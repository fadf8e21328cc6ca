"""The studio's one door to the pipeline: every library call the studio makes goes through here.

The steps are the stages' own (decompose, init-paths, tool-directions,
simulate on poses), called the way ``stages/`` calls them, on one design held
in memory instead of files, and for one patch at a time where the stage does
all. Arrays are SI units in the workpiece frame; design points are in the
mesh's own coordinates (``mesh_to_workpiece`` maps them).
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..core.artefacts import fill_defaults, load_json, load_schema, read_json, sha256_arrays, validate
from ..core.config import DESIGN, load_cell, patch_settings, pose_matrix
from ..core.errors import UserError
from ..decompose import Decomposition, decompose
from ..frames import Realign, tool_frames
from ..geometry.curvature import principal_curvatures
from ..geometry.mesh import apply_transform, load_mesh
from ..geometry.pedestal import place_model
from ..geometry.rays import ray_hit
from ..geometry.surface import SurfaceDistance
from ..paths.job import PatchJob, init_paths
from ..robot.tool import pose_matrices, select_tool, tools_from_cell
from ..simulate.simulation import carve, carve_stages

__all__ = ["Decomposition", "UserError", "load_cell", "load_mesh", "read_design", "resolve_design", "design_bytes",
           "placed_mesh", "decompose_design", "PatchToolpaths", "patch_paths", "CarvePreview", "carve_preview",
           "ray_hit", "SurfaceDistance", "cell_pose", "to_mesh_coords", "to_workpiece", "tool_names",
           "design_tool_width", "style_kinds", "alignment_maps", "load_replay", "replay_carving", "program_figures"]

#: area samples per patch for the coverage figure: the studio shows paths, not the report, so a
#: tenth of the stage's default keeps the redraw fast
PREVIEW_COVERAGE_SAMPLES = 2000
#: rings of the principal-curvature fit (tool-directions' default)
CURVATURE_RINGS = 3


# ---------------------------------------------------------------------------- files


def clear_base_height_mm(cell: dict) -> float:
    """A base height (mm) that keeps the tools clear of the turntable at the model's bottom: the
    widest loop (across a side face near the bottom, the loop spans its width about the cut)
    plus the margin optimise keeps its samples from the obstacles, rounded up to whole
    millimetres. A model standing right on the table cannot be cut near its bottom: the
    optimiser holds the tool off it there (a wavy plate on the table: 15 % of it within 1 mm;
    on a 15 mm base: all of it)."""
    width = max(t.width for t in tools_from_cell(cell).values())
    return float(np.ceil((width + cell["optimise"]["tool_obstacle_margin_m"]) * 1e3 - 1e-9))


def read_design(path) -> dict:
    """design.json as written: the stages' loader, without the defaults it fills for them."""
    return load_json(path, DESIGN)


def resolve_design(doc: dict, folder) -> dict:
    """The design as the stages see it: validated, defaults filled, ``_dir`` set (see load_design)."""
    validate(doc, DESIGN, 1, file=Path(folder) / "design.json")
    out = fill_defaults(copy.deepcopy(doc), load_schema(DESIGN, 1))
    out["_dir"] = str(Path(folder).resolve())
    return out


def design_bytes(path, doc: dict, text: str) -> bytes:
    """The bytes of design.json to write to ``path``, after checking ``doc`` (the parsed ``text``)
    against the schema, as the stages will."""
    validate(doc, DESIGN, 1, file=path)
    return text.encode("utf-8")


def tool_names(cell: dict) -> list[str]:
    return [t["name"] for t in cell["tools"]]


def design_tool_width(cell: dict, design: dict) -> float:
    """Width (m) of the design's tool (the cell's first when the design names none)."""
    return select_tool(tools_from_cell(cell), design.get("tool"), field="tool").width


def alignment_maps() -> list[str]:
    """The alignment maps a short-stroke style offers, in the schema's order."""
    root = load_schema(DESIGN, 1)
    for case in root["$defs"]["style"]["allOf"]:
        if case["if"]["properties"]["kind"].get("const") == "short-stroke":
            return list(case["then"]["properties"]["alignment"]["enum"])
    raise RuntimeError("the design schema's short-stroke style has no alignment")


def style_kinds() -> list[str]:
    """The style kinds of the schema, in its order."""
    root = load_schema(DESIGN, 1)
    return list(root["$defs"]["style"]["properties"]["kind"]["enum"])


# ---------------------------------------------------------------------------- frames


def placed_mesh(V_raw: np.ndarray, F_raw: np.ndarray, design: dict) -> np.ndarray:
    """mesh_to_workpiece (4, 4) of a resolved design: its units, scale, up and placement (on its
    pedestal's stem when it has one), as decompose places it."""
    return place_model(V_raw, F_raw, design)[0]


def cell_pose(pose: dict | None) -> np.ndarray:
    """(4, 4) transform of a cell.json pose."""
    return pose_matrix(pose)


def to_workpiece(T: np.ndarray, P) -> np.ndarray:
    return apply_transform(T, np.asarray(P, dtype=np.float64).reshape(-1, 3))


def to_mesh_coords(T: np.ndarray, P) -> np.ndarray:
    return apply_transform(np.linalg.inv(T), np.asarray(P, dtype=np.float64).reshape(-1, 3))


# ---------------------------------------------------------------------------- decompose


def decompose_design(V_raw: np.ndarray, F_raw: np.ndarray, design: dict) -> Decomposition:
    """The decompose stage's library call on a resolved design (see sculpt.decompose.decompose)."""
    return decompose(V_raw, F_raw, design)


# ---------------------------------------------------------------------------- one patch's paths


@dataclass
class PatchToolpaths:
    """init-paths and tool-directions of one patch (m, workpiece frame).

    points (N, 3) on the surface, path_offsets (P + 1,), position (N, 3) TCP, rotation (N, 3, 3),
    tool: the cell tool; corners: boundary vertex ids of the four cutting points (or None);
    warnings: the steps' warnings; report: init-paths' report of the patch.
    """

    patch: str
    points: np.ndarray
    path_offsets: np.ndarray
    position: np.ndarray
    rotation: np.ndarray
    tool: object
    corners: list | None
    warnings: list
    report: dict


class CurvatureCache:
    """Principal curvatures of the decomposed mesh, kept while the mesh stays the same
    (strokes change the patches, not the mesh)."""

    def __init__(self):
        self._key, self._value = None, None

    def of(self, V: np.ndarray, F: np.ndarray):
        key = sha256_arrays(V, F)
        if key != self._key:
            self._key, self._value = key, principal_curvatures(V, F, radius_rings=CURVATURE_RINGS)
        return self._value


def patch_paths(dec: Decomposition, design: dict, cell: dict, name: str,
                curvature: CurvatureCache | None = None) -> PatchToolpaths:
    """Toolpaths and tool poses of patch ``name`` as init-paths and tool-directions make them."""
    if name not in dec.patch_names:
        raise UserError(f"unknown patch {name!r}: the patches are {', '.join(dec.patch_names)}", field="patches")
    p = dec.patch_names.index(name)
    tools = tools_from_cell(cell)
    ps = patch_settings(design, name)
    tool = select_tool(tools, ps.get("tool"), field=f"patches.{name}.tool")
    loops = [[] for _ in dec.patch_names]
    for loop, k in zip(dec.boundary, dec.boundary_patch.tolist()):
        loops[k].append(np.asarray(loop, dtype=np.int64))
    job = PatchJob(p, name, ps, tool.name, tool.width, tool.depth, f"patches.{name}.")
    res = init_paths(dec.vertices, dec.faces, dec.face_label, dec.patch_faces, loops, dec.patch_is_disk,
                     dec.mesh_to_workpiece, [job], coverage_samples=PREVIEW_COVERAGE_SAMPLES)
    a = res["arrays"]
    n_paths = len(a["path_patch"])
    curv = (curvature or CurvatureCache()).of(dec.vertices, dec.faces) if len(a["points"]) else None
    rate = ps.get("max_frame_turn_deg_per_mm")
    realign = Realign.from_config(ps.get("realign"), field_prefix=f"patches.{name}.realign")
    fr = tool_frames(a["points"], a["face"], a["bary"], a["path_offsets"], dec.vertices, dec.faces,
                     normals=a["normal"],
                     blade_frames=np.repeat(tool.blade_frame(ps["blade"])[None], n_paths, axis=0),
                     lead=np.full(n_paths, np.radians(ps["lead_deg"])),
                     tilt=np.full(n_paths, np.radians(ps["tilt_deg"])),
                     realign=[realign], path_setting=np.zeros(n_paths, np.int64), curvature=curv,
                     closed=a.get("path_closed"),
                     path_offset=np.asarray(a["path_offset"], dtype=np.float64) if "path_offset" in a else None,
                     max_step=np.full(n_paths, np.radians(ps["max_normal_turn_deg"])),
                     max_turn_rate=np.full(n_paths, np.inf if rate is None else np.radians(rate) * 1e3),
                     tangent_smoothing=np.full(n_paths, ps["tangent_smoothing_mm"] / 1e3))
    return PatchToolpaths(name, np.asarray(a["points"]), np.asarray(a["path_offsets"], dtype=np.int64),
                          fr.position, fr.rotation, tool, res["corners"][p], list(res["warnings"]),
                          res["patches"][name])


# ---------------------------------------------------------------------------- carve preview


@dataclass
class CarvePreview:
    """The simulated carving of one patch's poses: the carved surface (m) and the deviation (mm) of
    every target vertex from it (positive: clay left above the target; negative: cut below it)."""

    carved_vertices: np.ndarray
    carved_faces: np.ndarray
    deviation_mm: np.ndarray
    figures: dict


def carve_preview(dec: Decomposition, paths: PatchToolpaths, cell: dict) -> CarvePreview:
    """The simulate stage on poses, for one patch's poses."""
    n = len(paths.position)
    if n == 0:
        raise UserError(f"patch {paths.patch!r} has no paths to carve", field=f"patches.{paths.patch}")
    poses = pose_matrices(paths.position, paths.rotation)
    off = paths.path_offsets
    breaks = np.zeros(n, bool)
    breaks[off[:-1][np.diff(off) > 0]] = True
    sim = carve(dec.vertices, dec.faces, dec.face_label, list(dec.patch_names), poses, breaks,
                np.zeros(n, np.int64), [paths.tool], cell["simulate"], pedestal=dec.pedestal)
    # deviation is negative inside the clay left over: flip it so that leftover reads positive
    dev = -sim.deviation(dec.vertices, on_target=True) * 1e3
    return CarvePreview(sim.V, sim.F, dev, sim.figures)


# ---------------------------------------------------------------------------- replay


@dataclass
class Replay:
    """A timed trajectory for the replay view, thinned to at most ``max_frames`` samples.

    t (K,) s; segment (K,) kind code; kinds: code -> name; speed (K,) m/s of the TCP relative to
    the workpiece; tool_position (K, 3) TCP in the workpiece frame; tool_pose (K, 4, 4) TCP in the
    workpiece frame; workpiece (K, 4, 4) workpiece frame in the world; joints (K, J, 3) the arm's
    joint origins and the TCP in the world; target (V, F) in the workpiece frame; tools: per sample
    the cell tool; report: export-report.json's figures when given; sample (K,) the index of each
    frame among timed.npz's samples.
    """

    t: np.ndarray
    segment: np.ndarray
    kinds: dict
    speed: np.ndarray
    tool_position: np.ndarray
    tool_pose: np.ndarray
    workpiece: np.ndarray
    joints: np.ndarray
    target: tuple
    tools: list
    report: dict | None
    sample: np.ndarray


def load_replay(timed_path, patches_path, cell: dict, report_path=None, max_frames: int = 3000) -> Replay:
    """timed.npz (retime) and its patches.npz, with the robot's forward kinematics at each sample."""
    from ..core.artefacts import load_npz
    from ..core.trajectory import KIND_NAMES
    from ..robot.model import Cell

    art = load_npz(timed_path, "sculpt.timed")
    patches = load_npz(patches_path, "sculpt.patches")
    if art.meta.get("mesh_sha256") != patches.meta.get("mesh_sha256"):
        raise UserError(f"made on another mesh than {patches_path}", file=timed_path, field="mesh_sha256")
    a = art.arrays
    k = np.unique(np.r_[np.linspace(0, len(a["t"]) - 1, min(max_frames, len(a["t"]))).astype(np.int64)])
    tools = tools_from_cell(cell)
    recorded = [tools[t["name"]] for t in art.meta.get("tools", [])]
    rc = Cell.from_config(cell, tools)
    q = np.asarray(a["q"], dtype=np.float64)[k]
    kin = rc.forward(q, jacobians=False)
    world_wp = rc.world_to_workpiece(None, kin=kin)
    tool_index = np.asarray(a["tool_index"], dtype=np.int64)[k]
    tcp_world = np.stack([rc.tool_world_poses(q[i:i + 1], recorded[ti], kin=_one(kin, i))[0]
                          for i, ti in enumerate(tool_index)]) if len(k) else np.zeros((0, 4, 4))
    arm = [j for j in range(1, kin.oMi.shape[1]) if j != rc.workpiece_joint and j <= rc.flange_joint]
    joints = np.concatenate([kin.oMi[:, arm][:, :, :3, 3], tcp_world[:, None, :3, 3]], axis=1)
    tool_pose = pose_matrices(a["tool_position"][k], a["tool_rotation"][k])
    report = read_json(report_path) if report_path is not None and Path(report_path).exists() else None
    return Replay(np.asarray(a["t"])[k], np.asarray(a["segment"])[k], dict(KIND_NAMES),
                  np.linalg.norm(np.asarray(a["tool_velocity"])[k], axis=1), np.asarray(a["tool_position"])[k],
                  tool_pose, world_wp, joints,
                  (np.asarray(patches["vertices"], np.float64), np.asarray(patches["faces"], np.int64)),
                  [recorded[i] for i in tool_index], report, k)


def _one(kin, i: int):
    """The forward pass of sample i alone (same type, leading axis of length 1)."""
    return type(kin)(kin.oMi[i:i + 1], None)


#: the carved clay of a replay, at this many times along it
CARVING_STAGES = 12


def replay_carving(replay: Replay, t: np.ndarray, motion: tuple, cell: dict, stages: int = CARVING_STAGES):
    """The clay carved along a timed trajectory: (t_stop, vertices, faces) at ``stages`` times, as
    they are computed (one sweep; the simulate stage's carving of the same motion).

    t (N,) the trajectory's sample times; motion: its (poses, breaks, pose_tool, tools) as the
    simulate stage makes them.
    """
    poses, breaks, pose_tool, tools = motion
    V, F = replay.target
    stops = np.unique(np.linspace(0, len(t), stages + 1).astype(np.int64)[1:])
    for stop, (Vc, Fc) in zip(stops.tolist(), carve_stages(V, F, poses, breaks, pose_tool, tools, stops,
                                                            cell["simulate"], dense=True)):
        yield float(t[stop - 1]), Vc, Fc


def program_figures(replay: Replay) -> list[dict]:
    """Per program of the export report: name, start and end time (s), duration (s), targets,
    patches and tools (empty without a report)."""
    out = []
    for p in (replay.report or {}).get("programs") or []:
        t0, t1 = np.interp([p["first_sample"], p["last_sample"]], replay.sample, replay.t)
        out.append({"name": p.get("name", p.get("file", "")), "start_s": float(t0), "end_s": float(t1),
                    "seconds": float(t1 - t0), "targets": p.get("targets"), "patches": p.get("patches", []),
                    "tools": p.get("tools", [])})
    return out
