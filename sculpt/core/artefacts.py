"""The artefact contract: versioned NPZ and JSON files, validated on load,
written atomically and byte-for-byte deterministically.

Every artefact carries the same meta fields (``schema``, ``version``,
``inputs``, ``params``, ``sculpt_version``): at the top level of a JSON
artefact, and as one JSON document in the entry ``meta`` of an NPZ.

Schemas live in ``schemas/<short>.v<version>.schema.json`` where ``<short>``
is the schema name without its ``sculpt.`` prefix (``sculpt.patches`` ->
``patches.v1.schema.json``). A schema for an NPZ artefact may carry an
``x-arrays`` table that fixes the name, dtype and shape of every array::

    "x-arrays": {
        "vertices": {"dtype": "float64", "shape": ["V", 3]},
        "faces":    {"dtype": "int64",   "shape": ["F", 3]},
        "labels":   {"dtype": "int64",   "shape": ["F"]},
        "extra":    {"dtype": ["float64", "float32"], "shape": [null], "optional": true}
    }

A string in a shape is a symbolic size that must agree between all arrays of
the file; ``null`` is any size. Variable-length per-item data (the faces of
each patch, the points of each path) is stored flat with an ``*_offsets``
array (CSR style, ``offsets[k]:offsets[k+1]`` is item ``k``), so array names
never depend on the data.

Determinism: JSON is written with sorted keys and a fixed layout; NPZ members
are written in sorted order with a fixed zip timestamp; nothing time- or
host-dependent enters an artefact.
"""

from __future__ import annotations

import copy
import hashlib
import io
import json
import math
import re
import tokenize
import zipfile
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from .. import __version__
from .errors import UserError
from .files import atomic_write_bytes, read_bytes

#: Where the JSON Schemas live (the repository's top-level ``schemas/``).
SCHEMA_DIR = Path(__file__).resolve().parents[2] / "schemas"

META_FIELDS = ("schema", "version", "inputs", "params", "sculpt_version")

_ZIP_EPOCH = (1980, 1, 1, 0, 0, 0)


# --------------------------------------------------------------------------
# hashing and canonical JSON


