"""All patches of a job: settings in, one set of toolpath arrays and a report out.

:func:`init_paths` takes the decomposition as plain arrays (the contents of
patches.npz), the resolved settings of every patch (design.json's
``$defs.patch``, defaults filled, lengths in mm as there) and the tool of
every patch, runs the patch's style generator (:mod:`.styles`), and gathers
the paths in cutting order with their global faces, barycentric
coordinates and normals, plus per-patch measures (coverage, overlap,
ratios) and warnings. Bad input raises :class:`~sculpt.core.errors.UserError`
naming ``patches.<name>.<field>`` before anything is computed.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..core import log
from ..core.errors import UserError
from ..geometry.surface import SurfaceDistance, vertex_normals
from . import styles as st
from .boundary import check_distribution
from .coverage import coverage

COVERAGE_WARN = 0.99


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


def apply_transform(T: np.ndarray, P) -> np.ndarray:
    """Points (k, 3) mapped by a 4x4 homogeneous transform."""
    P = np.asarray(P, dtype=np.float64).reshape(-1, 3)
    return P @ T[:3, :3].T + T[:3, 3]


def check_settings(job: PatchJob) -> None:
    """Refuse settings that cannot make paths (before any work)."""
    s, pre = job.settings, job.field_prefix
    if not (np.isfinite(job.tool_width) and job.tool_width > 0):
        raise UserError(f"tool {job.tool_name!r} has no usable width ({job.tool_width!r})", field=f"{pre}tool")
    check_distribution(s.get("distribution", {"kind": "linear"}), field=f"{pre}distribution")
    kind = s.get("style", {}).get("kind", "isoline")
    if kind not in st.KINDS:
        raise UserError(f"unknown style {kind!r}", field=f"{pre}style.kind")
    corners = s.get("corners")
    if corners is not None and (len(corners) != 4 or np.asarray(corners, dtype=float).shape != (4, 3)):
        raise UserError("expected four [x, y, z] cutting points", field=f"{pre}corners")


def init_paths(V: np.ndarray, F: np.ndarray, face_label: np.ndarray, patch_faces: list[np.ndarray],
               loops: list[list[np.ndarray]], is_disk: np.ndarray, mesh_to_workpiece: np.ndarray,
               jobs: list[PatchJob], coverage_samples: int = 20000) -> dict:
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
    for job in jobs:
        check_settings(job)
        kind = job.settings.get("style", {}).get("kind", "isoline")
        if kind != "rough" and not is_disk[job.patch_id]:
            raise UserError(
                f"patch {job.name!r} is not a topological disk ({len(loops[job.patch_id])} boundary loops); "
                f"the {kind} style needs one (draw strokes that split it, or use style rough)",
                field=job.field_prefix.rstrip("."))
    VN = vertex_normals(V, F)
    lo, hi = V.min(axis=0), V.max(axis=0)
    out_paths, out_patch, out_offset, out_normals = [], [], [], []
    target = None      # distance queries to the target, built for the first roughing patch
    reports, warnings = {}, []
    styles, tools, corners = [None] * n_patches, [None] * n_patches, [None] * n_patches
    for job in jobs:
        s, pre, w = job.settings, job.field_prefix, job.tool_width
        style = dict(s.get("style") or {"kind": "isoline"})
        kind = style["kind"]
        faces = np.asarray(patch_faces[job.patch_id], dtype=np.int64)
        log.progress(f"init-paths: patch {job.name!r}: {kind} on {len(faces)} faces")
        loop = None
        cp = None
        if kind != "rough":
            loop = loops[job.patch_id][0]
            if s.get("corners") is not None:
                cp = apply_transform(mesh_to_workpiece, s["corners"])
        patch = st.PatchMesh.from_arrays(V, F, faces, loop, cp, s.get("corner_tolerance_mm", 10.0) * 1e-3,
                                         s.get("distribution"), field_prefix=pre, normals=VN)
        step = s.get("step_mm", 3.0) * 1e-3
        spacing = None if s.get("spacing_mm") is None else s["spacing_mm"] * 1e-3
        min_ov = float(s.get("min_overlap", 0.3))
        order = s.get("path_order", "zigzag")
        turn = np.radians(s.get("max_normal_turn_deg", st.MAX_TURN_DEG))
        if kind == "isoline":
            res = st.isoline(patch, w, s.get("n_paths"), spacing, min_ov, step, order, turn)
        elif kind == "contour":
            res = st.contour(patch, w, s.get("n_paths"), spacing, min_ov, step, order, turn)
        elif kind in ("stipple", "short-stroke"):
            sp = style.get("spacing_mm")
            radius = (1.0 - min_ov) * w if sp is None else sp * 1e-3
            center = style.get("center")
            center = None if center is None else apply_transform(mesh_to_workpiece, center)[0]
            if kind == "stipple":
                res = st.strokes(patch, w, style.get("ratio", 1.0), radius, style.get("direction", "random"),
                                 style.get("align", "field"), center, style.get("seed", 0), step, turn)
            else:
                res = st.strokes(patch, w, style.get("ratio", 2.0), radius, "aligned",
                                 style.get("alignment", "field"), center, style.get("seed", 0), step, turn)
        else:
            stock = style.get("stock_mm", 10.0) * 1e-3
            layer = None if style.get("layer_mm") is None else style["layer_mm"] * 1e-3
            # the clay block: the target's bounding box grown by the stock, except below (it stands on z_min)
            blo = lo - np.array([stock, stock, 0.0])
            bhi = hi + stock
            if target is None:
                target = SurfaceDistance(V, F)
            res = st.rough(patch, w, job.tool_depth, blo, bhi, stock, layer, style.get("direction_deg", 0.0),
                           spacing, min_ov, step, order, turn, target=target)
        # to global faces (roughing paths' faces are already the target's)
        if not res.target_faces:
            for p in res.paths:
                p.face = patch.face_ids[p.face]
        out_paths += res.paths
        out_patch += [job.patch_id] * len(res.paths)
        out_offset += list(res.offset)
        out_normals += res.normals if res.normals is not None else [None] * len(res.paths)
        # measures
        core = np.flatnonzero(face_label == job.patch_id)
        core = core if len(core) else faces
        if kind == "rough":
            # coverage of the stock layer (the innermost one) above the core faces
            Vc, Fc, li_stock = rough_stock_surface(res, core)
            polys = [p.points for p, li in zip(res.paths, res.path_layer) if li == li_stock]
        else:
            Vc, Fc = V, F[core]
            polys = [p.points for p in res.paths]
        cov = coverage(Vc, Fc, polys, 0.5 * w, n_samples=coverage_samples, seed=job.patch_id)
        ratios = res.ratios
        rep = {
            "patch_id": job.patch_id, "style": kind, "tool": job.tool_name, "tool_width_m": w,
            "n_paths": len(res.paths), "n_points": int(sum(len(p.points) for p in res.paths)),
            "total_length_m": float(sum(p.length for p in res.paths)),
            "ratio": {"min": float(ratios.min()) if len(ratios) else None,
                      "max": float(ratios.max()) if len(ratios) else None,
                      "mean": float(ratios.mean()) if len(ratios) else None},
            "coverage": cov, "min_overlap": res.min_overlap, "faces": int(len(faces)),
            "dropped_paths": int(res.info.get("dropped_paths", 0)),
            **step_measures(res.paths, VN, F, res.normals),
        }
        if "levels" in res.info:
            rep["levels"] = int(res.info["levels"])
        if "layers" in res.info:
            rep["layers"] = int(res.info["layers"])
        if patch.loop is not None:
            rep["corners"] = patch.corner_vertices.tolist()
            rep["corners_auto"] = s.get("corners") is None
            rep["boundary_vertices"] = int(len(patch.loop))
            corners[job.patch_id] = patch.corner_vertices.tolist()
        reports[job.name] = rep
        if kind in ("isoline", "contour") and cov < COVERAGE_WARN:
            warnings.append(f"patch {job.name!r}: coverage {100 * cov:.1f} % is below {100 * COVERAGE_WARN:.0f} % "
                            f"(area farther than half a tool width from every path)")
        if kind in ("isoline", "contour", "rough") and res.min_overlap is not None and res.min_overlap < min_ov - 1e-9:
            warnings.append(f"patch {job.name!r}: smallest overlap of neighbouring paths is "
                            f"{100 * res.min_overlap:.1f} % of the tool width, below min_overlap {100 * min_ov:.0f} %")
        if rep["dropped_paths"]:
            log.info(f"patch {job.name!r}: dropped {rep['dropped_paths']} paths too short to cut")
        if not res.paths:
            warnings.append(f"patch {job.name!r}: no paths were generated")
        styles[job.patch_id] = style
        tools[job.patch_id] = {"name": job.tool_name, "width_m": w, "depth_m": job.tool_depth}
        log.info(f"patch {job.name!r}: {rep['n_paths']} paths, {rep['n_points']} points, "
                 f"coverage {cov:.4f}, min overlap {res.min_overlap}")
    for msg in warnings:
        log.warn(msg)
    return {"arrays": assemble(V, F, VN, out_paths, out_patch, out_offset,
                               [reports[j.name]["tool_width_m"] for j in jobs for _ in range(reports[j.name]["n_paths"])],
                               out_normals),
            "patches": reports, "warnings": warnings, "styles": styles, "tools": tools, "corners": corners}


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


def rough_stock_surface(res, core: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
    """The stock layer (offset ``stock_m``) of a roughing result above the faces ``core`` (global
    target faces) and in the clay block: its vertices, the triangles whose three vertices' closest
    target points lie on them, and its index in ``res.layers`` (-1 and no triangles when it has none)."""
    for li, L in enumerate(res.layers):
        if abs(L.offset - res.info["stock_m"]) <= 1e-12:
            on_core = np.isin(L.foot_face, core) & L.core     # (L.core: in the clay block)
            return L.V, L.F[np.all(on_core[L.F], axis=1)], li
    return np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64), -1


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
