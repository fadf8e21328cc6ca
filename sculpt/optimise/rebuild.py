"""What the penalties could not fix: the trajectory rebuilt around its failing points.

:func:`split_failing_cuts` cuts a cut that fails on some of its own points in the pieces that do
not; :func:`rebuild` then leaves out the cuts that keep no clean piece and plans the failing
free runs again (and the runs across left-out cuts), keeping every other configuration.
"""

from __future__ import annotations

import numpy as np

from ..robot.tool import pose_matrices
from . import free_motion
from .hard import any_failing, failing_points
from .reach import clean_runs
from ..core.trajectory import CUT, FREE, INTER
from .layout import lead_poses
from .seed import assemble
from .turns import continuous, short_turns

#: dropped_cuts' name for a cut left out because the planner found no clear free run to it
NO_CLEAR_RUN = "free_run_clearance"
#: a planned run this far below the clearance it replaces (m) is no clearer (round-off)
CLEARER_TOL = 1e-9


def failing_cut_points(segment: np.ndarray, bad: np.ndarray) -> np.ndarray:
    """The cut points of one run (its inter + cut + inter points: ``segment`` (n,), ``bad`` (n,)
    bool, the points where a hard figure fails) to leave out: (m,) bool over its m cut points.

    A failing cut point goes, and so does the point after it: a between-point row counts at its
    interval's start, and a piece must not keep both ends of a failing interval. A failing approach
    takes the first cut point with it (the piece then starts one point on, with an approach of its
    own), a failing retract the last."""
    cut = np.flatnonzero(segment == CUT)
    m = bad[cut]
    drop = m | np.concatenate([[False], m[:-1]])
    if len(cut):
        drop[0] |= bool(bad[:cut[0]].any())
        drop[-1] |= bool(bad[cut[-1] + 1:].any())
    return drop


def _lead_configurations(cell, tool, q, q_end, P_new, R_new, backwards: bool):
    """Configurations of a new approach (``backwards``: solved from the piece's first point
    outward) or retract at poses (P_new, R_new), by IK from the cut end's q_end on its table angle."""
    order = slice(None, None, -1) if backwards else slice(None)
    kw = {"turntable": float(q_end[-1])} if cell.has_turntable else {}
    q_new, ok = cell.ik(tool, pose_matrices(P_new[order], R_new[order]), q_seed=q_end, **kw)
    q_new = continuous(cell, np.asarray(q_new, dtype=float), q_end)
    q_new[~np.asarray(ok, bool)] = q_end          # unreached: the optimiser moves it from there
    return q_new[order]


def _piece_run(cell, tool, q, layout, k, a, b, cut, i0, i1, bad, params):
    """The run of the piece of cut points cut[i0:i1] of the run (a, b) of path k: its own approach
    and retract where they are the cut's and did not fail, else new ones along the cut's travel.
    Returns (run as :func:`.seed.assemble` takes it, origin (n,) of its points in q, -1 new)."""
    n_inter = int(params["inter_points"])
    lift, lead = params["inter_lift_m"], params["inter_lead_m"]
    P_cut, R_cut = layout.ref_position[cut[i0:i1]], layout.ref_rotation[cut[i0:i1]]
    # leads go on along the cut's travel; the seed may have half-turned the frames against it
    ahead = lead if float(R_cut[0][:, 0] @ (P_cut[-1] - P_cut[0])) >= 0.0 else -lead
    parts = []
    if i0 == 0 and not bad[a:cut[0]].any():
        parts.append((np.arange(a, cut[0]), None, None))
    else:
        parts.append((np.full(n_inter, -1), *lead_poses(P_cut[0], R_cut[0], n_inter, lift, ahead, into=True)))
    parts.append((cut[i0:i1], None, None))
    if i1 == len(cut) and not bad[cut[-1] + 1:b].any():
        parts.append((np.arange(cut[-1] + 1, b), None, None))
    else:
        parts.append((np.full(n_inter, -1), *lead_poses(P_cut[-1], R_cut[-1], n_inter, lift, ahead, into=False)))
    qs, Ps, Rs, segs = [], [], [], []
    for j, (where, P_new, R_new) in enumerate(parts):
        if P_new is None:
            qs.append(q[where]), Ps.append(layout.ref_position[where])
            Rs.append(layout.ref_rotation[where]), segs.append(layout.segment[where])
            continue
        q_end = q[cut[i0]] if j == 0 else q[cut[i1 - 1]]
        qs.append(_lead_configurations(cell, tool, q, q_end, P_new, R_new, backwards=j == 0))
        Ps.append(P_new), Rs.append(R_new), segs.append(np.full(n_inter, INTER))
    idx = np.concatenate([p[0] for p in parts])
    return (k, np.concatenate(qs), np.concatenate(segs).astype(np.int8), np.full(len(idx), k), np.concatenate(Ps),
            np.concatenate(Rs)), idx


