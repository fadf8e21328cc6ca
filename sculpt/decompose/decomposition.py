"""The whole decomposition: a raw mesh and a design in, the patches (patches.npz) out."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.sparse.csgraph import connected_components

from ..core import log
from ..core.artefacts import ragged
from ..core.errors import UserError
from ..geometry.geodesic import distance_fields
from ..geometry.mesh import apply_transform, clean_mesh
from ..geometry.pedestal import Pedestal, place_model
from ..geometry.surface import SurfaceDistance
from .graph import MeshGraph
from .growth import grow_core_patches, largest_disk_overlap, overlap_patches
from .strokes import Strokes, densify_strokes, group_strokes, no_strokes, snap_strokes

#: name of the single patch when the design has no strokes
WHOLE_MESH = "all"

#: design.json fields that shape the decomposition (recorded in params)
DESIGN_FIELDS = ("units", "scale", "fit_size", "up", "placement", "base_height_mm", "fill_holes_fraction",
                 "overlap_rings", "snap_tolerance_mm", "geodesic")
#: optional design.json fields that shape it (recorded in params where given; absent: none)
OPTIONAL_FIELDS = ("up_tilt_deg", "pedestal")

#: Strokes are sampled every this many mean edge lengths, so (nearly) every face a stroke crosses
#: holds a sample.
SAMPLE_STEP_EDGES = 0.5

#: The hygiene counters of :func:`~sculpt.geometry.mesh.clean_mesh` that report a repair, and how
#: the repair reads.
HYGIENE_REPAIRS = (("duplicate_vertices_merged", "duplicate vertices merged"),
                   ("degenerate_faces_removed", "degenerate faces removed"),
                   ("duplicate_faces_removed", "duplicate faces removed"),
                   ("unreferenced_vertices_removed", "unused vertices removed"),
                   ("holes_filled", "small holes closed"))


@dataclass
class Decomposition:
    """Everything patches.npz holds (arrays in SI units, workpiece frame)."""

    vertices: np.ndarray
    faces: np.ndarray
    mesh_to_workpiece: np.ndarray
    face_label: np.ndarray
    patch_faces: list
    distance: np.ndarray
    boundary: list
    boundary_patch: np.ndarray
    patch_is_disk: np.ndarray
    patch_euler: np.ndarray
    core_is_disk: np.ndarray
    core_euler: np.ndarray
    patch_rings: np.ndarray
    patch_names: list
    hygiene: dict
    strokes: Strokes
    stroke_patch: np.ndarray
    summary: dict = field(default_factory=dict)
    warnings: list = field(default_factory=list)
    pedestal: Pedestal | None = None
    pedestal_join: np.ndarray | None = None    #: (F,) bool: the faces the stem joins (in no patch)


@dataclass
class CorePatches:
    """The strokes and the core patches they grow (steps 1-5)."""

    strokes: Strokes
    stroke_group: np.ndarray    #: (S,) group (patch) of each stroke
    names: list                 #: patch name of each group
    touching: list              #: (s, t) stroke pairs that touch
    distance: np.ndarray        #: (G, V) distance field of each group (m)
    label: np.ndarray           #: (F,) core patch of each face


@dataclass
class PatchShapes:
    """The overlapped patches and their topology (steps 6-7)."""

    faces: list                 #: per patch, its sorted face ids with overlap
    rings: np.ndarray           #: (G,) overlap rings used per patch
    boundary: list = field(default_factory=list)
    boundary_patch: list = field(default_factory=list)
    is_disk: list = field(default_factory=list)
    euler: list = field(default_factory=list)
    core_is_disk: list = field(default_factory=list)
    core_euler: list = field(default_factory=list)


def decompose(V_raw: np.ndarray, F_raw: np.ndarray, design: dict) -> Decomposition:
    """Decompose a raw mesh by the strokes of a design (defaults filled, see sculpt.core.config).

    Parameters
    ----------
    V_raw : (V, 3) vertices in the mesh's own coordinates and ``design['units']``
    F_raw : (F, 3) faces
    design : dict with the fields of :data:`DESIGN_FIELDS` and ``strokes``

    Raises ``UserError`` (field paths into design.json) for stroke points off
    the surface, touching strokes of different names, or faces no stroke reaches.
    """
    T, stem = place_model(V_raw, F_raw, design)
    clean = clean_mesh(apply_transform(T, V_raw), F_raw, hole_fraction=design["fill_holes_fraction"])
    V, F = clean.vertices, clean.faces
    join = stem.join_faces(V, F) if stem is not None else np.zeros(len(F), bool)
    log.debug("decompose: mesh cleaned")
    graph = MeshGraph(V, F)
    log.debug("decompose: mesh graph built")
    h = graph.mean_edge
    log.info(f"mesh: {len(V)} vertices, {len(F)} faces, mean edge {h * 1e3:.3g} mm; hygiene {clean.hygiene}")
    warnings = hygiene_warnings(clean.hygiene)
    strokes_in = design.get("strokes", [])
    core = core_patches(V, F, T, graph, strokes_in, design) if strokes_in else whole_mesh_patch(V, F)
    if stem is not None:
        join = join_islands(graph, core.label, join, core.strokes.face)
    core.label[join] = -1
    warnings += unused_settings_warnings(design, core.names)
    shapes = patch_shapes(graph, core, int(design["overlap_rings"]), warnings, excluded=join)
    log.debug("decompose: topology done")
    summary = {
        "count": len(strokes_in),
        "samples": int(len(core.strokes.points)),
        "sample_step_m": SAMPLE_STEP_EDGES * h,
        "touch_distance_m": h,
        "touching": [list(p) for p in core.touching],
        "groups": [{"patch": core.names[g], "strokes": np.flatnonzero(core.stroke_group == g).tolist()}
                   for g in range(len(core.names))] if strokes_in else [],
    }
    for w in warnings:
        log.warn(w)
    return Decomposition(
        vertices=V, faces=F, mesh_to_workpiece=T, face_label=core.label, patch_faces=shapes.faces,
        distance=core.distance, boundary=shapes.boundary,
        boundary_patch=np.asarray(shapes.boundary_patch, dtype=np.int64),
        patch_is_disk=np.asarray(shapes.is_disk, dtype=bool), patch_euler=np.asarray(shapes.euler, dtype=np.int64),
        core_is_disk=np.asarray(shapes.core_is_disk, dtype=bool),
        core_euler=np.asarray(shapes.core_euler, dtype=np.int64), patch_rings=shapes.rings,
        patch_names=list(core.names), hygiene=clean.hygiene, strokes=core.strokes,
        stroke_patch=core.stroke_group.astype(np.int64), summary=summary, warnings=warnings,
        pedestal=stem, pedestal_join=join if stem is not None else None)


def join_islands(graph: MeshGraph, label: np.ndarray, join: np.ndarray, strokes: np.ndarray) -> np.ndarray:
    """The pedestal's ``join`` (F,) with the islands it cuts off: its faces are chosen one by one
    (by centroid), so its rim is ragged, and a core patch's face may be left joined to the rest of
    its patch through a vertex only. A piece of a core patch outside the join that holds none of
    the patch's stroke faces, is not its largest and is no larger than the join is taken into it."""
    out = join.copy()
    for p in np.unique(label[label >= 0]).tolist():
        core = (label == p) & ~join
        n, piece = graph.pieces(core)
        if n < 2:
            continue
        ids, size = np.unique(piece[core], return_counts=True)
        anchored = set(piece[strokes[label[strokes] == p]].tolist()) | {int(ids[np.argmax(size)])}
        for i, s in zip(ids.tolist(), size.tolist()):
            if i not in anchored and s <= join.sum():
                out |= core & (piece == i)
    return out


