"""Benchmark of ``sculpt decompose`` on a head of about 100k triangles.

The example head (2918 triangles) is split with trimesh's
``subdivide_to_size`` until no edge is longer than 0.29 of its mean edge
length (about 100k triangles, same shape), written as PLY, and decomposed by
the example's six strokes with the paper's 15 overlap rings. Measured in a
forked child: the whole stage (``sculpt decompose`` in-process: read mesh and
design, decompose, write patches.npz; wall and CPU seconds) and the library
call alone, with the heat method (the default) and with Dijkstra. The load
average is recorded because the machine is shared: wall time on a busy
machine is longer than the CPU time. Goal (issue 2): at most 3 s and 1 GiB.
"""

from __future__ import annotations

import json
import tempfile
from pathlib import Path

import numpy as np

from bench._harness import measure, write_result

ROOT = Path(__file__).resolve().parent.parent
EXAMPLE = ROOT / "examples" / "head"


def build_inputs(folder: Path, geodesic: str = "heat", rings: int = 15) -> tuple[Path, int]:
    import trimesh

    from sculpt.geometry.mesh import load_mesh, mean_edge_length

    V, F = load_mesh(EXAMPLE / "head.off")
    V2, F2 = trimesh.remesh.subdivide_to_size(V, F, max_edge=0.29 * mean_edge_length(V, F))
    mesh = folder / "head-100k.ply"
    if not mesh.exists():
        trimesh.Trimesh(V2, F2, process=False).export(mesh)
    design = json.loads((EXAMPLE / "design.json").read_text())
    design.update(mesh=mesh.name, overlap_rings=rings, geodesic=geodesic)
    path = folder / f"design-{geodesic}.json"
    path.write_text(json.dumps(design))
    return path, len(F2)


def run_stage(design: Path, out: Path) -> dict:
    """The stage in-process; returns its exit code and the CPU seconds it used (robust to a busy machine)."""
    import time

    from stages.cli import main

    c0 = time.process_time()
    rc = main(["decompose", "-q", "--design", str(design), "-o", str(out)])
    return {"exit_code": rc, "cpu_seconds": time.process_time() - c0}


def run_library(design_path: Path) -> dict:
    from sculpt.core.config import design_mesh_path, load_design
    from sculpt.decompose import decompose
    from sculpt.geometry.mesh import load_mesh

    design = load_design(design_path)
    V, F = load_mesh(design_mesh_path(design))
    import time

    t0 = time.perf_counter()
    r = decompose(V, F, design)
    return {"decompose_seconds": time.perf_counter() - t0, "patches": len(r.patch_names),
            "disks": int(r.patch_is_disk.sum()), "faces": int(len(r.faces)),
            "overlap_rings": r.patch_rings.tolist()}


def main() -> None:
    import os

    doc = {"goal": {"seconds": 3.0, "peak_rss_mib": 1024.0}, "runs": {},
           "load_average_before": list(os.getloadavg())}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        for method in ("heat", "dijkstra"):
            design, n_faces = build_inputs(tmp, method)
            stage = measure(run_stage, design, tmp / f"patches-{method}.npz", repeat=2)
            lib = measure(run_library, design, repeat=1)
            doc["runs"][method] = {
                "stage_seconds": stage["seconds"], "stage_seconds_all": stage["seconds_all"],
                "stage_peak_rss_mib": stage["peak_rss_mib"], "exit_code": stage["value"]["exit_code"],
                "stage_cpu_seconds": stage["value"]["cpu_seconds"],
                "decompose_seconds": lib["value"]["decompose_seconds"],
                "result": {k: v for k, v in lib["value"].items() if k != "decompose_seconds"},
            }
        doc["mesh"] = {"source": "examples/head/head.off subdivided (trimesh subdivide_to_size, 0.29 mean edge)",
                       "triangles": n_faces}
    doc["load_average_after"] = list(os.getloadavg())
    heat = doc["runs"]["heat"]
    doc["meets_goal"] = bool(heat["stage_seconds"] <= 3.0 and heat["stage_peak_rss_mib"] <= 1024.0)
    write_result("decompose", doc)
    print(json.dumps({m: {k: r[k] for k in ("stage_seconds", "stage_cpu_seconds", "stage_peak_rss_mib",
                                            "decompose_seconds")}
                      for m, r in doc["runs"].items()}, indent=1))


if __name__ == "__main__":
    np.seterr(all="ignore")
    main()
