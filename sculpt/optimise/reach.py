"""What the cell can reach clear, found before the seed: cut points no configuration reaches
(:func:`body_clearance`, :func:`reachable_runs`) and cuts no one configuration carries whole
(:func:`configuration_pieces`, :func:`split_by_configuration`).

The wire loop cuts with its handle along the outward normal (tilted by at most the seed's
``seed_tilt_deg``). On an undercut near the turntable (the underside of the bunny's chest, the
lower side of a Moebius ring) the handle and the wrist behind it then point into the table:
no arm configuration, turntable angle or tilt the optimiser could reach makes that clear, and a
patch holding such points stays infeasible by centimetres however long it runs.

What moves rigidly with the TCP is known without the arm's joints: the handle, the last link
(its spheres in the flange joint's frame) and, since the last joint turns about the flange's own
axis, the part of the link before it that lies on that axis (each of its spheres whose centre is
a distance rho < r from the axis holds, whatever the joint's angle, a ball of radius r - rho about
the axis point nearest it). If those spheres meet an obstacle or the workpiece at every turntable
angle (45 degree steps) and every seed tilt, so will the whole robot: the point is unreachable
and :func:`reachable_runs` drops it, splitting its path where it lay. The test is a necessary
condition for a clear pose, never a sufficient one: the optimiser still decides the rest.

The seed then needs one IK branch, turntable angle and tilt per cut. Where none carries a whole
cut clear, the whole robot is measured along it for every such configuration (the UR's eight
analytic branches) and the cut is covered by pieces that one carries each.

The step of a patch solve after the layout's resampling (:mod:`.layout`) and before the seed
(:mod:`.seed`), which takes the pieces' configurations as hints.
"""

from __future__ import annotations

import numpy as np

from ..core.trajectory import runs
from ..robot.clearance import sphere_clearance_arrays, tcp_body
from ..robot.ik import ik_branches_many
from ..robot.primitives import primitive_distance
from ..robot.tool import pose_matrices
from .layout import lead_poses, tilt_rotations
from .seed import TABLE_TRY_ANGLES, TABLE_TRY_STEP_RAD
from .turns import MAX_BRANCH_STEP_RAD

#: the analytic IK branches of a UR arm (shoulder, elbow and wrist each one of two ways):
#: :func:`..robot.ik.ik_branches` gives them in this many columns
N_BRANCHES = 8
#: m: distances past this are not resolved by the reach tests: only their sign against the
#: clearance margin (a few millimetres) counts
RESOLVED_M = 0.01


def body_clearance(cell, tool, clay, position: np.ndarray, rotation: np.ndarray, tilt_deg) -> np.ndarray:
    """Best clearance (m) over turntable angles and tilts of the TCP body (:func:`tcp_body`) at
    TCP poses (position (n, 3), rotation (n, 3, 3), workpiece frame): (n,), the least distance of
    its spheres to the obstacles and the workpiece W for the best angle and tilt."""
    n = len(position)
    centres, radii = tcp_body(cell, tool)
    K = len(radii)
    obstacles = [ob for ob in cell.collision.obstacles if cell.flange_joint not in ob.exclude_links]
    angles = _angles(cell)
    best = np.full(n, -np.inf)
    for Rt in tilt_rotations(tilt_deg):
        X = np.einsum("nij,kj->nki", rotation @ Rt, centres) + position[:, None]       # (n, K, 3)
        dW = (clay.query(X.reshape(-1, 3), RESOLVED_M)[1] if clay is not None else np.full(n * K, np.inf))
        clear_w = (dW - np.tile(radii, n)).reshape(n, K).min(axis=1)
        for a in angles:
            if not obstacles:
                best = np.maximum(best, clear_w)
                continue
            # min(clear_w, obstacles) <= clear_w: only the points whose best is below clear_w
            # can gain (the others keep theirs exactly)
            live = np.flatnonzero(~(best >= clear_w))
            if not len(live):
                break
            q = np.zeros((1, cell.nq))
            q[0, -1] = a
            W = cell.world_to_workpiece(q)[0]
            # (the product on all points, as one BLAS call of that shape rounds it)
            Xw = (X.reshape(-1, 3) @ W[:3, :3].T + W[:3, 3]).reshape(n, K, 3)[live]
            D = primitive_distance(obstacles, Xw.reshape(-1, 3), gradient=False)[0].min(axis=1) \
                - np.tile(radii, len(live))
            best[live] = np.maximum(best[live], np.minimum(clear_w[live], D.reshape(len(live), K).min(axis=1)))
    return best


