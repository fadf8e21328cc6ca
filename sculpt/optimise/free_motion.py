"""Seeds of the free motions between cuts (Fig. 12): short hops over the clay, not detours.

A free run joins the end of one cut's retract to the start of the next cut's approach (or a
rest pose). Newton later moves its points, but it can only untangle what the seed nearly gets
right, and every free point costs as much per iteration as a cut point. So the seed picks,
among a few candidate joint-space polylines, the shortest whose densely checked clearance is
non-negative:

1. the straight joint-space line;
2. *hops*: lift the tool along its incline axis (out of the clay at a retract end, by
   construction of the inter poses) by ``h`` in ``free_lift_m``, move in a joint-space line to
   the lifted start of the next approach, descend. The lifted poses come from the cell's IK
   on the same branch and turntable angle (least travel from the end they lift);
3. through the rest pose (long, but the rest pose is clear by definition), straight or, for
   runs round the model, lifted out of the clay by the largest lift first.

If none is clear, a bidirectional rapidly-exploring random tree (RRT-connect, Kuffner and LaValle
2000) searches joint space between the two ends (:func:`connect`), its path shortened greedily;
only if that finds nothing either is the candidate with the largest least clearance kept, and the
optimiser has to finish the job. (On the head's left cheek 8 of its 98 free runs had no clear
candidate, the next cut mostly on another IK branch or turntable angle: a reconfiguration of
several radians beside the clay that no lift or rest detour clears; the search clears 6.) Each segment then gets as many points (its end corner included; the whole
run at least ``free_points_min``) as the largest step of the arm's three positioning joints
(``free_step_rad``) and the tool's travel relative to the workpiece (0.7
``free_tool_step_max_m``, at three wire points, so wrist and turntable turns count by what
they move the tool) need.
"""

from __future__ import annotations

import numpy as np

#: joint-space samples per segment for the clearance check of a candidate
CHECK_SAMPLES = 17


def lifted(cell, tool, q: np.ndarray, lift_m: float):
    """The joint vector (nq,) that lifts the TCP at q by ``lift_m`` along its incline axis (tool z),
    on q's branch and turntable angle; None when the IK cannot reach it."""
    from .structure import continuous

    pose = cell.tool_poses(q[None], tool)[0]
    up = pose.copy()
    up[:3, 3] = pose[:3, 3] + lift_m * pose[:3, 2]
    kw = {"turntable": float(q[-1])} if cell.has_turntable else {}
    res = cell.ik(tool, up[None], q_seed=q, **kw)
    q_up, ok = res
    if not bool(np.asarray(ok).all()):
        return None
    q_up = continuous(cell, np.asarray(q_up, float), q)[0]
    if np.abs(q_up - q).max() > 1.0:          # the IK jumped to another branch: not a lift
        return None
    return q_up


def _dense(waypoints: list) -> np.ndarray:
    """CHECK_SAMPLES configurations per segment along a polyline of joint vectors (ends included)."""
    s = np.linspace(0.0, 1.0, CHECK_SAMPLES)[:, None]
    return np.concatenate([a + s * (b - a) for a, b in zip(waypoints[:-1], waypoints[1:])])


def candidates(cell, tool, q_from: np.ndarray, q_to: np.ndarray, rest: np.ndarray, lifts):
    """Candidate polylines (lists of joint vectors, q_from first, q_to last), shortest first; a
    generator, so that the lifts' IK runs only when the candidates before them were not clear."""
    yield [q_from, q_to]
    at_rest = (np.allclose(q_from, rest), np.allclose(q_to, rest))
    ups = []
    for h in lifts:
        a = q_from if at_rest[0] else lifted(cell, tool, q_from, h)
        b = q_to if at_rest[1] else lifted(cell, tool, q_to, h)
        if a is None or b is None:
            continue
        ups.append((a, b))
        yield [w for w, same in ((q_from, False), (a, at_rest[0]), (b, at_rest[1]), (q_to, False)) if not same]
    if not any(at_rest):
        yield [q_from, rest, q_to]
        # round the model: out along the incline, through the rest pose above it, back in
        for a, b in ups[-1:]:
            yield [q_from, a, rest, b, q_to]