def hygiene_warnings(hy: dict) -> list[str]:
    """Log the repairs the mesh cleaning made; the warnings of what it could not repair."""
    fixed = [f"{hy[k]} {what}" for k, what in HYGIENE_REPAIRS if hy[k]]
    if hy.get("faces_turned_outward"):
        fixed.append("faces wound inwards turned outwards")
    if fixed:
        log.progress(f"decompose: mesh hygiene: {', '.join(fixed)}")
    warnings = []
    if hy["non_manifold_edges"]:
        warnings.append(f"mesh has {hy['non_manifold_edges']} non-manifold edges; patches containing them "
                        f"are not disks")
    if hy["inconsistently_oriented_edges"]:
        warnings.append(f"mesh has {hy['inconsistently_oriented_edges']} inconsistently oriented edges")
    return warnings


def core_patches(V: np.ndarray, F: np.ndarray, T: np.ndarray, graph: MeshGraph, strokes_in: list,
                 design: dict) -> CorePatches:
    """Steps 1-5: the strokes snapped, densified and grouped, one distance field per group, and the
    core patch of every face. Refuses a face no stroke reaches."""
    h = graph.mean_edge
    surface = SurfaceDistance(V, F)
    log.debug("decompose: surface tree built")
    raw = [apply_transform(T, np.asarray(s["points"], dtype=np.float64)) for s in strokes_in]
    snapped = snap_strokes(surface, raw, design["snap_tolerance_mm"] * 1e-3)
    strokes = densify_strokes(surface, snapped, SAMPLE_STEP_EDGES * h)
    names = [s.get("patch") for s in strokes_in]
    for i, nm in enumerate(names):
        if nm == "*":
            raise UserError("'*' is reserved for the defaults in 'patches'; name the patch",
                            field=f"strokes[{i}].patch")
    stroke_group, patch_names, touching = group_strokes(names, strokes, h)
    G = len(patch_names)
    sample_group = stroke_group[strokes.stroke_of_sample()]
    log.info(f"decompose: {len(strokes_in)} strokes -> {G} groups; "
                 f"{design['geodesic']} distance fields on {len(V)} vertices")
    sources = [(strokes.face[sample_group == g], strokes.bary[sample_group == g]) for g in range(G)]
    distance = distance_fields(V, F, sources, design["geodesic"])
    log.debug("decompose: distance fields done")
    label = grow_core_patches(F, distance, strokes.face, sample_group, graph.dual)
    log.debug("decompose: core patches grown")
    if np.any(label < 0):
        refuse_unreached(V, F, graph, label)
    return CorePatches(strokes, stroke_group, patch_names, touching, distance, label)