def sha256_file(path) -> str:
    """Hex sha256 of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def sha256_arrays(*arrays: np.ndarray) -> str:
    """Hex sha256 over the dtype, shape and C-order bytes of arrays.

    Used to tie artefacts to the scaled mesh they were computed on
    (``mesh_sha256``), independent of the file that mesh came from.
    """
    h = hashlib.sha256()
    for a in arrays:
        a = np.ascontiguousarray(a)
        h.update(f"{a.dtype.str}{a.shape}".encode())
        h.update(a.tobytes())
    return h.hexdigest()


def _json_default(obj):
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")


def to_jsonable(obj):
    """Deep-convert numpy scalars/arrays and paths into plain JSON values."""
    return json.loads(json.dumps(obj, default=_json_default, allow_nan=False))


def canonical_json(obj) -> str:
    """The one JSON layout sculpt writes: sorted keys, 2-space indent, ASCII, trailing newline."""
    return (
        json.dumps(obj, default=_json_default, sort_keys=True, indent=2,
                   ensure_ascii=True, allow_nan=False)
        + "\n"
    )


def atomic_write_text(path, text: str) -> None:
    """Atomic write of ASCII/UTF-8 text with ``\\n`` line endings."""
    atomic_write_bytes(path, text.encode("utf-8"))


# --------------------------------------------------------------------------
# schemas and validation


def schema_path(schema: str, version: int) -> Path:
    short = schema.split(".", 1)[1] if schema.startswith("sculpt.") else schema
    return SCHEMA_DIR / f"{short}.v{int(version)}.schema.json"


def known_versions(schema: str) -> list[int]:
    short = schema.split(".", 1)[1] if schema.startswith("sculpt.") else schema
    found = []
    for p in SCHEMA_DIR.glob(f"{short}.v*.schema.json"):
        m = re.fullmatch(rf"{re.escape(short)}\.v(\d+)\.schema\.json", p.name)
        if m:
            found.append(int(m.group(1)))
    return sorted(found)


@lru_cache(maxsize=None)
def _load_schema_cached(schema: str, version: int) -> str:
    p = schema_path(schema, version)
    return p.read_text()


def load_schema(schema: str, version: int) -> dict:
    """The JSON Schema document of ``schema`` at ``version`` (a fresh copy)."""
    try:
        return json.loads(_load_schema_cached(schema, version))
    except FileNotFoundError:
        raise UserError(
            f"unknown schema version: expected one of {known_versions(schema)} "
            f"for {schema!r}, found version {version!r}", field="version") from None


@lru_cache(maxsize=1)
def _registry():
    """All schemas by ``$id``, so that one schema can ``$ref`` another (``urn:sculpt:meta.v1``)."""
    from referencing import Registry, Resource

    resources = []
    for p in sorted(SCHEMA_DIR.glob("*.schema.json")):
        doc = json.loads(p.read_text())
        if "$id" in doc:
            resources.append((doc["$id"], Resource.from_contents(doc)))
    return Registry().with_resources(resources)


def _field_path(parts) -> str:
    out = ""
    for p in parts:
        if isinstance(p, int):
            out += f"[{p}]"
        else:
            out += f".{p}" if out else str(p)
    return out


def _short(value, limit: int = 80) -> str:
    try:
        s = json.dumps(value, default=_json_default)
    except TypeError:
        s = repr(value)
    return s if len(s) <= limit else s[: limit - 3] + "..."


def _describe(err) -> tuple[str, str]:
    """(field path, message) for one jsonschema error, in sculpt's wording."""
    path = list(err.absolute_path)
    v, val, inst = err.validator, err.validator_value, err.instance
    if v == "required":
        missing = [r for r in val if isinstance(inst, dict) and r not in inst]
        name = missing[0] if missing else val[0]
        return _field_path(path + [name]), "missing required field"
    if v == "type":
        return _field_path(path), f"expected {val if isinstance(val, str) else ' or '.join(val)}, found {_short(inst)}"
    if v == "enum":
        return _field_path(path), f"expected one of {_short(val, 200)}, found {_short(inst)}"
    if v == "const":
        return _field_path(path), f"expected {_short(val)}, found {_short(inst)}"
    if v == "additionalProperties" and isinstance(inst, dict):
        allowed = sorted(err.schema.get("properties", {}))
        extra = sorted(k for k in inst if k not in allowed)
        name = extra[0] if extra else "?"
        return _field_path(path + [name]), f"unknown field (allowed: {', '.join(allowed)})"
    if v in ("minimum", "exclusiveMinimum", "maximum", "exclusiveMaximum"):
        op = {"minimum": ">=", "exclusiveMinimum": ">", "maximum": "<=", "exclusiveMaximum": "<"}[v]
        return _field_path(path), f"expected a value {op} {val}, found {_short(inst)}"
    if v in ("minItems", "maxItems"):
        n = len(inst) if isinstance(inst, list) else "?"
        word = "at least" if v == "minItems" else "at most"
        return _field_path(path), f"expected {word} {val} items, found {n}"
    return _field_path(path), err.message


def validate(doc, schema: str, version: int, file=None) -> None:
    """Validate ``doc`` against a sculpt schema; raise :class:`UserError` naming file and field."""
    import jsonschema

    sch = load_schema(schema, version)
    sch.pop("x-arrays", None)
    validator = jsonschema.Draft202012Validator(sch, registry=_registry())
    errors = sorted(validator.iter_errors(doc), key=lambda e: (len(list(e.absolute_path)), list(map(str, e.absolute_path))))
    if not errors:
        return
    best = jsonschema.exceptions.best_match(errors)
    field_, msg = _describe(best)
    raise UserError(msg, file=file, field=field_ or None)