def plan(cell, tool, q_from: np.ndarray, q_to: np.ndarray, rest: np.ndarray, clearance, params: dict):
    """Waypoints (list of (nq,) joint vectors, q_from first and q_to last) of one free run.

    clearance(q (N, nq)) -> least clearance over the configurations minus the margin it must
    keep (>= 0: clear). Returns (waypoints, its clearance).
    """
    # a run cannot be clearer than its ends (an approach start may itself sit inside a margin):
    # a candidate that gets no worse than them counts as clear
    base = min(0.0, float(clearance(np.stack([q_from, q_to]))))
    best = None
    for way in candidates(cell, tool, q_from, q_to, rest, params["free_lift_m"]):
        c = float(clearance(_dense(way)))
        if c >= base - 1e-9:
            return way, c
        if best is None or c > best[1]:
            best = (way, c)
    rounds = int(params["free_search_rounds"])
    if rounds > 0:
        def clear_edges(A, B):
            return edge_clearances(clearance, A, B, EDGE_STEP_RAD) >= base - 1e-9

        # the box the search samples: the ends' span widened by a radian per arm joint, the
        # turntable between its two ends (turning it farther only moves the clay past the tool)
        lo = np.minimum(q_from, q_to) - 1.0
        hi = np.maximum(q_from, q_to) + 1.0
        if cell.has_turntable:
            lo[-1], hi[-1] = min(q_from[-1], q_to[-1]), max(q_from[-1], q_to[-1])
        lo, hi = np.maximum(lo, cell.lower), np.minimum(hi, cell.upper)
        # seeded by the ends themselves: the same run gets the same path
        rng = np.random.default_rng(np.frombuffer(np.concatenate([q_from, q_to]).tobytes(), np.uint32))
        way = connect(q_from, q_to, clear_edges, lo, hi, rng, rounds=rounds)
        if way is not None:
            return way, float(clearance(_dense(way)))
    return best


#: largest joint step (rad) between the configurations checked along an edge of the search
EDGE_STEP_RAD = 0.05


def edge_clearances(clearance, A: np.ndarray, B: np.ndarray, step: float) -> np.ndarray:
    """Least clearance along each joint-space segment A[i] -> B[i] (m,), sampled at most ``step``
    rad apart (ends included), all segments in one call of ``clearance`` per segment's samples."""
    n = np.maximum(2, np.ceil(np.abs(B - A).max(axis=1) / step).astype(np.int64) + 1)
    s = np.concatenate([np.linspace(0.0, 1.0, k) for k in n])
    i = np.repeat(np.arange(len(A)), n)
    X = A[i] + s[:, None] * (B[i] - A[i])
    c = np.asarray(clearance_per_config(clearance, X))
    out = np.full(len(A), np.inf)
    np.minimum.at(out, i, c)
    return out


def clearance_per_config(clearance, X: np.ndarray) -> np.ndarray:
    """Per-configuration clearances (N,): ``clearance.per_config`` when the function has one,
    else one call per configuration."""
    per = getattr(clearance, "per_config", None)
    if per is not None:
        return per(X)
    return np.array([float(clearance(x[None])) for x in X])


