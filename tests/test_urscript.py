"""export-urscript: program format, FK round trip through a parsed script, thinning, chunking,
turntable and tool changes, refusing out-of-limit trajectories."""

from __future__ import annotations

import copy
from dataclasses import replace
import hashlib
import json
import re
from pathlib import Path

import numpy as np
import pytest

from sculpt.core.config import load_cell
from sculpt.core.errors import InfeasibleError
from sculpt.robot.tool import tools_from_cell
from sculpt.core.trajectory import Timed
from sculpt.export.plan import turntable_steps
from sculpt.export.program import rotation_vector
from sculpt.export.urscript import export_urscript

ROOT = Path(__file__).resolve().parent.parent
EXAMPLE_CELL = ROOT / "examples" / "eye" / "cell.json"

STEP = np.radians(1.8)


# --------------------------------------------------------------------------
# synthetic timed trajectories: minimum-jerk moves between waypoints (rest at every waypoint)


def min_jerk_timed(waypoints, durations, kinds, cut_ids, patch_ids, tool_ids, dt=0.008):
    """Arrays of a timed trajectory through ``waypoints`` (W, nq), each move a quintic
    q0 + (q1 - q0)(10 s^3 - 15 s^4 + 6 s^5): analytic qd and qdd, zero speed at waypoints."""
    W = np.asarray(waypoints, float)
    t_list, q_list, qd_list, qdd_list, seg, cut, patch, tool, piece = [], [], [], [], [], [], [], [], []
    t0 = 0.0
    for m, T in enumerate(durations):
        n = int(round(T / dt))
        s = np.arange(n) / n if m < len(durations) - 1 else np.arange(n + 1) / n
        d = W[m + 1] - W[m]
        f = 10 * s**3 - 15 * s**4 + 6 * s**5
        fd = (30 * s**2 - 60 * s**3 + 30 * s**4) / T
        fdd = (60 * s - 180 * s**2 + 120 * s**3) / T**2
        t_list.append(t0 + s * T)
        q_list.append(W[m] + f[:, None] * d)
        qd_list.append(fd[:, None] * d)
        qdd_list.append(fdd[:, None] * d)
        seg.append(np.full(s.size, kinds[m]))
        cut.append(np.full(s.size, cut_ids[m]))
        patch.append(np.full(s.size, patch_ids[m]))
        tool.append(np.full(s.size, tool_ids[m]))
        piece.append(np.full(s.size, m))
        t0 += T
    return {
        "t": np.concatenate(t_list), "q": np.concatenate(q_list), "qd": np.concatenate(qd_list),
        "qdd": np.concatenate(qdd_list), "segment": np.concatenate(seg).astype(np.int8),
        "cut_id": np.concatenate(cut).astype(np.int64), "patch_id": np.concatenate(patch).astype(np.int64),
        "tool_index": np.concatenate(tool).astype(np.int64), "piece": np.concatenate(piece).astype(np.int64),
    }


@pytest.fixture(scope="module")
def cell_setup():
    from sculpt.robot import Cell

    cfg = load_cell(EXAMPLE_CELL)
    cfg["turntable"]["speed_deg_s"] = 150.0  # the synthetic job turns the table a whole turn in 5 s
    cfg["limits"]["free_tool_speed_mm_s"] = 500.0  # and swings from rest to the far side in 9 s
    tools = tools_from_cell(cfg)
    cell = Cell.from_config(cfg, tools)
    return cfg, cell, tools


def ik_dls(cell, tool, T, q0, iters=200):
    """Damped least-squares IK of the arm joints (table held) for a TCP pose T (4, 4), workpiece frame."""
    from scipy.spatial.transform import Rotation

    q = np.array(q0, float)
    for _ in range(iters):
        P, J = cell.tool_jacobians(q[None], tool)
        e = np.concatenate([T[:3, 3] - P[0, :3, 3], Rotation.from_matrix(T[:3, :3] @ P[0, :3, :3].T).as_rotvec()])
        if np.linalg.norm(e) < 1e-11:
            break
        Ja = J[0][:, :6]
        q[:6] += np.clip(np.linalg.solve(Ja.T @ Ja + 1e-6 * np.eye(6), Ja.T @ e), -0.2, 0.2)
    assert np.linalg.norm(e) < 1e-8
    return q


def job(cell, n_cuts=3, tools=(0, 0, 1), patches=(0, 0, 1), table_steps=(0, 10, 10), cut_s=2.0):
    """rest -> per cut: above, down (inter), straight cut 8 cm along x in ``cut_s`` seconds (cut),
    up (inter) -> rest; the table turns during the free moves."""
    rest = cell.rest_q.copy()
    seed = np.radians([180.0, -90.0, 90.0, -90.0, -90.0, 0.0, 0.0])
    R = cell.tool_poses(seed[None], "rect-10")[0, :3, :3]

    def pose(x, y, z):
        T = np.eye(4)
        T[:3, :3] = R
        T[:3, 3] = [x, y, z]
        return T

    wps, dur, kinds, cuts, pats, tls = [rest], [], [], [], [], []
    q = seed.copy()
    for c in range(n_cuts):
        tool = TOOL_NAMES[tools[c]]
        q = q.copy()
        q[6] = table_steps[c] * STEP
        y = 0.01 * c
        above = ik_dls(cell, tool, pose(-0.04, y, 0.10), q)
        down = ik_dls(cell, tool, pose(-0.04, y, 0.06), above)
        end = ik_dls(cell, tool, pose(0.04, y, 0.06), down)
        up = ik_dls(cell, tool, pose(0.04, y, 0.10), end)
        wps += [above, down, end, up]
        dur += [9.0 if c == 0 else 5.0, 1.0, cut_s, 1.0]
        kinds += [0, 1, 2, 1]
        cuts += [-1, -1, c, -1]
        pats += [patches[c]] * 4
        tls += [tools[c]] * 4
        q = up
    last = rest.copy()
    last[6] = wps[-1][6]
    wps.append(last)
    dur.append(9.0)
    kinds.append(0)
    cuts.append(-1)
    pats.append(patches[n_cuts - 1])
    tls.append(tools[n_cuts - 1])
    return min_jerk_timed(wps, dur, kinds, cuts, pats, tls)


TOOL_NAMES = ["rect-10", "round-10", "half-5"]


def make_timed(arrays):
    meta = {"tools": [{"name": n} for n in TOOL_NAMES], "patch_names": ["a", "b"], "control_period_s": 0.008}
    return Timed.from_arrays(arrays, meta)