def refuse_unreached(V: np.ndarray, F: np.ndarray, graph: MeshGraph, label: np.ndarray) -> None:
    """The :class:`UserError` for faces no stroke reaches (label -1), naming the mesh component they lie on."""
    lost = np.flatnonzero(label < 0)
    _, comp = connected_components(graph.dual, directed=False)
    c = comp[lost[0]]
    size = int(np.sum(comp == c))
    where = np.round(V[F[lost[0]]].mean(axis=0) * 1e3, 1).tolist()
    raise UserError(f"{len(lost)} faces cannot be reached from any stroke: a mesh component of "
                    f"{size} faces (e.g. near {where} mm in the workpiece frame) has no stroke; "
                    f"add a stroke on it or remove it from the mesh", field="strokes")


def whole_mesh_patch(V: np.ndarray, F: np.ndarray) -> CorePatches:
    """No strokes: the whole mesh is one patch, :data:`WHOLE_MESH` (distance field 0)."""
    log.progress("decompose: no strokes: the whole mesh is one patch 'all'")
    return CorePatches(no_strokes(), np.zeros(0, np.int64), [WHOLE_MESH], [], np.zeros((1, len(V))),
                       np.zeros(len(F), dtype=np.int64))


def unused_settings_warnings(design: dict, patch_names: list) -> list[str]:
    """Warnings for design.json ``patches`` settings and ``patch_order`` entries no stroke grows a patch for."""
    warnings = []
    for key in sorted(design.get("patches", {})):
        if key != "*" and key not in patch_names:
            warnings.append(f"design.json patches.{key}: no stroke grows a patch of that name "
                            f"(patches: {', '.join(patch_names)}); its settings are unused")
    for name in design.get("patch_order", []) or []:
        if name not in patch_names:
            warnings.append(f"design.json patch_order names {name!r}, which no stroke grows "
                            f"(patches: {', '.join(patch_names)})")
    return warnings