def connect(q_from: np.ndarray, q_to: np.ndarray, clear_edges, lo: np.ndarray, hi: np.ndarray, rng,
            rounds: int = 40, batch: int = 16, step: float = 0.4, tries: int = 4):
    """A clear joint-space polyline q_from -> q_to by bidirectional RRT (RRT-connect), batched:
    each round grows one tree (alternately) towards ``batch`` random configurations in the box
    [lo, hi] by at most ``step`` rad (max norm), then tries to join its ``tries`` new nodes nearest
    the other tree to it straight. ``clear_edges(A (m, nq), B (m, nq)) -> (m,) bool``.
    The path found is then shortened greedily (from each waypoint, the farthest one reachable
    straight). Returns a list of joint vectors (q_from first, q_to last) or None."""
    nodes = [[np.asarray(q_from, float)], [np.asarray(q_to, float)]]
    parent = [[-1], [-1]]
    for r in range(rounds):
        a = r % 2
        N, O = np.array(nodes[a]), np.array(nodes[1 - a])
        X = lo + rng.random((batch, len(lo))) * (hi - lo)
        near = np.argmin(((X[:, None] - N[None]) ** 2).sum(axis=2), axis=1)
        d = X - N[near]
        new = N[near] + d * np.minimum(1.0, step / np.maximum(np.abs(d).max(axis=1), 1e-12))[:, None]
        ok = clear_edges(N[near], new)
        if not ok.any():
            continue
        first = len(nodes[a])
        for x, p in zip(new[ok], near[ok]):
            nodes[a].append(x)
            parent[a].append(int(p))
        fresh = np.arange(first, len(nodes[a]))
        Nf = np.array(nodes[a])[fresh]
        dist = ((Nf[:, None] - O[None]) ** 2).sum(axis=2)
        other = np.argmin(dist, axis=1)
        pick = np.argsort(dist[np.arange(len(fresh)), other], kind="stable")[:tries]
        joined = clear_edges(Nf[pick], O[other[pick]])
        if joined.any():
            k = int(np.flatnonzero(joined)[0])
            ends = [int(fresh[pick[k]]), int(other[pick[k]])]       # node in tree a, node in the other

            def branch(t, i):
                out = []
                while i >= 0:
                    out.append(nodes[t][i])
                    i = parent[t][i]
                return out                                  # from node i back to the tree's root

            here, there = branch(a, ends[0]), branch(1 - a, ends[1])
            way = here[::-1] + there if a == 0 else there[::-1] + here
            return shortcut(way, clear_edges)
    return None


def shortcut(way: list, clear_edges) -> list:
    """``way`` with every waypoint skipped that a straight clear edge jumps over: from each kept
    waypoint, the farthest later one it reaches clear (one batch of edge checks per kept one)."""
    out, i = [way[0]], 0
    while i < len(way) - 1:
        later = np.arange(i + 1, len(way))
        ok = clear_edges(np.repeat(way[i][None], len(later), axis=0), np.array([way[j] for j in later]))
        i = int(later[np.flatnonzero(ok)[-1]]) if ok.any() else i + 1
        out.append(way[i])
    return out