PROV = {"timed": "0" * 64, "cell": "1" * 64}


# --------------------------------------------------------------------------
# a small test-side URScript parser


_CALL = re.compile(r"^\s+(servoj|movej)\((\[[^\]]*\])(.*)\)\s*$")


def parse_program(text: str):
    """Motion targets of a program: list of (command, q (6,), kwargs dict), plus set_tcp poses,
    popups and turntable calls in program order as ("event", ...)."""
    out = []
    for line in text.split("\n"):
        m = _CALL.match(line)
        if m:
            q = np.array(json.loads(m.group(2)), float)
            kw = dict(re.findall(r"(\w+)=([-0-9.]+)", m.group(3)))
            out.append((m.group(1), q, {k: float(v) for k, v in kw.items()}))
            continue
        s = line.strip()
        if s.startswith("set_tcp(p["):
            out.append(("set_tcp", np.array(json.loads(s[len("set_tcp(p"):-1])), {}))
        elif s.startswith("popup("):
            out.append(("popup", None, {"text": s}))
        elif s.startswith("sculpt_turntable("):
            out.append(("turntable", None, {"text": s}))
    return out


def check_format(text: str, name: str):
    assert text.encode("ascii")
    assert "\r" not in text
    lines = text.split("\n")
    assert lines[-1] == ""  # ends with a newline
    lines = lines[:-1]
    assert lines[0] == f"def {name}():"
    assert lines[-1] == "end"
    for ln in lines[1:-1]:
        assert ln.startswith(" ") and ln.strip(), repr(ln)
    # def/end balance of the helper functions and blocks
    depth = 0
    for ln in lines:
        s = ln.strip()
        if s.startswith(("def ", "if ", "while ")) and s.endswith(":"):
            depth += 1
        elif s == "end":
            depth -= 1
    assert depth == 0


# --------------------------------------------------------------------------
# tests


def test_script_format_and_fk_round_trip(cell_setup):
    cfg, cell, tools = cell_setup
    timed = make_timed(job(cell))
    cfg = copy.deepcopy(cfg)
    cfg["export"]["split_per_patch"] = False
    ex = export_urscript(timed, cell, cfg, tools, PROV)
    assert len(ex.programs) == 1
    prog = ex.programs[0]
    check_format(prog.text, "sculpt_job")
    assert "0" * 64 in prog.text and "sculpt" in prog.text.split("\n")[1]
    parsed = parse_program(prog.text)
    motions = [p for p in parsed if p[0] in ("servoj", "movej")]
    # first: movej to rest at the safe speed
    assert motions[0][0] == "movej" and np.allclose(motions[0][1], cell.rest_q[:6], atol=1e-6)
    assert motions[0][2]["v"] == pytest.approx(cfg["limits"]["safe_joint_speed_rad_s"])
    servo = [p for p in motions if p[0] == "servoj"]
    assert len(servo) == ex.plan.targets.size - 1
    assert len(servo) < timed.K / 3  # thinning did something
    # times: the servoj t sum to the trajectory's duration
    assert sum(p[2]["t"] for p in servo) == pytest.approx(timed.t[-1] - timed.t[0], abs=1e-3)
    assert all(p[2]["lookahead_time"] == pytest.approx(0.1) and p[2]["gain"] == 300 for p in servo)

    # FK of the parsed targets, with the table where the parsed turntable calls put it, matches the
    # timed trajectory's tool poses on every cut target (off cut the table waits at its last command)
    step = int(np.rint(timed.q[0, 6] / STEP))
    rows = []
    for kind, q, kw in parsed:
        if kind == "turntable":
            step = int(re.search(r"MOVETO (-?\d+)", kw["text"]).group(1))
        elif kind == "servoj":
            rows.append(np.concatenate([q, [step * STEP]]))
    Qfull = np.array(rows)
    k = timed.K - 1 - np.rint((timed.t[-1] - timed.t[0] - np.cumsum([p[2]["t"] for p in servo])) / 0.008).astype(int)
    k = np.rint(np.cumsum([p[2]["t"] for p in servo]) / 0.008).astype(int)
    assert np.array_equal(k, ex.plan.targets[1:])
    cut = timed.segment[k] == 2
    assert cut.sum() > 10
    for ti in np.unique(timed.tool_index[k]):
        sel = cut & (timed.tool_index[k] == ti)
        tool = tools[TOOL_NAMES[ti]]
        X = cell.tool_poses(Qfull[sel], tool)
        Xref = cell.tool_poses(timed.q[k[sel]], tool)
        assert np.abs(X[:, :3, 3] - Xref[:, :3, 3]).max() < 1e-5
        assert np.abs(X[:, :3, :3] - Xref[:, :3, :3]).max() < 1e-5

    # between targets, linear joint interpolation stays within the tolerance of the samples (eq. 8)
    tol = cfg["export"]["thin_tolerance_mm"] * 1e-3
    tg = ex.plan.targets
    worst = 0.0
    for i, j in zip(tg[:-1], tg[1:]):
        if j - i < 2:
            continue
        s = (timed.t[i + 1:j] - timed.t[i]) / (timed.t[j] - timed.t[i])
        qi = ex.plan.q_cmd[i] + s[:, None] * (ex.plan.q_cmd[j] - ex.plan.q_cmd[i])
        tool = tools[TOOL_NAMES[ex.plan.tool_at[i + 1]]]
        d = np.linalg.norm(cell.tool_poses(qi, tool)[:, :3, 3] - cell.tool_poses(ex.plan.q_cmd[i + 1:j], tool)[:, :3, 3], axis=1)
        worst = max(worst, d.max())
    assert worst <= tol + 1e-12
    assert ex.plan.figures["thin_deviation_mm"] <= cfg["export"]["thin_tolerance_mm"]
    assert worst * 1e3 <= ex.plan.figures["thin_deviation_mm"] + 1e-9


def test_set_tcp_is_the_flange_to_tool_pose(cell_setup):
    cfg, cell, tools = cell_setup
    timed = make_timed(job(cell))
    ex = export_urscript(timed, cell, cfg, tools, PROV)
    tcp = [p for p in parse_program(ex.programs[0].text) if p[0] == "set_tcp"][0][1]
    T = tools["rect-10"].flange_to_tool
    assert np.allclose(tcp[:3], T[:3, 3], atol=1e-6)
    from scipy.spatial.transform import Rotation

    assert np.allclose(Rotation.from_rotvec(tcp[3:]).as_matrix(), T[:3, :3], atol=1e-6)
    assert np.allclose(rotation_vector(np.eye(3)), 0)


