"""Predict the carved clay from any stage's tool motion, before the robot moves (Section 8.1).

The stock (the target offset outward by simulate.stock_mm, Section 6.1, or a
stock mesh) is voxelised in a narrow band; the region enclosed by the wire
loop is swept along the tool poses and removed; the carved surface is
extracted with marching cubes into carved.ply. Beside it: fidelity.json
(per patch and overall: area within simulate.within_mm, leftover, gouges,
untouched area, tool entries/exits per cm^2, Section 3.2) and preview.png
(target, predicted carving, deviation map).

The tool poses come from poses.npz (tool-directions: seconds, while a style
is tuned), trajectory.npz (optimise) or timed.npz (retime: before
fabrication); every motion in them is simulated, approaches included.
With --cut-speed-colours (timed.npz only) the preview's third panel shows
where the tool cut below, inside or above the cell's cut-speed window
(sculpt.simulate.cut_speed) instead of the deviation.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np

from sculpt.core import log
from sculpt.core.artefacts import load_npz, make_meta, sha256_arrays
from sculpt.core.config import load_cell, public
from sculpt.core.errors import UserError
from sculpt.simulate.fidelity import untouched_text
from sculpt.simulate.simulation import carve, table_turns
from sculpt.geometry.mesh_out import encode_ply
from sculpt.geometry.pedestal import Pedestal
from sculpt.reach.reasons import PEDESTAL_JOIN
from sculpt.core.trajectory import CUT
from sculpt.simulate.cut_speed import CutSpeedField
from sculpt.simulate.preview import CutSpeedColours, render_preview
from sculpt.robot.tool import pose_matrices
from sculpt.robot.tool import check_tools, tools_from_cell
from sculpt.export.plan import turntable_settings

from stages._common import add_input, add_output, load_stable
from stages._outputs import OutputSet

NAME = "simulate"
SUMMARY = "Predict the carved surface from poses, trajectory or timed motion: carved.ply, fidelity.json, preview.png."
ORDER = 70

SOURCES = ("poses", "trajectory", "timed")
FIDELITY = "fidelity.json"
PREVIEW = "preview.png"


def configure(parser) -> None:
    add_input(parser, "--patches", "patches.npz from decompose (the scaled target mesh in the workpiece frame, m)")
    add_input(parser, "--cell", "cell.json: the tools, and the simulate section (stock_mm, voxel_mm, thresholds in mm)")
    src = parser.add_mutually_exclusive_group(required=True)
    src.add_argument("--poses", metavar="FILE", help="poses.npz from tool-directions (TCP poses, m)")
    src.add_argument("--trajectory", metavar="FILE", help="trajectory.npz from optimise (joint waypoints, rad)")
    src.add_argument("--timed", metavar="FILE", help="timed.npz from retime (joint samples at the control period, rad)")
    add_input(parser, "--reach", "reach.npz from reach (optional): fidelity.json then splits the untouched area "
              "into what the cell cannot reach (by reason) and what it reaches but was not carved, and the preview "
              "hatches the unreachable target", required=False)
    add_output(parser, "carved.ply to write (binary PLY, m); fidelity.json and preview.png go beside it")
    parser.add_argument("--cut-speed-colours", action="store_true",
                        help="with --timed: colour the preview's third panel by the cut speed the tool had there "
                             "(below, inside or above cell.json's cut-speed window) instead of the deviation")


def _reach(path, mesh_sha: str, n_faces: int):
    """The reach map of --reach as (reason per face, reason names) and its artefact, or (None, None)."""
    if not path:
        return None, None
    art = load_npz(path, "sculpt.reach")
    if art.meta.get("mesh_sha256") != mesh_sha:
        raise UserError(f"made on another mesh than --patches (mesh_sha256 {str(art.meta.get('mesh_sha256'))[:12]} "
                        f"vs {mesh_sha[:12]})", file=path, field="mesh_sha256")
    reason = np.asarray(art["reason"], dtype=np.int64)
    names = tuple(art.meta["reasons"])
    if len(reason) != n_faces:
        raise UserError(f"expected a reason for each of the {n_faces} target faces, found {len(reason)}", file=path,
                        field="reason")
    if len(reason) and (reason.min() < 0 or reason.max() >= len(names)):
        raise UserError(f"reason codes must index the {len(names)} reasons of meta reasons", file=path, field="reason")
    return (reason, names), art


def _check_rotations(R: np.ndarray, path, field: str) -> None:
    err = np.abs(np.einsum("nji,njk->nik", R, R) - np.eye(3)).max(axis=(1, 2)) if len(R) else np.zeros(0)
    det = np.linalg.det(R) if len(R) else np.zeros(0)
    bad = np.flatnonzero((err > 1e-6) | (det < 0))
    if len(bad):
        raise UserError(f"rotation {int(bad[0])} is not a proper rotation matrix (|R^T R - I| = {err[bad[0]]:.2g}, "
                        f"det {det[bad[0]]:.3g})", file=path, field=field)


def motion(kind: str, art, path, cell: dict, tools: dict):
    """Tool poses (N, 4, 4), breaks (N,), tool index per pose (N,), tool objects, where the poses came from
    (the studio's replay carves the same motion)."""
    a = art.arrays
    recorded = art.meta.get("tools", [])
    tool_list = [tools[t["name"]] for t in recorded]
    if kind == "poses":
        off = a["path_offsets"]
        n = len(a["position"])
        if len(off) != len(a["path_tool"]) + 1 or (len(off) and (off[0] != 0 or off[-1] != n)) or np.any(np.diff(off) < 0):
            raise UserError(f"expected {len(a['path_tool']) + 1} non-decreasing offsets from 0 to {n}",
                            file=path, field="path_offsets")
        pt = a["path_tool"]
        if len(pt) and (pt.min() < 0 or pt.max() >= len(tool_list)):
            raise UserError(f"tool ids must index the {len(tool_list)} tools", file=path, field="path_tool")
        _check_rotations(a["rotation"], path, "rotation")
        poses = pose_matrices(a["position"], a["rotation"])
        breaks = np.zeros(n, bool)
        breaks[off[:-1][np.diff(off) > 0]] = True
        return poses, breaks, np.repeat(pt, np.diff(off)), tool_list, "artefact"
    ti = a["tool_index"]
    if len(ti) and (ti.min() < 0 or ti.max() >= len(tool_list)):
        raise UserError(f"tool ids must index the {len(tool_list)} tools", file=path, field="tool_index")
    if "tool_position" in a and "tool_rotation" in a:
        _check_rotations(a["tool_rotation"], path, "tool_rotation")
        poses, source = pose_matrices(a["tool_position"], a["tool_rotation"]), "artefact"
    else:
        from sculpt.robot import Cell

        rc = Cell.from_config(cell, tools)
        q = a["q"]
        if q.shape[1] != rc.nq:
            raise UserError(f"expected {rc.nq} joint columns for this cell, found {q.shape[1]}", file=path, field="q")
        poses = np.zeros((len(q), 4, 4))
        for k in np.unique(ti):
            sel = ti == k
            poses[sel] = rc.tool_poses(q[sel], tool_list[k].name)
        source = "forward-kinematics"
    # the table's turns at the stops: no sweep across them
    tt = turntable_settings(cell)
    if tt is not None and a["q"].shape[1] > 6:
        breaks = table_turns(a["q"][:, -1], a["stop"] if "stop" in a else None,
                             np.radians(tt["step_deg"]) if kind == "timed" else None)
    else:
        breaks = np.zeros(len(poses), bool)
    return poses, breaks, ti, tool_list, source


def _stock_surface(cell: dict, settings: dict, mesh_to_workpiece: np.ndarray):
    """The stock mesh of simulate.stock_mesh as a distance query, and the sha256 of its bytes (None, None
    without one)."""
    name = settings.get("stock_mesh")
    if not name:
        return None, None
    import trimesh

    from sculpt.geometry.surface import SurfaceDistance

    path = Path(cell["_dir"]) / name
    if not path.exists():
        raise UserError("stock mesh not found", file=path, field="simulate.stock_mesh")
    def read(p):
        try:
            return trimesh.load(p, force="mesh", process=True)
        except Exception as e:  # trimesh raises many kinds on bad files
            raise UserError(f"cannot read the stock mesh: {e.__class__.__name__}: {e}", file=p,
                            field="simulate.stock_mesh") from None

    m, sha = load_stable(path, read)
    if len(m.faces) == 0:
        raise UserError("the stock mesh has no triangles", file=path, field="simulate.stock_mesh")
    if not m.is_watertight:
        log.warn(f"{path}: the stock mesh is not closed; inside/outside near its holes is a guess")
    V = trimesh.transform_points(np.asarray(m.vertices, dtype=np.float64), mesh_to_workpiece)
    return SurfaceDistance(V, np.asarray(m.faces, dtype=np.int64)), sha


def _cut_speed_colours(art, poses, pose_tool, tool_list, cell: dict, settings: dict) -> CutSpeedColours:
    """The preview's cut-speed colours of a timed trajectory: its tool speeds on the cut samples
    against the cell's window; a target point takes the nearest cutting wire point's speed
    within the stock's thickness (farther, no wire cut the clay over it)."""
    speed = np.linalg.norm(art.arrays["tool_velocity"], axis=1)
    field = CutSpeedField(poses, speed, art.arrays["segment"] == CUT, pose_tool, tool_list,
                          reach=float(settings["stock_mm"]) * 1e-3)
    lim = cell["limits"]
    return CutSpeedColours(field, lim["cut_speed_min_mm_s"] * 1e-3, lim["cut_speed_max_mm_s"] * 1e-3)


def _colour_scale(o: dict, settings: dict) -> float:
    """Half-range (mm) of the deviation colours: the larger of the leftover's 95th percentile and
    the deepest gouge, at least within_mm (so that a good carving looks pale), at most the stock."""
    if "leftover_p95_mm" not in o:  # a target without area: no figures to scale to
        return float(settings["within_mm"])
    worst = max(o["leftover_p95_mm"], o["gouge_max_mm"])
    return float(max(settings["within_mm"], min(max(settings["stock_mm"], settings["below_mm"]), worst)))


def run(args) -> int:
    kind = next(k for k in SOURCES if getattr(args, k))
    src_path = getattr(args, kind)
    out = Path(args.output)
    outputs = OutputSet(out, inputs={"--patches": args.patches, "--cell": args.cell, f"--{kind}": src_path,
                                     **({"--reach": args.reach} if args.reach else {})},
                        beside=[FIDELITY, PREVIEW])

    patches = load_npz(args.patches, "sculpt.patches")
    cell = load_cell(args.cell)
    tools = tools_from_cell(cell)
    settings = cell["simulate"]
    art = load_npz(src_path, f"sculpt.{kind}")
    V = np.asarray(patches["vertices"], dtype=np.float64)
    F = np.asarray(patches["faces"], dtype=np.int64)
    mesh_sha = patches.meta.get("mesh_sha256") or sha256_arrays(V, F)
    if art.meta.get("mesh_sha256") != mesh_sha:
        raise UserError(f"made on another mesh than {args.patches} (mesh_sha256 {str(art.meta.get('mesh_sha256'))[:12]} "
                        f"vs {mesh_sha[:12]})", file=src_path, field="mesh_sha256")
    check_tools(art.meta.get("tools", []), tools, file=src_path, other=args.cell)
    names = list(patches.meta["patch_names"])
    label = np.asarray(patches["face_label"], dtype=np.int64)
    if art.meta.get("patch_names") is not None and list(art.meta["patch_names"]) != names:
        raise UserError(f"patch names differ from those of {args.patches}", file=src_path, field="patch_names")
    if args.cut_speed_colours and kind != "timed":
        raise UserError(f"--cut-speed-colours needs --timed (the {kind} have no timing)", file=src_path)
    poses, breaks, pose_tool, tool_list, pose_source = motion(kind, art, src_path, cell, tools)
    if not tool_list:
        raise UserError("no tools recorded", file=src_path, field="tools")
    stock_surface, stock_sha = _stock_surface(cell, settings, patches["mesh_to_workpiece"])
    reach, reach_art = _reach(args.reach, mesh_sha, len(F))

    try:
        sim = carve(V, F, label, names, poses, breaks, pose_tool, tool_list, settings,
                    stock_surface=stock_surface, dense=(kind == "timed"), reach=reach,
                    pedestal=Pedestal.from_meta(patches.meta))
    except UserError as e:
        raise e.located(file=args.cell)
    ply = encode_ply(sim.V, sim.F)
    o = sim.figures["overall"]
    cutting = sim.result.removed > 0
    incline = sim.result.steps.start[cutting, :3, 2] if cutting.any() else poses[:, :3, 2]
    grid = sim.grid
    log.info("simulate: preview")
    title = f"{Path(patches.meta['params'].get('mesh') or 'model').stem}: predicted carving from {kind}"
    png = render_preview(V, F, sim.V, sim.F, lambda P: sim.deviation(P, on_target=True), incline, o, title, width_px=int(settings["preview_px"]),
                         scale_mm=_colour_scale(o, settings),
                         within_mm=settings["within_mm"],
                         unreachable=None if reach is None else (reach[0] > 0) & (reach[0] != PEDESTAL_JOIN),
                         cut_speed=_cut_speed_colours(art, poses, pose_tool, tool_list, cell, settings)
                         if args.cut_speed_colours else None)

    inputs = {"patches": patches.sha256, "cell": cell["_sha256"], kind: art.sha256}
    if stock_sha is not None:
        inputs["stock_mesh"] = stock_sha
    if reach_art is not None:
        inputs["reach"] = reach_art.sha256

    doc = make_meta("sculpt.fidelity", 1, inputs, {**public(settings), "source": kind}, mesh_sha256=mesh_sha,
                    source={"kind": kind, "poses": int(len(poses)), "poses_used": int(sim.poses_used),
                            "substeps": int(len(sim.result.removed)), "substeps_cutting": int(cutting.sum()),
                            "tool_poses_from": pose_source},
                    overall=o, patches=sim.figures["patches"], samples=sim.figures["samples"],
                    removed_volume_cm3=sim.figures["removed_volume_cm3"],
                    grid={"voxel_mm": float(settings["voxel_mm"]), "band_voxels": int(grid.n_voxels),
                          "bricks": int(grid.n_bricks)},
                    carved={"vertices": int(len(sim.V)), "faces": int(len(sim.F)),
                            "ply_sha256": hashlib.sha256(ply).hexdigest()})
    outputs.add(out, ply)
    outputs.add(outputs.beside(PREVIEW), png)
    outputs.manifest(outputs.beside(FIDELITY), doc)
    outputs.commit()
    _log_figures(o, settings, out)
    if o.get("gouge_clipped"):
        log.warn(f"gouges reach simulate.below_mm = {settings['below_mm']:g} mm, the depth tracked: they may be deeper")
    return 0


def _log_figures(o: dict, settings: dict, out: Path) -> None:
    if "within_fraction" not in o:  # a target without area
        log.progress(f"simulate: the target has no area; wrote {out}, {FIDELITY}, {PREVIEW}")
        return
    untouched = untouched_text(o, settings["within_mm"])
    log.progress(f"simulate: within {settings['within_mm']:g} mm on {100 * o['within_fraction']:.1f} % of "
                 f"the target, leftover mean {o['leftover_mean_mm']:.2f} mm, gouge max "
                 f"{o['gouge_max_mm']:.2f} mm, {untouched}; wrote {out}, {FIDELITY}, {PREVIEW}")
