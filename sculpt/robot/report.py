"""What ``sculpt cell-check`` tells about a cell: a summary dict and a picture of the rest pose."""

from __future__ import annotations

import io

import numpy as np

from .spheres import coverage_report


def probe_poses(radius: float = 0.05, height: float = 0.05) -> tuple[list[str], np.ndarray]:
    """Test TCP poses (5, 4, 4) in the workpiece frame on a clay block of the given radius and
    height: one on top (incline +z), four on its sides (incline outwards, cutting downwards)."""
    names, poses = ["top"], []
    T = np.eye(4)
    T[:3, 3] = [0.0, 0.0, height]
    poses.append(T)
    for k, name in enumerate(["+x", "+y", "-x", "-y"]):
        a = 0.5 * np.pi * k
        n = np.array([np.cos(a), np.sin(a), 0.0])            # incline: outward normal
        facing = np.array([0.0, 0.0, -1.0])                   # cut downwards
        align = np.cross(n, facing)
        T = np.eye(4)
        T[:3, :3] = np.stack([facing, align, n], axis=1)
        T[:3, 3] = radius * n + [0.0, 0.0, 0.5 * height]
        names.append(name)
        poses.append(T)
    return names, np.array(poses)


def describe(cell) -> dict:
    """Everything cell-check prints, as plain data."""
    col = cell.collision
    links = []
    for j in sorted(col.link_spheres):
        S = col.link_spheres[j]
        entry = {"link": cell.link_names[j], "spheres": int(len(S)),
                 "radius_m": [float(S[:, 3].min()), float(S[:, 3].max())]}
        if col.fitted and col.primitives.get(j):
            entry.update(coverage_report(col.primitives[j], S))
        links.append(entry)
    tools = []
    for name, tool in cell.tools.items():
        _, radii, _ = col.sphere_set(name)
        names, poses = probe_poses()
        probes = {}
        for pname, P in zip(names, poses):
            rp = cell.ik(name, P[None])
            probes[pname] = {"reached": bool(rp.ok.all()), "margin_m": float(rp.margin),
                             "turntable_deg": None if rp.turntable is None else float(np.degrees(rp.turntable))}
        tools.append({"name": name, "profile": tool.profile, "width_m": tool.width, "depth_m": tool.depth,
                      "handle_length_m": tool.handle_length, "samples": tool.n_samples,
                      "handle_spheres": int(len(radii) - sum(len(s) for s in col.link_spheres.values())),
                      "probes": probes})
    rest = cell.distances(cell.rest_q[None], tool=next(iter(cell.tools)))
    mins = rest.minimum()
    return {
        "robot": {"urdf": str(cell.urdf_path), "flange": cell.flange_name, "reach_m": cell.arm_reach,
                  "base_pose": np.round(cell.base_pose, 12).tolist()},
        "joints": [{"name": n, "lower_deg": float(np.degrees(lo)), "upper_deg": float(np.degrees(hi)),
                    "speed_deg_s": float(np.degrees(v)), "accel_rad_s2": float(a), "rest_deg": float(np.degrees(r))}
                   for n, lo, hi, v, a, r in zip(cell.joint_names, cell.lower, cell.upper, cell.velocity_limit,
                                                 cell.acceleration_limit, cell.rest_q)],
        "turntable": None if not cell.has_turntable else {
            "step_deg": float(np.degrees(cell.turntable_step)), "pose": np.round(cell.turntable_pose, 12).tolist()},
        "workpiece_distance_m": cell.workpiece_distance(),
        "spheres": links, "spheres_fitted": col.fitted,
        "self_pairs": int(len(col.self_pairs(next(iter(cell.tools))))),
        "rest_touching_links": [[cell.link_names[a], cell.link_names[b]] for a, b in col.rest_touching],
        "obstacles": [{"name": o.name, "kind": o.kind, "size_m": o.size.tolist(),
                       "excluded_links": [cell.link_names[j] for j in o.exclude_links]} for o in col.obstacles],
        "rest_clearance_m": mins,
        "tools": tools,
        "control_period_s": cell.control_period,
    }