def test_turntable_and_tool_change(cell_setup):
    cfg, cell, tools = cell_setup
    timed = make_timed(job(cell, patches=(0, 0, 0), table_steps=(0, 10, -190)))    # a whole turn before cut 3
    cfg = copy.deepcopy(cfg)
    cfg["export"]["split_per_patch"] = False
    text = export_urscript(timed, cell, cfg, tools, PROV).programs[0].text
    ev = [p for p in parse_program(text) if p[0] in ("turntable", "set_tcp", "servoj")
          or (p[0] == "popup" and "Mount tool" in p[2]["text"])]
    tt = [p[2]["text"] for p in ev if p[0] == "turntable"]
    # steps 0, 10, then -190 unwraps to +10 (the same angle modulo 360 deg): no turn for cut 3
    assert tt == ['sculpt_turntable("MOVETO 0", "DONE 0")', 'sculpt_turntable("MOVETO 10", "DONE 10")']
    kinds = [p[0] for p in ev]
    # one tool change: popup then set_tcp, both before the last cut's servoj targets
    assert kinds.count("popup") == 1 and kinds.count("set_tcp") == 2
    i_pop = kinds.index("popup")
    assert kinds[i_pop + 1] == "set_tcp" and "round-10" in ev[i_pop][2]["text"]
    assert "socket_open(\"192.168.1.20\", 30010" in text
    # the robot waits: each turntable call comes before the servoj targets of its cut
    assert kinds.index("turntable") < kinds.index("servoj")


def test_turntable_unwrap_never_long_way():
    # 350 deg after 10 deg is -10 deg: 20 deg the short way, not 340
    st = turntable_steps(np.radians([10.0, 350.0, -170.0]), 1.8, [-360.0, 360.0], 0)
    assert list(st) == [round(10 / 1.8), round(-10 / 1.8), round(-170 / 1.8)]
    # at a limit the other way is taken
    st = turntable_steps(np.radians([170.0, 190.0]), 1.8, [-180.0, 180.0], 0)
    assert st[1] * 1.8 == pytest.approx(-170.0, abs=1.8)
    # a table turning on and on: every move is the shortest one the limits allow
    ang = np.arange(0, 1000, 40.0)
    st = turntable_steps(np.radians(ang), 1.8, [-360.0, 360.0], 0)
    wrapped = np.mod(st * 1.8 - ang + 180.0, 360.0) - 180.0
    assert np.all(np.abs(wrapped) <= 0.9 + 1e-9)  # the same angles modulo a turn, on the grid
    prev = 0
    for n in st:
        for alt in (n - 200, n + 200):
            assert abs(n - prev) <= abs(alt - prev) or not (-200 <= alt <= 200)
        prev = n
    assert np.all(np.abs(st) <= 200)
    # about a half turn either way: the way the trajectory turns (its own angle), which the
    # optimiser checked the wire's sweep for; the bunny's left side turned 0 -> 180 deg and the
    # export swept it -180 deg the other way, 0.5 mm into the target
    assert list(turntable_steps(np.radians([0.0, 180.0]), 1.8, [-360.0, 360.0], 0)) == [0, 100]
    assert list(turntable_steps(np.radians([0.0, -180.0]), 1.8, [-360.0, 360.0], 0)) == [0, -100]
    assert list(turntable_steps(np.radians([46.8, -135.0]), 1.8, [-360.0, 360.0], 26)) == [26, -75]
    # ... up to TURN_TIE_DEG the longer way; beyond it the short way
    assert list(turntable_steps(np.radians([0.0, -183.6]), 1.8, [-360.0, 360.0], 0)) == [0, -102]
    assert list(turntable_steps(np.radians([0.0, -192.6]), 1.8, [-360.0, 360.0], 0)) == [0, 93]
    assert list(turntable_steps(np.radians([0.0, 540.0]), 1.8, [-360.0, 360.0], 0)) == [0, -100]
    # a patch's first cut, reached through the rest pose: the trajectory's own turn, however long.
    # The bunny's left side ended at -315 deg and the trajectory turned back to 0 deg for the right
    # side; the short way (to -360 deg) left that patch a turn low, where its turn 46.8 -> -135 deg
    # would have left the limits and went the other way (+178.2 deg), into the target
    ang = np.radians([0.0, 46.8, -135.0])
    assert list(turntable_steps(ang, 1.8, [-360.0, 360.0], -175)) == [-200, -174, -75]
    assert list(turntable_steps(ang, 1.8, [-360.0, 360.0], -175, [True, False, False])) == [0, 26, -75]


def test_digital_channel(cell_setup):
    cfg, cell, tools = cell_setup
    cfg = copy.deepcopy(cfg)
    cfg["turntable"]["channel"] = {"kind": "digital", "step_output": 2, "direction_output": 3, "done_input": 4}
    timed = make_timed(job(cell))
    ex = export_urscript(timed, cell, cfg, tools, PROV)
    text = "".join(p.text for p in ex.programs)
    assert "set_standard_digital_out(2, True)" in text and "get_standard_digital_in(4)" in text
    calls = re.findall(r"sculpt_turntable\((\d+), (True|False)\)", text)
    assert calls == [("0", "True"), ("10", "True")]


def test_chunking_at_configured_size(cell_setup):
    cfg, cell, tools = cell_setup
    cfg = copy.deepcopy(cfg)
    cfg["export"]["max_targets_per_program"] = 120
    cfg["export"]["split_per_patch"] = True
    timed = make_timed(job(cell))
    ex = export_urscript(timed, cell, cfg, tools, PROV)
    assert len(ex.programs) >= 3
    total = 0
    for i, p in enumerate(ex.programs):
        check_format(p.text, f"sculpt_job_{i + 1:02d}")
        motions = [m for m in parse_program(p.text) if m[0] in ("servoj", "movej")]
        assert len(motions) <= 120
        total += sum(1 for m in motions if m[0] == "servoj")
        # starts with a movej to its start pose; consecutive programs meet at the same pose
        start = [m for m in motions if m[0] == "movej"][1 if i == 0 else 0][1]
        assert np.allclose(start, p.start_q, atol=1e-6)
        if i:
            assert np.allclose(ex.programs[i - 1].end_q, p.start_q)
    assert total == ex.plan.targets.size - 1
    # the tool change is asked for once, by the program that starts the second patch
    text = "".join(p.text for p in ex.programs)
    assert text.count("Mount tool round-10") == 1
    assert sum(1 for p in ex.programs if "Mount tool" in p.text and "set_tcp" in p.text) == 1
    idx = ex.index([f"p{i}.script" for i in range(len(ex.programs))], PROV)
    assert [p["order"] for p in idx["programs"]] == list(range(1, len(ex.programs) + 1))
    # patch split: the second patch starts a new program
    assert any(p.patches == [1] for p in ex.programs)


