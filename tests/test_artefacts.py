"""The artefact contract: round-trips, validation messages, atomicity, determinism."""

from __future__ import annotations

import hashlib
import json
import zipfile

import numpy as np
import pytest

from sculpt.core import artefacts
from sculpt.core.artefacts import (Artefact, check_arrays, encode_npz, load_json, load_npz, make_meta,
    ragged, save_json, save_npz)
from sculpt.core.config import load_cell, load_design, patch_settings
from sculpt.core.errors import UserError
from tests.conftest import write_json


@pytest.fixture
def fake_schema(tmp_path, monkeypatch):
    """A throwaway artefact kind 'sculpt.probe' v1 with an x-arrays table."""
    d = tmp_path / "schemas"
    d.mkdir()
    for p in artefacts.SCHEMA_DIR.glob("*.json"):
        (d / p.name).write_text(p.read_text())
    (d / "probe.v1.schema.json").write_text(json.dumps({
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "$id": "urn:sculpt:probe.v1",
        "allOf": [{"$ref": "urn:sculpt:meta.v1"}],
        "properties": {"schema": {"const": "sculpt.probe"}, "count": {"type": "integer"}},
        "required": ["count"],
        "unevaluatedProperties": False,
        "x-arrays": {
            "points": {"dtype": "float64", "shape": ["N", 3], "finite": True},
            "labels": {"dtype": "int64", "shape": ["N"]},
            "extra": {"dtype": "float64", "shape": [None], "optional": True},
        },
    }))
    monkeypatch.setattr(artefacts, "SCHEMA_DIR", d)
    artefacts._load_schema_cached.cache_clear()
    artefacts._registry.cache_clear()
    yield d
    artefacts._load_schema_cached.cache_clear()
    artefacts._registry.cache_clear()


def _probe(tmp_path, n=5):
    src = tmp_path / "in.txt"
    src.write_text("hello")
    meta = make_meta("sculpt.probe", 1, {"in.txt": src}, {"alpha": np.float64(0.5), "k": 3}, count=n)
    arrays = {"points": np.arange(3 * n, dtype=np.float64).reshape(n, 3),
              "labels": np.arange(n, dtype=np.int64)}
    return meta, arrays


def test_npz_round_trip(tmp_path, fake_schema):
    meta, arrays = _probe(tmp_path)
    out = tmp_path / "a.npz"
    save_npz(out, meta, arrays)
    art = load_npz(out, "sculpt.probe")
    assert art.meta == meta
    assert art.meta["inputs"]["in.txt"] == hashlib.sha256(b"hello").hexdigest()
    assert art.meta["params"] == {"alpha": 0.5, "k": 3}
    for k, v in arrays.items():
        np.testing.assert_array_equal(art[k], v)
        assert art[k].dtype == v.dtype


def test_npz_bytes_identical_twice(tmp_path, fake_schema):
    meta, arrays = _probe(tmp_path)
    save_npz(tmp_path / "a.npz", meta, arrays)
    save_npz(tmp_path / "b.npz", meta, dict(reversed(list(arrays.items()))))
    h = [hashlib.sha256((tmp_path / n).read_bytes()).hexdigest() for n in ("a.npz", "b.npz")]
    assert h[0] == h[1]
    with zipfile.ZipFile(tmp_path / "a.npz") as zf:
        assert [i.date_time for i in zf.infolist()] == [(1980, 1, 1, 0, 0, 0)] * 3


def test_wrong_schema_and_version_refused(tmp_path, fake_schema):
    meta, arrays = _probe(tmp_path)
    out = tmp_path / "a.npz"
    save_npz(out, meta, arrays)
    with pytest.raises(UserError, match=r"expected schema 'sculpt.other', found \"sculpt.probe\""):
        load_npz(out, "sculpt.other")
    meta2 = dict(meta, version=7)
    (tmp_path / "v7.npz").write_bytes(encode_npz(meta2, arrays))
    with pytest.raises(UserError) as e:
        load_npz(tmp_path / "v7.npz", "sculpt.probe")
    assert "v7.npz: version: unknown version: expected one of [1], found 7" in str(e.value)


