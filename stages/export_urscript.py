"""URScript programs a UR controller runs, from the timed trajectory; and an MCAP log to
watch the job in Foxglove.

Reads timed.npz (from 'sculpt retime') and cell.json; writes program.script (the first or
only program), program_02.script ... when the job is split (per patch and at most
export.max_targets_per_program motion targets each), program-index.json (the order),
export-report.json and trajectory.mcap beside it. Refuses (exit 3, nothing written) a
trajectory that breaks a joint position, speed or acceleration limit or the cut-speed limit.
"""

from __future__ import annotations

import copy
import hashlib
import re
from pathlib import Path

from sculpt.core import log
from sculpt.core.artefacts import canonical_json, load_npz, load_schema, make_meta, to_jsonable
from sculpt.core.config import load_cell
from sculpt.core.errors import UserError
from sculpt.geometry.clay import Clay
from sculpt.geometry.pedestal import Pedestal
from sculpt.robot.tool import check_tools, tools_from_cell

from stages._common import add_input, add_output
from stages._outputs import OutputSet

NAME = "export-urscript"
SUMMARY = "write URScript programs (servoj or movej, turntable, tool changes) and trajectory.mcap"
ORDER = 60

REPORT = "export-report.json"
INDEX = "program-index.json"
MCAP = "trajectory.mcap"


def configure(parser) -> None:
    add_input(parser, "--timed", "timed.npz from 'sculpt retime' (samples at the control period, SI units)")
    add_input(parser, "--cell", "cell.json: robot, tools, turntable channel, export settings (cell.json 'export')")
    add_input(parser, "--patches", "patches.npz: the target mesh shown in trajectory.mcap's scene (optional)",
              required=False)
    parser.add_argument("--motion", choices=["servoj", "movej"], default=None,
                        help="servoj: stream the timed samples (thinned, tolerance export.thin_tolerance_mm); "
                             "movej: the paper's movej with blend radii (mm, at most 40 %% of a segment); "
                             "default: cell.json export.motion")
    add_output(parser, f"program.script to write (URScript, ASCII); {INDEX}, {REPORT} and {MCAP} go beside it, "
                       "further programs as <name>_02.script ...")


def part_files(out: Path, n: int) -> list[Path]:
    """File of each program: the output itself first, then <stem>_02<suffix>, ..."""
    return [out] + [out.with_name(f"{out.stem}_{i + 1:02d}{out.suffix}") for i in range(1, n)]


def _load(args, cell_path: Path, timed_path: Path):
    """cell.json (with --motion applied), timed.npz and the cell model, checked against each other."""
    from sculpt.core.trajectory import Timed
    from sculpt.export.checks import check_tool_poses
    from sculpt.robot import Cell

    cell_cfg = load_cell(cell_path)
    if args.motion:
        cell_cfg = copy.deepcopy(cell_cfg)
        cell_cfg["export"]["motion"] = args.motion
    art = load_npz(timed_path, "sculpt.timed")
    tools = tools_from_cell(cell_cfg)
    cell = Cell.from_config(cell_cfg, tools)
    names = list(art.meta.get("joint_names", []))
    if names != list(cell.joint_names):
        raise UserError(f"joints {names} do not match the joints {list(cell.joint_names)} of {cell_path}",
                        file=timed_path, field="joint_names")
    check_tools(art.meta["tools"], tools, file=timed_path, other=cell_path)
    timed = Timed.from_arrays(art.arrays, art.meta)
    timed.validate(cell.nq, file=timed_path)
    check_tool_poses(timed, art.arrays, cell, tools, file=timed_path)
    if art.meta.get("cell_sha256") not in (None, cell_cfg["_sha256"]):
        log.info(f"{timed_path} was retimed with another version of {cell_path} (joints, tools and kinematics match)")
    return cell_cfg, art, tools, cell, timed


def _target(patches_path, mesh_sha, cell_cfg: dict, timed_path: Path):
    """The target mesh of --patches, its clay and the sha256 of its bytes (all None without --patches)."""
    if not patches_path:
        log.warn("no --patches: the motion is not re-checked against the target before it is written")
        return None, None, None
    patches = load_npz(patches_path, "sculpt.patches")
    if mesh_sha and patches.meta.get("mesh_sha256") != mesh_sha:
        raise UserError(f"{patches_path} is not the mesh {timed_path} was planned on (mesh_sha256 "
                        f"{str(patches.meta.get('mesh_sha256'))[:12]} vs {mesh_sha[:12]})",
                        file=patches_path, field="mesh_sha256")
    mesh = (patches.arrays["vertices"], patches.arrays["faces"])
    clay = Clay(*mesh, cell_cfg["optimise"]["stock_thickness_m"], Pedestal.from_meta(patches.meta))
    return mesh, clay, patches.sha256


