"""Optimise the robot trajectory of every patch (Section 5, eqs. 3-11).

Per patch, the cuts of its paths (poses.npz) are joined into one trajectory
rest -> free -> approach -> cut -> retract -> free -> ... -> rest (Fig. 12),
seeded by the cell's IK, and optimised by Newton's method: phase 1 matches
the input tool poses while the constraints make the path feasible, phase 2
fades that out and matches the target surface (eq. 4). The turntable angle
ends on its stepper grid. The workpiece is updated after each patch.

A trajectory that still breaks a hard constraint (joint limits, collisions,
gouging the target beyond gouge_tolerance_m) is not written under the output
name: exit status 3, and optimise-report.json beside the output says what
fails and where. Settings: the "optimise" section of cell.json.

Per patch (what ``make`` runs, so that independent patches run in parallel):
``--list-patches`` prints the ids of the patches that have paths, one per line;
``--patch-id ID`` (or ``--patch NAME``) optimises one patch, the earlier ones
counted as cut, and writes its report to ``<output stem>-report.json``;
``--merge PART ...`` joins such parts (each with its report beside it) into the
trajectory and optimise-report.json the whole run writes, bit for bit the same
trajectory, after checking that they are all of these inputs, feasible, and
cover every patch with paths once. With ``--reuse`` a per-patch run keeps an
existing output whose ``patch_inputs_sha256`` (what that patch's optimisation
reads: its own paths, the mesh, the patches cut before it, cell.json) is this
run's, refreshing only its meta: after a change to one patch's paths, make
optimises that patch again and keeps the others.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from sculpt.core import log
from sculpt.core.artefacts import load_json, load_npz, sha256_arrays
from sculpt.core.config import load_cell
from sculpt.core.errors import InfeasibleError, UserError
from sculpt.geometry.pedestal import Pedestal
from sculpt.optimise.merge import Part, merge_parts, patches_with_paths, reuse_difference
from sculpt.optimise.output import (JobInputs, empty_trajectory_arrays, failure_summary, job_poses,
                                    trajectory_arrays)
from sculpt.optimise.patch import optimise_patches
from sculpt.robot import Cell
from sculpt.robot.tool import check_tools, describe_tools, tools_from_cell
from stages._common import add_input, beside
from stages._outputs import OutputSet, check_output, manifest_matches

NAME = "optimise"
SUMMARY = "Poses to a collision-free, surface-matching joint trajectory by Newton's method (Section 5)."
ORDER = 40


def configure(parser) -> None:
    add_input(parser, "--patches", "patches.npz from decompose (the scaled target mesh and its patches); required "
              "except with --list-patches", required=False)
    add_input(parser, "--poses", "poses.npz from tool-directions (TCP poses of every path)", required=False)
    add_input(parser, "--cell", "cell.json (robot, tools, turntable, obstacles, the 'optimise' settings); required "
              "except with --list-patches",
              required=False)
    parser.add_argument("-o", "--output", metavar="FILE", default=None,
                        help="trajectory.npz to write (optimise-report.json is written beside it; with "
                             "--patch/--patch-id the report is <output stem>-report.json)")
    one = parser.add_mutually_exclusive_group()
    one.add_argument("--patch", metavar="NAME", default=None,
                     help="optimise only this patch (earlier patches count as already cut)")
    one.add_argument("--patch-id", metavar="ID", type=int, default=None,
                     help="as --patch, the patch given by its id (index into patches.npz patch_names)")
    one.add_argument("--merge", metavar="PART", nargs="*", default=None,
                     help="join per-patch trajectories (written with --patch/--patch-id on the same --patches, "
                          "--poses, --cell; each with its <stem>-report.json beside it) into the whole trajectory")
    one.add_argument("--list-patches", action="store_true",
                     help="print the ids of the patches that have paths in --poses, one per line, and exit")
    parser.add_argument("--reuse", action="store_true",
                        help="with --patch/--patch-id: keep an existing output whose patch_inputs_sha256 equals this "
                             "run's (the patch's own inputs unchanged; only its meta is refreshed) instead of "
                             "optimising again")
    parser.add_argument("--allow-infeasible", action="store_true",
                        help="write a trajectory that breaks hard constraints to <output stem>.infeasible.npz "
                             "for inspection (never under the output name)")


def part_report_path(part) -> Path:
    """The report of a per-patch trajectory: ``<stem>-report.json`` beside it."""
    part = Path(part)
    return part.with_name(part.stem + "-report.json")


def run(args) -> int:
    if args.list_patches:
        if args.poses is None:
            raise UserError("--list-patches needs --poses", field="--poses")
        for pid in patches_with_paths(load_npz(args.poses, "sculpt.poses")["path_patch"]):
            print(pid)
        return 0
    for flag, value in (("--patches", args.patches), ("--poses", args.poses), ("--cell", args.cell),
                        ("--output", args.output)):
        if value is None:
            raise UserError(f"{flag} is required", field=flag)
    out = check_output(args.output, {"--patches": args.patches, "--poses": args.poses, "--cell": args.cell})
    patches, poses, cell_cfg, tools = _load(args)
    names = list(patches.meta["patch_names"])
    patch = _selected_patch(args, names, poses)
    cell = Cell.from_config(cell_cfg, tools)
    job_in = JobInputs({"patches": patches.sha256, "poses": poses.sha256, "cell": cell_cfg["_sha256"]},
                       cell_cfg["optimise"], cell_cfg, list(cell.joint_names), describe_tools(tools), names,
                       patches.meta["mesh_sha256"], cell_cfg["_sha256"], poses.sha256,
                       np.asarray(patches["vertices"], np.float64), np.asarray(patches["faces"], np.int64),
                       np.asarray(patches["face_label"]), patches.ragged("patch_faces"),
                       job_poses(poses, [poses.meta["tools"][int(i)]["name"] for i in poses["path_tool"]]),
                       patches.meta.get("pedestal"))
    if args.merge is not None:
        return _merge(args, out, job_in, patches_with_paths(poses["path_patch"]), cell.nq)
    if args.reuse and patch is not None and _reuse(out, patch, job_in):
        return 0
    job = optimise_patches(cell, job_in.V, job_in.F, job_in.face_label, job_in.patch_faces, names, job_in.poses,
                           job_in.params, None if patch is None else [names.index(patch)],
                           pedestal=Pedestal.from_meta(patches.meta))
    return _write(args, out, patch, job_in, job, trajectory_arrays(cell, list(tools), job))


def _load(args):
    """The patches, poses and cell of the job, checked to belong together: (patches, poses,
    cell.json with defaults, tools by name)."""
    patches = load_npz(args.patches, "sculpt.patches")
    poses = load_npz(args.poses, "sculpt.poses")
    cell_cfg = load_cell(args.cell)
    tools = tools_from_cell(cell_cfg)
    pm, qm = patches.meta, poses.meta
    if sha256_arrays(patches["vertices"], patches["faces"]) != pm["mesh_sha256"]:
        raise UserError("the mesh in the file does not match its mesh_sha256", file=args.patches, field="mesh_sha256")
    if qm["mesh_sha256"] != pm["mesh_sha256"]:
        raise UserError(f"poses were made on another mesh (mesh_sha256 {qm['mesh_sha256'][:12]}) than "
                        f"{args.patches} ({pm['mesh_sha256'][:12]})", file=args.poses, field="mesh_sha256")
    if list(qm["patch_names"]) != list(pm["patch_names"]):
        raise UserError(f"patch names {qm['patch_names']} differ from those of {args.patches} {pm['patch_names']}",
                        file=args.poses, field="patch_names")
    check_tools(qm["tools"], tools, file=args.poses, other=args.cell)
    path_tool = poses["path_tool"]
    if len(path_tool) and (path_tool.min() < 0 or path_tool.max() >= len(qm["tools"])):
        raise UserError("path_tool must index meta tools", file=args.poses, field="path_tool")
    return patches, poses, cell_cfg, tools


def _selected_patch(args, names: list, poses) -> str | None:
    """The name of the one patch to optimise (--patch or --patch-id), None for the whole job."""
    patch = args.patch
    if args.patch_id is not None:
        if not 0 <= args.patch_id < len(names):
            raise UserError(f"unknown patch id {args.patch_id}: {args.patches} has ids 0 to {len(names) - 1}",
                            field="--patch-id")
        patch = names[args.patch_id]
    if args.reuse and patch is None:
        raise UserError("--reuse keeps a per-patch trajectory: it needs --patch or --patch-id", field="--reuse")
    if patch is not None:
        if patch not in names:
            raise UserError(f"unknown patch {patch!r}: {args.patches} has {', '.join(names)}", field="--patch")
        if not np.any(poses["path_patch"] == names.index(patch)):
            raise UserError(f"patch {patch!r} has no paths in {args.poses}",
                            field="--patch" if args.patch_id is None else "--patch-id")
    return patch


def _write(args, out: Path, patch: str | None, job_in: JobInputs, job, arrays: dict) -> int:
    """Write the trajectory (under the output name only when feasible) and its report."""
    meta = job_in.trajectory_meta(patch, job.feasible, [r["name"] for r in job.patches])
    target = out if job.feasible else (out.with_name(out.stem + ".infeasible.npz") if args.allow_infeasible else None)
    report = job_in.report(patch, job.feasible, target, job.seconds, len(job.q), job.patches)
    report_path = beside(out, "optimise-report.json") if patch is None else part_report_path(out)
    outputs = OutputSet(target or report_path, {"--patches": args.patches, "--poses": args.poses, "--cell": args.cell})
    if target is not None:
        outputs.npz(target, meta, arrays)
    outputs.manifest(report_path, report)
    outputs.commit()
    for r in job.patches:
        log.progress(f"{NAME}: {r['name']}: {r['status']}, {r['trajectory_points']} points, {r['seconds']:.1f} s")
    if not job.feasible:
        n, where = failure_summary(job.patches)
        if args.allow_infeasible:
            log.warn(f"{n} hard constraints fail, first {where}; wrote {target} for inspection (see {report_path})")
            return 0
        raise InfeasibleError(f"{n} hard constraints fail, first {where}; trajectory not written (see {report_path})",
                              file=out)
    log.info(f"wrote {out} and {report_path}")
    return 0


def _merge(args, out: Path, job_in: JobInputs, required: list, nq: int) -> int:
    """--merge: load, check and join the parts; write the trajectory and report of the whole job."""
    parts = []
    for src in args.merge:
        rsrc = part_report_path(src)
        if not Path(src).is_file():
            raise UserError("no such part (optimise the patch first)", file=src, field="--merge")
        tr = load_npz(src, "sculpt.trajectory")
        report = load_json(rsrc, "sculpt.optimise-report") if rsrc.is_file() else None
        parts.append(Part(str(src), tr.meta, {k: tr[k] for k in tr.arrays}, report, str(rsrc)))
    names = job_in.patch_names
    merged = merge_parts(parts, names, required, lambda name: job_in.trajectory_meta(name, True, [name]))
    for part in parts:
        if not manifest_matches(part.report_source, part.report, part.source):
            log.warn(f"{part.report_source} was not written with {part.source} (an interrupted run?); "
                     "the merge takes the part's trajectory and the report's figures as they are")
    done = [names[p] for p in merged.patch_ids]
    # no patch with paths: the empty trajectory the whole run writes too
    arrays = merged.arrays or empty_trajectory_arrays(nq)
    report = job_in.report(None, True, out, merged.seconds, len(arrays["q"]), merged.patches)
    report_path = beside(out, "optimise-report.json")
    outputs = OutputSet(out, {f"--merge {src}": src for src in args.merge} | {"--poses": args.poses})
    outputs.npz(out, job_in.trajectory_meta(None, True, done), arrays)
    outputs.manifest(report_path, report)
    outputs.commit()
    log.info(f"merged {len(parts)} parts ({', '.join(done)}) into {out} and {report_path}")
    return 0


def _reuse(out: Path, patch: str, job_in: JobInputs) -> bool:
    """--reuse: keep the part ``out`` when it was optimised from the same patch inputs (its
    patch_inputs_sha256 is this run's), rewriting it and its report with this run's meta."""
    report_path = part_report_path(out)
    if not (out.is_file() and report_path.is_file()):
        return False
    try:
        old = load_npz(out, "sculpt.trajectory")
        report = load_json(report_path, "sculpt.optimise-report")
    except UserError as e:
        log.info(f"{NAME}: {out} is not reusable ({e}): optimising {patch!r}")
        return False
    arrays = {k: old[k] for k in old.arrays}
    meta = job_in.trajectory_meta(patch, True, [patch])
    changed = reuse_difference(old.meta, meta, report, patch, len(arrays["q"]),
                               f"{report_path} is not the report of {out}")
    if changed is None and not manifest_matches(report_path, report, out):
        changed = ("report", f"{report_path} is not the report of {out}")
    if changed is not None:
        log.info(f"{NAME}: {changed[1]} of patch {patch!r} changed since {out} was written: optimising it")
        return False
    fresh = job_in.report(patch, True, out, report["seconds"], len(arrays["q"]), report["patches"])
    outputs = OutputSet(out)
    outputs.npz(out, meta, arrays)
    outputs.manifest(report_path, fresh)
    outputs.commit()
    log.progress(f"{NAME}: {patch}: its inputs are those {out} was optimised from; kept it (--reuse)")
    return True
