"""The export's plan: pauses, turntable commands, tool changes, program splits and the
thinned motion targets, before any program text.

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
own table angle off cut (it interpolates between cuts) but the commanded one
(``Plan.q_cmd``): held until the pause, turned there with the arm at rest.

Pauses. Table turns, tool changes and program splits happen at a pause: of
the samples between two cuts where the arm is at rest (the joints move no more in
the control periods beside it than the acceleration limit allows from rest,
:func:`stop_excess`; retime stops the arm at every join of its pieces), the one
where the tool is farthest from the
workpiece origin (or, with the target mesh, clears it most while the table turns).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..core import log
from ..core.errors import InfeasibleError, UserError
from ..core.trajectory import CUT, FREE, INTER, Timed, runs
from ..robot.model import TURN_TIE_DEG

#: the arm's joints (the turntable, when there is one, is the next column)
ARM_DOF = 6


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


def speed_caps(cell_cfg: dict) -> dict:
    """Tool speed cap (m/s) per segment kind: the cell's cut window top, approach/retract cap
    (default: the window top) and free-motion cap."""
    lim = cell_cfg["limits"]
    cut = lim["cut_speed_max_mm_s"] * 1e-3
    inter = cut if lim["inter_tool_speed_mm_s"] is None else lim["inter_tool_speed_mm_s"] * 1e-3
    return {CUT: cut, INTER: inter, FREE: lim["free_tool_speed_mm_s"] * 1e-3}


def loop_points(tool) -> np.ndarray:
    """(M, 3) points (tool frame) whose deviation is measured: the TCP and the loop's corners/ends."""
    return np.vstack([np.zeros((1, 3)), tool.centreline(4)])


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

    ``follow`` (C,) bool: the cuts reached through the rest pose (a patch's first) or a stop where the
    trajectory turns the table: there the
    command turns by the trajectory's own turn from the angle before (``start_rad`` for the
    first, default the start step's angle) wherever the limits allow, however long: at the rest
    pose the trajectory unwinds what the patch before wound the table; the short way round could
    leave the next patch a whole turn off, where its own turns run into a limit and must go the
    other way, a sweep the optimiser never checked.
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
            # the optimiser checked the wire's sweep; the other way, even a few degrees shorter,
            # sweeps the tool through clay nobody checked
            own = n in cands and abs(n - prev) <= d.min() + TURN_TIE_DEG / step_deg
            n = n if own else int(cands[np.argmin(d)])
        elif not (lo <= n <= hi):
            raise InfeasibleError(f"turntable angle {np.degrees(n * step):.2f} deg of cut {c} is outside "
                                  f"the table's limits {list(limits_deg)} deg", field="turntable.limits_deg")
        out[c] = n
        prev = int(n)
    return out


def thin_stretch(q: np.ndarray, t: np.ndarray, cell, tool, P_tool: np.ndarray, tol: float, max_dt: float,
                 data=None, cap: np.ndarray | None = None) -> tuple[np.ndarray, float]:
    """Targets of one stretch of samples, thinned under linear joint interpolation (eq. 8).

    Parameters
    ----------
    q : (L, nq) joint samples as commanded (table at its commanded angle), rad
    t : (L,) times (s)
    P_tool : (M, 3) tool-frame points whose deviation counts (TCP, loop corners), m
    tol : largest allowed deviation (m); max_dt : longest time between two targets (s)
    cap : (L,) tool speed cap at each sample (m/s), or None: the TCP speed of the commanded
        motion between two targets (:func:`interval_speed`) stays under the strictest cap of
        the samples it spans, where a target between them can bring it there

    Returns
    -------
    targets : (N,) indices into the stretch, first 0 and last L-1
    deviation : largest deviation (m), by exact forward kinematics, of any sample's points
        from where linear joint interpolation between its two targets puts them at its time

    Greedy on the linearised deviation |J_p (q_lin - q_k)| (point Jacobians of the samples,
    one batched pass): from each target the next is the farthest sample (doubling, then
    bisection) keeping every sample in between under 0.8 tol. Then the exact check: forward
    kinematics of every interpolated sample (one batched pass); an interval over ``tol`` gets
    its middle sample as an extra target, until none is; so does an interval whose commanded
    tool speed exceeds its cap (the chord between two targets of a motion that speeds up and
    slows down again is faster, in places, than the motion itself).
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
        bad = dev > tol
        if cap is not None:
            speed, limit = interval_speed(q, t, tg, JX[:, 0], cap)
            bad |= (speed > limit) & (np.diff(tg) > 1)
        over = np.flatnonzero(bad)
        if over.size == 0:
            return tg, float(dev.max()) if dev.size else 0.0
        mids = (tg[over] + tg[over + 1]) // 2
        tg = np.unique(np.concatenate([tg, mids]))


def interval_speed(q, t, targets, J_tcp, cap) -> tuple[np.ndarray, np.ndarray]:
    """The commanded TCP speed between consecutive targets and its cap, (N-1,) each (m/s): the
    largest ``|J_tcp[k] v|`` over the samples k of an interval, both ends included, with v its
    constant joint speed under linear interpolation, and the smallest ``cap`` (L,) there.
    J_tcp (L, 3, nq): the TCP's position Jacobians at the samples (those at the interpolated
    configurations differ by the thinning tolerance only)."""
    v = np.diff(q[targets], axis=0) / np.diff(t[targets])[:, None]            # (N-1, nq)
    lens = np.diff(targets) + 1
    interval = np.repeat(np.arange(len(v)), lens)
    k = np.concatenate([np.arange(a, b + 1) for a, b in zip(targets[:-1], targets[1:])])
    sp = np.linalg.norm(np.einsum("kcn,kn->kc", J_tcp[k], v[interval]), axis=1)
    speed = np.zeros(len(v))
    limit = np.full(len(v), np.inf)
    np.maximum.at(speed, interval, sp)
    np.minimum.at(limit, interval, cap[k])
    return speed, limit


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


@dataclass
class CutAngles:
    """The turntable's command per cut: ``steps`` (C,) step indices (None without a table or
    cuts), ``start_step`` (the table's step at the first sample), ``cut_angle`` (C,) the
    trajectory's angle per cut (rad), ``first_of_patch`` (C,) the cuts reached through the rest
    pose, ``tt`` the cell's turntable settings (None without a table)."""

    tt: dict | None
    steps: np.ndarray | None = None
    start_step: int = 0
    cut_angle: np.ndarray | None = None
    first_of_patch: np.ndarray | None = None

    @property
    def step_rad(self) -> float:
        return np.radians(self.tt["step_deg"])


def cut_angles(timed: Timed, cell, cell_cfg: dict, cuts: list) -> CutAngles:
    """One step index per cut, snapped to the grid and unwrapped (:func:`turntable_steps`)."""
    has_table = bool(getattr(cell, "has_turntable", cell.nq > ARM_DOF))
    tt = turntable_settings(cell_cfg) if has_table else None
    if tt is None or not cuts:
        return CutAngles(tt)
    step_rad = np.radians(tt["step_deg"])
    cut_angle = np.array([np.median(timed.q[a:b, ARM_DOF]) for a, b in cuts])
    start_step = int(np.rint(timed.q[0, ARM_DOF] / step_rad))
    # a patch's first cut is reached through the rest pose, where the trajectory's own turn holds
    first_of_patch = np.array([c == 0 or timed.patch_id[a] != timed.patch_id[cuts[c - 1][0]]
                               for c, (a, _) in enumerate(cuts)])
    # so is a cut after a stop where the trajectory turns the table: the optimiser planned that
    # turn there and checked the tool's sweep over it
    rest = np.flatnonzero(stop_excess(timed, joint_accel_limit(cell, cell_cfg)) <= 0.0)
    jumps = table_jumps(timed, rest, step_rad)
    # a jump in (end of the cut before, start of this one]: jumps are in time order
    ends = np.r_[0, [b for _, b in cuts[:-1]]]
    starts = np.array([a for a, _ in cuts])
    turned = np.searchsorted(jumps, starts, side="right") > np.searchsorted(jumps, ends, side="right")
    steps = turntable_steps(cut_angle, tt["step_deg"], tt["limits_deg"], start_step, first_of_patch | turned,
                            timed.q[0, ARM_DOF])
    return CutAngles(tt, steps, start_step, cut_angle, first_of_patch)


def table_jumps(timed: Timed, rest: np.ndarray, step_rad: float) -> np.ndarray:
    """The samples among ``rest`` (where the arm is at rest, :func:`stop_excess`) where the
    trajectory turns the table at a stop: its angle jumps there by more than half a grid step
    from the sample before (no motion at rest moves the table that fast in one period)."""
    k = rest[rest > 0]
    return k[np.abs(timed.q[k, ARM_DOF] - timed.q[k - 1, ARM_DOF]) > 0.5 * step_rad]


def _table_turns_in_gap(timed: Timed, angles: CutAngles, c: int, rest: np.ndarray):
    """Where the trajectory turns the table itself in gap ``c`` (its stop: the timed table jumps
    there with the arm at rest): the rest samples to consider for the pause (the last turn), and
    the (samples, steps) of the turns before it (a free run between patches turns twice: to the
    rest angle, then to the next cut's; the motion between was planned at the angle between)."""
    tt, steps = angles.tt, angles.steps
    turn = table_jumps(timed, rest, angles.step_rad)
    via = None
    if len(turn) > 1 and steps is not None:
        prev = angles.start_step if c == 0 else int(steps[c - 1])
        was = timed.q[0, ARM_DOF] if c == 0 else angles.cut_angle[c - 1]
        via_steps = []
        for v in turn[:-1]:
            prev = int(turntable_steps(timed.q[v:v + 1, ARM_DOF], tt["step_deg"], tt["limits_deg"], prev,
                                       angles.first_of_patch[c:c + 1], was)[0])
            was = timed.q[v, ARM_DOF]
            via_steps.append(prev)
        via = (turn[:-1].tolist(), via_steps)
    return (turn[-1:] if len(turn) else rest), via


def place_pauses(timed: Timed, cell, tools: dict, cuts: list, angles: CutAngles, amax: np.ndarray,
                 clay=None, data=None, file=None):
    """The pause before each cut: where the trajectory turns the table (its stop); else, among
    the off-cut samples of the gap where the arm is at rest, the one where the tool (the next
    cut's) clears the target mesh most while the table turns from the previous cut's angle to the
    next (with ``clay``), else the one where the tool is farthest from the workpiece origin; the
    slowest sample if none is at rest (refused by :func:`check_stops`); the cut's first sample if
    the gap is empty. Returns the pauses (C,), the pause clearances (m, with ``clay``) and the
    turns before the pause {gap: (samples, steps)}."""
    tt, steps = angles.tt, angles.steps
    excess = stop_excess(timed, amax)
    gaps = []
    prev_end = 0
    for (a, b) in cuts:
        gaps.append((prev_end, a))
        prev_end = b
    pause, clearance, vias = [], [], {}
    for c, ((g0, g1), (a, b)) in enumerate(zip(gaps, cuts)):
        if g1 <= g0:
            pause.append(int(a))
            continue
        rest = np.flatnonzero(excess[g0:g1] <= 0.0) + g0
        if rest.size == 0:
            pause.append(int(g0 + np.argmin(excess[g0:g1])))
            continue
        tool = tools[timed.tool_names[timed.tool_index[a]]]
        if tt is not None and len(rest):
            rest, via = _table_turns_in_gap(timed, angles, c, rest)
            if via is not None:
                vias[c] = via
        if clay is not None:
            old = angles.start_step if c == 0 else int(steps[c - 1]) if steps is not None else 0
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
    return pause, clearance, vias


def mounted_tools(timed: Timed, cuts: list, pause: list) -> np.ndarray:
    """(K,) index of the tool mounted at each sample: each cut's tool; off cut, from each pause
    the next cut's tool, before it the previous cut's (the first cut's before the first pause)."""
    tool_at = timed.tool_index.copy()
    for (a, b) in cuts:
        tool_at[a:b] = timed.tool_index[a]
    for c, (p, (a, b)) in enumerate(zip(pause, cuts)):
        tool_at[p:a] = timed.tool_index[a]
    if cuts:
        tool_at[cuts[-1][1]:] = timed.tool_index[cuts[-1][0]]
        tool_at[:pause[0]] = timed.tool_index[cuts[0][0]]
        for c in range(1, len(cuts)):
            tool_at[cuts[c - 1][1]:pause[c]] = timed.tool_index[cuts[c - 1][0]]
    return tool_at


def command_table(timed: Timed, cell, tools: dict, cuts: list, pause: list, vias: dict, angles: CutAngles,
                  q_cmd: np.ndarray, actions: dict, tol: float, data=None, file=None) -> dict:
    """Hold the table at each command from its pause to the next pause (``q_cmd``'s table column,
    in place) and add the turntable actions; during a cut that must be what the trajectory
    planned (on the grid, constant): InfeasibleError where snapping it moves the tool more than
    ``tol`` (m). Returns the turntable figures of the report."""
    tt, steps, start_step, step_rad = angles.tt, angles.steps, angles.start_step, angles.step_rad
    bounds = pause + [timed.K]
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
    return {"turntable_snap_deviation_mm": snap_dev * 1e3,
            "turntable_steps": [int(s) for s in steps],
            "turntable_start_step": start_step,
            "turntable_total_steps": int(sum(abs(act.delta) for acts in actions.values() for act in acts
                                             if act.kind == "turntable"))}


def stop_excess(timed: Timed, amax: np.ndarray) -> np.ndarray:
    """(K,) how far each sample is from a place the programs may stop the arm: the largest, over
    the arm joints and the two control periods beside the sample, of ``2 |dq| / dt^2 / amax - 1``
    (<= 0: a stop there holds).

    A program stops the arm at its stops and starts it from rest there, so arriving at (leaving)
    a stop over one control period dt moves a joint at most ``amax dt^2 / 2``: the joint
    positions alone say whether that holds, the way the export's check of the commanded targets
    measures it. A sample next to retime's rest, moving already, fails it."""
    q = timed.q[:, :ARM_DOF]
    dt = timed.control_period
    step = 2.0 * np.abs(np.diff(q, axis=0)) / (dt * dt) / np.asarray(amax, float)[:ARM_DOF] - 1.0   # (K-1, 6)
    fig = np.full(len(q), -1.0)
    if len(step):
        per = step.max(axis=1)
        fig[1:] = np.maximum(fig[1:], per)
        fig[:-1] = np.maximum(fig[:-1], per)
    return fig


def check_stops(timed: Timed, stops: list, amax: np.ndarray, file=None) -> None:
    """The timed trajectory must be at rest where the programs stop (pauses with actions,
    program ends, :func:`stop_excess`): InfeasibleError otherwise."""
    excess = stop_excess(timed, amax)[stops]
    bad = np.flatnonzero(excess > 0.0)
    if bad.size:
        k = stops[bad[0]]
        raise InfeasibleError(
            f"the arm must stop at sample {k} (t = {timed.t[k]:.3f} s) for a turntable turn, tool change or "
            f"program end, but the timed trajectory moves there (a joint travels {1 + excess[bad[0]]:.2f} times "
            f"what its acceleration limit allows in one control period from rest); retime must bring the arm "
            f"to rest between cuts", file=file, field="q")


def thin(timed: Timed, cell, tools: dict, q_cmd: np.ndarray, tool_at: np.ndarray, breaks: list, tol: float,
         max_dt: float, data=None, caps: dict | None = None):
    """Thin every stretch between two ``breaks`` (cut ends, pauses, stops) under linear joint
    interpolation (:func:`thin_stretch`), the commanded tool speed under ``caps`` (segment kind
    -> m/s, :func:`speed_caps`) where given. Returns the targets (N,) and the largest deviation
    on cut stretches and on the others (m)."""
    cut_mask = timed.segment == CUT
    cap = None
    if caps is not None:
        seg = np.asarray(timed.segment)
        cap = np.select([seg == CUT, seg == INTER], [caps[CUT], caps[INTER]], caps[FREE])
    targets = [0]
    worst_cut, worst_free = 0.0, 0.0
    log.info(f"export-urscript: thinning {timed.K} samples in {len(breaks) - 1} stretches")
    for s0, s1 in zip(breaks[:-1], breaks[1:]):
        tool = tools[timed.tool_names[tool_at[s0 + 1 if s1 > s0 else s0]]]
        P = loop_points(tool)
        seg = slice(s0, s1 + 1)
        idx, worst = thin_stretch(q_cmd[seg], timed.t[seg], cell, tool, P, tol, max_dt, data,
                                  None if cap is None else cap[seg])
        targets.extend((s0 + idx[1:]).tolist())
        if cut_mask[s0 + 1 if s1 > s0 else s0]:
            worst_cut = max(worst_cut, worst)
        else:
            worst_free = max(worst_free, worst)
    return np.asarray(targets, dtype=np.int64), worst_cut, worst_free


def plan_export(timed: Timed, cell, cell_cfg: dict, tools: dict, file=None, clay=None) -> Plan:
    """Place pauses, plan the turntable and tool changes, the program splits, thin the targets.

    ``clay``: optional :class:`sculpt.geometry.surface.SurfaceDistance` of the target mesh (workpiece
    frame), to place the pauses where the tool clears it most while the table turns."""
    ex = cell_cfg["export"]
    tol = float(ex["thin_tolerance_mm"]) * 1e-3
    K = timed.K
    data = cell.make_data() if hasattr(cell, "make_data") else None
    amax = joint_accel_limit(cell, cell_cfg)
    cuts = runs(timed.segment == CUT, timed.cut_id)
    angles = cut_angles(timed, cell, cell_cfg, cuts)
    pause, clearance, vias = place_pauses(timed, cell, tools, cuts, angles, amax, clay, data, file)
    figures: dict = {"cuts": len(cuts)}
    if clearance:
        figures["pause_clearance_mm"] = [c * 1e3 for c in clearance]
    tool_at = mounted_tools(timed, cuts, pause)
    q_cmd = timed.q.copy()
    actions: dict = {}
    if angles.steps is not None:
        figures.update(command_table(timed, cell, tools, cuts, pause, vias, angles, q_cmd, actions, tol, data, file))
    # tool changes at the pause before the first cut with another tool
    for c in range(1, len(cuts)):
        if timed.tool_index[cuts[c][0]] != timed.tool_index[cuts[c - 1][0]]:
            actions.setdefault(pause[c], []).insert(
                0, Action("tool_change", pause[c], tool=timed.tool_names[timed.tool_index[cuts[c][0]]]))
    split_after = [pause[c] for c in range(1, len(cuts)) if ex["split_per_patch"]
                   and timed.patch_id[cuts[c][0]] != timed.patch_id[cuts[c - 1][0]]]
    stops = sorted(set(actions) | set(split_after) | {K - 1})
    check_stops(timed, stops, amax, file)
    breaks = {0, K - 1} | set(stops) | set(pause)
    for a, b in cuts:
        breaks |= {a, b - 1}
    targets, worst_cut, worst_free = thin(timed, cell, tools, q_cmd, tool_at, sorted(breaks), tol,
                                          float(ex["max_target_dt_s"]), data, speed_caps(cell_cfg))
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
    the thinning tolerance. 0 at the first and last target and at stops: a target without blend
    is one where the controller brings the arm to rest, which only the stops are. A cut's ends
    are blended too (the arm enters and leaves the clay moving; the blend keeps to the tolerance)."""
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
    r[np.isin(targets, list(stops))] = 0.0
    return r
