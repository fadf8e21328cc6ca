"""tool-directions: 20k path points on a 100k-triangle mesh (goal: at most 2 s).

The mesh is a torus (R = 80 mm, tube r = 20 mm, 250 x 200 x 2 = 100k
triangles) whose tube curvature 1/r = 50 1/m exceeds the default threshold
(40 1/m) everywhere: the worst case, in which every point goes through the
eq. 2 neighbourhood average. The paths are 100 helices of 200 points that
wind around the tube while going around the torus.
"""

from __future__ import annotations

import os

import numpy as np

from bench._harness import measure, write_result
from sculpt.geometry.curvature import principal_curvatures
from sculpt.frames import Realign, tool_frames
from sculpt.geometry.surface import SurfaceDistance


def torus(R=0.08, r=0.02, nu=250, nv=200):
    u = np.linspace(0, 2 * np.pi, nu, endpoint=False)
    v = np.linspace(0, 2 * np.pi, nv, endpoint=False)
    U, W = np.meshgrid(u, v, indexing="ij")
    V = np.stack([(R + r * np.cos(W)) * np.cos(U), (R + r * np.cos(W)) * np.sin(U), r * np.sin(W)], -1).reshape(-1, 3)
    idx = np.arange(nu * nv).reshape(nu, nv)
    a, b = idx, np.roll(idx, -1, axis=0)
    c, d = np.roll(b, -1, axis=1), np.roll(idx, -1, axis=1)
    F = np.concatenate([np.stack([a.ravel(), b.ravel(), c.ravel()], 1),
                        np.stack([a.ravel(), c.ravel(), d.ravel()], 1)]).astype(np.int64)
    return V, F


def paths(R=0.08, r=0.02, n_paths=100, n_points=200):
    out = []
    for k in range(n_paths):
        t = np.linspace(0.0, 1.0, n_points)
        u = 2 * np.pi * k / n_paths + 0.6 * t
        w = 0.3 * k + 3.0 * t
        out.append(np.stack([(R + r * np.cos(w)) * np.cos(u), (R + r * np.cos(w)) * np.sin(u), r * np.sin(w)], 1))
    return np.concatenate(out), np.arange(n_paths + 1, dtype=np.int64) * n_points


def job(V, F, C, face, bary, off, realign):
    curv = principal_curvatures(V, F)
    fr = tool_frames(C, face, bary, off, V, F, realign=realign, curvature=curv)
    return int(fr.realigned.sum())


def frames_only(V, F, C, face, bary, off, realign, curv):
    fr = tool_frames(C, face, bary, off, V, F, realign=realign, curvature=curv)
    return int(fr.realigned.sum())


def main():
    load_before = os.getloadavg()
    V, F = torus()
    P, off = paths()
    C, face, bary, _ = SurfaceDistance(V, F).snap(P)
    realign = Realign()                      # schema defaults: 40 1/m, r_near 8 mm, blend 15 mm, cap 45 deg
    total = measure(job, V, F, C, face, bary, off, realign, repeat=5)
    curv_t = measure(principal_curvatures, V, F, repeat=3)
    curv = principal_curvatures(V, F)
    fr = tool_frames(C, face, bary, off, V, F, realign=realign, curvature=curv)
    largest_turn = float(np.degrees(np.abs(fr.realign_angle).max()))
    frames_t = measure(frames_only, V, F, C, face, bary, off, realign, curv, repeat=3)
    no_realign = measure(frames_only, V, F, C, face, bary, off, Realign(enabled=False), curv, repeat=3)
    doc = {
        "case": {"triangles": int(len(F)), "vertices": int(len(V)), "points": int(len(C)),
                 "paths": int(len(off) - 1), "realigned_points": total["value"],
                 "realign": {"threshold_per_m": realign.threshold_per_m, "r_near_m": realign.r_near,
                             "blend_m": realign.blend, "max_turn_deg": float(np.degrees(realign.max_turn))},
                 "largest_turn_deg": largest_turn},
        "goal_seconds": 2.0,
        "seconds": total["seconds"],
        "seconds_all": total["seconds_all"],
        "peak_rss_mib": total["peak_rss_mib"],
        "parts": {"principal_curvatures_s": curv_t["seconds"], "tool_frames_with_realign_s": frames_t["seconds"],
                  "tool_frames_without_realign_s": no_realign["seconds"]},
        "meets_goal": total["seconds"] <= 2.0,
        "load_average_before": list(load_before),
        "note": "2 cores shared with other jobs: compare with the load average; best of 5 runs.",
    }
    write_result("tool-directions", doc)


if __name__ == "__main__":
    main()
