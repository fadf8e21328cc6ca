"""Map which faces of the target the cell reaches, before any path is planned, and why the others not.

For every face of the target (patches.npz) it searches a configuration that holds the patch's
tool on it (the face's sample, a few mm apart) clear of the workpiece (the target with the
optimiser's stock), the obstacles (table, turntable, robot base) and the robot itself: the
turntable at every --turntable-step-deg, the tool rolled about the normal in --rolls steps and
tilted by the cell's optimise.seed_tilt_deg (beside the patch's lead and tilt), the UR's eight IK
branches, the patch's blade first and then the other. A face no configuration reaches gets one
reason, the check the configurations that got furthest fail, in this order: out of reach (no IK
solution), joint limits, tool-workpiece, robot-obstacle, self-collision. Writes reach.npz
(schema sculpt.reach v1: per face reachable, reason, the best configuration found, its
turntable angle and blade), reach-report.json beside it (the area per reason, overall and per
patch) and reach.png (the faces coloured by reason, four views).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from sculpt.core import log
from sculpt.core.artefacts import load_npz, make_meta, sha256_arrays
from sculpt.core.config import load_cell, load_design
from sculpt.core.errors import UserError
from sculpt.geometry.clay import Clay
from sculpt.geometry.pedestal import Pedestal
from sculpt.reach.picture import render_reach
from sculpt.reach.reach_map import patch_tooling, reach_map, sample_spacing, search_settings, summary
from sculpt.reach.reasons import ALL_CHECKS, REASONS
from sculpt.reach.search import (BRANCHES_FIRST, CONFIGS_PER_ROUND, EXPLAIN_POSES, MAX_CONFIGS, MAX_POSES,
                                 POSES_PER_ROUND)
from sculpt.robot import Cell
from sculpt.robot.tool import BLADES, describe_tools, tools_from_cell

from stages._common import add_input, add_output
from stages._outputs import OutputSet

NAME = "reach"
SUMMARY = "Map the faces the cell reaches clear, and why the others not: reach.npz, reach-report.json, reach.png."
ORDER = 15

REPORT = "reach-report.json"
PICTURE = "reach.png"


def configure(parser) -> None:
    add_input(parser, "--patches", "patches.npz from decompose (the scaled target mesh in the workpiece frame, m)")
    add_input(parser, "--cell", "cell.json: robot, turntable, obstacles, tools, optimise.seed_tilt_deg and "
                                "optimise.stock_thickness_m")
    add_input(parser, "--design", "design.json: per patch its tool, blade, lead_deg and tilt_deg (without it: the "
                                  "cell's first tool, the schema's blade, no lead or tilt)", required=False)
    g = parser.add_argument_group("search (each overrides its setting in cell.json's reach section)")
    g.add_argument("--spacing-mm", type=float, default=None, metavar="MM",
                   help="distance between the samples searched, every face taking its sample's verdict "
                        "(None: cell.json reach.spacing_mm, or half the narrowest tool's width)")
    g.add_argument("--rolls", type=int, default=None, metavar="N",
                   help="rolls of the tool about the normal tried, in equal steps (None: cell.json reach.rolls, 8)")
    g.add_argument("--turntable-step-deg", type=float, default=None, metavar="DEG",
                   help="turntable angles tried: every this many degrees within its limits, on its step grid "
                        "(None: cell.json reach.turntable_step_deg, 45)")
    g.add_argument("--margin-mm", type=float, default=None, metavar="MM",
                   help="least clearance of the robot's spheres that counts as clear (None: cell.json reach.margin_mm, 0)")
    g.add_argument("--blades", choices=["both", "design"], default=None,
                   help="try the other blade where the patch's blade reaches nowhere clear, or only the patch's "
                        "(None: cell.json reach.blades, both)")
    add_output(parser, "reach.npz to write; reach-report.json and reach.png go beside it")


#: the search settings a command-line option overrides: (option's attribute, cell.json reach key)
OVERRIDES = ("spacing_mm", "rolls", "turntable_step_deg", "margin_mm", "blades")


def _search_settings(args, cell_cfg: dict) -> dict:
    """The cell's reach settings (schema defaults filled by the loader), each overridden by its
    command-line option when given; an option out of range is refused naming it."""
    rs = dict(cell_cfg["reach"])
    if args.spacing_mm is not None and not args.spacing_mm > 0:
        raise UserError(f"expected a positive spacing, found {args.spacing_mm:g} mm", field="--spacing-mm")
    if args.rolls is not None and args.rolls < 1:
        raise UserError(f"expected at least 1 roll, found {args.rolls}", field="--rolls")
    if args.turntable_step_deg is not None and not 0 < args.turntable_step_deg <= 360:
        raise UserError(f"expected a step in (0, 360] deg, found {args.turntable_step_deg:g}",
                        field="--turntable-step-deg")
    if args.margin_mm is not None and not args.margin_mm >= 0:
        raise UserError(f"expected a margin >= 0, found {args.margin_mm:g} mm", field="--margin-mm")
    rs.update({k: getattr(args, k) for k in OVERRIDES if getattr(args, k) is not None})
    return rs


def run(args) -> int:
    out = Path(args.output)
    outputs = OutputSet(out, inputs={"--patches": args.patches, "--cell": args.cell, "--design": args.design},
                        beside=[REPORT, PICTURE])
    patches = load_npz(args.patches, "sculpt.patches")
    cell_cfg = load_cell(args.cell)
    rs = _search_settings(args, cell_cfg)
    design = load_design(args.design) if args.design else None
    tools = tools_from_cell(cell_cfg)
    cell = Cell.from_config(cell_cfg, tools)
    V = np.asarray(patches["vertices"], dtype=np.float64)
    F = np.asarray(patches["faces"], dtype=np.int64)
    label = np.asarray(patches["face_label"], dtype=np.int64)
    names = list(patches.meta["patch_names"])
    tooling = patch_tooling(names, design, tools, args.design)
    spacing = sample_spacing(rs, tooling)
    opt = cell_cfg["optimise"]
    settings = search_settings(cell, rs, opt)
    tilts, blades = settings.tilts, settings.blades
    table = f"{len(settings.angles)} turntable angles" if cell.has_turntable else "no turntable"
    log.info(f"reach: {len(F)} faces, samples {spacing * 1e3:.1f} mm apart, {table}, {settings.rolls} rolls, "
                 f"{len(tilts)} tilts, {len(blades)} blade(s)")
    clay = Clay(V, F, opt["stock_thickness_m"], Pedestal.from_meta(patches.meta))
    rm = reach_map(cell, clay, V, F, label, tooling, spacing, settings)
    figures = summary(rm, label, names)
    params = {"spacing_mm": spacing * 1e3, "rolls": settings.rolls, "turntable_step_deg": rs["turntable_step_deg"],
              "turntable_angles_deg": [None if a is None else round(float(np.degrees(a)), 9) for a in settings.angles],
              "tilts_deg": [float(np.degrees(t)) for t in tilts], "blades": list(blades),
              "margin_mm": rs["margin_mm"], "tool_obstacle_margin_mm": settings.tool_margin * 1e3,
              "stock_thickness_m": opt["stock_thickness_m"],
              "search": {"max_poses": MAX_POSES, "max_configurations": MAX_CONFIGS, "explain_poses": EXPLAIN_POSES,
                         "poses_per_round": POSES_PER_ROUND, "configurations_per_round": CONFIGS_PER_ROUND,
                         "branches_first": BRANCHES_FIRST}}
    inputs = {"patches": patches.sha256, "cell": cell_cfg["_sha256"]}
    if design is not None:
        inputs["design"] = design["_sha256"]
    _save(outputs, rm, figures, patches, inputs, params,
          {"names": names, "tools": tools, "tooling": tooling, "joint_names": list(cell.joint_names)})
    o = figures["overall"]
    worst = max((r for r in REASONS[1:]), key=lambda r: o["fraction_by_reason"][r])
    log.progress(f"reach: {100 * o['reachable_fraction']:.1f} % of the target reachable"
                 + (f" (most of the rest: {worst.replace('_', ' ')}, {100 * o['fraction_by_reason'][worst]:.1f} %)"
                    if o["reachable_fraction"] < 1 else "") + f"; wrote {out}, {REPORT}, {PICTURE}")
    return 0


def _save(outputs: OutputSet, rm, figures: dict, patches, inputs: dict, params: dict, job: dict) -> None:
    """reach.npz, reach.png and reach-report.json, as one set."""
    V, F = patches["vertices"], patches["faces"]
    mesh_sha = patches.meta.get("mesh_sha256") or sha256_arrays(V, F)
    v = rm.verdict
    unreachable = v.stage < ALL_CHECKS
    search = {"samples": int(len(v.stage)), "poses_solved": int(v.poses.sum()),
              "configurations_measured": int(v.configurations.sum()),
              "exhausted": int((unreachable & ((v.poses >= MAX_POSES) | (v.configurations >= MAX_CONFIGS))).sum())}
    report = make_meta("sculpt.reach-report", 1, inputs, params, mesh_sha256=mesh_sha, overall=figures["overall"],
                       patches=figures["patches"], search=search)
    meta = make_meta("sculpt.reach", 1, inputs, params, mesh_sha256=mesh_sha, patch_names=job["names"],
                     tools=describe_tools(job["tools"]), patch_tools=[t.tool.name for t in job["tooling"]],
                     reasons=list(REASONS), blades=list(BLADES), joint_names=job["joint_names"],
                     overall=figures["overall"])
    arrays = {"reachable": rm.reachable, "reason": rm.reason, "q": rm.q, "turntable": rm.angle, "blade": rm.blade,
              "face_sample": rm.samples.face_sample, "sample_face": rm.samples.face,
              "sample_position": rm.samples.position, "sample_normal": rm.samples.normal, "sample_stage": v.stage,
              "sample_tilt": v.tilt, "sample_roll": v.roll, "sample_tool_position": v.position,
              "sample_tool_rotation": v.rotation}
    title = f"{Path(patches.meta['params'].get('mesh') or 'model').stem}: what the cell reaches"
    outputs.npz(outputs.primary, meta, arrays)
    outputs.add(outputs.beside(PICTURE), render_reach(V, F, rm.reason, figures["overall"]["fraction_by_reason"], title))
    outputs.manifest(outputs.beside(REPORT), report)
    outputs.commit()
