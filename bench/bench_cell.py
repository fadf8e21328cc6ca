"""cell: batched kinematics and distances of the robot cell (goals: 50 ms and 300 ms).

500 configurations of the UR5 + turntable cell (``examples/head/cell.json``) from the IK of
5 cuts x 100 tool poses around a clay sphere of radius 70 mm standing on the turntable
(icosphere, 81,920 faces, the tool's incline along the outward normal, its bottom blade
2 mm inside the surface), 140 tool samples each.

- ``kinematics``: one forward pass with Jacobians (``Cell.forward``), the TCP pose and
  Jacobian relative to the workpiece, the 140 tool samples with their (T, S, 3, nq)
  Jacobians, and the collision spheres (arm + handle) with theirs.
- ``distances``: ``Cell.distances`` with the clay: spheres vs obstacles (coal), sphere pairs
  (self), tool samples vs obstacles, spheres vs clay and tool samples vs clay
  (``sculpt.geometry.surface``: exact closest points from its numba box tree, pseudonormal sign), all
  with their q-Jacobians; cutoff 50 mm. The machine's load average is recorded at the start and
  the end: the 2 cores are shared, and timings scale with it.
- ``distances_two_meshes``: the same with target and workpiece meshes (the paper's T and W;
  W a 90 mm sphere of 20,480 faces).
- ``surface_50k``: ``SurfaceDistance.signed`` of 50,000 points within 5 mm of the 81,920-face
  sphere, and of 50,000 points uniform in a 0.16 m cube around it (per point); and, as the
  reference measured under the same load, libigl's AABB ``squared_distance`` (what
  ``sculpt.geometry.surface`` used before) on the same points in the same spatial order.

Measured 2026-12-13 on the shared 2 cores at load 2.4-2.6, three runs: distances 274, 276 and
273 ms (goal 300; bench/results/cell.json keeps the last), against 613 ms (best of three at
load 2.4) when ``sculpt.geometry.surface`` used libigl's AABB: tool samples vs clay 388 -> 120-125 ms,
spheres vs clay 106 -> 36-39 ms; the rest (coal, sphere pairs, kinematics, ~95 ms) unchanged.
Peak memory 221 -> 281 MiB (numba's compiler). The first of the three calls in each forked
child is slower (numba loads the compiled kernels from its cache), so the best is the one kept.
"""

from __future__ import annotations

import os
from pathlib import Path

import igl
import numpy as np
import trimesh

from bench._harness import measure, write_result
from sculpt.core.config import load_cell
from sculpt.robot import Cell
from sculpt.robot.ik import solve_paths
from sculpt.geometry.surface import SurfaceDistance

ROOT = Path(__file__).resolve().parent.parent
R_CLAY = 0.07


def cut_poses(n_cuts=5, per_cut=100):
    poses = []
    for k in range(n_cuts):
        lat = np.radians(-10 + 15 * k)
        lon = np.linspace(-0.6, 0.6, per_cut)
        n = np.stack([np.cos(lat) * np.cos(lon), np.cos(lat) * np.sin(lon), np.full_like(lon, np.sin(lat))], 1)
        facing = np.stack([-np.sin(lon), np.cos(lon), np.zeros_like(lon)], 1)        # along the cut
        align = np.cross(n, facing)
        P = np.tile(np.eye(4), (per_cut, 1, 1))
        P[:, :3, 0], P[:, :3, 1], P[:, :3, 2] = facing, align, n
        P[:, :3, 3] = (R_CLAY - 0.002) * n + [0.0, 0.0, R_CLAY]
        poses.append(P)
    return np.concatenate(poses), np.arange(0, n_cuts * per_cut + 1, per_cut)


