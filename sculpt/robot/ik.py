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
from contextlib import contextmanager
from dataclasses import dataclass, field

import numpy as np

from .model import SHIPPED_ROBOTS, inverse_transform

TWO_PI = 2.0 * np.pi
UR5_D6 = 0.0823      #: m, the UR5's wrist centre to flange along the flange's z (its DH d6)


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


class _Solver:
    def __init__(self, cell, tool):
        self.cell = cell
        self.tool = cell.tool(tool)
        self.analytic = cell.urdf_path.resolve() == SHIPPED_ROBOTS["ur5"].resolve() and cell.flange_name == "tool0"
        self.to_flange = inverse_transform(self.tool.flange_to_tool)
        self.base_inv = inverse_transform(cell.base_pose)
        self.na = cell.arm_nq
        self.shoulder, self.reach = cell.shoulder, cell.arm_reach
        self.max_step = 1.0     # rad: a larger joint step between neighbouring poses is a branch flip

    # poses of the flange in the robot base frame for a turntable angle
    def flange_targets(self, poses_wp: np.ndarray, angle: float | None) -> np.ndarray:
        q = self.cell.rest_q.copy()
        if angle is not None:
            q[-1] = angle
        W = self.cell.world_to_workpiece(q[None])[0]
        return self.base_inv @ W @ poses_wp @ self.to_flange

    def margins(self, poses_wp: np.ndarray, angles: np.ndarray) -> np.ndarray:
        """(A,) least reach margin (m) of the cut over turntable angles (None: the cell's rest angle),
        all angles in one batch."""
        q = np.tile(self.cell.rest_q, (len(angles), 1))
        if self.cell.has_turntable:
            q[:, -1] = [self.cell.rest_q[-1] if a is None else a for a in angles]
        W = self.cell.world_to_workpiece(q)                                   # (A, 4, 4)
        P = (poses_wp @ self.to_flange)[:, :3, 3]                             # flange origins, workpiece frame
        v = np.matmul(P, W[:, :3, :3].transpose(0, 2, 1)) + W[:, None, :3, 3] - self.shoulder   # (A, N, 3)
        r = np.linalg.norm(v, axis=2)
        axis = self.cell.base_pose[:3, 2]
        rho = np.linalg.norm(v - (v @ axis)[..., None] * axis, axis=2)       # off the first joint's axis
        return np.minimum(np.min(self.reach - r, axis=1), np.min(rho - 0.1 * self.reach, axis=1))

    # ------------------------------------------------------------ analytic
    def analytic_solutions(self, F: np.ndarray) -> list[np.ndarray]:
        import ur_analytic_ik

        sols = []
        with _native_stdout_silenced():
            raw = [ur_analytic_ik.ur5.inverse_kinematics(np.ascontiguousarray(T)) for T in F]
        for s in raw:
            s = np.array(s, dtype=float).reshape(-1, 6)
            sols.append(s[np.all(np.isfinite(s), axis=1)])
        return sols

    def choose_branch(self, sols: list[np.ndarray], seed: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Least-travel path through the solution sets (dynamic programme): q (N, 6), have (N,) bool."""
        N = len(sols)
        have = np.array([len(s) > 0 for s in sols])
        q = np.full((N, 6), np.nan)
        idx = np.flatnonzero(have)
        if not len(idx):
            return q, have
        # DP over the poses that have solutions, wrapped joint differences
        cost = (_wrap(sols[idx[0]] - seed[:6]) ** 2).sum(1)
        back = []
        for a, b in zip(idx[:-1], idx[1:]):
            diff = _wrap(sols[b][:, None, :] - sols[a][None, :, :])                   # (nb, na, 6)
            step = (diff ** 2).sum(2) + 1e6 * (np.abs(diff).max(2) > self.max_step)  # a flip costs ~inf
            tot = step + cost[None, :]
            k = np.argmin(tot, axis=1)
            back.append(k)
            cost = tot[np.arange(len(k)), k]
        j = int(np.argmin(cost))
        chosen = [j]
        for k in reversed(back):
            j = int(k[j])
            chosen.append(j)
        chosen.reverse()
        lo, hi = self.cell.lower[:6], self.cell.upper[:6]
        prev = seed[:6]
        for i, j in zip(idx, chosen):
            v = prev + _wrap(sols[i][j] - prev)                       # continuous with the previous pose
            v = np.where(v > hi, v - TWO_PI, v)
            v = np.where(v < lo, v + TWO_PI, v)
            q[i] = v
            prev = v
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
            score = res[0] + 0.1 * res[1]
            if score < best[0]:
                best = (score, q.copy(), res)
            if res[0] < 1e-9 and res[1] < 1e-8:
                break
            A = J[0, :, :na]
            dq = A.T @ np.linalg.solve(A @ A.T + damping ** 2 * np.eye(6), e)
            n = np.abs(dq).max()
            if n > 0.3:
                dq *= 0.3 / n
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
            qa, have = self.choose_branch(self.analytic_solutions(self.flange_targets(poses_wp, angle)), seed)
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
        ok &= np.all((q >= cell.lower - 1e-9) & (q <= cell.upper + 1e-9), axis=1)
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
    solver = _Solver(cell, tool)
    if not solver.analytic:
        return None
    poses = np.asarray(poses, dtype=float).reshape(-1, 4, 4)
    N, na = len(poses), solver.na
    angle = None if not cell.has_turntable else float(turntable if turntable is not None else cell.rest_q[-1])
    F = solver.flange_targets(poses, angle)
    q = np.full((N, 8, cell.nq), np.nan)
    for i, sol in enumerate(solver.analytic_solutions(F)):
        if not len(sol):
            continue
        centre = F[i, :3, 3] - UR5_D6 * F[i, :3, 2]
        # the two shoulder solutions lie phi and pi - phi from the wrist centre's azimuth
        reach_over = np.abs(_wrap(sol[:, 0] - np.arctan2(centre[1], centre[0]))) > 0.5 * np.pi
        b = 4 * reach_over + 2 * (sol[:, 2] > 0) + (sol[:, 4] > 0)
        q[i, b, :na] = sol
    if cell.has_turntable:
        q[..., -1] = angle
    lo, hi = cell.lower[:na], cell.upper[:na]
    arm = q[..., :na]
    fit = np.full_like(arm, np.nan)
    for m in (0, -1, 1, -2, 2):
        v = arm + m * TWO_PI
        fits = np.isnan(fit) & (v >= lo - 1e-9) & (v <= hi + 1e-9)
        fit[fits] = v[fits]
    q[..., :na] = fit
    valid = np.all(np.isfinite(q), axis=2)
    return q, valid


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
