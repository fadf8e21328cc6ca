"""A campaign of user mistakes against every stage, run as a new user would make them.

Each kind starts from the golden case's valid inputs and artefacts, breaks one thing, runs the
stage (in-process through stages.cli.main; a few as real processes) and checks what the user
sees: exit status 2 (3 for a hard-constraint refusal), exactly one error line
``sculpt <stage>: error: ...`` naming the file and the field, no traceback, nothing written
(an older output set left as it was) and every input unchanged.
"""

from __future__ import annotations

import errno
import hashlib
import json
import os
import shutil
import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np
import pytest

from sculpt.core.artefacts import encode_npz
from tests.test_determinism import ROOT, golden_outputs

CASE = ROOT / "tests" / "golden" / "case"


# --------------------------------------------------------------------------
# editing inputs


def read_raw_npz(path: Path) -> tuple[dict, dict]:
    with np.load(path, allow_pickle=False) as z:
        arrays = {n: z[n] for n in z.files if n != "meta"}
        meta = json.loads(str(z["meta"][()]))
    return meta, arrays


def edit_npz(path: Path, arrays=None, meta=None, drop=()) -> None:
    """Rewrite an NPZ with some arrays or meta fields replaced (None values delete a meta field)."""
    m, a = read_raw_npz(path)
    a.update(arrays or {})
    for k, v in (meta or {}).items():
        if v is None:
            m.pop(k, None)
        else:
            m[k] = v
    for name in drop:
        a.pop(name)
    path.write_bytes(encode_npz(m, a))


def edit_json(path: Path, change: Callable[[dict], object]) -> None:
    doc = json.loads(path.read_text())
    change(doc)
    path.write_text(json.dumps(doc, indent=1))


def set_text(path: Path, text: str) -> None:
    path.write_text(text)


# --------------------------------------------------------------------------
# the campaign's kinds


@dataclass
class Kind:
    """One kind of broken input: the stage's arguments, how to break the inputs, what the error says."""

    name: str
    stage: str
    args: list                       # "{in}" / "{out}" are replaced by the folders
    names: list                      # substrings the error line must contain (the file and the field)
    breaks: Callable | None = None   # breaks(folder of inputs) before the run
    rc: int = 2
    old_set: list = field(default_factory=list)  # files of an earlier run put in the output folder first
    fault: tuple | None = None       # (function name in os, errno) that fails while writing


D, C, M = "{in}/design.json", "{in}/cell.json", "{in}/surface.ply"
P, TP, PO, TR, TI = "{in}/patches.npz", "{in}/toolpaths.npz", "{in}/poses.npz", "{in}/trajectory.npz", "{in}/timed.npz"


def decompose(*extra, out="{out}/patches.npz"):
    return ["decompose", "--design", D, "-o", out, *extra]


def init_paths(*extra, out="{out}/toolpaths.npz"):
    return ["init-paths", "--patches", P, "--design", D, "--cell", C, "-o", out, *extra]


def tool_directions(*extra, out="{out}/poses.npz"):
    return ["tool-directions", "--toolpaths", TP, "--design", D, "--cell", C, "-o", out, *extra]


def optimise(*extra, out="{out}/trajectory.npz"):
    return ["optimise", "--patches", P, "--poses", PO, "--cell", C, "-o", out, *extra]


def retime(*extra, out="{out}/timed.npz"):
    return ["retime", "--trajectory", TR, "--cell", C, "-o", out, *extra]


def export(*extra, out="{out}/program.script"):
    return ["export-urscript", "--timed", TI, "--cell", C, "-o", out, *extra]


def reach(*extra, out="{out}/reach.npz"):
    return ["reach", "--patches", P, "--cell", C, "--design", D, "-o", out, *extra]


def simulate(*extra, src=("--poses", PO), out="{out}/carved.ply"):
    return ["simulate", "--patches", P, "--cell", C, *src, "-o", out, *extra]


def design(change):
    return lambda d: edit_json(d / "design.json", change)


def cell(change):
    return lambda d: edit_json(d / "cell.json", change)


def design_text(text):
    return lambda d: set_text(d / "design.json", text)


def npz(name, **kw):
    return lambda d: edit_npz(d / name, **kw)


def raw(name, data: bytes):
    return lambda d: (d / name).write_bytes(data)


def truncate(name, keep=0.5):
    def f(d):
        b = (d / name).read_bytes()
        (d / name).write_bytes(b[: int(len(b) * keep)])
    return f


