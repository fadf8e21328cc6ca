"""URScript programs from a timed trajectory: what a UR controller runs.

The timed trajectory (``timed.npz``: samples at the controller period) becomes
one or more URScript programs:

- a header comment with provenance (input hashes, sculpt version, cell name);
- ``set_tcp`` from :attr:`sculpt.robot.tool.Tool.flange_to_tool` (pose as x, y, z
  and an axis-angle rotation vector, URScript's ``p[...]``);
- a ``movej`` to the rest pose at the cell's safe joint speed;
- the motion as ``servoj(q, t=dt, lookahead_time, gain)`` over the samples
  (default) or as ``movej(q, t=dt, r=blend)`` (the paper's way, Section 6);
- turntable commands and tool changes at pauses between cuts.

Thinning (eq. 8). Between two motion targets the controller interpolates
linearly in joint space; for a joint step beta the tool sample point at
distance r from that axis leaves the intended arc by r (1 - cos(beta / 2)).
Instead of the paper's fixed radius estimate we measure the deviation
directly: forward kinematics of the linearly interpolated configurations
(``cell.tool_poses``) against forward kinematics of the timed samples at the
same instants, on the TCP and on the corners of the wire loop. Targets are
dropped from the control period up to a longer dt only while that deviation
stays below ``export.thin_tolerance_mm``.

Turntable. The table can only be commanded between cuts: during a cut its
angle must be constant and on the stepper grid (``turntable.step_deg``); the
error of snapping it to the grid is measured with forward kinematics like the
thinning deviation and must stay below the same tolerance. Each cut's angle
is unwrapped against the previous command (the equivalent angle modulo 360
degrees nearest to it, inside ``turntable.limits_deg``) so that the table
never turns the long way round between the cuts of a patch; between patches,
through the rest pose, the table turns as the trajectory does (it unwinds
there what the patch before wound). What runs is therefore not the trajectory's
own table angle off cut (it interpolates between cuts) but the commanded one:
held until the pause, turned there with the arm at rest. The motion is
re-checked on that commanded schedule, and the robot against the target at
every 2 degrees of each turn (:func:`check_turns`).

Pauses. Table turns, tool changes and program splits happen at a pause: of
the samples between two cuts where the arm is at rest (speed below what the
acceleration limit removes in one control period; retime stops the arm at
every join of its pieces), the one where the tool is farthest from the
workpiece origin. A tool change moves to the safe pose, asks the operator
with a ``popup`` and sets the new TCP, then returns to the pause pose.

Size. Controllers are reported to fail above about 2,500 motion targets, so
a job is split into several programs (one per patch and at most
``export.max_targets_per_program`` targets each); every program starts by a
``movej`` to the pose the previous one ended at, and an index document lists
them in order with their start and end poses.

Before anything is written, :func:`sculpt.export.checks.check_commanded` re-derives from the
programs' targets (as the controller interpolates them) the joint positions, speeds and
accelerations, the tool speed relative to the workpiece and where the table turns, and refuses
(:class:`~sculpt.core.errors.InfeasibleError`) programs that break the cell's limits; the timed
trajectory's own velocities only help to place the pauses.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from .. import __version__
from ..core.errors import InfeasibleError, UserError
from ..core.trajectory import runs
from .checks import check_commanded, commanded_motion
from ..robot.model import TURN_TIE_DEG

SEGMENT_FREE, SEGMENT_INTER, SEGMENT_CUT = 0, 1, 2
ARM_DOF = 6


# --------------------------------------------------------------------------
# small helpers


def rotation_vector(R: np.ndarray) -> np.ndarray:
    """Axis-angle vector (3,) of a rotation matrix (3, 3): what URScript poses use (rad)."""
    from scipy.spatial.transform import Rotation

    return Rotation.from_matrix(np.asarray(R, dtype=float)).as_rotvec()


def urscript_pose(T: np.ndarray, decimals: int = 6) -> str:
    """``p[x, y, z, rx, ry, rz]`` of a (4, 4) transform (metres, axis-angle radians)."""
    v = np.concatenate([T[:3, 3], rotation_vector(T[:3, :3])])
    return "p" + _vector(v, decimals)


def _num(x: float, decimals: int) -> str:
    s = f"{float(x):.{decimals}f}"
    if s.startswith("-") and float(s) == 0.0:
        s = s[1:]  # no "-0.000000": same bytes for the same pose
    return s


def _vector(v, decimals: int) -> str:
    return "[" + ", ".join(_num(x, decimals) for x in v) + "]"


def _as_joint_array(value, n: int, what: str) -> np.ndarray:
    a = np.atleast_1d(np.asarray(value, dtype=float))
    if a.size == 1:
        return np.full(n, float(a[0]))
    if a.size < n:
        raise UserError(f"expected {n} values (one per joint), found {a.size}", field=what)
    return a[:n]


def joint_accel_limit(cell, cell_cfg: dict) -> np.ndarray:
    """(nq,) joint acceleration limits (rad/s^2): the Cell's if it has them, else cell.json's."""
    lim = getattr(cell, "acceleration_limit", None)
    if lim is not None:
        return np.asarray(lim, dtype=float)
    return _as_joint_array(cell_cfg["limits"]["joint_accel_rad_s2"], cell.nq, "limits.joint_accel_rad_s2")


def turntable_settings(cell_cfg: dict) -> dict | None:
    """cell.json ``turntable`` with every default of the schema filled, its channel included
    (the loader does not descend into the ``oneOf`` of a nullable section)."""
    from ..core.artefacts import fill_defaults, load_schema

    tt = cell_cfg.get("turntable")
    if tt is None:
        return None
    root = load_schema("sculpt.cell", 1)
    tt = fill_defaults(tt, root["$defs"]["turntable"], root)
    tt["channel"] = fill_defaults(tt.get("channel") or {"kind": "socket"}, root["$defs"]["channel"], root)
    return tt


# --------------------------------------------------------------------------
# the timed trajectory in memory


@dataclass
class Timed:
    """The arrays of ``timed.npz`` that export needs (shapes: K samples, nq joints).

    ``tool_names`` maps ``tool_index`` to tool names (meta ``tools``).
    """

    t: np.ndarray            #: (K,) s
    q: np.ndarray            #: (K, nq) rad
    qd: np.ndarray           #: (K, nq) rad/s
    qdd: np.ndarray          #: (K, nq) rad/s^2
    segment: np.ndarray      #: (K,) 0 free, 1 inter, 2 cut
    cut_id: np.ndarray       #: (K,) -1 off cut
    patch_id: np.ndarray     #: (K,)
    tool_index: np.ndarray   #: (K,)
    tool_names: list[str]
    patch_names: list[str] = field(default_factory=list)
    control_period: float = 0.008

    @classmethod
    def from_arrays(cls, arrays: dict, meta: dict) -> "Timed":
        tools = [t["name"] if isinstance(t, dict) else str(t) for t in meta.get("tools", [])]
        return cls(
            t=np.asarray(arrays["t"], dtype=float), q=np.asarray(arrays["q"], dtype=float),
            qd=np.asarray(arrays["qd"], dtype=float), qdd=np.asarray(arrays["qdd"], dtype=float),
            segment=np.asarray(arrays["segment"]).astype(np.int64),
            cut_id=np.asarray(arrays["cut_id"]).astype(np.int64),
            patch_id=np.asarray(arrays["patch_id"]).astype(np.int64),
            tool_index=np.asarray(arrays["tool_index"]).astype(np.int64),
            tool_names=tools, patch_names=list(meta.get("patch_names", [])),
            control_period=float(meta.get("control_period_s", 0.008)),
        )

    @property
    def K(self) -> int:
        return int(self.t.size)

    def validate(self, nq: int, file=None) -> None:
        """Shapes and basic sanity (finite, strictly increasing time); UserError otherwise."""
        K = self.K
        if K < 2:
            raise UserError(f"expected at least 2 samples, found {K}", file=file, field="t")
        for name in ("q", "qd", "qdd"):
            a = getattr(self, name)
            if a.shape != (K, nq):
                raise UserError(f"expected shape ({K}, {nq}) for the cell's {nq} joints, found {a.shape}",
                                file=file, field=name)
            if not np.all(np.isfinite(a)):
                raise UserError("contains NaN or infinite values", file=file, field=name)
        for name in ("segment", "cut_id", "patch_id", "tool_index"):
            if getattr(self, name).shape != (K,):
                raise UserError(f"expected shape ({K},), found {getattr(self, name).shape}", file=file, field=name)
        if not np.all(np.isfinite(self.t)) or np.any(np.diff(self.t) <= 0):
            raise UserError("sample times must be finite and strictly increasing", file=file, field="t")
        bad = (self.tool_index < 0) | (self.tool_index >= len(self.tool_names))
        if bad.any():
            raise UserError(f"tool_index {int(self.tool_index[bad][0])} out of range of meta tools "
                            f"({len(self.tool_names)})", file=file, field="tool_index")


# --------------------------------------------------------------------------
# forward kinematics helpers


def loop_points(tool) -> np.ndarray:
    """(M, 3) points (tool frame) whose deviation is measured: the TCP and the loop's corners/ends."""
    return np.vstack([np.zeros((1, 3)), tool.centreline(4)])


