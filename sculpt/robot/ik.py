"""Inverse kinematics seeding: joint trajectories for tool poses, one consistent branch per cut.

For the shipped UR5 the closed-form solver of ``ur_analytic_ik`` (standard DH,
flange = DH frame 6 = ``tool0``; up to 8 solutions per pose) gives every
branch; a dynamic programme over the cut picks, for each pose, one solution so
that the sum of squared joint steps is least, which keeps the whole cut on one
shoulder/elbow/wrist branch (a branch change costs a large step). Angles are
then unwrapped by 2 pi along the cut to stay continuous and inside the limits.

Poses the closed form cannot reach (just outside the workspace) and every pose
of a non-UR URDF go to a damped least-squares solver on the cell's Jacobians,
started from the neighbouring solution. A pose counts as reached when its
residual is below ``tol_m`` / ``tol_rad``; the others are reported.

With a turntable, its angle is held fixed during a cut and chosen per cut on
the stepper grid: every grid angle is scored by the cut's least reach margin
(over all poses, the lesser of the arm's reach minus the flange's distance
from the shoulder and the flange's distance from the first joint's axis minus
a tenth of the reach, away from the base singularity), and the best-scoring
angles are tried with the real IK until one reaches every pose.
"""

from __future__ import annotations

import os
import sys
import weakref
from collections import OrderedDict
from contextlib import contextmanager
from dataclasses import dataclass, field

import numpy as np

from ..core.jit import njit
from .kinematics import inverse_transform

TWO_PI = 2.0 * np.pi
UR5_D6 = 0.0823      #: m, the UR5's wrist centre to flange along the flange's z (its DH d6)
#: The flange keeps this fraction of the arm's reach from the first joint's axis in the reach
#: margin: near the axis the shoulder turn of the base singularity is unbounded
BASE_SINGULARITY_FRACTION = 0.1
#: m per rad: how a rotation error weighs against a position error when damped least squares
#: keeps its best iterate
DLS_ROTATION_WEIGHT_M = 0.1
#: Residuals (m, rad) at which damped least squares stops: at the floating-point floor of the pose
DLS_DONE_M, DLS_DONE_RAD = 1e-9, 1e-8
#: rad: the largest joint change of one damped least-squares step (its linearisation's trust region)
DLS_MAX_STEP_RAD = 0.3
#: rad: slack of the joint limits in IK's checks (a solution on a limit rounds either way)
LIMIT_SLACK_RAD = 1e-9


@dataclass
class IKResult:
    """IK of one cut: q (N, nq), ok (N,) bool, residual (N, 2) position (m) / rotation (rad) errors,
    turntable angle (rad, None without turntable), margin (m) least reach margin, method per pose
    ('analytic' or 'numeric')."""

    q: np.ndarray
    ok: np.ndarray
    residual: np.ndarray
    turntable: float | None = None
    margin: float = 0.0
    method: list = field(default_factory=list)

    @property
    def unreachable(self) -> np.ndarray:
        return np.flatnonzero(~self.ok)

    def __iter__(self):           # q, ok = cell.ik(...)
        return iter((self.q, self.ok))


def rotation_error(R_target: np.ndarray, R: np.ndarray) -> np.ndarray:
    """Rotation vector (..., 3) of R_target R^T (the rotation still to go, in the frame of both)."""
    E = R_target @ np.swapaxes(R, -1, -2)
    c = np.clip((np.trace(E, axis1=-2, axis2=-1) - 1.0) / 2.0, -1.0, 1.0)
    a = np.arccos(c)
    v = np.stack([E[..., 2, 1] - E[..., 1, 2], E[..., 0, 2] - E[..., 2, 0], E[..., 1, 0] - E[..., 0, 1]], -1)
    s = np.sin(a)
    k = np.where(s > 1e-9, a / np.maximum(2 * s, 1e-300), 0.5)
    out = v * k[..., None]
    near_pi = (a > np.pi - 1e-6)
    if np.any(near_pi):   # axis from the symmetric part
        B = (E[near_pi] + np.swapaxes(E[near_pi], -1, -2)) / 2 + np.eye(3)
        i = np.argmax(np.linalg.norm(B, axis=-2), axis=-1)
        ax = B[np.arange(len(i)), :, i]
        out[near_pi] = ax / np.linalg.norm(ax, axis=-1, keepdims=True) * np.pi
    return out