def check_header(doc, schema: str, file=None) -> int:
    """Check ``schema``/``version`` of a document before full validation; return the version."""
    if not isinstance(doc, dict):
        raise UserError(f"expected a JSON object with schema {schema!r}, found {_short(doc)}", file=file)
    found = doc.get("schema")
    if found != schema:
        raise UserError(f"expected schema {schema!r}, found {_short(found)}", file=file, field="schema")
    version = doc.get("version")
    versions = known_versions(schema)
    if not isinstance(version, int) or isinstance(version, bool) or version not in versions:
        raise UserError(
            f"unknown version: expected one of {versions}, found {_short(version)}",
            file=file, field="version")
    return version


# --------------------------------------------------------------------------
# defaults from schemas


def _resolve(sch, root: dict) -> dict:
    if not isinstance(sch, dict):
        return {}  # boolean schemas carry no defaults
    while "$ref" in sch:
        ref = sch["$ref"]
        if not ref.startswith("#/"):
            return {k: v for k, v in sch.items() if k != "$ref"}  # shared meta fields: no defaults
        node = root
        for part in ref[2:].split("/"):
            node = node[part]
        sch = {**node, **{k: v for k, v in sch.items() if k != "$ref"}}
    return sch


def _matches_if(cond: dict, inst, root: dict) -> bool:
    import jsonschema

    try:
        jsonschema.Draft202012Validator({**cond, "$defs": root.get("$defs", {})}).validate(inst)
        return True
    except jsonschema.ValidationError:
        return False


def fill_defaults(inst, sch: dict, root: dict | None = None):
    """Return a copy of ``inst`` with every ``default`` of ``sch`` filled in.

    Descends into ``properties`` (objects present or defaulted), ``$ref``,
    ``allOf`` and ``if``/``then``; not into ``additionalProperties`` (maps such
    as ``design.patches`` are merged by their own rules).
    """
    root = sch if root is None else root
    sch = _resolve(sch, root)
    inst = copy.deepcopy(inst)
    if isinstance(inst, dict):
        for name, sub in sch.get("properties", {}).items():
            sub_r = _resolve(sub, root)
            if name not in inst and "default" in sub_r:
                inst[name] = copy.deepcopy(sub_r["default"])
            if name in inst and inst[name] is not None:
                inst[name] = fill_defaults(inst[name], sub_r, root)
        for key in ("oneOf", "anyOf"):
            # a nullable section such as cell.turntable: fill from the one branch this value is
            branches = [b for b in sch.get(key, []) if _matches_if(_resolve(b, root), inst, root)]
            if len(branches) == 1:
                inst = fill_defaults(inst, branches[0], root)
        for part in sch.get("allOf", []):
            part = _resolve(part, root)
            if "if" in part:
                branch = part.get("then") if _matches_if(part["if"], inst, root) else part.get("else")
                if branch:
                    inst = fill_defaults(inst, branch, root)
            else:
                inst = fill_defaults(inst, part, root)
    elif isinstance(inst, list) and isinstance(sch.get("items"), dict):
        inst = [fill_defaults(x, sch["items"], root) for x in inst]
    return inst


def schema_defaults(schema: str, version: int, def_name: str | None = None) -> dict:
    """Defaults of a whole schema, or of one of its ``$defs`` entries, as a dict."""
    root = load_schema(schema, version)
    sch = root["$defs"][def_name] if def_name else root
    return fill_defaults({}, sch, root)


# --------------------------------------------------------------------------
# meta