def test_missing_and_mistyped_fields_name_the_field(tmp_path, fake_schema):
    meta, arrays = _probe(tmp_path)
    bad = dict(meta)
    del bad["count"]
    (tmp_path / "m.npz").write_bytes(encode_npz(bad, arrays))
    with pytest.raises(UserError, match=r"m.npz: count: missing required field"):
        load_npz(tmp_path / "m.npz", "sculpt.probe")
    (tmp_path / "t.npz").write_bytes(encode_npz(dict(meta, count="five"), arrays))
    with pytest.raises(UserError, match=r"t.npz: count: expected integer, found \"five\""):
        load_npz(tmp_path / "t.npz", "sculpt.probe")
    (tmp_path / "u.npz").write_bytes(encode_npz(dict(meta, colour=1), arrays))
    with pytest.raises(UserError, match=r"u.npz"):
        load_npz(tmp_path / "u.npz", "sculpt.probe")


def test_array_checks(tmp_path, fake_schema):
    meta, arrays = _probe(tmp_path)
    spec = artefacts.load_schema("sculpt.probe", 1)["x-arrays"]
    with pytest.raises(UserError, match="labels: missing array"):
        check_arrays({"points": arrays["points"]}, spec)
    with pytest.raises(UserError, match="labels: expected dtype int64, found float64"):
        check_arrays({**arrays, "labels": arrays["labels"].astype(float)}, spec)
    with pytest.raises(UserError, match=r"points: size N=5 in axis 0 disagrees with labels \(N=4\)"):
        check_arrays({**arrays, "labels": arrays["labels"][:4]}, spec)
    p = arrays["points"].copy()
    p[0, 0] = np.nan
    with pytest.raises(UserError, match="points: contains NaN"):
        check_arrays({**arrays, "points": p}, spec)
    with pytest.raises(UserError, match="stray: unexpected array"):
        check_arrays({**arrays, "stray": np.zeros(1)}, spec)
    check_arrays({**arrays, "extra": np.zeros(9)}, spec)