def test_movej_blends_within_forty_percent(cell_setup):
    cfg, cell, tools = cell_setup
    cfg = copy.deepcopy(cfg)
    cfg["export"]["motion"] = "movej"
    cfg["export"]["blend_radius_mm"] = 50.0  # far too big: must be clipped
    timed = make_timed(job(cell))
    ex = export_urscript(timed, cell, cfg, tools, PROV)
    tg = ex.plan.targets
    moves = []
    for prog in ex.programs:
        check_format(prog.text, prog.name)
        assert "servoj" not in prog.text
        moves += [m for m in parse_program(prog.text) if m[0] == "movej" and "t" in m[2]]
    # timed movej targets: their t add up to the duration, their q are the commanded samples
    assert sum(m[2]["t"] for m in moves) == pytest.approx(timed.t[-1] - timed.t[0], abs=1e-3)
    assert np.allclose([m[1] for m in moves], ex.plan.q_cmd[tg[1:], :6], atol=1e-6)
    assert np.allclose([m[2]["r"] for m in moves], ex.plan.blend[1:], atol=1e-5)
    r = ex.plan.blend
    P = np.array([cell.tool_poses(ex.plan.q_cmd[k][None], tools[TOOL_NAMES[ex.plan.tool_at[k]]])[0, :3, 3]
                  for k in tg])
    L = np.linalg.norm(np.diff(P, axis=0), axis=1)
    assert np.all(r[1:-1] <= 0.4 * np.minimum(L[:-1], L[1:]) + 1e-12)
    # and a quadratic blend's corner offset 0.5 r sin(alpha/2) stays within the tolerance
    u = np.diff(P, axis=0) / L[:, None]
    sin_half = np.sqrt(0.5 * (1 - np.clip((u[:-1] * u[1:]).sum(axis=1), -1, 1)))
    assert np.all(0.5 * r[1:-1] * sin_half <= cfg["export"]["thin_tolerance_mm"] * 1e-3 + 1e-12)
    assert r[0] == 0 and r[-1] == 0 and r.max() > 0


def test_refuses_out_of_limit(cell_setup):
    """The commanded motion is re-checked (tests/test_export_checks.py has one test per limit)."""
    cfg, cell, tools = cell_setup
    arrays = job(cell)
    arrays["q"] = arrays["q"].copy()
    arrays["q"][700, 2] = float(cell.upper[2]) + 0.1  # beyond the elbow's limit
    with pytest.raises(InfeasibleError, match="joint position of joint elbow_joint"):
        export_urscript(make_timed(arrays), cell, cfg, tools, PROV)


def test_refuses_table_off_grid_during_cut(cell_setup):
    cfg, cell, tools = cell_setup
    arrays = job(cell)
    arrays["q"] = arrays["q"].copy()
    cut = arrays["segment"] == 2
    arrays["q"][cut, 6] += 0.4 * STEP
    with pytest.raises(InfeasibleError, match="step grid"):
        export_urscript(make_timed(arrays), cell, cfg, tools, PROV)


# --------------------------------------------------------------------------
# the stage, through saved artefacts


def write_timed(path, cell, tools, arrays, cell_path=EXAMPLE_CELL, mesh_sha="2" * 64):
    """Save a synthetic timed.npz the way retime does (meta, FK tool poses)."""
    from sculpt.core.artefacts import make_meta, save_npz, sha256_file
    from sculpt.robot.tool import describe_tools

    arrays = dict(arrays)
    K = arrays["t"].size
    pos, rot, vel = np.zeros((K, 3)), np.zeros((K, 3, 3)), np.zeros((K, 3))
    for ti in np.unique(arrays["tool_index"]):
        sel = arrays["tool_index"] == ti
        T, J = cell.tool_jacobians(arrays["q"][sel], tools[TOOL_NAMES[ti]])
        pos[sel], rot[sel] = T[:, :3, 3], T[:, :3, :3]
        vel[sel] = np.einsum("kij,kj->ki", J[:, :3], arrays["qd"][sel])
    arrays["tool_position"], arrays["tool_rotation"], arrays["tool_velocity"] = pos, rot, vel
    meta = make_meta("sculpt.timed", 1, {"trajectory": "3" * 64, "cell": str(cell_path)}, {},
                     joint_names=list(cell.joint_names), tools=describe_tools({n: tools[n] for n in TOOL_NAMES}),
                     patch_names=["a", "b"], control_period_s=0.008, mesh_sha256=mesh_sha,
                     cell_sha256=sha256_file(cell_path), limits={}, duration_s=float(arrays["t"][-1]))
    save_npz(path, meta, arrays)
    return path


@pytest.fixture(scope="module")
def stage_inputs(tmp_path_factory, cell_setup):
    cfg, cell, tools = cell_setup
    d = tmp_path_factory.mktemp("export")
    doc = json.loads(EXAMPLE_CELL.read_text())
    doc["turntable"]["speed_deg_s"] = 150.0
    doc["limits"]["free_tool_speed_mm_s"] = 500.0
    doc["export"] = {"max_targets_per_program": 200}
    cell_path = d / "cell.json"
    cell_path.write_text(json.dumps(doc))
    timed_path = write_timed(d / "timed.npz", cell, tools, job(cell), cell_path=cell_path)
    return d, cell_path, timed_path


def test_stage_writes_programs_index_report(stage_inputs, run_cli, tmp_path):
    d, cell_path, timed_path = stage_inputs
    out = tmp_path / "program.script"
    rc, _, err = run_cli("export-urscript", "--timed", timed_path, "--cell", cell_path, "-o", out)
    assert rc == 0, err
    index = json.loads((tmp_path / "program-index.json").read_text())
    files = [tmp_path / p["file"] for p in index["programs"]]
    assert files[0] == out and len(files) >= 2
    for p, f in zip(index["programs"], files):
        check_format(f.read_text(), p["name"])
        assert p["targets"] <= 200
    report = json.loads((tmp_path / "export-report.json").read_text())
    assert report["schema"] == "sculpt.export-report"
    assert report["thinning"]["deviation_mm"] <= 0.1
    assert report["turntable"]["steps"] == [0, 10, 10]
    assert [c["tool"] for c in report["tool_changes"]] == ["round-10"]
    assert (tmp_path / "trajectory.mcap").exists()
    sha = hashlib.sha256((tmp_path / "trajectory.mcap").read_bytes()).hexdigest()
    assert report["mcap"]["sha256"] == sha
    # determinism: a second run gives the same bytes everywhere
    first = {f.name: f.read_bytes() for f in sorted(tmp_path.iterdir())}
    rc, _, err = run_cli("export-urscript", "--timed", timed_path, "--cell", cell_path, "-o", out)
    assert rc == 0
    assert {f.name: f.read_bytes() for f in sorted(tmp_path.iterdir())} == first


