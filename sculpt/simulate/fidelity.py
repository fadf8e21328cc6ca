"""How well the carved clay matches the target, per patch and overall.

All figures are area-weighted over samples of the target surface (centroids
of a regular subdivision of each triangle, spacing at most ``sample``). At a
target point p the carved field c(p) (:meth:`BrickGrid.carved`, negative in
clay) is the signed distance to the carved surface: c < 0 means clay is left
above the target (leftover = -c), c > 0 means the tool cut below it (gouge =
c). The tool field t(p) (least signed distance to the swept region) says
whether the tool ever came near p (touched: t <= touch).

Seams (Section 3.2): where the tool enters or leaves the clay it drags
material, and this shows where entries and exits pile up in one spot. An
entry is a sub-step that removes clay after one that did not (or at the start
of a path), an exit the reverse; they are counted per patch (per cm^2) and as
the largest number within one disc of ``seam_radius`` on the surface.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from ..geometry.surface import SurfaceDistance, face_normals
from ..geometry.grid import BrickGrid
from .sweep import SweepResult


def surface_samples(V: np.ndarray, F: np.ndarray, spacing: float):
    """Area-weighted samples of a triangle mesh.

    Each face is split into k**2 similar triangles (k = ceil(longest edge / spacing))
    and each small triangle gives its centroid.

    Returns
    -------
    P : (S, 3) points, face : (S,) int64 face of each, weight : (S,) area of each (m^2)
    """
    _, area = face_normals(V, F)
    A, Bv, C = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    edge = np.max([np.linalg.norm(Bv - A, axis=1), np.linalg.norm(C - Bv, axis=1),
                   np.linalg.norm(A - C, axis=1)], axis=0)
    k_face = np.maximum(1, np.ceil(edge / spacing)).astype(np.int64)
    P, face, weight = [], [], []
    for k in np.unique(k_face):
        fs = np.flatnonzero(k_face == k)
        i, j = np.meshgrid(np.arange(k), np.arange(k), indexing="ij")
        up = (i + j <= k - 1)
        dn = (i + j <= k - 2)
        b1 = np.concatenate([(i[up] + 1 / 3) / k, (i[dn] + 2 / 3) / k])
        b2 = np.concatenate([(j[up] + 1 / 3) / k, (j[dn] + 2 / 3) / k])
        b0 = 1.0 - b1 - b2
        pts = (b0[None, :, None] * A[fs, None] + b1[None, :, None] * Bv[fs, None] + b2[None, :, None] * C[fs, None])
        P.append(pts.reshape(-1, 3))
        face.append(np.repeat(fs, len(b0)))
        weight.append(np.repeat(area[fs] / (k * k), len(b0)))
    order = np.argsort(np.concatenate(face), kind="stable")
    return np.concatenate(P)[order], np.concatenate(face)[order], np.concatenate(weight)[order]


def weighted_quantile(x: np.ndarray, w: np.ndarray, q: float) -> float:
    """The smallest x with at least fraction q of the total weight at or below it."""
    if len(x) == 0:
        return 0.0
    o = np.argsort(x, kind="stable")
    cw = np.cumsum(w[o])
    return float(x[o][min(np.searchsorted(cw, q * cw[-1]), len(x) - 1)])


def seam_events(result: SweepResult, breaks_at_step: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Tool entries into and exits from the clay.

    Parameters
    ----------
    result : the sweep (removed voxels per sub-step)
    breaks_at_step : (K,) bool, True where sub-step k does not continue sub-step k - 1

    Returns
    -------
    points : (E, 3) TCP position of each event (entry: at the sub-step's start; exit: at its end)
    kind : (E,) int8, +1 entry, -1 exit
    """
    cut = result.removed > 0
    K = len(cut)
    if K == 0:
        return np.zeros((0, 3)), np.zeros(0, dtype=np.int8)
    brk = np.asarray(breaks_at_step, dtype=bool).copy()
    brk[0] = True
    prev = np.r_[False, cut[:-1]] & ~brk
    nxt = np.r_[cut[1:], False] & ~np.r_[brk[1:], True]
    entry = np.flatnonzero(cut & ~prev)
    exit_ = np.flatnonzero(cut & ~nxt)
    pts = np.concatenate([result.steps.start[entry, :3, 3], result.steps.end[exit_, :3, 3]])
    kind = np.concatenate([np.ones(len(entry), np.int8), -np.ones(len(exit_), np.int8)])
    step = np.concatenate([entry, exit_])
    order = np.lexsort((-kind, step))
    return pts[order], kind[order]


