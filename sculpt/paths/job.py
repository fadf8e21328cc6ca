"""All patches of a job: settings in, one set of toolpath arrays and a report out.

:func:`init_paths` takes the decomposition as plain arrays (the contents of
patches.npz), the settings of every patch (design.json's ``$defs.patch``,
lengths in mm as there; missing fields take the schema's defaults) and the
tool of every patch, runs the generator of the patch's style (looked up by
name in :data:`.styles.STYLES`), and gathers the paths in cutting order with
their global faces, barycentric coordinates and normals, plus per-patch
measures (coverage, overlap, ratios) and warnings. Bad input raises
:class:`~sculpt.core.errors.UserError` naming ``patches.<name>.<field>``
before anything is computed.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from ..core import log
from ..core.artefacts import fill_defaults, load_schema
from ..core.config import DESIGN
from ..core.errors import UserError
from ..geometry.mesh import apply_transform
from ..geometry.surface import vertex_normals
from .boundary import check_distribution
from .coverage import coverage
from .patch import PatchMesh, PatchPaths
from .styles import Style, StyleInput, Target, style_named

#: Coverage below this fraction of a patch's area is warned for the styles meant to cover it.
COVERAGE_WARN = 0.99
#: A measured overlap this far below ``min_overlap`` still meets it (the rounding of the measure).
OVERLAP_SLACK = 1e-9
#: Coverage samples per patch (area-uniform points tested against the paths).
COVERAGE_SAMPLES = 20000


@dataclass
class PatchJob:
    """One patch to generate: id, name, settings, tool and where its settings came from."""

    patch_id: int
    name: str
    settings: dict
    tool_name: str
    tool_width: float       # m
    tool_depth: float       # m
    field_prefix: str       # e.g. "patches.forehead." (where corners/distribution/style were set)


def with_defaults(job: PatchJob) -> PatchJob:
    """The job with its settings' missing fields filled from design.v1's ``$defs.patch``."""
    root = load_schema(DESIGN, 1)
    return replace(job, settings=fill_defaults(job.settings, root["$defs"]["patch"], root))


def check_settings(job: PatchJob) -> Style:
    """Refuse settings that cannot make paths (before any work); the job's style."""
    s, pre = job.settings, job.field_prefix
    if not (np.isfinite(job.tool_width) and job.tool_width > 0):
        raise UserError(f"tool {job.tool_name!r} has no usable width ({job.tool_width!r})", field=f"{pre}tool")
    check_distribution(s["distribution"], field=f"{pre}distribution")
    style = style_named(s["style"]["kind"], field=f"{pre}style.kind")
    corners = s.get("corners")
    if corners is not None and (len(corners) != 4 or np.asarray(corners, dtype=float).shape != (4, 3)):
        raise UserError("expected four [x, y, z] cutting points", field=f"{pre}corners")
    return style


def check_jobs(jobs: list[PatchJob], loops: list, is_disk: np.ndarray) -> list[Style]:
    """Each job's style, after refusing settings that cannot make paths and styles that need a disk
    on a patch that is none."""
    styles = []
    for job in jobs:
        style = check_settings(job)
        if style.needs_boundary and not is_disk[job.patch_id]:
            raise UserError(
                f"patch {job.name!r} is not a topological disk ({len(loops[job.patch_id])} boundary loops); "
                f"the {style.name} style needs one (draw strokes that split it, or use style rough)",
                field=job.field_prefix.rstrip("."))
        styles.append(style)
    return styles


