"""The export's own re-check of the motion its programs command, against the cell's limits.

Whatever trajectory the export is given (retime's, a hand-edited file, another tool's), the
programs it writes must satisfy the cell. So the figures are derived from the commanded targets
alone (the joint values as the programs write them, the durations between them, where the
programs stop), never from the timed trajectory's own velocities or accelerations.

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

from ..core.errors import InfeasibleError
from ..core.trajectory import CUT, FREE, INTER

ARM_DOF = 6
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


def speed_caps(cell_cfg: dict) -> dict:
    """Tool speed cap (m/s) per segment kind: the cell's cut window top, approach/retract cap
    (default: the window top) and free-motion cap."""
    lim = cell_cfg["limits"]
    cut = lim["cut_speed_max_mm_s"] * 1e-3
    inter = cut if lim["inter_tool_speed_mm_s"] is None else lim["inter_tool_speed_mm_s"] * 1e-3
    return {CUT: cut, INTER: inter, FREE: lim["free_tool_speed_mm_s"] * 1e-3}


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