def _angles(cell) -> list:
    """Turntable angles the reach tests try: every 45 degrees inside the limits (one, 0, without a table)."""
    if not cell.has_turntable:
        return [0.0]
    lo, hi = cell.lower[-1], cell.upper[-1]
    every = np.arange(TABLE_TRY_ANGLES) * TABLE_TRY_STEP_RAD
    return [a for a in every if lo <= a <= hi] or [float(np.clip(0.0, lo, hi))]


def _branches(cell, tool, jobs: list):
    """The IK branches of several sets of TCP poses in one analytic IK pass: ``jobs`` is a list of
    (position (n, 3), rotation (n, 3, 3), tilt rotation Rt (3, 3), turntable angle). Per job
    q (n, N_BRANCHES, nq) and valid (n, N_BRANCHES); None without an analytic IK."""
    if not jobs:
        return []
    return ik_branches_many(cell, tool, [(pose_matrices(P, R @ Rt), a) for P, R, Rt, a in jobs])


def _least_clearances(cell, tool, clay, Qs: list) -> list:
    """Per array of Qs (k, nq) the whole robot's clearance (k,) (m; one distance query for all, each
    configuration's value its own). Distances past RESOLVED_M are not resolved, nor the clearance
    of a configuration already in contact (only the sign against a margin counts here)."""
    sizes = [len(q) for q in Qs]
    if not sum(sizes):
        return [np.zeros(0) for _ in Qs]
    c = np.min(list(sphere_clearance_arrays(cell, tool, clay, np.concatenate(Qs), cutoff=RESOLVED_M,
                                            floor=0.0).values()), axis=0)
    return np.split(c, np.cumsum(sizes)[:-1])


class _Measures:
    """What :func:`configuration_pieces` measured, by pose and configuration: per (row, combo) of
    a cut pose, and per (row, combo, into) of its approach (into) or retract poses, the IK
    branches and, per branch, the whole robot's clearance (the least over the lead poses), NaN
    where not measured yet and -inf where the branch does not exist (at one of the poses).

    Every pose's branches and every configuration's clearance are its own, whatever is solved or
    measured with it: measured on demand, only the branches asked for and once, they are what
    measuring every branch of every pose at once would give them."""

    def __init__(self, cell, tool, clay, position, rotation, idx, combos, lead):
        self.cell, self.tool, self.clay = cell, tool, clay
        self.position, self.rotation, self.idx, self.combos, self.lead = position, rotation, idx, combos, lead
        self.store = {}

    def solve(self, keys) -> bool:
        """IK of the keys' poses not solved yet, in one pass (the cut poses of a combo as one job);
        False without an analytic IK."""
        todo = [k for k in dict.fromkeys(keys) if k not in self.store]
        if not todo:
            return True
        cut = {}
        for k in todo:
            if len(k) == 2:
                cut.setdefault(k[1], []).append(k[0])
        jobs, owners = [], []
        for c, rows in cut.items():
            sel = self.idx[rows]
            jobs.append((self.position[sel], self.rotation[sel], *self.combos[c]))
            owners.append([(r, c) for r in rows])
        for k in todo:
            if len(k) == 3:
                row, c, into = k
                P, R = lead_poses(self.position[self.idx[row]], self.rotation[self.idx[row]], *self.lead, into=into)
                jobs.append((P, R, *self.combos[c]))
                owners.append(k)
        sols = _branches(self.cell, self.tool, jobs)
        if sols is None:
            return False
        for own, (Q, valid) in zip(owners, sols):
            if isinstance(own, list):           # cut poses: one row each
                for j, key in enumerate(own):
                    C = np.where(valid[j], np.nan, -np.inf)
                    self.store[key] = (Q[j], valid[j], C)
            else:                               # the lead poses of one cut pose
                C = np.where(valid.all(axis=0), np.nan, -np.inf)
                self.store[own] = (Q, valid, C)
        return True

    def measure(self, wants) -> bool:
        """Measure, for each (key, branch mask (8,) bool) of ``wants``, the masked branches not
        measured yet (one distance query for all); False without an analytic IK."""
        wants = list(wants)
        if not self.solve([k for k, _ in wants]):
            return False
        todo = {}
        for k, mask in wants:
            C = self.store[k][2]
            todo[k] = todo.get(k, np.zeros(N_BRANCHES, bool)) | (np.asarray(mask, bool) & np.isnan(C))
        items, Qs = [], []
        for k, b in todo.items():
            Q = self.store[k][0]
            for br in np.flatnonzero(b):
                items.append((k, int(br)))
                Qs.append(Q[br][None] if len(k) == 2 else Q[:, br])
        for (k, br), c in zip(items, _least_clearances(self.cell, self.tool, self.clay, Qs)):
            self.store[k][2][br] = c[0] if len(k) == 2 else c.min()
        return True

    def C(self, key) -> np.ndarray:
        return self.store[key][2]

    def Q(self, key) -> np.ndarray:
        return self.store[key][0]