def check_tool_poses(timed: Timed, arrays: dict, cell, tools: dict, file=None, tol: float = 1e-5) -> None:
    """The timed trajectory's recorded tool positions (``tool_position`` (K, 3), when present) must
    be this cell's forward kinematics of its q (same robot, base, turntable, workpiece, tools):
    checked on up to 200 evenly spread samples; UserError otherwise."""
    if "tool_position" not in arrays:
        return
    K = timed.K
    k = np.unique(np.linspace(0, K - 1, min(K, 200)).astype(int))
    worst = 0.0
    for ti in np.unique(timed.tool_index[k]):
        sel = k[timed.tool_index[k] == ti]
        P = cell.tool_poses(timed.q[sel], tools[timed.tool_names[ti]])[:, :3, 3]
        worst = max(worst, float(np.abs(P - np.asarray(arrays["tool_position"])[sel]).max()))
    if worst > tol:
        raise UserError(f"the trajectory's tool positions differ by {worst * 1e3:.3f} mm from this cell's forward "
                        "kinematics: it was planned for another cell (robot, base, turntable or workpiece pose)",
                        file=file, field="tool_position")


def motion_samples(timed: Timed, cell, tools: dict, spacing: float = 5e-4, step_rad: float = 0.01) -> np.ndarray:
    """Indices of the timed samples the export re-checks the motion at: every run's ends, and
    wherever the TCP has moved ``spacing`` (m, relative to the workpiece) or a joint ``step_rad``
    since the last one (the arm's far links move more than the tool does when the wrist turns)."""
    breaks = np.r_[True, (timed.segment[1:] != timed.segment[:-1]) | (timed.tool_index[1:] != timed.tool_index[:-1])]
    keep = breaks | np.r_[breaks[1:], True]
    travel = np.r_[0.0, np.cumsum(np.abs(np.diff(timed.q, axis=0)).max(axis=1))]
    keep[1:] |= np.floor(travel[1:] / step_rad) != np.floor(travel[:-1] / step_rad)
    for ti in np.unique(timed.tool_index):
        sel = np.flatnonzero(timed.tool_index == ti)
        P = cell.tool_poses(timed.q[sel], tools[timed.tool_names[ti]])[:, :3, 3]
        s = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(P, axis=0), axis=1))]
        keep[sel[1:][np.floor(s[1:] / spacing) != np.floor(s[:-1] / spacing)]] = True
    return np.flatnonzero(keep)


def _kind(timed: Timed, k: int) -> str:
    return {0: "free motion", 1: "approach/retract", 2: "cut"}.get(int(timed.segment[k]), "?")


def check_target_clearance(timed: Timed, cell, tools: dict, clay, gouge_tolerance: float, file=None,
                           samples: np.ndarray | None = None) -> dict:
    """Re-check the wire along the motion the robot will make (the timed samples, not the
    optimiser's points and between-point samples) against the target.

    clay : :class:`sculpt.geometry.clay.Clay` of the target (workpiece frame). At the
    ``samples`` (default :func:`motion_samples`) the wire (centre-line samples, less its radius)
    may lie at most ``gouge_tolerance`` (m) inside the target (the handle is one of the robot's
    spheres: :func:`check_robot_clearance`). Raises :class:`InfeasibleError` naming the first
    sample that breaks it; returns the figures (least wire clearance, m, and the number of samples
    checked).
    """
    idx = motion_samples(timed, cell, tools) if samples is None else samples
    least = (np.inf, -1)
    for ti in np.unique(timed.tool_index[idx]):
        tool = tools[timed.tool_names[ti]]
        sel = idx[timed.tool_index[idx] == ti]
        r = 0.5 * tool.wire_diameter
        for a in range(0, len(sel), 4096):
            chunk = sel[a:a + 4096]
            X = cell.tool_positions(timed.q[chunk], tool, tool.samples())
            dT = clay.query(X.reshape(-1, 3), 0.01 + r)[0].reshape(len(chunk), -1) - r
            k = np.unravel_index(np.argmin(dT), dT.shape)
            if dT[k] < least[0]:
                least = (float(dT[k]), int(chunk[k[0]]))
    d, k = least
    if d < -gouge_tolerance - 1e-12:
        raise InfeasibleError(
            f"the robot's motion between the optimised waypoints cuts {-d * 1e3:.2f} mm into the target "
            f"with the tool's wire at t = {timed.t[k]:.3f} s ({_kind(timed, k)}, cut {int(timed.cut_id[k])}; "
            f"allowed {gouge_tolerance * 1e3:.2f} mm); no program written", file=file)
    return {"checked_samples": int(len(idx)), "least_wire_clearance_m": d}


def check_robot_clearance(timed: Timed, cell, tools: dict, target=None, file=None,
                          samples: np.ndarray | None = None) -> dict:
    """Re-check the robot's spheres (arm and tool handle) along the timed motion: against the
    cell's obstacles, each other and, with a ``target`` (:class:`sculpt.geometry.clay.Clay`),
    the target itself. The optimiser checks its points only; this checks the motion the robot
    makes, at the ``samples`` (default :func:`motion_samples`). Raises :class:`InfeasibleError`
    naming the first class and sample below zero; returns the least clearance per class (m) and
    the number of samples checked."""
    from ..robot.clearance import sphere_clearances

    idx = motion_samples(timed, cell, tools) if samples is None else samples
    least: dict = {}
    for ti in np.unique(timed.tool_index[idx]):
        tool = tools[timed.tool_names[ti]]
        sel = idx[timed.tool_index[idx] == ti]
        for a in range(0, len(sel), 2048):
            chunk = sel[a:a + 2048]
            for name, (d, k) in sphere_clearances(cell, tool, target, timed.q[chunk], against="target").items():
                if d < least.get(name, (np.inf, -1))[0]:
                    least[name] = (d, int(chunk[k]))
    what = {"obstacles": "an obstacle of the cell", "self": "itself", "target": "the target"}
    for name, (d, k) in least.items():
        if d < -1e-12:
            raise InfeasibleError(
                f"the robot's motion between the optimised waypoints runs {-d * 1e3:.2f} mm into {what[name]} "
                f"at t = {timed.t[k]:.3f} s ({_kind(timed, k)}, cut {int(timed.cut_id[k])}); no program written",
                file=file)
    return {"checked_samples": int(len(idx)), **{f"least_{n}_clearance_m": v[0] for n, v in sorted(least.items())}}


