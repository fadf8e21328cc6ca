"""Propose the way up and the pedestal height that let the cell reach most of the target.

Compares the design's own mounting with every --ups axis (untilted, and tilted by each of
--tilts-deg both ways about x and y) standing on a pedestal of every --heights-mm (the first of
--diameters-mm whose footprint fits under the model): each placed as decompose places it and
mapped by the reach search (sculpt reach's, coarse: --spacing-mm, --rolls, --turntable-step-deg)
with the tooling of the design's patches['*'] settings on every face. The figure compared is the
reachable area as a fraction of the target outside the pedestal's join. Writes a copy of
design.json with the best mounting (up, up_tilt_deg, pedestal; the strokes stay as they are:
they are in the mesh's own coordinates) and orient-report.json beside it (every candidate's
figures, by reason). Deterministic: of equal figures the design's own wins, then the lowest
stem, then the least tilt, then the earlier candidate.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

from sculpt.core import log
from sculpt.core.artefacts import make_meta, read_json, schema_defaults, validate
from sculpt.core.config import DESIGN, design_mesh_path, load_cell, load_design
from sculpt.core.errors import UserError
from sculpt.geometry.mesh import load_mesh
from sculpt.reach.orient import UPS, best, candidates, compare, describe
from sculpt.reach.reach_map import patch_tooling, search_settings
from sculpt.robot import Cell
from sculpt.robot.tool import tools_from_cell

from stages._common import add_input, add_output, load_stable
from stages._outputs import OutputSet

NAME = "orient"
SUMMARY = "Propose the up axis and pedestal height that let the cell reach most of the target: a design.json."
ORDER = 5

REPORT = "orient-report.json"
#: the settings a command-line option overrides (their defaults: orient-report schema, $defs settings)
LISTS = {"ups": str, "heights_mm": float, "diameters_mm": float, "tilts_deg": float}
NUMBERS = {"spacing_mm": float, "rolls": int, "turntable_step_deg": float}


def configure(parser) -> None:
    add_input(parser, "--design", "design.json: the mesh, its units and scale, its up and mounting, and "
                                  "patches['*'] (the tool, blade, lead and tilt every face is searched with)")
    add_input(parser, "--cell", "cell.json: robot, turntable, obstacles, tools, reach and optimise "
                                "(seed_tilt_deg, stock_thickness_m, tool_obstacle_margin_m)")
    d = schema_defaults("sculpt.orient-report", 1, "settings")
    g = parser.add_argument_group("candidates and search (None: the default of orient-report.json's settings)")
    g.add_argument("--ups", default=None, metavar="AXES",
                   help=f"comma-separated up axes tried (None: {','.join(d['ups'])})")
    heights = ",".join(f"{h:g}" for h in d["heights_mm"])
    g.add_argument("--heights-mm", default=None, metavar="MM,...",
                   help=f"pedestal heights tried with every axis (None: {heights})")
    g.add_argument("--tilts-deg", default=None, metavar="DEG,...",
                   help="tilts tried with every axis, each both ways about the workpiece's x and y (design.json "
                        f"up_tilt_deg; None: {','.join(f'{h:g}' for h in d['tilts_deg']) or 'none'})")
    g.add_argument("--diameters-mm", default=None, metavar="MM,...",
                   help="stem diameters tried in order until one fits under the model, the design's pedestal's "
                        f"first (None: {','.join(f'{h:g}' for h in d['diameters_mm'])})")
    g.add_argument("--spacing-mm", type=float, default=None, metavar="MM",
                   help=f"distance between the surface samples searched (None: {d['spacing_mm']:g}, coarse)")
    g.add_argument("--rolls", type=int, default=None, metavar="N",
                   help=f"rolls of the tool about the normal tried (None: {d['rolls']})")
    g.add_argument("--turntable-step-deg", type=float, default=None, metavar="DEG",
                   help=f"turntable angles tried, every this many degrees (None: {d['turntable_step_deg']:g})")
    add_output(parser, "design.json to write, with the chosen up and pedestal; orient-report.json goes beside it")


def _settings(args) -> dict:
    """The schema's settings, each overridden by its option; a value out of range is refused naming it."""
    s = schema_defaults("sculpt.orient-report", 1, "settings")
    for key, kind in LISTS.items():
        text = getattr(args, key)
        if text is None:
            continue
        flag = "--" + key.replace("_", "-")
        try:
            s[key] = [kind(x) for x in text.split(",") if x.strip()]
        except ValueError:
            raise UserError(f"expected comma-separated {'numbers' if kind is float else 'axes'}, found {text!r}",
                            field=flag) from None
        if not s[key]:
            raise UserError("expected at least one value", field=flag)
        bad = [x for x in s[key] if (x not in UPS if kind is str else
                                     not (0 < x <= 90 if key == "tilts_deg" else x > 0))]
        if bad:
            raise UserError(f"expected {'axes among ' + ', '.join(UPS) if kind is str else 'numbers in range'}, "
                            f"found {bad[0]!r}", field=flag)
    for key, kind in NUMBERS.items():
        v = getattr(args, key)
        if v is not None:
            if not (v >= 1 if key == "rolls" else 0 < v <= (360 if key == "turntable_step_deg" else float("inf"))):
                raise UserError(f"out of range: {v:g}", field="--" + key.replace("_", "-"))
            s[key] = kind(v)
    return s


