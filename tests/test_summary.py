"""`sculpt summary`: the table make pipeline ends with, read off a build folder's reports."""

from __future__ import annotations

import json
import shutil

from stages.cli import main
from tests.golden.refresh import EXPECTED


def test_summary_tables_the_golden_reports(tmp_path, capsys):
    shutil.copytree(EXPECTED, tmp_path / "run")
    assert main(["summary", str(tmp_path / "run")]) == 0
    out = capsys.readouterr().out.splitlines()
    report = json.loads((EXPECTED / "optimise-report.json").read_text())
    rows = {line.split()[0]: line.split() for line in out if line.split()}
    for p in report["patches"]:
        row = rows[p["name"]]
        assert row[1] == p["status"]
        assert int(row[2]) == sum(ph["iterations"] for ph in p["phases"])
        assert int(row[4]) == p["cut_points"]
    assert any(line.startswith("program:") and line.endswith("program.script") for line in out)
    assert any("within tolerance" in line for line in out)


def test_summary_of_a_partial_run_shows_what_is_there(tmp_path, capsys):
    (tmp_path / "run").mkdir()
    shutil.copy(EXPECTED / "optimise-report.json", tmp_path / "run")
    assert main(["summary", str(tmp_path / "run")]) == 0
    out = capsys.readouterr().out
    assert "status" in out and "program:" not in out and "fabrication" not in out


def test_summary_refuses_a_folder_without_reports(tmp_path, capsys):
    assert main(["summary", str(tmp_path)]) == 2
    assert main(["summary", str(tmp_path / "missing")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and all(line.startswith("sculpt summary: error: ") for line in err)