def test_stage_refuses_out_of_limit_and_writes_nothing(stage_inputs, cell_setup, run_cli, tmp_path):
    cfg, cell, tools = cell_setup
    d, cell_path, _ = stage_inputs
    arrays = job(cell)
    arrays["q"] = arrays["q"].copy()
    arrays["q"][900, 1] += 0.002  # the shoulder pulled 2 mrad for one 8 ms sample: 60 rad/s^2 there
    bad = write_timed(tmp_path / "bad.npz", cell, tools, arrays, cell_path=cell_path)
    out = tmp_path / "out" / "program.script"
    rc, _, err = run_cli("export-urscript", "--timed", bad, "--cell", cell_path, "-o", out)
    assert rc == 3
    assert "joint acceleration" in err and "Traceback" not in err
    assert not (tmp_path / "out").exists() or not any((tmp_path / "out").iterdir())


def test_stage_refuses_other_cell(stage_inputs, cell_setup, run_cli, tmp_path):
    d, cell_path, timed_path = stage_inputs
    doc = json.loads(cell_path.read_text())
    doc["tools"][0]["width_mm"] = 12.0
    other = tmp_path / "cell.json"
    other.write_text(json.dumps(doc))
    rc, _, err = run_cli("export-urscript", "--timed", timed_path, "--cell", other, "-o", tmp_path / "p.script")
    assert rc == 2 and "fingerprint" in err
    doc = json.loads(cell_path.read_text())
    doc["robot"]["base_pose"] = {"xyz_m": [0.0, 0.01, 0.0]}
    other.write_text(json.dumps(doc))
    rc, _, err = run_cli("export-urscript", "--timed", timed_path, "--cell", other, "-o", tmp_path / "p.script")
    assert rc == 2 and "forward kinematics" in err
    assert not (tmp_path / "p.script").exists()


# --------------------------------------------------------------------------
# thinning against an analytic case


class ArcCell:
    """One revolute joint about z carrying the TCP at radius r: the tool is at r (cos q, sin q, 0)."""

    nq = 1

    def __init__(self, r):
        self.r = r

    def tool_poses(self, q, tool, data=None):
        q = np.asarray(q, float)[:, 0]
        T = np.tile(np.eye(4), (len(q), 1, 1))
        c, s = np.cos(q), np.sin(q)
        T[:, 0, 0], T[:, 0, 1], T[:, 1, 0], T[:, 1, 1] = c, -s, s, c
        T[:, 0, 3], T[:, 1, 3] = self.r * c, self.r * s
        return T

    def tool_points(self, q, tool, P, data=None):
        assert np.allclose(P, 0)
        T = self.tool_poses(q, tool)
        X = T[:, None, :3, 3]
        J = np.zeros((len(q), 1, 3, 1))
        J[:, 0, 0, 0], J[:, 0, 1, 0] = -self.r * np.sin(q[:, 0]), self.r * np.cos(q[:, 0])
        return X, J

    def tool_positions(self, q, tool, P, data=None):
        return self.tool_points(q, tool, P)[0]


def test_thinning_matches_the_analytic_deviation():
    """q = a t^2 on an arm of radius r: between targets h apart, linear interpolation is off by
    a h^2 / 4 rad at the middle, i.e. 2 r sin(a h^2 / 8) of tool position (eq. 8's chord error of
    the angle error); every interval must stay under the tolerance and be as long as allowed."""
    from sculpt.export.plan import thin_stretch

    r, a, dt, tol = 0.8, 0.05, 0.008, 1e-4
    t = np.arange(0, 6.0 + dt / 2, dt)
    q = (a * t**2)[:, None]
    tg, worst = thin_stretch(q, t, ArcCell(r), None, np.zeros((1, 3)), tol, max_dt=10.0)
    assert tg[0] == 0 and tg[-1] == len(t) - 1

    def analytic(i, j):
        k = np.arange(i + 1, j)
        if k.size == 0:
            return 0.0
        ql = q[i, 0] + (t[k] - t[i]) / (t[j] - t[i]) * (q[j, 0] - q[i, 0])
        return float((2 * r * np.sin(np.abs(ql - q[k, 0]) / 2)).max())

    devs = [analytic(i, j) for i, j in zip(tg[:-1], tg[1:])]
    assert max(devs) <= tol
    assert worst == pytest.approx(max(devs), rel=1e-9)
    # maximal under the greedy's 0.8 tol on the linearised deviation: one more sample would break it
    for i, j in zip(tg[:-2], tg[1:-1]):
        assert analytic(i, j + 1) > 0.8 * tol * (1 - 1e-6)
    # the interval length follows h = sqrt(8 asin(tol' / 2r) / a) for the deviation reached
    h = np.diff(t[tg])[:-1]
    assert np.allclose(2 * r * np.sin(a * h**2 / 8), devs[:-1], rtol=0.05)
    # and max_dt caps the spacing
    tg2, _ = thin_stretch(q, t, ArcCell(r), None, np.zeros((1, 3)), 1.0, max_dt=0.25)
    assert np.diff(t[tg2]).max() <= 0.25 + 1e-9