def points(cell, tool, waypoints: list, params: dict) -> np.ndarray:
    """The joint vectors (n, nq) of a free run along its waypoints, the first waypoint excluded
    and the last excluded (they belong to the neighbouring runs), corners included."""
    step = float(params["free_step_rad"])
    delta = 0.7 * float(params["free_tool_step_max_m"])
    probe = tool.samples()[[0, len(tool.samples()) // 2, -1]]     # wire ends and middle
    counts = []
    for a, b in zip(waypoints[:-1], waypoints[1:]):
        line = a + np.linspace(0.0, 1.0, CHECK_SAMPLES)[:, None] * (b - a)
        X = cell.tool_positions(line, tool, probe)
        travel = float(np.linalg.norm(np.diff(X, axis=0), axis=2).max(axis=1).sum())
        # the three positioning joints swing the arm's big links; what the wrist and the turntable
        # do shows in the tool's own travel (relative to the workpiece)
        counts.append(int(max(np.ceil(np.abs(b - a)[:3].max() / step), np.ceil(travel / delta), 1.0)))
    # counts[k] sub-steps on segment k: counts[k] - 1 interior points plus its end corner
    total = sum(counts) - 1
    lo, hi = int(params["free_points_min"]), int(params["free_points_max"])
    while total < lo:
        counts[int(np.argmax([np.abs(b - a).max() / c for a, b, c in
                              zip(waypoints[:-1], waypoints[1:], counts)]))] += 1
        total += 1
    while total > hi and max(counts) > 1:
        counts[int(np.argmax(counts))] -= 1
        total -= 1
    out = []
    for k, (a, b) in enumerate(zip(waypoints[:-1], waypoints[1:])):
        s = np.arange(1, counts[k] + 1) / counts[k]
        if k == len(counts) - 1:
            s = s[:-1]                       # q_to itself starts the next run
        out += [a + x * (b - a) for x in s]
    return np.array(out).reshape(-1, len(waypoints[0]))


#: largest table turn (rad) between the configurations checked while the table turns at a stop
TURN_STEP_RAD = np.radians(2.0)


def free_gaps(layout) -> list:
    """The free runs of a layout as [first, end) point ranges, one per gap (before the first cut,
    between cuts, after the last): the points strictly between its neighbours (a cut's retract
    end, the next approach start, the rest poses), so a - 1 and b are the gap's two ends."""
    firsts = [1] + [b for _, _, b in layout.cuts]
    ends = [a for _, a, _ in layout.cuts] + [layout.T - 1]
    return list(zip(firsts, ends))


def wire_probe(tool, n: int = 15) -> np.ndarray:
    """n points (n, 3) spread evenly along the tool's wire samples (tool frame): the free-motion
    tests of the wire against the workpiece."""
    wire = tool.samples()
    return wire[np.unique(np.round(np.linspace(0, len(wire) - 1, n)).astype(np.int64))]


def turn_rows(layout) -> list:
    """Per stop of the layout: (stop point, the last point before its free run, the first after
    it), the table angles of the latter two being the ends of the turn made at the stop."""
    out = []
    for a, b in free_gaps(layout):
        for t in np.flatnonzero(layout.stop[a:b]) + a:
            out.append((int(t), a - 1, b))
    return out


def turn_configurations(q: np.ndarray, turns: list, step: float = TURN_STEP_RAD):
    """The configurations (M, nq) the cell passes while the table turns at stops: per turn
    (stop point t, table angle from, to), the arm at q[t] and the table from the one angle to the
    other, every ``step`` rad and both ends; and the stop point of each (M,)."""
    Q, at = [], []
    for t, a0, a1 in turns:
        n = max(2, int(np.ceil(abs(a1 - a0) / step)) + 1)
        x = np.repeat(q[t][None], n, axis=0)
        x[:, -1] = np.linspace(a0, a1, n)
        Q.append(x)
        at += [t] * n
    if not Q:
        return np.zeros((0, q.shape[1])), np.zeros(0, np.int64)
    return np.concatenate(Q), np.array(at, np.int64)


def turn_stops(cell, tool, clay, q: np.ndarray, layout, cutoff: float = 0.5) -> np.ndarray:
    """(T,) bool: the free point of each free run whose ends have different turntable angles
    where the wire stays clearest of the workpiece W while the table turns from the one angle
    to the other with the arm held there (15 points along it, every 6 degrees of the turn;
    distances up to ``cutoff`` m resolved, the first of equals taken), for the layout's
    trajectory q (T, nq).

    The table turns only between cuts, with the arm at rest: the exported program stops the arm
    at such a point and turns the table there, retime times the run as two pieces meeting at
    rest on it (the optimiser's between-point checks follow the same pieces), and the optimiser
    keeps the wire clear of W over the turn there (:func:`turn_configurations`). Without a
    table, no stops."""
    T = layout.T
    stop = np.zeros(T, bool)
    if not cell.has_turntable or not layout.cuts:
        return stop
    probe = wire_probe(tool)
    for a, b in free_gaps(layout):
        if b <= a or abs(float(q[b, -1] - q[a - 1, -1])) <= 1e-9:
            continue
        Q, at = turn_configurations(q, [(t, float(q[a - 1, -1]), float(q[b, -1])) for t in range(a, b)],
                                    np.radians(6.0))
        X = cell.tool_positions(Q, tool, probe).reshape(-1, 3)
        d = np.full(b - a, np.inf)
        np.minimum.at(d, np.repeat(at - a, len(probe)), clay.query(X, cutoff)[1])
        stop[a + int(np.argmax(d))] = True
    return stop
