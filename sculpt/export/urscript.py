"""URScript programs from a timed trajectory: what a UR controller runs.

The timed trajectory (``timed.npz``: samples at the controller period) becomes
one or more URScript programs:

- a header comment with provenance (input hashes, sculpt version, cell name);
- ``set_tcp`` from :attr:`sculpt.robot.tool.Tool.flange_to_tool` (pose as x, y, z
  and an axis-angle rotation vector, URScript's ``p[...]``);
- a ``movej`` to the rest pose at the cell's safe joint speed;
- the motion as ``servoj(q, t=dt, lookahead_time, gain)`` over the samples
  (default) or as ``movej(q, t=dt, r=blend)`` (the paper's way, Section 6);
- turntable commands and tool changes at pauses between cuts.

Thinning, the turntable schedule and the pauses (where the table turns, the tool is changed
and a program may end): :mod:`sculpt.export.plan`. A tool change moves to the safe pose, asks the
operator with a ``popup`` and sets the new TCP, then returns to the pause pose.

Size. Controllers are reported to fail above about 2,500 motion targets, so
a job is split into several programs (one per patch and at most
``export.max_targets_per_program`` targets each); every program starts by a
``movej`` to the pose the previous one ended at, and an index document lists
them in order with their start and end poses.

Before anything is written, :func:`sculpt.export.checks.check_commanded` re-derives from the
programs' targets (as the controller interpolates them) the joint positions, speeds and
accelerations, the tool speed relative to the workpiece and where the table turns, and refuses
(:class:`~sculpt.core.errors.InfeasibleError`) programs that break the cell's limits; the timed
trajectory's own velocities only help to place the pauses.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from .. import __version__
from ..core.errors import UserError
from ..core.trajectory import Timed
from .checks import (check_commanded, check_robot_clearance, check_target_clearance, check_turns,
                     commanded_motion, motion_samples, timed_figures)
from .plan import ARM_DOF, Plan, plan_export, turntable_settings
from .program import build_programs


@dataclass
class Export:
    programs: list
    plan: Plan
    limits: dict

    def index(self, files: list, provenance: dict) -> dict:
        """The program index (``program-index.json``): order, file names, sample ranges, start and
        end poses. ``files`` (one per program) are the names the programs are written under."""
        return {
            "kind": "sculpt.program-index",
            "version": 1,
            "sculpt_version": __version__,
            "programs": self.program_entries(files),
            "inputs": dict(sorted(provenance.items())),
        }

    def report_fields(self, timed: Timed, cell_cfg: dict, files: list) -> dict:
        """The export-report.json fields this export knows (programs, thinning, limits, turntable,
        tool changes, pauses); lengths in mm, times in s."""
        f, plan = self.figures, self.plan
        actions = [a for s in sorted(plan.actions) for a in plan.actions[s]]
        turntable = None
        if "turntable_steps" in f:
            tt = turntable_settings(cell_cfg)
            turntable = {"channel": tt["channel"]["kind"], "step_deg": tt["step_deg"],
                         "start_step": f["turntable_start_step"], "steps": f["turntable_steps"],
                         "commands": sum(1 for a in actions if a.kind == "turntable"),
                         "total_steps": f["turntable_total_steps"],
                         "snap_deviation_mm": f["turntable_snap_deviation_mm"]}
        return {
            "motion": cell_cfg["export"]["motion"],
            "programs": self.program_entries(files),
            "thinning": {"samples": f["samples"], "targets": f["targets"], "tolerance_mm": f["thin_tolerance_mm"],
                         "deviation_mm": f["thin_deviation_mm"], "deviation_cut_mm": f["thin_deviation_cut_mm"],
                         "deviation_free_mm": f["thin_deviation_free_mm"], "mean_target_dt_s": f["mean_target_dt_s"],
                         "max_target_dt_s": f["max_target_dt_s"], "max_blend_radius_mm": f["max_blend_radius_mm"]},
            "limits": self.limits,
            "turntable": turntable,
            "tool_changes": [{"sample": int(a.sample), "t_s": float(timed.t[a.sample]), "tool": a.tool}
                             for a in actions if a.kind == "tool_change"],
            "pauses": f["pauses"],
            **({"pause_clearance_mm": f["pause_clearance_mm"]} if "pause_clearance_mm" in f else {}),
        }

    @property
    def figures(self) -> dict:
        return self.plan.figures

    def commanded_steps(self, cell_cfg: dict) -> np.ndarray | None:
        """(K,) turntable step index the programs hold the table at, per sample (None without a table)."""
        tt = turntable_settings(cell_cfg)
        if tt is None or self.plan.q_cmd.shape[1] <= ARM_DOF:
            return None
        return np.rint(self.plan.q_cmd[:, ARM_DOF] / np.radians(tt["step_deg"])).astype(np.int64)

    def program_entries(self, files: list) -> list:
        return [
            {"order": i + 1, "name": p.name, "file": str(f), "first_sample": p.first_sample,
             "last_sample": p.last_sample, "targets": p.n_targets, "patches": p.patches, "tools": p.tools,
             "start_q_rad": [float(x) for x in p.start_q], "end_q_rad": [float(x) for x in p.end_q]}
            for i, (p, f) in enumerate(zip(self.programs, files))]


def export_urscript(timed: Timed, cell, cell_cfg: dict, tools: dict, provenance: dict, file=None,
                    clay=None, target=None) -> Export:
    """Check, plan and format: the programs and the figures of the report.

    Parameters
    ----------
    timed : the timed trajectory
    cell : the robot cell (:class:`sculpt.robot.Cell` API: nq, lower, upper, velocity_limit, rest_q,
        tool_poses, tool_jacobians)
    cell_cfg : cell.json with defaults filled (``export``, ``limits``, ``turntable``)
    tools : tool name -> :class:`sculpt.robot.tool.Tool`
    provenance : role -> sha256 for the header comment
    clay : optional SurfaceDistance of the target mesh (workpiece frame) for placing the pauses
    target : optional :class:`sculpt.geometry.clay.Clay` of the target: the wire's motion is
        re-checked against it (:func:`check_target_clearance`) and refused where it gouges.
        The robot's spheres (arm and handle) are re-checked along the motion against the
        obstacles, each other and (with a target) the target (:func:`check_robot_clearance`),
        both at the same :func:`motion_samples`.
    """
    timed.validate(cell.nq, file=file)
    for name in sorted(set(timed.tool_names[i] for i in np.unique(timed.tool_index))):
        if name not in tools:
            raise UserError(f"tool {name!r} of the trajectory is not defined in cell.json", file=file, field="tools")
    plan = plan_export(timed, cell, cell_cfg, tools, file=file, clay=clay)
    programs = build_programs(timed, plan, cell, cell_cfg, tools, provenance)
    tt = turntable_settings(cell_cfg) if cell.nq > ARM_DOF else None
    motion = commanded_motion(programs, plan, timed, cell_cfg, np.radians(tt["step_deg"]) if tt else None)
    check_commanded(motion, programs, plan.q_cmd, timed, cell, cell_cfg, tools, file=file)
    limits = timed_figures(timed, cell, cell_cfg, tools)
    # what runs is the commanded motion: off cut the table holds its last command until the next
    # pause and turns there with the arm at rest, not the angle the optimiser interpolated
    commanded = replace(timed, q=plan.q_cmd)
    samples = motion_samples(commanded, cell, tools)
    limits["robot"] = check_robot_clearance(commanded, cell, tools, target, file=file, samples=samples)
    if target is not None:
        limits["robot"].update(check_turns(commanded, plan, cell, cell_cfg, tools, target, file=file))
        limits["target"] = check_target_clearance(commanded, cell, tools, target,
                                                  cell_cfg["export"]["target_gouge_mm"] * 1e-3, file=file,
                                                  samples=samples)
    return Export(programs=programs, plan=plan, limits=limits)
