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

from sculpt import __version__
from sculpt.core import log
from sculpt.core.artefacts import load_json, load_npz, make_meta, save_json, save_npz, sha256_arrays, sha256_file
from sculpt.core.config import load_cell, public
from sculpt.core.errors import InfeasibleError, UserError
from sculpt.optimise.merge import Part, merge_parts, meta_difference, patch_inputs_sha256, patches_with_paths
from sculpt.optimise.patch import WORKPIECE_MODEL, optimise_patches
from sculpt.robot import Cell
from sculpt.robot.tool import check_tools, describe_tools, tools_from_cell
from stages._common import add_input, beside

NAME = "optimise"
SUMMARY = "Poses to a collision-free, surface-matching joint trajectory by Newton's method (Section 5)."
ORDER = 40


def configure(parser) -> None:
    add_input(parser, "--patches", "patches.npz from decompose (the scaled target mesh and its patches); required except with "
              "--list-patches",
              required=False)
    add_input(parser, "--poses", "poses.npz from tool-directions (TCP poses of every path)", required=False)
    add_input(parser, "--cell", "cell.json (robot, tools, turntable, obstacles, the 'optimise' settings); required except with "
              "--list-patches",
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
        poses = load_npz(args.poses, "sculpt.poses")
        for pid in patches_with_paths(poses["path_patch"]):
            print(pid)
        return 0
    for flag, value in (("--patches", args.patches), ("--poses", args.poses), ("--cell", args.cell),
                        ("--output", args.output)):
        if value is None:
            raise UserError(f"{flag} is required", field=flag)
    out = Path(args.output)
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
    names = list(pm["patch_names"])
    patch = args.patch
    if args.patch_id is not None:
        if not 0 <= args.patch_id < len(names):
            raise UserError(f"unknown patch id {args.patch_id}: {args.patches} has ids 0 to {len(names) - 1}",
                            field="--patch-id")
        patch = names[args.patch_id]
    if args.reuse and patch is None:
        raise UserError("--reuse keeps a per-patch trajectory: it needs --patch or --patch-id", field="--reuse")
    only = None
    if patch is not None:
        if patch not in names:
            raise UserError(f"unknown patch {patch!r}: {args.patches} has {', '.join(names)}", field="--patch")
        only = [names.index(patch)]
        if not np.any(poses["path_patch"] == only[0]):
            raise UserError(f"patch {patch!r} has no paths in {args.poses}",
                            field="--patch" if args.patch_id is None else "--patch-id")
    off = poses["path_offsets"]
    path_tool = poses["path_tool"]
    if len(path_tool) and (path_tool.min() < 0 or path_tool.max() >= len(qm["tools"])):
        raise UserError("path_tool must index meta tools", file=args.poses, field="path_tool")
    params = cell_cfg["optimise"]
    cell = Cell.from_config(cell_cfg, tools)
    inputs = {"patches": args.patches, "poses": args.poses, "cell": args.cell}
    tool_names = [qm["tools"][int(i)]["name"] for i in path_tool]
    pf = patches.ragged("patch_faces")
    V = np.asarray(patches["vertices"], np.float64)
    F = np.asarray(patches["faces"], np.int64)
    face_label = np.asarray(patches["face_label"])
    job_poses = {"position": poses["position"], "rotation": poses["rotation"], "path_offsets": off,
                 "path_patch": poses["path_patch"], "path_tool_name": tool_names,
                 "path_offset": (np.asarray(poses["path_offset"], np.float64) if "path_offset" in poses
                                 else np.zeros(len(poses["path_patch"])))}
    cell_sha = sha256_file(args.cell)

    def trajectory_meta(patch_name, feasible, patches_optimised):
        """The meta of a trajectory of these inputs (the whole job when patch_name is None)."""
        part = {} if patch_name is None else {"patch_inputs_sha256": patch_inputs_sha256(
            V, F, face_label, pf[names.index(patch_name)], names.index(patch_name), patch_name, job_poses,
            public(cell_cfg), __version__)}
        return make_meta("sculpt.trajectory", 1, inputs, {"optimise": params, "patch": patch_name},
                         joint_names=list(cell.joint_names), tools=describe_tools(tools), patch_names=names,
                         mesh_sha256=pm["mesh_sha256"], cell_sha256=cell_sha,
                         poses_sha256=sha256_file(args.poses), feasible=feasible,
                         patches_optimised=patches_optimised, **part)

    def report_doc(patch_name, feasible, target, seconds, points, patch_docs):
        return make_meta("sculpt.optimise-report", 1, inputs, {"optimise": public(params), "patch": patch_name},
                         mesh_sha256=pm["mesh_sha256"], feasible=feasible,
                         written=None if target is None else str(target), seconds=round(seconds, 3),
                         trajectory_points=int(points), workpiece_model=WORKPIECE_MODEL, patches=patch_docs)

    if args.merge is not None:
        return _merge(args, out, names, patches_with_paths(poses["path_patch"]), cell.nq, trajectory_meta,
                      report_doc)

    if args.reuse and patch is not None and _reuse(out, patch, trajectory_meta(patch, True, [patch]), report_doc):
        return 0
    job = optimise_patches(cell, V, F, face_label, pf, names, job_poses, params, only)

    cell_names = list(tools)
    tool_index = np.array([cell_names.index(n) for n in job.tool_name], np.int64)
    pos = np.zeros((len(job.q), 3))
    rot = np.zeros((len(job.q), 3, 3))
    for i, n in enumerate(cell_names):
        sel = tool_index == i
        if sel.any():
            P = cell.tool_poses(job.q[sel], n)
            pos[sel], rot[sel] = P[:, :3, 3], P[:, :3, :3]
    meta = trajectory_meta(patch, job.feasible, [r["name"] for r in job.patches])
    arrays = {"q": job.q, "segment": job.segment, "cut_id": job.cut_id, "patch_id": job.patch_id,
              "tool_index": tool_index, "tool_position": pos, "tool_rotation": rot, "stop": job.stop}
    target = out if job.feasible else (out.with_name(out.stem + ".infeasible.npz") if args.allow_infeasible else None)
    report = report_doc(patch, job.feasible, target, job.seconds, len(job.q), job.patches)
    report_path = beside(out, "optimise-report.json") if patch is None else part_report_path(out)
    if target is not None:
        save_npz(target, meta, arrays)
    save_json(report_path, report)
    for r in job.patches:
        log.progress(f"{NAME}: {r['name']}: {r['status']}, {r['trajectory_points']} points, {r['seconds']:.1f} s")
    if not job.feasible:
        first = next(f for r in job.patches for f in r["failures"])
        where = (f"{first['what']} at trajectory point {first['point']} ({first['segment']}, cut {first['cut_id']}): "
                 f"{first['value']:.4g} < {first['limit']:.4g}")
        n = sum(len(r["failures"]) for r in job.patches)
        if args.allow_infeasible:
            log.warn(f"{n} hard constraints fail, first {where}; wrote {target} for inspection (see {report_path})")
            return 0
        raise InfeasibleError(f"{n} hard constraints fail, first {where}; trajectory not written (see {report_path})",
                              file=out)
    log.info(f"wrote {out} and {report_path}")
    return 0


def _merge(args, out: Path, names: list, required: list, nq: int, trajectory_meta, report_doc) -> int:
    """--merge: load, check and join the parts; write the trajectory and report of the whole job."""
    parts = []
    for src in args.merge:
        rsrc = part_report_path(src)
        if not Path(src).is_file():
            raise UserError("no such part (optimise the patch first)", file=src, field="--merge")
        tr = load_npz(src, "sculpt.trajectory")
        report = load_json(rsrc, "sculpt.optimise-report") if rsrc.is_file() else None
        parts.append(Part(str(src), tr.meta, {k: tr[k] for k in tr.arrays}, report, str(rsrc)))
    merged = merge_parts(parts, names, required,
                         lambda name: trajectory_meta(name, True, [name]))
    done = [names[p] for p in merged.patch_ids]
    # no patch with paths: the empty trajectory the whole run writes too
    arrays = merged.arrays or {"q": np.zeros((0, nq)), "segment": np.zeros(0, np.int8),
                               "cut_id": np.zeros(0, np.int64), "patch_id": np.zeros(0, np.int64),
                               "tool_index": np.zeros(0, np.int64), "tool_position": np.zeros((0, 3)),
                               "tool_rotation": np.zeros((0, 3, 3))}
    report = report_doc(None, True, out, merged.seconds, len(arrays["q"]), merged.patches)
    report_path = beside(out, "optimise-report.json")
    save_npz(out, trajectory_meta(None, True, done), arrays)
    save_json(report_path, report)
    log.info(f"merged {len(parts)} parts ({', '.join(done)}) into {out} and {report_path}")
    return 0


def _reuse(out: Path, patch: str, meta: dict, report_doc) -> bool:
    """--reuse: keep the part ``out`` when it was optimised from the same patch inputs (its
    patch_inputs_sha256 is that of ``meta``), rewriting it and its report with this run's meta."""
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
    # the files of the job may differ (other patches' paths), what this patch's optimisation reads not
    changed = meta_difference(old.meta, meta, ignore=("inputs", "poses_sha256", "cell_sha256"))
    if changed is None and not ([p.get("name") for p in report["patches"]] == [patch]
                                and report["trajectory_points"] == len(arrays["q"])):
        changed = ("report", f"{report_path} is not the report of {out}")
    if changed is not None:
        log.info(f"{NAME}: {changed[1]} of patch {patch!r} changed since {out} was written: optimising it")
        return False
    fresh = report_doc(patch, True, out, report["seconds"], len(arrays["q"]), report["patches"])
    save_npz(out, meta, arrays)
    save_json(report_path, fresh)
    log.progress(f"{NAME}: {patch}: its inputs are those {out} was optimised from; kept it (--reuse)")
    return True