#: a piece on the previous piece's posture is preferred when it gets this fraction as far as the furthest
NEARLY = 0.75
#: measured poses before where a piece fails that are tried for its retract
RETRACT_ROWS = 8
#: the configurations that get furthest whose retracts are measured to pick a piece (more rarely win)
PIECE_CANDIDATES = 16
#: rows of the first untilted measurements of a whole cut; each next batch doubles (most
#: configurations fail early, so measuring every row at once would be wasted)
FIRST_ROWS = 4


def _one(br: int) -> np.ndarray:
    """(N_BRANCHES,) bool: only branch ``br``."""
    mask = np.zeros(N_BRANCHES, bool)
    mask[br] = True
    return mask


def configuration_pieces(cell, tool, clay, position: np.ndarray, rotation: np.ndarray, params: dict,
                         stride: int = 2, chunk: int = 16, min_points: int = 2):
    """Split a cut into pieces that one configuration each carries clear.

    The seed holds one IK branch, turntable angle and tilt through a cut (the table turns
    between cuts). A long loop round a convex part (the isolines round a chin) may have no such
    configuration: whatever is chosen, the arm meets the table or folds onto itself somewhere
    along it, by centimetres the optimiser cannot remove. Here every turntable angle (45 degree
    steps), seed tilt (``seed_tilt_deg``) and branch (:func:`..robot.ik.ik_branches`) that is
    clear (the whole robot's spheres against the obstacles, the workpiece W and each other, by
    ``clearance_margin_m``, or by 0 where nothing has the margin) at a piece's start and at its
    approach poses (:func:`.layout.lead_poses`) is followed along the cut, ``chunk`` measured
    poses at a time (every ``stride``-th pose and the last), until it fails (or a joint turns by
    more than :data:`.turns.MAX_BRANCH_STEP_RAD` from one measured pose to the next: near a wrist
    singularity a branch swings round); the one whose last pose with a clear retract comes
    latest makes the piece (or one on the previous piece's shoulder and elbow, then table angle,
    that gets :data:`NEARLY` as far), and the next piece starts after that pose. A cut that one
    untilted configuration carries whole out of contact (clearance >= 0, the margin left to the
    optimiser) stays whole, measured once per turntable angle tried, no more.

    position (n, 3), rotation (n, 3, 3): TCP poses in the workpiece frame. Returns the pieces
    [(first, end, hint)], hint = (tilt rotation (3, 3), turntable angle, branch index) for the
    seed, and the ranges [(first, end)] left out: poses no configuration carries
    clear and pieces shorter than ``min_points``. One piece with hint None when the arm has no
    analytic IK.
    """
    n = len(position)
    if n == 0:
        return [], []
    margin = float(params["clearance_margin_m"])
    idx = np.unique(np.concatenate([np.arange(0, n, max(1, int(stride))), [n - 1]]))
    m = len(idx)
    combos = [(Rt, a) for Rt in tilt_rotations(params["seed_tilt_deg"]) for a in _angles(cell)]
    lead = (int(params["inter_points"]), params["inter_lift_m"], params["inter_lead_m"])
    # each pose's branches and clearances measured once, and only those a decision reads
    ms = _Measures(cell, tool, clay, position, rotation, idx, combos, lead)
    if not ms.solve([(0, 0)]):
        return [(0, n, None)], []
    whole = _whole_cut(ms, m, combos, len(_angles(cell)))
    if whole is not None:
        return [(0, n, whole)], []
    pieces, gone, i = [], [], 0
    while i < m:
        alive, limit = _clear_starts(ms, i, len(combos), margin)
        if not alive.any():
            gone.append((i, i + 1))
            i += 1
            continue
        reach = _follow(ms, i, alive, m, chunk, limit)
        end, c, br = _pick(_piece_ends(ms, i, alive, reach, limit), i, pieces[-1][2] if pieces else None, combos)
        pieces.append((i, end, (combos[c][0], combos[c][1], br)))
        i = end
    return _row_pieces_to_points(pieces, gone, idx, n, min_points)