def init_paths(V: np.ndarray, F: np.ndarray, face_label: np.ndarray, patch_faces: list[np.ndarray],
               loops: list[list[np.ndarray]], is_disk: np.ndarray, mesh_to_workpiece: np.ndarray,
               jobs: list[PatchJob], coverage_samples: int = COVERAGE_SAMPLES) -> dict:
    """Generate every job's paths, in the order of ``jobs``.

    Parameters
    ----------
    V (n, 3) m, F (m, 3): the target mesh; face_label (m,): core patch of each face;
    patch_faces: per patch id, its faces with overlap; loops: per patch id, its
    boundary loops (global vertex ids); is_disk (P,) bool; mesh_to_workpiece
    (4, 4): raw mesh coordinates (design points) to workpiece metres.

    Returns ``{"arrays": {...}, "patches": {name: report}, "warnings": [...],
    "styles", "tools", "corners"}`` (the last three per patch id).
    """
    V = np.asarray(V, dtype=np.float64)
    F = np.asarray(F, dtype=np.int64)
    n_patches = len(patch_faces)
    jobs = [with_defaults(job) for job in jobs]
    job_styles = check_jobs(jobs, loops, is_disk)
    VN = vertex_normals(V, F)
    target = Target.of(V, F)
    paths, path_patch, path_offset, path_normals = [], [], [], []
    reports, warnings = {}, []
    styles, tools, corners = [None] * n_patches, [None] * n_patches, [None] * n_patches
    for job, style in zip(jobs, job_styles):
        faces = np.asarray(patch_faces[job.patch_id], dtype=np.int64)
        log.info(f"init-paths: patch {job.name!r}: {style.name} on {len(faces)} faces")
        patch = patch_mesh(job, style, V, F, VN, faces, loops, mesh_to_workpiece)
        res = style.generate(style_input(job, patch, mesh_to_workpiece, target))
        if not res.target_faces:        # to global faces (roughing paths' faces are already the target's)
            for p in res.paths:
                p.face = patch.face_ids[p.face]
        paths += res.paths
        path_patch += [job.patch_id] * len(res.paths)
        path_offset += list(res.offset)
        path_normals += res.normals if res.normals is not None else [None] * len(res.paths)
        rep = patch_report(job, style, patch, res, V, F, VN, face_label, coverage_samples)
        reports[job.name] = rep
        warnings += patch_warnings(job, style, rep, res)
        styles[job.patch_id] = dict(job.settings["style"])
        tools[job.patch_id] = {"name": job.tool_name, "width_m": job.tool_width, "depth_m": job.tool_depth}
        if patch.loop is not None:
            corners[job.patch_id] = patch.corner_vertices.tolist()
        log.info(f"patch {job.name!r}: {rep['n_paths']} paths, {rep['n_points']} points, "
                 f"coverage {rep['coverage']:.4f}, min overlap {res.min_overlap}")
    for msg in warnings:
        log.warn(msg)
    path_width = [reports[j.name]["tool_width_m"] for j in jobs for _ in range(reports[j.name]["n_paths"])]
    return {"arrays": assemble(V, F, VN, paths, path_patch, path_offset, path_width, path_normals),
            "patches": reports, "warnings": warnings, "styles": styles, "tools": tools, "corners": corners}


def patch_mesh(job: PatchJob, style: Style, V: np.ndarray, F: np.ndarray, VN: np.ndarray, faces: np.ndarray,
               loops: list, mesh_to_workpiece: np.ndarray) -> PatchMesh:
    """The job's patch in its own numbering, with its boundary loop and cutting points when its style needs them."""
    s = job.settings
    loop = cp = None
    if style.needs_boundary:
        loop = loops[job.patch_id][0]
        if s.get("corners") is not None:
            cp = apply_transform(mesh_to_workpiece, s["corners"])
    return PatchMesh.from_arrays(V, F, faces, loop, cp, s["corner_tolerance_mm"] * 1e-3, s["distribution"],
                                 field_prefix=job.field_prefix, normals=VN)


def style_input(job: PatchJob, patch: PatchMesh, mesh_to_workpiece: np.ndarray, target: Target) -> StyleInput:
    """The job's settings in SI units, as its style's generator reads them."""
    s = job.settings
    return StyleInput(
        patch=patch, style=dict(s["style"]), width=job.tool_width, tool_depth=job.tool_depth,
        n_paths=s["n_paths"], spacing=None if s["spacing_mm"] is None else s["spacing_mm"] * 1e-3,
        min_overlap=float(s["min_overlap"]), step=s["step_mm"] * 1e-3, path_order=s["path_order"],
        max_turn=np.radians(s["max_normal_turn_deg"]), mesh_to_workpiece=mesh_to_workpiece, target=target)


def patch_report(job: PatchJob, style: Style, patch: PatchMesh, res: PatchPaths, V: np.ndarray, F: np.ndarray,
                 VN: np.ndarray, face_label: np.ndarray, coverage_samples: int) -> dict:
    """The report of one patch's paths (toolpaths-report ``patches.<name>``): counts, lengths,
    ratios, coverage of its core faces, overlap, steps and its cutting points."""
    w = job.tool_width
    faces = patch.face_ids
    core = np.flatnonzero(face_label == job.patch_id)
    core = core if len(core) else faces
    Vc, Fc, polys = style.coverage_surface(res, V, F, core)
    cov = coverage(Vc, Fc, polys, 0.5 * w, n_samples=coverage_samples, seed=job.patch_id)
    ratios = res.ratios
    rep = {
        "patch_id": job.patch_id, "style": style.name, "tool": job.tool_name, "tool_width_m": w,
        "n_paths": len(res.paths), "n_points": int(sum(len(p.points) for p in res.paths)),
        "total_length_m": float(sum(p.length for p in res.paths)),
        "ratio": {"min": float(ratios.min()) if len(ratios) else None,
                  "max": float(ratios.max()) if len(ratios) else None,
                  "mean": float(ratios.mean()) if len(ratios) else None},
        "coverage": cov, "min_overlap": res.min_overlap, "faces": int(len(faces)),
        "dropped_paths": int(res.info["dropped_paths"]),
        **step_measures(res.paths, VN, F, res.normals),
    }
    for count in ("levels", "layers"):
        if count in res.info:
            rep[count] = int(res.info[count])
    if patch.loop is not None:
        rep["corners"] = patch.corner_vertices.tolist()
        rep["corners_auto"] = job.settings.get("corners") is None
        rep["boundary_vertices"] = int(len(patch.loop))
    return rep


