"""Stages killed while they write, and two writers at once: a stage's outputs stay one set.

Each stage that writes a set (init-paths, export-urscript, simulate) runs as a real process over
an older set of the same names and is SIGKILLed: at random moments (a few seeds), while it writes
its temp files, just after its first rename and just before its last. Afterwards every file is
whole (the old or the new bytes, never a part), a set is either all old, all new, or refused by
its reader (the report's ``outputs_sha256`` disagrees with a file beside it, and the primary is
the old one, so make remakes it); the next run of the stage leaves no temp file and writes the
whole new set. Two processes writing different sets into one folder at once leave one whole set.
"""

from __future__ import annotations

import json
import os
import random
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from sculpt.core.errors import UserError
from stages._outputs import check_manifest
from tests.test_determinism import ROOT, golden_outputs, without_timings

CASE = ROOT / "tests" / "golden" / "case"

#: Run a stage, killing itself at a chosen point of its writing:
#: ``write K`` after its K-th temp file is on disk, ``replace K`` just before its K-th rename into the
#: output folder (``replace 2``: just after the first), ``slow 0`` sleeping after each rename.
DRIVER = r"""
import os, signal, sys, time
mode, at, folder = sys.argv[1], int(sys.argv[2]), os.path.realpath(sys.argv[3])
argv = sys.argv[4:]
import sculpt.core.files as files
import stages._outputs as outputs
count = {"write": 0, "replace": 0}
real_write, real_replace = files.write_temp, os.replace

def write_temp(path, data):
    tmp = real_write(path, data)
    count["write"] += 1
    if mode == "write" and count["write"] == at:
        os.kill(os.getpid(), signal.SIGKILL)
    return tmp

def replace(src, dst, *a, **k):
    if os.path.dirname(os.path.realpath(dst)) == folder:
        count["replace"] += 1
        if mode == "replace" and count["replace"] == at:
            os.kill(os.getpid(), signal.SIGKILL)
    out = real_replace(src, dst, *a, **k)
    if mode == "slow":
        time.sleep(0.3)
    return out

outputs.write_temp = write_temp
os.replace = replace
from stages.cli import main
sys.exit(main(argv))
"""

ENV = {**os.environ, "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1"}


def _stage_args(stage: str, d: Path, out: Path, variant: bool) -> list[str]:
    """The stage's arguments on the golden artefacts in ``d``; ``variant``: inputs giving another set."""
    design, cell = str(d / ("design-b.json" if variant else "design.json")), str(d / ("cell-b.json" if variant else "cell.json"))
    if stage == "init-paths":
        return ["init-paths", "-q", "--patches", str(d / "patches.npz"), "--design", design, "--cell", str(d / "cell.json"),
                "-o", str(out / "toolpaths.npz")]
    if stage == "export-urscript":
        return ["export-urscript", "-q", "--timed", str(d / "timed.npz"), "--cell", cell, "-o", str(out / "program.script")]
    return ["simulate", "-q", "--patches", str(d / "patches.npz"), "--poses", str(d / "poses.npz"), "--cell", cell,
            "-o", str(out / "carved.ply")]


#: The set of each stage: primary first, report last.
SETS = {
    "init-paths": ("toolpaths.npz", "toolpaths-report.json"),
    "export-urscript": ("program.script", "program-index.json", "trajectory.mcap", "export-report.json"),
    "simulate": ("carved.ply", "preview.png", "fidelity.json"),
}


def _content(path: Path):
    """What a member holds, for comparing runs: bytes, or a report up to its timings and its inputs."""
    if path.suffix == ".json":
        doc = without_timings(json.loads(path.read_text()))  # a torn JSON file fails here
        doc.pop("inputs", None)
        return doc
    return path.read_bytes()