def _whole_cut(ms, m: int, combos: list, n_angles: int):
    """The hint (tilt, table angle, branch) of the first untilted configuration that carries the
    whole cut (all its ``m`` measured rows) out of contact, or None. The common case, tried first:
    the optimiser makes up a missing margin, and splitting a cut at the margin would leave clay
    uncut for nothing."""
    every = np.ones(N_BRANCHES, bool)
    for c in range(n_angles):
        keys = [(r, c) for r in range(m)]
        ms.solve(keys[:1])
        # the first branch that exists and is clear at every measured pose: the ones still in
        # the running solved and measured on the next rows, 4, 8, 16, ... at a time (most fail early)
        ok, r0, size = every, 0, FIRST_ROWS
        while ok.any() and r0 < m:
            rows = keys[r0:r0 + size]
            ms.solve(rows)
            ok = ok & np.all([ms.store[k][1] for k in rows], axis=0)
            ms.measure([(k, ok) for k in rows])
            ok = ok & np.all([ms.C(k) >= 0.0 for k in rows], axis=0)
            r0, size = r0 + len(rows), 2 * size
        if ok.any():
            return combos[c][0], combos[c][1], int(np.flatnonzero(ok)[0])
    return None


def _clear_starts(ms, i: int, n_combos: int, margin: float):
    """Which (combo, branch) may start a piece at measured row ``i``: alive (n_combos, N_BRANCHES)
    bool, clear by ``limit`` at the row and at its approach poses (where any is; else the approach
    is the optimiser's), and ``limit``: ``margin`` where any configuration has it there, else 0."""
    keys = [(i, c) for c in range(n_combos)]
    ms.measure([(k, np.ones(N_BRANCHES, bool)) for k in keys])
    start = np.array([ms.C(k) for k in keys])                  # (combos, 8)
    limit = margin if (start >= margin).any() else 0.0
    alive = start >= limit
    cs = np.flatnonzero(alive.any(axis=1))
    if len(cs):                                                 # the approach must be clear too
        with_lead = alive.copy()
        ms.measure([((i, c, True), alive[c]) for c in cs])     # (the branches alive there)
        for c in cs:
            with_lead[c] &= ms.C((i, c, True)) >= limit
        alive = with_lead if with_lead.any() else alive         # else the approach is the optimiser's
    return alive, limit