def array_of(name, member, change):
    """Replace one array of an NPZ by change(array)."""
    def f(d):
        _, a = read_raw_npz(d / name)
        edit_npz(d / name, arrays={member: change(a[member].copy())})
    return f


def nan_at(index):
    def change(a):
        a[index] = np.nan
        return a
    return change


def setitem(path, value):
    """A change of a JSON document: the value at ``path`` (keys and indices) set."""
    def change(doc):
        node = doc
        for k in path[:-1]:
            node = node[k]
        node[path[-1]] = value
    return change


def delitem(path):
    def change(doc):
        node = doc
        for k in path[:-1]:
            node = node[k]
        del node[path[-1]]
    return change


def mkdir(rel):
    return lambda d: (d.parent / rel).mkdir(parents=True)


def both(*fs):
    def f(d):
        for g in fs:
            g(d)
    return f


def _build(d: Path, mixed: bool) -> None:
    """A build folder in the inputs: timed.npz beside a retime report written with another timed.npz
    (``mixed``), or a torn report."""
    (d / "build").mkdir()
    shutil.copy(d / "timed.npz", d / "build" / "timed.npz")
    report = {**json.loads((d / "report.json").read_text()), "outputs_sha256": {"output": "0" * 64}}
    (d / "build" / "retime-report.json").write_text(json.dumps(report) if mixed else '{"schema": ')


def _design_with_stroke(point):
    def change(doc):
        doc["strokes"] = [{"points": [[20.0, 20.0, 0.0], point]}]
    return change


def _two_tools(doc):
    doc["tools"].append(dict(doc["tools"][0]))


def _tool_width(doc):
    doc["tools"][0]["width_mm"] = 12.0


