"""Initial toolpaths of every patch in its style (paper Sections 4.3, 6.1, 7.1).

Per patch of patches.npz, with the patch's settings from design.json:
isolines of the harmonic field of eq. (1) between four cutting points
(``corners``, snapped to the boundary; chosen automatically when absent) with
the chosen boundary value distribution, or one of the other styles
(stipple, short-stroke, contour, rough). Paths are resampled by arc length at
most step_mm apart, finer (down to step_mm / 4) where the surface normal turns
faster than max_normal_turn_deg per step, and ordered zigzag or one-way;
paths too short to cut are dropped and counted in the report. Path spacing comes from n_paths, or from
spacing_mm with at least min_overlap of the tool width between neighbours;
the tool is the cell tool named by the patch's (or the design's) ``tool``.
Writes toolpaths.npz (schema sculpt.toolpaths v1) and toolpaths-report.json
beside it (paths, lengths, length-to-width ratios, coverage, overlap).
"""

from __future__ import annotations

import numpy as np

from sculpt.core import artefacts, log
from sculpt.core.config import load_cell, load_design, patch_settings
from sculpt.core.errors import UserError
from sculpt.paths.job import PatchJob, init_paths
from sculpt.robot.tool import select_tool, tools_from_cell

from stages._common import add_input, add_output
from stages._outputs import OutputSet

NAME = "init-paths"
SUMMARY = "initial toolpaths per patch: harmonic isolines (eq. 1) or the styles of Section 7.1"
ORDER = 20
REPORT = "toolpaths-report.json"


def configure(parser) -> None:
    add_input(parser, "--patches", "patches.npz from decompose (the scaled mesh, patches, boundary loops)")
    add_input(parser, "--design", "design.json (per-patch corners, distribution, n_paths/spacing_mm, step_mm, "
                                  "path_order, style, tool; points in the mesh's own coordinates)")
    add_input(parser, "--cell", "cell.json (the tools: width and cutting depth)")
    add_output(parser, "toolpaths.npz to write (m, workpiece frame); the report goes beside it")
    parser.add_argument("--coverage-samples", type=int, default=20000, metavar="N",
                        help="area-uniform samples per patch for the coverage measure (count)")


def _source(design: dict, name: str, key: str) -> str:
    """Field prefix of the patch entry that set ``key`` (named patch over '*')."""
    pat = design.get("patches", {})
    if key in pat.get(name, {}):
        return f"patches.{name}."
    if key in pat.get("*", {}):
        return "patches.*."
    return f"patches.{name}."


def run(args) -> int:
    if args.coverage_samples < 1:
        raise UserError(f"expected at least 1 sample, found {args.coverage_samples}", field="--coverage-samples")
    outputs = OutputSet(args.output, inputs={"--patches": args.patches, "--design": args.design,
                                             "--cell": args.cell}, beside=[REPORT])
    art = artefacts.load_npz(args.patches, "sculpt.patches")
    design = load_design(args.design)
    cell = load_cell(args.cell)
    tools = tools_from_cell(cell)
    a, meta = art.arrays, art.meta
    V = np.asarray(a["vertices"], dtype=np.float64)
    F = np.asarray(a["faces"], dtype=np.int64)
    mesh_sha = artefacts.sha256_arrays(a["vertices"], a["faces"])
    if meta.get("mesh_sha256") != mesh_sha:
        raise UserError(f"the mesh in the file (sha256 {mesh_sha[:12]}) is not the one its patches were made on "
                        f"(mesh_sha256 {str(meta.get('mesh_sha256'))[:12]})", file=args.patches, field="mesh_sha256")
    names = list(meta["patch_names"])
    patch_faces = art.ragged("patch_faces")
    loops_flat = art.ragged("boundary")
    loops = [[] for _ in names]
    for loop, p in zip(loops_flat, a["boundary_patch"].tolist()):
        loops[p].append(np.asarray(loop, dtype=np.int64))
    if len(patch_faces) != len(names):
        raise UserError(f"expected {len(names)} patches of faces, found {len(patch_faces)}", file=args.patches,
                        field="patch_faces_offsets")

    # cutting order of the patches: design.patch_order first, then by id
    order = []
    for k, name in enumerate(design.get("patch_order") or []):
        if name not in names:
            raise UserError(f"unknown patch {name!r}: the patches are {', '.join(names)}", file=args.design,
                            field=f"patch_order[{k}]")
        if names.index(name) not in order:
            order.append(names.index(name))
    order += [p for p in range(len(names)) if p not in order]

    jobs, settings = [], {}
    for p in order:
        name = names[p]
        ps = patch_settings(design, name)
        tool = select_tool(tools, ps.get("tool"), file=args.design, field=f"{_source(design, name, 'tool')}tool")
        jobs.append(PatchJob(p, name, ps, tool.name, tool.width, tool.depth, f"patches.{name}."))
        settings[name] = ps
    try:
        result = init_paths(V, F, np.asarray(a["face_label"], dtype=np.int64), patch_faces, loops,
                            np.asarray(a["patch_is_disk"], dtype=bool), np.asarray(a["mesh_to_workpiece"]),
                            jobs, coverage_samples=args.coverage_samples)
    except UserError as e:
        raise _locate(e, design, args.design) from None

    tools_meta = [None if t is None else {**t, "fingerprint": tools[t["name"]].fingerprint()}
                  for t in result["tools"]]
    params = {"patches": settings, "tool": design.get("tool"), "patch_order": [names[p] for p in order],
              "coverage_samples": args.coverage_samples}
    inputs = {"patches": art.sha256, "design": design["_sha256"], "cell": cell["_sha256"]}
    meta_out = artefacts.make_meta("sculpt.toolpaths", 1, inputs=inputs, params=params, patch_names=names,
                                   mesh_sha256=mesh_sha, patches_sha256=art.sha256,
                                   styles=result["styles"], tools=tools_meta, corners=result["corners"])
    arrays = result["arrays"]
    report = artefacts.make_meta("sculpt.toolpaths-report", 1, inputs=inputs, params=params,
                                 mesh_sha256=mesh_sha, patches=result["patches"], warnings=result["warnings"],
                                 n_paths=int(len(arrays["path_patch"])), n_points=int(len(arrays["points"])),
                                 dropped_paths=int(sum(r["dropped_paths"] for r in result["patches"].values())))
    outputs.npz(args.output, meta_out, arrays)
    outputs.manifest(outputs.beside(REPORT), report)
    outputs.commit()
    log.progress(f"init-paths: {len(arrays['path_patch'])} paths ({report['dropped_paths']} too short dropped), "
                 f"{len(arrays['points'])} points on {len(jobs)} patches -> {args.output}")
    return 0


def _locate(e: UserError, design: dict, design_path) -> UserError:
    """Put a patch field error where the user wrote it: patches.<name> or patches.* of design.json."""
    f = e.field or ""
    if f.startswith("patches."):
        rest = f[len("patches."):]
        name, _, sub = rest.partition(".")
        key = sub.split("[")[0].split(".")[0]
        if key and key not in design.get("patches", {}).get(name, {}) and key in design.get("patches", {}).get("*", {}):
            e.field = f"patches.*.{sub}"
    return e.located(file=design_path)
