"""export-urscript's own re-check of what its programs command: joint speed and acceleration,
tool speed relative to the workpiece on cut and free motion, the turntable turned only with the
arm at rest; derived from the commanded targets, never from the timed trajectory's velocities."""

from __future__ import annotations

import copy
from pathlib import Path

import numpy as np
import pytest

from sculpt.core.errors import InfeasibleError
from sculpt.export.urscript import export_urscript

from test_urscript import PROV, STEP, cell_setup, job, make_timed, stage_inputs, write_timed  # noqa: F401 (fixtures)

ROOT = Path(__file__).resolve().parent.parent
GOLDEN = ROOT / "tests" / "golden"

#: segments of :func:`test_urscript.job` (8 ms samples): free 9 s, inter 1 s, cut 2 s, inter 1 s, free 5 s ...
FIRST_FREE_MID = 500
SECOND_FREE = (1625, 2250)


def refusal(cfg, cell, tools, arrays) -> str:
    with pytest.raises(InfeasibleError) as e:
        export_urscript(make_timed(arrays), cell, cfg, tools, PROV)
    return str(e.value)


def displaced(cell, k: int, j: int, by: float) -> dict:
    """The synthetic job with sample k of joint j moved by ``by`` rad, its qd and qdd left as they were."""
    arrays = job(cell)
    arrays["q"] = arrays["q"].copy()
    arrays["q"][k, j] += by
    return arrays


def test_a_timed_file_with_one_displaced_sample_is_refused(stage_inputs, cell_setup, run_cli, tmp_path):
    cfg, cell, tools = cell_setup
    d, cell_path, _ = stage_inputs
    arrays = displaced(cell, FIRST_FREE_MID, 0, 0.5)        # inside the limits; qd says nothing moved
    bad = write_timed(tmp_path / "bad.npz", cell, tools, arrays, cell_path=cell_path)
    out = tmp_path / "out" / "program.script"
    rc, _, err = run_cli("export-urscript", "--timed", bad, "--cell", cell_path, "-o", out)
    print(err)
    assert rc == 3 and "Traceback" not in err
    assert "commanded joint speed of joint shoulder_pan_joint" in err and ": 62.4453 rad/s, limit 3.14159 rad/s" in err
    assert "of program sculpt_job_01 (sample 500" in err
    assert not (tmp_path / "out").exists() or not any((tmp_path / "out").iterdir())


def test_joint_speed(cell_setup):
    cfg, cell, tools = cell_setup
    msg = refusal(cfg, cell, tools, displaced(cell, FIRST_FREE_MID, 2, 0.05))
    print(msg)
    assert msg.startswith("the commanded joint speed of joint elbow_joint breaks its limit at target")
    assert "(sample 500, t = 4.000 s)" in msg and "limit 3.14159 rad/s" in msg


def test_joint_acceleration(cell_setup):
    cfg, cell, tools = cell_setup
    msg = refusal(cfg, cell, tools, displaced(cell, FIRST_FREE_MID, 3, 0.004))   # 0.5 rad/s for 8 ms
    print(msg)
    assert msg.startswith("the commanded joint acceleration of joint wrist_1_joint breaks its limit at target")
    assert "rad/s^2, limit 8 rad/s^2" in msg


def test_cut_tool_speed(cell_setup):
    cfg, cell, tools = cell_setup
    msg = refusal(cfg, cell, tools, job(cell, cut_s=0.5))          # 8 cm in 0.5 s: ~300 mm/s at the peak
    print(msg)
    assert msg.startswith("the commanded tool speed in cut 0 breaks its limit at target")
    assert "mm/s, limit 80 mm/s" in msg


def test_free_tool_speed(cell_setup):
    cfg, cell, tools = cell_setup
    slow = copy.deepcopy(cfg)
    slow["limits"]["free_tool_speed_mm_s"] = 25.0   # the job's free moves reach ~32 mm/s
    msg = refusal(slow, cell, tools, job(cell))
    print(msg)
    assert msg.startswith("the commanded tool speed on free motion breaks its limit at target")
    assert "limit 25 mm/s" in msg


def _table_jump_mid_move(cell):
    """The synthetic job whose table jumps in the middle of a free move, where the qd of the file
    claims the arm is at rest (sample m)."""
    arrays = job(cell)
    a, b = SECOND_FREE
    m = (a + b) // 2
    for name in ("q", "qd"):
        arrays[name] = arrays[name].copy()
    arrays["q"][a:m, 6] = 0.0
    arrays["q"][m:b, 6] = 10 * STEP
    arrays["qd"][a:b, 6] = 0.0
    arrays["qd"][m] = 0.0
    assert np.abs(job(cell)["qd"][m, :6]).max() > 0.1
    return arrays, m


