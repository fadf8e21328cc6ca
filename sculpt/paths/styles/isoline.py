"""The isoline style: isolines of the harmonic field of eq. (1) (Section 4.3).

The field comes from the patch's boundary values (:mod:`..boundary`,
:mod:`..harmonic`); ``n_paths`` even levels, or levels from a spacing with at
least ``min_overlap`` of the tool width between neighbours (measured and
tightened until it holds, :func:`..levels.field_paths`).
"""

from __future__ import annotations

from ..defaults import DEFAULT_MAX_TURN, DEFAULT_MIN_OVERLAP, DEFAULT_PATH_ORDER, DEFAULT_STEP
from ..levels import field_paths, ordered_levels
from ..patch import PatchMesh, PatchPaths
from .style import StyleInput, style


def isoline(patch: PatchMesh, width: float, n_paths=None, spacing=None, min_overlap=DEFAULT_MIN_OVERLAP, step=DEFAULT_STEP,
            path_order=DEFAULT_PATH_ORDER, max_turn=DEFAULT_MAX_TURN) -> PatchPaths:
    """Isolines of the harmonic field (Section 4.3), in level order, directed per ``path_order``."""
    z = patch.field
    groups, levels, ov, dropped = field_paths(patch.V, patch.F, z, 0.0, 1.0, width, n_paths, spacing, min_overlap,
                                              step, normals=(patch.F, patch.normals), max_turn=max_turn)
    return ordered_levels(patch, groups, ov, width, path_order, {"levels": len(levels), "dropped_paths": dropped})


@style("isoline", warn_coverage=True, warn_overlap=True)
def isoline_paths(job: StyleInput) -> PatchPaths:
    return isoline(job.patch, job.width, job.n_paths, job.spacing, job.min_overlap, job.step, job.path_order,
                   job.max_turn)
