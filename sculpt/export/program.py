"""The URScript text of the export's programs, from its plan.

Each program: a header comment with provenance (input hashes, sculpt version, cell name);
``set_tcp`` from :attr:`sculpt.robot.tool.Tool.flange_to_tool` (pose as x, y, z and an
axis-angle rotation vector, URScript's ``p[...]``); the first a ``movej`` to the rest pose at
the cell's safe joint speed, each a ``movej`` to its start pose; the motion as
``servoj(q, t=dt, lookahead_time, gain)`` over the thinned targets or as ``movej(q, t=dt,
r=blend)`` (the paper's way, Section 6); turntable commands and tool changes at the pauses.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .. import __version__
from ..core.errors import InfeasibleError, UserError
from ..core.trajectory import CUT, Timed
from .plan import ARM_DOF, Action, Plan, joint_accel_limit, stop_excess, turntable_settings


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


@dataclass
class Program:
    """One URScript program and what the index, the report and the re-checks need of it."""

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
    mounted: str = ""           #: the tool mounted when it ends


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


@dataclass(frozen=True)
class _Style:
    """What every program of one export writes the same way (from cell.json)."""

    ex: dict
    dec: int
    rest: np.ndarray
    safe: np.ndarray
    v_safe: float
    a_safe: float
    channel: dict | None
    servo: bool


def _style(cell, cell_cfg: dict) -> _Style:
    ex = cell_cfg["export"]
    rest = np.asarray(cell.rest_q, float)[:ARM_DOF]
    has_table = bool(getattr(cell, "has_turntable", cell.nq > ARM_DOF))
    return _Style(ex=ex, dec=int(ex["joint_decimals"]), rest=rest,
                  safe=np.radians(ex["safe_pose_deg"]) if ex["safe_pose_deg"] is not None else rest,
                  v_safe=float(cell_cfg["limits"]["safe_joint_speed_rad_s"]),
                  a_safe=float(ex["safe_joint_accel_rad_s2"]),
                  channel=turntable_settings(cell_cfg)["channel"] if has_table else None,
                  servo=ex["motion"] == "servoj")


def build_programs(timed: Timed, plan: Plan, cell, cell_cfg: dict, tools: dict,
                   provenance: dict) -> list[Program]:
    """Format the plan as URScript programs (see :mod:`sculpt.export.urscript` for the layout)."""
    ex = cell_cfg["export"]
    amax = joint_accel_limit(cell, cell_cfg)
    at_rest = stop_excess(timed, amax)[plan.targets] <= 0.0
    ranges = _split_programs(plan, int(ex["max_targets_per_program"]), at_rest)
    style = _style(cell, cell_cfg)
    # the tool mounted when a program starts: the one the previous program ended with (a tool
    # change planned at a program's first pose is asked for by that program)
    carried = timed.tool_names[plan.tool_at[0]]
    programs = []
    for p, (i0, i1) in enumerate(ranges):
        name = ex["program_name"] if len(ranges) == 1 else f"{ex['program_name']}_{p + 1:02d}"
        prog = _program(name, p, len(ranges), i0, i1, carried, timed, plan, cell_cfg, tools, provenance, style)
        carried = prog.mounted
        programs.append(prog)
    return programs


def _program(name: str, p: int, n_prog: int, i0: int, i1: int, tool_name: str, timed: Timed, plan: Plan,
             cell_cfg: dict, tools: dict, provenance: dict, style: _Style) -> Program:
    """Program ``p`` of ``n_prog``: the targets at positions i0..i1 of the plan, ``tool_name``
    mounted when it starts."""
    dec, a_safe, v_safe = style.dec, style.a_safe, style.v_safe
    samples = plan.targets[i0:i1 + 1]
    first, last = int(samples[0]), int(samples[-1])
    body: list[str] = []
    body += _header(name, p, n_prog, timed, first, last, provenance, cell_cfg, plan)
    if style.channel is not None:
        body += _turntable_helper(style.channel, has_steps=True)
    body.append(f"# tool {tool_name}")
    body.append(f"set_tcp({urscript_pose(tools[tool_name].flange_to_tool, dec)})")
    q_start = plan.q_cmd[first, :ARM_DOF]
    n_motion = 0
    if p == 0:
        body.append("# to the rest pose at the safe speed")
        body.append(f"movej({_vector(style.rest, dec)}, a={_num(a_safe, 3)}, v={_num(v_safe, 3)})")
        n_motion += 1
    body.append("# to the start pose of this program")
    body.append(f"movej({_vector(q_start, dec)}, a={_num(a_safe, 3)}, v={_num(v_safe, 3)})")
    n_motion += 1
    mounted = tool_name
    done: dict = {}
    for j in range(i0, i1 + 1):
        s = int(plan.targets[j])
        if j > i0:
            body.append(_motion_line(plan, timed, j, style))
            n_motion += 1
        if j == i1 and p < n_prog - 1:
            continue  # the next program does the actions at its start pose
        for act in plan.actions.get(s, []):
            if act.kind == "tool_change" and act.tool != mounted:
                body += _tool_change(act, tools, style.safe, plan.q_cmd[s, :ARM_DOF], dec, a_safe, v_safe,
                                     style.servo)
                mounted = act.tool
                n_motion += 2
                done.setdefault(s, []).append(act)
            elif act.kind == "turntable":
                body += _turntable_call(act, style.channel, cell_cfg, style.servo)
                done.setdefault(s, []).append(act)
    if style.servo:
        body.append("stopj(" + _num(a_safe, 3) + ")")
    if n_motion > int(style.ex["max_targets_per_program"]):  # the split counts the same commands
        raise AssertionError(f"program {name} has {n_motion} motion commands")
    tools_used = sorted({timed.tool_names[i] for i in plan.tool_at[first:last + 1]})
    patches = sorted({int(x) for x in timed.patch_id[first:last + 1][timed.segment[first:last + 1] == CUT]})
    return Program(name=name, text=_assemble(name, body), first_sample=first, last_sample=last,
                   n_targets=n_motion, patches=patches, start_q=q_start.tolist(),
                   end_q=plan.q_cmd[last, :ARM_DOF].tolist(), tools=tools_used, targets=samples.copy(),
                   actions=done, mounted=mounted)


def _motion_line(plan: Plan, timed: Timed, j: int, style: _Style) -> str:
    """The servoj / movej to the plan's target at position j, from the one before."""
    s = int(plan.targets[j])
    dt = timed.t[s] - timed.t[int(plan.targets[j - 1])]
    q = _vector(plan.q_cmd[s, :ARM_DOF], style.dec)
    if style.servo:
        return (f"servoj({q}, t={_num(dt, 6)}, lookahead_time={_num(style.ex['lookahead_time_s'], 3)}, "
                f"gain={_num(style.ex['gain'], 0)})")
    return f"movej({q}, t={_num(dt, 6)}, r={_num(plan.blend[j], 5)})"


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
