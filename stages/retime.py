"""Time-optimal timing of the optimised trajectory (toppra) under joint limits and the
cut-speed window, sampled at the robot controller's period.

Reads trajectory.npz and cell.json; writes timed.npz and retime-report.json beside it
(durations per patch, cut speeds, the samples slower than the window and why, and the
paper's movej-at-1-rad/s time for comparison).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from sculpt.core import log
from sculpt.core.artefacts import load_npz, make_meta, to_jsonable
from sculpt.core.config import load_cell, public
from sculpt.core.errors import InfeasibleError, UserError
from sculpt.retime import Limits, baseline_duration, retime, summarise, violations
from sculpt.robot.tool import tools_from_cell

from stages._common import add_input, add_output
from stages._outputs import OutputSet

NAME = "retime"
SUMMARY = "time the joint trajectory with toppra (joint limits, 3-8 cm/s cut speed) -> timed.npz"
ORDER = 50

REPORT = "retime-report.json"


def configure(parser) -> None:
    add_input(parser, "--trajectory", "trajectory.npz from 'sculpt optimise' (joint waypoints, rad)")
    add_input(parser, "--cell", "cell.json: robot, tools, limits (speeds in mm/s and rad/s)")
    add_output(parser, f"timed.npz to write (samples at the control period, SI units); {REPORT} goes beside it")


def _tool_map(traj, cell, traj_path, cell_path) -> list:
    """Tool of each trajectory tool index, checked against the cell's tool of that name."""
    out = []
    for i, desc in enumerate(traj.meta["tools"]):
        name = desc.get("name")
        if name not in cell.tools:
            raise UserError(f"tool {name!r} of {traj_path} is not in {cell_path} "
                            f"(it has {', '.join(cell.tools)})", file=traj_path, field=f"tools[{i}]")
        tool = cell.tools[name]
        if desc.get("fingerprint") not in (None, tool.fingerprint()):
            raise UserError(f"tool {name!r} of {traj_path} differs from the tool of that name in {cell_path} "
                            "(another size or mount); run optimise again with this cell",
                            file=traj_path, field=f"tools[{i}].fingerprint")
        out.append(tool)
    return out


def run(args) -> int:
    from sculpt.robot import Cell

    traj_path, cell_path, out = Path(args.trajectory), Path(args.cell), Path(args.output)
    outputs = OutputSet(out, inputs={"--trajectory": traj_path, "--cell": cell_path}, beside=[REPORT])
    cell_cfg = load_cell(cell_path)
    traj = load_npz(traj_path, "sculpt.trajectory")
    cell = Cell.from_config(cell_cfg, tools_from_cell(cell_cfg))
    names = list(traj.meta.get("joint_names", []))
    if names != list(cell.joint_names):
        raise UserError(f"joints {names} do not match the joints {list(cell.joint_names)} of {cell_path}",
                        file=traj_path, field="joint_names")
    if traj.meta.get("feasible") is False:
        raise InfeasibleError("the trajectory breaks hard constraints (written by optimise --allow-infeasible "
                              "for inspection); retime refuses to make it a program", file=traj_path,
                              field="feasible")
    tools = _tool_map(traj, cell, traj_path, cell_path)
    cell_sha = cell_cfg["_sha256"]
    if traj.meta.get("cell_sha256") not in (None, cell_sha):
        log.warn(f"{traj_path} was optimised with another cell.json than {cell_path} (joints and tools match; "
                 "retiming with this cell's limits)")
    tool_index = np.asarray(traj["tool_index"])
    if tool_index.size and (tool_index.min() < 0 or tool_index.max() >= len(tools)):
        raise UserError(f"expected tool indices in 0..{len(tools) - 1} (meta tools)", file=traj_path,
                        field="tool_index")
    limits = Limits.from_cell(cell_cfg, cell)
    data = cell.make_data()

    def kinematics(q, ti):
        return cell.tool_jacobians(q, tools[ti], data=data)

    log.info(f"retime: {len(traj['q'])} waypoints, control period {1000 * limits.control_period_s:g} ms")
    timed = retime(traj["q"], traj["segment"], traj["cut_id"], traj["patch_id"], tool_index, limits,
                   kinematics, file=traj_path, stops=traj["stop"] if "stop" in traj else None)
    broken = violations(timed, limits)
    if broken:
        v = broken[0]
        raise InfeasibleError(f"sample {v['first_sample']} breaks the {v['limit']} limit"
                              f"{' of ' + v['joint'] if v['joint'] else ''} by {v['worst_excess']:.3g}",
                              file=traj_path, field="q")
    turntable_speed = float(cell.velocity_limit[6]) if cell.nq > 6 else None
    base = baseline_duration(traj["q"], limits.baseline_joint_speed, limits.baseline_joint_accel, turntable_speed)
    patch_names = list(traj.meta.get("patch_names", []))
    params = {"limits": cell_cfg["limits"], "robot": public(cell_cfg)["robot"]}
    inputs = {"trajectory": traj.sha256, "cell": cell_sha}
    common = {"cell_sha256": cell_sha}
    if "mesh_sha256" in traj.meta:
        common["mesh_sha256"] = traj.meta["mesh_sha256"]
    report = to_jsonable({**make_meta("sculpt.retime-report", 1, inputs, params, **common),
                          **summarise(timed, limits, base, patch_names)})
    meta = make_meta("sculpt.timed", 1, inputs, params, joint_names=list(limits.joint_names),
                     tools=traj.meta["tools"], patch_names=patch_names,
                     control_period_s=limits.control_period_s, limits=limits.describe(),
                     duration_s=timed.duration, **common)
    report_path = outputs.beside(REPORT)
    outputs.npz(out, meta, timed.arrays)
    outputs.manifest(report_path, report)
    outputs.commit()
    c = report["cut"]
    log.progress(f"retime: {timed.duration:.1f} s ({c['time_s']:.1f} s cutting), peak cut speed "
                 f"{c['peak_speed_mm_s']:.1f} mm/s, {100 * c['time_in_window_fraction']:.1f} % of cut time in "
                 f"the window; movej baseline {base['duration_s']:.1f} s (ratio {report['ratio_to_baseline']:.2f})")
    inside = [r for r in c["slow_runs"] if r["where"] in ("interior", "whole")]
    if inside:
        worst = max(inside, key=lambda r: r["n_samples"])
        log.warn(f"{sum(r['n_samples'] for r in inside)} cut samples away from the ramps at the cuts' ends are "
                 f"slower than {c['window_mm_s'][0]:g} mm/s (longest stretch: cut {worst['cut_id']}, "
                 f"t = {worst['t_s'][0]:.2f}-{worst['t_s'][1]:.2f} s, {worst['why']}); see {report_path}")
    return 0