def _split_cut(cell, tool, q, layout, c, bad, masks, cut_path, params, min_points):
    """Cut c of the layout as [(run, origin, (path, first, end))] (itself whole where it does not
    fail or keeps no clean piece of ``min_points``), and [((path, first, end), figure names)] of
    the cut points it leaves out."""
    k, a, b = layout.cuts[c]
    seg = layout.segment[a:b]
    whole = [((k, q[a:b], seg, layout.cut_id[a:b], layout.ref_position[a:b], layout.ref_rotation[a:b]),
              np.arange(a, b), cut_path)]
    if not bad[a:b].any():
        return whole, []
    pieces, dropped = clean_runs(~failing_cut_points(seg, bad[a:b]), min_points)
    if not pieces:                    # nothing clean enough is left: the rebuild leaves it out
        return whole, []
    cut = np.flatnonzero(seg == CUT) + a
    path, first, _ = cut_path
    names = sorted(name for name, m in masks.items() if m[a:b].any())
    out = [(*_piece_run(cell, tool, q, layout, k, a, b, cut, i0, i1, bad, params), (path, first + i0, first + i1))
           for i0, i1 in pieces]
    return out, [((path, first + i, first + j), names) for i, j in dropped]


def _old_free_runs(q, layout, origins, split_after):
    """The free runs of the split trajectory: the old ones where both their ends are old (with
    their points' origins), None (planned) where two pieces of a cut meet or a piece got a new
    approach or retract."""
    ends, starts = (list(x) for x in zip(*free_motion.free_gaps(layout)))
    keep_free, gap_origin, g_old = [], [], 0
    for r in range(len(origins) + 1):
        if r > 0 and split_after[r - 1]:
            keep_free.append(None), gap_origin.append(None)
            continue
        g = g_old
        g_old += 1
        if (r > 0 and origins[r - 1][-1] < 0) or (r < len(origins) and origins[r][0] < 0):
            keep_free.append(None), gap_origin.append(None)
            continue
        keep_free.append((q[ends[g]:starts[g]], layout.stop[ends[g]:starts[g]]))
        gap_origin.append(np.arange(ends[g], starts[g]))
    return keep_free, gap_origin


def split_failing_cuts(cell, tool, q: np.ndarray, layout, masks: dict, cut_paths: list, params: dict,
                       clearance, min_points: int = 2):
    """Each cut that fails on some of its points (``masks``: figure name -> (T,) bool, as
    :func:`.hard.failing_points` gives them) but keeps pieces of at least ``min_points`` clean cut
    points (:func:`failing_cut_points`), cut in those pieces instead of being left out whole: a wrist
    that swings through its singularity between two cut points, or a sweep that dips into the
    target over a few steps, costs those steps, not the cut.

    The pieces keep their points' configurations; a piece end that was not a cut end gets a new
    approach or retract (:func:`.layout.lead_poses`, its configurations by IK from the end's, on
    its turntable angle), and the free run between two pieces is planned (:func:`.free_motion.
    plan` with ``clearance``). The other cuts and the free runs between them keep their points.

    cut_paths : per cut of ``layout``, (path index, first, end) of its cut points in the path.
    Returns None when no cut splits, else (q' (T', nq), layout', masks' (the masks on the points
    of q' that came from q, False on the new ones), cut_paths', [((path, first, end), figure
    names)] of the cut points left out).
    """
    bad = any_failing(masks, layout.T)
    runs, origins, paths_out, left, split_after = [], [], [], [], []
    for c in range(len(layout.cuts)):
        pieces, dropped = _split_cut(cell, tool, q, layout, c, bad, masks, cut_paths[c], params, min_points)
        for run, origin, path in pieces:
            runs.append(run), origins.append(origin), paths_out.append(path)
        split_after += [True] * (len(pieces) - 1) + [False]     # the gap after the last piece is the cut's own
        left += dropped
    if not left:
        return None
    keep_free, gap_origin = _old_free_runs(q, layout, origins, split_after)
    q_new, lay_new = assemble(cell, tool, runs, q[0], params, clearance, keep_free)
    origin = np.full(lay_new.T, -1)
    origin[0], origin[-1] = 0, layout.T - 1
    for r, (_, a, b) in enumerate(lay_new.cuts):
        origin[a:b] = origins[r]
    for (e, s), o in zip(free_motion.free_gaps(lay_new), gap_origin):
        if o is not None:
            origin[e:s] = o
    masks_new = {name: np.where(origin >= 0, m[np.maximum(origin, 0)], False) for name, m in masks.items()}
    return q_new, lay_new, masks_new, paths_out, left


