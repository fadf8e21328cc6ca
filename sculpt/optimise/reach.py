"""What the cell can reach clear, found before the seed: cut points no configuration reaches
(:func:`body_clearance`, :func:`reachable_runs`) and cuts no one configuration carries whole
(:func:`configuration_pieces`, :func:`split_by_configuration`).

The wire loop cuts with its handle along the outward normal (tilted by at most the seed's
``seed_tilt_deg``). On an undercut near the turntable (the underside of the bunny's chest, the
lower side of a Moebius ring) the handle and the wrist behind it then point into the table:
no arm configuration, turntable angle or tilt the optimiser could reach makes that clear, and a
patch holding such points stayed infeasible by 7 cm however long it ran.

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
"""

from __future__ import annotations

import numpy as np

from ..robot.ik import ik_branches
from ..robot.model import inverse_transform
from ..tool import pose_matrices
from .geometry import primitive_distance
from .problem import sphere_clearance_arrays
from .structure import lead_poses, tilt_rotations


def tcp_body(cell, tool) -> tuple[np.ndarray, np.ndarray]:
    """Spheres fixed to the TCP of ``tool``: centres (K, 3) in the tool frame (m), radii (K,)."""
    Pi = inverse_transform(cell.tool_joint_placement[tool.name])
    parts = [tool.handle_spheres()]
    S = cell.collision.link_spheres.get(cell.flange_joint)
    if S is not None:
        parts.append(np.hstack([S[:, :3] @ Pi[:3, :3].T + Pi[:3, 3], S[:, 3:]]))
    parent = int(cell.model.parents[cell.flange_joint])
    S = cell.collision.link_spheres.get(parent)
    if S is not None and parent > 0:
        # the parent link's spheres in the flange joint's frame at that joint's zero angle; the
        # joint turns them about its axis, the flange joint's local z
        M = np.asarray(cell.model.jointPlacements[cell.flange_joint].inverse().homogeneous)
        c = S[:, :3] @ M[:3, :3].T + M[:3, 3]
        rho = np.hypot(c[:, 0], c[:, 1])
        keep = rho < S[:, 3]
        axial = np.column_stack([np.zeros(keep.sum()), np.zeros(keep.sum()), c[keep, 2]])
        parts.append(np.hstack([axial @ Pi[:3, :3].T + Pi[:3, 3], (S[keep, 3] - rho[keep])[:, None]]))
    B = np.vstack(parts)
    return B[:, :3], B[:, 3]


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
        dW = (clay.query(X.reshape(-1, 3), 0.01)[1] if clay is not None else np.full(n * K, np.inf))
        clear_w = (dW - np.tile(radii, n)).reshape(n, K).min(axis=1)
        for a in angles:
            if not obstacles:
                best = np.maximum(best, clear_w)
                continue
            q = np.zeros((1, cell.nq))
            q[0, -1] = a
            W = cell.world_to_workpiece(q)[0]
            Xw = X.reshape(-1, 3) @ W[:3, :3].T + W[:3, 3]
            D = primitive_distance(obstacles, Xw)[0].min(axis=1) - np.tile(radii, n)
            best = np.maximum(best, np.minimum(clear_w, D.reshape(n, K).min(axis=1)))
    return best


def _angles(cell) -> list:
    """Turntable angles the reach tests try: every 45 degrees inside the limits (one, 0, without a table)."""
    if not cell.has_turntable:
        return [0.0]
    lo, hi = cell.lower[-1], cell.upper[-1]
    return [a for a in np.arange(8) * (np.pi / 4) if lo <= a <= hi] or [float(np.clip(0.0, lo, hi))]