def test_pauses_clear_the_target_while_the_table_turns(cell_setup):
    """Against a sphere of radius R at the workpiece origin the clearance of a point is |x| - R:
    the pause of each gap is the rest sample with the largest smallest clearance over the turn."""
    import trimesh

    from sculpt.geometry.surface import SurfaceDistance

    cfg, cell, tools = cell_setup
    R = 0.03
    ball = trimesh.creation.icosphere(subdivisions=4, radius=R)
    clay = SurfaceDistance(np.asarray(ball.vertices), np.asarray(ball.faces, dtype=np.int64))
    timed = make_timed(job(cell))
    ex = export_urscript(timed, cell, cfg, tools, PROV, clay=clay)
    f = ex.plan.figures
    steps = [f["turntable_start_step"]] + f["turntable_steps"]
    amax = cell.acceleration_limit
    rest = (np.abs(timed.qd) <= amax * 0.008 + 1e-9).all(axis=1)
    cuts = [(int(np.flatnonzero(timed.cut_id == c)[0])) for c in range(3)]
    prev_end = 0
    for c, a in enumerate(cuts):
        cand = np.flatnonzero(rest[prev_end:a]) + prev_end
        tool = tools[TOOL_NAMES[timed.tool_index[a]]]
        P = np.vstack([tool.samples(), tool.handle_spheres()[:, :3]])
        rad = np.concatenate([np.full(tool.n_samples, tool.wire_diameter / 2), tool.handle_spheres()[:, 3]])
        worst = np.full(cand.size, np.inf)
        for ang in np.linspace(steps[c] * STEP, steps[c + 1] * STEP, 40):
            q = timed.q[cand].copy()
            q[:, 6] = ang
            T = cell.tool_poses(q, tool)
            X = np.einsum("kij,mj->kmi", T[:, :3, :3], P) + T[:, None, :3, 3]
            worst = np.minimum(worst, (np.linalg.norm(X, axis=2) - R - rad).min(axis=1))
        assert ex.plan.figures["pauses"][c] == cand[np.argmax(worst)]
        assert f["pause_clearance_mm"][c] == pytest.approx(worst.max() * 1e3, abs=0.5)
        prev_end = int(np.flatnonzero(timed.cut_id == c)[-1]) + 1
    # a target that swallows the tool at every rest pose is refused
    big = trimesh.creation.icosphere(subdivisions=2, radius=2.0)
    with pytest.raises(InfeasibleError, match="table turns"):
        export_urscript(timed, cell, cfg, tools, PROV,
                        clay=SurfaceDistance(np.asarray(big.vertices), np.asarray(big.faces, dtype=np.int64)))


def test_stage_with_patches_mesh(stage_inputs, cell_setup, run_cli, tmp_path):
    """--patches: the target mesh enters the MCAP scene and places the pauses; a mesh other than
    the one the trajectory was planned on is refused."""
    import trimesh
    from mcap.reader import make_reader

    from sculpt.core.artefacts import load_npz

    cfg, cell, tools = cell_setup
    d, cell_path, timed_path = stage_inputs
    trimesh.creation.icosphere(subdivisions=2, radius=0.02).export(tmp_path / "ball.obj")
    design = tmp_path / "design.json"
    design.write_text(json.dumps({"schema": "sculpt.design", "version": 1, "mesh": "ball.obj", "units": "m"}))
    patches = tmp_path / "patches.npz"
    rc, _, err = run_cli("decompose", "-q", "--design", design, "-o", patches)
    assert rc == 0, err
    out = tmp_path / "a" / "program.script"
    rc, _, err = run_cli("export-urscript", "--timed", timed_path, "--cell", cell_path, "--patches", patches,
                         "-o", out)
    assert rc == 2 and "mesh_sha256" in err and not out.exists()
    sha = load_npz(patches, "sculpt.patches").meta["mesh_sha256"]
    timed2 = write_timed(tmp_path / "timed.npz", cell, tools, job(cell), cell_path=cell_path, mesh_sha=sha)
    rc, _, err = run_cli("export-urscript", "--timed", timed2, "--cell", cell_path, "--patches", patches, "-o", out)
    assert rc == 0, err
    report = json.loads((out.parent / "export-report.json").read_text())
    assert len(report["pause_clearance_mm"]) == 3 and min(report["pause_clearance_mm"]) > 0
    assert report["mesh_sha256"] == sha and "patches" in report["inputs"]
    with open(out.parent / "trajectory.mcap", "rb") as f:
        scene = [json.loads(m.data) for _, _, m in make_reader(f).iter_messages(topics=["/scene"])]
    target = [e for m in scene for e in m["entities"] if e["id"] == "target"]
    V = load_npz(patches, "sculpt.patches").arrays["vertices"]
    assert len(target) == 1 and len(target[0]["triangles"][0]["points"]) == len(V)


def test_export_of_a_retimed_trajectory(cell_setup):
    """retime's own output (toppra, rest to rest per piece) exports: every check passes, the
    programs meet the format rules and the thinning tolerance."""
    from sculpt.retime import Limits, retime

    cfg, cell, tools = cell_setup
    a = job(cell)
    joins = np.flatnonzero(np.diff(a["piece"]) != 0) + 1
    idx = np.unique(np.concatenate([np.arange(0, a["t"].size, 25), joins, [a["t"].size - 1]]))
    data = cell.make_data()
    tm = retime(a["q"][idx], a["segment"][idx], a["cut_id"][idx], a["patch_id"][idx], a["tool_index"][idx],
                Limits.from_cell(cfg, cell), lambda q, ti: cell.tool_jacobians(q, tools[TOOL_NAMES[ti]], data=data))
    timed = make_timed(tm.arrays)
    ex = export_urscript(timed, cell, cfg, tools, PROV)
    assert ex.figures["thin_deviation_mm"] <= cfg["export"]["thin_tolerance_mm"]
    assert ex.figures["turntable_steps"] == [0, 10, 10]
    for prog in ex.programs:
        check_format(prog.text, prog.name)
    servo = [m for p in ex.programs for m in parse_program(p.text) if m[0] == "servoj"]
    assert sum(m[2]["t"] for m in servo) == pytest.approx(timed.t[-1] - timed.t[0], abs=1e-6)


def test_refuses_motion_that_cuts_into_the_target(cell_setup):
    """The timed motion re-checked against the target: a slab whose top lies 2 mm below the wire's
    lowest point over the whole job passes (and the figure says 2 mm); raised so that the wire
    dips 2 mm into it at the lowest point, the export is refused."""
    import trimesh

    from sculpt.geometry.clay import Clay
    from sculpt.export.checks import check_target_clearance

    cfg, cell, tools = cell_setup
    timed = make_timed(job(cell))
    low = np.inf
    for ti in np.unique(timed.tool_index):
        tool = tools[timed.tool_names[ti]]
        T = cell.tool_poses(timed.q[timed.tool_index == ti], tool)
        X = np.einsum("tij,mj->tmi", T[:, :3, :3], tool.samples()) + T[:, None, :3, 3]
        low = min(low, float(X[..., 2].min()) - 0.5 * tool.wire_diameter)
    wide = trimesh.creation.box(extents=[3.0, 3.0, 0.02])
    for top, ok in ((low - 0.002, True), (low + 0.002, False)):
        slab = wide.copy()
        slab.apply_translation([0.0, 0.0, top - 0.01])
        clay = Clay(np.asarray(slab.vertices), np.asarray(slab.faces), 0.003)
        if ok:
            fig = check_target_clearance(timed, cell, tools, clay, 1e-3)
            assert fig["least_wire_clearance_m"] == pytest.approx(0.002, abs=2e-4)
        else:
            with pytest.raises(InfeasibleError, match="into the target"):
                check_target_clearance(timed, cell, tools, clay, 1e-3)