def _turned(cell, x, t):
    """Configurations x with the table turned on by t (rad)."""
    x = np.array(x, dtype=float)
    if cell.has_turntable:
        x[..., -1] += t
    return x


def _turn_of(turn: dict, c: int) -> float:
    """The table's turn (rad) of cut c: none for the rest poses' ends (c = -1, c = n)."""
    return turn[c] if c in turn else 0.0


class _FreeRuns:
    """The free runs of a rebuild: which to plan again, the bridges across left-out cuts, and the
    cuts left out because no clear run leads to them. Free gap g lies before cut g (g = n: after
    the last), its points strictly between the runs."""

    def __init__(self, cell, tool, q, layout, masks, clearance, params, gone):
        self.cell, self.tool, self.q, self.layout, self.masks = cell, tool, q, layout, masks
        self.clearance, self.params, self.gone = clearance, params, gone
        self.n = len(layout.cuts)
        self.ends, self.starts = (list(x) for x in zip(*free_motion.free_gaps(layout)))
        self.out = {c for c, _ in gone}

    def _plan(self, q_from, q_to):
        """A planned run from q_from to q_to, and whether it is no clearer than the straight one."""
        base = min(0.0, float(self.clearance(np.stack([q_from, q_to]))))
        way = free_motion.plan(self.cell, self.tool, q_from, q_to, self.q[0], self.clearance, self.params)
        return way, way[1] < base - CLEARER_TOL

    def replan_failing(self, bad):
        """Plan again the failing free runs between two kept cuts; where the planner finds no clear
        way either, the cut the run leads to (the last cut, for the run to the rest pose) is left out
        (and the run from the cut before to the one after is planned as a bridge instead)."""
        ends, starts, n = self.ends, self.starts, self.n
        self.replan = [bool(bad[ends[g]:starts[g]].any()) for g in range(n + 1)]
        self.plans = {}
        for g in range(n + 1):
            if not self.replan[g] or (g - 1) in self.out or g in self.out:
                continue
            self.plans[g], blocked = self._plan(self.q[ends[g] - 1], self.q[starts[g]])
            if blocked:
                c = g if g < n else n - 1
                self.gone.append((c, sorted(k for k, m in self.masks.items() if m[ends[g]:starts[g]].any())))
                self.out.add(c)

    def _bridge_once(self):
        """Plan the runs across left-out cuts (and those whose ends turned apart) not planned yet;
        the first that finds no clear way leaves out the cut it leads to (the last kept cut, for
        the run to the rest pose). Returns that cut, or None."""
        cell, q, n = self.cell, self.q, self.n
        kept, prev = [c for c in range(n) if c not in self.out], -1
        # the table turns the short way round between the kept cuts: a kept cut may take its angle a
        # whole turn on, and a run whose two ends do not move by the same turn is planned like a bridge
        self.turn = dict(zip(kept, short_turns(cell, [q[a:b] for c, (_, a, b) in enumerate(self.layout.cuts)
                                                      if c not in self.out],
                                               q[0], self.params["joint_limit_margin_rad"])))
        for c in kept + [n]:
            key = (prev, c, _turn_of(self.turn, prev), _turn_of(self.turn, c))
            if (c != prev + 1 or key[2] != key[3]) and key not in self.bridges:
                q_from, q_to = _turned(cell, q[self.ends[prev + 1] - 1], key[2]), _turned(cell, q[self.starts[c]], key[3])
                self.bridges[key], blocked = self._plan(q_from, q_to)
                drop = c if c < n else prev       # (-1: rest to rest, nothing to leave out)
                if blocked and drop >= 0:
                    # named by what failed on the free points it bridges, else by the planner's verdict
                    span = slice(self.ends[prev + 1] - 1, self.starts[c] + 1)
                    free_pts = self.layout.segment[span] == FREE
                    self.gone.append((drop, sorted(k for k, m in self.masks.items() if (m[span] & free_pts).any())
                                      or [NO_CLEAR_RUN]))
                    self.out.add(drop)
                    return drop
            prev = c
        return None

    def bridge(self):
        """Bridge the left-out cuts until every bridge finds a clear way (or every cut is out)."""
        self.bridges = {}
        while len(self.out) < self.n and self._bridge_once() is not None:
            pass

    def kept_runs(self, kept):
        """The free runs of the rebuilt trajectory, before each kept cut and after the last: a
        bridge, the old run (turned with its cuts), or the planned one unless that is no clearer."""
        cell, q, layout, turn = self.cell, self.q, self.layout, self.turn
        ends, starts = self.ends, self.starts
        keep_free, prev = [], -1
        for c in kept + [self.n]:
            t = _turn_of(turn, c)
            if c != prev + 1 or _turn_of(turn, prev) != t:     # a bridge, or a run whose ends turned apart
                way, _, stop = self.bridges[prev, c, _turn_of(turn, prev), t]
                run, at = free_motion.points(cell, self.tool, way, self.params, stop)
                keep_free.append((run, np.arange(len(run)) == (-1 if at is None else at)))
            elif not self.replan[c]:
                keep_free.append((_turned(cell, q[ends[c]:starts[c]], t), layout.stop[ends[c]:starts[c]]))
            else:
                old = q[ends[c]:starts[c]]
                way, clear, stop = self.plans[c]
                was = float(self.clearance(np.vstack([q[ends[c] - 1][None], old, q[starts[c]][None]])))
                if clear >= min(0.0, was):
                    run, at = free_motion.points(cell, self.tool, way, self.params, stop)
                    keep_free.append((_turned(cell, run, t), np.arange(len(run)) == (-1 if at is None else at)))
                else:
                    keep_free.append((_turned(cell, old, t), layout.stop[ends[c]:starts[c]]))
            prev = c
        return keep_free