def _follow(ms, i: int, alive: np.ndarray, m: int, chunk: int, limit: float) -> np.ndarray:
    """(combos, N_BRANCHES) the measured row where each configuration ``alive`` at row ``i`` first
    fails (not clear by ``limit``, or a joint step over MAX_BRANCH_STEP_RAD), ``m`` where it never
    does, 0 for those not alive: followed ``chunk`` rows at a time while any is still going."""
    reach = np.where(alive, m, 0)
    last = {c: ms.Q((i, c)) for c in np.flatnonzero(alive.any(axis=1))}   # (8, nq) per combo
    j = i + 1
    while j < m and (reach[alive] == m).any():
        rows = list(range(j, min(m, j + chunk)))
        cs = np.flatnonzero((alive & (reach == m)).any(axis=1))
        ms.solve([(r, c) for c in cs for r in rows])
        got, wants = {}, []
        for c in cs:
            Q = np.array([ms.Q((r, c)) for r in rows])
            # clear, and no joint turning more than MAX_BRANCH_STEP_RAD between measured poses
            # (a branch that does is no path the seed can follow)
            d = np.diff(np.concatenate([last[c][None], Q]), axis=0)
            step = np.abs((d + np.pi) % (2.0 * np.pi) - np.pi).max(axis=2)
            fine = step <= MAX_BRANCH_STEP_RAD                  # (len(rows), 8); NaN steps fail
            got[c] = (Q, fine)
            # a branch still going fails at its first too large step whatever its clearance
            # there: measured up to it
            live = alive[c] & (reach[c] == m)
            upto = np.where(fine.all(axis=0), len(rows), np.argmin(fine, axis=0))
            wants += [((r, c), live & (k < upto)) for k, r in enumerate(rows)]
        ms.measure(wants)
        for c in cs:
            Q, fine = got[c]
            C = np.array([ms.C((r, c)) for r in rows])
            ok = (C >= limit) & fine                            # NaN: not measured, never read
            last[c] = Q[-1]
            for br in np.flatnonzero(alive[c] & (reach[c] == m)):
                bad = np.flatnonzero(~ok[:, br])
                if len(bad):
                    reach[c, br] = rows[int(bad[0])]
        j = rows[-1] + 1
    return reach


def _piece_ends(ms, i: int, alive: np.ndarray, reach: np.ndarray, limit: float) -> list:
    """Candidate pieces from row ``i``: per configuration among the PIECE_CANDIDATES that get
    furthest, (retract clear, end row, combo, branch): the piece ends after its last row with a
    retract clear by ``limit`` among its last RETRACT_ROWS (retract clear), or where it fails
    (none clear: the retract is the optimiser's)."""
    order = sorted(zip(*np.nonzero(alive)), key=lambda cb: -reach[cb])[:PIECE_CANDIDATES]
    tail = {cb: range(max(i, int(reach[cb]) - RETRACT_ROWS), int(reach[cb])) for cb in order}
    # (each one's last row with a clear retract: its tail measured from the end back, all
    # candidates' next rows at once, until one is clear)
    pending, found = {cb: list(tail[cb]) for cb in order if len(tail[cb])}, {}
    while pending:
        ms.measure([((rows[-1], c, False), _one(br)) for (c, br), rows in pending.items()])
        later = {}
        for (c, br), rows in pending.items():
            if ms.C((rows[-1], c, False))[br] >= limit:
                found[c, br] = rows[-1]
            elif len(rows) > 1:
                later[c, br] = rows[:-1]
        pending = later
    cands = []
    for c, br in order:
        r = found.get((c, br))
        cands.append((r is not None, r + 1 if r is not None else int(reach[c, br]), c, int(br)))
    return cands


def _pick(cands: list, i: int, prev, combos: list) -> tuple[int, int, int]:
    """(end row, combo, branch) of the piece from row ``i``: of the candidates (:func:`_piece_ends`)
    with the best retract, those that get NEARLY as far as the furthest prefer the previous
    piece's (hint ``prev``, or None) shoulder and elbow, then its turntable angle: a
    reconfiguration between pieces is a long free motion beside the clay."""
    far = max(end for ok_, end, _, _ in cands if ok_ == max(x[0] for x in cands))

    def preference(x):
        ok_, end, c, br = x
        same = prev is not None and br >> 1 == prev[2] >> 1
        level = prev is not None and combos[c][1] == prev[1]
        return ok_, end - i >= NEARLY * (far - i), same, level, end

    _, end, c, br = max(cands, key=preference)
    return end, c, br


