"""Decompose the target mesh into patches grown from the design's strokes (paper Section 4.2).

Reads the mesh named by design.json (or --mesh), scales and places it in the
workpiece frame (units, scale/fit_size, up, placement), cleans it, snaps and
groups the strokes, computes one geodesic distance field per stroke group,
grows the core patches, adds overlap_rings rings of faces across the seams and
records boundary loops and the disk test of every patch. Without strokes the
whole mesh is one patch named 'all'. Writes patches.npz (schema sculpt.patches v1).
"""

from __future__ import annotations

from pathlib import Path

from sculpt.core import artefacts, log
from sculpt.core.config import design_mesh_path, load_design
from sculpt.decompose import DESIGN_FIELDS, OPTIONAL_FIELDS, arrays_of, decompose
from sculpt.core.errors import UserError
from sculpt.geometry.mesh import load_mesh

from stages._common import add_input, add_output, load_stable
from stages._outputs import OutputSet

NAME = "decompose"
SUMMARY = "split the target mesh into patches grown from the design's strokes (Section 4.2)"
ORDER = 10


def configure(parser) -> None:
    add_input(parser, "--design", "design.json: mesh, units/fit_size/up/placement, strokes, overlap_rings "
                                  "(stroke points in the mesh's own coordinates)")
    add_input(parser, "--mesh", "target mesh file (any format trimesh reads, in design.json's units); "
                                "overrides design.json 'mesh'", required=False)
    add_output(parser, "patches.npz to write (arrays in m, workpiece frame)")


def run(args) -> int:
    design = load_design(args.design)
    mesh_path = Path(args.mesh) if args.mesh else design_mesh_path(design)
    outputs = OutputSet(args.output, inputs={"--design": args.design, "--mesh": mesh_path})
    (V_raw, F_raw), mesh_sha = load_stable(mesh_path, load_mesh)
    try:
        result = decompose(V_raw, F_raw, design)
    except UserError as e:
        # errors with a design field (strokes[...], fit_size) are in design.json; the rest is the mesh's
        in_design = (e.field or "").split("[")[0].split(".")[0] in ("strokes",) + DESIGN_FIELDS + OPTIONAL_FIELDS
        raise e.located(file=args.design if in_design else mesh_path) from None
    params = {k: design[k] for k in DESIGN_FIELDS}
    params.update((k, design[k]) for k in OPTIONAL_FIELDS if design.get(k) is not None)
    params["mesh"] = mesh_path.name
    stem = {}
    if result.pedestal is not None:
        stem["pedestal"] = result.pedestal.to_meta(result.vertices, result.faces, result.pedestal_join)
    meta = artefacts.make_meta(
        "sculpt.patches", 1, inputs={"design": design["_sha256"], "mesh": mesh_sha}, params=params,
        patch_names=result.patch_names,
        mesh_sha256=artefacts.sha256_arrays(result.vertices, result.faces),
        hygiene=result.hygiene, strokes=result.summary, **stem)
    outputs.npz(args.output, meta, arrays_of(result))
    outputs.commit()
    n_disk = int(result.patch_is_disk.sum())
    log.progress(f"decompose: {len(result.patch_names)} patches ({n_disk} disks) on {len(result.faces)} faces "
                 f"-> {args.output}")
    if result.pedestal is not None:
        log.progress(f"decompose: the model stands on a {result.pedestal.shape} stem "
                     f"{2e3 * result.pedestal.half_width:g} mm wide, its join {1e3 * result.pedestal.join_z:g} mm up; "
                     f"{stem['pedestal']['join_faces']} faces joined to it are in no patch")
    for p, name in enumerate(result.patch_names):
        n_core = int((result.face_label == p).sum())
        log.info(f"  {name}: {n_core} core faces, {len(result.patch_faces[p])} with overlap, "
                 f"euler {int(result.patch_euler[p])}, {'disk' if result.patch_is_disk[p] else 'NOT a disk'}")
    return 0