def patch_warnings(job: PatchJob, style: Style, rep: dict, res: PatchPaths) -> list[str]:
    """What a person should know of one patch's paths: low coverage or overlap, no paths at all."""
    warnings = []
    cov, min_ov = rep["coverage"], float(job.settings["min_overlap"])
    if style.warn_coverage and cov < COVERAGE_WARN:
        warnings.append(f"patch {job.name!r}: coverage {100 * cov:.1f} % is below {100 * COVERAGE_WARN:.0f} % "
                        f"(area farther than half a tool width from every path)")
    if style.warn_overlap and res.min_overlap is not None and res.min_overlap < min_ov - OVERLAP_SLACK:
        warnings.append(f"patch {job.name!r}: smallest overlap of neighbouring paths is "
                        f"{100 * res.min_overlap:.1f} % of the tool width, below min_overlap {100 * min_ov:.0f} %")
    if rep["dropped_paths"]:
        log.info(f"patch {job.name!r}: dropped {rep['dropped_paths']} paths too short to cut")
    if not res.paths:
        warnings.append(f"patch {job.name!r}: no paths were generated")
    return warnings


def step_measures(paths, VN: np.ndarray, F: np.ndarray, normals: list | None = None) -> dict:
    """Shortest and longest step (m) between consecutive points, and the largest turn (deg) of the
    normal between them, over paths whose faces are global ids of F: the interpolated vertex
    normal, or per path the given ``normals`` (k, 3) (roughing: its layer's normals)."""
    steps, turns = [], []
    for k, p in enumerate(paths):
        if len(p.points) < 2:
            continue
        steps.append(np.linalg.norm(np.diff(p.points, axis=0), axis=1))
        if normals is not None and normals[k] is not None:
            n = np.asarray(normals[k], dtype=np.float64)
        else:
            n = np.einsum("ij,ijk->ik", p.bary, VN[F[p.face]])
            n /= np.maximum(np.linalg.norm(n, axis=1), 1e-300)[:, None]
        turns.append(np.arctan2(np.linalg.norm(np.cross(n[1:], n[:-1]), axis=1), np.einsum("ij,ij->i", n[1:], n[:-1])))
    if not steps:
        return {"step_min_m": None, "step_max_m": None, "max_normal_turn_deg": None}
    s, t = np.concatenate(steps), np.concatenate(turns)
    return {"step_min_m": float(s.min()), "step_max_m": float(s.max()),
            "max_normal_turn_deg": float(np.degrees(t.max()))}


def assemble(V, F, VN, paths, path_patch, path_offset, path_width, path_normals=None) -> dict:
    """The toolpaths.npz arrays of paths (global faces) in cutting order.

    ``path_normals``: per path its (k, 3) unit normals, or None for the
    target's vertex normals interpolated at its face/bary (every path by default).
    """
    counts = np.array([len(p.points) for p in paths], dtype=np.int64)
    offsets = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
    cat = (lambda xs, shape: np.concatenate(xs) if xs else np.zeros(shape))
    face = cat([p.face for p in paths], (0,)).astype(np.int64)
    bary = cat([p.bary for p in paths], (0, 3)).astype(np.float64)
    n = np.einsum("ij,ijk->ik", bary, VN[F[face]]) if len(face) else np.zeros((0, 3))
    n /= np.maximum(np.linalg.norm(n, axis=1), 1e-300)[:, None]
    if path_normals is not None:
        for k, nk in enumerate(path_normals):
            if nk is not None:
                n[offsets[k]:offsets[k + 1]] = nk
    return {
        "points": cat([p.points for p in paths], (0, 3)).astype(np.float64),
        "face": face, "bary": bary, "normal": n,
        "value": cat([p.value for p in paths], (0,)).astype(np.float64),
        "path_offsets": offsets,
        "path_patch": np.asarray(path_patch, dtype=np.int64),
        "path_offset": np.asarray(path_offset, dtype=np.float64),
        "path_closed": np.array([bool(p.closed) for p in paths], dtype=bool),
        "path_ratio": np.array([p.length / w for p, w in zip(paths, path_width)], dtype=np.float64),
        "vertices": V, "faces": F,
    }
