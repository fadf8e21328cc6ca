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
optimiser has to finish the job. (A run to a cut on another IK branch or turntable angle is a
reconfiguration of several radians beside the clay, which no lift or rest detour may clear.)

The table turns as the cell turns it: only between cuts, with the arm at rest. A run whose ends
lie on different table angles is planned with the table held on the first end's angle up to a
*stop* and on the second's from there (:func:`held_clearance` checks the candidates so, the turn
at the stop included, and puts the stop where the run is clearest); retime brings the arm to
rest there and the exported program turns the table there. (A table interpolated along the run
would differ from what the cell does by up to the whole turn.)

Each segment then gets as many points (its end corner included; the whole run at least
``free_points_min``) as the largest step of the arm's three positioning joints
(``free_step_rad``), of its three wrist joints (``free_wrist_step_rad``) and the tool's travel
relative to the workpiece (:data:`TOOL_STEP_SHARE` ``free_tool_step_max_m``, at three wire
points, so turntable turns count by what they move the tool) need.
"""

from __future__ import annotations

import numpy as np

from ..core.trajectory import turn_configurations
from .turns import MAX_BRANCH_STEP_RAD, continuous

#: joint-space samples per segment for the clearance check of a candidate
CHECK_SAMPLES = 17
#: rad: table angles closer than this are one angle (the run's ends share it: no turn)
SAME_ANGLE_RAD = 1e-9
#: m: the clearance a candidate may lose to rounding against its ends and still count as clear
CLEAR_TOL_M = 1e-9
#: rad: how far the search box reaches beyond the span of a run's two ends, per joint: room to go
#: round what blocks the straight line, small enough that the tree stays near it
SEARCH_MARGIN_RAD = 1.0
#: the share of ``free_tool_step_max_m`` a free point's step plans for: the optimiser moves the
#: points afterwards, and the bound must still hold
TOOL_STEP_SHARE = 0.7
#: rad: the table turn between the configurations :func:`turn_stops` checks while the table turns
STOP_TURN_STEP_RAD = np.radians(6.0)
#: m: distances past this are not resolved by :func:`turn_stops` (only the clearest place counts)
STOP_CUTOFF_M = 0.5
#: wire points of :func:`wire_probe`
WIRE_PROBE_POINTS = 15


def lifted(cell, tool, q: np.ndarray, lift_m: float):
    """The joint vector (nq,) that lifts the TCP at q by ``lift_m`` along its incline axis (tool z),
    on q's branch and turntable angle; None when the IK cannot reach it."""
    pose = cell.tool_poses(q[None], tool)[0]
    up = pose.copy()
    up[:3, 3] = pose[:3, 3] + lift_m * pose[:3, 2]
    kw = {"turntable": float(q[-1])} if cell.has_turntable else {}
    res = cell.ik(tool, up[None], q_seed=q, **kw)
    q_up, ok = res
    if not bool(np.asarray(ok).all()):
        return None
    q_up = continuous(cell, np.asarray(q_up, float), q)[0]
    if np.abs(q_up - q).max() > MAX_BRANCH_STEP_RAD:          # the IK jumped to another branch: not a lift
        return None
    return q_up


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


def held(way: list, stop: int | None) -> list:
    """The waypoints ``way`` with the table (last joint) held as the cell moves it: at the first
    waypoint's angle up to waypoint ``stop``, at the last's from it on (None: the first's
    throughout, the ends' own angles kept)."""
    out = [np.array(w, dtype=float) for w in way]
    a0, a1 = out[0][-1], out[-1][-1]
    for i in range(1, len(out) - 1):
        out[i][-1] = a0 if stop is None or i < stop else a1
    return out


def _turns(cell, a0: float, a1: float) -> bool:
    return bool(cell.has_turntable) and abs(float(a1) - float(a0)) > SAME_ANGLE_RAD


#: the stop samples (clearest on their two sides) whose table turn a plan measures
TURN_CANDIDATES = 6


