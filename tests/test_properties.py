"""Property tests of every loader and of every stage's argument parsing.

Loaders get documents generated from their JSON Schema (hypothesis-jsonschema) and mutations of
the golden case's valid artefacts (a member dropped, another dtype or shape, NaN or infinity, huge
values, truncated or flipped bytes, another version or schema, random values in random fields).
Each must load, or raise :class:`UserError` naming the file; never another exception. Each
stage, given random combinations of its options with missing, conflicting and nonexistent paths,
exits with status 2 and one error line, never a traceback.
"""

from __future__ import annotations

import copy
import hashlib
import io
import json
import zipfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from sculpt.core.artefacts import SCHEMA_DIR, encode_npz, load_json, load_npz, load_schema
from sculpt.core.config import load_cell, load_design
from sculpt.core.errors import UserError
from tests.test_determinism import ROOT, golden_outputs

hypothesis_jsonschema = pytest.importorskip("hypothesis_jsonschema")

CASE = ROOT / "tests" / "golden" / "case"
FAST = settings(max_examples=25, deadline=None, derandomize=True, database=None,
                suppress_health_check=list(HealthCheck))
FEW = settings(FAST, max_examples=8)

NPZ_ARTEFACTS = {"patches.npz": "sculpt.patches", "toolpaths.npz": "sculpt.toolpaths", "poses.npz": "sculpt.poses",
                 "trajectory.npz": "sculpt.trajectory", "timed.npz": "sculpt.timed"}
REPORTS = {"toolpaths-report.json": "sculpt.toolpaths-report", "retime-report.json": "sculpt.retime-report",
           "export-report.json": "sculpt.export-report", "optimise-report.json": "sculpt.optimise-report",
           "initial/fidelity.json": "sculpt.fidelity"}


@pytest.fixture(scope="module")
def golden(tmp_path_factory):
    return golden_outputs(tmp_path_factory)


@pytest.fixture(scope="module")
def scratch(tmp_path_factory):
    return tmp_path_factory.mktemp("properties")


def loads_or_refuses(load, path: Path):
    """``load(path)``, or the UserError it raised (which must name the file)."""
    try:
        return load(path)
    except UserError as e:
        assert e.file is not None and Path(e.file) == path, f"the error names no file: {e}"
        assert str(e).strip(), "an empty message"
        return e


# --------------------------------------------------------------------------
# documents generated from the schemas


def generatable(schema: str) -> dict:
    """The schema in the form hypothesis-jsonschema reads: the shared meta fields inlined,
    unevaluatedProperties and the NPZ array table left out."""
    doc = load_schema(schema, 1)
    meta = json.loads((SCHEMA_DIR / "meta.v1.schema.json").read_text())
    doc.setdefault("$defs", {})["sculpt_meta"] = {k: v for k, v in meta.items() if not k.startswith("$")}

    def walk(node):
        if isinstance(node, dict):
            if node.get("$ref") == "urn:sculpt:meta.v1":
                node["$ref"] = "#/$defs/sculpt_meta"
            node.pop("unevaluatedProperties", None)
            node.pop("x-arrays", None)
            for v in node.values():
                walk(v)
        elif isinstance(node, list):
            for v in node:
                walk(v)

    walk(doc)
    doc.pop("$id", None)
    return doc


JSON_LOADERS = {
    "sculpt.design": load_design,
    "sculpt.cell": load_cell,
    "sculpt.toolpaths-report": lambda p: load_json(p, "sculpt.toolpaths-report"),
    "sculpt.retime-report": lambda p: load_json(p, "sculpt.retime-report"),
    "sculpt.fidelity": lambda p: load_json(p, "sculpt.fidelity"),
}


@pytest.mark.parametrize("schema", sorted(JSON_LOADERS))
def test_json_loaders_take_schema_documents(schema, scratch):
    path = scratch / f"{schema}.json"

    @FEW
    @given(hypothesis_jsonschema.from_schema(generatable(schema)))
    def check(doc):
        path.write_text(json.dumps(doc))
        loads_or_refuses(JSON_LOADERS[schema], path)

    check()


@pytest.mark.parametrize("name", sorted(NPZ_ARTEFACTS))
def test_npz_loader_takes_schema_metas(name, golden, scratch):
    """A meta document generated from the schema, with the valid arrays of the golden artefact."""
    schema = NPZ_ARTEFACTS[name]
    with np.load(golden / name) as z:
        arrays = {k: z[k] for k in z.files if k != "meta"}
    path = scratch / name

    @FEW
    @given(hypothesis_jsonschema.from_schema(generatable(schema)))
    def check(meta):
        path.write_bytes(encode_npz(meta, arrays))
        loads_or_refuses(lambda p: load_npz(p, schema), path)

    check()


