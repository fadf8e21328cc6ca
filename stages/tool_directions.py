"""Turn toolpath points into full 6-DoF poses of the loop tool (Section 4.4, Figs. 10-11, 17).

For every point: incline = outward surface normal, facing = path tangent in
the tangent plane, aligning completes the right-handed frame; optional
lead/tilt; curvature re-alignment of the facing direction (eq. 2) where the
surface bends more than realign.threshold_per_m; the chosen blade (bottom or
side) is put on the surface. The tool, blade, lead/tilt and re-alignment are
per-patch settings of design.json; the tools come from cell.json.

Roughing paths (toolpaths ``path_offset`` > 0, on an offset layer of the
target) are inclined along the layer's normal, not re-aligned, and their
frames turn by at most the patch's ``max_normal_turn_deg`` between
consecutive points (see sculpt.frames); their ``path_offset`` is carried to
poses.npz (written only when some path has one: absent means every path lies
on the target).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sculpt.core import log
from sculpt.core.artefacts import load_npz, make_meta, sha256_arrays
from sculpt.core.config import load_cell, load_design, patch_settings
from sculpt.geometry.curvature import principal_curvatures
from sculpt.core.errors import UserError
from sculpt.frames import Realign, tool_frames
from sculpt.robot.tool import BLADE_INDEX, describe_tools, select_tool, tools_from_cell
from stages._common import add_input, add_output
from stages._outputs import OutputSet

NAME = "tool-directions"
SUMMARY = "Toolpaths to 6-DoF loop-tool poses: normal/tangent frames, lead/tilt, curvature re-alignment (eq. 2)."
ORDER = 30


def configure(parser) -> None:
    add_input(parser, "--toolpaths", "toolpaths.npz from init-paths (points, faces, normals, the scaled mesh)")
    add_input(parser, "--design", "design.json (per-patch tool, blade, lead_deg/tilt_deg, realign)")
    add_input(parser, "--cell", "cell.json (the tools)")
    add_output(parser, "poses.npz to write (positions in m, workpiece frame)")
    parser.add_argument("--curvature-rings", type=int, default=3, metavar="K",
                        help="neighbourhood of the principal-curvature fit, in rings of edges (>= 2)")


def _check_toolpaths(tp, path) -> tuple[np.ndarray, np.ndarray]:
    """Provenance and consistency of a toolpaths artefact; returns (V, F)."""
    meta, a = tp.meta, tp.arrays
    V = np.asarray(a["vertices"], dtype=np.float64)
    F = np.asarray(a["faces"], dtype=np.int64)
    want = meta.get("mesh_sha256")
    got = sha256_arrays(a["vertices"], a["faces"])
    if want != got:
        raise UserError(f"the mesh carried in the file (sha256 {got[:12]}) is not the mesh the toolpaths "
                        f"were made on (mesh_sha256 {str(want)[:12]})", file=path, field="mesh_sha256")
    n = len(a["points"])
    off = a["path_offsets"]
    if len(off) != len(a["path_patch"]) + 1 or (len(off) and (off[0] != 0 or off[-1] != n)) or np.any(np.diff(off) < 0):
        raise UserError(f"expected {len(a['path_patch']) + 1} non-decreasing offsets from 0 to {n}",
                        file=path, field="path_offsets")
    names = meta.get("patch_names", [])
    pp = a["path_patch"]
    if len(pp) and (pp.min() < 0 or pp.max() >= len(names)):
        raise UserError(f"patch ids must index patch_names (0..{len(names) - 1}), found {int(pp.max())}",
                        file=path, field="path_patch")
    if n and (a["face"].min() < 0 or a["face"].max() >= len(F)):
        raise UserError(f"face ids must index the {len(F)} faces", file=path, field="face")
    if len(F) and (F.min() < 0 or F.max() >= len(V)):
        raise UserError(f"vertex ids must index the {len(V)} vertices", file=path, field="faces")
    return V, F


@dataclass
class _PatchTable:
    """The per-patch settings of design.json, one entry per patch of the toolpaths."""

    realign: list          # the distinct Realign settings
    per_patch: dict        # patch name -> the settings recorded in params
    tool: list             # index into the cell's tools
    blade: list            # BLADE_INDEX
    lead: list             # rad
    tilt: list             # rad
    realign_index: list    # index into realign
    step: list             # rad
    rate: list             # rad per m (inf: no limit)
    smoothing: list        # m, width of the tangents' Gaussian (0: none)


def _patch_table(tp, design: dict, tools: dict, args) -> _PatchTable:
    """Per-patch settings, validated before any work: each patch's tool must be the one its paths were spaced for."""
    names = list(tp.meta["patch_names"])
    tool_names = list(tools)
    t = _PatchTable([], {}, [], [], [], [], [], [], [], [])
    spaced_for = tp.meta.get("tools") or [None] * len(names)
    for k, name in enumerate(names):
        ps = patch_settings(design, name)
        field = f"patches.{name}"
        tool = select_tool(tools, ps.get("tool"), file=args.design, field=f"{field}.tool")
        rec = spaced_for[k] if k < len(spaced_for) else None
        if rec is not None and (rec.get("name") != tool.name or rec.get("fingerprint") != tool.fingerprint()):
            raise UserError(f"patch {name!r}: its paths were spaced for tool {rec.get('name')!r} "
                            f"(fingerprint {str(rec.get('fingerprint'))[:12]}), but {args.design} and {args.cell} "
                            f"give tool {tool.name!r} (fingerprint {tool.fingerprint()[:12]})",
                            file=args.toolpaths, field=f"tools[{k}]")
        try:
            realign = Realign.from_config(ps.get("realign"), field_prefix=f"{field}.realign")
        except UserError as e:
            raise e.located(file=args.design)
        if realign not in t.realign:
            t.realign.append(realign)
        t.tool.append(tool_names.index(tool.name))
        t.blade.append(BLADE_INDEX[ps["blade"]])
        t.lead.append(np.radians(ps["lead_deg"]))
        t.tilt.append(np.radians(ps["tilt_deg"]))
        t.realign_index.append(t.realign.index(realign))
        t.step.append(np.radians(ps["max_normal_turn_deg"]))
        rate = ps["max_frame_turn_deg_per_mm"]
        t.rate.append(np.inf if rate is None else np.radians(rate) * 1e3)    # rad per m
        t.smoothing.append(ps["tangent_smoothing_mm"] / 1e3)
        t.per_patch[name] = {"tool": tool.name, "blade": ps["blade"], "lead_deg": ps["lead_deg"],
                             "tilt_deg": ps["tilt_deg"], "realign": ps["realign"],
                             "max_frame_turn_deg_per_mm": rate,
                             "tangent_smoothing_mm": ps["tangent_smoothing_mm"]}
    return t