def make_meta(schema: str, version: int, inputs: Mapping[str, Any], params: Mapping[str, Any],
              **extra) -> dict:
    """The meta fields of a new artefact.

    Parameters
    ----------
    inputs : mapping
        Input role or file name -> path of each file read (hashed here), or a
        ready hex sha256 string.
    params : mapping
        Every parameter that shaped the artefact, defaults included.
    extra :
        Further top-level fields (``mesh_sha256``, ``tool``, ...), as the
        artefact's schema allows.
    """
    hashed = {}
    for name, value in inputs.items():
        if isinstance(value, str) and re.fullmatch(r"[0-9a-f]{64}", value):
            hashed[str(name)] = value
        else:
            hashed[str(name)] = sha256_file(value)
    meta = {
        "schema": schema,
        "version": int(version),
        "inputs": dict(sorted(hashed.items())),
        "params": to_jsonable(params),
        "sculpt_version": __version__,
    }
    meta.update(to_jsonable(extra))
    return meta


# --------------------------------------------------------------------------
# JSON artefacts and inputs


def json_bytes(path, doc: Mapping) -> bytes:
    """The validated bytes of a JSON artefact (meta fields at top level) to be written to ``path``."""
    doc = to_jsonable(doc)
    validate(doc, doc["schema"], doc["version"], file=path)
    return canonical_json(doc).encode("utf-8")


def save_json(path, doc: Mapping) -> None:
    """Validate and atomically write a JSON artefact (meta fields at top level)."""
    atomic_write_bytes(path, json_bytes(path, doc))


def check_finite(doc, file=None) -> None:
    """Refuse a JSON document holding a NaN or infinite number, naming its field.

    Python's JSON reader takes ``NaN`` and ``Infinity`` (not JSON) and ``1e999``
    (which overflows to infinity); no sculpt input or artefact has a use for them.
    """
    stack = [((), doc)]
    while stack:
        where, node = stack.pop()
        if isinstance(node, float) and not math.isfinite(node):
            raise UserError(f"expected a finite number, found {_short(node)}", file=file,
                            field=_field_path(where) or None)
        if isinstance(node, dict):
            stack.extend(((*where, k), v) for k, v in reversed(node.items()))
        elif isinstance(node, list):
            stack.extend(((*where, i), v) for i, v in reversed(list(enumerate(node))))


def parse_json(data: bytes, file=None, what: str = "JSON"):
    """Parse JSON bytes strictly: UTF-8, standard JSON, finite numbers only."""
    try:
        doc = json.loads(data.decode("utf-8"))
    except UnicodeDecodeError as e:
        raise UserError(f"not UTF-8 text: byte {e.start}", file=file) from None
    except json.JSONDecodeError as e:
        raise UserError(f"not valid {what}: {e.msg} at line {e.lineno} column {e.colno}", file=file) from None
    except RecursionError:
        raise UserError(f"not valid {what}: nested too deeply", file=file) from None
    check_finite(doc, file)
    return doc


def read_json(path, what: str = "JSON file"):
    """Parse a JSON file; a missing or malformed file is a :class:`UserError`."""
    return parse_json(read_bytes(path, what), file=path)


def load_json_sha(path, schema: str, defaults: bool = False) -> tuple[dict, str]:
    """As :func:`load_json`, with the sha256 of the bytes the document was parsed from
    (the file is read once: the fingerprint is of what was loaded)."""
    data = read_bytes(path, "JSON file")
    doc = parse_json(data, file=path)
    version = check_header(doc, schema, file=path)
    validate(doc, schema, version, file=path)
    if defaults:
        doc = fill_defaults(doc, load_schema(schema, version))
    return doc, hashlib.sha256(data).hexdigest()


def load_json(path, schema: str, defaults: bool = False) -> dict:
    """Load and validate a JSON artefact or user input; optionally fill schema defaults."""
    return load_json_sha(path, schema, defaults)[0]


# --------------------------------------------------------------------------
# NPZ artefacts