def held_clearance(cell, clearance, way: list, stop: int | None = None):
    """The least clearance of the free run along the polyline ``way`` (list of (nq,) joint
    vectors) as the cell runs it: the table held at the first waypoint's angle a0 up to a stop,
    turned there to the last's a1 with the arm at rest (every TURN_STEP_RAD), held at a1 after.

    ``stop``: the waypoint index where the table turns; None: the clearest place among the
    checked samples (CHECK_SAMPLES per segment at least, at most EDGE_STEP_RAD apart) strictly
    between the ends. Returns (clearance, stop), stop as (segment k, fraction s in [0, 1)) of the
    polyline, or None when a0 == a1."""
    return _held_clearance(cell, clearance, way, stop)[:2]


def _held_clearance(cell, clearance, way: list, stop: int | None = None, extra=None):
    """:func:`held_clearance`, and the per-configuration clearances of the configurations ``extra``
    (m, nq) (None: none) measured with its first configurations (one call of ``clearance`` the
    fewer: each configuration's clearance is its own)."""
    def per(*Xs):
        sizes = [len(X) for X in Xs]
        c = np.asarray(clearance_per_config(clearance, np.concatenate(Xs)))
        return np.split(c, np.cumsum(sizes)[:-1])

    pre = [] if extra is None else [np.asarray(extra, dtype=float)]
    W = np.array(way, dtype=float)
    a0, a1 = W[0, -1], W[-1, -1]
    K = len(W) - 1
    # CHECK_SAMPLES per segment at least, and no joint turning more than EDGE_STEP_RAD between two
    # (17 samples of a 3 rad wrist swing can miss the forearm passing through the wrist)
    n = np.maximum(CHECK_SAMPLES, np.ceil(np.abs(np.diff(W, axis=0)).max(axis=1) / EDGE_STEP_RAD) + 1)
    s = [np.linspace(0.0, 1.0, int(m))[:-1] for m in n]
    D = np.concatenate([W[k] + s[k][:, None] * (W[k + 1] - W[k]) for k in range(K)] + [W[-1:]])
    seg = np.concatenate([np.full(len(s[k]), k) for k in range(K)] + [[K - 1]])
    frac = np.concatenate(s + [[1.0]])
    if not _turns(cell, a0, a1):
        if cell.has_turntable:
            D[:, -1] = a0
        *ex, c = per(*pre, D)
        return float(c.min()), None, (ex[0] if ex else None)
    D0, D1 = D.copy(), D.copy()
    D0[:, -1], D1[:, -1] = a0, a1
    *ex, c0, c1 = per(*pre, D0, D1)
    before = np.minimum.accumulate(c0)                  # arriving at sample j on a0, j included
    after = np.minimum.accumulate(c1[::-1])[::-1]       # leaving sample j on a1
    if stop is not None:
        j = np.array([int(np.flatnonzero((seg == stop) & (frac == 0.0))[0]) if stop < K else len(D) - 1])
    else:
        inner = np.arange(1, len(D) - 1)
        sides = np.minimum(before[inner], after[inner])
        j = inner[np.argsort(-sides, kind="stable")[:TURN_CANDIDATES]]
    Q, at = turn_configurations(D, [(int(x), a0, a1) for x in j])
    ct = np.full(len(D), np.inf)
    np.minimum.at(ct, at, per(Q)[0])
    total = np.minimum(np.minimum(before[j], after[j]), ct[j])
    best = int(np.argmax(total))
    return float(total[best]), (int(seg[j[best]]), float(frac[j[best]])), (ex[0] if ex else None)


def split_at(way: list, where) -> tuple[list, int | None]:
    """``way`` with a waypoint at (segment k, fraction s) of :func:`held_clearance` (where it
    falls inside a segment) and its index there; (way, None) for None."""
    if where is None:
        return list(way), None
    k, s = where
    if s <= 0.0:
        return list(way), k
    x = way[k] + s * (way[k + 1] - way[k])
    return list(way[:k + 1]) + [x] + list(way[k + 1:]), k + 1