def turn_configurations(plan: "Plan", step_rad: float, max_turn: float = np.radians(2.0)):
    """The configurations the cell passes through while the table turns at the pauses: per
    turntable action, the arm held at its pause sample and the table from the previous command to
    the new one, every ``max_turn`` rad and at both ends. Returns q (M, nq) and the pause sample of
    each (M,)."""
    from ..optimise.free_motion import turn_configurations as held_arm_turns

    turns = [(k, (act.step - act.delta) * step_rad, act.step * step_rad)
             for k in sorted(plan.actions) for act in plan.actions[k] if act.kind == "turntable"]
    return held_arm_turns(plan.q_cmd, turns, max_turn)


def check_turns(commanded: Timed, plan: "Plan", cell, cell_cfg: dict, tools: dict, target, file=None) -> dict:
    """Re-check the robot's spheres against the target while the table turns at the pauses (the
    arm at rest, the clay moving past it; the wire is held clear there when the pause is placed).
    Raises :class:`InfeasibleError` naming the pause; returns {"least_turn_target_clearance_m"}."""
    from ..robot.clearance import sphere_clearance_arrays

    tt = turntable_settings(cell_cfg) if cell.nq > ARM_DOF else None
    if tt is None:
        return {}
    Q, at = turn_configurations(plan, np.radians(tt["step_deg"]))
    if not len(Q):
        return {}
    least = np.full(len(Q), np.inf)
    for ti in np.unique(plan.tool_at[at]):
        sel = np.flatnonzero(plan.tool_at[at] == ti)
        d = sphere_clearance_arrays(cell, tools[commanded.tool_names[ti]], target, Q[sel], against="target")
        least[sel] = d["target"]
    j = int(np.argmin(least))
    if least[j] < -1e-12:
        k = int(at[j])
        nxt = k + int(np.argmax(commanded.segment[k:] == SEGMENT_CUT))
        raise InfeasibleError(
            f"the robot runs {-least[j] * 1e3:.2f} mm into the target while the table turns at t = "
            f"{commanded.t[k]:.3f} s (before cut {int(commanded.cut_id[nxt])}; "
            f"table at {np.degrees(Q[j, ARM_DOF]):.1f} deg); no program written", file=file)
    return {"least_turn_target_clearance_m": float(least[j])}


# --------------------------------------------------------------------------
# limits


def timed_figures(timed: Timed, cell, cell_cfg: dict, tools: dict) -> dict:
    """The timed trajectory's own figures for the report (SI units): largest |qd| and |qdd| per
    joint, the limits, peak tool speeds relative to the workpiece on and off cut, cut time and
    the fraction of it inside the cut-speed window (whose lower bound is not a hard limit: the
    tool starts and stops inside cuts). They describe what the export was given; what it
    commands is re-checked by :func:`sculpt.export.checks.check_commanded`."""
    tol = float(cell_cfg["export"]["limit_tolerance"])
    lim = cell_cfg["limits"]
    vmax = np.asarray(cell.velocity_limit, float)
    amax = joint_accel_limit(cell, cell_cfg)
    speed = tool_speed(timed, cell, tools)
    cut = timed.segment == SEGMENT_CUT
    vcut_min = lim["cut_speed_min_mm_s"] * 1e-3
    dt = np.gradient(timed.t)
    cut_time = float(dt[cut].sum())
    inside = cut & (speed >= vcut_min * (1 - tol))
    return {
        "max_abs_qd_rad_s": np.abs(timed.qd).max(axis=0).tolist(),
        "max_abs_qdd_rad_s2": np.abs(timed.qdd).max(axis=0).tolist(),
        "velocity_limit_rad_s": vmax.tolist(),
        "accel_limit_rad_s2": amax.tolist(),
        "peak_cut_speed_mm_s": float(speed[cut].max() * 1e3) if cut.any() else 0.0,
        "peak_free_speed_mm_s": float(speed[~cut].max() * 1e3) if (~cut).any() else 0.0,
        "cut_time_s": cut_time,
        "cut_time_in_window_fraction": float(dt[inside].sum() / cut_time) if cut_time > 0 else 1.0,
    }


def tool_speed(timed: Timed, cell, tools: dict) -> np.ndarray:
    """(K,) speed of the TCP relative to the workpiece (m/s), from the tool Jacobian: |J_lin qd|."""
    speed = np.zeros(timed.K)
    data = cell.make_data() if hasattr(cell, "make_data") else None
    for ti in np.unique(timed.tool_index):
        idx = np.flatnonzero(timed.tool_index == ti)
        tool = tools[timed.tool_names[ti]]
        _, J = cell.tool_jacobians(timed.q[idx], tool, data=data)
        v = np.einsum("kij,kj->ki", J[:, :3, :], timed.qd[idx])
        speed[idx] = np.linalg.norm(v, axis=1)
    return speed


# --------------------------------------------------------------------------
# turntable plan


def turntable_steps(angles_rad: np.ndarray, step_deg: float, limits_deg, start_step: int, follow=None,
                    start_rad: float | None = None) -> np.ndarray:
    """Step indices (C,) for cut angles (C,) (rad): snapped to the grid and unwrapped.

    Each cut's angle is replaced by the angle modulo one turn (whole steps
    when 360 / step_deg is an integer) nearest to the previous command,
    among those inside ``limits_deg`` (the angle itself where it is at most
    TURN_TIE_DEG farther: about a half turn goes the way the trajectory turns);
    the first is unwrapped against ``start_step``. So the table never turns
    more than half a turn (and TURN_TIE_DEG) between two cuts unless a limit
    forces it.

    ``follow`` (C,) bool: the cuts reached through the rest pose (a patch's first): there the
    command turns by the trajectory's own turn from the angle before (``start_rad`` for the
    first, default the start step's angle) wherever the limits allow, however long: at the rest
    pose the trajectory unwinds what the patch before wound the table (the bunny's left side ended
    at -315 deg and turned back to 0 deg; the short way, to -360 deg, left the next patch a turn
    low, where its own turns ran into the limit and had to go the other way, into the target).
    """
    step = np.radians(step_deg)
    per_turn = 360.0 / step_deg
    raw = np.rint(np.asarray(angles_rad, float) / step).astype(np.int64)
    follow = np.zeros(len(raw), bool) if follow is None else np.asarray(follow, bool)
    lo, hi = np.ceil(limits_deg[0] / step_deg - 1e-9), np.floor(limits_deg[1] / step_deg + 1e-9)
    exact_turn = abs(per_turn - round(per_turn)) < 1e-9
    out = np.empty_like(raw)
    prev = int(start_step)
    prev_raw = prev if start_rad is None else int(np.rint(start_rad / step))
    for c, n in enumerate(raw):
        kept = prev + int(n - prev_raw)              # the trajectory's own turn from the command before
        prev_raw = int(n)
        if follow[c] and lo <= kept <= hi:
            n = kept
        elif exact_turn:
            turn = int(round(per_turn))
            cands = n + turn * np.arange(-4, 5)
            cands = cands[(cands >= lo) & (cands <= hi)]
            if cands.size == 0:
                raise InfeasibleError(f"turntable angle {np.degrees(n * step):.2f} deg of cut {c} is outside "
                                      f"the table's limits {list(limits_deg)} deg", field="turntable.limits_deg")
            d = np.abs(cands - prev)
            # about a half turn either way: the way the trajectory turns (its own angle), the way
            # the optimiser checked the wire's sweep (the bunny's right side turned 46.8 -> -135
            # deg, and the other way, 3.6 deg shorter, swept the handle 2.3 mm into the target)
            own = n in cands and abs(n - prev) <= d.min() + TURN_TIE_DEG / step_deg
            n = n if own else int(cands[np.argmin(d)])
        elif not (lo <= n <= hi):
            raise InfeasibleError(f"turntable angle {np.degrees(n * step):.2f} deg of cut {c} is outside "
                                  f"the table's limits {list(limits_deg)} deg", field="turntable.limits_deg")
        out[c] = n
        prev = int(n)
    return out