def reach_figures(dev: np.ndarray, untouched: np.ndarray, w: np.ndarray, reason: np.ndarray, within: float,
                  reasons: tuple[str, ...]) -> dict:
    """What the reach map says of a set of samples: the target area the cell reaches, how much of
    it lies within ``within`` of the carving, and the untouched area split into what the cell
    cannot reach (by reason) and what it reaches but the tool never came near (a defect of the
    solve, not of the cell).

    Parameters
    ----------
    dev : (S,) deviation (m); untouched : (S,) bool; w : (S,) weights (m^2), total > 0
    reason : (S,) int, the reach map's reason of each sample's face (0: reachable)
    reasons : the reason names, index = reason
    """
    area = float(w.sum())
    reach = reason == 0
    reach_area = float(w[reach].sum())
    by_reason = {name: float(w[untouched & (reason == k)].sum() / area) for k, name in enumerate(reasons) if k > 0}
    return {
        "reachable_fraction": reach_area / area,
        "within_reachable_fraction": float(w[reach & (np.abs(dev) <= within)].sum() / reach_area) if reach_area > 0
        else 0.0,
        "untouched_reachable_fraction": float(w[untouched & reach].sum() / area),
        "untouched_unreachable_fraction": float(w[untouched & ~reach].sum() / area),
        "untouched_by_reason": by_reason,
    }


def untouched_text(o: dict, within_mm: float | None = None, hatched: bool = False) -> str:
    """The untouched area of figures ``o`` in words, split by the reach map where they have one
    (``reach``): what the cell cannot reach (``hatched`` in the preview) and what it reaches but
    the tool never came near; with ``within_mm``, the reachable target's fraction within it."""
    text = f"untouched {100 * o['untouched_fraction']:.1f} %"
    if "reach" not in o:
        return text
    r = o["reach"]
    text += (f" ({100 * r['untouched_unreachable_fraction']:.1f} % unreachable by the cell"
             + (", hatched" if hatched else "")
             + f"; {100 * r['untouched_reachable_fraction']:.1f} % reachable, not carved)")
    if within_mm is not None:
        text += f"; within {within_mm:g} mm on {100 * r['within_reachable_fraction']:.1f} % of the reachable target"
    return text


def _figures(dev, touch, w, within, gouge_at, touch_at, below, n_events, hotspot, reach=None) -> dict:
    """Figures of one set of samples: deviation dev, tool distance touch, weights w (m, m^2);
    ``reach``: (reason per sample, reason names) of a reach map, or None."""
    area = float(w.sum())
    left = np.maximum(-dev, 0.0)
    gouge = np.minimum(np.maximum(dev, 0.0), below)
    if area <= 0:
        return {"area_cm2": 0.0}
    figures = {
        "area_cm2": area * 1e4,
        "within_fraction": float(w[np.abs(dev) <= within].sum() / area),
        "deviation_mean_mm": float(np.sum(w * dev) / area * 1e3),
        "deviation_rms_mm": float(np.sqrt(np.sum(w * dev ** 2) / area) * 1e3),
        "leftover_mean_mm": float(np.sum(w * left) / area * 1e3),
        "leftover_p95_mm": weighted_quantile(left, w, 0.95) * 1e3,
        "leftover_max_mm": float(left.max() * 1e3),
        "gouge_max_mm": float(gouge.max() * 1e3),
        "gouge_clipped": bool(np.any(dev >= below)),
        "gouge_area_cm2": float(w[gouge > gouge_at].sum() * 1e4),
        "untouched_area_cm2": float(w[touch > touch_at].sum() * 1e4),
        "untouched_fraction": float(w[touch > touch_at].sum() / area),
        "seam_events": int(n_events),
        "seam_events_per_cm2": float(n_events / (area * 1e4)),
        "seam_hotspot": int(hotspot),
    }
    if reach is not None:
        figures["reach"] = reach_figures(dev, touch > touch_at, w, reach[0], within, reach[1])
    return figures