def plan(cell, tool, q_from: np.ndarray, q_to: np.ndarray, rest: np.ndarray, clearance, params: dict):
    """Waypoints of one free run as the cell makes it: (list of (nq,) joint vectors, q_from
    first and q_to last, the table held at q_from's angle before waypoint ``stop`` and at q_to's
    from it on), its clearance and ``stop`` (None when the two ends share their table angle).

    clearance(q (N, nq)) -> least clearance over the configurations minus the margin it must
    keep (>= 0: clear); ``clearance.per_config`` (N,) when it has one. The table turns only with
    the arm at rest (the exported program pauses for it): the turn is checked at the stop with
    the arm held there (:func:`held_clearance`).
    """
    # a run cannot be clearer than its ends (an approach start may itself sit inside a margin):
    # a candidate that gets no worse than them counts as clear (with per-configuration
    # clearances, the ends measured with the first candidate, the straight line)
    ends = np.stack([q_from, q_to])
    per = getattr(clearance, "per_config", None) is not None
    base = None if per else min(0.0, float(clearance(ends)))
    best = None
    for way in candidates(cell, tool, q_from, q_to, rest, params["free_lift_m"]):
        c, where, at_ends = _held_clearance(cell, clearance, way, extra=ends if base is None else None)
        if base is None:
            base = min(0.0, float(at_ends.min()))
        way, stop = split_at(way, where)
        if c >= base - CLEAR_TOL_M:
            return held(way, stop), c, stop
        if best is None or c > best[1]:
            best = (held(way, stop), c, stop)
    rounds = int(params["free_search_rounds"])
    if rounds > 0:
        def clear_edges(A, B):
            return edge_clearances(clearance, A, B, EDGE_STEP_RAD) >= base - CLEAR_TOL_M

        turning = _turns(cell, q_from[-1], q_to[-1])

        def join(U, V):
            # an edge from the first tree (table at q_from's angle) to the second: the arm moves on
            # that angle, then rests at V's node while the table turns to q_to's
            Uh = V.copy()
            Uh[:, -1] = U[:, -1]
            ok = clear_edges(U, Uh)
            if ok.any():
                Q, at = turn_configurations(V[ok], [(i, float(q_from[-1]), float(q_to[-1]))
                                                    for i in range(int(ok.sum()))])
                ct = np.full(int(ok.sum()), np.inf)
                np.minimum.at(ct, at, np.asarray(clearance_per_config(clearance, Q)))
                ok[np.flatnonzero(ok)] = ct >= base - CLEAR_TOL_M
            return ok

        # the box the search samples: the ends' span widened per arm joint; each tree keeps the
        # table at its own end's angle
        lo = np.minimum(q_from, q_to) - SEARCH_MARGIN_RAD
        hi = np.maximum(q_from, q_to) + SEARCH_MARGIN_RAD
        lo, hi = np.maximum(lo, cell.lower), np.minimum(hi, cell.upper)
        # seeded by the ends themselves: the same run gets the same path
        rng = np.random.default_rng(np.frombuffer(np.concatenate([q_from, q_to]).tobytes(), np.uint32))
        found = connect(q_from, q_to, clear_edges, lo, hi, rng, rounds=rounds,
                        join=join if turning else None, hold_last=bool(cell.has_turntable))
        if found is not None:
            way, joined = found
            stop = joined if turning else None
            way = held(way, stop)
            return way, held_clearance(cell, clearance, way, stop)[0], stop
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
            rounds: int = 40, batch: int = 16, step: float = 0.4, tries: int = 4, join=None,
            hold_last: bool = False):
    """A clear joint-space polyline q_from -> q_to by bidirectional RRT (RRT-connect), batched:
    each round grows one tree (alternately) towards ``batch`` random configurations in the box
    [lo, hi] by at most ``step`` rad (max norm), then tries to join its ``tries`` new nodes nearest
    the other tree to it straight. ``clear_edges(A (m, nq), B (m, nq)) -> (m,) bool``;
    ``join(U, V)`` the same for the joining edges, U in the tree of q_from and V in that of q_to
    (default ``clear_edges``); ``hold_last``: each tree keeps its root's last coordinate (the
    turntable angle) on every node.
    The path found is then shortened greedily (from each waypoint, the farthest one reachable
    straight), each tree's part on its own. Returns (list of joint vectors, q_from first and
    q_to last; the index in it of the first node of q_to's tree) or None."""
    join = clear_edges if join is None else join
    nodes = [[np.asarray(q_from, float)], [np.asarray(q_to, float)]]
    parent = [[-1], [-1]]
    for r in range(rounds):
        a = r % 2
        N, O = np.array(nodes[a]), np.array(nodes[1 - a])
        X = lo + rng.random((batch, len(lo))) * (hi - lo)
        if hold_last:
            X[:, -1] = N[0, -1]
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
        dist = ((Nf[:, None, :-1] - O[None, :, :-1]) ** 2).sum(axis=2) if hold_last else \
            ((Nf[:, None] - O[None]) ** 2).sum(axis=2)
        other = np.argmin(dist, axis=1)
        pick = np.argsort(dist[np.arange(len(fresh)), other], kind="stable")[:tries]
        joined = join(Nf[pick], O[other[pick]]) if a == 0 else join(O[other[pick]], Nf[pick])
        if joined.any():
            k = int(np.flatnonzero(joined)[0])
            ends = [int(fresh[pick[k]]), int(other[pick[k]])]       # node in tree a, node in the other
            if a == 1:
                ends = ends[::-1]                                    # node in tree 0, node in tree 1

            def branch(t, i):
                out = []
                while i >= 0:
                    out.append(nodes[t][i])
                    i = parent[t][i]
                return out                                  # from node i back to the tree's root

            here, there = branch(0, ends[0])[::-1], branch(1, ends[1])
            # the joining edge belongs to the first tree's part: it ends on the second's node
            # at the first's table angle
            v = there[0].copy()
            if hold_last:
                v[-1] = here[0][-1]
            first_part = shortcut(here + [v], clear_edges)
            second_part = shortcut(there, clear_edges)
            return first_part[:-1] + second_part, len(first_part) - 1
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