KINDS = [
    # --- design.json (decompose)
    Kind("design missing", "decompose", ["decompose", "--design", "{in}/nope.json", "-o", "{out}/patches.npz"],
         ["nope.json", "not found"]),
    Kind("design not JSON", "decompose", decompose(), ["design.json", "not valid JSON"], design_text("{mesh: x")),
    Kind("design truncated", "decompose", decompose(), ["design.json", "not valid JSON"],
         lambda d: set_text(d / "design.json", (d / "design.json").read_text()[:40])),
    Kind("design not UTF-8", "decompose", decompose(), ["design.json", "UTF-8"],
         raw("design.json", b'{"schema": "\xff\xfe"}')),
    Kind("design a list", "decompose", decompose(), ["design.json", "JSON object"], design_text("[1, 2]")),
    Kind("design wrong schema", "decompose", decompose(), ["design.json", "schema"],
         design(setitem(["schema"], "sculpt.cell"))),
    Kind("design unknown version", "decompose", decompose(), ["design.json", "version"],
         design(setitem(["version"], 9))),
    Kind("design without mesh", "decompose", decompose(), ["design.json", "mesh", "missing"], design(delitem(["mesh"]))),
    Kind("design unknown field", "decompose", decompose(), ["design.json", "colour", "unknown field"],
         design(setitem(["colour"], "red"))),
    Kind("fit_size Infinity", "decompose", decompose(), ["design.json", "fit_size", "finite"],
         lambda d: set_text(d / "design.json", (d / "design.json").read_text().replace(
             '"units": "mm",', '"units": "mm", "fit_size": Infinity,'))),
    Kind("fit_size NaN", "decompose", decompose(), ["design.json", "fit_size", "finite"],
         lambda d: set_text(d / "design.json", (d / "design.json").read_text().replace(
             '"units": "mm",', '"units": "mm", "fit_size": NaN,'))),
    Kind("fit_size overflows", "decompose", decompose(), ["design.json", "fit_size", "finite"],
         lambda d: set_text(d / "design.json", (d / "design.json").read_text().replace(
             '"units": "mm",', '"units": "mm", "fit_size": 1e999,'))),
    Kind("fit_size negative", "decompose", decompose(), ["design.json", "fit_size"], design(setitem(["fit_size"], -5))),
    Kind("units unknown", "decompose", decompose(), ["design.json", "units"], design(setitem(["units"], "furlong"))),
    Kind("overlap_rings a string", "decompose", decompose(), ["design.json", "overlap_rings"],
         design(setitem(["overlap_rings"], "two"))),
    Kind("overlap_rings negative", "decompose", decompose(), ["design.json", "overlap_rings"],
         design(setitem(["overlap_rings"], -1))),
    Kind("stroke point NaN", "decompose", decompose(), ["design.json", "strokes[0].points[1]", "finite"],
         lambda d: set_text(d / "design.json", (d / "design.json").read_text().replace(
             '"units": "mm",', '"units": "mm", "strokes": [{"points": [[20, 20, 0], [NaN, 30, 0]]}],'))),
    Kind("stroke point of 2 numbers", "decompose", decompose(), ["design.json", "strokes[0].points[1]"],
         design(_design_with_stroke([30.0, 30.0]))),
    Kind("stroke without points", "decompose", decompose(), ["design.json", "strokes[0].points"],
         design(setitem(["strokes"], [{"patch": "a"}]))),
    # --- design.json pedestal (decompose)
    Kind("pedestal diameter negative", "decompose", decompose(), ["design.json", "pedestal.diameter_mm"],
         design(setitem(["pedestal"], {"diameter_mm": -5}))),
    Kind("pedestal unknown field", "decompose", decompose(), ["design.json", "pedestal", "radius_mm"],
         design(setitem(["pedestal"], {"radius_mm": 5}))),
    Kind("pedestal shape unknown", "decompose", decompose(), ["design.json", "pedestal.shape"],
         design(setitem(["pedestal"], {"shape": "cone"}))),
    Kind("pedestal footprint beyond the model", "decompose", decompose(),
         ["design.json", "pedestal.diameter_mm", "footprint"],
         design(setitem(["pedestal"], {"diameter_mm": 10, "join_point": [-19.0, -19.0, 0.0]}))),
    Kind("pedestal join point off the model", "decompose", decompose(), ["design.json", "pedestal.join_point"],
         design(setitem(["pedestal"], {"join_point": [80.0, 0.0, 0.0]}))),
    Kind("pedestal too low for the model", "decompose", decompose(), ["design.json", "pedestal.height_mm"],
         design(setitem(["pedestal"], {"join_point": [0.0, 0.0, 0.0], "diameter_mm": 4, "height_mm": 0.1}))),
    Kind("pedestal with placement none", "decompose", decompose(), ["design.json", "placement", "pedestal"],
         design(both(setitem(["pedestal"], {}), setitem(["placement"], "none")))),
    Kind("pedestal on a block", "decompose", decompose(), ["design.json", "base_height_mm", "pedestal"],
         design(both(setitem(["pedestal"], {}), setitem(["base_height_mm"], 10.0)))),
    Kind("mesh file missing", "decompose", decompose(), ["surface.ply"], lambda d: (d / "surface.ply").unlink()),
    Kind("mesh file garbage", "decompose", decompose(), ["surface.ply"], raw("surface.ply", b"ply\nnonsense\n")),
    Kind("mesh file empty", "decompose", decompose(), ["surface.ply"], raw("surface.ply", b"")),
    Kind("--mesh missing", "decompose", decompose("--mesh", "{in}/other.obj"), ["other.obj"]),
    Kind("design is a folder", "decompose", ["decompose", "--design", "{in}", "-o", "{out}/patches.npz"],
         ["folder"]),
    Kind("decompose -o names the mesh", "decompose", decompose(out=M), ["surface.ply", "input --mesh"]),
    Kind("decompose -o is a folder", "decompose", decompose(out="{out}"), ["out", "is a folder"]),
    Kind("decompose -o under a file", "decompose", decompose(out="{in}/design.json/patches.npz"),
         ["design.json", "is a file"]),
    Kind("decompose without --design", "decompose", ["decompose", "-o", "{out}/p.npz"], ["--design", "required"]),

    # --- init-paths (design patch fields, patches.npz, cell.json, outputs)
    Kind("n_paths zero", "init-paths", init_paths(), ["design.json", "n_paths"],
         design(setitem(["patches", "*", "n_paths"], 0))),
    Kind("style unknown", "init-paths", init_paths(), ["design.json", "patches.*.style"],
         design(setitem(["patches", "*", "style"], {"kind": "wobbly"}))),
    Kind("step_mm Infinity", "init-paths", init_paths(), ["design.json", "patches.*.step_mm", "finite"],
         lambda d: set_text(d / "design.json", (d / "design.json").read_text().replace('"step_mm": 4.0',
                                                                                       '"step_mm": Infinity'))),
    Kind("patch_order unknown", "init-paths", init_paths(), ["design.json", "patch_order[0]"],
         design(setitem(["patch_order"], ["nose"]))),
    Kind("design tool unknown", "init-paths", init_paths(), ["design.json", "tool"], design(setitem(["tool"], "spoon"))),
    Kind("--coverage-samples 0", "init-paths", init_paths("--coverage-samples", "0"), ["--coverage-samples"]),
    Kind("--coverage-samples word", "init-paths", init_paths("--coverage-samples", "many"), ["--coverage-samples"]),
    Kind("patches truncated", "init-paths", init_paths(), ["patches.npz", "truncated"], truncate("patches.npz")),
    Kind("patches not a zip", "init-paths", init_paths(), ["patches.npz", "truncated"],
         raw("patches.npz", b"hello, not an archive")),
    Kind("patches empty file", "init-paths", init_paths(), ["patches.npz"], raw("patches.npz", b"")),
    Kind("patches missing array", "init-paths", init_paths(), ["patches.npz", "face_label", "missing"],
         npz("patches.npz", drop=["face_label"])),
    Kind("patches faces float", "init-paths", init_paths(), ["patches.npz", "faces", "dtype"],
         array_of("patches.npz", "faces", lambda a: a.astype(np.float64))),
    Kind("patches vertices 2-d points", "init-paths", init_paths(), ["patches.npz", "vertices", "shape"],
         array_of("patches.npz", "vertices", lambda a: a[:, :2].copy())),
    Kind("patches vertex NaN", "init-paths", init_paths(), ["patches.npz", "vertices", "NaN"],
         array_of("patches.npz", "vertices", nan_at((3, 1)))),
    Kind("patches extra array", "init-paths", init_paths(), ["patches.npz", "colour", "unexpected"],
         npz("patches.npz", arrays={"colour": np.zeros(3)})),
    Kind("patches no meta", "init-paths", init_paths(), ["patches.npz", "meta"],
         lambda d: np.savez(d / "patches.npz", vertices=np.zeros((3, 3)))),
    Kind("patches meta not JSON", "init-paths", init_paths(), ["patches.npz", "meta"],
         lambda d: np.savez(d / "patches.npz", meta=np.array("{oops"))),
    Kind("patches meta Infinity", "init-paths", init_paths(), ["patches.npz", "finite"],
         lambda d: np.savez(d / "patches.npz", meta=np.array('{"schema": "sculpt.patches", "x": Infinity}'))),
    Kind("patches wrong schema", "init-paths",
         ["init-paths", "--patches", TP, "--design", D, "--cell", C, "-o", "{out}/toolpaths.npz"],
         ["toolpaths.npz", "schema"]),
    Kind("patches unknown version", "init-paths", init_paths(), ["patches.npz", "version"],
         npz("patches.npz", meta={"version": 7})),
    Kind("patches meta missing field", "init-paths", init_paths(), ["patches.npz", "patch_names"],
         npz("patches.npz", meta={"patch_names": None})),
    Kind("patches mesh moved", "init-paths", init_paths(), ["patches.npz", "mesh_sha256"],
         array_of("patches.npz", "vertices", lambda a: a + 1e-3)),
    Kind("cell missing", "init-paths", ["init-paths", "--patches", P, "--design", D, "--cell", "{in}/c.json",
                                        "-o", "{out}/toolpaths.npz"], ["c.json", "not found"]),
    Kind("cell not JSON", "init-paths", init_paths(), ["cell.json", "not valid JSON"],
         lambda d: set_text(d / "cell.json", "{")),
    Kind("cell tool width Infinity", "init-paths", init_paths(), ["cell.json", "tools[0].width_mm", "finite"],
         lambda d: set_text(d / "cell.json", (d / "cell.json").read_text().replace('"width_mm": 10.0',
                                                                                   '"width_mm": Infinity'))),
    Kind("cell tool names twice", "init-paths", init_paths(), ["cell.json", "tools", "twice"], cell(_two_tools)),
    Kind("cell tool width negative", "init-paths", init_paths(), ["cell.json", "tools[0].width_mm"],
         cell(setitem(["tools", 0, "width_mm"], -1.0))),
    Kind("cell robot unknown", "init-paths", init_paths(), ["cell.json", "robot.model"],
         cell(setitem(["robot", "model"], "r2d2"))),
    Kind("cell without tools", "init-paths", init_paths(), ["cell.json", "tools"], cell(delitem(["tools"]))),
    Kind("cell wrong schema", "init-paths", init_paths(), ["cell.json", "schema"],
         cell(setitem(["schema"], "sculpt.design"))),
    Kind("init-paths -o names --patches", "init-paths", init_paths(out=P), ["patches.npz", "input --patches"]),
    Kind("init-paths -o names its report", "init-paths", init_paths(out="{out}/toolpaths-report.json"),
         ["toolpaths-report.json", "beside"]),
    Kind("init-paths report blocked by a folder", "init-paths", init_paths(), ["toolpaths-report.json", "folder"],
         mkdir("out/toolpaths-report.json")),
    Kind("init-paths disk full", "init-paths", init_paths(), ["toolpaths", "no space left"],
         old_set=["toolpaths.npz", "toolpaths-report.json"], fault=("fsync", errno.ENOSPC)),
    Kind("init-paths read-only folder", "init-paths", init_paths(), ["toolpaths", "permission denied"],
         old_set=["toolpaths.npz", "toolpaths-report.json"], fault=("open", errno.EACCES)),

    # --- tool-directions
    Kind("toolpaths truncated", "tool-directions", tool_directions(), ["toolpaths.npz", "truncated"],
         truncate("toolpaths.npz", 0.9)),
    Kind("toolpaths offsets decreasing", "tool-directions", tool_directions(), ["toolpaths.npz", "path_offsets"],
         array_of("toolpaths.npz", "path_offsets", lambda a: a[::-1].copy())),
    Kind("toolpaths face out of range", "tool-directions", tool_directions(), ["toolpaths.npz", "face"],
         array_of("toolpaths.npz", "face", lambda a: a + 10 ** 6)),
    Kind("toolpaths mesh moved", "tool-directions", tool_directions(), ["toolpaths.npz", "mesh_sha256"],
         array_of("toolpaths.npz", "vertices", lambda a: a * 2)),
    Kind("toolpaths point infinite", "tool-directions", tool_directions(), ["toolpaths.npz", "points", "NaN"],
         array_of("toolpaths.npz", "points", lambda a: np.where(a == a.max(), np.inf, a))),
    Kind("toolpaths for another tool size", "tool-directions", tool_directions(), ["toolpaths.npz", "tools[0]"],
         cell(_tool_width)),
    Kind("--curvature-rings 1", "tool-directions", tool_directions("--curvature-rings", "1"), ["--curvature-rings"]),
    Kind("tool-directions -o names --toolpaths", "tool-directions", tool_directions(out=TP),
         ["toolpaths.npz", "input --toolpaths"]),
    Kind("tool-directions permission denied", "tool-directions", tool_directions(), ["poses.npz", "permission denied"],
         old_set=["poses.npz"], fault=("open", errno.EACCES)),
    Kind("blade unknown", "tool-directions", tool_directions(), ["design.json", "blade"],
         design(setitem(["patches", "*", "blade"], "edge"))),

    # --- optimise
    Kind("poses of another mesh", "optimise", optimise(), ["poses.npz", "mesh_sha256"],
         npz("poses.npz", meta={"mesh_sha256": "a" * 64})),
    Kind("poses of other patches", "optimise", optimise(), ["poses.npz", "patch_names"],
         npz("poses.npz", meta={"patch_names": ["nose"]})),
    Kind("poses rotation int", "optimise", optimise(), ["poses.npz", "rotation", "dtype"],
         array_of("poses.npz", "rotation", lambda a: a.astype(np.int64))),
    Kind("poses path_tool out of range", "optimise", optimise(), ["poses.npz", "path_tool"],
         array_of("poses.npz", "path_tool", lambda a: a + 5)),
    Kind("--patch-id 99", "optimise", optimise("--patch-id", "99"), ["--patch-id"]),
    Kind("--patch unknown", "optimise", optimise("--patch", "nose"), ["--patch", "nose"]),
    Kind("--patch with --merge", "optimise", optimise("--patch", "all", "--merge", "{in}/x.npz"),
         ["--merge", "not allowed"]),
    Kind("optimise without --cell", "optimise", ["optimise", "--patches", P, "--poses", PO, "-o", "{out}/t.npz"],
         ["--cell", "required"]),
    Kind("--merge part missing", "optimise", optimise("--merge", "{in}/0.npz"), ["0.npz", "--merge"]),
    Kind("--reuse without a patch", "optimise", optimise("--reuse"), ["--reuse"]),
    Kind("optimise -o names --poses", "optimise", optimise(out=PO), ["poses.npz", "input --poses"]),

    # --- retime
    Kind("trajectory infeasible", "retime", retime(), ["trajectory.npz", "feasible"],
         npz("trajectory.npz", meta={"feasible": False}), rc=3),
    Kind("trajectory of other joints", "retime", retime(), ["trajectory.npz", "joint_names"],
         npz("trajectory.npz", meta={"joint_names": ["a", "b", "c", "d", "e", "f"]})),
    Kind("trajectory tool index out of range", "retime", retime(), ["trajectory.npz", "tool_index"],
         array_of("trajectory.npz", "tool_index", lambda a: a + 3)),
    Kind("trajectory q NaN", "retime", retime(), ["trajectory.npz", "q", "NaN"],
         array_of("trajectory.npz", "q", nan_at((10, 2)))),
    Kind("trajectory truncated", "retime", retime(), ["trajectory.npz", "truncated"], truncate("trajectory.npz", 0.3)),
    Kind("trajectory tool not in the cell", "retime", retime(), ["trajectory.npz", "tools[0]"],
         cell(setitem(["tools", 0, "name"], "other"))),
    Kind("trajectory shapes disagree", "retime", retime(), ["trajectory.npz", "cut_id"],
         array_of("trajectory.npz", "cut_id", lambda a: a[:-1].copy())),
    Kind("retime report blocked by a folder", "retime", retime(), ["retime-report.json", "folder"],
         mkdir("out/retime-report.json")),
    Kind("retime disk full", "retime", retime(), ["no space left"], old_set=["timed.npz", "retime-report.json"],
         fault=("fsync", errno.ENOSPC)),

    # --- export-urscript
    Kind("timed of other joints", "export-urscript", export(), ["timed.npz", "joint_names"],
         npz("timed.npz", meta={"joint_names": ["a", "b", "c", "d", "e", "f"]})),
    Kind("timed q float32", "export-urscript", export(), ["timed.npz", "q", "dtype"],
         array_of("timed.npz", "q", lambda a: a.astype(np.float32))),
    Kind("timed qd NaN", "export-urscript", export(), ["timed.npz", "qd", "NaN"],
         array_of("timed.npz", "qd", nan_at((5, 0)))),
    Kind("timed truncated", "export-urscript", export(), ["timed.npz", "truncated"], truncate("timed.npz", 0.7)),
    Kind("timed without t", "export-urscript", export(), ["timed.npz", "t", "missing"], npz("timed.npz", drop=["t"])),
    Kind("timed of another mesh (--patches)", "export-urscript", export("--patches", P), ["patches.npz", "mesh_sha256"],
         npz("patches.npz", meta={"mesh_sha256": "b" * 64})),
    Kind("--motion unknown", "export-urscript", export("--motion", "teleport"), ["--motion", "invalid choice"]),
    Kind("export -o names --timed", "export-urscript", export(out=TI), ["timed.npz", "input --timed"]),
    Kind("export index blocked by a folder", "export-urscript", export(), ["program-index.json", "folder"],
         mkdir("out/program-index.json")),
    Kind("export read-only file system", "export-urscript", export(), ["read-only"],
         old_set=["program.script", "program-index.json", "export-report.json", "trajectory.mcap"],
         fault=("open", errno.EROFS)),
    Kind("export limits NaN", "export-urscript", export(), ["cell.json", "finite"],
         lambda d: set_text(d / "cell.json", (d / "cell.json").read_text().replace(
             '"rest_q_deg": [0.0,', '"rest_q_deg": [NaN,'))),

    # --- simulate
    Kind("simulate two sources", "simulate", simulate(src=("--poses", PO, "--timed", TI)), ["--timed", "not allowed"]),
    Kind("simulate no source", "simulate", simulate(src=()), ["required", "--poses"]),
    Kind("simulate poses missing", "simulate", simulate(src=("--poses", "{in}/gone.npz")), ["gone.npz", "not found"]),
    Kind("simulate poses of another mesh", "simulate", simulate(), ["poses.npz", "mesh_sha256"],
         npz("poses.npz", meta={"mesh_sha256": "c" * 64})),
    Kind("simulate rotation scaled", "simulate", simulate(), ["poses.npz", "rotation", "proper rotation"],
         array_of("poses.npz", "rotation", lambda a: a * 2)),
    Kind("simulate poses offsets wrong", "simulate", simulate(), ["poses.npz", "path_offsets"],
         array_of("poses.npz", "path_offsets", lambda a: a * 2)),
    Kind("simulate stock mesh missing", "simulate", simulate(), ["nope.stl", "simulate.stock_mesh"],
         cell(setitem(["simulate", "stock_mesh"], "nope.stl"))),
    Kind("simulate voxel negative", "simulate", simulate(), ["cell.json", "simulate.voxel_mm"],
         cell(setitem(["simulate", "voxel_mm"], -1.0))),
    Kind("simulate fidelity blocked by a folder", "simulate", simulate(), ["fidelity.json", "folder"],
         mkdir("out/fidelity.json")),
    Kind("simulate disk full", "simulate", simulate(out="{out}/initial/carved.ply"), ["initial", "no space left"],
         old_set=["initial/carved.ply", "initial/fidelity.json", "initial/preview.png"], fault=("fsync", errno.ENOSPC)),
    Kind("simulate -o names --patches", "simulate", simulate(out=P), ["patches.npz", "input --patches"]),
    Kind("simulate timed of other joints", "simulate", simulate(src=("--timed", TI)), ["timed.npz"],
         array_of("timed.npz", "q", lambda a: a[:, :5].copy())),

    # --- reach
    Kind("reach -o names --patches", "reach", reach(out=P), ["patches.npz", "input --patches"]),
    Kind("reach patches truncated", "reach", reach(), ["patches.npz"], truncate("patches.npz")),
    Kind("reach rolls zero", "reach", reach(), ["cell.json", "reach.rolls"], cell(setitem(["reach"], {"rolls": 0}))),
    Kind("reach blades unknown", "reach", reach(), ["cell.json", "reach.blades"],
         cell(setitem(["reach"], {"blades": "side"}))),
    Kind("reach option negative", "reach", reach("--turntable-step-deg", "-5"), ["--turntable-step-deg"]),
    Kind("reach report blocked by a folder", "reach", reach(), ["reach-report.json", "folder"],
         mkdir("out/reach-report.json")),
    Kind("reach design of other patches", "reach", reach(), ["design.json"],
         design(setitem(["patches"], {"nowhere": {"style": "contour"}}))),

    # --- cell-check
    Kind("cell-check cell Infinity", "cell-check", ["cell-check", "--cell", C], ["cell.json", "finite"],
         lambda d: set_text(d / "cell.json", (d / "cell.json").read_text().replace('"depth_mm": 30.0',
                                                                                   '"depth_mm": -Infinity'))),
    Kind("cell-check read-only file system", "cell-check", ["cell-check", "--cell", C, "-o", "{out}/rest.png"],
         ["rest.png", "read-only"], fault=("open", errno.EROFS)),
    # --- summary
    Kind("summary of a file", "summary", ["summary", P], ["patches.npz", "build folder"]),
    Kind("summary of an empty folder", "summary", ["summary", "{out}"], ["out", "no reports"]),
    Kind("summary of a mixed set", "summary", ["summary", "{in}/build"], ["retime-report.json", "outputs_sha256.output"],
         lambda d: _build(d, mixed=True)),
    Kind("summary of a broken report", "summary", ["summary", "{in}/build"], ["retime-report.json", "not valid JSON"],
         lambda d: _build(d, mixed=False)),
    Kind("cell-check -o is a folder", "cell-check", ["cell-check", "--cell", C, "-o", "{out}"], ["is a folder"]),
    # --- the studio (each refused before it serves: a kind that failed to break would serve until killed)
    Kind("studio design fails its schema", "studio", ["studio", "{in}"], ["design.json", "units"],
         design(setitem(["units"], "furlong"))),
    Kind("studio design NaN", "studio", ["studio", "{in}"], ["design.json", "fit_size", "finite"],
         lambda d: set_text(d / "design.json", (d / "design.json").read_text().replace(
             '"units": "mm",', '"units": "mm", "fit_size": NaN,'))),
    Kind("studio mesh does not load", "studio", ["studio", "{in}"], ["surface.ply", "cannot read mesh"],
         raw("surface.ply", b"ply\nformat ascii 1.0\nelement vertex 3\n")),
    Kind("studio mesh missing", "studio", ["studio", "{in}"], ["design.json", "mesh", "nope.ply"],
         design(setitem(["mesh"], "nope.ply"))),
    Kind("studio cell fails its schema", "studio", ["studio", "{in}"], ["cell.json", "tools"], cell(delitem(["tools"]))),
    Kind("studio of a file", "studio", ["studio", P], ["patches.npz", "not a folder"]),
    Kind("studio replay of patches", "studio", ["studio", "{in}", "--replay", P], ["patches.npz", "schema"]),
    Kind("studio port out of range", "studio", ["studio", "{in}", "--port", "70000"], ["--port", "65535"]),
]