# --------------------------------------------------------------------------
# thinning


def thin_stretch(q: np.ndarray, t: np.ndarray, cell, tool, P_tool: np.ndarray, tol: float, max_dt: float,
                 data=None) -> tuple[np.ndarray, float]:
    """Targets of one stretch of samples, thinned under linear joint interpolation (eq. 8).

    Parameters
    ----------
    q : (L, nq) joint samples as commanded (table at its commanded angle), rad
    t : (L,) times (s)
    P_tool : (M, 3) tool-frame points whose deviation counts (TCP, loop corners), m
    tol : largest allowed deviation (m); max_dt : longest time between two targets (s)

    Returns
    -------
    targets : (N,) indices into the stretch, first 0 and last L-1
    deviation : largest deviation (m), by exact forward kinematics, of any sample's points
        from where linear joint interpolation between its two targets puts them at its time

    Greedy on the linearised deviation |J_p (q_lin - q_k)| (point Jacobians of the samples,
    one batched pass): from each target the next is the farthest sample (doubling, then
    bisection) keeping every sample in between under 0.8 tol. Then the exact check: forward
    kinematics of every interpolated sample (one batched pass); an interval over ``tol`` gets
    its middle sample as an extra target, until none is.
    """
    L = len(t)
    if L == 1:
        return np.array([0]), 0.0
    X, JX = cell.tool_points(q, tool, P_tool, data=data)      # (L, M, 3), (L, M, 3, nq)
    lin_tol = 0.8 * tol

    def dev_lin(i: int, j: int) -> float:
        if j - i < 2:
            return 0.0
        s = (t[i + 1:j] - t[i]) / (t[j] - t[i])
        e = q[i] + s[:, None] * (q[j] - q[i]) - q[i + 1:j]
        d = np.einsum("kmcn,kn->kmc", JX[i + 1:j], e)
        return float(np.sqrt((d * d).sum(axis=2).max()))

    targets = [0]
    i = 0
    while i < L - 1:
        limit = int(np.searchsorted(t, t[i] + max_dt * (1 + 1e-9), side="right") - 1)
        limit = max(i + 1, min(L - 1, limit))
        good, step, bad = i + 1, 1, None
        while good < limit:
            cand = min(limit, i + 2 * step)
            if dev_lin(i, cand) <= lin_tol:
                good, step = cand, 2 * step
            else:
                bad = cand
                break
        if bad is not None:
            while bad - good > 1:
                mid = (good + bad) // 2
                if dev_lin(i, mid) <= lin_tol:
                    good = mid
                else:
                    bad = mid
        targets.append(good)
        i = good

    tg = np.asarray(targets, dtype=np.int64)
    while True:
        dev = interval_deviation(q, t, tg, X, cell, tool, P_tool, data)
        over = np.flatnonzero(dev > tol)
        if over.size == 0:
            return tg, float(dev.max()) if dev.size else 0.0
        mids = (tg[over] + tg[over + 1]) // 2
        tg = np.unique(np.concatenate([tg, mids]))


def interval_deviation(q, t, targets, X, cell, tool, P_tool, data=None) -> np.ndarray:
    """(N-1,) largest distance (m) of the points ``P_tool`` between consecutive targets: forward
    kinematics of each interior sample's linearly interpolated configuration against ``X``
    (L, M, 3), the points at the samples."""
    L = len(t)
    seg = np.searchsorted(targets, np.arange(L), side="right") - 1      # interval of each sample
    seg = np.clip(seg, 0, len(targets) - 2)
    a, b = targets[seg], targets[seg + 1]
    interior = (np.arange(L) > a) & (np.arange(L) < b)
    out = np.zeros(len(targets) - 1)
    if not interior.any():
        return out
    k = np.flatnonzero(interior)
    s = (t[k] - t[a[k]]) / (t[b[k]] - t[a[k]])
    ql = q[a[k]] + s[:, None] * (q[b[k]] - q[a[k]])
    d = np.linalg.norm(cell.tool_positions(ql, tool, P_tool, data=data) - X[k], axis=2).max(axis=1)
    np.maximum.at(out, seg[k], d)
    return out


# --------------------------------------------------------------------------
# the plan: targets, pauses, actions, programs


@dataclass
class Action:
    """Something the program does at a pause, after reaching the pause's sample (at rest)."""

    kind: str          #: "turntable" | "tool_change"
    sample: int        #: sample index of the pause
    step: int = 0      #: turntable: absolute step index to go to
    delta: int = 0     #: turntable: steps from the previous command (signed)
    tool: str = ""     #: tool_change: the tool to mount


@dataclass
class Plan:
    """Everything the program text is made of, before formatting."""

    targets: np.ndarray                 #: (N,) sample indices, increasing
    q_cmd: np.ndarray                   #: (K, nq) samples with the table at its commanded angle
    actions: dict                       #: sample index -> list[Action]
    split_after: list                   #: sample indices where a program ends (the next starts there)
    tool_at: np.ndarray                 #: (K,) index into tool_names of the mounted tool
    blend: np.ndarray                   #: (N,) movej blend radius at each target (m)
    figures: dict


def sweep_clearance(cell, q: np.ndarray, tool, clay, step_from: int, step_to: int, step_rad: float,
                    data=None, max_turn: float = np.radians(2.0)) -> np.ndarray:
    """(C,) smallest signed distance (m) from the tool's wire and handle to ``clay`` (a
    :class:`sculpt.geometry.surface.SurfaceDistance` of the target in the workpiece frame), for each arm
    configuration q (C, nq) held while the table turns from ``step_from`` to ``step_to``
    (checked every ``max_turn`` rad and at both ends; the table column of q is replaced)."""
    P = np.vstack([tool.samples(), tool.handle_spheres()[:, :3]])
    r = np.concatenate([np.full(len(tool.samples()), 0.5 * tool.wire_diameter), tool.handle_spheres()[:, 3]])
    a0, a1 = step_from * step_rad, step_to * step_rad
    n = max(2, int(np.ceil(abs(a1 - a0) / max_turn)) + 1) if step_rad else 1
    angles = np.linspace(a0, a1, n)
    out = np.full(len(q), np.inf)
    for ang in angles:
        qq = np.array(q, float)
        if qq.shape[1] > ARM_DOF:
            qq[:, ARM_DOF] = ang
        X = cell.tool_positions(qq, tool, P, data=data)                     # (C, M, 3)
        d = clay.signed(X.reshape(-1, 3))[0].reshape(len(q), -1) - r
        out = np.minimum(out, d.min(axis=1))
    return out


