"""Shared test fixtures: small analytic meshes and a way to run the CLI in-process."""

from __future__ import annotations

import json
from pathlib import Path

import stages  # noqa: F401  (first: it pins OpenBLAS's threads before numpy loads it, as the command does)

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent
SHARED_DATA = ROOT.parent / "shared" / "data"


def grid_square(n: int = 20, size: float = 0.1):
    """Flat square [0, size]^2 at z = 0 split into 2 n^2 triangles: (V, 3), (F, 3)."""
    from sculpt.geometry.mesh import height_field_mesh

    xs = np.linspace(0.0, size, n + 1)
    X, Y = np.meshgrid(xs, xs, indexing="xy")
    return height_field_mesh(X, Y, np.zeros_like(X))


@pytest.fixture
def run_cli(capsys):
    """Run ``sculpt`` in-process: returns (exit code, stdout, stderr)."""
    from stages.cli import main

    def _run(*argv):
        rc = main([str(a) for a in argv])
        out = capsys.readouterr()
        return rc, out.out, out.err

    return _run


def write_json(path: Path, doc) -> Path:
    path.write_text(json.dumps(doc, indent=2))
    return path


def decomposed_box(d: Path, extents_mm) -> Path:
    """A box of ``extents_mm`` (x, y, z) standing on the workpiece origin, decomposed into one
    patch by the real stage: writes box.off, design.json and patches.npz in ``d``; returns ``d``."""
    import trimesh

    from stages.cli import main

    m = trimesh.creation.box(extents=list(extents_mm)).subdivide().subdivide()
    m.export(d / "box.off")
    write_json(d / "design.json", {"schema": "sculpt.design", "version": 1, "mesh": "box.off", "units": "mm",
                                   "fit_size": max(extents_mm)})
    assert main(["decompose", "-q", "--design", str(d / "design.json"), "-o", str(d / "patches.npz")]) == 0
    return d