def _design_bytes(path: Path, design_path: Path, mesh_path: Path, fields: dict, own: bool) -> bytes:
    """design.json as the user wrote it, with the chosen mounting's fields and the mesh named
    relative to the folder it is written to."""
    doc = read_json(design_path, "design file")
    doc["mesh"] = os.path.relpath(mesh_path.resolve(), path.resolve().parent)
    if not own:
        doc["up"] = fields["up"]
        doc.pop("up_tilt_deg", None)
        if fields["up_tilt_deg"] is not None:
            doc["up_tilt_deg"] = fields["up_tilt_deg"]
        doc["pedestal"] = fields["pedestal"]
        doc.pop("base_height_mm", None)
        if "placement" in doc:
            doc["placement"] = "base"
    validate(doc, DESIGN, 1, file=path)
    return (json.dumps(doc, indent=2) + "\n").encode("utf-8")


def run(args) -> int:
    out = Path(args.output)
    outputs = OutputSet(out, inputs={"--design": args.design, "--cell": args.cell}, beside=[REPORT])
    s = _settings(args)
    design = load_design(args.design)
    mesh_path = design_mesh_path(design)
    (V_raw, F_raw), mesh_sha = load_stable(mesh_path, load_mesh)
    cell_cfg = load_cell(args.cell)
    tools = tools_from_cell(cell_cfg)
    cell = Cell.from_config(cell_cfg, tools)
    tooling = patch_tooling(["*"], design, tools, args.design)[0]
    rs = {**cell_cfg["reach"], "rolls": s["rolls"], "turntable_step_deg": s["turntable_step_deg"]}
    settings = search_settings(cell, rs, cell_cfg["optimise"])
    own_d = (design.get("pedestal") or {}).get("diameter_mm")
    diameters = list(dict.fromkeys(([own_d] if own_d else []) + s["diameters_mm"]))
    mountings = candidates(s["ups"], s["heights_mm"], s["tilts_deg"])
    log.info(f"orient: {len(mountings)} mountings, samples {s['spacing_mm']:g} mm apart, {settings.rolls} rolls, "
             f"{len(settings.angles)} turntable angles")
    outcomes = compare(V_raw, F_raw, design, cell, cell_cfg["optimise"]["stock_thickness_m"], tooling,
                       s["spacing_mm"] * 1e-3, settings, mountings, diameters)
    k = best(outcomes)
    won = outcomes[k]
    outputs.add(out, _design_bytes(out, Path(args.design), mesh_path, won.fields, won.mounting.own))
    params = {"settings": {**s, "diameters_mm": diameters}, "tool": tooling.tool.name,
              "reach": {"blades": rs["blades"], "margin_mm": rs["margin_mm"]}}
    report = make_meta("sculpt.orient-report", 1, {"design": design["_sha256"], "mesh": mesh_sha,
                                                  "cell": cell_cfg["_sha256"]}, params,
                       candidates=[_row(o) for o in outcomes], chosen=k,
                       before=outcomes[0].target_reachable_fraction, after=won.target_reachable_fraction)
    outputs.manifest(outputs.beside(REPORT), report)
    outputs.commit()
    log.progress(f"orient: {describe(won)}: {100 * won.target_reachable_fraction:.1f} % of the target reachable "
                 f"(as designed {100 * outcomes[0].target_reachable_fraction:.1f} %); wrote {out}, {REPORT}")
    return 0


def _row(o) -> dict:
    """One candidate of the report."""
    row = {"mounting": describe(o), "own": o.mounting.own, **o.fields, "refused": o.refused,
           "seconds": round(o.seconds, 3)}
    if o.figures is not None:
        row.update(reachable_fraction=o.figures["reachable_fraction"],
                   target_reachable_fraction=o.target_reachable_fraction,
                   fraction_by_reason=o.figures["fraction_by_reason"])
    return row