@pytest.fixture(scope="module")
def sets(tmp_path_factory):
    """Inputs, and the old (variant inputs) and new set of every stage, made in-process."""
    from stages.cli import main

    golden = golden_outputs(tmp_path_factory)
    d = tmp_path_factory.mktemp("fault-inputs")
    for name in ("patches.npz", "poses.npz", "timed.npz"):
        shutil.copy(golden / name, d / name)
    for name in ("design.json", "cell.json", "surface.ply"):
        shutil.copy(CASE / name, d / name)
    design = json.loads((CASE / "design.json").read_text())
    design["patches"]["*"]["n_paths"] = 4
    (d / "design-b.json").write_text(json.dumps(design))
    cell = json.loads((CASE / "cell.json").read_text())
    cell["simulate"]["voxel_mm"] = 1.5
    cell["name"] = "another-cell"  # programs and logs name their cell
    (d / "cell-b.json").write_text(json.dumps(cell))
    made = {}
    for stage in SETS:
        for variant in (True, False):
            out = tmp_path_factory.mktemp(f"{stage}-{'old' if variant else 'new'}")
            assert main(_stage_args(stage, d, out, variant)) == 0
            made[stage, variant] = out
    return d, made


def _state(stage: str, out: Path, old: Path, new: Path) -> str:
    """'old', 'new' or 'mixed' (then refused by the report's reader); every member whole."""
    names = SETS[stage]
    kinds = set()
    for name in names:
        now = _content(out / name)
        if now == _content(old / name) == _content(new / name):
            continue  # the same in both sets
        if now == _content(old / name):
            kinds.add("old")
        elif now == _content(new / name):
            kinds.add("new")
        else:
            raise AssertionError(f"{stage}: {name} is neither the old nor the new file")
    if len(kinds) <= 1:
        return kinds.pop() if kinds else "old"
    report = out / names[-1]
    with pytest.raises(UserError, match="is not the file this report was written with"):
        check_manifest(report, json.loads(report.read_text()), out / names[0])
    assert _content(out / names[0]) == _content(old / names[0]), f"{stage}: the primary of a mixed set is new"
    return "mixed"


def _temps(out: Path) -> list[str]:
    return sorted(p.name for p in out.iterdir() if p.name.endswith(".tmp"))


#: (stage, mode, at): kills at the writes and renames of every stage, and at random moments
KILLS = list(dict.fromkeys(
    [(s, "write", 1) for s in SETS] + [(s, "write", len(SETS[s])) for s in SETS]
    + [(s, "replace", 2) for s in SETS] + [(s, "replace", len(SETS[s])) for s in SETS]
    + [(s, "random", seed) for s in SETS for seed in (1, 2, 3)]))