def plan_export(timed: Timed, cell, cell_cfg: dict, tools: dict, file=None, clay=None) -> Plan:
    """Thin targets, place pauses, plan the turntable and tool changes, split into programs.

    ``clay``: optional :class:`sculpt.geometry.surface.SurfaceDistance` of the target mesh (workpiece
    frame), to place the pauses where the tool clears it most while the table turns."""
    from ..core import log

    ex = cell_cfg["export"]
    tol = float(ex["thin_tolerance_mm"]) * 1e-3
    K = timed.K
    nq = cell.nq
    has_table = bool(getattr(cell, "has_turntable", nq > ARM_DOF))
    data = cell.make_data() if hasattr(cell, "make_data") else None
    amax = joint_accel_limit(cell, cell_cfg)

    cut_mask = timed.segment == SEGMENT_CUT
    cuts = runs(cut_mask, timed.cut_id)
    # the mounted tool: each cut's tool; off cut, the tool of the next cut (the previous one after the last)
    tool_at = timed.tool_index.copy()
    for (a, b) in cuts:
        tool_at[a:b] = timed.tool_index[a]

    # turntable: one step index per cut, snapped to the grid and unwrapped
    q_cmd = timed.q.copy()
    figures: dict = {"cuts": len(cuts)}
    actions: dict = {}
    tt = turntable_settings(cell_cfg) if has_table else None
    steps, start_step = None, 0
    if tt is not None and cuts:
        step_rad = np.radians(tt["step_deg"])
        cut_angle = np.array([np.median(timed.q[a:b, ARM_DOF]) for a, b in cuts])
        start_step = int(np.rint(timed.q[0, ARM_DOF] / step_rad))
        # a patch's first cut is reached through the rest pose, where the trajectory's own turn holds
        first_of_patch = np.array([c == 0 or timed.patch_id[a] != timed.patch_id[cuts[c - 1][0]]
                                   for c, (a, _) in enumerate(cuts)])
        steps = turntable_steps(cut_angle, tt["step_deg"], tt["limits_deg"], start_step, first_of_patch,
                                timed.q[0, ARM_DOF])

    # pauses between cuts: where the trajectory turns the table (its stop); else, among the
    # off-cut samples of each gap where the arm is at rest, the one where the tool (the next
    # cut's) clears the target mesh most while the table turns from the previous cut's angle to
    # the next (with ``clay``), else the one where the tool is farthest from the workpiece origin;
    # the slowest sample if none is at rest (refused below); the cut's first sample if the gap is empty
    excess = (np.abs(timed.qd) - amax * timed.control_period).max(axis=1)
    gaps = []
    prev_end = 0
    for (a, b) in cuts:
        gaps.append((prev_end, a))
        prev_end = b
    pause, clearance = [], []
    # gap -> the samples where the trajectory turns the table before its last turn there, and the
    # steps it turns to: a free run between patches turns it twice (to the rest angle, then to the
    # next cut's), and the motion between the two turns was planned at the angle between them
    vias: dict = {}
    for c, ((g0, g1), (a, b)) in enumerate(zip(gaps, cuts)):
        if g1 <= g0:
            pause.append(int(a))
            continue
        rest = np.flatnonzero(excess[g0:g1] <= 1e-9) + g0
        if rest.size == 0:
            pause.append(int(g0 + np.argmin(excess[g0:g1])))
            continue
        tool = tools[timed.tool_names[timed.tool_index[a]]]
        # where the trajectory turns the table itself (its stop: the timed table jumps there with
        # the arm at rest), the pause is there: the motion before and after was planned so
        if tt is not None and len(rest):
            # (a jump of half a grid step in one period: no motion at rest moves it that fast)
            k = rest[rest > 0]
            turn = k[np.abs(timed.q[k, ARM_DOF] - timed.q[k - 1, ARM_DOF]) > 0.5 * np.radians(tt["step_deg"])]
            if len(turn) > 1 and steps is not None:
                prev = start_step if c == 0 else int(steps[c - 1])
                was = timed.q[0, ARM_DOF] if c == 0 else cut_angle[c - 1]
                via_steps = []
                for v in turn[:-1]:
                    prev = int(turntable_steps(timed.q[v:v + 1, ARM_DOF], tt["step_deg"], tt["limits_deg"], prev,
                                               first_of_patch[c:c + 1], was)[0])
                    was = timed.q[v, ARM_DOF]
                    via_steps.append(prev)
                vias[c] = (turn[:-1].tolist(), via_steps)
            rest = turn[-1:] if len(turn) else rest
        if clay is not None:
            old = start_step if c == 0 else int(steps[c - 1]) if steps is not None else 0
            if c in vias:
                old = vias[c][1][-1]
            new = int(steps[c]) if steps is not None else 0
            d = sweep_clearance(cell, timed.q[rest], tool, clay, old, new,
                                np.radians(tt["step_deg"]) if tt else 0.0, data)
            best = int(np.argmax(d))
            clearance.append(float(d[best]))
            # without a turn the pause only has to be a rest (the cut's own ends touch the target by design)
            if d[best] < 0 and old != new:
                raise InfeasibleError(
                    f"before cut {int(timed.cut_id[a])} (t = {timed.t[a]:.3f} s): no pose where the arm rests "
                    f"between the cuts keeps the tool out of the target while the table turns (best "
                    f"{d[best] * 1e3:.1f} mm)", file=file, field="q")
            pause.append(int(rest[best]))
        else:
            far = np.linalg.norm(cell.tool_poses(timed.q[rest], tool, data=data)[:, :3, 3], axis=1)
            pause.append(int(rest[np.argmax(far)]))
    if clearance:
        figures["pause_clearance_mm"] = [c * 1e3 for c in clearance]
    for c, (p, (a, b)) in enumerate(zip(pause, cuts)):
        tool_at[p:a] = timed.tool_index[a]
    if cuts:
        tool_at[cuts[-1][1]:] = timed.tool_index[cuts[-1][0]]
        tool_at[:pause[0]] = timed.tool_index[cuts[0][0]]
        for c in range(1, len(cuts)):
            tool_at[cuts[c - 1][1]:pause[c]] = timed.tool_index[cuts[c - 1][0]]

    # the table holds each command from its pause to the next pause; during cuts that must be
    # what the trajectory planned (on the grid, constant)
    if steps is not None:
        bounds = pause + [K]
        q_cmd[:bounds[0], ARM_DOF] = start_step * step_rad
        snap_dev = 0.0
        prev = start_step
        for c, (a, b) in enumerate(cuts):
            q_cmd[bounds[c]:bounds[c + 1], ARM_DOF] = steps[c] * step_rad
            tool = tools[timed.tool_names[timed.tool_index[a]]]
            P = loop_points(tool)
            err = np.linalg.norm(cell.tool_positions(timed.q[a:b], tool, P, data=data)
                                 - cell.tool_positions(q_cmd[a:b], tool, P, data=data), axis=2).max()
            if err > tol:
                raise InfeasibleError(
                    f"cut {int(timed.cut_id[a])}: the turntable angle is not constant on the "
                    f"{tt['step_deg']:g} deg step grid during the cut (snapping it to "
                    f"{np.degrees(steps[c] * step_rad):.2f} deg moves the tool by {err * 1e3:.3f} mm, "
                    f"tolerance {tol * 1e3:g} mm); the trajectory must hold the table on the grid while cutting",
                    file=file, field="q")
            snap_dev = max(snap_dev, float(err))
            for v, n in zip(*vias.get(c, ((), ()))):
                actions.setdefault(v, []).append(Action("turntable", v, step=int(n), delta=int(n - prev)))
                prev = int(n)
            if c == 0 or steps[c] != prev:
                actions.setdefault(pause[c], []).append(
                    Action("turntable", pause[c], step=int(steps[c]), delta=int(steps[c] - prev)))
            prev = int(steps[c])
        for c, (vs, ns) in vias.items():        # the table's commands between the turns of one gap
            for i, (v, n) in enumerate(zip(vs, ns)):
                q_cmd[v:(vs[i + 1] if i + 1 < len(vs) else pause[c]), ARM_DOF] = n * step_rad
        figures["turntable_snap_deviation_mm"] = snap_dev * 1e3
        figures["turntable_steps"] = [int(s) for s in steps]
        figures["turntable_start_step"] = start_step
        figures["turntable_total_steps"] = int(sum(abs(act.delta) for acts in actions.values() for act in acts
                                                   if act.kind == "turntable"))

    # tool changes at the pause before the first cut with another tool
    for c in range(1, len(cuts)):
        a_prev, a = cuts[c - 1][0], cuts[c][0]
        if timed.tool_index[a] != timed.tool_index[a_prev]:
            actions.setdefault(pause[c], []).insert(
                0, Action("tool_change", pause[c], tool=timed.tool_names[timed.tool_index[a]]))

    # program splits per patch
    split_after: list[int] = []
    if ex["split_per_patch"]:
        for c in range(1, len(cuts)):
            if timed.patch_id[cuts[c][0]] != timed.patch_id[cuts[c - 1][0]]:
                split_after.append(pause[c])

    # the arm must be at rest where it stops (pauses with actions, program ends)
    stops = sorted(set(actions) | set(split_after) | {K - 1})
    hold = np.abs(timed.qd[stops]) - amax * timed.control_period
    bad = np.flatnonzero((hold > 1e-9).any(axis=1))
    if bad.size:
        k = stops[bad[0]]
        raise InfeasibleError(
            f"the arm must stop at sample {k} (t = {timed.t[k]:.3f} s) for a turntable turn, tool change or "
            f"program end, but the timed trajectory moves there at {np.abs(timed.qd[k]).max():.4f} rad/s "
            f"(more than one control period of acceleration, {amax.min() * timed.control_period:.4f} rad/s); "
            f"retime must bring the arm to rest between cuts", file=file, field="qd")

    # thinning per stretch: breaks at cut boundaries, pauses and program splits
    breaks = {0, K - 1} | set(stops) | set(pause)
    for a, b in cuts:
        breaks |= {a, b - 1}
    breaks = sorted(breaks)
    max_dt = float(ex["max_target_dt_s"])
    targets = [0]
    worst_cut, worst_free = 0.0, 0.0
    log.progress(f"export-urscript: thinning {K} samples in {len(breaks) - 1} stretches")
    for s0, s1 in zip(breaks[:-1], breaks[1:]):
        tool = tools[timed.tool_names[tool_at[s0 + 1 if s1 > s0 else s0]]]
        P = loop_points(tool)
        seg = slice(s0, s1 + 1)
        idx, worst = thin_stretch(q_cmd[seg], timed.t[seg], cell, tool, P, tol, max_dt, data)
        targets.extend((s0 + idx[1:]).tolist())
        if cut_mask[s0 + 1 if s1 > s0 else s0]:
            worst_cut = max(worst_cut, worst)
        else:
            worst_free = max(worst_free, worst)
    targets = np.asarray(targets, dtype=np.int64)

    blend = np.zeros(targets.size)
    if ex["motion"] == "movej":
        blend = blend_radii(targets, q_cmd, timed, cell, tools, tool_at, ex, set(stops), data)

    figures.update({
        "samples": K,
        "targets": int(targets.size),
        "thin_tolerance_mm": tol * 1e3,
        "thin_deviation_cut_mm": worst_cut * 1e3,
        "thin_deviation_free_mm": worst_free * 1e3,
        "thin_deviation_mm": max(worst_cut, worst_free) * 1e3,
        "mean_target_dt_s": float(np.diff(timed.t[targets]).mean()) if targets.size > 1 else 0.0,
        "max_target_dt_s": float(np.diff(timed.t[targets]).max()) if targets.size > 1 else 0.0,
        "pauses": [int(p) for p in pause],
        "max_blend_radius_mm": float(blend.max() * 1e3) if blend.size else 0.0,
    })
    return Plan(targets=targets, q_cmd=q_cmd, actions=actions, split_after=split_after,
                tool_at=tool_at, blend=blend, figures=figures)