@dataclass
class Artefact:
    """An NPZ artefact in memory: its meta document and its arrays."""

    meta: dict
    arrays: dict[str, np.ndarray] = field(default_factory=dict)
    path: Path | None = None
    #: hex sha256 of the bytes the artefact was loaded from (None when made in memory)
    sha256: str | None = None

    def __getitem__(self, name: str) -> np.ndarray:
        return self.arrays[name]

    def __contains__(self, name: str) -> bool:
        return name in self.arrays

    def ragged(self, name: str) -> list[np.ndarray]:
        """Split the flat array ``name`` by ``name + '_offsets'`` into a list."""
        flat, off = self.arrays[name], self.arrays[name + "_offsets"]
        return [flat[off[k]: off[k + 1]] for k in range(len(off) - 1)]


def ragged(parts) -> tuple[np.ndarray, np.ndarray]:
    """Flatten a list of arrays into (flat, offsets) for storage; inverse of :meth:`Artefact.ragged`."""
    parts = [np.asarray(p) for p in parts]
    offsets = np.zeros(len(parts) + 1, dtype=np.int64)
    if parts:
        offsets[1:] = np.cumsum([len(p) for p in parts])
        flat = np.concatenate(parts, axis=0)
    else:
        flat = np.zeros((0,), dtype=np.float64)
    return flat, offsets


_DTYPE_NAMES = {"float64", "float32", "int64", "int32", "int8", "uint8", "bool", "str"}


def _dtype_name(a: np.ndarray) -> str:
    if a.dtype.kind == "U":
        return "str"
    return a.dtype.name


def check_arrays(arrays: Mapping[str, np.ndarray], spec: Mapping[str, dict], file=None) -> None:
    """Check names, dtypes and shapes of arrays against an ``x-arrays`` table."""
    sizes: dict[str, tuple[int, str]] = {}
    for name in sorted(spec):
        s = spec[name]
        if name not in arrays:
            if s.get("optional"):
                continue
            raise UserError("missing array", file=file, field=name)
        a = arrays[name]
        want = s.get("dtype")
        if want is not None:
            wants = [want] if isinstance(want, str) else list(want)
            if _dtype_name(a) not in wants:
                raise UserError(f"expected dtype {' or '.join(wants)}, found {_dtype_name(a)}", file=file, field=name)
        shape = s.get("shape")
        if shape is not None:
            if a.ndim != len(shape):
                raise UserError(f"expected {len(shape)}-d array of shape {shape}, found shape {list(a.shape)}",
                                file=file, field=name)
            for dim, (want_d, got) in enumerate(zip(shape, a.shape)):
                if want_d is None:
                    continue
                if isinstance(want_d, int):
                    if got != want_d:
                        raise UserError(f"expected size {want_d} in axis {dim}, found shape {list(a.shape)}",
                                        file=file, field=name)
                else:
                    if want_d in sizes and sizes[want_d][0] != got:
                        other = sizes[want_d][1]
                        raise UserError(
                            f"size {want_d}={got} in axis {dim} disagrees with {other} ({want_d}={sizes[want_d][0]})",
                            file=file, field=name)
                    sizes.setdefault(want_d, (got, name))
        if s.get("finite", True) and a.dtype.kind == "f" and not np.all(np.isfinite(a)):
            bad = np.argwhere(~np.isfinite(a))[0]
            raise UserError(f"contains NaN or infinite values (first at index {bad.tolist()})", file=file,
                            field=name)
    unknown = sorted(set(arrays) - set(spec))
    if unknown:
        raise UserError(f"unexpected array (allowed: {', '.join(sorted(spec))})", file=file, field=unknown[0])


