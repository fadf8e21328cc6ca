"""Print what a pipeline run came to, from the reports in its build folder: one row per patch
(status, iterations, seconds, cut points, cut points left uncut), the fabrication time, the
simulated fidelity, and where the program, the MCAP log, the previews and the reports are.

Reads only what is there (a run that stopped after optimise gets the optimise table); writes
nothing. ``make pipeline`` ends with it."""

from __future__ import annotations

from pathlib import Path

from sculpt.core.artefacts import load_json
from sculpt.core.errors import UserError
from sculpt.simulate.fidelity import untouched_text
from stages._outputs import check_manifest

NAME = "summary"
SUMMARY = "print a build folder's per-patch table (status, iterations, seconds, uncut points) and its outputs"
ORDER = 95

#: the reports a summary reads, as (file in the build folder, schema, the primary artefact it reports on)
REPORTS = {"optimise": ("optimise-report.json", "sculpt.optimise-report", "trajectory.npz"),
           "retime": ("retime-report.json", "sculpt.retime-report", "timed.npz"),
           "export": ("export-report.json", "sculpt.export-report", "program.script"),
           "fidelity": ("final/fidelity.json", "sculpt.fidelity", "final/carved.ply")}

#: the outputs a summary points to, as (label, file in the build folder)
OUTPUTS = (("program", "program.script"), ("index", "program-index.json"), ("mcap", "trajectory.mcap"),
           ("preview", "initial/preview.png"), ("preview", "final/preview.png"),
           ("report", "optimise-report.json"), ("report", "retime-report.json"),
           ("report", "export-report.json"), ("report", "final/fidelity.json"))


def configure(parser) -> None:
    parser.add_argument("build", metavar="FOLDER", help="a build folder, e.g. build/head (the outputs of make pipeline)")


def run(args) -> int:
    folder = Path(args.build)
    if not folder.is_dir():
        raise UserError("expected a build folder (the outputs of make pipeline)", file=folder)
    reports = {k: load_json(folder / name, schema) for k, (name, schema, _) in REPORTS.items()
               if (folder / name).is_file()}
    for k, doc in reports.items():  # a set an interrupted run left mixed: its figures are not of its files
        name, _, primary = REPORTS[k]
        check_manifest(folder / name, doc, folder / primary)
    if not reports:
        raise UserError("no reports here (optimise-report.json, retime-report.json, ...): run the pipeline first",
                        file=folder)
    print("\n".join(format_summary(folder, reports)))
    return 0


def patch_rows(report: dict) -> list[str]:
    """The per-patch table of an optimise report, header first."""
    rows = [f"{'patch':<16} {'status':<11} {'iterations':>10} {'seconds':>8} {'cut points':>10} {'uncut':>6}"]
    for p in report["patches"]:
        iterations = sum(ph["iterations"] for ph in p["phases"])
        uncut = sum(r["end"] - r["first"] for r in p["uncut_points"] + p["dropped_cuts"])
        rows.append(f"{p['name'][:16]:<16} {p['status']:<11} {iterations:>10} {p['seconds']:>8.1f} "
                    f"{p['cut_points']:>10} {uncut:>6}")
    return rows


def format_summary(folder: Path, reports: dict) -> list[str]:
    """The summary's lines: the patch table, the run's figures, the outputs that exist."""
    lines = [""]
    if "optimise" in reports:
        lines += patch_rows(reports["optimise"])
        lines.append("")
    if "retime" in reports:
        r = reports["retime"]
        lines.append(f"fabrication {r['duration_s'] / 60:.1f} min; cut time inside the cut window "
                     f"{100 * r['cut']['time_in_window_fraction']:.0f} %")
    if "fidelity" in reports:
        o = reports["fidelity"]["overall"]
        untouched = untouched_text(o, reports["fidelity"]["params"]["within_mm"])
        lines.append(f"simulated carving: {100 * o['within_fraction']:.1f} % within tolerance, {untouched}, "
                     f"deepest gouge {o['gouge_max_mm']:.2f} mm")
    width = max(len(label) for label, _ in OUTPUTS) + 1
    lines += [f"{label + ':':<{width}} {folder / name}" for label, name in OUTPUTS if (folder / name).exists()]
    return lines