def _sphere_mesh(c, r, n=10):
    u, v = np.meshgrid(np.linspace(0, 2 * np.pi, n), np.linspace(0, np.pi, n // 2 + 1))
    return (c[0] + r * np.cos(u) * np.sin(v), c[1] + r * np.sin(u) * np.sin(v), c[2] + r * np.cos(v))


def render_png(cell, q=None, dpi: int = 110) -> bytes:
    """PNG bytes of the robot at q (default: rest) with its collision spheres, the tool's handle,
    the obstacles, the turntable and the workpiece frame (matplotlib, Agg)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    q = cell.rest_q if q is None else np.asarray(q, float)
    tool = next(iter(cell.tools))
    kin = cell.forward(q[None])
    C, radii, link, _ = cell.spheres(q[None], tool=tool, kin=kin)
    fig = plt.figure(figsize=(7, 6))
    ax = fig.add_subplot(111, projection="3d")
    colours = plt.get_cmap("tab10")
    for k in range(len(radii)):
        X, Y, Z = _sphere_mesh(C[0, k], radii[k])
        ax.plot_surface(X, Y, Z, color=colours(int(link[k]) % 10), alpha=0.35, linewidth=0)
    arm = [j for j in range(1, cell.model.njoints) if j != cell.turntable_joint]
    chain = np.array([kin.oMi[0, j][:3, 3] for j in arm] +
                     [(kin.oMi[0, cell.flange_joint] @ cell.flange_placement)[:3, 3]])
    ax.plot(chain[:, 0], chain[:, 1], chain[:, 2], "k-o", ms=3, lw=1.5)
    X = cell.tool_points(q[None], tool)[0][0]
    W = cell.world_to_workpiece(q[None], kin=kin)[0]
    Xw = X @ W[:3, :3].T + W[:3, 3]
    ax.plot(Xw[:, 0], Xw[:, 1], Xw[:, 2], "r-", lw=2)
    for k, c in enumerate("rgb"):
        e = W[:3, 3] + 0.08 * W[:3, k]
        ax.plot(*np.stack([W[:3, 3], e], 1), c + "-", lw=2)
    for ob in cell.collision.obstacles:
        _draw_obstacle(ax, ob)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")
    ax.set_title(f"{cell.config['name']}: rest pose, {len(radii)} collision spheres")
    pts = np.concatenate([chain, Xw, W[None, :3, 3]])
    lo, hi = pts.min(0) - 0.15, pts.max(0) + 0.15
    span = (hi - lo).max() / 2
    mid = (hi + lo) / 2
    ax.set_xlim(mid[0] - span, mid[0] + span)
    ax.set_ylim(mid[1] - span, mid[1] + span)
    ax.set_zlim(max(mid[2] - span, -0.1), max(mid[2] - span, -0.1) + 2 * span)
    ax.view_init(elev=22, azim=-60)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi, metadata={"Software": None})
    plt.close(fig)
    return buf.getvalue()


def _draw_obstacle(ax, ob):
    R, o = ob.pose[:3, :3], ob.pose[:3, 3]
    if ob.kind == "box":
        h = 0.5 * ob.size
        corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * h
        P = corners @ R.T + o
        for a in range(8):
            for b in range(a + 1, 8):
                if np.sum(corners[a] != corners[b]) == 1:
                    ax.plot(*np.stack([P[a], P[b]], 1), color="0.5", lw=0.8)
    elif ob.kind == "cylinder":
        t = np.linspace(0, 2 * np.pi, 40)
        for z in (-0.5 * ob.size[1], 0.5 * ob.size[1]):
            ring = np.stack([ob.size[0] * np.cos(t), ob.size[0] * np.sin(t), np.full_like(t, z)], 1) @ R.T + o
            ax.plot(ring[:, 0], ring[:, 1], ring[:, 2], color="saddlebrown" if ob.name == "turntable" else "0.5",
                    lw=1.0)
    else:
        X, Y, Z = _sphere_mesh(o, ob.size[0], 16)
        ax.plot_wireframe(X, Y, Z, color="0.5", lw=0.5)