# --------------------------------------------------------------------------
# mutations of valid files

JSON_VALUES = st.recursive(
    st.none() | st.booleans() | st.integers(-10 ** 20, 10 ** 20) | st.floats(allow_nan=True, allow_infinity=True)
    | st.text(max_size=8),
    lambda inner: st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=6), inner, max_size=3),
    max_leaves=6)


def _paths(doc, prefix=()):
    """Every (key or index) path into a JSON document."""
    out = [prefix]
    if isinstance(doc, dict):
        for k, v in doc.items():
            out += _paths(v, (*prefix, k))
    elif isinstance(doc, list):
        for i, v in enumerate(doc):
            out += _paths(v, (*prefix, i))
    return out


@st.composite
def mutated_json(draw, doc: dict) -> bytes:
    """A JSON document with one field deleted or replaced, or its text cut or a number made non-finite."""
    kind = draw(st.sampled_from(["replace", "delete", "truncate", "nonfinite", "version", "schema"]))
    doc = copy.deepcopy(doc)
    if kind in ("replace", "delete"):
        where = draw(st.sampled_from(_paths(doc)[1:]))
        node = doc
        for k in where[:-1]:
            node = node[k]
        if kind == "delete":
            del node[where[-1]]
        else:
            node[where[-1]] = draw(JSON_VALUES)
    elif kind == "version":
        doc["version"] = draw(st.sampled_from([0, 2, -1, "1", 1.5, None, True]))
    elif kind == "schema":
        doc["schema"] = draw(st.sampled_from(["sculpt.poses", "", None, 3, "sculpt.cell"]))
    text = json.dumps(doc, indent=1)
    if kind == "truncate":
        text = text[: draw(st.integers(0, len(text) - 1))]
    if kind == "nonfinite":
        numbers = [i for i, c in enumerate(text) if c.isdigit() and not text[i - 1].isalnum()]
        if numbers:
            i = draw(st.sampled_from(numbers))
            text = text[:i] + draw(st.sampled_from(["NaN", "Infinity", "-Infinity", "1e999"])) + text[i + 1:]
    return text.encode()


JSON_INPUTS = {"design.json": load_design, "cell.json": load_cell}


@pytest.mark.parametrize("name", sorted(JSON_INPUTS) + sorted(REPORTS))
def test_json_loaders_take_mutated_files(name, golden, scratch):
    source = (CASE if name in JSON_INPUTS else golden) / name
    load = JSON_INPUTS.get(name) or (lambda p: load_json(p, REPORTS[name]))
    path = scratch / ("case" if name in JSON_INPUTS else "out") / Path(name).name
    path.parent.mkdir(exist_ok=True)
    if name == "design.json":  # the mesh the design names, beside it
        (path.parent / "surface.ply").write_bytes((CASE / "surface.ply").read_bytes())

    @FAST
    @given(mutated_json(json.loads(source.read_text())))
    def check(data):
        path.write_bytes(data)
        loads_or_refuses(load, path)

    check()


class Blob(bytes):
    """File bytes whose repr (in a failing example) says only what is needed to find them again."""

    def __repr__(self) -> str:
        return f"Blob({len(self)} bytes, sha256 {hashlib.sha256(self).hexdigest()[:12]}, head {bytes(self[:40])!r})"


DTYPES = ["int8", "int32", "int64", "float32", "float64", "bool", "complex128", "U3", "uint8"]