def run(args) -> int:
    from sculpt.export.mcap import mcap_bytes, message_counts
    from sculpt.export.plan import turntable_settings
    from sculpt.export.urscript import export_urscript

    timed_path, cell_path, out = Path(args.timed), Path(args.cell), Path(args.output)
    outputs = OutputSet(out, inputs={"--timed": timed_path, "--cell": cell_path, "--patches": args.patches},
                        beside=[REPORT, INDEX, MCAP])
    cell_cfg, art, tools, cell, timed = _load(args, cell_path, timed_path)
    mesh_sha = art.meta.get("mesh_sha256")
    mesh, target, patches_sha = _target(args.patches, mesh_sha, cell_cfg, timed_path)
    provenance = {"timed": art.sha256, "cell": cell_cfg["_sha256"]}
    if patches_sha:
        provenance["patches"] = patches_sha
    inputs = dict(provenance)
    if mesh_sha:
        provenance["mesh"] = mesh_sha

    ex = export_urscript(timed, cell, cell_cfg, tools, provenance, file=timed_path,
                         clay=None if target is None else target.solid, target=target)
    files = part_files(out, len(ex.programs))
    index = ex.index([f.name for f in files], provenance)
    tt = turntable_settings(cell_cfg)
    rate = float(cell_cfg["export"]["log_rate_hz"])
    mcap = mcap_bytes(timed, cell, tools, provenance, mesh=mesh, commanded_step=ex.commanded_steps(cell_cfg),
                      step_deg=tt["step_deg"] if tt else None, rate_hz=rate, cell_name=cell_cfg.get("name", "cell"),
                      program=(ex.plan.targets, ex.plan.q_cmd, ex.plan.tool_at))
    counts = message_counts(mcap)
    params = {"export": cell_cfg["export"], "limits": cell_cfg["limits"],
              "turntable_channel": tt["channel"] if tt else None}
    extra = {"cell_sha256": cell_cfg["_sha256"]}
    if mesh_sha:
        extra["mesh_sha256"] = mesh_sha
    report = to_jsonable({
        **make_meta("sculpt.export-report", 1, inputs, params, **extra),
        **ex.report_fields(timed, cell_cfg, [f.name for f in files]),
        "mcap": {"file": MCAP, "sha256": hashlib.sha256(mcap).hexdigest(), "messages": counts, "rate_hz": rate},
        "index_file": INDEX,
    })
    _save(outputs, files, ex.programs, index, mcap, report)
    f = ex.figures
    log.progress(f"export-urscript: {len(ex.programs)} program(s), {f['targets']} targets from {f['samples']} "
                 f"samples, deviation {f['thin_deviation_mm']:.4f} mm (tolerance {f['thin_tolerance_mm']:g} mm); "
                 f"{sum(counts.values())} messages in {outputs.beside(MCAP)}")
    return 0


def _save(outputs: OutputSet, files: list[Path], programs: list, index: dict, mcap: bytes, report: dict) -> None:
    """The programs, index, log and report as one set, the first program (make's target) renamed last."""
    index_path = outputs.beside(INDEX)
    _validate_index(index, index_path)
    outputs.text(files[0], programs[0].text)
    for path, prog in list(zip(files, programs))[1:]:
        outputs.text(path, prog.text)
    for stale in _stale_parts(files[0], len(files)):
        outputs.remove(stale)
    outputs.text(index_path, canonical_json(index))
    outputs.add(outputs.beside(MCAP), mcap)
    outputs.manifest(outputs.beside(REPORT), report)
    outputs.commit()


def _validate_index(index: dict, path) -> None:
    import jsonschema

    root = load_schema("sculpt.export-report", 1)
    sch = {"$ref": "#/$defs/program_index", "$defs": root["$defs"]}
    errors = list(jsonschema.Draft202012Validator(sch).iter_errors(index))
    if errors:
        raise UserError(f"program index is invalid: {errors[0].message}", file=path)


def _stale_parts(out: Path, n: int) -> list[Path]:
    """The <stem>_NN<suffix> files of an earlier, longer split (NN > n): the index names the valid ones."""
    pat = re.compile(rf"{re.escape(out.stem)}_(\d\d){re.escape(out.suffix)}")
    if not out.parent.is_dir():
        return []
    return [p for p in sorted(out.parent.iterdir()) if (m := pat.fullmatch(p.name)) and int(m.group(1)) > n]