def blend_radii(targets, q_cmd, timed, cell, tools, tool_at, ex, stops, data=None) -> np.ndarray:
    """(N,) movej blend radius at each target (m).

    ``blend_radius_mm``, but never more than ``blend_fraction_max`` of the shorter neighbouring
    segment's TCP path length (overlapping blends make the controller stop), and never more than
    ``2 tol / sin(alpha / 2)`` for a TCP turning angle alpha at the target: a quadratic blend
    that starts r before the corner passes 0.5 r sin(alpha / 2) from it, which so stays within
    the thinning tolerance. 0 at the first and last target, at stops and where the segment kind
    changes (cut boundaries)."""
    N = targets.size
    P = np.zeros((N, 3))
    for ti in np.unique(tool_at[targets]):
        sel = tool_at[targets] == ti
        P[sel] = cell.tool_poses(q_cmd[targets[sel]], tools[timed.tool_names[ti]], data=data)[:, :3, 3]
    d = np.diff(P, axis=0)
    seg_len = np.linalg.norm(d, axis=1)
    r = np.full(N, float(ex["blend_radius_mm"]) * 1e-3)
    frac = float(ex["blend_fraction_max"])
    tol = float(ex["thin_tolerance_mm"]) * 1e-3
    if N > 2:
        u = d / np.maximum(seg_len, 1e-12)[:, None]
        cos_a = np.clip(np.einsum("ij,ij->i", u[:-1], u[1:]), -1.0, 1.0)
        sin_half = np.sqrt(0.5 * (1.0 - cos_a))                      # sin(alpha / 2)
        r[1:-1] = np.minimum(r[1:-1], frac * np.minimum(seg_len[:-1], seg_len[1:]))
        r[1:-1] = np.minimum(r[1:-1], 2.0 * tol / np.maximum(sin_half, 1e-12))
    r[0] = r[-1] = 0.0
    kind = timed.segment[targets]
    edge = np.zeros(N, dtype=bool)
    edge[1:] |= kind[1:] != kind[:-1]
    edge[:-1] |= kind[1:] != kind[:-1]
    edge |= np.isin(targets, list(stops))
    r[edge] = 0.0
    return r


# --------------------------------------------------------------------------
# program text


@dataclass
class Program:
    name: str
    text: str
    first_sample: int
    last_sample: int
    n_targets: int
    patches: list
    start_q: list
    end_q: list
    tools: list
    targets: np.ndarray = None  #: (n,) samples of its targets, the first its start pose
    actions: dict = None        #: sample -> [Action] the program performs there, in order


def _split_programs(plan: Plan, max_targets: int, at_rest: np.ndarray) -> list[tuple[int, int]]:
    """Ranges [i0, i1] of target positions, one per program: at the planned splits, then as few
    as hold at most ``max_targets`` motion commands each, split only where the arm is at rest
    (``at_rest`` (N,) per target), each as long as its budget allows.

    A program's motion commands: a movej to its start pose (and one to the rest pose in the
    first), one per target after its first, two movej per tool change it performs."""
    targets = plan.targets
    N = targets.size
    pos = {int(s): i for i, s in enumerate(targets)}
    changes = np.zeros(N, dtype=np.int64)
    for s, acts in plan.actions.items():
        if int(s) in pos:
            changes[pos[int(s)]] = 2 * sum(1 for a in acts if a.kind == "tool_change")
    cuts_at = [pos[s] for s in plan.split_after if s in pos]
    bounds = sorted(set([0] + cuts_at + [N - 1]))
    out = []
    for a, b in zip(bounds[:-1], bounds[1:]):
        i = a
        while True:
            overhead = (2 if not out else 1) + changes[i]
            # cost of ending at e: overhead + sum over i < j <= e of (1 + changes[j]), minus the
            # tool change at e itself when another program follows (it runs at the next start)
            cost = overhead + np.cumsum(1 + changes[i + 1:b + 1])
            if cost[-1] <= max_targets:
                out.append((i, b))
                break
            ends = np.arange(i + 1, b + 1)
            fits = (cost - changes[i + 1:b + 1] <= max_targets) & at_rest[i + 1:b + 1]
            if not fits.any():
                raise InfeasibleError(
                    f"no pose where the arm is at rest within {max_targets} motion targets after sample "
                    f"{int(targets[i])}: a program cannot end there; raise export.max_targets_per_program "
                    f"or bring the arm to rest more often", field="export.max_targets_per_program")
            e = int(ends[np.flatnonzero(fits)[-1]])
            out.append((i, e))
            i = e
    return out


def _stop_ok(plan: Plan, timed: Timed, sample: int, amax: np.ndarray) -> bool:
    return bool((np.abs(timed.qd[sample]) <= amax * timed.control_period + 1e-9).all())