def main():
    load_start = os.getloadavg()[0]
    cell = Cell.from_config(load_cell(ROOT / "examples" / "head" / "cell.json"))
    tool = next(iter(cell.tools))
    poses, offsets = cut_poses()
    q, ok, angles, bad = solve_paths(cell, poses, offsets, [tool] * (len(offsets) - 1))
    target = trimesh.creation.icosphere(subdivisions=6, radius=R_CLAY)
    target.apply_translation([0.0, 0.0, R_CLAY])
    stock = trimesh.creation.icosphere(subdivisions=5, radius=0.09)
    stock.apply_translation([0.0, 0.0, R_CLAY])
    sd_T = SurfaceDistance(target.vertices, target.faces)
    sd_W = SurfaceDistance(stock.vertices, stock.faces)
    data = cell.make_data()

    def kinematics():
        kin = cell.forward(q, data)
        cell.tool_jacobians(q, tool, kin=kin)
        X, JX = cell.tool_points(q, tool, kin=kin)
        cell.spheres(q, tool=tool, kin=kin)
        return list(JX.shape)

    def distances(clay):
        res = cell.distances(q, tool=tool, clay=clay, data=data)
        return {k: round(v, 6) for k, v in res.minimum().items()}

    def breakdown():
        """Seconds of each part of ``distances`` (one clay mesh), in the order it runs them."""
        import time

        out, t0 = {}, time.perf_counter()
        col = cell.collision
        kin = cell.forward(q, data)
        C, radii, link, JC = cell.spheres(q, tool=tool, kin=kin)
        X, JX = cell.tool_points(q, tool, kin=kin)
        out["kinematics"], t0 = time.perf_counter() - t0, time.perf_counter()
        col.obstacle_distances(C, radii, link, JC, 0.05)
        out["obstacles_coal"], t0 = time.perf_counter() - t0, time.perf_counter()
        col.sphere_pair_distances(C, radii, JC, col.self_pairs(tool), 0.05)
        out["self_pairs"], t0 = time.perf_counter() - t0, time.perf_counter()
        Xw, _ = cell.tool_points_world(q, tool, kin=kin)
        col.obstacle_fields(Xw, np.zeros(Xw.shape[1]), np.full(Xw.shape[1], cell.flange_joint), 0.05)
        out["tool_samples_vs_obstacles"], t0 = time.perf_counter() - t0, time.perf_counter()
        W = cell.world_to_workpiece(None, kin=kin)
        Wi = np.linalg.inv(W)
        Cw = np.einsum("tij,tkj->tki", Wi[:, :3, :3], C) + Wi[:, None, :3, 3]
        col.surface_distances(sd_T, Cw, JC, 0.05, radii)
        out["spheres_vs_clay"], t0 = time.perf_counter() - t0, time.perf_counter()
        col.surface_distances(sd_T, X, JX, 0.05)
        out["tool_samples_vs_clay"] = time.perf_counter() - t0
        return out

    kin = measure(kinematics, repeat=5)
    parts = measure(breakdown, repeat=3)
    dist = measure(distances, {"T": sd_T}, repeat=3)
    dist2 = measure(distances, {"T": sd_T, "W": sd_W}, repeat=3)
    rng = np.random.default_rng(0)
    u = rng.normal(size=(50000, 3))
    u /= np.linalg.norm(u, axis=1)[:, None]
    near = u * rng.uniform(R_CLAY - 0.005, R_CLAY + 0.005, (50000, 1)) + [0.0, 0.0, R_CLAY]
    cube = rng.uniform(-0.08, 0.08, (50000, 3)) + [0.0, 0.0, R_CLAY]
    s_near = measure(lambda: sd_T.signed(near)[0].shape, repeat=2)
    s_cube = measure(lambda: sd_T.signed(cube)[0].shape, repeat=2)
    s_cube_cut = measure(lambda: sd_T.signed(cube, cutoff=0.05)[0].shape, repeat=2)
    tree = igl.AABB()
    tree.init(sd_T.V, sd_T.F)
    near_sorted, cube_sorted = (np.ascontiguousarray(P[sd_T._spatial_order(P)]) for P in (near, cube))
    igl_near = measure(lambda: tree.squared_distance(sd_T.V, sd_T.F, near_sorted)[0].shape, repeat=2)
    igl_cube = measure(lambda: tree.squared_distance(sd_T.V, sd_T.F, cube_sorted)[0].shape, repeat=2)
    C, radii, _, _ = cell.spheres(q, tool=tool)
    doc = {
        "load_average_1min": os.getloadavg()[0], "load_average_1min_start": load_start,
        "configurations": int(len(q)), "tool_samples": int(cell.tools[tool].n_samples), "nq": cell.nq,
        "spheres": int(len(radii)), "ik_reached": int(ok.sum()), "ik_unreachable": len(bad),
        "turntable_deg": np.round(np.degrees(angles), 3).tolist(),
        "clay_faces": int(len(target.faces)),
        "kinematics": {"seconds": kin["seconds"], "seconds_all": kin["seconds_all"], "goal_seconds": 0.05,
                       "peak_rss_mib": kin["peak_rss_mib"], "tool_points_jacobian_shape": kin["value"]},
        "distances": {"seconds": dist["seconds"], "seconds_all": dist["seconds_all"], "goal_seconds": 0.3,
                      "peak_rss_mib": dist["peak_rss_mib"], "minimum_m": dist["value"]},
        "distances_breakdown_seconds": parts["value"],
        "distances_two_meshes": {"seconds": dist2["seconds"], "seconds_all": dist2["seconds_all"],
                                 "minimum_m": dist2["value"]},
        "surface_50k": {"near_us_per_point": 1e6 * s_near["seconds"] / 50000,
                        "cube_us_per_point": 1e6 * s_cube["seconds"] / 50000,
                        "cube_cutoff_50mm_us_per_point": 1e6 * s_cube_cut["seconds"] / 50000,
                        "libigl_aabb_near_us_per_point": 1e6 * igl_near["seconds"] / 50000,
                        "libigl_aabb_cube_us_per_point": 1e6 * igl_cube["seconds"] / 50000},
    }
    write_result("cell", doc)
    print(f"kinematics {1e3 * kin['seconds']:.1f} ms (goal 50), distances {1e3 * dist['seconds']:.1f} ms (goal 300), "
          f"two meshes {1e3 * dist2['seconds']:.1f} ms")


if __name__ == "__main__":
    main()