def points(cell, tool, waypoints: list, params: dict, stop: int | None = None):
    """The joint vectors (n, nq) of a free run along its waypoints, the first waypoint excluded
    and the last excluded (they belong to the neighbouring runs), corners included; and the
    index among them of waypoint ``stop`` (None for None).

    On the segment that ends at the stop the table keeps its angle before the stop (the cell
    turns it only there, with the arm at rest)."""
    step = float(params["free_step_rad"])
    wrist = float(params["free_wrist_step_rad"])
    delta = TOOL_STEP_SHARE * float(params["free_tool_step_max_m"])
    probe = tool.samples()[[0, len(tool.samples()) // 2, -1]]     # wire ends and middle
    segs = []
    for k, (a, b) in enumerate(zip(waypoints[:-1], waypoints[1:])):
        b = np.array(b, dtype=float)
        if stop is not None and k == stop - 1:
            b[-1] = a[-1]
        segs.append((np.asarray(a, dtype=float), b))
    counts = []
    for a, b in segs:
        line = a + np.linspace(0.0, 1.0, CHECK_SAMPLES)[:, None] * (b - a)
        X = cell.tool_positions(line, tool, probe)
        travel = float(np.linalg.norm(np.diff(X, axis=0), axis=2).max(axis=1).sum())
        # the three positioning joints swing the arm's big links, the wrist's turns its own links
        # past the forearm (a wrist step of about a radian between two points can pass through it); what the
        # turntable does shows in the tool's own travel (relative to the workpiece)
        counts.append(int(max(np.ceil(np.abs(b - a)[:3].max() / step), np.ceil(np.abs(b - a)[3:6].max() / wrist),
                              np.ceil(travel / delta), 1.0)))
    # counts[k] sub-steps on segment k: counts[k] - 1 interior points plus its end corner
    total = sum(counts) - 1
    lo, hi = int(params["free_points_min"]), int(params["free_points_max"])
    while total < lo:
        counts[int(np.argmax([np.abs(b - a).max() / c for (a, b), c in zip(segs, counts)]))] += 1
        total += 1
    while total > hi and max(counts) > 1:
        counts[int(np.argmax(counts))] -= 1
        total -= 1
    out, at = [], None
    for k, (a, b) in enumerate(segs):
        s = np.arange(1, counts[k] + 1) / counts[k]
        if k == len(counts) - 1:
            s = s[:-1]                       # q_to itself starts the next run
        out += [a + x * (b - a) for x in s]
        if stop is not None and k == stop - 1:
            at = len(out) - 1
            out[at] = np.array(waypoints[stop], dtype=float)      # the stop, on the angle after the turn
    return np.array(out).reshape(-1, len(waypoints[0])), at




def free_gaps(layout) -> list:
    """The free runs of a layout as [first, end) point ranges, one per gap (before the first cut,
    between cuts, after the last): the points strictly between its neighbours (a cut's retract
    end, the next approach start, the rest poses), so a - 1 and b are the gap's two ends."""
    firsts = [1] + [b for _, _, b in layout.cuts]
    ends = [a for _, a, _ in layout.cuts] + [layout.T - 1]
    return list(zip(firsts, ends))


def wire_probe(tool, n: int = WIRE_PROBE_POINTS) -> np.ndarray:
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


def turn_stops(cell, tool, clay, q: np.ndarray, layout, cutoff: float = STOP_CUTOFF_M) -> np.ndarray:
    """(T,) bool: the layout's stops, and one more in each free run whose ends have different
    turntable angles in q (T, nq) but no stop: its free point where the wire stays clearest of
    the workpiece W while the table turns from the one angle to the other with the arm held
    there (15 points along it, every 6 degrees of the turn; distances up to ``cutoff`` m
    resolved, the first of equals taken). The planner places the stops of the runs it plans
    (:func:`plan`); this one serves the runs whose ends' angles came apart later (rounding two
    cuts' angles to the table's grid).

    The table turns only between cuts, with the arm at rest: the exported program stops the arm
    at such a point and turns the table there, retime times the run as two pieces meeting at
    rest on it (the optimiser's between-point checks follow the same pieces), and the optimiser
    keeps the wire clear of W over the turn there (:func:`turn_configurations`). Without a
    table, no stops."""
    T = layout.T
    stop = np.array(layout.stop, bool).copy() if layout.stop is not None else np.zeros(T, bool)
    if not cell.has_turntable or not layout.cuts:
        return np.zeros(T, bool)
    probe = wire_probe(tool)
    for a, b in free_gaps(layout):
        if b <= a or abs(float(q[b, -1] - q[a - 1, -1])) <= SAME_ANGLE_RAD or stop[a:b].any():
            continue
        Q, at = turn_configurations(q, [(t, float(q[a - 1, -1]), float(q[b, -1])) for t in range(a, b)],
                                    STOP_TURN_STEP_RAD)
        X = cell.tool_positions(Q, tool, probe).reshape(-1, 3)
        d = np.full(b - a, np.inf)
        np.minimum.at(d, np.repeat(at - a, len(probe)), clay.query(X, cutoff)[1])
        stop[a + int(np.argmax(d))] = True
    return stop


def hold_table(q: np.ndarray, layout) -> np.ndarray:
    """q (T, nq) with the table of every free point where the cell holds it: at the angle of the
    point before the free run up to the run's stop, at the angle of the point after it from
    the stop on (the whole run on the first when it has no stop)."""
    q = q.copy()
    for a, b in free_gaps(layout):
        if b <= a:
            continue
        at = np.flatnonzero(layout.stop[a:b])
        s = a + int(at[0]) if len(at) else b
        q[a:s, -1] = q[a - 1, -1]
        q[s:b, -1] = q[b, -1]
    return q