def test_refuses_motion_whose_robot_runs_into_an_obstacle(cell_setup):
    """The robot's spheres re-checked along the timed motion: the job passes in the example cell
    (its least obstacle clearance is the figure), and a post standing where the arm passes at
    one moment of the job makes the export refuse, naming the obstacle class."""
    from sculpt.robot.clearance import sphere_clearances
    from sculpt.robot import Cell
    from sculpt.export.checks import check_robot_clearance

    cfg, cell, tools = cell_setup
    timed = make_timed(job(cell))
    fig = check_robot_clearance(timed, cell, tools)
    assert fig["least_obstacles_clearance_m"] > 0 and fig["least_self_clearance_m"] > 0
    # a sphere centred on the wrist's position mid-job (the arm is there then, not at the ends)
    k = len(timed.t) // 2
    kin = cell.forward(timed.q[k:k + 1], jacobians=False)
    c = kin.oMi[0, 4, :3, 3]
    doc = {**cfg, "obstacles": cfg["obstacles"] + [{"name": "post", "kind": "sphere", "size_m": [0.03],
                                                     "pose": {"xyz_m": [float(x) for x in c]}}]}
    blocked = Cell.from_config(doc, tools)
    assert sphere_clearances(blocked, tools[timed.tool_names[0]], None, timed.q[k:k + 1])["obstacles"][0] < 0
    with pytest.raises(InfeasibleError, match="into an obstacle"):
        check_robot_clearance(timed, blocked, tools)