def carved_at(grid: BrickGrid, P: np.ndarray, stock_at=None) -> np.ndarray:
    """The carved field (negative in clay, m) at points P (N, 3): max(stock, -tool), with the
    stock from ``stock_at`` (exact) when given, else interpolated in the band."""
    tool = grid.sample(grid.tool, P, empty=grid.clip, solid=grid.clip)
    if stock_at is None:
        return np.maximum(grid.sample(grid.stock, P, empty=grid.fill, solid=-grid.fill), -tool)
    return np.maximum(stock_at(P), -tool)


def fidelity(grid: BrickGrid, target: SurfaceDistance, face_label: np.ndarray, patch_names: list[str],
             result: SweepResult, breaks_at_step: np.ndarray, *, below: float, within: float,
             gouge: float, touch: float, sample: float, seam_radius: float, stock_at=None,
             reach: tuple[np.ndarray, tuple[str, ...]] | None = None, join: np.ndarray | None = None) -> dict:
    """Fidelity figures (lengths in mm, areas in cm^2), overall and per patch.

    Parameters
    ----------
    grid : the carved grid after :func:`~sculpt.simulate.sweep.sweep`
    target : the target mesh (V, F inside)
    face_label : (F,) core patch of each target face (-1: none)
    patch_names : name of each patch id
    result, breaks_at_step : the sweep and its path breaks, for the seam events
    stock_at : callable, points (N, 3) -> exact stock value there (the band stores an
        interpolation of it, within a voxel at sharp edges of the target); default: the band's
    below, within, gouge, touch, sample, seam_radius : thresholds (m), see cell.json ``simulate``
        (:func:`sculpt.simulate.simulation.fidelity_thresholds`)
    reach : (face reason (F,) int, reason names) of a reach map (reason 0: reachable), or None;
        with it every set of figures gets ``reach`` (:func:`reach_figures`)
    join : (F,) bool, the faces a pedestal's stem joins, or None: they are no target, so the
        overall figures leave them out and give their share of the area
        (``pedestal_join_fraction``, ``pedestal_join_area_cm2``) instead

    Returns
    -------
    dict with ``overall`` and ``patches`` (list, one per patch id, with ``name``),
    plus ``samples`` (count) and ``removed_volume_cm3``.
    """
    P, face, w = surface_samples(target.V, target.F, sample)
    dev = carved_at(grid, P, stock_at)
    tch = grid.sample(grid.tool, P, empty=grid.clip, solid=grid.clip)
    label = np.asarray(face_label)[face]
    sample_reason = None if reach is None else np.asarray(reach[0], dtype=np.int64)[face]
    ev_pts, _ = seam_events(result, breaks_at_step)
    if len(ev_pts):
        _, ev_face, _ = target.closest(ev_pts)
        ev_label = np.asarray(face_label)[ev_face]
        tree = cKDTree(ev_pts)
        ev_near = np.asarray(tree.query_ball_point(ev_pts, seam_radius, return_length=True))
    else:
        ev_label = np.zeros(0, dtype=np.int64)
        ev_near = np.zeros(0, dtype=np.int64)
    args = dict(within=within, gouge_at=gouge, touch_at=touch, below=below)
    patches = []
    for pid, name in enumerate(patch_names):
        sel = label == pid
        evs = ev_label == pid
        fig = _figures(dev[sel], tch[sel], w[sel], n_events=int(evs.sum()),
                       hotspot=int(ev_near[evs].max()) if evs.any() else 0,
                       reach=None if reach is None else (sample_reason[sel], tuple(reach[1])), **args)
        patches.append({"name": name, **fig})
    on = np.ones(len(P), bool) if join is None else ~np.asarray(join)[face]
    overall = _figures(dev[on], tch[on], w[on], n_events=len(ev_pts),
                       hotspot=int(ev_near.max()) if len(ev_near) else 0,
                       reach=None if reach is None else (sample_reason[on], tuple(reach[1])), **args)
    if join is not None:
        overall["pedestal_join_area_cm2"] = float(w[~on].sum() * 1e4)
        overall["pedestal_join_fraction"] = float(w[~on].sum() / w.sum()) if w.sum() > 0 else 0.0
    removed = float(result.removed.sum()) * grid.voxel ** 3
    return {"overall": overall, "patches": patches, "samples": int(len(P)), "removed_volume_cm3": removed * 1e6}
