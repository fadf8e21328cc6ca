"""The command line: every stage listed, help with defaults, errors as exit 2 with no traceback."""

from __future__ import annotations

import argparse
import subprocess
import sys

import pytest

from sculpt import __version__
from stages.cli import build_parser, stage_modules

EXPECTED_STAGES = ["orient", "decompose", "reach", "init-paths", "tool-directions", "cell-check", "optimise", "retime",
                   "export-urscript", "simulate", "summary", "studio"]


def _subparsers(parser):
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            return action
    raise AssertionError("no subcommands")


def test_version(run_cli, capsys):
    with pytest.raises(SystemExit) as e:
        run_cli("--version")
    assert e.value.code == 0
    assert capsys.readouterr().out.strip() == f"sculpt {__version__}"


def test_every_stage_is_discovered_in_pipeline_order():
    assert [m.NAME for m in stage_modules()] == EXPECTED_STAGES


def test_help_lists_every_stage_with_its_summary():
    # one real process, as a user runs it
    out = subprocess.run([sys.executable, "-m", "stages", "--help"], capture_output=True, text=True)
    assert out.returncode == 0
    flat = " ".join(out.stdout.split())
    for mod in stage_modules():
        assert mod.NAME in flat
        assert " ".join(mod.SUMMARY.split())[:40] in flat, mod.NAME


def test_every_stage_help_shows_every_option_with_its_default():
    sub = _subparsers(build_parser())
    for name, p in sub.choices.items():
        text = p.format_help()
        assert "--verbose" in text and "--quiet" in text, name
        for action in p._actions:
            if action.option_strings and action.help not in (None, argparse.SUPPRESS):
                assert action.option_strings[-1] in text, (name, action.option_strings)
                if action.default not in (None, False, argparse.SUPPRESS) and action.dest != "help":
                    assert "(default:" in text, (name, action.dest)
        outputs = [a for a in p._actions if "--output" in a.option_strings]
        assert outputs or name in ("cell-check", "summary", "studio"), f"{name} has no -o/--output"


def test_no_stage_prints_help(run_cli):
    rc, out, _ = run_cli()
    assert rc == 2 and "stages" in out


def test_user_error_is_exit_2_without_traceback(run_cli, tmp_path):
    rc, out, err = run_cli("decompose", "--design", tmp_path / "missing.json", "-o", tmp_path / "p.npz")
    assert rc == 2
    assert err.startswith("sculpt decompose: error: ") and "missing.json" in err
    assert "Traceback" not in err and not (tmp_path / "p.npz").exists()


def test_make_remakes_a_deleted_part_and_keeps_every_artefact(tmp_path):
    """The Makefile on a run whose artefacts are all up to date (stand-in files, oldest first): a
    per-patch part deleted (to have it optimised again) is made again, with the merge and what
    follows it; nothing is made when nothing is missing; and the artefacts a chain of stages makes
    on the way to a goal are kept (they are not intermediates make deletes)."""
    import os
    import shutil
    from pathlib import Path

    root = Path(__file__).resolve().parent.parent
    shutil.copy(root / "Makefile", tmp_path / "Makefile")
    files = [".venv/.installed", "pyproject.toml", "examples/x/design.json", "examples/x/cell.json",
             "examples/x/m.obj", "build/x/patches.npz", "build/x/toolpaths.npz", "build/x/poses.npz",
             "build/x/optimise/parts.mk", "build/x/optimise/0.npz", "build/x/optimise/1.npz",
             "build/x/trajectory.npz", "build/x/timed.npz", "build/x/program.script",
             "build/x/initial/carved.ply", "build/x/final/carved.ply"]
    for k, f in enumerate(files):
        p = tmp_path / f
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text("OPTIMISE_PARTS_x := build/x/optimise/0.npz build/x/optimise/1.npz\n" if f.endswith(".mk") else "")
        os.utime(p, (1e9 + k, 1e9 + k))
    (tmp_path / "pyproject.toml").touch()
    os.utime(tmp_path / "pyproject.toml", (1e9, 1e9))

    def planned():
        out = subprocess.run(["make", "-n", "pipeline", "EXAMPLE=x"], cwd=tmp_path, capture_output=True, text=True)
        assert out.returncode == 0, out.stderr
        # the summary that ends the pipeline reads reports and makes nothing
        return [line for line in out.stdout.splitlines() if "sculpt" in line and "sculpt summary" not in line]

    assert planned() == []
    (tmp_path / "build/x/optimise/1.npz").unlink()
    cmds = planned()
    assert any("--patch-id 1" in c for c in cmds) and not any("--patch-id 0" in c for c in cmds)
    assert any("--merge" in c for c in cmds) and any("retime" in c for c in cmds)
    # a goal a chain leads to: the stages on the way keep what they write
    fake = tmp_path / "fake-sculpt"
    fake.write_text('#!/bin/sh\nwhile [ $# -gt 0 ]; do [ "$1" = "-o" ] && touch "$2"; shift; done\n')
    fake.chmod(0o755)
    for f in ("build/x/patches.npz", "build/x/toolpaths.npz", "build/x/poses.npz"):
        (tmp_path / f).unlink()
    out = subprocess.run(["make", "build/x/poses.npz", "EXAMPLE=x", f"SCULPT={fake}"], cwd=tmp_path,
                         capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert all((tmp_path / f).exists() for f in ("build/x/patches.npz", "build/x/toolpaths.npz", "build/x/poses.npz"))


def test_usage_errors_are_one_line(run_cli):
    for argv in (["decompose"], ["simulate", "--patches", "p.npz", "--cell", "c.json", "--poses", "a", "--timed", "b",
                                 "-o", "x.ply"], ["export-urscript", "--motion", "teleport"]):
        with pytest.raises(SystemExit) as e:
            run_cli(*argv)
        assert e.value.code == 2
    import subprocess as sp

    out = sp.run([sys.executable, "-m", "stages", "retime", "--cell"], capture_output=True, text=True)
    lines = out.stderr.strip().splitlines()
    assert out.returncode == 2 and len(lines) == 1 and lines[0].startswith("sculpt retime: error: "), out.stderr