def encode_npz(meta: Mapping, arrays: Mapping[str, np.ndarray]) -> bytes:
    """The deterministic bytes of an NPZ: sorted members, fixed timestamps, deflate."""
    buf = io.BytesIO()
    members = dict(arrays)
    members["meta"] = np.array(canonical_json(meta))
    with zipfile.ZipFile(buf, "w", compression=zipfile.ZIP_DEFLATED, compresslevel=6) as zf:
        for name in sorted(members):
            a = np.asarray(members[name])
            if a.dtype == object:
                raise TypeError(f"array {name!r} has dtype object; artefacts hold plain arrays only")
            info = zipfile.ZipInfo(name + ".npy", date_time=_ZIP_EPOCH)
            info.compress_type = zipfile.ZIP_DEFLATED
            info.external_attr = 0o644 << 16
            member = io.BytesIO()
            np.lib.format.write_array(member, a if a.flags.c_contiguous else a.copy(order="C"), allow_pickle=False)
            zf.writestr(info, member.getvalue(), compresslevel=6)
    return buf.getvalue()


def npz_bytes(path, meta: Mapping, arrays: Mapping[str, np.ndarray]) -> bytes:
    """Validate meta and arrays against the schema; the bytes of the NPZ to be written to ``path``."""
    meta = to_jsonable(meta)
    schema, version = meta["schema"], meta["version"]
    validate(meta, schema, version, file=path)
    spec = load_schema(schema, version).get("x-arrays")
    arrays = {k: np.asarray(v) for k, v in arrays.items()}
    if spec is not None:
        check_arrays(arrays, spec, file=path)
    return encode_npz(meta, arrays)


def save_npz(path, meta: Mapping, arrays: Mapping[str, np.ndarray]) -> None:
    """Validate meta and arrays against the schema, then write the NPZ atomically."""
    atomic_write_bytes(path, npz_bytes(path, meta, arrays))


def load_npz(path, schema: str) -> Artefact:
    """Load an NPZ artefact, refusing anything that is not a valid ``schema`` artefact.

    Errors name the file and the field: not found, not a readable NPZ
    (truncated or corrupt), no ``meta``, wrong schema, unknown version, a
    missing or mistyped meta field or array, a NaN or infinite number. The file
    is read once; :attr:`Artefact.sha256` is the hash of those bytes.
    """
    path = Path(path)
    data = read_bytes(path, "file")
    if not zipfile.is_zipfile(io.BytesIO(data)):
        raise UserError("not a readable NPZ file (truncated or corrupt?): not a zip archive", file=path)
    try:
        with np.load(io.BytesIO(data), allow_pickle=False) as z:
            names = list(z.files)
            if "meta" not in names:
                raise UserError("not a sculpt artefact: no 'meta' entry", file=path, field="meta")
            meta_entry = z["meta"]
            arrays = {n: z[n] for n in names if n != "meta"}
    except UserError:
        raise
    # numpy reads a member's .npy header as a Python literal: a corrupt one raises what the
    # tokenizer and the parser raise
    except (zipfile.BadZipFile, EOFError, OSError, ValueError, NotImplementedError, KeyError, SyntaxError,
            tokenize.TokenError, zlib_error()) as e:
        raise UserError(f"not a readable NPZ file (truncated or corrupt?): {e.__class__.__name__}: {e}",
                        file=path) from None
    for name, a in {"meta": meta_entry, **arrays}.items():
        if not isinstance(a, np.ndarray):  # numpy hands over a member without the .npy header as bytes
            raise UserError("not a numpy array (the member has no .npy header)", file=path, field=name)
    if meta_entry.shape != () or meta_entry.dtype.kind != "U":
        raise UserError(f"expected the meta entry to be one JSON string, found a {meta_entry.dtype} array of "
                        f"shape {list(meta_entry.shape)}", file=path, field="meta")
    meta = parse_json(str(meta_entry[()]).encode("utf-8"), file=path, what="JSON in meta")
    version = check_header(meta, schema, file=path)
    validate(meta, schema, version, file=path)
    spec = load_schema(schema, version).get("x-arrays")
    if spec is not None:
        check_arrays(arrays, spec, file=path)
    return Artefact(meta=meta, arrays=arrays, path=path, sha256=hashlib.sha256(data).hexdigest())


def zlib_error():
    import zlib

    return zlib.error