def test_truncated_npz_is_a_user_error(tmp_path, fake_schema):
    meta, arrays = _probe(tmp_path, n=400)
    out = tmp_path / "a.npz"
    save_npz(out, meta, arrays)
    data = out.read_bytes()
    (tmp_path / "cut.npz").write_bytes(data[: len(data) // 2])
    with pytest.raises(UserError, match="cut.npz: not a readable NPZ"):
        load_npz(tmp_path / "cut.npz", "sculpt.probe")
    with pytest.raises(UserError, match="nothere.npz: file not found"):
        load_npz(tmp_path / "nothere.npz", "sculpt.probe")


def test_failed_save_leaves_nothing(tmp_path, fake_schema):
    meta, arrays = _probe(tmp_path)
    out = tmp_path / "a.npz"
    with pytest.raises(UserError):
        save_npz(out, dict(meta, count="x"), arrays)
    with pytest.raises(TypeError):
        artefacts.atomic_write_bytes(out, object())  # write fails midway
    assert not out.exists()
    assert list(tmp_path.glob(".a.npz.*")) == []


def test_ragged_round_trip():
    parts = [np.arange(3.0), np.arange(0.0), np.arange(5.0)]
    flat, off = ragged(parts)
    art = Artefact(meta={}, arrays={"x": flat, "x_offsets": off})
    for a, b in zip(art.ragged("x"), parts):
        np.testing.assert_array_equal(a, b)


def test_json_artefact_round_trip(tmp_path, fake_schema):
    meta, _ = _probe(tmp_path)
    save_json(tmp_path / "r.json", meta)
    text = (tmp_path / "r.json").read_text()
    assert text.endswith("}\n") and text.isascii()
    assert load_json(tmp_path / "r.json", "sculpt.probe") == meta


def _design(tmp_path, **kw):
    doc = {"schema": "sculpt.design", "version": 1, "mesh": "m.obj", **kw}
    return write_json(tmp_path / "design.json", doc)


def test_design_defaults_and_patch_merge(tmp_path):
    p = _design(tmp_path, patches={"*": {"n_paths": 12, "realign": {"r_near_mm": 3}},
                                  "nose": {"style": {"kind": "stipple"}, "realign": {"enabled": False}}})
    d = load_design(p)
    assert d["units"] == "mm" and d["overlap_rings"] == 15 and d["strokes"] == []
    s = patch_settings(d, "nose")
    assert s["n_paths"] == 12 and s["step_mm"] == 3.0
    # realign merges field by field: schema defaults < '*' < the patch's own
    assert s["realign"] == {**artefacts.schema_defaults("sculpt.design", 1, "realign"),
                            "enabled": False, "r_near_mm": 3}
    assert s["style"] == {"kind": "stipple", "spacing_mm": None, "ratio": 1.0, "direction": "random",
                          "align": "field", "seed": 0}
    assert patch_settings(d, "other")["style"] == {"kind": "isoline"}


@pytest.mark.parametrize("patch, field, msg", [
    ({"n_paths": 0}, "patches.a.n_paths", "expected a value >= 1, found 0"),
    ({"style": {"kind": "zigzag"}}, "patches.a.style.kind", "expected one of"),
    ({"style": {"kind": "short-stroke", "ratio": 5}}, "patches.a.style.ratio", "expected a value <= 3.0, found 5"),
    ({"blade": "top"}, "patches.a.blade", "expected one of [\"bottom\", \"side\"], found \"top\""),
    ({"corners": [[0, 0, 0]]}, "patches.a.corners", "expected at least 4 items, found 1"),
    ({"nonsense": 1}, "patches.a.nonsense", "unknown field"),
])
def test_design_errors_name_the_field(tmp_path, patch, field, msg):
    p = _design(tmp_path, patches={"a": patch})
    with pytest.raises(UserError) as e:
        load_design(p)
    assert str(e.value).startswith(f"{p}: {field}: ")
    assert msg in str(e.value)


def test_design_header_errors(tmp_path):
    p = write_json(tmp_path / "d.json", {"schema": "sculpt.design", "version": 2, "mesh": "x"})
    with pytest.raises(UserError, match=r"d.json: version: unknown version: expected one of \[1\], found 2"):
        load_design(p)
    (tmp_path / "bad.json").write_text("{not json")
    with pytest.raises(UserError, match="bad.json: not valid JSON"):
        load_design(tmp_path / "bad.json")


def test_cell_defaults_and_duplicate_tools(tmp_path):
    p = write_json(tmp_path / "cell.json", {"schema": "sculpt.cell", "version": 1, "tools": [{"name": "rect-10"}]})
    c = load_cell(p)
    assert c["tools"][0]["width_mm"] == 10.0 and c["turntable"] is None
    assert c["limits"]["cut_speed_max_mm_s"] == 80.0 and c["robot"]["model"] == "ur5"
    p2 = write_json(tmp_path / "c2.json", {"schema": "sculpt.cell", "version": 1,
                                         "tools": [{"name": "t"}, {"name": "t"}]})
    with pytest.raises(UserError, match="c2.json: tools: tool names must be unique"):
        load_cell(p2)


def test_nullable_section_defaults_are_filled(tmp_path):
    p = write_json(tmp_path / "cell.json", {"schema": "sculpt.cell", "version": 1, "tools": [{"name": "t"}],
                                           "turntable": {"step_deg": 0.9}})
    c = load_cell(p)
    assert c["turntable"]["step_deg"] == 0.9                      # the user's value stays
    assert c["turntable"]["radius_mm"] == 150.0                    # the defaults of the one matching branch
    assert c["turntable"]["channel"]["kind"] == "socket" and c["turntable"]["channel"]["port"] == 30010


# --------------------------------------------------------------------------
# strict JSON, temp files, one set of outputs


@pytest.mark.parametrize("literal", ["NaN", "Infinity", "-Infinity", "1e999"])
def test_json_refuses_non_finite_numbers_naming_the_field(tmp_path, literal):
    p = tmp_path / "d.json"
    p.write_text('{"schema": "sculpt.design", "version": 1, "mesh": "m.obj", "strokes": [{"points": [[0, 0, 0], '
                 f'[1, {literal}, 0]]}}]}}')
    with pytest.raises(UserError) as e:
        load_design(p)
    assert e.value.field == "strokes[0].points[1][1]" and "finite" in e.value.message and e.value.file == str(p)


def test_npz_member_without_header_is_refused(tmp_path, fake_schema):
    meta, arrays = _probe(tmp_path)
    good = tmp_path / "good.npz"
    save_npz(good, meta, arrays)
    bad = tmp_path / "bad.npz"
    with zipfile.ZipFile(good) as src, zipfile.ZipFile(bad, "w") as dst:
        for info in src.infolist():
            dst.writestr(info.filename, b"raw" if info.filename == "labels.npy" else src.read(info))
    with pytest.raises(UserError) as e:
        load_npz(bad, "sculpt.probe")
    assert e.value.field == "labels"


def test_loaded_artefacts_carry_the_sha256_of_their_bytes(tmp_path, fake_schema):
    meta, arrays = _probe(tmp_path)
    out = tmp_path / "a.npz"
    save_npz(out, meta, arrays)
    assert load_npz(out, "sculpt.probe").sha256 == hashlib.sha256(out.read_bytes()).hexdigest()


def test_temp_files_of_dead_writers_are_removed(tmp_path):
    import os
    import subprocess
    import sys

    from sculpt.core.files import remove_stale_temps, write_temp

    target = tmp_path / "x.npz"
    mine = write_temp(target, b"mine")
    assert mine.name.startswith(f".x.npz.{os.getpid()}-") and mine.name.endswith(".tmp")
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    stale = tmp_path / f".x.npz.{dead.stdout.strip()}-abc.tmp"
    stale.write_bytes(b"part")
    live = tmp_path / f".x.npz.{os.getppid()}-abc.tmp"
    live.write_bytes(b"part")
    other = tmp_path / ".y.npz.1-abc.tmp"
    other.write_bytes(b"part")
    removed = remove_stale_temps(target)
    assert stale in removed and mine in removed and live.exists() and other.exists()


def test_an_output_set_is_written_whole_or_not_at_all(tmp_path, monkeypatch):
    import errno
    import os

    from stages._outputs import OutputSet, check_manifest

    out = tmp_path / "p.bin"
    s = OutputSet(out, beside=["r.json"])
    s.add(out, b"primary")
    s.add(s.beside("extra.bin"), b"extra")
    report = make_meta("sculpt.retime-report", 1, {}, {})
    with pytest.raises(UserError):  # an invalid report is refused before anything is written
        s.manifest(s.beside("r.json"), report)
    assert sorted(p.name for p in tmp_path.iterdir()) == []

    def full(fd):
        raise OSError(errno.ENOSPC, "full")

    s = OutputSet(out)
    s.add(out, b"primary")
    monkeypatch.setattr(os, "fsync", full)
    with pytest.raises(UserError, match="no space left"):
        s.commit()
    monkeypatch.undo()
    assert list(tmp_path.iterdir()) == []
    s.commit()
    assert out.read_bytes() == b"primary"
    with pytest.raises(UserError, match="is also the input --x"):
        OutputSet(out, inputs={"--x": out})
    with pytest.raises(UserError, match="written with"):
        check_manifest(tmp_path / "r.json", {"outputs_sha256": {"output": "0" * 64}}, out)


def test_load_npz_refuses_a_member_whose_npy_header_does_not_parse(tmp_path):
    """numpy reads the .npy header as a Python literal: a corrupt one (an unclosed bracket, a null
    byte) is a corrupt file, not a traceback."""
    import io
    import struct

    for header in ("{'descr': '<U2', 'fortran_order': False, 'shape': (", "{'descr': '<U2',\x00 'shape': ()}"):
        text = header.encode("latin1")
        text += b" " * (-(10 + len(text) + 1) % 64) + b"\n"
        buf = io.BytesIO()
        with zipfile.ZipFile(buf, "w") as z:
            z.writestr("meta.npy", b"\x93NUMPY\x01\x00" + struct.pack("<H", len(text)) + text + b"xx")
        path = tmp_path / "broken.npz"
        path.write_bytes(buf.getvalue())
        with pytest.raises(UserError, match="not a readable NPZ file"):
            load_npz(path, "sculpt.patches")