def _frames(tp, V, F, tools: dict, t: _PatchTable, curvature_rings: int):
    """The library's frames of every point, with the per-path settings of the patch table."""
    a = tp.arrays
    tool_names = list(tools)
    pp = a["path_patch"].astype(np.int64)
    path_tool = np.asarray(t.tool, dtype=np.int64)[pp] if len(t.tool) else np.zeros(0, np.int64)
    path_blade = np.asarray(t.blade, dtype=np.int64)[pp] if len(t.tool) else np.zeros(0, np.int64)
    # blade frame (in the tool frame) of every (tool, blade) pair, then of every path
    table = np.array([[tools[n].blade_frame(b) for b in sorted(BLADE_INDEX, key=BLADE_INDEX.get)] for n in tool_names])
    blade_frames = table[path_tool, path_blade]
    # roughing layers: a toolpaths file without path_offset has every path on the target
    path_offset = (np.asarray(a["path_offset"], dtype=np.float64) if "path_offset" in a
                   else np.zeros(len(pp)))
    n = len(a["points"])
    log.info(f"{NAME}: {n} points on {len(pp)} paths, mesh of {len(F)} faces")
    curv = None
    if n:  # always: the curvature at every point is recorded even where re-alignment is off
        curv = principal_curvatures(V, F, radius_rings=curvature_rings)
        log.info(f"principal curvatures: {int((~curv.valid).sum())} vertices without an estimate, "
                 f"largest {float(curv.magnitude.max()) if len(V) else 0.0:.1f} 1/m")
    fr = tool_frames(a["points"], a["face"], a["bary"], a["path_offsets"], V, F, normals=a["normal"],
                     blade_frames=blade_frames,
                     lead=np.asarray(t.lead)[pp] if len(pp) else 0.0,
                     tilt=np.asarray(t.tilt)[pp] if len(pp) else 0.0,
                     realign=t.realign, path_setting=np.asarray(t.realign_index, np.int64)[pp] if len(pp) else None,
                     curvature=curv, closed=a["path_closed"] if "path_closed" in a else None,
                     path_offset=path_offset,
                     max_step=np.asarray(t.step)[pp] if len(pp) else 0.0,
                     max_turn_rate=np.asarray(t.rate)[pp] if len(pp) else None,
                     tangent_smoothing=np.asarray(t.smoothing)[pp] if len(pp) else 0.0)
    return fr, pp, path_tool, path_blade, path_offset


