"""The export's safety re-checks: what its programs command, against the cell.

Whatever trajectory the export is given (retime's, a hand-edited file, another tool's), the
programs it writes must satisfy the cell. :func:`check_commanded` derives its figures from the
commanded targets alone (the joint values as the programs write them, the durations between
them, where the programs stop), never from the timed trajectory's own velocities or
accelerations. :func:`check_robot_clearance`, :func:`check_target_clearance` and
:func:`check_turns` re-check the robot's spheres and the wire along the commanded motion and the
table's turns; :func:`check_tool_poses` that the trajectory was planned for this cell;
:func:`timed_figures` are the report's figures of the timed trajectory itself.

The controller model
--------------------
Between two consecutive targets of a program the controller moves the arm linearly in joint
space over the target's duration ``t`` (servoj: interpolated at the control period; movej: the
planned durations, a blend rounding the corner by at most the thinning tolerance). On the
interval ``i`` between targets ``n - 1`` and ``n`` every arm joint so moves at the constant
speed ``v_i = (q_n - q_{n-1}) / h_i``: the joint speed figure.

Where the velocity changes, at a target inside a stream of targets, the controller's servo
(its lookahead filter, a movej blend) follows the corner of the polygon; the acceleration figure
there is the change of speed over the time between the two intervals' midpoints,
``(v_{i+1} - v_i) / ((h_i + h_{i+1}) / 2)``: for targets at the control period, the controller's
own second difference; for targets that sample a motion whose acceleration is within a limit,
a weighted mean of that acceleration (so never above the limit).

A stop (a program's first and last target, a target where the program turns the table or
changes the tool: ``stopj`` / ``movej``; in movej mode also every target without blend) is a
target where the arm is at rest. Arriving at rest over an interval of length ``h`` with the
acceleration limit ``a`` moves at most ``a h / 2`` on average, so the figure of an interval
ending (or starting) at a stop is ``2 |v| / h``; between two stops (rest to rest) it is
``4 |v| / h``.

The turntable is commanded only at stops: over every interval it holds the angle of the last
turn, and a turn is allowed only where the arm is at rest, i.e. where both intervals beside it
satisfy the stop's acceleration figure.

The tool speed relative to the workpiece is ``|J_v(q(t)) v_i|`` (the workpiece-frame tool
Jacobian, the table held) at every control-period sample of every interval and at both its
ends, against the cap of the motion there: the cut-speed window's upper bound where the interval
touches a cut, the approach/retract cap next to the clay, the free-motion cap elsewhere.

Every figure gets the relative slack ``export.limit_tolerance``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..core.errors import InfeasibleError, UserError
from ..core.trajectory import CUT, FREE, INTER, Timed
from ..core.trajectory import turn_configurations as held_arm_turns
from ..retime.checks import cut_speed_figures
from .plan import ARM_DOF, Plan, joint_accel_limit, speed_caps, turntable_settings

#: absolute slack of the position and angle comparisons (rad): float noise, not a tolerance
ANGLE_EPS = 1e-9


@dataclass(frozen=True)
class CommandedMotion:
    """The motion the programs command, target by target in program order (N targets; a
    program's first target repeats the previous program's last).

    program : (N,) index of the program; position : (N,) index of the target in its program
    (0: the start pose its ``movej`` goes to); sample : (N,) timed sample of the target;
    t : (N,) its time (s); q : (N, 6) arm joints as the program writes them (rad);
    h : (N,) duration of the interval that ends at the target (s; 0 at a program's start);
    table : (N,) turntable angle held over that interval (rad; zeros without a table);
    table_after : (N,) the angle after the turns done at the target; tool : (N,) index of the
    tool mounted over that interval; stop : (N,) the arm is at rest at the target;
    turn : (N,) the table turns at the target.
    """

    program: np.ndarray
    position: np.ndarray
    sample: np.ndarray
    t: np.ndarray
    q: np.ndarray
    h: np.ndarray
    table: np.ndarray
    table_after: np.ndarray
    tool: np.ndarray
    stop: np.ndarray
    turn: np.ndarray

    @property
    def moves(self) -> np.ndarray:
        """(N,) the target ends an interval of motion (it is not a program's start pose)."""
        return self.position > 0

    def velocity(self) -> np.ndarray:
        """(N, 6) arm joint speed over the interval ending at each target (rad/s; 0 at starts)."""
        v = np.zeros_like(self.q)
        m = np.flatnonzero(self.moves)
        v[m] = (self.q[m] - self.q[m - 1]) / self.h[m, None]
        return v


def commanded_motion(programs: list, plan, timed, cell_cfg: dict, step_rad: float | None) -> CommandedMotion:
    """The :class:`CommandedMotion` of ``programs`` (each with ``targets`` (n,) samples and
    ``actions`` {sample: [Action]} it performs there), written from ``plan`` (``q_cmd``,
    ``blend``, ``targets``); ``step_rad``: the turntable's step (None without one)."""
    ex = cell_cfg["export"]
    dec = int(ex["joint_decimals"])
    movej = ex["motion"] == "movej"
    blend_at = dict(zip(plan.targets.tolist(), plan.blend.tolist()))
    rows = []
    held = float(plan.q_cmd[0, ARM_DOF]) if step_rad is not None else 0.0
    mounted = int(plan.tool_at[0])
    names = list(timed.tool_names)
    for p, prog in enumerate(programs):
        targets = np.asarray(prog.targets, dtype=np.int64)
        for i, s in enumerate(targets.tolist()):
            before, tool = held, mounted            # over the interval that ends here
            acts = prog.actions.get(s, [])
            turned = False
            for act in acts:
                if act.kind == "turntable" and step_rad is not None:
                    held, turned = act.step * step_rad, True
                elif act.kind == "tool_change":
                    mounted = names.index(act.tool)
            edge = i == 0 or i == len(targets) - 1
            stop = edge or bool(acts) or (movej and blend_at[s] == 0.0)
            rows.append((p, i, s, before, held, tool, stop, turned))
    program, position, sample = (np.array([r[k] for r in rows], dtype=np.int64) for k in range(3))
    t = np.asarray(timed.t, float)[sample]
    h = np.zeros(len(rows))
    m = np.flatnonzero(position > 0)
    h[m] = np.round(t[m] - t[m - 1], 6)          # the durations as the programs write them
    return CommandedMotion(
        program=program, position=position, sample=sample, t=t,
        q=np.round(plan.q_cmd[sample, :ARM_DOF], dec), h=h,
        table=np.array([r[3] for r in rows]), table_after=np.array([r[4] for r in rows]),
        tool=np.array([r[5] for r in rows], dtype=np.int64),
        stop=np.array([r[6] for r in rows], dtype=bool), turn=np.array([r[7] for r in rows], dtype=bool))


class _Refusal:
    """Formats the one line that names the first violating target, joint and figure."""

    def __init__(self, motion: CommandedMotion, programs: list, joint_names: list, file=None):
        self.m, self.programs, self.names, self.file = motion, programs, list(joint_names), file

    def where(self, n: int) -> str:
        m = self.m
        return (f"target {int(m.position[n])} of program {self.programs[int(m.program[n])].name} "
                f"(sample {int(m.sample[n])}, t = {m.t[n]:.3f} s)")

    def raise_(self, what: str, n: int, j: int | None, value: float, limit: float, unit: str, why: str = ""):
        joint = f" of joint {self.names[j]}" if j is not None else ""
        raise InfeasibleError(
            f"the commanded {what}{joint} breaks its limit at {self.where(n)}: {value:.6g} {unit}, "
            f"limit {limit:.6g} {unit}{why}; refusing to write a program", file=self.file)


def check_commanded(motion: CommandedMotion, programs: list, q_cmd: np.ndarray, timed, cell, cell_cfg: dict,
                    tools: dict, file=None) -> None:
    """Refuse (:class:`InfeasibleError`, one line naming the first violating target, its
    program, the joint and the figure against its limit) programs whose commanded motion breaks
    the cell's joint position, joint speed, turntable (held while the arm moves, turned only at
    rest), joint acceleration or tool-speed limits, checked in that order (the figures: see the
    module docstring). ``q_cmd`` (K, nq): the plan's configurations, which the clearance
    re-checks see, must hold the table where the programs do."""
    tol = float(cell_cfg["export"]["limit_tolerance"])
    refuse = _Refusal(motion, programs, list(cell.joint_names), file)
    lower, upper = np.asarray(cell.lower, float), np.asarray(cell.upper, float)
    vmax = np.asarray(cell.velocity_limit, float)[:ARM_DOF]
    amax = np.asarray(cell.acceleration_limit, float)[:ARM_DOF]
    _check_positions(motion, cell, lower, upper, refuse)
    v = motion.velocity()
    over = np.abs(v) > vmax * (1 + tol)
    if over.any():
        n, j = (int(x) for x in np.argwhere(over)[0])
        refuse.raise_("joint speed", n, j, abs(v[n, j]), vmax[j], "rad/s",
                      f" (moving {v[n, j] * motion.h[n]:+.6g} rad in {motion.h[n]:.6g} s from the target before)")
    if cell.nq > ARM_DOF:
        _check_table_held(motion, q_cmd, refuse)
    start, end, inner = stop_accelerations(motion, v)
    _check_turns_at_rest(motion, start, end, amax * (1 + tol), amax, refuse)
    fig = np.maximum(np.maximum(start, end), inner)
    over = fig > amax * (1 + tol)
    if over.any():
        n, j = (int(x) for x in np.argwhere(over)[0])
        refuse.raise_("joint acceleration", n, j, fig[n, j], amax[j], "rad/s^2")
    _check_tool_speed(motion, v, timed, cell, cell_cfg, tools, tol, refuse)


def _check_positions(motion: CommandedMotion, cell, lower, upper, refuse) -> None:
    """Every target (the interpolation between two targets stays between them) and every held
    table angle inside the joint limits."""
    q = motion.q
    out = (q < lower[:ARM_DOF] - ANGLE_EPS) | (q > upper[:ARM_DOF] + ANGLE_EPS)
    if out.any():
        n, j = (int(x) for x in np.argwhere(out)[0])
        bound = lower[j] if q[n, j] < lower[j] else upper[j]
        refuse.raise_("joint position", n, j, q[n, j], bound, "rad")
    if cell.nq > ARM_DOF:
        a = motion.table_after
        out = (a < lower[ARM_DOF] - ANGLE_EPS) | (a > upper[ARM_DOF] + ANGLE_EPS)
        if out.any():
            n = int(np.flatnonzero(out)[0])
            bound = lower[ARM_DOF] if a[n] < lower[ARM_DOF] else upper[ARM_DOF]
            refuse.raise_("turntable angle", n, ARM_DOF, a[n], bound, "rad")


def _check_table_held(motion: CommandedMotion, q_cmd: np.ndarray, refuse) -> None:
    """The plan's table angle must be the one the programs hold over every interval (its samples
    from the target it starts at up to the one it ends at), and at the last target the angle its
    turns leave."""
    s = motion.sample
    m = np.flatnonzero(motion.moves)
    interval = np.repeat(m, s[m] - s[m - 1])
    k = np.concatenate([np.arange(a, b) for a, b in zip(s[m - 1], s[m])] + [s[-1:]])
    held = np.r_[motion.table[interval], motion.table_after[-1:]]
    n = np.r_[interval, len(s) - 1]
    bad = np.flatnonzero(np.abs(q_cmd[k, ARM_DOF] - held) > ANGLE_EPS)
    if bad.size:
        i = int(bad[0])
        raise InfeasibleError(
            f"the turntable would turn while the arm moves: at {refuse.where(int(n[i]))} the plan has the table "
            f"at {np.degrees(q_cmd[k[i], ARM_DOF]):.4f} deg (sample {int(k[i])}), the programs hold it at "
            f"{np.degrees(held[i]):.4f} deg (it turns only at a pause, with the arm at rest); refusing to write "
            f"a program", file=refuse.file)


def stop_accelerations(motion: CommandedMotion, v: np.ndarray):
    """The acceleration figures (rad/s^2, (N, 6) each): ``start`` of the interval ending at a
    target when the interval starts at a stop, ``end`` when it ends at one (4 |v| / h when both
    ends are stops, 2 |v| / h when one is), ``inner`` at a target inside a stream (the change of
    speed over the time between the midpoints of the intervals beside it)."""
    N = len(motion.sample)
    start, end, inner = (np.zeros((N, ARM_DOF)) for _ in range(3))
    m = np.flatnonzero(motion.moves)
    both = motion.stop[m] & motion.stop[m - 1]
    gain = np.where(both, 4.0, 2.0)[:, None] * np.abs(v[m]) / motion.h[m, None]
    start[m] = np.where(motion.stop[m - 1][:, None], gain, 0.0)
    end[m] = np.where(motion.stop[m][:, None], gain, 0.0)
    n = np.flatnonzero(~motion.stop[:-1] & motion.moves[:-1] & motion.moves[1:])
    inner[n] = np.abs(v[n + 1] - v[n]) / (0.5 * (motion.h[n] + motion.h[n + 1]))[:, None]
    return start, end, inner


def _check_turns_at_rest(motion: CommandedMotion, start, end, cap, amax, refuse) -> None:
    """Where the table turns, the arm must be at rest: it arrives and leaves within what the
    acceleration limit allows from and to rest."""
    N = len(motion.sample)
    for n in np.flatnonzero(motion.turn):
        for k, fig, how in ((n, end, "arrives"), (n + 1, start, "leaves")):
            if k >= N or not motion.moves[k] or motion.program[k] != motion.program[n]:
                continue
            over = fig[k] > cap
            if over.any():
                j = int(np.argmax(over))
                v = abs(motion.q[k, j] - motion.q[k - 1, j]) / motion.h[k]
                raise InfeasibleError(
                    f"the turntable turns at {refuse.where(n)} while the arm moves: the arm {how} on joint "
                    f"{refuse.names[j]} at {v:.6g} rad/s over {motion.h[k]:.6g} s, more than a stop within the "
                    f"acceleration limit allows ({amax[j] * motion.h[k] / 2:.6g} rad/s: {fig[k, j]:.6g} rad/s^2, "
                    f"limit {amax[j]:.6g} rad/s^2); refusing to write a program", file=refuse.file)


def _check_tool_speed(motion: CommandedMotion, v: np.ndarray, timed, cell, cell_cfg: dict, tools: dict,
                      tol: float, refuse) -> None:
    """|J_v(q(t)) v_i| at every sample of every interval (both ends included) against the cap of
    the strictest kind of motion the interval touches."""
    caps = speed_caps(cell_cfg)
    s = motion.sample
    m = np.flatnonzero(motion.moves)
    if not m.size:
        return
    lens = s[m] - s[m - 1] + 1
    interval = np.repeat(np.arange(m.size), lens)                        # (T,) index into m
    tick = np.concatenate([np.arange(a, b + 1) for a, b in zip(s[m - 1], s[m])])
    n = m[interval]
    frac = (timed.t[tick] - motion.t[n - 1]) / (motion.t[n] - motion.t[n - 1])
    Q = np.zeros((tick.size, cell.nq))
    Q[:, :ARM_DOF] = motion.q[n - 1] + frac[:, None] * (motion.q[n] - motion.q[n - 1])
    if cell.nq > ARM_DOF:
        Q[:, ARM_DOF] = motion.table[n]
    speed = np.zeros(tick.size)
    for ti in np.unique(motion.tool[n]):
        sel = np.flatnonzero(motion.tool[n] == ti)
        _, J = cell.tool_jacobians(Q[sel], tools[timed.tool_names[ti]])
        speed[sel] = np.linalg.norm(np.einsum("kij,kj->ki", J[:, :3, :ARM_DOF], v[n[sel]]), axis=1)
    seg = np.asarray(timed.segment)[tick]
    cap_tick = np.select([seg == CUT, seg == INTER], [caps[CUT], caps[INTER]], caps[FREE])
    cap = np.full(m.size, np.inf)
    np.minimum.at(cap, interval, cap_tick)
    worst = np.zeros(m.size)
    np.maximum.at(worst, interval, speed)
    over = worst > cap * (1 + tol)
    if not over.any():
        return
    i = int(np.flatnonzero(over)[0])
    ticks = interval == i
    kinds = seg[ticks]
    if (kinds == CUT).any() and cap[i] == caps[CUT]:
        what = f"tool speed in cut {int(np.asarray(timed.cut_id)[tick[ticks]][kinds == CUT][0])}"
    elif cap[i] == caps[INTER] and (kinds == INTER).any():
        what = "tool speed on approach/retract"
    else:
        what = "tool speed on free motion"
    refuse.raise_(what, int(m[i]), None, worst[i] * 1e3, cap[i] * 1e3, "mm/s",
                  " (relative to the workpiece, since the target before)")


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


def turn_configurations(plan: Plan, step_rad: float, max_turn: float = np.radians(2.0)):
    """The configurations the cell passes through while the table turns at the pauses: per
    turntable action, the arm held at its pause sample and the table from the previous command to
    the new one, every ``max_turn`` rad and at both ends. Returns q (M, nq) and the pause sample of
    each (M,)."""
    turns = [(k, (act.step - act.delta) * step_rad, act.step * step_rad)
             for k in sorted(plan.actions) for act in plan.actions[k] if act.kind == "turntable"]
    return held_arm_turns(plan.q_cmd, turns, max_turn)


def check_turns(commanded: Timed, plan: Plan, cell, cell_cfg: dict, tools: dict, target, file=None) -> dict:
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
        nxt = k + int(np.argmax(commanded.segment[k:] == CUT))
        raise InfeasibleError(
            f"the robot runs {-least[j] * 1e3:.2f} mm into the target while the table turns at t = "
            f"{commanded.t[k]:.3f} s (before cut {int(commanded.cut_id[nxt])}; "
            f"table at {np.degrees(Q[j, ARM_DOF]):.1f} deg); no program written", file=file)
    return {"least_turn_target_clearance_m": float(least[j])}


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
    cut = timed.segment == CUT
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
        "cuts": cut_speed_figures(timed.segment, timed.cut_id, timed.patch_id, speed, dt, vcut_min,
                                  lim["cut_speed_max_mm_s"] * 1e-3, tol),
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