def build_programs(timed: Timed, plan: Plan, cell, cell_cfg: dict, tools: dict,
                   provenance: dict) -> list[Program]:
    """Format the plan as URScript programs (see the module docstring for the layout)."""
    ex = cell_cfg["export"]
    dec = int(ex["joint_decimals"])
    name0 = ex["program_name"]
    amax = joint_accel_limit(cell, cell_cfg)
    at_rest = np.array([_stop_ok(plan, timed, int(k), amax) for k in plan.targets])
    ranges = _split_programs(plan, int(ex["max_targets_per_program"]), at_rest)
    rest = np.asarray(cell.rest_q, float)[:ARM_DOF]
    safe = np.radians(ex["safe_pose_deg"]) if ex.get("safe_pose_deg") is not None else rest
    v_safe = float(cell_cfg["limits"]["safe_joint_speed_rad_s"])
    a_safe = float(ex["safe_joint_accel_rad_s2"])
    has_table = bool(getattr(cell, "has_turntable", cell.nq > ARM_DOF))
    channel = turntable_settings(cell_cfg)["channel"] if has_table else None
    # the tool mounted when a program starts: the one the previous program ended with (a tool
    # change planned at a program's first pose is asked for by that program)
    carried = timed.tool_names[plan.tool_at[0]]
    programs = []
    n_prog = len(ranges)
    for p, (i0, i1) in enumerate(ranges):
        name = name0 if n_prog == 1 else f"{name0}_{p + 1:02d}"
        samples = plan.targets[i0:i1 + 1]
        first, last = int(samples[0]), int(samples[-1])
        tool_name = carried
        body: list[str] = []
        body += _header(name, p, n_prog, timed, first, last, provenance, cell_cfg, plan)
        if channel is not None:
            body += _turntable_helper(channel, has_steps=True)
        body.append(f"# tool {tool_name}")
        body.append(f"set_tcp({urscript_pose(tools[tool_name].flange_to_tool, dec)})")
        q_start = plan.q_cmd[first, :ARM_DOF]
        n_motion = 0
        if p == 0:
            body.append("# to the rest pose at the safe speed")
            body.append(f"movej({_vector(rest, dec)}, a={_num(a_safe, 3)}, v={_num(v_safe, 3)})")
            n_motion += 1
        body.append("# to the start pose of this program")
        body.append(f"movej({_vector(q_start, dec)}, a={_num(a_safe, 3)}, v={_num(v_safe, 3)})")
        n_motion += 1
        mounted = tool_name
        done: dict = {}
        for j in range(i0, i1 + 1):
            s = int(plan.targets[j])
            if j > i0:
                dt = timed.t[s] - timed.t[int(plan.targets[j - 1])]
                q = _vector(plan.q_cmd[s, :ARM_DOF], dec)
                if ex["motion"] == "servoj":
                    body.append(f"servoj({q}, t={_num(dt, 6)}, lookahead_time={_num(ex['lookahead_time_s'], 3)}, "
                                f"gain={_num(ex['gain'], 0)})")
                else:
                    body.append(f"movej({q}, t={_num(dt, 6)}, r={_num(plan.blend[j], 5)})")
                n_motion += 1
            if j == i1 and p < n_prog - 1:
                continue  # the next program does the actions at its start pose
            for act in plan.actions.get(s, []):
                if act.kind == "tool_change" and act.tool != mounted:
                    body += _tool_change(act, tools, safe, plan.q_cmd[s, :ARM_DOF], dec, a_safe, v_safe,
                                         ex["motion"] == "servoj")
                    mounted = act.tool
                    n_motion += 2
                    done.setdefault(s, []).append(act)
                elif act.kind == "turntable":
                    body += _turntable_call(act, channel, cell_cfg, ex["motion"] == "servoj")
                    done.setdefault(s, []).append(act)
        if ex["motion"] == "servoj":
            body.append("stopj(" + _num(a_safe, 3) + ")")
        if n_motion > int(ex["max_targets_per_program"]):  # the split above counts the same commands
            raise AssertionError(f"program {name} has {n_motion} motion commands")
        text = _assemble(name, body)
        tools_used = sorted({timed.tool_names[i] for i in plan.tool_at[first:last + 1]})
        patches = sorted({int(x) for x in timed.patch_id[first:last + 1][timed.segment[first:last + 1] == SEGMENT_CUT]})
        carried = mounted
        programs.append(Program(name=name, text=text, first_sample=first, last_sample=last,
                                n_targets=n_motion, patches=patches,
                                start_q=q_start.tolist(), end_q=plan.q_cmd[last, :ARM_DOF].tolist(),
                                tools=tools_used, targets=samples.copy(), actions=done))
    return programs


def _assemble(name: str, body: list[str]) -> str:
    lines = [f"def {name}():"] + ["  " + b for b in body] + ["end"]
    text = "\n".join(lines) + "\n"
    try:
        text.encode("ascii")
    except UnicodeEncodeError as e:  # names from cell.json / design.json may carry non-ASCII
        raise UserError(f"the program would contain a non-ASCII character ({text[e.start]!r}); "
                        f"rename the tool or patch") from None
    return text


def _ascii(s: str) -> str:
    return "".join(c if 32 <= ord(c) < 127 and c not in '"\\' else "?" for c in str(s))


def _header(name, p, n_prog, timed, first, last, provenance, cell_cfg, plan) -> list[str]:
    ex = cell_cfg["export"]
    out = [
        f"# {name}: program {p + 1} of {n_prog}, written by sculpt {__version__} export-urscript",
        f"# cell: {_ascii(cell_cfg.get('name', 'cell'))}",
    ]
    for role, sha in sorted(provenance.items()):
        out.append(f"# {_ascii(role)} sha256 {_ascii(sha)}")
    out += [
        f"# samples {first}..{last} of {timed.K}, t = {timed.t[first]:.3f}..{timed.t[last]:.3f} s",
        f"# motion {ex['motion']}, thinned under linear joint interpolation to "
        f"{plan.figures['thin_deviation_mm']:.4f} mm (tolerance {ex['thin_tolerance_mm']:g} mm, eq. 8)",
    ]
    return out


def _turntable_helper(channel: dict, has_steps: bool) -> list[str]:
    out = []
    if channel["kind"] == "socket":
        out += [
            "# turntable: send a move to an absolute step index, wait for the done reply",
            "def sculpt_turntable(message, reply):",
            f"  if not socket_open(\"{_ascii(channel['host'])}\", {int(channel['port'])}, \"sculpt_turntable\"):",
            "    popup(\"cannot connect to the turntable\", \"sculpt\", False, True, blocking=True)",
            "    halt",
            "  end",
            "  socket_send_line(message, \"sculpt_turntable\")",
            f"  answer = socket_read_string(\"sculpt_turntable\", timeout={_num(channel['timeout_s'], 3)})",
            "  socket_close(\"sculpt_turntable\")",
            "  if answer != reply:",
            "    popup(\"turntable did not report done\", \"sculpt\", False, True, blocking=True)",
            "    halt",
            "  end",
            "end",
        ]
    else:
        pulse = _num(channel["pulse_s"], 4)
        out += [
            "# turntable: step pulses with a direction output, then wait for the done input",
            "def sculpt_turntable(steps, positive):",
            f"  set_standard_digital_out({int(channel['direction_output'])}, "
            + ("positive" if channel.get("direction_positive_high", True) else "not positive") + ")",
            "  i = 0",
            "  while i < steps:",
            f"    set_standard_digital_out({int(channel['step_output'])}, True)",
            f"    sleep({pulse})",
            f"    set_standard_digital_out({int(channel['step_output'])}, False)",
            f"    sleep({pulse})",
            "    i = i + 1",
            "  end",
            "  waited = 0",
            f"  while not get_standard_digital_in({int(channel['done_input'])}):",
            "    sleep(0.01)",
            "    waited = waited + 0.01",
            f"    if waited > {_num(channel['timeout_s'], 3)}:",
            "      popup(\"turntable did not report done\", \"sculpt\", False, True, blocking=True)",
            "      halt",
            "    end",
            "  end",
            "end",
        ]
    return out


