"""The contour style: long strokes along lines of equal geodesic distance from the patch boundary (Fig. 22).

The distance is the heat method's (:func:`..harmonic.boundary_distance`);
levels are spaced like isolines, and the overlap is measured from each level
to the one before only (the distance increases inward).
"""

from __future__ import annotations

from ...core.errors import UserError
from ..defaults import DEFAULT_MAX_TURN, DEFAULT_MIN_OVERLAP, DEFAULT_PATH_ORDER, DEFAULT_STEP
from ..levels import field_paths, ordered_levels
from ..patch import PatchMesh, PatchPaths
from .style import StyleInput, style


def contour(patch: PatchMesh, width: float, n_paths=None, spacing=None, min_overlap=DEFAULT_MIN_OVERLAP, step=DEFAULT_STEP,
            path_order=DEFAULT_PATH_ORDER, max_turn=DEFAULT_MAX_TURN) -> PatchPaths:
    """Lines of equal geodesic distance from the boundary (Fig. 22), outermost first."""
    d = patch.boundary_distance
    dmax = float(d.max())
    if dmax <= 0:
        raise UserError("patch has no interior: its boundary distance is zero everywhere", field="style")
    groups, levels, ov, dropped = field_paths(patch.V, patch.F, d, 0.0, dmax, width, n_paths, spacing, min_overlap,
                                              step, normals=(patch.F, patch.normals), max_turn=max_turn,
                                              inward_only=True)
    return ordered_levels(patch, groups, ov, width, path_order,
                          {"levels": len(levels), "max_distance_m": dmax, "dropped_paths": dropped})


@style("contour", warn_coverage=True, warn_overlap=True)
def contour_paths(job: StyleInput) -> PatchPaths:
    return contour(job.patch, job.width, job.n_paths, job.spacing, job.min_overlap, job.step, job.path_order,
                   job.max_turn)
