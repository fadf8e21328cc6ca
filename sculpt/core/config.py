"""The user's two input files, design.json and cell.json, with their defaults.

Defaults live in one place, the JSON Schemas (``schemas/design.v1.schema.json``,
``schemas/cell.v1.schema.json``); this module fills them in so that every
stage sees the same complete settings and can record them in ``params``.
"""

from __future__ import annotations

import copy
from pathlib import Path

import numpy as np

from .artefacts import fill_defaults, load_json_sha, load_schema
from .errors import UserError

DESIGN = "sculpt.design"
CELL = "sculpt.cell"


def load_design(path) -> dict:
    """Load and validate design.json, defaults filled in.

    The returned dict has extra keys ``_dir`` (the design file's folder,
    against which ``mesh`` is resolved) and ``_sha256`` (of the bytes loaded);
    they are never written to an artefact.
    """
    doc, sha = load_json_sha(path, DESIGN, defaults=True)
    doc["_dir"] = str(Path(path).resolve().parent)
    doc["_sha256"] = sha
    return doc


def design_mesh_path(design: dict) -> Path:
    return Path(design["_dir"]) / design["mesh"]


def public(doc: dict) -> dict:
    """A settings dict without the loader's private keys, for ``params``."""
    return {k: v for k, v in doc.items() if not k.startswith("_")}


def patch_settings(design: dict, name: str) -> dict:
    """Settings of patch ``name``: schema defaults, then ``patches['*']``, then ``patches[name]``.

    Merging is per field, and one level deeper for ``realign``; ``style`` and
    ``distribution`` are replaced whole (their fields depend on their kind).
    """
    root = load_schema(DESIGN, 1)
    out = fill_defaults({}, root["$defs"]["patch"], root)
    for key in ("*", name):
        over = design.get("patches", {}).get(key)
        if not over:
            continue
        for k, v in over.items():
            if k == "realign" and isinstance(v, dict):
                out[k] = {**out.get(k, {}), **copy.deepcopy(v)}
            else:
                out[k] = copy.deepcopy(v)
    out = fill_defaults(out, root["$defs"]["patch"], root)
    if "tool" not in out and design.get("tool"):
        out["tool"] = design["tool"]
    return out


def load_cell(path) -> dict:
    """Load and validate cell.json, defaults filled in (``_dir``, ``_sha256`` as for designs)."""
    doc, sha = load_json_sha(path, CELL, defaults=True)
    names = [t["name"] for t in doc["tools"]]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise UserError(f"tool names must be unique, found {dup[0]!r} twice", file=path, field="tools")
    doc["_dir"] = str(Path(path).resolve().parent)
    doc["_path"] = str(Path(path))
    doc["_sha256"] = sha
    return doc


def rpy_matrix(rpy_rad) -> np.ndarray:
    """Rotation Rz(yaw) @ Ry(pitch) @ Rx(roll), shape (3, 3)."""
    r, p, y = rpy_rad
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    return np.array([
        [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
        [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
        [-sp, cp * sr, cp * cr],
    ])


def pose_matrix(pose: dict | None) -> np.ndarray:
    """4x4 homogeneous transform of a cell.json pose ``{xyz_m, rpy_deg}``."""
    pose = pose or {}
    T = np.eye(4)
    T[:3, :3] = rpy_matrix(np.radians(pose.get("rpy_deg", [0.0, 0.0, 0.0])))
    T[:3, 3] = pose.get("xyz_m", [0.0, 0.0, 0.0])
    return T


def find_tool(cell: dict, name: str | None, file=None) -> dict:
    """The tool named ``name`` in cell.json (the first tool when ``name`` is None)."""
    if name is None:
        return cell["tools"][0]
    for t in cell["tools"]:
        if t["name"] == name:
            return t
    raise UserError(
        f"unknown tool {name!r}: cell.json defines {', '.join(t['name'] for t in cell['tools'])}",
        file=file, field="tool")