#: Kinds also run as a real process (the way a user meets them): a sample across stages.
AS_PROCESS = ("fit_size Infinity", "patches truncated", "init-paths -o names --patches", "simulate two sources",
              "trajectory infeasible")

INPUTS = ("design.json", "cell.json", "surface.ply", "patches.npz", "toolpaths.npz", "poses.npz", "trajectory.npz",
          "timed.npz")
#: further valid files of the golden run, under another name in the inputs' folder
OTHER_INPUTS = {"retime-report.json": "report.json"}


def test_the_campaign_is_broad():
    assert len(KINDS) >= 80 and len({k.name for k in KINDS}) == len(KINDS)
    assert {k.stage for k in KINDS} == {"decompose", "init-paths", "tool-directions", "optimise", "retime",
                                        "export-urscript", "simulate", "cell-check", "summary", "reach", "studio"}


@pytest.fixture(scope="module")
def golden(tmp_path_factory):
    return golden_outputs(tmp_path_factory)


def snapshot(root: Path) -> dict:
    """Every file and folder under ``root``: relative path -> sha256 (None for a folder)."""
    return {str(p.relative_to(root)): (None if p.is_dir() else hashlib.sha256(p.read_bytes()).hexdigest())
            for p in sorted(root.rglob("*"))}


def prepare(kind: Kind, tmp: Path, golden: Path) -> list[str]:
    src, out = tmp / "in", tmp / "out"
    src.mkdir()
    out.mkdir()
    for name in INPUTS:
        shutil.copy(golden / name if (golden / name).exists() else CASE / name, src / name)
    for name, copy in OTHER_INPUTS.items():
        shutil.copy(golden / name, src / copy)
    for name in kind.old_set:
        (out / name).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy(golden / name, out / name)
    if kind.breaks is not None:
        kind.breaks(src)
    return [str(a).replace("{in}", str(src)).replace("{out}", str(out)) for a in kind.args]