@contextmanager
def _native_stdout_silenced():
    """ur_analytic_ik prints a warning to the process's stdout (C++ std::cout) for each solution it
    filters as inexact: held off file descriptor 1, so stages keep stdout for what they print."""
    sys.stdout.flush()
    saved = os.dup(1)
    try:
        with open(os.devnull, "wb") as null:
            os.dup2(null.fileno(), 1)
        yield
    finally:
        os.dup2(saved, 1)
        os.close(saved)


def _wrap(d):
    return (d + np.pi) % TWO_PI - np.pi


@njit(cache=True, inline="always")
def _wrap1(d):
    """:func:`_wrap` of one number, numpy's remainder (fmod, then shifted into [0, 2 pi)) step by step."""
    a = d + np.pi
    m = np.fmod(a, TWO_PI)
    if m != 0.0:
        if m < 0.0:
            m += TWO_PI
    else:
        m = 0.0
    return m - np.pi


@njit(cache=True)
def _least_travel_kernel(S, count, seed, max_step, lo, hi, q):
    """:meth:`_Solver.choose_branch` compiled: S (N, M, 6) the solutions of each pose (the first
    count[i] rows of S[i]), seed (6,); writes q (N, 6) (NaN rows kept where count is 0). numpy's
    operations in its order (sums of the six squared steps from the first joint on, the first of
    equal costs taken), so the result is the same bit for bit."""
    N = S.shape[0]
    M = S.shape[1]
    idx = np.empty(N, np.int64)
    n = 0
    for i in range(N):
        if count[i] > 0:
            idx[n] = i
            n += 1
    if n == 0:
        return
    i0 = idx[0]
    cost = np.empty(M)
    new = np.empty(M)
    for k in range(count[i0]):
        s = 0.0
        for j in range(6):
            d = _wrap1(S[i0, k, j] - seed[j])
            s += d * d
        cost[k] = s
    back = np.zeros((n, M), np.int64)
    for t in range(n - 1):
        a, b = idx[t], idx[t + 1]
        for kb in range(count[b]):
            best = np.inf
            arg = -1
            for ka in range(count[a]):
                s = 0.0
                mx = 0.0
                for j in range(6):
                    d = _wrap1(S[b, kb, j] - S[a, ka, j])
                    s += d * d
                    ad = abs(d)
                    if ad > mx:
                        mx = ad
                step = s + (1e6 if mx > max_step else 0.0)
                tot = step + cost[ka]
                if arg < 0 or tot < best:
                    best = tot
                    arg = ka
            back[t + 1, kb] = arg
            new[kb] = best
        for kb in range(count[b]):
            cost[kb] = new[kb]
    last = idx[n - 1]
    j = 0
    for k in range(1, count[last]):
        if cost[k] < cost[j]:
            j = k
    chosen = np.empty(n, np.int64)
    chosen[n - 1] = j
    for t in range(n - 1, 0, -1):
        j = back[t, j]
        chosen[t - 1] = j
    prev = np.empty(6)
    for k in range(6):
        prev[k] = seed[k]
    for t in range(n):
        i = idx[t]
        for k in range(6):
            v = prev[k] + _wrap1(S[i, chosen[t], k] - prev[k])
            if v > hi[k]:
                v = v - TWO_PI
            if v < lo[k]:
                v = v + TWO_PI
            q[i, k] = v
            prev[k] = v


#: ur_analytic_ik's finite solutions (k, 6) by flange target (its 128 bytes): the seed solves the
#: same poses on the same table angle from several posture seeds, and the reach tests again. At
#: most _SOLUTIONS_MAX (under 1 kB each; the head's chin solves 46 000), the oldest half dropped
#: when full
_SOLUTIONS: dict = {}
_SOLUTIONS_MAX = 1 << 15
#: the last cuts' reach margins (:meth:`_Solver.margins`) by (cell, tool, poses): per angle (each
#: angle's margin is its own, whatever other angles are computed with it); the seed asks for the
#: same cut's from every posture seed
_MARGINS: OrderedDict = OrderedDict()
#: the last cuts' analytic solutions packed for :func:`_least_travel_kernel`, by flange targets
_PACKED: OrderedDict = OrderedDict()
_RECENT = 16


def _recent(cache: OrderedDict, key, make):
    """cache[key], made by make() if missing; the :data:`_RECENT` last used kept."""
    hit = cache.get(key)
    if hit is None:
        hit = cache[key] = make()
        if len(cache) > _RECENT:
            cache.popitem(last=False)
    else:
        cache.move_to_end(key)
    return hit