def _clearances(cell, tool, clay, jobs: list):
    """Whole-robot clearance (m) of each IK branch for several sets of TCP poses at once (one
    distance query for all): ``jobs`` is a list of (position (n, 3), rotation (n, 3, 3), tilt
    rotation Rt (3, 3), turntable angle). Per job (n, 8) clearances, -inf where the branch does
    not exist, and the configurations (n, 8, nq); None without an analytic IK. Distances past a
    centimetre are not resolved, nor the clearance of a configuration already in contact (only
    the sign against a margin counts here)."""
    sols = [ik_branches(cell, tool, pose_matrices(P, R @ Rt), a) for P, R, Rt, a in jobs]
    if any(x is None for x in sols):
        return None
    Qs = [Q[valid] for Q, valid in sols]
    out = [np.full(valid.shape, -np.inf) for _, valid in sols]
    if sum(len(q) for q in Qs):
        c = np.min(list(sphere_clearance_arrays(cell, tool, clay, np.concatenate(Qs), cutoff=0.01,
                                                floor=0.0).values()), axis=0)
        k = 0
        for C, (_, valid), q in zip(out, sols, Qs):
            C[valid] = c[k:k + len(q)]
            k += len(q)
    return [(C, Q) for C, (Q, _) in zip(out, sols)]


