"""Clearance queries every stage asks of the robot: the least distance of the robot's spheres
(the tool's handle included) to the obstacles, to each other and to the clay, per configuration."""

from __future__ import annotations

import numpy as np

from ..geometry.clay import Clay
from .collision import CLEARANCE_CUTOFF_M, self_clearances
from .model import inverse_transform
from .primitives import primitive_distance


def _wire_points(tool, n: int) -> np.ndarray:
    """(n, 3) points evenly spaced along the wire centre line (tool frame): :meth:`Tool.wire_points`."""
    return tool.wire_points(n)


def sphere_clearance_arrays(cell, tool, clay: Clay | None, q: np.ndarray, cutoff: float = CLEARANCE_CUTOFF_M,
                            against: str = "workpiece", floor: float | None = None) -> dict:
    """Per class (``obstacles``, ``self`` and, with a ``clay``, ``workpiece`` (the current
    workpiece W, ``against="workpiece"``) or ``target`` (the target T itself)): the least clearance
    (m) of the robot's spheres (handle included) at each configuration of q (N, nq), (N,); self
    collision on the links' primitives where their spheres are near (:func:`..robot.collision.
    self_clearances`). Distances beyond ``cutoff`` from the clay, the obstacles or between links
    are not resolved (reported as at least the cutoff).
    With a ``floor`` (m), a class is measured only at the configurations whose classes before it
    (in that order) are all at least ``floor``, and is -inf at the others: for tests that only
    ask whether a configuration is that clear."""
    kin = cell.forward(q, jacobians=False)
    C, radii, link = cell.sphere_centres(None, tool, kin=kin)
    N, K = C.shape[:2]
    out = {}
    live = np.arange(N)

    def put(name, values):
        nonlocal live
        full = np.full(N, -np.inf)
        full[live] = values
        out[name] = full
        if floor is not None:
            live = live[values >= floor]

    if cell.collision.obstacles:
        # past the cutoff (with the largest sphere's radius) a lower bound, as for the clay
        D, _ = primitive_distance(cell.collision.obstacles, C[live].reshape(-1, 3), cutoff + radii.max(),
                                  gradient=False)
        n = len(live)
        D = D - np.tile(radii, n)[:, None]
        for o, ob in enumerate(cell.collision.obstacles):
            if ob.exclude_links:
                D[np.isin(np.tile(link, n), ob.exclude_links), o] = np.inf
        put("obstacles", D.min(axis=1).reshape(n, K).min(axis=1))
    pairs = cell.collision.self_pairs(tool)
    if len(pairs):
        put("self", self_clearances(cell.collision, kin.oMi[live], C[live], radii, link, pairs,
                                    cell.collision.sphere_primitives(tool), cutoff, least=True)[2]
            if len(live) else np.zeros(0))
    if clay is not None:
        W = cell.world_to_workpiece(None, kin=kin)[live]
        n = len(live)
        if n:
            Wi = np.linalg.inv(W)
            Cw = np.matmul(C[live], Wi[:, :3, :3].transpose(0, 2, 1)) + Wi[:, None, :3, 3]
            dT, dW, _, _, _ = clay.query(Cw.reshape(-1, 3), cutoff + radii.max())
            put(against, ((dW if against == "workpiece" else dT) - np.tile(radii, n)).reshape(n, K).min(axis=1))
        else:
            put(against, np.zeros(0))
    return out


def sphere_clearances(cell, tool, clay: Clay | None, q: np.ndarray, cutoff: float = CLEARANCE_CUTOFF_M,
                      against: str = "workpiece") -> dict:
    """Least clearance (m) of the robot's spheres (handle included) over the configurations
    q (N, nq), per class of :func:`sphere_clearance_arrays`: (least, index of the configuration)."""
    return {k: (float(v.min()), int(np.argmin(v)))
            for k, v in sphere_clearance_arrays(cell, tool, clay, q, cutoff, against).items()}


def sphere_clearance(cell, tool, clay: Clay, q: np.ndarray, cutoff: float = CLEARANCE_CUTOFF_M) -> float:
    """Least clearance (m) of the robot's spheres (handle included) to the obstacles, the workpiece
    and each other over the configurations q (N, nq): the seed's branch choice uses it."""
    return min(v for v, _ in sphere_clearances(cell, tool, clay, q, cutoff).values())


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
