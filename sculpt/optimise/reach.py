"""Cut points no configuration of the cell can reach clear, found before any IK.

The wire loop cuts with its handle along the outward normal (tilted by at most the seed's
``seed_tilt_deg``). On an undercut near the turntable (the underside of the bunny's chest, the
lower side of a Moebius ring) the handle and the wrist behind it then point into the table:
no arm configuration, turntable angle or tilt the optimiser could reach makes that clear, and a
patch holding such points stayed infeasible by 7 cm however long it ran.

What moves rigidly with the TCP is known without the arm's joints: the handle, the last link
(its spheres in the flange joint's frame) and, since the last joint turns about the flange's own
axis, the part of the link before it that lies on that axis (each of its spheres whose centre is
a distance rho < r from the axis holds, whatever the joint's angle, a ball of radius r - rho about
the axis point nearest it). If those spheres meet an obstacle or the workpiece at every turntable
angle (45 degree steps) and every seed tilt, so will the whole robot: the point is unreachable
and :func:`reachable_runs` drops it, splitting its path where it lay. The test is a necessary
condition for a clear pose, never a sufficient one: the optimiser still decides the rest.
"""

from __future__ import annotations

import numpy as np

from ..robot.model import inverse_transform
from .geometry import primitive_distance
from .structure import tilt_rotations


def tcp_body(cell, tool) -> tuple[np.ndarray, np.ndarray]:
    """Spheres fixed to the TCP of ``tool``: centres (K, 3) in the tool frame (m), radii (K,)."""
    Pi = inverse_transform(cell.tool_joint_placement[tool.name])
    parts = [tool.handle_spheres()]
    S = cell.collision.link_spheres.get(cell.flange_joint)
    if S is not None:
        parts.append(np.hstack([S[:, :3] @ Pi[:3, :3].T + Pi[:3, 3], S[:, 3:]]))
    parent = int(cell.model.parents[cell.flange_joint])
    S = cell.collision.link_spheres.get(parent)
    if S is not None and parent > 0:
        # the parent link's spheres in the flange joint's frame at that joint's zero angle; the
        # joint turns them about its axis, the flange joint's local z
        M = np.asarray(cell.model.jointPlacements[cell.flange_joint].inverse().homogeneous)
        c = S[:, :3] @ M[:3, :3].T + M[:3, 3]
        rho = np.hypot(c[:, 0], c[:, 1])
        keep = rho < S[:, 3]
        axial = np.column_stack([np.zeros(keep.sum()), np.zeros(keep.sum()), c[keep, 2]])
        parts.append(np.hstack([axial @ Pi[:3, :3].T + Pi[:3, 3], (S[keep, 3] - rho[keep])[:, None]]))
    B = np.vstack(parts)
    return B[:, :3], B[:, 3]


def body_clearance(cell, tool, clay, position: np.ndarray, rotation: np.ndarray, tilt_deg) -> np.ndarray:
    """Best clearance (m) over turntable angles and tilts of the TCP body (:func:`tcp_body`) at
    TCP poses (position (n, 3), rotation (n, 3, 3), workpiece frame): (n,), the least distance of
    its spheres to the obstacles and the workpiece W for the best angle and tilt."""
    n = len(position)
    centres, radii = tcp_body(cell, tool)
    K = len(radii)
    obstacles = [ob for ob in cell.collision.obstacles if cell.flange_joint not in ob.exclude_links]
    if cell.has_turntable:
        lo, hi = cell.lower[-1], cell.upper[-1]
        angles = [a for a in np.arange(8) * (np.pi / 4) if lo <= a <= hi] or [float(np.clip(0.0, lo, hi))]
    else:
        angles = [0.0]
    best = np.full(n, -np.inf)
    for Rt in tilt_rotations(tilt_deg):
        X = np.einsum("nij,kj->nki", rotation @ Rt, centres) + position[:, None]       # (n, K, 3)
        dW = (clay.query(X.reshape(-1, 3), 0.01)[1] if clay is not None else np.full(n * K, np.inf))
        clear_w = (dW - np.tile(radii, n)).reshape(n, K).min(axis=1)
        for a in angles:
            if not obstacles:
                best = np.maximum(best, clear_w)
                continue
            q = np.zeros((1, cell.nq))
            q[0, -1] = a
            W = cell.world_to_workpiece(q)[0]
            Xw = X.reshape(-1, 3) @ W[:3, :3].T + W[:3, 3]
            D = primitive_distance(obstacles, Xw)[0].min(axis=1) - np.tile(radii, n)
            best = np.maximum(best, np.minimum(clear_w, D.reshape(n, K).min(axis=1)))
    return best


def reachable_runs(paths: list, ok: list, min_points: int = 2) -> tuple[list, list]:
    """Split each path (path index, position (n, 3), rotation (n, 3, 3)) at the points where ``ok``
    (per path, (n,) bool) is False. Returns the runs of at least ``min_points`` reachable points,
    in order, as paths, the dropped points as (path index, first, end) index ranges, and where
    each run starts in its path (list of int)."""
    out, dropped, run_starts = [], [], []
    for (k, P, R), good in zip(paths, ok):
        good = np.asarray(good, bool)
        edges = np.flatnonzero(np.diff(np.concatenate([[0], good.view(np.int8), [0]])))
        starts, ends = edges[::2], edges[1::2]
        keep = [(a, b) for a, b in zip(starts, ends) if b - a >= min_points]
        for a, b in keep:
            out.append((k, P[a:b], R[a:b]))
            run_starts.append(int(a))
        kept = np.zeros(len(good), bool)
        for a, b in keep:
            kept[a:b] = True
        edges = np.flatnonzero(np.diff(np.concatenate([[0], (~kept).view(np.int8), [0]])))
        dropped += [(int(k), int(a), int(b)) for a, b in zip(edges[::2], edges[1::2])]
    return out, dropped, run_starts
