"""Long paths along the levels of a scalar field, spaced by overlap (isoline, contour and roughing paths).

A style gives a field z on a mesh and its range; :func:`field_paths` chooses
the levels (``n_paths`` even ones, or from a spacing, tightened until the
measured neighbour overlap holds), marches them (:mod:`.isolines`), drops the
chains too short to cut a groove and resamples the rest
(:func:`.isolines.resample`). :func:`ordered_levels` turns the levels into a
:class:`.patch.PatchPaths` in cutting order.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from ..core.trajectory import runs
from .coverage import densify, smallest_overlap
from .defaults import DEFAULT_MAX_TURN
from .isolines import Marcher, Path, levels_even, levels_for_spacing, resample
from .order import order_paths
from .patch import PatchMesh, PatchPaths

#: Isoline, contour and roughing paths shorter than this many tool widths are dropped: too short
#: to cut a groove.
MIN_LENGTH_WIDTHS = 1.5
#: Rounds of tightening the spacing until the measured overlap holds.
SPACING_ROUNDS = 6
#: Each round tightens the spacing by the measured excess and this factor more, so the next round
#: lands below the target instead of on it.
SPACING_SHRINK = 0.98
#: Points per tool width of the densified paths the overlap is measured on (its resolution).
OVERLAP_SAMPLES_PER_WIDTH = 50.0


def _level_paths(V, F, z, levels, step, min_length, normals=None, max_turn=DEFAULT_MAX_TURN):
    """Resampled isolines per level, and how many chains were shorter than ``min_length`` (dropped)."""
    marcher = Marcher(V, F, z)
    groups, dropped = [], 0
    for c in levels:
        curves = marcher.curves(c)
        kept = [cv for cv in curves if cv.length >= min_length]
        dropped += len(curves) - len(kept)
        groups.append([resample(cv, step, normals, max_turn) for cv in kept])
    return groups, dropped


def field_paths(V: np.ndarray, F: np.ndarray, z: np.ndarray, lo: float, hi: float, width: float,
                n_paths: int | None, spacing: float | None, min_overlap: float, step: float,
                min_length: float | None = None, max_rounds: int = SPACING_ROUNDS, normals=None,
                max_turn: float = DEFAULT_MAX_TURN, inward_only: bool = False, keep=None):
    """Isolines of z between lo and hi, with levels from ``n_paths`` or a spacing; ``(groups, levels, overlap, dropped)``.

    With a spacing, the largest allowed gap is ``min(spacing, (1 - min_overlap) * width)``;
    levels come from :func:`.isolines.levels_for_spacing` and, while the
    measured overlap is below ``min_overlap``, the spacing is tightened by
    the measured excess and the levels chosen again (``max_rounds`` times).
    Chains shorter than ``min_length`` (default :data:`MIN_LENGTH_WIDTHS`
    tool widths: too short to cut a groove) are dropped and counted.
    ``normals = (F, VN)`` makes the resampling finer where the normal turns
    faster than ``max_turn`` per step (:func:`.isolines.resample`).
    ``inward_only``: z is a distance increasing inward, the overlap is
    measured from each level to the one before only
    (:func:`.coverage.smallest_overlap`); measured both ways, the ridges of a
    distance field make the tightening run away (431 levels on the head's chin).
    ``keep``: a function of a :class:`.isolines.Path` giving the (k,) bool mask
    of its points that are cut (roughing: above the patch, in the block); the
    overlap is then measured from the kept points of each level to the whole
    paths of its neighbours (:func:`kept_overlap`), so where the cut part
    ends on the surface, paths ending at different places are not taken for
    far apart.
    """
    min_length = MIN_LENGTH_WIDTHS * width if min_length is None else min_length
    if n_paths is not None:
        levels = levels_even(int(n_paths), lo, hi)
        groups, dropped = _level_paths(V, F, z, levels, step, min_length, normals, max_turn)
        ov = _overlap(groups, width, inward_only, keep)
        return groups, levels, ov, dropped
    gap = (1.0 - min_overlap) * width
    s = gap if spacing is None else min(spacing, gap)
    target = s
    for _ in range(max_rounds):
        levels = levels_for_spacing(V, F, z, s, lo, hi)
        groups, dropped = _level_paths(V, F, z, levels, step, min_length, normals, max_turn)
        ov = _overlap(groups, width, inward_only, keep)
        measured = (1.0 - ov) * width if ov is not None else 0.0
        if ov is None or measured <= target * (1 + 1e-9):
            break
        s *= SPACING_SHRINK * target / measured
    return groups, levels, ov, dropped


def _overlap(groups, width, inward_only, keep):
    if keep is None:
        return smallest_overlap([[p.points for p in g] for g in groups if g], width, inward_only=inward_only)[0]
    return kept_overlap(groups, width, keep)


def kept_overlap(groups: list[list[Path]], width: float, keep, resolution: float | None = None) -> float | None:
    """Smallest overlap ``1 - gap / width`` of slicing levels, measured from their kept points.

    ``keep(path)`` -> (k,) bool: the points of a path that are cut. ``gap`` is
    the largest, over the kept points of every non-empty level, of the
    distance to the nearer of the two neighbouring levels (whole paths,
    densified to ``resolution``). Every cut point then has a path within the
    gap on one side. (Not on both: a slicing field has local extrema on a
    curved layer, where a level closes into a small loop round a bump and the
    next level beyond has no points nearby; measured both ways that gap is as
    large as the bump, and tightening the spacing only adds loops round it.)
    None when fewer than two levels are non-empty or none has kept points.
    """
    res = resolution or width / OVERLAP_SAMPLES_PER_WIDTH
    full = [g for g in groups if g]
    if len(full) < 2:
        return None
    trees = [cKDTree(densify([p.points for p in g], res)) for g in full]
    gap = None
    for k, g in enumerate(full):
        kept = [p.points[a:b] for p in g for a, b in runs(keep(p))]
        if not kept:
            continue
        P = densify(kept, res)
        d = np.full(len(P), np.inf)
        for j in (k - 1, k + 1):
            if 0 <= j < len(full):
                d = np.minimum(d, trees[j].query(P)[0])
        gap = float(d.max()) if gap is None else max(gap, float(d.max()))
    return None if gap is None else 1.0 - gap / width


def ordered_levels(patch: PatchMesh, groups: list[list[Path]], overlap: float | None, width: float,
                   path_order: str, info: dict) -> PatchPaths:
    """The paths of ``groups`` (one list per level) in cutting order (:func:`.order.order_paths`),
    each path's group its level index."""
    paths, group = [], []
    for k, g in enumerate(groups):
        paths += g
        group += [k] * len(g)
    normals = [patch.point_normals(p.face, p.bary) for p in paths]
    paths = order_paths(paths, normals, path_order)
    ratios = np.array([p.length / width for p in paths])
    return PatchPaths(paths, np.zeros(len(paths)), np.array(group, dtype=np.int64), overlap, ratios, info=info)