#: rad: the most a joint may turn between two measured poses of a piece on one branch
MAX_BRANCH_STEP_RAD = 1.0
#: a piece on the previous piece's posture is preferred when it gets this fraction as far as the furthest
NEARLY = 0.75
#: measured poses before where a piece fails that are tried for its retract
RETRACT_ROWS = 8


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
    approach poses (:func:`.structure.lead_poses`) is followed along the cut, ``chunk`` measured
    poses at a time (every ``stride``-th pose and the last), until it fails (or a joint turns by
    more than :data:`MAX_BRANCH_STEP_RAD` from one measured pose to the next: near a wrist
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

    def measure(rows, cs):
        return _clearances(cell, tool, clay, [(position[idx[rows]], rotation[idx[rows]], *combos[c]) for c in cs])

    def lead_clear(row_combos, into):
        """(8,) least clearance over the approach (into) or retract poses at each (row, combo)."""
        jobs = []
        for row, c in row_combos:
            P, R = lead_poses(position[idx[row]], rotation[idx[row]], lead[0], lead[1], lead[2], into=into)
            jobs.append((P, R, *combos[c]))
        return [C.min(axis=0) for C, _ in _clearances(cell, tool, clay, jobs)]

    # the common case first: one untilted configuration carries the whole cut out of contact (the
    # optimiser makes up a missing margin: the eye's lids split at the margin lost clay for nothing)
    for c in range(len(_angles(cell))):
        whole = measure(list(range(m)), [c])
        if whole is None:
            return [(0, n, None)], []
        C = whole[0][0]
        ok = np.all(C >= 0.0, axis=0)
        if ok.any():
            br = int(np.flatnonzero(ok)[0])
            return [(0, n, (combos[c][0], combos[c][1], br))], []
    pieces, gone, i = [], [], 0
    while i < m:
        first = measure([i], range(len(combos)))
        start = np.array([C[0] for C, _ in first])                 # (combos, 8)
        limit = margin if (start >= margin).any() else 0.0
        alive = start >= limit
        cs = np.flatnonzero(alive.any(axis=1))
        if len(cs):                                                 # the approach must be clear too
            with_lead = alive.copy()
            for c, lc in zip(cs, lead_clear([(i, c) for c in cs], True)):
                with_lead[c] &= lc >= limit
            alive = with_lead if with_lead.any() else alive         # else the approach is the optimiser's
        if not alive.any():
            gone.append((i, i + 1))
            i += 1
            continue
        reach = np.where(alive, m, 0)                               # row where each fails (m: never)
        last = {c: first[c][1][0] for c in np.flatnonzero(alive.any(axis=1))}   # (8, nq) per combo
        j = i + 1
        while j < m and (reach[alive] == m).any():
            rows = list(range(j, min(m, j + chunk)))
            cs = np.flatnonzero((alive & (reach == m)).any(axis=1))
            for c, (C, Q) in zip(cs, measure(rows, cs)):
                # clear, and no joint turning more than MAX_BRANCH_STEP_RAD between measured poses
                # (a branch that does is no path the seed can follow)
                d = np.diff(np.concatenate([last[c][None], Q]), axis=0)
                step = np.abs((d + np.pi) % (2.0 * np.pi) - np.pi).max(axis=2)
                ok = (C >= limit) & (step <= MAX_BRANCH_STEP_RAD)   # (len(rows), 8); NaN steps fail
                last[c] = Q[-1]
                for br in np.flatnonzero(alive[c] & (reach[c] == m)):
                    bad = np.flatnonzero(~ok[:, br])
                    if len(bad):
                        reach[c, br] = rows[int(bad[0])]
            j = rows[-1] + 1
        # the piece ends at its last pose with a clear retract (among its last RETRACT_ROWS; none:
        # where it fails, and the retract is the optimiser's); of the furthest few, those that get
        # nearly as far as the best prefer the previous piece's shoulder and elbow, then its
        # turntable angle: a reconfiguration between pieces is a long free motion beside the clay
        order = sorted(zip(*np.nonzero(alive)), key=lambda cb: -reach[cb])[:16]
        tail = {cb: range(max(i, int(reach[cb]) - RETRACT_ROWS), int(reach[cb])) for cb in order}
        retract = iter(lead_clear([(r, c) for c, br in order for r in tail[c, br]], False))
        cands = []
        for c, br in order:
            clear = [r for r in tail[c, br] if next(retract)[br] >= limit]
            cands.append((bool(clear), clear[-1] + 1 if clear else int(reach[c, br]), c, int(br)))
        far = max(end for ok_, end, _, _ in cands if ok_ == max(x[0] for x in cands))
        prev = pieces[-1][2] if pieces else None

        def preference(x):
            ok_, end, c, br = x
            same = prev is not None and br >> 1 == prev[2] >> 1
            level = prev is not None and combos[c][1] == prev[1]
            return ok_, end - i >= NEARLY * (far - i), same, level, end

        _, end, c, br = max(cands, key=preference)
        pieces.append((i, end, (combos[c][0], combos[c][1], br)))
        i = end
    # measured rows to cut points: a piece runs up to the next piece's first measured pose
    to_point = lambda k: n if k >= m else int(idx[k])  # noqa: E731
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
            # a cut one configuration carries whole keeps the seed's own choice: measured on the
            # head's back, a hint there traded the previous cut's posture (a short free motion) for
            # a clearer far one, and 30 of 33 cuts ended left out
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


def reachable_runs(paths: list, ok: list, min_points: int = 2) -> tuple[list, list]:
    """Split each path (path index, position (n, 3), rotation (n, 3, 3)) at the points where ``ok``
    (per path, (n,) bool) is False. Returns the runs of at least ``min_points`` reachable points,
    in order, as paths, the dropped points as (path index, first, end) index ranges, and where
    each run starts in its path (list of int)."""
    out, dropped, run_starts = [], [], []
    for (k, P, R), good in zip(paths, ok):
        good = np.asarray(good, bool)
        edges = np.flatnonzero(np.diff(np.concatenate([[0], good.view(np.int8), [0]])))
        starts, ends = edges[::2], edges[1::2]
        keep = [(a, b) for a, b in zip(starts, ends) if b - a >= min_points]
        for a, b in keep:
            out.append((k, P[a:b], R[a:b]))
            run_starts.append(int(a))
        kept = np.zeros(len(good), bool)
        for a, b in keep:
            kept[a:b] = True
        edges = np.flatnonzero(np.diff(np.concatenate([[0], (~kept).view(np.int8), [0]])))
        dropped += [(int(k), int(a), int(b)) for a, b in zip(edges[::2], edges[1::2])]
    return out, dropped, run_starts