def _log_frames(fr, point_path: np.ndarray, path_offset: np.ndarray) -> float:
    """Say what the frames did; returns the largest turn from the path tangent (deg)."""
    n = len(point_path)
    n_re = int(fr.realigned.sum())
    # |realign_angle| <= max_turn_deg <= 90 by construction (sculpt.frames.capped_turn)
    largest_turn = float(np.degrees(np.abs(fr.realign_angle).max())) if n else 0.0
    if n > 1:
        R = fr.rotation
        same_path = np.diff(point_path) == 0
        rel = np.einsum("nji,njk->nik", R[:-1][same_path], R[1:][same_path])
        step = np.degrees(np.arccos(np.clip((np.trace(rel, axis1=1, axis2=2) - 1) / 2, -1, 1)))
        log.info(f"largest frame change between neighbouring points: {step.max() if len(step) else 0.0:.1f} deg")
    log.progress(f"{NAME}: re-aligned {n_re} of {n} points (largest turn from the path tangent "
                 f"{largest_turn:.1f} deg)")
    n_fin = int((fr.turn_limited & (path_offset <= 0)[point_path]).sum())
    if n_fin:
        log.info(f"{NAME}: {n_fin} frames of finishing paths turned less than the normal "
                     f"(max_frame_turn_deg_per_mm)")
    n_rough = int((path_offset > 0).sum())
    if n_rough:
        log.progress(f"{NAME}: {n_rough} roughing paths inclined along their layer's normal; "
                     f"{int(fr.turn_limited.sum())} frames turned less at the layer's creases")
    return largest_turn


def run(args) -> int:
    outputs = OutputSet(args.output, inputs={"--toolpaths": args.toolpaths, "--design": args.design,
                                             "--cell": args.cell})
    tp = load_npz(args.toolpaths, "sculpt.toolpaths")
    design = load_design(args.design)
    cell = load_cell(args.cell)
    tools = tools_from_cell(cell)
    if args.curvature_rings < 2:
        raise UserError(f"expected at least 2 rings, found {args.curvature_rings}", field="--curvature-rings")
    V, F = _check_toolpaths(tp, args.toolpaths)
    table = _patch_table(tp, design, tools, args)

    fr, pp, path_tool, path_blade, path_offset = _frames(tp, V, F, tools, table, args.curvature_rings)
    a = tp.arrays
    n = len(a["points"])
    off = a["path_offsets"].astype(np.int64)
    point_path = np.repeat(np.arange(len(off) - 1), np.diff(off))          # (N,) path of each point
    point_index = np.arange(n, dtype=np.int64) - off[point_path]
    largest_turn = _log_frames(fr, point_path, path_offset)

    meta = make_meta(
        "sculpt.poses", 1,
        inputs={"toolpaths": tp.sha256, "design": design["_sha256"], "cell": cell["_sha256"]},
        params={"patches": table.per_patch, "curvature_rings": args.curvature_rings},
        patch_names=list(tp.meta["patch_names"]), mesh_sha256=tp.meta["mesh_sha256"], tools=describe_tools(tools),
        realigned_points=int(fr.realigned.sum()), largest_turn_deg=round(largest_turn, 6),
    )
    arrays = {
        "position": fr.position, "rotation": fr.rotation, "path_offsets": off, "path_patch": pp,
        "path_tool": path_tool, "path_blade": path_blade, "point_index": point_index,
        "realign_angle": fr.realign_angle, "realigned": fr.realigned, "curvature": fr.curvature,
        "normal": fr.normal, "surface_point": np.asarray(a["points"], dtype=np.float64),
    }
    if int((path_offset > 0).sum()):
        arrays["path_offset"] = path_offset
    outputs.npz(args.output, meta, arrays)
    outputs.commit()
    log.info(f"wrote {args.output}")
    return 0