@st.composite
def mutated_npz(draw, meta: dict, arrays: dict) -> bytes:
    """The bytes of an NPZ with one thing broken."""
    arrays = {k: v.copy() for k, v in arrays.items()}
    meta = copy.deepcopy(meta)
    kind = draw(st.sampled_from(["drop", "dtype", "shape", "nonfinite", "huge", "extra", "truncate", "flip",
                                 "meta-field", "meta-version", "meta-text", "fingerprint", "member"]))
    name = draw(st.sampled_from(sorted(arrays)))
    a = arrays[name]
    if kind == "drop":
        del arrays[name]
    elif kind == "dtype":
        arrays[name] = a.astype(draw(st.sampled_from(DTYPES)))
    elif kind == "shape":
        arrays[name] = draw(st.sampled_from([a[..., None], a.reshape(-1), a[:0], np.concatenate([a, a])
                                             if a.ndim else a[None]]))
    elif kind in ("nonfinite", "huge") and a.size:
        flat = a.astype(np.float64).reshape(-1)
        flat[draw(st.integers(0, flat.size - 1))] = (draw(st.sampled_from([np.nan, np.inf, -np.inf]))
                                                     if kind == "nonfinite" else 1e308)
        arrays[name] = flat.reshape(a.shape)
    elif kind == "extra":
        arrays[draw(st.text("abcxyz_", min_size=1, max_size=6))] = np.zeros(3)
    elif kind == "meta-field":
        where = draw(st.sampled_from(_paths(meta)[1:]))
        node = meta
        for k in where[:-1]:
            node = node[k]
        if draw(st.booleans()):
            del node[where[-1]]
        else:
            node[where[-1]] = draw(JSON_VALUES)
    elif kind == "meta-version":
        meta["version"] = draw(st.sampled_from([0, 2, "1", None]))
    elif kind == "fingerprint":
        meta["mesh_sha256"] = draw(st.sampled_from(["0" * 64, "not a hash", None]))
    if kind == "meta-text":
        text = json.dumps(meta)
        members = {**arrays, "meta": np.array(text[: draw(st.integers(0, len(text)))])}
        return Blob(_zip(members))
    if kind == "member":  # a member that is no .npy array
        members = {**arrays, "meta": np.array(json.dumps(meta, allow_nan=True))}
        return Blob(_zip(members, raw={name: draw(st.binary(max_size=40))}))
    try:
        data = encode_npz(meta, arrays)
    except (ValueError, TypeError):  # a meta the encoder cannot write (NaN): write it as it is
        data = _zip({**arrays, "meta": np.array(json.dumps(meta, allow_nan=True))})
    if kind == "truncate":
        data = data[: draw(st.integers(0, len(data) - 1))]
    elif kind == "flip":
        i = draw(st.integers(0, len(data) - 1))
        data = data[:i] + bytes([data[i] ^ draw(st.integers(1, 255))]) + data[i + 1:]
    return Blob(data)


def _zip(members: dict, raw: dict | None = None) -> bytes:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as zf:
        for name, a in members.items():
            member = io.BytesIO()
            np.lib.format.write_array(member, np.asarray(a), allow_pickle=False)
            zf.writestr(name + ".npy", (raw or {}).get(name, member.getvalue()))
    return buf.getvalue()


@pytest.mark.parametrize("name", sorted(NPZ_ARTEFACTS))
def test_npz_loader_takes_mutated_files(name, golden, scratch):
    schema = NPZ_ARTEFACTS[name]
    with np.load(golden / name) as z:
        arrays = {k: z[k] for k in z.files if k != "meta"}
        meta = json.loads(str(z["meta"][()]))
    path = scratch / f"mutated-{name}"

    @FAST
    @given(mutated_npz(meta, arrays))
    def check(data):
        path.write_bytes(data)
        loads_or_refuses(lambda p: load_npz(p, schema), path)

    check()


# --------------------------------------------------------------------------
# argument parsing


def _stage_options():
    from stages.cli import build_parser

    sub = next(a for a in build_parser()._actions if a.__class__.__name__ == "_SubParsersAction")
    out = {}
    for name, p in sub.choices.items():
        flags = [a for a in p._actions if a.option_strings and a.dest not in ("help", "verbose", "quiet")]
        positionals = [a for a in p._actions if not a.option_strings]
        out[name] = [(a.option_strings[-1], a.nargs == 0) for a in flags] + [(None, False) for a in positionals]
    return out


STAGE_OPTIONS = _stage_options()


@pytest.mark.parametrize("stage", sorted(STAGE_OPTIONS))
def test_stage_arguments_are_refused_in_one_line(stage, golden, scratch, capsys):
    """Random options of the stage with paths that do not exist, folders, files of another kind,
    empty strings and numbers: exit 2 and one line, never a traceback (no valid set of inputs is
    ever given, so no stage does real work)."""
    from stages.cli import main

    wrong_kind = scratch / "wrong-kind.npz"  # a JSON report: no stage's input
    wrong_kind.write_bytes((golden / "toolpaths-report.json").read_bytes())
    values = st.sampled_from([str(scratch / "missing.npz"), str(scratch), "", "7", "-3", str(wrong_kind),
                              str(CASE / "surface.ply"), str(scratch / "new" / "out.npz")])
    options = STAGE_OPTIONS[stage]

    @FAST
    @given(st.lists(st.sampled_from(options), max_size=6), st.data())
    def check(chosen, data):
        argv = [stage, "-q"]
        for flag, is_switch in chosen:
            if flag is not None:  # None: a positional argument, its value alone
                argv.append(flag)
            if not is_switch:
                argv.append(data.draw(values))
        try:
            rc = main(argv)
        except SystemExit as e:
            rc = e.code
        err = capsys.readouterr().err
        lines = [line for line in err.splitlines() if line.strip() and not line.startswith("warning: ")]
        assert rc == 2, (argv, rc, err)
        assert len(lines) == 1 and lines[0].startswith(f"sculpt {stage}: error: "), (argv, err)
        assert "Traceback" not in err

    check()