def patch_shapes(graph: MeshGraph, core: CorePatches, rings: int, warnings: list,
                 excluded: np.ndarray | None = None) -> PatchShapes:
    """Steps 6-7: every core patch grown by ``rings`` rings of overlap (fewer where that keeps a
    disk core a disk), never onto the ``excluded`` (F,) faces (the pedestal's join), and the
    topology of each; appends what a person should know to ``warnings``."""
    label, names, G = core.label, core.names, len(core.names)
    shapes = PatchShapes(faces=[], rings=np.full(G, rings, dtype=np.int64))
    shapes.faces = overlap_patches(graph, label, G, shapes.rings, protected=core.strokes.face, excluded=excluded)
    log.debug("decompose: overlap grown")
    for p in range(G):
        loops, chi, disk = graph.topology(shapes.faces[p])
        _, cchi, cdisk = graph.topology(np.flatnonzero(label == p))
        if cdisk and not disk:
            # the overlap wraps the patch around a hole of the mesh (or closes it up): use as
            # many rings as keep it a disk; the core itself is one
            r, faces_r, loops_r, chi_r, disk_r = largest_disk_overlap(graph, label == p, rings, core.strokes.face,
                                                                      excluded)
            warnings.append(f"patch {names[p]!r}: {rings} overlap rings would make it a non-disk "
                            f"({len(loops)} boundary loops, Euler characteristic {chi}: it wraps around a "
                            f"hole or closes up); using {r} rings for this patch")
            shapes.faces[p], loops, chi, disk, shapes.rings[p] = faces_r, loops_r, chi_r, disk_r, r
        shapes.boundary.extend(loops)
        shapes.boundary_patch.extend([p] * len(loops))
        shapes.is_disk.append(disk)
        shapes.euler.append(chi)
        shapes.core_is_disk.append(cdisk)
        shapes.core_euler.append(cchi)
        warnings += shape_warnings(graph, label == p, names[p], loops, chi, disk)
    return shapes


def shape_warnings(graph: MeshGraph, core: np.ndarray, name: str, loops: list, chi: int, disk: bool) -> list[str]:
    """Warnings for a patch whose core ``core`` (F,) bool falls apart or whose overlapped set is no disk."""
    warnings = []
    core_pieces, _ = graph.pieces(core)
    if core_pieces > 1:
        warnings.append(f"patch {name!r} falls into {core_pieces} separate pieces: strokes of that "
                        f"name lie apart with other patches between them, or a stroke crosses the mesh "
                        f"only through vertices; draw its strokes so that they touch")
    if not disk:
        if len(loops) == 0:
            hint = "it is a closed surface: add strokes to split it into several patches"
        else:
            hint = "add a stroke that cuts it (across a hole or a handle, or from a hole to the boundary)"
        warnings.append(f"patch {name!r} is not a topological disk ({len(loops)} boundary loops, "
                        f"Euler characteristic {chi}); init-paths needs disks: {hint}")
    return warnings


def arrays_of(d: Decomposition) -> dict[str, np.ndarray]:
    """The arrays of patches.npz (see schemas/patches.v1.schema.json)."""
    pf, pf_off = ragged(d.patch_faces)
    bd, bd_off = ragged(d.boundary) if d.boundary else (np.zeros(0), np.zeros(1, np.int64))
    return {
        "vertices": np.asarray(d.vertices, dtype=np.float64),
        "faces": np.asarray(d.faces, dtype=np.int64),
        "mesh_to_workpiece": np.asarray(d.mesh_to_workpiece, dtype=np.float64),
        "face_label": np.asarray(d.face_label, dtype=np.int64),
        "patch_faces": np.asarray(pf, dtype=np.int64),
        "patch_faces_offsets": pf_off.astype(np.int64),
        "distance": np.asarray(d.distance, dtype=np.float64),
        "boundary": np.asarray(bd, dtype=np.int64),
        "boundary_offsets": np.asarray(bd_off, dtype=np.int64),
        "boundary_patch": np.asarray(d.boundary_patch, dtype=np.int64),
        "patch_is_disk": np.asarray(d.patch_is_disk, dtype=bool),
        "patch_euler": np.asarray(d.patch_euler, dtype=np.int64),
        "core_is_disk": np.asarray(d.core_is_disk, dtype=bool),
        "core_euler": np.asarray(d.core_euler, dtype=np.int64),
        "patch_overlap_rings": np.asarray(d.patch_rings, dtype=np.int64),
        "stroke_points": np.asarray(d.strokes.points, dtype=np.float64),
        "stroke_points_offsets": np.asarray(d.strokes.offsets, dtype=np.int64),
        "stroke_face": np.asarray(d.strokes.face, dtype=np.int64),
        "stroke_patch": np.asarray(d.stroke_patch, dtype=np.int64),
    }
