"""Load a cell.json, build its robot model, and report what was found: joints and limits, tools,
collision spheres (with how tightly they cover the links), obstacles, reach of a few probe poses
on the workpiece, and clearances in the rest pose. Optionally draws the rest pose to a PNG."""

from __future__ import annotations

import json

from sculpt.core import log
from sculpt.core.config import load_cell
from stages._outputs import OutputSet

NAME = "cell-check"
SUMMARY = "check a cell.json: robot, limits, tools, collision spheres, reach; PNG of the rest pose"
ORDER = 35


def configure(parser) -> None:
    parser.add_argument("--cell", required=True, metavar="FILE", help="cell.json to check")
    parser.add_argument("-o", "--output", default=None, metavar="FILE",
                        help="PNG of the robot in its rest pose with its collision spheres (none when omitted)")
    parser.add_argument("--json", action="store_true", help="print the report as JSON instead of text")


def run(args) -> int:
    from sculpt.robot import Cell
    from sculpt.robot.report import describe, render_png

    outputs = OutputSet(args.output, inputs={"--cell": args.cell}) if args.output else None
    cfg = load_cell(args.cell)
    log.progress(f"building the cell model of {args.cell}")
    cell = Cell.from_config(cfg)
    rep = describe(cell)
    png = render_png(cell) if args.output else None
    if args.json:
        print(json.dumps(rep, indent=2, sort_keys=True))
    else:
        print(format_report(rep))
    if png is not None:
        outputs.add(args.output, png)
        outputs.commit()
        log.info(f"wrote {args.output}")
    unreached = [(t["name"], p) for t in rep["tools"] for p, v in t["probes"].items() if not v["reached"]]
    for name, p in unreached:
        log.warn(f"tool {name}: probe pose {p} on the workpiece is out of reach")
    return 0


def format_report(rep: dict) -> str:
    out = [f"robot: {rep['robot']['urdf']} (flange {rep['robot']['flange']}, reach {rep['robot']['reach_m']:.3f} m)",
           "joints:"]
    for j in rep["joints"]:
        out.append(f"  {j['name']:<22} [{j['lower_deg']:8.1f}, {j['upper_deg']:8.1f}] deg  "
                   f"{j['speed_deg_s']:6.1f} deg/s  {j['accel_rad_s2']:.2f} rad/s^2  rest {j['rest_deg']:7.1f} deg")
    if rep["turntable"]:
        out.append(f"turntable: step {rep['turntable']['step_deg']:g} deg")
    out.append(f"workpiece: {rep['workpiece_distance_m']:.3f} m from the shoulder (nearest turntable angle)")
    out.append(f"collision spheres ({'fitted to the URDF geometry' if rep['spheres_fitted'] else 'from cell.json'}):")
    for s in rep["spheres"]:
        cov = ""
        if "covered" in s:
            cov = f"  covers {100 * s['covered']:.1f}% of the link, overshoot {100 * s['overshoot']:.0f}% of its volume"
        out.append(f"  {s['link']:<16} {s['spheres']:2d} spheres, r {1e3 * s['radius_m'][0]:.1f}-"
                   f"{1e3 * s['radius_m'][1]:.1f} mm{cov}")
    out.append(f"self-collision sphere pairs: {rep['self_pairs']}"
               + (f" (links touching at rest, not checked: {rep['rest_touching_links']})"
                  if rep["rest_touching_links"] else ""))
    out.append("obstacles:")
    for o in rep["obstacles"]:
        ex = f"  (not checked against {', '.join(o['excluded_links'])})" if o["excluded_links"] else ""
        out.append(f"  {o['name']:<12} {o['kind']:<8} {o['size_m']}{ex}")
    out.append("tools:")
    for t in rep["tools"]:
        out.append(f"  {t['name']}: {t['profile']} {1e3 * t['width_m']:g} x {1e3 * t['depth_m']:g} mm, handle "
                   f"{1e3 * t['handle_length_m']:g} mm ({t['handle_spheres']} spheres), {t['samples']} samples")
        for p, v in t["probes"].items():
            tt = "" if v["turntable_deg"] is None else f", turntable {v['turntable_deg']:.1f} deg"
            out.append(f"    probe {p:<4} {'reached' if v['reached'] else 'OUT OF REACH'}, margin "
                       f"{v['margin_m']:.3f} m{tt}")
    out.append("rest pose clearance: " + ", ".join(f"{k} {v:.3f} m" for k, v in sorted(rep["rest_clearance_m"].items())))
    out.append(f"control period: {1e3 * rep['control_period_s']:g} ms")
    return "\n".join(out)