@pytest.mark.parametrize("stage,mode,at", KILLS, ids=[f"{s}-{m}-{a}" for s, m, a in KILLS])
def test_a_killed_stage_leaves_one_set(stage, mode, at, sets, tmp_path):
    from stages.cli import main

    d, made = sets
    old, new = made[stage, True], made[stage, False]
    out = tmp_path / "out"
    shutil.copytree(old, out)
    argv = _stage_args(stage, d, out, False)
    cmd = [sys.executable, "-c", DRIVER, mode if mode != "random" else "none", str(at), str(out), *argv]
    proc = subprocess.Popen(cmd, env=ENV, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    if mode == "random":
        time.sleep(random.Random(at).uniform(0.5, 4.0))
        proc.send_signal(signal.SIGKILL)
    _, err = proc.communicate(timeout=300)
    if mode != "random":
        assert proc.returncode == -signal.SIGKILL, err.decode()[-2000:]
    assert proc.returncode in (0, -signal.SIGKILL), err.decode()[-2000:]
    state = _state(stage, out, old, new)
    if mode == "write":
        assert state == "old"
    if mode == "replace":  # a member renamed first may be the same in both sets
        assert state == ("mixed" if at == len(SETS[stage]) else state) and state in ("old", "mixed")
    # the next run: the whole new set, no temp file of the killed run left
    assert main(argv) == 0
    assert _temps(out) == []
    assert _state(stage, out, old, new) == "new"


def test_two_writers_at_once_leave_one_whole_set(sets, tmp_path):
    """Two exports of different sets (another cell.json) into one folder, each pausing between its renames: the
    folder lock keeps each set whole (without it the renames interleave)."""
    d, made = sets
    out = tmp_path / "out"
    out.mkdir()
    procs = []
    for variant in (True, False):
        argv = _stage_args("export-urscript", d, out, variant)
        procs.append(subprocess.Popen([sys.executable, "-c", DRIVER, "slow", "0", str(out), *argv], env=ENV,
                                      stdout=subprocess.DEVNULL, stderr=subprocess.PIPE))
    for p in procs:
        _, err = p.communicate(timeout=300)
        assert p.returncode == 0, err.decode()[-2000:]
    assert _state("export-urscript", out, made["export-urscript", True], made["export-urscript", False]) in ("old", "new")
    assert _temps(out) == []


def test_a_stale_temp_of_a_dead_writer_is_removed_and_a_live_one_kept(sets, tmp_path):
    from stages.cli import main

    d, made = sets
    out = tmp_path / "out"
    shutil.copytree(made["init-paths", True], out)
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    stale = out / f".toolpaths.npz.{dead.stdout.strip()}-abc123.tmp"
    live = out / f".toolpaths.npz.{os.getppid()}-abc123.tmp"
    stale.write_bytes(b"part")
    live.write_bytes(b"part")
    assert main(_stage_args("init-paths", d, out, False)) == 0
    assert not stale.exists() and live.exists()


def test_the_fingerprint_is_of_the_bytes_loaded(sets, tmp_path, monkeypatch):
    """simulate --poses while another process replaces the poses file: fidelity.json records the
    sha256 of the poses that were carved (the file is read once)."""
    import hashlib

    import stages.simulate as simulate_stage
    from stages.cli import main

    d, _ = sets
    poses = tmp_path / "poses.npz"
    shutil.copy(d / "poses.npz", poses)
    loaded = hashlib.sha256(poses.read_bytes()).hexdigest()
    real = simulate_stage.carve

    def carve_while_replaced(*args, **kwargs):
        poses.write_bytes(b"another poses set")  # replaced after it was read
        return real(*args, **kwargs)

    monkeypatch.setattr(simulate_stage, "carve", carve_while_replaced)
    out = tmp_path / "out" / "carved.ply"
    assert main(["simulate", "-q", "--patches", str(d / "patches.npz"), "--cell", str(d / "cell.json"),
                 "--poses", str(poses), "-o", str(out)]) == 0
    assert json.loads((out.parent / "fidelity.json").read_text())["inputs"]["poses"] == loaded


@pytest.fixture
def small_disk(tmp_path):
    """A 20 kB tmpfs (skipped where mounting is not allowed), unmounted afterwards."""
    disk = tmp_path / "disk"
    disk.mkdir()
    if subprocess.run(["mount", "-t", "tmpfs", "-o", "size=20k", "tmpfs", str(disk)], capture_output=True).returncode:
        pytest.skip("cannot mount a tmpfs here")
    try:
        yield disk
    finally:
        subprocess.run(["umount", "-l", str(disk)], capture_output=True)


def test_a_full_disk_and_a_read_only_file_system_leave_the_old_set(sets, small_disk, capsys):
    """Real ones, not simulated: one error line naming the file, exit 2, the old set untouched, no temp file."""
    from stages.cli import main

    d, made = sets
    for name in SETS["init-paths"]:
        shutil.copy(made["init-paths", True] / name, small_disk / name)
    before = {p.name: p.read_bytes() for p in small_disk.iterdir()}
    argv = _stage_args("init-paths", d, small_disk, False)
    for why in ("no space left on the device", "the file system is read-only"):
        if why.endswith("read-only"):
            assert subprocess.run(["mount", "-o", "remount,ro", str(small_disk)]).returncode == 0
        capsys.readouterr()
        assert main(argv) == 2
        err = [line for line in capsys.readouterr().err.splitlines() if not line.startswith("warning: ")]
        assert len(err) == 1 and err[0].startswith("sculpt init-paths: error: ") and why in err[0], err
        assert str(small_disk) in err[0]
        assert {p.name: p.read_bytes() for p in small_disk.iterdir()} == before
