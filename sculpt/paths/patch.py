"""One patch in its own numbering, and the paths a style generates on it.

:class:`PatchMesh` is what every style generator works on: the patch's own
vertices and faces, its boundary loop and cutting points, and the fields
derived from them (harmonic field, boundary distance, normals), computed once
on first use. :class:`PatchPaths` is what a generator returns: resampled
paths in cutting order whose points lie on the patch's faces (face ids local
to the patch), plus measures for the report.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..core.errors import UserError
from ..geometry.surface import vertex_normals
from . import boundary as bnd
from .defaults import DEFAULT_CORNER_TOLERANCE
from .harmonic import HarmonicSolver, boundary_distance
from .laplacian import cotangent_laplacian, submesh
from .trace import face_adjacency


@dataclass
class PatchMesh:
    """One patch in its own numbering.

    V : (n, 3) vertices (m); F : (m, 3) faces; face_ids : (m,) global face ids;
    vertex_ids : (n,) global vertex ids; loop : (k,) boundary loop (local ids),
    walked so that corners c0..c3 follow each other; corners : (4,) positions
    of the cutting points in ``loop``; distribution : the boundary value
    distribution.
    """

    V: np.ndarray
    F: np.ndarray
    face_ids: np.ndarray
    vertex_ids: np.ndarray
    loop: np.ndarray
    corners: np.ndarray
    distribution: dict
    _cache: dict = field(default_factory=dict, repr=False)

    @classmethod
    def from_arrays(cls, V: np.ndarray, F: np.ndarray, face_ids: np.ndarray, loop: np.ndarray | None,
                    corner_points: np.ndarray | None = None, tolerance: float = DEFAULT_CORNER_TOLERANCE,
                    distribution: dict | None = None, field_prefix: str = "",
                    normals: np.ndarray | None = None) -> "PatchMesh":
        """Build from the whole mesh (V, F), the patch's global face ids and its boundary loop (global ids).

        ``corner_points`` (4, 3) in the same frame as V, or None for
        automatic corners (:func:`.boundary.auto_corners`). ``loop`` None
        gives a patch without boundary values (enough for roughing).
        ``normals`` (len(V), 3): vertex normals of the whole mesh to use
        (default: the patch's own). Errors name ``<field_prefix>corners[k]``
        / ``<field_prefix>distribution``.
        """
        distribution = distribution or {"kind": "linear"}
        bnd.check_distribution(distribution, field=f"{field_prefix}distribution")
        face_ids = np.asarray(face_ids, dtype=np.int64)
        Fl, vids = submesh(F, face_ids)
        Vl = np.asarray(V, dtype=np.float64)[vids]
        cache = {} if normals is None else {"vn": np.asarray(normals, dtype=np.float64)[vids]}
        if loop is None:
            return cls(Vl, Fl, face_ids, vids, None, None, distribution, cache)
        loop = np.asarray(loop, dtype=np.int64)
        pos_in = np.searchsorted(vids, loop)
        if np.any(pos_in >= len(vids)) or np.any(vids[np.minimum(pos_in, len(vids) - 1)] != loop):
            raise UserError("boundary loop has vertices outside the patch", field=f"{field_prefix}boundary")
        loop_l = pos_in.astype(np.int64)
        if corner_points is None:
            pos = bnd.auto_corners(Vl, loop_l)
        else:
            pos = bnd.snap_corners(Vl, loop_l, corner_points, tolerance, field=f"{field_prefix}corners")
        loop_l, pos = bnd.orient_corners(loop_l, pos, field=f"{field_prefix}corners")
        return cls(Vl, Fl, face_ids, vids, loop_l, pos, distribution, cache)

    @property
    def corner_vertices(self) -> np.ndarray | None:
        """Global vertex ids (4,) of the cutting points c0..c3 (None without a boundary)."""
        return None if self.loop is None else self.vertex_ids[self.loop[self.corners]]

    @property
    def field(self) -> np.ndarray:
        """The harmonic field z (n,) of eq. (1) with this patch's boundary values."""
        if "field" not in self._cache:
            if self.loop is None:
                raise ValueError("this patch has no boundary loop, hence no harmonic field")
            L = self.laplacian
            zb = bnd.boundary_values(self.V, self.loop, self.corners, self.distribution)
            solver = HarmonicSolver(self.V, self.F, self.loop, L=L)
            self._cache["field"] = solver.solve(solver.values_for(self.loop, zb))
        return self._cache["field"]

    @property
    def laplacian(self):
        if "L" not in self._cache:
            self._cache["L"] = cotangent_laplacian(self.V, self.F)
        return self._cache["L"]

    @property
    def adjacency(self):
        """:func:`.trace.face_adjacency` of the patch's faces."""
        if "adj" not in self._cache:
            self._cache["adj"] = face_adjacency(self.F)
        return self._cache["adj"]

    @property
    def boundary_distance(self) -> np.ndarray:
        """Geodesic distance (n,) (m) from the boundary loop (heat method)."""
        if "dist" not in self._cache:
            self._cache["dist"] = boundary_distance(self.V, self.F, self.loop)
        return self._cache["dist"]

    @property
    def normals(self) -> np.ndarray:
        """Angle-weighted vertex normals (n, 3) of the patch."""
        if "vn" not in self._cache:
            self._cache["vn"] = vertex_normals(self.V, self.F)
        return self._cache["vn"]

    def point_normals(self, face: np.ndarray, bary: np.ndarray) -> np.ndarray:
        """Unit normals (k, 3) interpolated from the vertex normals at surface points."""
        n = np.einsum("ij,ijk->ik", bary, self.normals[self.F[face]])
        return n / np.maximum(np.linalg.norm(n, axis=1), 1e-300)[:, None]


@dataclass
class PatchPaths:
    """Generated paths of one patch.

    paths : resampled paths in cutting order (faces local to the patch)
    offset : (len(paths),) normal offset of each path above the target (m; rough only)
    group : (len(paths),) level / layer index of each path (neighbours for overlap)
    min_overlap : smallest neighbour overlap found (fraction of the width), None if not measured
    ratios : (len(paths),) length / tool width
    layers : rough only, the :class:`.offset.OffsetLayer` of each layer (outermost first)
    path_layer : rough only, (len(paths),) index into ``layers`` of each path
    normals : rough only, per path (k, 3) unit normals of its layer at its points
    target_faces : the paths' ``face`` are faces of the whole target mesh (rough with a
        ``target``), not of the patch
    info : generator-specific counts (levels, layers, centres, ...)
    """

    paths: list
    offset: np.ndarray
    group: np.ndarray
    min_overlap: float | None
    ratios: np.ndarray
    layers: list = field(default_factory=list)
    path_layer: np.ndarray | None = None
    normals: list | None = None
    target_faces: bool = False
    info: dict = field(default_factory=dict)