def check(kind: Kind, rc: int, err: str, before: dict, tmp: Path) -> None:
    # warnings of the work done before the mistake showed are fine; errors are one line
    lines = [line for line in err.splitlines() if line.strip() and not line.startswith("warning: ")]
    assert rc == kind.rc, f"{kind.name}: exit {rc}, expected {kind.rc}: {err}"
    assert len(lines) == 1, f"{kind.name}: expected one error line, found:\n{err}"
    assert lines[0].startswith(f"sculpt {kind.stage}: error: "), lines[0]
    assert "Traceback" not in err
    for word in kind.names:
        assert word in lines[0], f"{kind.name}: {word!r} not in {lines[0]!r}"
    assert snapshot(tmp) == before, f"{kind.name}: files changed or written"


def _faulty(name: str, code: int):
    """os.<name> failing with ``code`` for files the stage writes (temp files), as a full disk or a
    read-only folder does."""
    real = getattr(os, name)

    def fake(*args, **kwargs):
        if name == "fsync" or (name == "open" and ".tmp" in str(args[0]) and args[1] & os.O_CREAT):
            raise OSError(code, os.strerror(code))
        return real(*args, **kwargs)

    return fake


@pytest.mark.parametrize("kind", KINDS, ids=[k.name for k in KINDS])
def test_bad_input_is_one_line_and_writes_nothing(kind, golden, tmp_path, capsys, monkeypatch):
    from stages.cli import main

    argv = prepare(kind, tmp_path, golden)
    before = snapshot(tmp_path)
    capsys.readouterr()
    if kind.fault is not None:
        monkeypatch.setattr(os, kind.fault[0], _faulty(*kind.fault))
    try:
        rc = main([argv[0], "-q", *argv[1:]])
    except SystemExit as e:  # argparse's usage errors
        rc = e.code
    finally:
        monkeypatch.undo()
    check(kind, rc, capsys.readouterr().err, before, tmp_path)


@pytest.mark.parametrize("name", AS_PROCESS)
def test_bad_input_as_a_process(name, golden, tmp_path):
    kind = next(k for k in KINDS if k.name == name)
    argv = prepare(kind, tmp_path, golden)
    before = snapshot(tmp_path)
    done = subprocess.run([sys.executable, "-m", "stages", argv[0], "-q", *argv[1:]], capture_output=True, text=True,
                          cwd=tmp_path, env={**os.environ, "PYTHONPATH": str(ROOT)}, timeout=120)
    check(kind, done.returncode, done.stderr, before, tmp_path)