def test_a_table_jump_while_the_arm_moves_is_not_a_pause(cell_setup):
    """The pause (where the table turns) is placed where the joint positions are at rest, not
    where the file's qd says so: the turn is commanded elsewhere, at a stop the check accepts."""
    from sculpt.export.plan import joint_accel_limit, plan_export, stop_excess

    cfg, cell, tools = cell_setup
    arrays, m = _table_jump_mid_move(cell)
    timed = make_timed(arrays)
    plan = plan_export(timed, cell, cfg, tools)
    turns = [k for k, acts in plan.actions.items() if any(a.kind == "turntable" for a in acts)]
    assert m not in turns and m not in plan.figures["pauses"]
    excess = stop_excess(timed, joint_accel_limit(cell, cfg))
    assert excess[m] > 0 and all(excess[k] <= 0 for k in turns)


def test_turntable_turned_while_the_arm_moves(cell_setup):
    """Programs that turn the table at a target where the arm moves (here: the turn before the
    second cut moved into the middle of that cut, a fast one whose targets are the control
    period apart) are refused, naming the target and the joint."""
    from sculpt.core.trajectory import CUT
    from sculpt.export.checks import check_commanded, commanded_motion
    from sculpt.export.plan import plan_export
    from sculpt.export.program import build_programs

    cfg, cell, tools = cell_setup
    timed = make_timed(job(cell, table_steps=(0, 60, 60), cut_s=0.3))
    plan = plan_export(timed, cell, cfg, tools)
    programs = build_programs(timed, plan, cell, cfg, tools, PROV)
    pause = plan.figures["pauses"][1]
    prog = next(p for p in programs if pause in p.actions)
    cut = np.flatnonzero((np.asarray(timed.segment) == CUT) & (np.arange(timed.K) > pause))
    cut = cut[:np.argmax(np.diff(cut) > 1)] if (np.diff(cut) > 1).any() else cut
    moving = int(prog.targets[np.searchsorted(prog.targets, cut[len(cut) // 2])])
    prog.actions[moving] = prog.actions.pop(pause)
    # the plan's table as such programs hold it (turned at ``moving``): only the turn is wrong
    q_cmd = plan.q_cmd.copy()
    q_cmd[pause:moving, 6] = q_cmd[pause - 1, 6]
    motion = commanded_motion(programs, plan, timed, cfg, STEP)
    with pytest.raises(InfeasibleError) as e:
        check_commanded(motion, programs, q_cmd, timed, cell, cfg, tools)
    msg = str(e.value)
    print(msg)
    assert msg.startswith("the turntable turns at target ")
    assert f"(sample {moving}, t = {timed.t[moving]:.3f} s) while the arm moves: the arm arrives on joint" in msg


def test_the_velocities_of_the_timed_file_are_only_a_hint(cell_setup):
    """qd and qdd far over the limits, the positions as planned: the same program."""
    cfg, cell, tools = cell_setup
    arrays = job(cell)
    text = [p.text for p in export_urscript(make_timed(arrays), cell, cfg, tools, PROV).programs]
    arrays["qd"] = arrays["qd"] * 4.0
    arrays["qdd"] = arrays["qdd"] * 20.0
    assert [p.text for p in export_urscript(make_timed(arrays), cell, cfg, tools, PROV).programs] == text


def test_the_golden_case_exports_the_same_bytes(run_cli, tmp_path):
    out = tmp_path / "program.script"
    rc, _, err = run_cli("export-urscript", "--timed", GOLDEN / "expected" / "timed.npz",
                         "--cell", GOLDEN / "case" / "cell.json", "-o", out)
    assert rc == 0, err
    assert out.read_bytes() == (GOLDEN / "expected" / "program.script").read_bytes()
    assert (tmp_path / "program-index.json").read_bytes() == (GOLDEN / "expected" / "program-index.json").read_bytes()


def test_the_golden_case_exports_in_movej_too(run_cli, tmp_path):
    """movej programs stop the arm only at the stops (where it rests): blends round every other
    target, a cut's ends included, so the re-check accepts them."""
    out = tmp_path / "program.script"
    rc, _, err = run_cli("export-urscript", "--motion", "movej", "--timed", GOLDEN / "expected" / "timed.npz",
                         "--cell", GOLDEN / "case" / "cell.json", "-o", out)
    assert rc == 0, err
    text = out.read_text()
    assert "movej(" in text and "servoj(" not in text


def test_the_plan_must_hold_the_table_where_the_programs_do(cell_setup):
    """The clearance re-checks read the plan's configurations: a plan whose table moves between
    two turntable commands (what no program can do) is refused."""
    from sculpt.export.checks import check_commanded, commanded_motion
    from sculpt.export.plan import plan_export
    from sculpt.export.program import build_programs

    cfg, cell, tools = cell_setup
    timed = make_timed(job(cell))
    plan = plan_export(timed, cell, cfg, tools)
    programs = build_programs(timed, plan, cell, cfg, tools, PROV)
    motion = commanded_motion(programs, plan, timed, cfg, STEP)
    check_commanded(motion, programs, plan.q_cmd, timed, cell, cfg, tools)
    plan.q_cmd[FIRST_FREE_MID, 6] += STEP
    with pytest.raises(InfeasibleError) as e:
        check_commanded(motion, programs, plan.q_cmd, timed, cell, cfg, tools)
    print(e.value)
    assert str(e.value).startswith("the turntable would turn while the arm moves: at target")
    assert f"(sample {FIRST_FREE_MID})" in str(e.value)