def _is_analytic(cell) -> bool:
    """Whether ur_analytic_ik solves the cell's arm: the shipped UR5 with its flange frame tool0."""
    return cell.shipped_robot == "ur5" and cell.flange_name == "tool0"


class _Solver:
    def __init__(self, cell, tool):
        self.cell = cell
        self.tool = cell.tool(tool)
        self.analytic = _is_analytic(cell)
        self.to_flange = inverse_transform(self.tool.flange_to_tool)
        self.base_inv = inverse_transform(cell.base_pose)
        self.na = cell.arm_nq
        self.shoulder, self.reach = cell.shoulder, cell.arm_reach
        self.max_step = 1.0     # rad: a larger joint step between neighbouring poses is a branch flip

    # poses of the flange in the robot base frame for a turntable angle
    def flange_targets(self, poses_wp: np.ndarray, angle: float | None, W: np.ndarray | None = None) -> np.ndarray:
        """W: the workpiece's pose at that angle (:meth:`workpiece`) when known."""
        if W is None:
            W = self.workpiece(angle)
        return self.base_inv @ W @ poses_wp @ self.to_flange

    def workpiece(self, angle: float | None) -> np.ndarray:
        """(4, 4) the workpiece frame in the world, the turntable at ``angle`` (None: the rest pose's)."""
        q = self.cell.rest_q.copy()
        if angle is not None:
            q[-1] = angle
        return self.cell.world_to_workpiece(q[None])[0]

    def margins(self, poses_wp: np.ndarray, angles: np.ndarray) -> np.ndarray:
        """(A,) least reach margin (m) of the cut over turntable angles (None: the cell's rest angle),
        the angles not known yet (:data:`_MARGINS`) in one batch."""
        poses_wp = np.ascontiguousarray(poses_wp, dtype=np.float64)
        key = (id(self.cell), self.tool.name, poses_wp.shape, poses_wp.tobytes())
        ref, known = _recent(_MARGINS, key, lambda: (weakref.ref(self.cell), {}))
        if ref() is not self.cell:                  # another cell where a dead one was
            ref, known = _MARGINS[key] = (weakref.ref(self.cell), {})
        keys = [None if a is None else np.float64(a).tobytes() for a in angles]
        todo = [i for i, k in enumerate(keys) if k not in known]
        if todo:
            got = self._margins(poses_wp, np.asarray(angles)[todo])
            for i, v in zip(todo, got):
                known[keys[i]] = v
        return np.array([known[k] for k in keys], dtype=float)

    def _margins(self, poses_wp: np.ndarray, angles: np.ndarray) -> np.ndarray:
        q = np.tile(self.cell.rest_q, (len(angles), 1))
        if self.cell.has_turntable:
            q[:, -1] = [self.cell.rest_q[-1] if a is None else a for a in angles]
        W = self.cell.world_to_workpiece(q)                                   # (A, 4, 4)
        P = (poses_wp @ self.to_flange)[:, :3, 3]                             # flange origins, workpiece frame
        v = np.matmul(P, W[:, :3, :3].transpose(0, 2, 1)) + W[:, None, :3, 3] - self.shoulder   # (A, N, 3)
        r = np.linalg.norm(v, axis=2)
        axis = self.cell.base_pose[:3, 2]
        rho = np.linalg.norm(v - (v @ axis)[..., None] * axis, axis=2)       # off the first joint's axis
        return np.minimum(np.min(self.reach - r, axis=1), np.min(rho - BASE_SINGULARITY_FRACTION * self.reach, axis=1))

    # ------------------------------------------------------------ analytic
    def analytic_solutions(self, F: np.ndarray) -> list[np.ndarray]:
        """Per flange target of F (N, 4, 4) (robot base frame) its finite analytic solutions
        (k, 6), read-only (remembered by target: :data:`_SOLUTIONS`)."""
        F = np.ascontiguousarray(F, dtype=np.float64).reshape(-1, 4, 4)
        raw = F.tobytes()
        keys = [raw[128 * i:128 * (i + 1)] for i in range(len(F))]
        sols = [_SOLUTIONS.get(k) for k in keys]
        miss = [i for i, s in enumerate(sols) if s is None]
        if miss:
            import ur_analytic_ik

            with _native_stdout_silenced():
                got = [ur_analytic_ik.ur5.inverse_kinematics(np.ascontiguousarray(F[i])) for i in miss]
            if len(_SOLUTIONS) + len(miss) > _SOLUTIONS_MAX:
                for k in list(_SOLUTIONS)[:max(len(_SOLUTIONS) // 2, len(_SOLUTIONS) + len(miss) - _SOLUTIONS_MAX)]:
                    del _SOLUTIONS[k]
            # all of them as one array (np.array of each pose's list of (6,) arrays costs more than the IK)
            counts = [len(s) for s in got]
            flat = [x for s in got for x in s]
            S = np.concatenate(flat).astype(float, copy=False).reshape(-1, 6) if flat else np.zeros((0, 6))
            finite = np.all(np.isfinite(S), axis=1)
            k = 0
            for i, n in zip(miss, counts):
                s, f = S[k:k + n], finite[k:k + n]
                k += n
                s = s.copy() if f.all() else s[f]
                s.setflags(write=False)
                sols[i] = _SOLUTIONS[keys[i]] = s
        return sols

    @staticmethod
    def _packed(sols: list[np.ndarray]):
        """sols and (S (N, M, 6), count (N,)): each pose's solutions in the first count rows of S."""
        N = len(sols)
        M = max([len(s) for s in sols] + [1])
        S = np.zeros((N, M, 6))
        count = np.zeros(N, np.int64)
        for i, s in enumerate(sols):
            S[i, :len(s)] = s
            count[i] = len(s)
        return sols, (S, count)

    def choose_branch(self, sols: list[np.ndarray], seed: np.ndarray, packed=None) -> tuple[np.ndarray, np.ndarray]:
        """Least-travel path through the solution sets (dynamic programme): q (N, 6), have (N,) bool.
        ``packed``: :meth:`_packed`'s arrays of sols, when known."""
        N = len(sols)
        have = np.array([len(s) > 0 for s in sols], dtype=bool)
        q = np.full((N, 6), np.nan)
        if not have.any():
            return q, have
        S, count = packed if packed is not None else self._packed(sols)[1]
        _least_travel_kernel(S, count, np.ascontiguousarray(seed[:6], dtype=np.float64), float(self.max_step),
                             np.ascontiguousarray(self.cell.lower[:6], dtype=np.float64),
                             np.ascontiguousarray(self.cell.upper[:6], dtype=np.float64), q)
        return q, have

    # ------------------------------------------------------------- numeric
    def dls(self, target_wp: np.ndarray, q0: np.ndarray, iters: int = 100, damping: float = 1e-2):
        """Damped least squares for one TCP pose (workpiece frame); turntable held. -> q, residual (2,)"""
        cell, na = self.cell, self.na
        q = q0.copy()
        lo, hi = cell.lower[:na], cell.upper[:na]
        best = (np.inf, q.copy(), np.array([np.inf, np.inf]))
        for _ in range(iters):
            P, J = cell.tool_jacobians(q[None], self.tool)
            e = np.concatenate([target_wp[:3, 3] - P[0, :3, 3], rotation_error(target_wp[:3, :3], P[0, :3, :3])])
            res = np.array([np.linalg.norm(e[:3]), np.linalg.norm(e[3:])])
            score = res[0] + DLS_ROTATION_WEIGHT_M * res[1]
            if score < best[0]:
                best = (score, q.copy(), res)
            if res[0] < DLS_DONE_M and res[1] < DLS_DONE_RAD:
                break
            A = J[0, :, :na]
            dq = A.T @ np.linalg.solve(A @ A.T + damping ** 2 * np.eye(6), e)
            n = np.abs(dq).max()
            if n > DLS_MAX_STEP_RAD:
                dq *= DLS_MAX_STEP_RAD / n
            q[:na] = np.clip(q[:na] + dq, lo, hi)
        return best[1], best[2]

    def residual(self, q: np.ndarray, poses_wp: np.ndarray) -> np.ndarray:
        P = self.cell.tool_poses(q, self.tool)
        return np.stack([np.linalg.norm(P[:, :3, 3] - poses_wp[:, :3, 3], axis=1),
                         np.linalg.norm(rotation_error(poses_wp[:, :3, :3], P[:, :3, :3]), axis=1)], 1)

    # -------------------------------------------------------------- a cut
    def solve(self, poses_wp, seed, angle, tol_m, tol_rad) -> IKResult:
        cell = self.cell
        N = len(poses_wp)
        q = np.tile(seed, (N, 1))
        if angle is not None:
            q[:, -1] = angle
        method = ["numeric"] * N
        have = np.zeros(N, bool)
        if self.analytic:
            F = np.ascontiguousarray(self.flange_targets(poses_wp, angle))
            sols, packed = _recent(_PACKED, F.tobytes(), lambda: self._packed(self.analytic_solutions(F)))
            qa, have = self.choose_branch(sols, seed, packed)
            q[have, :6] = qa[have]
            for i in np.flatnonzero(have):
                method[i] = "analytic"
        # numeric: from the nearest solved neighbour, walking outwards along the cut
        if not have.all():
            order = self._fill_order(have)
            for i, src in order:
                q0 = q[src].copy() if src is not None else seed.copy()
                if angle is not None:
                    q0[-1] = angle
                q[i], _ = self.dls(poses_wp[i], q0)
                have[i] = True
        res = self.residual(q, poses_wp)
        ok = (res[:, 0] <= tol_m) & (res[:, 1] <= tol_rad)
        ok &= np.all((q >= cell.lower - LIMIT_SLACK_RAD) & (q <= cell.upper + LIMIT_SLACK_RAD), axis=1)
        margin = float(self.margins(poses_wp, np.array([angle]))[0]) if N else 0.0
        return IKResult(q, ok, res, angle, margin, method)

    @staticmethod
    def _fill_order(have: np.ndarray):
        """(index, source index or None) so that every unsolved pose starts from a solved neighbour."""
        have = have.copy()
        out = []
        if not have.any():
            out.append((0, None))
            have[0] = True
        while not have.all():
            for i in np.flatnonzero(~have):
                if i > 0 and have[i - 1]:
                    out.append((i, i - 1))
                elif i + 1 < len(have) and have[i + 1]:
                    out.append((i, i + 1))
                else:
                    continue
            for i, _ in out:
                have[i] = True
        return out


def solve_cut(cell, tool, poses, q_seed=None, turntable: float | None | str = "auto", tol_m: float = 1e-5,
              tol_rad: float = 1e-4, candidates: int = 8) -> IKResult:
    """Joint vectors for one cut: TCP poses (N, 4, 4) of ``tool`` in the workpiece frame.

    q_seed (nq,) starts the branch choice (least travel from it; default the rest pose).
    turntable: "auto" picks the angle on the stepper grid with the most reach margin among those
    that reach every pose (ties: nearest to the seed's angle); a number (rad) fixes it.
    """
    poses = np.asarray(poses, dtype=float).reshape(-1, 4, 4)
    solver = _Solver(cell, tool)
    seed = cell.rest_q.copy() if q_seed is None else np.asarray(q_seed, dtype=float).copy()
    if not cell.has_turntable:
        return solver.solve(poses, seed, None, tol_m, tol_rad)
    if turntable != "auto" and turntable is not None:
        return solver.solve(poses, seed, float(cell.clamp_turntable(turntable)), tol_m, tol_rad)
    step = cell.turntable_step
    lo, hi = cell.lower[-1], cell.upper[-1]
    # one turn of grid angles around the seed's angle, inside the limits
    k = np.arange(-int(np.ceil(np.pi / step)), int(np.ceil(np.pi / step)) + 1)
    angles = cell.clamp_turntable(seed[-1]) + k * step
    angles = angles[(angles >= lo - 1e-12) & (angles <= hi + 1e-12)]
    m = solver.margins(poses, angles)
    # best margins first; among equal margins (to 0.1 mm) the one nearest the seed's angle
    order = np.lexsort((np.abs(angles - seed[-1]), -np.round(m, 4)))
    best = None
    for a in order[:candidates]:
        r = solver.solve(poses, seed, float(angles[a]), tol_m, tol_rad)
        if best is None or r.ok.sum() > best.ok.sum():
            best = r
        if r.ok.all():
            break
    return best


def ik_branches(cell, tool, poses, turntable: float | None = None):
    """Every analytic IK solution of TCP poses (N, 4, 4) of ``tool`` in the workpiece frame, the
    turntable at ``turntable`` (rad), by branch: the UR's shoulder (the arm reaching over the
    first joint's axis or not), elbow (sign of q3) and wrist (sign of q5), branch index
    4 shoulder + 2 elbow + wrist, so that a branch index means the same posture along a path.

    Returns q (N, 8, nq) and valid (N, 8) bool: a branch is valid where it exists and lies inside
    the joint limits (each joint shifted into them by the first of 0, -2 pi, 2 pi, -4 pi, 4 pi
    that fits). None when the cell's arm has no analytic IK (another robot than the shipped UR5
    or another flange).
    """
    out = ik_branches_many(cell, tool, [(poses, turntable)])
    return None if out is None else out[0]


def ik_branches_many(cell, tool, jobs: list):
    """:func:`ik_branches` of several sets of poses at once: ``jobs`` a list of (poses (N, 4, 4),
    turntable angle); per job (q (N, 8, nq), valid (N, 8)), the same as one call each (every
    pose's solutions are its own), or None without an analytic IK."""
    solver = _Solver(cell, tool)
    if not solver.analytic:
        return None
    na, nq = solver.na, cell.nq
    Fs, angles, Ws = [], [], {}
    for poses, turntable in jobs:
        poses = np.asarray(poses, dtype=float).reshape(-1, 4, 4)
        angle = None if not cell.has_turntable else float(turntable if turntable is not None else cell.rest_q[-1])
        if angle not in Ws:
            Ws[angle] = solver.workpiece(angle)
        Fs.append(solver.flange_targets(poses, angle, Ws[angle]))
        angles.append(angle)
    sizes = [len(F) for F in Fs]
    F = np.concatenate(Fs) if Fs else np.zeros((0, 4, 4))
    N = len(F)
    q = np.full((N, 8, nq), np.nan)
    sols = solver.analytic_solutions(F)
    count = np.array([len(s) for s in sols], dtype=np.int64)
    if count.any():
        pose = np.repeat(np.arange(N), count)
        S = np.concatenate([s for s in sols if len(s)])
        centre = F[:, :3, 3] - UR5_D6 * F[:, :3, 2]
        azimuth = np.arctan2(centre[:, 1], centre[:, 0])
        # the two shoulder solutions lie phi and pi - phi from the wrist centre's azimuth
        reach_over = np.abs(_wrap(S[:, 0] - azimuth[pose])) > 0.5 * np.pi
        b = 4 * reach_over + 2 * (S[:, 2] > 0) + (S[:, 4] > 0)
        q[pose, b, :na] = S
        # two solutions of one pose on one branch (a degenerate pose): the last, as one pose at a time
        key = pose * 8 + b
        if len(np.unique(key)) < len(key):
            for i in np.unique(pose[np.isin(key, key[np.flatnonzero(np.diff(np.sort(key)) == 0)])]):
                q[i, b[pose == i], :na] = S[pose == i]
    if cell.has_turntable:
        q[..., -1] = np.repeat(np.array(angles, dtype=float), sizes)[:, None]
    lo, hi = cell.lower[:na], cell.upper[:na]
    arm = q[..., :na]
    fit = np.full_like(arm, np.nan)
    for m in (0, -1, 1, -2, 2):
        v = arm + m * TWO_PI
        fits = np.isnan(fit) & (v >= lo - LIMIT_SLACK_RAD) & (v <= hi + LIMIT_SLACK_RAD)
        fit[fits] = v[fits]
    q[..., :na] = fit
    valid = np.all(np.isfinite(q), axis=2)
    out, k = [], 0
    for n in sizes:
        out.append((q[k:k + n], valid[k:k + n]))
        k += n
    return out


def solve_paths(cell, poses: np.ndarray, path_offsets: np.ndarray, path_tool: list, q_seed=None, **kw):
    """IK of every cut of a poses artefact, each seeded by the previous cut's last joint vector.

    poses (N, 4, 4) workpiece frame; path_offsets (P+1,); path_tool (P,) tool names.
    Returns q (N, nq), ok (N,), turntable angle per path (P,) (NaN without turntable), and
    unreachable: list of {"path": p, "index": i within the path, "position_error_m", "rotation_error_rad"}.
    """
    N = len(poses)
    q = np.zeros((N, cell.nq))
    ok = np.zeros(N, bool)
    angles = np.full(len(path_offsets) - 1, np.nan)
    bad = []
    seed = cell.rest_q.copy() if q_seed is None else np.asarray(q_seed, float)
    for p in range(len(path_offsets) - 1):
        a, b = int(path_offsets[p]), int(path_offsets[p + 1])
        if b <= a:
            continue
        r = solve_cut(cell, path_tool[p], poses[a:b], q_seed=seed, **kw)
        q[a:b], ok[a:b] = r.q, r.ok
        if r.turntable is not None:
            angles[p] = r.turntable
        for i in r.unreachable:
            bad.append({"path": p, "index": int(i), "position_error_m": float(r.residual[i, 0]),
                        "rotation_error_rad": float(r.residual[i, 1])})
        seed = r.q[-1]
    return q, ok, angles, bad
