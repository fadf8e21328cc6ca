"""Benchmark of the material-removal simulation (issue 8).

A sphere 150 mm across (80k triangles), six patches of latitude bands, about
400 tool poses per patch along latitude circles (bottom blade on the target,
facing along the path, incline along the normal), voxel 0.5 mm, stock 5 mm.
Measures what the stage computes (sculpt.simulate.carve: stock, sweep,
marching cubes, fidelity; then the PLY bytes), not the preview picture;
goal <= 15 s and <= 2 GiB. ``cpu_s`` is the child's CPU time: the machine is
shared, so wall time depends on the load (``load_average`` is recorded).
"""

from __future__ import annotations

import os
import time

import numpy as np
import trimesh

from bench._harness import measure, write_result
from sculpt.simulate.simulation import DEFAULTS, carve
from sculpt.geometry.mesh_out import encode_ply
from sculpt.robot.tool import Tool

RADIUS = 0.075
PATCHES = 6
POSES_PER_PATCH = 400
PATH_SPACING = 0.008
SETTINGS = {**DEFAULTS, "voxel_mm": 0.5, "stock_mm": 5.0}


def latitude_poses(radius, lat_lo, lat_hi, n_poses, spacing):
    """Poses along latitude circles between two latitudes (rad), about n_poses in all."""
    lats = np.arange(lat_lo + 0.5 * spacing / radius, lat_hi, spacing / radius)
    lengths = 2 * np.pi * radius * np.cos(lats)
    per = np.maximum(8, np.round(n_poses * lengths / lengths.sum())).astype(int)
    poses, breaks = [], []
    for lat, n in zip(lats, per):
        lon = np.linspace(0.0, 2 * np.pi, n)
        n_out = np.stack([np.cos(lat) * np.cos(lon), np.cos(lat) * np.sin(lon), np.full(n, np.sin(lat))], 1)
        tangent = np.stack([-np.sin(lon), np.cos(lon), np.zeros(n)], 1)
        T = np.zeros((n, 4, 4))
        T[:, :3, 0] = tangent
        T[:, :3, 2] = n_out
        T[:, :3, 1] = np.cross(n_out, tangent)
        T[:, :3, 3] = radius * n_out
        T[:, 3, 3] = 1.0
        poses.append(T)
        b = np.zeros(n, bool)
        b[0] = True
        breaks.append(b)
    return np.concatenate(poses), np.concatenate(breaks)


def run(V, F, poses, breaks, face_label, names):
    """The stage's work on arrays (sculpt.simulate.carve, then the PLY bytes); returns figures."""
    c0 = time.process_time()
    tool = Tool.from_config({"name": "rect-10"})
    sim = carve(V, F, face_label, names, poses, breaks, np.zeros(len(poses), np.int64), [tool], SETTINGS)
    ply = encode_ply(sim.V, sim.F)
    o = sim.figures["overall"]
    return {"cpu_s": time.process_time() - c0, "band_voxels": sim.grid.n_voxels, "bricks": sim.grid.n_bricks,
            "substeps": int(len(sim.result.removed)), "substeps_cutting": int((sim.result.removed > 0).sum()),
            "carved_faces": int(len(sim.F)), "ply_bytes": len(ply), "within_fraction": o["within_fraction"],
            "leftover_mean_mm": o["leftover_mean_mm"], "gouge_max_mm": o["gouge_max_mm"],
            "untouched_fraction": o["untouched_fraction"], "seam_events": o["seam_events"]}


def main():
    m = trimesh.creation.icosphere(subdivisions=6, radius=RADIUS)
    V, F = np.asarray(m.vertices), np.asarray(m.faces, dtype=np.int64)
    edges = np.linspace(-np.pi / 2, np.pi / 2, PATCHES + 1)
    lat_face = np.arcsin(np.clip(V[F].mean(axis=1)[:, 2] / RADIUS, -1, 1))
    face_label = np.clip(np.searchsorted(edges, lat_face) - 1, 0, PATCHES - 1).astype(np.int64)
    poses, breaks = [], []
    for k in range(PATCHES):
        p, b = latitude_poses(RADIUS, edges[k], edges[k + 1], POSES_PER_PATCH, PATH_SPACING)
        poses.append(p)
        breaks.append(b)
    poses, breaks = np.concatenate(poses), np.concatenate(breaks)
    names = [f"band-{k}" for k in range(PATCHES)]
    r = measure(run, V, F, poses, breaks, face_label, names)
    write_result("simulate", {
        "model": f"icosphere {2 * RADIUS * 1e3:.0f} mm across, {len(F)} faces, {PATCHES} patches",
        "poses": int(len(poses)), "poses_per_patch": POSES_PER_PATCH, "voxel_mm": 0.5, "stock_mm": 5.0,
        "seconds": r["seconds"], "peak_rss_mib": r["peak_rss_mib"],
        "goal": {"seconds": 15.0, "peak_rss_mib": 2048.0},
        "meets_goal": bool(r["seconds"] <= 15.0 and r["peak_rss_mib"] <= 2048.0),
        "load_average": os.getloadavg()[0],
        **r["value"],
    })


if __name__ == "__main__":
    main()