def _row_pieces_to_points(pieces: list, gone: list, idx: np.ndarray, n: int, min_points: int):
    """Pieces and left-out ranges of measured rows (``idx`` (m,) their cut points) as cut point
    ranges: a piece runs up to the next piece's first measured pose; pieces shorter than
    ``min_points`` are left out too. Returns ([(first, end, hint)], merged [(first, end)])."""
    m = len(idx)

    def to_point(k):
        return n if k >= m else int(idx[k])

    out, left = [], [(to_point(a), to_point(b)) for a, b in gone]
    for a, b, hint in pieces:
        first_, end = to_point(a), to_point(b)
        if end - first_ >= min_points:
            out.append((first_, end, hint))
        else:
            left.append((first_, end))
    return out, _merged(left)


def _merged(ranges: list) -> list:
    """Sorted (first, end) ranges with touching ones joined."""
    out = []
    for a, b in sorted(ranges):
        if out and a <= out[-1][1]:
            out[-1] = (out[-1][0], max(b, out[-1][1]))
        else:
            out.append((a, b))
    return out


def split_by_configuration(cell, tool, clay, paths: list, run_starts: list, params: dict):
    """:func:`configuration_pieces` over a patch's runs (path index, position, rotation), each
    starting at ``run_starts`` in its path. Returns the pieces as runs, their starts in their
    paths, the seed hint of each (None for a run left whole), and the cut points left out as
    (path index, first, end)."""
    out, starts, hints, left = [], [], [], []
    for (k, P, R), s0 in zip(paths, run_starts):
        pieces, gone = configuration_pieces(cell, tool, clay, P, R, params)
        for a, b, hint in pieces:
            out.append((k, P[a:b], R[a:b]))
            starts.append(s0 + a)
            # a cut one configuration carries whole keeps the seed's own choice: a hint there would
            # trade the previous cut's posture (a short free motion) for a clearer far one, whose
            # long free motions leave cuts out
            hints.append(hint if len(pieces) > 1 else None)
        left += [(int(k), int(s0 + a), int(s0 + b)) for a, b in gone]
    return out, starts, hints, left


def split_paths(runs: list, run_starts: list) -> list:
    """The paths that became more than one run: [{path, pieces, starts}] (the report's
    ``split_paths``; starts are each run's first point in its path), in path order."""
    starts: dict = {}
    for (k, _, _), s0 in zip(runs, run_starts):
        starts.setdefault(int(k), []).append(int(s0))
    return [{"path": k, "pieces": len(v), "starts": v} for k, v in sorted(starts.items()) if len(v) > 1]


def clean_runs(good: np.ndarray, min_points: int) -> tuple[list, list]:
    """The runs of True in ``good`` (n,) bool of at least ``min_points``, and the ranges left
    out (the False points and the shorter runs), each as [first, end) index ranges in order."""
    keep = [(a, b) for a, b in runs(good) if b - a >= min_points]
    kept = np.zeros(len(good), bool)
    for a, b in keep:
        kept[a:b] = True
    return keep, runs(~kept)


def reachable_runs(paths: list, ok: list, min_points: int = 2) -> tuple[list, list]:
    """Split each path (path index, position (n, 3), rotation (n, 3, 3)) at the points where ``ok``
    (per path, (n,) bool) is False. Returns the runs of at least ``min_points`` reachable points,
    in order, as paths, the dropped points as (path index, first, end) index ranges, and where
    each run starts in its path (list of int)."""
    out, dropped, run_starts = [], [], []
    for (k, P, R), good in zip(paths, ok):
        keep, left = clean_runs(good, min_points)
        for a, b in keep:
            out.append((k, P[a:b], R[a:b]))
            run_starts.append(a)
        dropped += [(int(k), a, b) for a, b in left]
    return out, dropped, run_starts