def test_refuses_a_table_turn_that_sweeps_the_target_into_the_robot(cell_setup):
    """At a pause the arm rests while the table turns the clay past it: the turn is re-checked
    every 2 degrees. A small ball of target placed, in the workpiece frame, on the tool's handle
    as it stands half way through a 108 degree turn is clear of the robot at both ends of the turn
    (so at every commanded sample) and inside it half way: the export is refused, naming the turn;
    far from the robot it passes."""
    import trimesh

    from sculpt.geometry.clay import Clay
    from sculpt.robot.clearance import sphere_clearance_arrays
    from sculpt.export.checks import check_turns, turn_configurations
    from sculpt.export.plan import plan_export

    cfg, cell, tools = cell_setup
    timed = make_timed(job(cell, table_steps=(0, 60, 60)))
    plan = plan_export(timed, cell, cfg, tools)
    Q, at = turn_configurations(plan, STEP)
    turns = {k: a for k, acts in plan.actions.items() for a in acts if a.kind == "turntable"}
    assert sorted(set(at.tolist())) == sorted(turns)
    for k, act in turns.items():
        q = Q[at == k]
        assert np.allclose(q[:, :6], plan.q_cmd[k, :6], atol=0.0)
        assert q[0, 6] == pytest.approx((act.step - act.delta) * STEP) and q[-1, 6] == pytest.approx(act.step * STEP)
        assert np.abs(np.diff(q[:, 6])).max() <= np.radians(2.0) + 1e-12
    k = max(turns, key=lambda j: abs(turns[j].delta))
    assert turns[k].delta == 60
    q = Q[at == k]
    tool = tools[timed.tool_names[plan.tool_at[k]]]
    C, radii, _ = cell.sphere_centres(q[len(q) // 2][None], tool)
    W = cell.world_to_workpiece(q[len(q) // 2][None])[0]
    handle = np.arange(len(radii) - len(tool.handle_spheres()), len(radii))
    assert np.allclose(radii[handle], tool.handle_spheres()[:, 3])

    def ball_at(c):
        b = trimesh.creation.icosphere(subdivisions=2, radius=0.005)
        b.apply_translation(W[:3, :3].T @ (c - W[:3, 3]))
        return Clay(np.asarray(b.vertices), np.asarray(b.faces), 0.003)

    ends = [(j, sphere_clearance_arrays(cell, tool, ball_at(C[0, j]), q[[0, -1]], against="target")["target"].min())
            for j in handle]
    j, end_clear = max(ends, key=lambda x: x[1])
    assert end_clear > 0.01
    clay = ball_at(C[0, j])
    around = plan.q_cmd[k - 1:k + 2]
    assert sphere_clearance_arrays(cell, tool, clay, around, against="target")["target"].min() > 0.01
    with pytest.raises(InfeasibleError, match="while the table turns"):
        check_turns(replace(timed, q=plan.q_cmd), plan, cell, cfg, tools, clay)
    far = ball_at(C[0, j] + np.array([0.0, 0.0, 1.0]))
    fig = check_turns(replace(timed, q=plan.q_cmd), plan, cell, cfg, tools, far)
    assert fig["least_turn_target_clearance_m"] > 0.5


def test_the_export_checks_the_motion_the_table_really_makes(cell_setup):
    """Off cut the table holds its last command and turns at the pause, not along the free move
    as the trajectory interpolates it (by up to the whole 108 degree turn here): the robot's
    clearance to a ball of target beside the job is measured on that commanded motion, which
    passes 9 mm nearer the ball than the planned one."""
    import trimesh

    from sculpt.geometry.clay import Clay
    from sculpt.export.checks import check_robot_clearance
    from sculpt.export.plan import plan_export

    cfg, cell, tools = cell_setup
    timed = make_timed(job(cell, table_steps=(0, 60, 60)))
    plan = plan_export(timed, cell, cfg, tools)
    assert np.abs(plan.q_cmd[:, 6] - timed.q[:, 6]).max() == pytest.approx(np.radians(108.0), abs=1e-6)
    b = trimesh.creation.icosphere(subdivisions=2, radius=0.01)
    b.apply_translation([0.0, -0.15, 0.2])
    clay = Clay(np.asarray(b.vertices), np.asarray(b.faces), 0.003)
    planned = check_robot_clearance(timed, cell, tools, clay)["least_target_clearance_m"]
    commanded = check_robot_clearance(replace(timed, q=plan.q_cmd), cell, tools, clay)["least_target_clearance_m"]
    assert planned - commanded > 0.005
    ex = export_urscript(timed, cell, cfg, tools, PROV, target=clay)
    assert ex.limits["robot"]["least_target_clearance_m"] == pytest.approx(commanded, abs=1e-12)
    assert ex.limits["robot"]["least_turn_target_clearance_m"] > 0


def test_a_pause_without_a_turn_need_not_clear_the_target(cell_setup):
    """Where the table does not turn between two cuts the pause is only a rest: a target that
    swallows the tool at every rest pose refuses a job whose table turns, not one whose table
    stays (its pause clearances are reported, negative)."""
    import trimesh

    from sculpt.geometry.surface import SurfaceDistance

    cfg, cell, tools = cell_setup
    big = trimesh.creation.icosphere(subdivisions=2, radius=2.0)
    clay = SurfaceDistance(np.asarray(big.vertices), np.asarray(big.faces, dtype=np.int64))
    still = export_urscript(make_timed(job(cell, table_steps=(0, 0, 0))), cell, cfg, tools, PROV, clay=clay)
    assert max(still.plan.figures["pause_clearance_mm"]) < 0
    with pytest.raises(InfeasibleError, match="table turns"):
        export_urscript(make_timed(job(cell, table_steps=(0, 10, 10))), cell, cfg, tools, PROV, clay=clay)


def _turns_between_cuts(cell, fractions, angles):
    """A job whose table, between its first two cuts, holds the first cut's angle and turns with
    the arm at rest at the rest samples at ``fractions`` of the gap's rest samples, to each of
    ``angles`` (rad) and at the last one to the next cut's (retime's output for stops).
    Returns (arrays, the turn samples)."""
    from sculpt.export.plan import stop_excess

    arrays = job(cell, table_steps=(0, 60, 60))
    q, qd, qdd = arrays["q"], arrays["qd"], arrays["qdd"]
    cut = arrays["cut_id"]
    end0, start1 = int(np.flatnonzero(cut == 0)[-1]) + 1, int(np.flatnonzero(cut == 1)[0])
    rest = np.flatnonzero(stop_excess(make_timed(arrays), cell.acceleration_limit)[end0:start1] <= 0.0) + end0
    ks = [int(rest[int(f * len(rest))]) for f in fractions]
    assert end0 < ks[0] and ks == sorted(set(ks)) and ks[-1] < start1
    bounds = [end0] + ks + [start1]
    values = [q[end0 - 1, 6]] + list(angles) + [q[start1, 6]]
    for a, b, v in zip(bounds[:-1], bounds[1:], values):
        q[a:b, 6] = v
    qd[end0:start1, 6] = qdd[end0:start1, 6] = 0.0
    return arrays, ks


def test_the_pause_is_where_the_trajectory_turns_the_table(cell_setup):
    """A timed trajectory that holds the table on the previous cut's angle up to a sample where
    the arm rests and jumps to the next cut's there (retime's output for a stop): the pause is
    that sample, whatever the sweep's clearance elsewhere, and the commanded table is then the
    timed one everywhere."""
    import trimesh

    from sculpt.geometry.surface import SurfaceDistance
    from sculpt.export.plan import plan_export

    cfg, cell, tools = cell_setup
    arrays, (k,) = _turns_between_cuts(cell, [0.5], [])
    timed = make_timed(arrays)
    ball = trimesh.creation.icosphere(subdivisions=3, radius=0.03)
    clay = SurfaceDistance(np.asarray(ball.vertices), np.asarray(ball.faces, dtype=np.int64))
    plan = plan_export(timed, cell, cfg, tools, clay=clay)
    assert plan.figures["pauses"][1] == k
    assert np.abs(plan.q_cmd[:, 6] - timed.q[:, 6]).max() < 1e-9


def test_every_turn_of_the_table_between_two_cuts_is_commanded(cell_setup):
    """A gap in which the trajectory turns the table twice (as between two patches: to an angle
    between, then to the next cut's), each time with the arm at rest: both turns are commanded
    where the trajectory makes them, the commanded table is the timed one everywhere (the motion
    between the turns was planned at the angle between them, not at the next cut's), the pause
    is the last turn, and the turns the export checks are both."""
    from sculpt.export.checks import turn_configurations
    from sculpt.export.plan import plan_export

    cfg, cell, tools = cell_setup
    step = np.radians(cfg["turntable"]["step_deg"])
    arrays, (k1, k2) = _turns_between_cuts(cell, [1 / 3, 2 / 3], [-20 * step])
    timed = make_timed(arrays)
    plan = plan_export(timed, cell, cfg, tools)
    assert plan.figures["pauses"][1] == k2
    assert np.abs(plan.q_cmd[:, 6] - timed.q[:, 6]).max() < 1e-9
    turns = {k: [a.step for a in acts if a.kind == "turntable"] for k, acts in plan.actions.items()}
    assert turns[k1] == [-20] and turns[k2] == [60]
    assert plan.figures["turntable_total_steps"] == 20 + 80
    Q, at = turn_configurations(plan, step)
    assert set(at.tolist()) >= {k1, k2}
    assert np.degrees(Q[at == k1, 6]).min() == pytest.approx(-36.0) and np.degrees(Q[at == k2, 6]).max() == pytest.approx(108.0)


def test_a_turn_the_trajectory_makes_at_a_stop_is_the_turn_commanded(cell_setup):
    """Between two cuts of one patch the trajectory turns the table at a stop (its angle jumps
    there with the arm at rest) by 187 deg the long way: the command turns the same way, the
    sweep the optimiser checked, not the short way (173 deg the other way). Without the jump (the
    table drifting between the cuts) the short way stays the rule."""
    from types import SimpleNamespace

    from sculpt.export.plan import cut_angles

    cfg, cell, _ = cell_setup
    step = cfg["turntable"]["step_deg"]
    a0, a1 = np.radians(52.2), np.radians(52.2 - 187.2)
    q = np.zeros((2000, cell.nq))
    q[:1000, -1], q[1000:, -1] = a0, a1                   # the jump at sample 1000, between the cuts
    q[:, 0] = np.r_[np.linspace(0.0, 0.5, 990), np.full(20, 0.5), np.linspace(0.5, 0.0, 990)]   # rests 990-1009
    timed = SimpleNamespace(q=q, patch_id=np.zeros(2000, np.int64), control_period=0.008)
    cuts = [(2, 8), (1990, 1998)]
    steps = cut_angles(timed, cell, cfg, cuts).steps
    assert steps[1] - steps[0] == round(-187.2 / step)
    q[500:1500, -1] = np.linspace(a0, a1, 1000)           # no jump: a turn over a thousand periods
    steps = cut_angles(timed, cell, cfg, cuts).steps
    assert steps[1] - steps[0] == round(172.8 / step)