def rebuild(cell, tool, q: np.ndarray, layout, fig, params: dict, clearance, cut_paths: list):
    """The trajectory q (T, nq) with the cuts that fail on some of their own points cut in the
    pieces that do not (:func:`split_failing_cuts`), without the cuts that keep no such piece, and
    with the free runs that fail (or whose neighbours changed) planned again (:func:`.seed.
    assemble`); the other points keep their configurations. A failing free run for which the
    planner finds no clear way either takes the cut it leads to out too, and so does a run
    planned across left-out cuts (a bridge) that finds none.

    cut_paths : per cut, (path index, first, end) of its cut points in its path.
    Returns (q', layout', cut_paths' of its cuts, [((path, first, end), names of the failing
    figures)] of the cut points left out), or None when nothing would change or every cut fails."""
    masks = failing_points(fig, params)
    split = split_failing_cuts(cell, tool, q, layout, masks, cut_paths, params, clearance)
    left = []
    if split is not None:
        q, layout, masks, cut_paths, left = split
    n = len(layout.cuts)
    gone = [(c, names) for c, (_, a, b) in enumerate(layout.cuts)
            if (names := sorted(k for k, m in masks.items() if m[a:b].any()))]
    if len(gone) == n:
        return None
    free = _FreeRuns(cell, tool, q, layout, masks, clearance, params, gone)
    free.replan_failing(any_failing(masks, layout.T))
    free.bridge()
    gone.sort()
    if len(free.out) == n:
        return None
    kept = [c for c in range(n) if c not in free.out]
    if not free.out and not any(free.replan) and not any(free.turn.values()) and split is None:
        return None
    keep_free = free.kept_runs(kept)
    runs = [(k, _turned(cell, q[a:b], free.turn[c]), layout.segment[a:b], layout.cut_id[a:b], layout.ref_position[a:b],
             layout.ref_rotation[a:b]) for c, (k, a, b) in enumerate(layout.cuts) if c not in free.out]
    q_new, lay_new = assemble(cell, tool, runs, q[0], params, clearance, keep_free)
    left = sorted(left + [(tuple(cut_paths[c]), names) for c, names in gone])
    return q_new, lay_new, [cut_paths[c] for c in kept], left
