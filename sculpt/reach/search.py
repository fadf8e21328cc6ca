"""The search for a clear configuration per sample, vectorised over samples, stopping a sample at
its first clear configuration.

A configuration is a tool pose (blade, tilt, roll, :mod:`.poses`), a turntable angle and an IK
branch (:func:`sculpt.robot.ik.ik_branches_many`). They are tried in *levels*: the patch's blade
untilted, then at each tilt magnitude, then the other blade likewise. Within a level the entries
(roll, angle) first get cheap tests that need no IK: the flange beyond the arm's reach from the
shoulder (no IK solution, stage 0), and the spheres fixed to the TCP (the handle and the wrist,
:func:`sculpt.robot.clearance.tcp_body`) against the workpiece (then the whole robot meets it:
stage at most 2) and the obstacles (at most 3). The entries that pass are solved in reach order
(the flange nearest half the arm's reach from the shoulder first) a few per sample and round,
their branches nearest the rest pose first, and the whole robot's clearance
(:func:`sculpt.robot.clearance.sphere_clearance_arrays`) is measured a few configurations per
sample and round. A sample none of whose configurations is clear is then *explained*: the
entries the cheap tests stopped are solved too (those that might get further first), so that its
reason (:mod:`.reasons`) is the furthest stage any configuration tried reaches.

The search per sample is bounded (:data:`MAX_POSES`, :data:`MAX_CONFIGS`): a sample that
exhausts it keeps the reason of the furthest stage it reached.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

import numpy as np

from ..core.errors import UserError
from ..robot.clearance import sphere_clearance_arrays, tcp_body
from ..robot.ik import ik_branches_many
from ..robot.model import inverse_transform
from ..robot.primitives import primitive_distance
from ..robot.tool import BLADE_INDEX, BLADES, pose_matrices
from .poses import coaxial, tool_poses
from .reasons import ALL_CHECKS, IN_LIMITS, IN_WORKSPACE, stage_of_clearances

#: tool poses solved (IK) per sample at most: about a level's worth of rolls and angles twice over
MAX_POSES = 128
#: configurations whose whole-robot clearance is measured per sample at most
MAX_CONFIGS = 48
#: entries solved per sample and round, and configurations measured per sample and round: the
#: first entry and branch are clear on most of a target, so a round costs little more than them
POSES_PER_ROUND, CONFIGS_PER_ROUND = 4, 2
#: branches of an entry measured before the next entries (the others when the entries run out): where
#: the pose itself is the trouble (the arm meets the table on every branch), the next pose is the remedy
BRANCHES_FIRST = 2
#: m: distances are resolved up to this much beyond the margin (only the sign against it counts)
CUTOFF_BEYOND_MARGIN = 0.005
#: entries solved per unreachable sample to explain it (after the search)
EXPLAIN_POSES = 32


@dataclass(frozen=True)
class Settings:
    """What the search tries: ``rolls`` about the normal, tilt magnitudes (rad, 0 first), turntable
    angles (rad; one None without a turntable), ``blades`` (names, the patch's first), clearance
    ``margin`` (m) of the robot's spheres, and ``tool_margin`` (m), the least clearance of the
    tool (the TCP body) from the obstacles: the one optimise keeps (``tool_obstacle_margin_m``),
    so that a face the optimiser holds the tool away from, the turntable's top under a model
    standing on it, is not called reachable."""

    rolls: int
    tilts: tuple
    angles: tuple
    blades: tuple
    margin: float
    tool_margin: float


@dataclass
class Verdict:
    """The best configuration found per sample (S samples, nq joints): its stage (5: clear), q
    (NaN without an IK solution inside the limits), turntable angle (rad, NaN: none tried or no
    turntable), blade code (:data:`sculpt.robot.tool.BLADE_INDEX`, -1: none), tilt (rad), roll
    (rad) and its tool pose (workpiece frame); and what the search spent on it: tool poses solved
    and configurations measured."""

    stage: np.ndarray
    q: np.ndarray
    angle: np.ndarray
    blade: np.ndarray
    tilt: np.ndarray
    roll: np.ndarray
    position: np.ndarray
    rotation: np.ndarray
    poses: np.ndarray
    configurations: np.ndarray

    @classmethod
    def empty(cls, n: int, nq: int) -> "Verdict":
        return cls(np.full(n, -1, np.int8), np.full((n, nq), np.nan), np.full(n, np.nan), np.full(n, -1, np.int8),
                   np.full(n, np.nan), np.full(n, np.nan), np.full((n, 3), np.nan), np.full((n, 3, 3), np.nan),
                   np.zeros(n, np.int64), np.zeros(n, np.int64))

    def take(self, rows: np.ndarray, other: "Verdict") -> None:
        """Copy ``other``'s samples into rows ``rows`` of this verdict."""
        for name in self.__dataclass_fields__:
            getattr(self, name)[rows] = getattr(other, name)


@dataclass
class _Level:
    """One blade and tilt magnitude for every sample of a search: poses (n, R, 3) / (n, R, 3, 3),
    entry bounds ub (n, R, A) (-1: not an entry), reach order score (n, R, A), solved (n, R, A)."""

    blade: np.ndarray
    tilt: float
    position: np.ndarray
    rotation: np.ndarray
    ub: np.ndarray
    score: np.ndarray
    solved: np.ndarray

    def order(self, samples: np.ndarray, allowed) -> list:
        """Per sample of ``samples`` its unsolved entries whose bound is in ``allowed``, as
        (roll, angle) pairs, highest bound first and then in reach order."""
        samples = np.asarray(samples, dtype=np.int64)
        ok = np.isin(self.ub[samples], allowed) & ~self.solved[samples]
        k, r, a = np.nonzero(ok)
        ub = self.ub[samples[k], r, a].astype(np.int64)
        keys = np.lexsort((self.score[samples[k], r, a], -ub, k))
        k, r, a = k[keys], r[keys], a[keys]
        cuts = np.searchsorted(k, np.arange(len(samples) + 1))
        pairs = list(zip(r.tolist(), a.tolist()))
        return [pairs[cuts[j]:cuts[j + 1]] for j in range(len(samples))]


class _Search:
    """State of one search (one tool, n samples)."""

    def __init__(self, cell, tool, clay, position, normal, blade_first, lead, tilt, settings: Settings):
        self.cell, self.tool, self.clay, self.s = cell, tool, clay, settings
        self.position, self.normal, self.blade_first = position, normal, blade_first
        self.lead, self.tilt_design = lead, tilt
        self.n = len(position)
        self.verdict = Verdict.empty(self.n, cell.nq)
        self.poses_used = np.zeros(self.n, np.int64)
        self.configs_used = np.zeros(self.n, np.int64)
        self.configs_measured = np.zeros(self.n, np.int64)
        self.pending = [[] for _ in range(self.n)]
        self.deferred = [[] for _ in range(self.n)]
        self.body_c, self.body_r = tcp_body(cell, tool)
        # against the obstacles the wire loop counts too (optimise keeps its samples clear of them);
        # against the workpiece it is what cuts
        loop = np.asarray(tool.samples(), float)
        self.obstacle_c = np.vstack([self.body_c, loop])
        self.obstacle_r = np.r_[self.body_r, np.full(len(loop), 0.5 * tool.wire_diameter)]
        self.obstacles = [ob for ob in cell.collision.obstacles if cell.flange_joint not in ob.exclude_links]
        self.to_flange = inverse_transform(tool.flange_to_tool)[:3, 3]
        self.workpiece = []
        for a in settings.angles:
            q = cell.rest_q.copy()
            if a is not None:
                q[-1] = a
            self.workpiece.append(cell.world_to_workpiece(q[None])[0])
        # the same cell with the arm's joint limits lifted: its IK tells a pose whose solutions all lie
        # outside the limits (stage 1) from one without any (stage 0), which ik_branches_many's
        # validity (existing and inside the limits) does not; its solutions are remembered, so the
        # second IK of a pose costs nothing
        self.unlimited = copy.copy(cell)
        self.unlimited.lower = np.where(np.arange(cell.nq) < cell.arm_nq, -np.inf, cell.lower)
        self.unlimited.upper = np.where(np.arange(cell.nq) < cell.arm_nq, np.inf, cell.upper)
        self.cutoff = settings.margin + CUTOFF_BEYOND_MARGIN
        # distances past a cutoff are lower bounds: the body's resolved up to its largest sphere more
        self.body_cutoff = max(self.cutoff, settings.tool_margin + CUTOFF_BEYOND_MARGIN) + self.obstacle_r.max()
        self.levels = []

    # ---------------------------------------------------------------- levels

    def make_level(self, rank: int, tilt: float, live: np.ndarray) -> _Level:
        """Level of blade rank ``rank`` (0: the patch's blade) at tilt magnitude ``tilt``; the cheap
        tests on the ``live`` samples (the others get no entries)."""
        s, n, A = self.s, self.n, len(self.s.angles)
        codes = np.array([BLADE_INDEX[b] for b in s.blades])
        blade = self.blade_first if rank == 0 else np.where(self.blade_first == codes[0], codes[-1], codes[0])
        frames = np.stack([self.tool.blade_frame(b) for b in BLADES])[blade]
        P, R = tool_poses(self.position, self.normal, frames, s.rolls, self.lead, self.tilt_design, tilt)
        ub = np.full((n, s.rolls, A), -1, np.int8)
        score = np.full((n, s.rolls, A), np.inf)
        # an untilted bottom blade on a tool coaxial with the flange: its rolls differ in the last joint only
        one_roll = (blade == BLADE_INDEX["bottom"]) & (self.lead == 0.0) & (self.tilt_design == 0.0) \
            & (tilt == 0.0) & coaxial(self.tool)
        active = live[:, None] & ((np.arange(s.rolls) == 0)[None] | ~one_roll[:, None])
        i, r = np.nonzero(active)
        if len(i):
            ub[i, r], score[i, r] = self.cheap_tests(P[i, r], R[i, r])
        return _Level(blade, tilt, P, R, ub, score, np.zeros_like(ub, dtype=bool))

    def cheap_tests(self, P: np.ndarray, R: np.ndarray):
        """Stage bounds (m, A) and reach order (m, A) of tool poses P (m, 3), R (m, 3, 3): 0 where
        the flange lies beyond the arm's reach, 2 where the TCP body meets the workpiece, else 5
        (its obstacles are tested when the entry's turn comes, :meth:`obstacle_test`)."""
        m, K = len(P), len(self.body_r)
        X = np.einsum("mij,kj->mki", R, self.body_c) + P[:, None]                 # (m, K, 3)
        # the workpiece is the target with the stock on every face (none is carved yet): a sphere is
        # clear of it when no face of the target is within stock + radius + margin. The unsigned
        # search stops there, five times sooner than a signed distance; a centre deep inside the
        # clay passes (a bound, the whole robot's measurement catches it), one near it fails
        need = np.tile(self.clay.stock + self.s.margin + self.body_r, m)
        d = self.clay.sd.closest(X.reshape(-1, 3), within=need)[0]
        # a pedestal's stem carries no stock: its own distance against radius + margin
        clear = (d >= need) & (self.clay.stem_distance(X.reshape(-1, 3)) >= need - self.clay.stock)
        clear_w = clear.reshape(m, K).all(axis=1)
        flange = P + R @ self.to_flange
        ub = np.empty((m, len(self.workpiece)), np.int8)
        score = np.empty((m, len(self.workpiece)))
        for a, W in enumerate(self.workpiece):
            r = np.linalg.norm(flange @ W[:3, :3].T + W[:3, 3] - self.cell.shoulder, axis=1)
            ub[:, a] = np.where(r > self.cell.arm_reach, 0, np.where(clear_w, ALL_CHECKS, IN_LIMITS))
            score[:, a] = np.abs(r - 0.5 * self.cell.arm_reach)
        return ub, score

    def obstacle_test(self, picks: list) -> list:
        """The picks [(sample, level, roll, angle)] whose TCP body is clear of the obstacles (the
        others get the bound 3), in one distance query."""
        if not self.obstacles or not picks:
            return picks
        m, K = len(picks), len(self.obstacle_r)
        i, lv, r, a = np.array(picks, dtype=np.int64).T
        P, R = np.empty((m, 3)), np.empty((m, 3, 3))
        for k in np.unique(lv):
            sel = lv == k
            P[sel], R[sel] = self.levels[k].position[i[sel], r[sel]], self.levels[k].rotation[i[sel], r[sel]]
        W = np.array(self.workpiece)[a]                                           # (m, 4, 4)
        X = np.einsum("mij,kj->mki", W[:, :3, :3] @ R, self.obstacle_c) \
            + (np.einsum("mij,mj->mi", W[:, :3, :3], P) + W[:, :3, 3])[:, None]
        D = primitive_distance(self.obstacles, X.reshape(-1, 3), self.body_cutoff, gradient=False)[0].min(axis=1)
        clear = (D - np.tile(self.obstacle_r, m)).reshape(m, K).min(axis=1) >= max(self.s.margin, self.s.tool_margin)
        for (i, lv, r, a), ok in zip(picks, clear):
            if not ok:
                self.levels[lv].ub[i, r, a] = 3
        return [p for p, ok in zip(picks, clear) if ok]

    # ---------------------------------------------------------------- rounds

    def record(self, i: int, stage: int, lv: int, r: int, a: int, q=None) -> None:
        """Keep configuration (level lv, roll r, angle a, q) as sample i's best if it gets further."""
        v = self.verdict
        if stage <= v.stage[i]:
            return
        L = self.levels[lv]
        v.stage[i] = stage
        v.q[i] = np.nan if q is None else q
        v.angle[i] = np.nan if self.s.angles[a] is None else self.s.angles[a]
        v.blade[i] = L.blade[i]
        v.tilt[i] = L.tilt
        v.roll[i] = 2.0 * np.pi * r / self.s.rolls
        v.position[i], v.rotation[i] = L.position[i, r], L.rotation[i, r]

    def solve(self, picks: list) -> None:
        """IK of entries ``picks`` [(sample, level, roll, angle)], in one pass per turntable angle;
        their valid branches join each sample's pending configurations (nearest the rest pose
        first), the others are recorded at stage 0 or 1."""
        by_angle = {}
        for k, (i, lv, r, a) in enumerate(picks):
            by_angle.setdefault(a, []).append(k)
            self.levels[lv].solved[i, r, a] = True
            self.poses_used[i] += 1
        jobs, owners = [], []
        for a, ks in by_angle.items():
            P = np.array([self.levels[picks[k][1]].position[picks[k][0], picks[k][2]] for k in ks])
            R = np.array([self.levels[picks[k][1]].rotation[picks[k][0], picks[k][2]] for k in ks])
            jobs.append((pose_matrices(P, R), self.s.angles[a]))
            owners.append(ks)
        sols = ik_branches_many(self.cell, self.tool, jobs)
        if sols is None:
            raise UserError("the reach map needs the analytic IK of the shipped UR5 (robot.model ur5, flange "
                            "tool0)", field="robot")
        none = []
        rest = self.cell.rest_q
        for ks, (Q, valid) in zip(owners, sols):
            for k, q8, ok in zip(ks, Q, valid):
                i, lv, r, a = picks[k]
                if not ok.any():
                    none.append(k)
                    continue
                d = np.abs((q8[:, :6] - rest[:6] + np.pi) % (2.0 * np.pi) - np.pi).sum(axis=1)
                order = np.flatnonzero(ok)[np.argsort(d[ok], kind="stable")]
                self.pending[i] += [(q8[b], lv, r, a) for b in order[:BRANCHES_FIRST]]
                self.deferred[i] += [(q8[b], lv, r, a) for b in order[BRANCHES_FIRST:]]
        if none:
            self.classify_unsolved([picks[k] for k in none])

    def classify_unsolved(self, picks: list) -> None:
        """Stage 0 (no IK solution) or 1 (solutions outside the joint limits) of entries without a
        valid branch: the same IK with the arm's limits lifted (its solutions are remembered)."""
        jobs = [(pose_matrices(self.levels[lv].position[i, r][None], self.levels[lv].rotation[i, r][None]),
                 self.s.angles[a]) for i, lv, r, a in picks]
        for (i, lv, r, a), (_, exists) in zip(picks, ik_branches_many(self.unlimited, self.tool, jobs)):
            self.record(i, IN_WORKSPACE if exists.any() else 0, lv, r, a)

    def measure(self, samples: np.ndarray) -> None:
        """Whole-robot clearance of the next pending configurations of ``samples``."""
        items = []
        for i in samples:
            take = min(CONFIGS_PER_ROUND, MAX_CONFIGS - self.configs_used[i], len(self.pending[i]))
            for _ in range(max(take, 0)):
                items.append((i, *self.pending[i].pop(0)))
            self.configs_used[i] += max(take, 0)
            self.configs_measured[i] += max(take, 0)
        if not items:
            return
        Q = np.array([it[1] for it in items])
        stage = stage_of_clearances(sphere_clearance_arrays(self.cell, self.tool, self.clay, Q, cutoff=self.cutoff),
                                    self.s.margin)
        for (i, q, lv, r, a), st in zip(items, stage):
            self.record(i, int(st), lv, r, a, q)
            if st >= ALL_CHECKS:
                self.pending[i].clear()

    def rounds(self, queues: dict, budget: np.ndarray, stop_at: int, deferred: bool = False) -> None:
        """Solve and measure until every sample of ``queues`` (sample -> [(level, roll, angle)] in
        order) reaches ``stop_at``, runs out of entries, or of its ``budget`` of solved poses; with
        ``deferred``, the branches held back (:data:`BRANCHES_FIRST`) are measured once the entries
        run out."""
        while True:
            drawn = []
            for i, queue in queues.items():
                if self.verdict.stage[i] >= stop_at:
                    queue.clear()
                    self.pending[i].clear()
                    self.deferred[i].clear()
                    continue
                took = 0
                while queue and len(self.pending[i]) < CONFIGS_PER_ROUND and self.poses_used[i] + took < budget[i] \
                        and took < POSES_PER_ROUND:
                    drawn.append((i, *queue.pop(0)))
                    took += 1
                if deferred and (not queue or self.poses_used[i] >= budget[i]) and not self.pending[i] \
                        and self.deferred[i]:
                    self.pending[i], self.deferred[i] = self.deferred[i], []
            untested = [self.levels[p[1]].ub[p[0], p[2], p[3]] == ALL_CHECKS for p in drawn]
            picks = self.obstacle_test([p for p, u in zip(drawn, untested) if u]) \
                + [p for p, u in zip(drawn, untested) if not u]
            if picks:
                self.solve(picks)
            busy = np.array([i for i in queues if self.pending[i] and self.configs_used[i] < MAX_CONFIGS
                             and self.verdict.stage[i] < stop_at], dtype=np.int64)
            if len(busy):
                self.settle_bounded(busy)
                self.measure(busy)
            if not drawn and not len(busy):
                return

    def settle_bounded(self, samples: np.ndarray) -> None:
        """Pending configurations of entries whose TCP body meets the workpiece: stage 2 without a
        measurement (the whole robot meets it too)."""
        for i in samples:
            keep = []
            for item in self.pending[i]:
                q, lv, r, a = item
                if self.levels[lv].ub[i, r, a] == IN_LIMITS:
                    self.record(i, IN_LIMITS, lv, r, a, q)
                else:
                    keep.append(item)
            self.pending[i] = keep


def search(cell, tool, clay, position: np.ndarray, normal: np.ndarray, blade_first: np.ndarray,
           lead: np.ndarray, tilt: np.ndarray, settings: Settings) -> Verdict:
    """The best configuration of ``tool`` for each of n samples (position (n, 3), outward normal
    (n, 3), workpiece frame, m), the patch's blade code ``blade_first`` (n,) tried first, its
    ``lead`` and ``tilt`` (n,) rad (see the module docstring)."""
    S = _Search(cell, tool, clay, position, normal, blade_first, lead, tilt, settings)
    budget = np.full(S.n, MAX_POSES)
    for rank in range(len(settings.blades)):
        for t in settings.tilts:
            live = S.verdict.stage < ALL_CHECKS
            if not live.any():
                break
            lv = len(S.levels)
            S.levels.append(S.make_level(rank, t, live))
            L = S.levels[lv]
            beyond = np.flatnonzero(live & (L.ub == 0).any(axis=(1, 2)) & (S.verdict.stage < 0))
            for i in beyond:
                r, a = np.argwhere(L.ub[i] == 0)[0]
                S.record(int(i), 0, lv, int(r), int(a))
            samples = np.flatnonzero(live)
            queues = {int(i): [(lv, r, a) for r, a in q] for i, q in zip(samples, L.order(samples, [ALL_CHECKS]))}
            S.rounds(queues, budget, ALL_CHECKS)
    S.rounds({int(i): [] for i in np.flatnonzero(S.verdict.stage < ALL_CHECKS)}, budget, ALL_CHECKS, deferred=True)
    explain(S)
    S.verdict.poses[:] = S.poses_used
    S.verdict.configurations[:] = S.configs_measured
    return S.verdict


def explain(S: _Search) -> None:
    """Solve the entries the cheap tests stopped on the samples below stage 3, those that might
    get furthest first, so that their reason is the furthest stage a configuration reaches."""
    todo = np.flatnonzero(S.verdict.stage < 3)
    if not len(todo):
        return
    queues = {int(i): [] for i in todo}
    for lv, L in enumerate(S.levels):
        for i, q in zip(todo, L.order(todo, [IN_LIMITS, 3])):
            queues[int(i)] += [(lv, r, a, int(L.ub[i, r, a]), L.score[i, r, a]) for r, a in q
                               if L.ub[i, r, a] > S.verdict.stage[i]]
    for i in queues:
        queues[i] = [e[:3] for e in sorted(queues[i], key=lambda e: (-e[3], e[4]))]
    S.configs_used[todo] = 0
    S.rounds(queues, S.poses_used + EXPLAIN_POSES, 3)