def _turntable_call(act: Action, channel: dict, cell_cfg: dict, servo: bool) -> list[str]:
    deg = act.step * turntable_settings(cell_cfg)["step_deg"]
    out = []
    if servo:
        out.append("stopj(1.0)")
    out.append(f"# turntable to step {act.step} ({deg:.2f} deg, {act.delta:+d} steps); wait before cutting")
    if channel["kind"] == "socket":
        msg = channel["move_message"].replace("{step}", str(act.step))
        rep = channel["done_reply"].replace("{step}", str(act.step))
        out.append(f"sculpt_turntable(\"{_ascii(msg)}\", \"{_ascii(rep)}\")")
    else:
        out.append(f"sculpt_turntable({abs(act.delta)}, {'True' if act.delta >= 0 else 'False'})")
    return out


def _tool_change(act: Action, tools: dict, safe: np.ndarray, q_here: np.ndarray, dec: int,
                 a_safe: float, v_safe: float, servo: bool) -> list[str]:
    out = []
    if servo:
        out.append("stopj(1.0)")
    out += [
        f"# tool change to {_ascii(act.tool)} at the safe pose",
        f"movej({_vector(safe, dec)}, a={_num(a_safe, 3)}, v={_num(v_safe, 3)})",
        f"popup(\"Mount tool {_ascii(act.tool)}, then press Continue\", \"sculpt: tool change\", "
        f"False, False, blocking=True)",
        f"set_tcp({urscript_pose(tools[act.tool].flange_to_tool, dec)})",
        f"movej({_vector(q_here, dec)}, a={_num(a_safe, 3)}, v={_num(v_safe, 3)})",
    ]
    return out


# --------------------------------------------------------------------------
# the whole export


@dataclass
class Export:
    programs: list
    plan: Plan
    limits: dict

    def index(self, files: list, provenance: dict) -> dict:
        """The program index (``program-index.json``): order, file names, sample ranges, start and
        end poses. ``files`` (one per program) are the names the programs are written under."""
        return {
            "kind": "sculpt.program-index",
            "version": 1,
            "sculpt_version": __version__,
            "programs": self.program_entries(files),
            "inputs": dict(sorted(provenance.items())),
        }

    def report_fields(self, timed: "Timed", cell_cfg: dict, files: list) -> dict:
        """The export-report.json fields this export knows (programs, thinning, limits, turntable,
        tool changes, pauses); lengths in mm, times in s."""
        f, plan = self.figures, self.plan
        actions = [a for s in sorted(plan.actions) for a in plan.actions[s]]
        turntable = None
        if "turntable_steps" in f:
            tt = turntable_settings(cell_cfg)
            turntable = {"channel": tt["channel"]["kind"], "step_deg": tt["step_deg"],
                         "start_step": f["turntable_start_step"], "steps": f["turntable_steps"],
                         "commands": sum(1 for a in actions if a.kind == "turntable"),
                         "total_steps": f["turntable_total_steps"],
                         "snap_deviation_mm": f["turntable_snap_deviation_mm"]}
        return {
            "motion": cell_cfg["export"]["motion"],
            "programs": self.program_entries(files),
            "thinning": {"samples": f["samples"], "targets": f["targets"], "tolerance_mm": f["thin_tolerance_mm"],
                         "deviation_mm": f["thin_deviation_mm"], "deviation_cut_mm": f["thin_deviation_cut_mm"],
                         "deviation_free_mm": f["thin_deviation_free_mm"], "mean_target_dt_s": f["mean_target_dt_s"],
                         "max_target_dt_s": f["max_target_dt_s"], "max_blend_radius_mm": f["max_blend_radius_mm"]},
            "limits": self.limits,
            "turntable": turntable,
            "tool_changes": [{"sample": int(a.sample), "t_s": float(timed.t[a.sample]), "tool": a.tool}
                             for a in actions if a.kind == "tool_change"],
            "pauses": f["pauses"],
            **({"pause_clearance_mm": f["pause_clearance_mm"]} if "pause_clearance_mm" in f else {}),
        }

    @property
    def figures(self) -> dict:
        return self.plan.figures

    def commanded_steps(self, cell_cfg: dict) -> np.ndarray | None:
        """(K,) turntable step index the programs hold the table at, per sample (None without a table)."""
        tt = turntable_settings(cell_cfg)
        if tt is None or self.plan.q_cmd.shape[1] <= ARM_DOF:
            return None
        return np.rint(self.plan.q_cmd[:, ARM_DOF] / np.radians(tt["step_deg"])).astype(np.int64)

    def program_entries(self, files: list) -> list:
        return [
            {"order": i + 1, "name": p.name, "file": str(f), "first_sample": p.first_sample,
             "last_sample": p.last_sample, "targets": p.n_targets, "patches": p.patches, "tools": p.tools,
             "start_q_rad": [float(x) for x in p.start_q], "end_q_rad": [float(x) for x in p.end_q]}
            for i, (p, f) in enumerate(zip(self.programs, files))]


def export_urscript(timed: Timed, cell, cell_cfg: dict, tools: dict, provenance: dict, file=None,
                    clay=None, target=None) -> Export:
    """Check, plan and format: the programs and the figures of the report.

    Parameters
    ----------
    timed : the timed trajectory
    cell : the robot cell (:class:`sculpt.robot.Cell` API: nq, lower, upper, velocity_limit, rest_q,
        tool_poses, tool_jacobians)
    cell_cfg : cell.json with defaults filled (``export``, ``limits``, ``turntable``)
    tools : tool name -> :class:`sculpt.robot.tool.Tool`
    provenance : role -> sha256 for the header comment
    clay : optional SurfaceDistance of the target mesh (workpiece frame) for placing the pauses
    target : optional :class:`sculpt.geometry.clay.Clay` of the target: the wire's motion is
        re-checked against it (:func:`check_target_clearance`) and refused where it gouges.
        The robot's spheres (arm and handle) are re-checked along the motion against the
        obstacles, each other and (with a target) the target (:func:`check_robot_clearance`),
        both at the same :func:`motion_samples`.
    """
    timed.validate(cell.nq, file=file)
    for name in sorted(set(timed.tool_names[i] for i in np.unique(timed.tool_index))):
        if name not in tools:
            raise UserError(f"tool {name!r} of the trajectory is not defined in cell.json", file=file, field="tools")
    plan = plan_export(timed, cell, cell_cfg, tools, file=file, clay=clay)
    programs = build_programs(timed, plan, cell, cell_cfg, tools, provenance)
    tt = turntable_settings(cell_cfg) if cell.nq > ARM_DOF else None
    motion = commanded_motion(programs, plan, timed, cell_cfg, np.radians(tt["step_deg"]) if tt else None)
    check_commanded(motion, programs, plan.q_cmd, timed, cell, cell_cfg, tools, file=file)
    limits = timed_figures(timed, cell, cell_cfg, tools)
    # what runs is the commanded motion: off cut the table holds its last command until the next
    # pause and turns there with the arm at rest, not the angle the optimiser interpolated
    commanded = replace(timed, q=plan.q_cmd)
    samples = motion_samples(commanded, cell, tools)
    limits["robot"] = check_robot_clearance(commanded, cell, tools, target, file=file, samples=samples)
    if target is not None:
        limits["robot"].update(check_turns(commanded, plan, cell, cell_cfg, tools, target, file=file))
        limits["target"] = check_target_clearance(commanded, cell, tools, target,
                                                  cell_cfg["export"]["target_gouge_mm"] * 1e-3, file=file,
                                                  samples=samples)
    return Export(programs=programs, plan=plan, limits=limits)
