"""Collision model of the cell: spheres on the robot, coal shapes for obstacles, clay distances
(Section 5, "Physical limits").

Robot
    Spheres on each link (:mod:`sculpt.robot.spheres`: given in cell.json or fitted to the
    link's URDF collision geometry).
Tool
    The handle's spheres (``Tool.handle_spheres``) ride on the flange link.
Obstacles
    The table and the other cell.json ``obstacles``, the robot base (the URDF
    root link's collision geometry) and the turntable body (a cylinder below
    its top), each a coal shape fixed in the world.

Distances (all signed, NEGATIVE = penetration, metres)
    - sphere vs obstacle: ``coal.distance`` on (obstacle shape, sphere) pairs
      that survive a bounding-sphere cull (pairs farther than ``cutoff``
      return their lower bound ``|c - o| - R - r`` instead, with its exact
      gradient, so penalties of eq. (5) with a margin below ``cutoff`` see the
      same value either way);
    - sphere vs sphere (self collision): analytic ``|ci - cj| - ri - rj``,
      vectorised, over link pairs that are not adjacent in the chain and do
      not already overlap in the rest pose (parts that touch by design);
      Jacobians only for the entries nearer than ``cutoff`` (sparse). The
      spheres find the candidates; where both are on arm links with fitted
      spheres, ``coal.distance`` between the two links' primitives measures
      them (:func:`self_clearances`): a chain of spheres along a short
      cylinder overhangs its end caps by up to 0.85 of its radius;
    - spheres and tool samples vs clay meshes: :class:`sculpt.geometry.surface.SurfaceDistance`
      (libigl AABB, pseudonormal sign), only for points inside the mesh's
      bounding box grown by ``cutoff``.
Every distance comes with its Jacobian with respect to q (the turntable column
included for clay distances: the clay turns).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..core.config import pose_matrix
from ..core.errors import UserError
from .sphere_pairs import near_sphere_pairs
from .spheres import fit_spheres, primitive_shape, urdf_primitives

#: m: clearance queries skip the exact measurement of pairs whose cheap lower bound exceeds this
#: unless told otherwise (well beyond the millimetre margins of cell.json)
CLEARANCE_CUTOFF_M = 0.05
#: m: an obstacle nearer than this to the robot base (the table it stands on) is not checked against
#: the links that turn on the base, which cannot avoid it
BASE_CONTACT_M = 5e-3
#: turns of the last arm joint over a full turn at which a tool's handle is checked against the
#: flange's links (:meth:`CollisionModel._check_tools_fit`)
TOOL_FIT_TURNS = 12


def self_clearances(model, oMi: np.ndarray, C: np.ndarray, radii: np.ndarray, link: np.ndarray,
                    pairs: np.ndarray, prim: np.ndarray, below: float, least: bool = False):
    """Self-collision clearances (m) closer than ``below`` at each configuration.

    C (T, K, 3) sphere centres (world), radii (K,), link (K,) joint of each, pairs (P, 2) the
    sphere pairs checked, prim (K,) the link primitive each sphere covers where coal measures
    it, else -1 (:meth:`CollisionModel.sphere_primitives`), oMi (T, njoints, 4, 4) the joint
    placements.

    The spheres cover the primitives, so a pair of spheres is never closer than theirs: the
    spheres closer than ``below`` (:func:`near_sphere_pairs`) give the candidates, and each
    configuration's candidates are measured once per primitive pair (:meth:`CollisionModel.
    link_distances`). A chain of spheres along a short cylinder overhangs its end caps by up to
    0.85 of its radius: at wrist 1 = pi/2 the UR5's fitted spheres of wrist 2 and the forearm
    overlap by 1.8 mm at every wrist 2 angle where the cylinders are 8 mm apart, a wall no path
    of wrist 1 could cross if the spheres were the geometry.

    Returns spheres (t, p, gap) of the pairs nearer than ``below`` kept as spheres (handle and
    given spheres), links (t, la, lb, d, pa, pb, n) of the primitive pairs nearer than ``below``
    (:meth:`CollisionModel.link_distances`), and with ``least`` the least clearance of each
    configuration (T,) (a configuration with a candidate gets at most ``below``: its other
    pairs are at least that far), else None.
    """
    t_, p_, gap, low = near_sphere_pairs(C, radii, pairs, below, least=least)
    a, b = pairs[p_, 0], pairs[p_, 1]
    cand = (prim[a] >= 0) & (prim[b] >= 0)
    keep = ~cand
    # one measurement per configuration and primitive pair (many sphere pairs share one), in
    # (t, a, b) order: a key of five small integers packed in one int64
    nl, npr = int(link.max()) + 1, max(int(prim.max()) + 1, 1)
    cols = [t_[cand], link[a][cand], prim[a][cand], link[b][cand], prim[b][cand]]
    key = np.unique(((((cols[0] * nl + cols[1]) * npr + cols[2]) * nl + cols[3]) * npr + cols[4]))
    key, ib = np.divmod(key, npr)
    key, lb = np.divmod(key, nl)
    key, ia = np.divmod(key, npr)
    tl, la = np.divmod(key, nl)
    d, pa, pb, n = model.link_distances(oMi, tl, la, ia, lb, ib)
    near = d < below
    spheres = (t_[keep], p_[keep], gap[keep])
    links = (tl[near], la[near], lb[near], d[near], pa[near], pb[near], n[near])
    if least:
        low = low.copy()
        has = np.unique(t_)
        low[has] = below
        np.minimum.at(low, t_[keep], gap[keep])
        np.minimum.at(low, tl, d)
    return spheres, links, (low if least else None)


def _coal_shape(kind: str, size, name: str, file=None):
    import coal

    size = np.asarray(size, dtype=float)
    need = {"box": 3, "cylinder": 2, "sphere": 1}[kind]
    if size.shape != (need,) or not np.all(size > 0):
        raise UserError(f"a {kind} needs {need} positive sizes, found {size.tolist()}", file=file,
                        field=f"obstacles[{name}].size_m")
    if kind == "box":
        return coal.Box(*size), 0.5 * float(np.linalg.norm(size))
    if kind == "cylinder":
        return coal.Cylinder(size[0], size[1]), float(np.hypot(size[0], 0.5 * size[1]))
    return coal.Sphere(size[0]), float(size[0])


@dataclass
class Obstacle:
    """A fixed obstacle: a coal shape at ``pose`` (4, 4) in the world, bounded by a sphere."""

    name: str
    kind: str
    size: np.ndarray
    pose: np.ndarray
    shape: object = field(repr=False)
    bound_radius: float = 0.0
    exclude_links: tuple = ()        # joint ids whose spheres are not checked against this obstacle

    @property
    def transform(self):
        import coal

        return coal.Transform3s(np.ascontiguousarray(self.pose[:3, :3]), np.ascontiguousarray(self.pose[:3, 3]))


# ------------------------------------------------------------------ results

@dataclass
class Clearance:
    """Signed distances (m, negative = penetration) and their Jacobians d/dq.

    obstacle : (T, K, O) sphere k vs obstacle o (excluded pairs hold +inf, Jacobian 0)
    obstacle_dq : (T, K, O, nq)
    self_pairs : (P, 2) sphere indices; self : (T, P) all pairs;
    self_active : (M, 2) [t, pair] of the entries closer than the cutoff; self_dq : (M, nq) their Jacobians
    clay : name -> (T, K) spheres vs that clay mesh; clay_dq : name -> (T, K, nq)
    tool_clay : name -> (T, S) tool samples vs that mesh; tool_clay_dq : name -> (T, S, nq)
    tool_obstacle : (T, S, O) tool samples (the wire, Section 5 collision 3) vs obstacles;
    tool_obstacle_active : (M, 3) [t, s, o] nearer than the cutoff; tool_obstacle_dq : (M, nq)
    """

    obstacle: np.ndarray
    obstacle_dq: np.ndarray
    obstacle_names: list
    self_pairs: np.ndarray
    self: np.ndarray
    self_active: np.ndarray
    self_dq: np.ndarray
    clay: dict
    clay_dq: dict
    tool_clay: dict
    tool_clay_dq: dict
    sphere_link: np.ndarray
    sphere_radius: np.ndarray
    tool_obstacle: np.ndarray
    tool_obstacle_active: np.ndarray
    tool_obstacle_dq: np.ndarray

    def minimum(self) -> dict:
        """Least value of each kind of distance (m)."""
        out = {"obstacle": float(np.min(self.obstacle, initial=np.inf)),
               "tool-obstacle": float(np.min(self.tool_obstacle, initial=np.inf)),
               "self": float(np.min(self.self, initial=np.inf))}
        for k, v in self.clay.items():
            out[f"spheres-{k}"] = float(np.min(v, initial=np.inf))
        for k, v in self.tool_clay.items():
            out[f"tool-{k}"] = float(np.min(v, initial=np.inf))
        return out


# ------------------------------------------------------------------ the model

class CollisionModel:
    """Spheres, obstacles and distance queries of one :class:`sculpt.robot.model.Cell`."""

    def __init__(self, cell):
        import pinocchio as pin

        self.cell = cell
        cfg = cell.config["robot"]
        file = cell.file
        arm = pin.buildModelFromUrdf(str(cell.urdf_path))
        self.primitives = urdf_primitives(cell.urdf_path, arm)
        base = cell.base_pose
        if 0 in self.primitives:   # geometry on the universe (the robot's base link) moves with base_pose
            for p in self.primitives[0]:
                p.placement = base @ p.placement
        n = int(cfg["spheres_per_link"])
        given = cfg["collision_spheres"]
        link_of = {name: j for j, name in enumerate(cell.link_names) if j > 0}
        self.link_spheres: dict[int, np.ndarray] = {}
        self.sphere_primitive: dict[int, np.ndarray] = {}    #: fitted spheres: the primitive each covers
        self.fitted = given is None
        if given is not None:
            for name in sorted(given):
                if name not in link_of:
                    raise UserError(f"unknown link {name!r}: the robot's links are "
                                    f"{', '.join(cell.link_names[1:])}", file=file,
                                    field=f"robot.collision_spheres.{name}")
                S = np.asarray(given[name], dtype=float).reshape(-1, 4)
                bad = np.flatnonzero(~(S[:, 3] > 0))
                if len(bad):
                    raise UserError(f"sphere {bad[0]} has radius {S[bad[0], 3]:g}: radii must be positive",
                                    file=file, field=f"robot.collision_spheres.{name}[{bad[0]}]")
                self.link_spheres[link_of[name]] = S
        else:
            for j in range(1, arm.njoints):
                S, of = fit_spheres(self.primitives.get(j, []), n)
                if len(S):
                    self.link_spheres[j], self.sphere_primitive[j] = S, of
        if not self.link_spheres:
            raise UserError("no collision spheres: the URDF has no collision geometry and "
                            "robot.collision_spheres is not given", file=file, field="robot.collision_spheres")
        self.obstacles = self._obstacles(cell)
        # the links whose self-collision coal measures on their primitives (the spheres fitted to
        # them find the candidates); spheres given in cell.json are the geometry themselves
        self.link_shapes = {j: [(primitive_shape(p), p.placement) for p in prims]
                            for j, prims in self.primitives.items()
                            if j in self.link_spheres and prims and all(p.kind != "mesh" for p in prims)} \
            if self.fitted else {}
        self._sets: dict = {}
        self._pairs: dict = {}
        self._sphere_prims: dict = {}
        self._check_tools_fit()

    # -------------------------------------------------------------- spheres

    def arm_spheres(self):
        """Local centres (K, 3) in their joint frames, radii (K,), joint id (K,)."""
        links = sorted(self.link_spheres)
        S = np.concatenate([self.link_spheres[j] for j in links])
        link = np.concatenate([np.full(len(self.link_spheres[j]), j) for j in links])
        return S[:, :3], S[:, 3], link

    def sphere_set(self, tool=None):
        """Spheres of the arm plus the handle of ``tool`` (None: arm only): local (K, 3), radii, joint."""
        key = None if tool is None else (tool if isinstance(tool, str) else tool.name)
        if key not in self._sets:
            local, radii, link = self.arm_spheres()
            if key is not None:
                t = self.cell.tool(key)
                H = t.handle_spheres()
                P = self.cell.tool_joint_placement[t.name]
                hc = H[:, :3] @ P[:3, :3].T + P[:3, 3]
                local = np.concatenate([local, hc])
                radii = np.concatenate([radii, H[:, 3]])
                link = np.concatenate([link, np.full(len(H), self.cell.flange_joint)])
            self._sets[key] = (local, radii, link)
        return self._sets[key]

    def self_pairs(self, tool=None) -> np.ndarray:
        """(P, 2) sphere pairs checked for self collision: different links that are neither
        parent and child nor overlapping in the rest pose (touching by design)."""
        key = None if tool is None else (tool if isinstance(tool, str) else tool.name)
        if key in self._pairs:
            return self._pairs[key]
        local, radii, link = self.sphere_set(tool)
        model = self.cell.model
        i, j = np.triu_indices(len(radii), 1)
        li, lj = link[i], link[j]
        parent = np.asarray(model.parents)
        keep = (li != lj) & (parent[li] != lj) & (parent[lj] != li)
        i, j = i[keep], j[keep]
        C, _, _, _ = self.cell.spheres(self.cell.rest_q[None], tool=tool)
        d = np.linalg.norm(C[0, i] - C[0, j], axis=1) - radii[i] - radii[j]
        touching = set(zip(link[i][d < 0].tolist(), link[j][d < 0].tolist()))
        keep = np.array([(a, b) not in touching for a, b in zip(link[i].tolist(), link[j].tolist())], bool)
        self.rest_touching = sorted(touching)
        self._pairs[key] = np.stack([i[keep], j[keep]], 1) if len(i) else np.zeros((0, 2), np.int64)
        return self._pairs[key]

    def sphere_primitives(self, tool=None) -> np.ndarray:
        """(K,) int per sphere of :meth:`sphere_set`: the index of the link primitive it covers
        where coal measures that link's primitives (``link_shapes``), else -1 (the handle, given
        spheres, meshes). :func:`self_clearances` takes the primitives' distance for a pair of
        spheres that both cover one."""
        key = None if tool is None else (tool if isinstance(tool, str) else tool.name)
        if key not in self._sphere_prims:
            _, _, link = self.sphere_set(tool)
            prim = np.full(len(link), -1, np.int64)
            at = 0
            for j in sorted(self.link_spheres):
                k = len(self.link_spheres[j])
                if j in self.link_shapes:
                    prim[at:at + k] = self.sphere_primitive[j]
                at += k
            self._sphere_prims[key] = prim
        return self._sphere_prims[key]

    def link_distances(self, oMi: np.ndarray, t: np.ndarray, la: np.ndarray, ia: np.ndarray, lb: np.ndarray,
                       ib: np.ndarray):
        """Signed distance (M,) (m, negative: penetration) between primitive ia[m] of link la[m]
        and primitive ib[m] of link lb[m] (``link_shapes``) at configuration t[m] of the joint
        placements oMi (T, njoints, 4, 4) (``coal.distance``), its witness points pa, pb (M, 3)
        (world, on a and on b) and the unit normal n (M, 3) from a to b: the distance is
        n . (pb - pa), and its change with the joints n . (J_b(pb) - J_a(pa)) (the witness points
        held on their links)."""
        import coal

        M = len(t)
        d = np.zeros(M)
        pa, pb, n = np.zeros((M, 3)), np.zeros((M, 3)), np.zeros((M, 3))
        if not M:
            return d, pa, pb, n
        req = coal.DistanceRequest()
        res = coal.DistanceResult()
        place = {(j, i): P for j, shapes in self.link_shapes.items() for i, (_, P) in enumerate(shapes)}
        A = oMi[t, la] @ np.array([place[k] for k in zip(la.tolist(), ia.tolist())])
        B = oMi[t, lb] @ np.array([place[k] for k in zip(lb.tolist(), ib.tolist())])
        Tr = coal.Transform3s
        for m, (a, i, b, j) in enumerate(zip(la.tolist(), ia.tolist(), lb.tolist(), ib.tolist())):
            res.clear()
            d[m] = coal.distance(self.link_shapes[a][i][0], Tr(A[m, :3, :3], A[m, :3, 3]),
                                 self.link_shapes[b][j][0], Tr(B[m, :3, :3], B[m, :3, 3]), req, res)
            pa[m], pb[m], n[m] = res.getNearestPoint1(), res.getNearestPoint2(), res.normal
        return d, pa, pb, n

    def _check_tools_fit(self) -> None:
        """Refuse a tool whose handle runs into the flange's link or the link before it (pairs the
        self-collision check skips as adjacent), for any turn of the last joint. The handle's
        first section at the mount is allowed to touch (it is screwed on there)."""
        cell = self.cell
        fj = cell.flange_joint
        pj = int(cell.model.parents[fj])
        col = (fj, pj) if pj > 0 else (fj,)
        q = np.tile(cell.rest_q, (TOOL_FIT_TURNS, 1))
        q[:, cell.model.idx_qs[fj]] = np.linspace(-np.pi, np.pi, TOOL_FIT_TURNS, endpoint=False)
        kin = cell.forward(q, jacobians=False)
        for i, (name, tool) in enumerate(cell.tools.items()):
            H = tool.handle_spheres()
            P = cell.tool_joint_placement[name]
            hc = H[:, :3] @ P[:3, :3].T + P[:3, 3]                      # flange joint frame
            far = np.linalg.norm(hc - (P @ np.array([0.0, 0.0, tool.depth + tool.handle_length, 1.0]))[:3],
                                 axis=1) > tool.handle_section
            if not far.any():
                continue
            for j in col:
                for t in range(len(q)):
                    M = np.linalg.inv(kin.oMi[t, j]) @ kin.oMi[t, fj]
                    X = hc[far] @ M[:3, :3].T + M[:3, 3]
                    for prim in self.primitives.get(j, []):
                        inside = prim.contains(X)
                        if inside.any():
                            raise UserError(
                                f"tool {name!r} does not fit: its handle runs through the {cell.link_names[j]} "
                                f"(handle point {np.round(X[inside][0], 4).tolist()} m in that link's frame)",
                                file=cell.file, field=f"tools[{i}].mount")

    # ------------------------------------------------------------ obstacles

    def _obstacles(self, cell) -> list[Obstacle]:
        out = []
        for k, ob in enumerate(cell.config["obstacles"]):
            try:
                shape, R = _coal_shape(ob["kind"], ob["size_m"], ob["name"], cell.file)
            except UserError as e:
                e.field = f"obstacles[{k}].size_m"
                raise
            out.append(Obstacle(ob["name"], ob["kind"], np.asarray(ob["size_m"], float),
                                pose_matrix(ob["pose"]), shape, R))
        # the robot base: its URDF geometry, not checked against the links that sit on it
        first = [j for j in range(1, cell.model.njoints) if cell.model.parents[j] == 0 and j != cell.turntable_joint]
        sits = tuple(first + [j for j in range(1, cell.model.njoints) if cell.model.parents[j] in first])
        for p in self.primitives.get(0, []):
            if p.kind in ("cylinder", "box", "sphere"):
                size = p.dims if p.kind != "cylinder" else p.dims[:2]
                shape, R = _coal_shape(p.kind, size, "robot-base")
                out.append(Obstacle("robot-base", p.kind, np.asarray(size), p.placement, shape, R, sits))
        # obstacles the base stands on (the table) cannot be avoided by the link that turns on the base
        import coal

        bases = [o for o in out if o.name == "robot-base"]
        for ob in out:
            if ob.name == "robot-base":
                continue
            for b in bases:
                req, res = coal.DistanceRequest(), coal.DistanceResult()
                if coal.distance(b.shape, b.transform, ob.shape, ob.transform, req, res) < BASE_CONTACT_M:
                    ob.exclude_links = tuple(sorted(set(ob.exclude_links) | set(first)))
        if cell.turntable is not None:
            tt = cell.turntable
            r, h = tt["radius_mm"] * 1e-3, tt["height_mm"] * 1e-3
            pose = cell.turntable_pose.copy()
            pose[:3, 3] -= 0.5 * h * pose[:3, 2]
            shape, R = _coal_shape("cylinder", [r, h], "turntable")
            out.append(Obstacle("turntable", "cylinder", np.array([r, h]), pose, shape, R))
        return out

    @staticmethod
    def _outside_distance(ob: Obstacle, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Distance (...,) of points X (..., 3) (world) to the obstacle's primitive, exact outside it and
        0 inside, with its world gradient (..., 3) (zero inside)."""
        R, o = ob.pose[:3, :3], ob.pose[:3, 3]
        L = (X - o) @ R                                              # obstacle frame
        if ob.kind == "box":
            Q = np.clip(L, -0.5 * ob.size, 0.5 * ob.size)
            v = L - Q
        elif ob.kind == "cylinder":
            rho = np.hypot(L[..., 0], L[..., 1])
            er = np.maximum(rho - ob.size[0], 0.0) / np.maximum(rho, 1e-300)
            v = np.stack([L[..., 0] * er, L[..., 1] * er,
                          np.sign(L[..., 2]) * np.maximum(np.abs(L[..., 2]) - 0.5 * ob.size[1], 0.0)], -1)
        else:
            n = np.linalg.norm(L, axis=-1, keepdims=True)
            v = L * (np.maximum(n - ob.size[0], 0.0) / np.maximum(n, 1e-300))
        d = np.linalg.norm(v, axis=-1)
        g = (v / np.maximum(d, 1e-300)[..., None]) @ R.T
        return d, g

    @staticmethod
    def _cylinder_interior(ob: Obstacle, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Signed (negative) distance (M,) of points X (M, 3) inside a cylinder obstacle to its
        boundary and the world gradient (M, 3) (towards the nearest face)."""
        R, o = ob.pose[:3, :3], ob.pose[:3, 3]
        L = (X - o) @ R
        rho = np.hypot(L[:, 0], L[:, 1])
        radial = rho - ob.size[0]
        axial = np.abs(L[:, 2]) - 0.5 * ob.size[1]
        g = np.zeros_like(L)
        use_r = radial >= axial
        g[use_r, :2] = L[use_r, :2] / np.maximum(rho[use_r], 1e-300)[:, None]
        g[~use_r, 2] = np.sign(L[~use_r, 2])
        return np.maximum(radial, axial), g @ R.T

    def obstacle_distances(self, C: np.ndarray, radii: np.ndarray, link: np.ndarray, JC: np.ndarray,
                           cutoff: float = CLEARANCE_CUTOFF_M):
        """Signed distances (T, K, O) of spheres (centres C (T, K, 3) world) to the obstacles,
        and their q-Jacobians (T, K, O, nq) from the centre Jacobians JC (T, K, 3, nq)."""
        D, G = self.obstacle_fields(C, radii, link, cutoff)
        return D, np.matmul(G, JC)

    def obstacle_fields(self, C: np.ndarray, radii: np.ndarray, link: np.ndarray, cutoff: float = CLEARANCE_CUTOFF_M):
        """Signed distances D (T, K, O) of spheres (centres C (T, K, 3) world, radii (K,), carried by
        joints ``link`` (K,)) to the obstacles, and their gradients G (T, K, O, 3) w.r.t. the centres.

        Every pair is first measured analytically against the obstacle's primitive from outside
        (exact there); pairs closer than ``cutoff`` (and all penetrating ones) are measured by
        ``coal`` (GJK/EPA, signed). Pairs excluded for the obstacle hold +inf."""
        import coal

        T, K = C.shape[:2]
        O = len(self.obstacles)
        D = np.full((O, T, K), np.inf)          # obstacle-major while filling: contiguous writes
        G = np.zeros((O, T, K, 3))
        req = coal.DistanceRequest()
        req.enable_signed_distance = True
        res = coal.DistanceResult()
        moving = coal.Transform3s()
        for o, ob in enumerate(self.obstacles):
            active = np.flatnonzero(~np.isin(link, ob.exclude_links))
            if not len(active):
                continue
            if len(active) == K:
                active = slice(None)
            Ca = C[:, active]
            dout, g = self._outside_distance(ob, Ca)
            Dk = dout - radii[active]
            inside_cyl = (dout == 0.0) if ob.kind == "cylinder" else np.zeros(dout.shape, bool)
            if inside_cyl.any():
                # coal's EPA on a curved shape returns a separating direction, not the least one,
                # when the centre is inside (17 mm off in tests): use the exact interior distance
                di, gi = self._cylinder_interior(ob, Ca[inside_cyl])
                Dk[inside_cyl] = di - np.broadcast_to(radii[active], Dk.shape)[inside_cyl]
                g[inside_cyl] = gi
            # a point (radius 0) outside a convex primitive: the analytic distance is exact already
            point_out = (radii[active] == 0.0)[None, :] & (dout > 0.0)
            near = np.argwhere((Dk < cutoff) & ~inside_cyl & ~point_out)
            if len(near):
                fixed = ob.transform
                funcs = {}
                r_act = radii[active]
                for t, k in near:
                    rk = float(r_act[k])
                    if rk not in funcs:   # keep the Sphere alive: the functor only points to it
                        sphere = coal.Sphere(rk)
                        funcs[rk] = (coal.ComputeDistance(ob.shape, sphere), sphere)
                    f = funcs[rk][0]
                    moving.setTranslation(Ca[t, k])
                    res.clear()
                    Dk[t, k] = f(fixed, moving, req, res)
                    g[t, k] = res.normal        # from the obstacle towards the sphere: grad of d wrt the centre
            D[o][:, active] = Dk
            G[o][:, active] = g
        return np.moveaxis(D, 0, -1), np.moveaxis(G, 0, 2)

    # ----------------------------------------------------------------- self

    @staticmethod
    def sphere_pair_distances(C, radii, JC, pairs, cutoff: float = np.inf):
        """Analytic self distances (T, P) of sphere pairs, and for the entries closer than
        ``cutoff`` their indices (M, 2) [t, pair] and q-Jacobians (M, nq)."""
        i, j = pairs[:, 0], pairs[:, 1]
        diff = C[:, i] - C[:, j]
        dist = np.linalg.norm(diff, axis=-1)
        d = dist - radii[i] - radii[j]
        act = np.argwhere(d < cutoff)
        t, p = act[:, 0], act[:, 1]
        u = diff[t, p] / np.maximum(dist[t, p], 1e-12)[:, None]
        dq = np.einsum("mi,min->mn", u, JC[t, i[p]] - JC[t, j[p]])
        return d, act, dq

    # ----------------------------------------------------------------- clay

    @staticmethod
    def surface_distances(sd, X: np.ndarray, JX: np.ndarray, cutoff: float = CLEARANCE_CUTOFF_M, offset=None):
        """Signed distances (T, N) of points X (T, N, 3) in the mesh's frame to the mesh ``sd``
        (a :class:`sculpt.geometry.surface.SurfaceDistance`), minus ``offset`` (N,) (sphere radii), and their
        q-Jacobians (T, N, nq) from JX (T, N, 3, nq). Points farther than ``cutoff`` from the mesh's
        bounding box get the box distance (a lower bound) and its gradient instead."""
        T, N = X.shape[:2]
        if offset is not None:     # a sphere is culled when its surface, not its centre, is far
            cutoff = np.tile(cutoff + np.asarray(offset, float), T)
        d, _, _, g = sd.signed(X.reshape(-1, 3), cutoff=cutoff)
        d = d.reshape(T, N)
        if offset is not None:
            d = d - offset
        dq = np.einsum("tni,tnij->tnj", g.reshape(T, N, 3), JX)
        return d, dq

    def distances(self, q, tool=None, clay: dict | None = None, cutoff: float = CLEARANCE_CUTOFF_M,
                  self_collision: bool = True, data=None) -> Clearance:
        """Every clearance of the cell at q (T, nq).

        Parameters
        ----------
        tool : tool name or Tool whose handle spheres and samples are included (None: arm only)
        clay : name -> SurfaceDistance of a mesh in the WORKPIECE frame (target T, workpiece W, ...)
        cutoff : pairs whose cheap lower bound exceeds this (m) skip the exact query
        """
        cell = self.cell
        q, _ = cell._q(q)
        kin = cell.forward(q, data)
        C, radii, link, JC = cell.spheres(q, tool=tool, kin=kin)
        D, Ddq = self.obstacle_distances(C, radii, link, JC, cutoff)
        if self_collision:
            pairs = self.self_pairs(tool)
            S, Sact, Sdq = self.sphere_pair_distances(C, radii, JC, pairs, cutoff)
        else:
            pairs, S = np.zeros((0, 2), np.int64), np.zeros((len(q), 0))
            Sact, Sdq = np.zeros((0, 2), np.int64), np.zeros((0, cell.nq))
        if tool is not None:
            Xw, JXw = cell.tool_points_world(q, tool, kin=kin)
            TD, TG = self.obstacle_fields(Xw, np.zeros(Xw.shape[1]), np.full(Xw.shape[1], cell.flange_joint), cutoff)
            Tact = np.argwhere(TD < cutoff)
            t, k, o = Tact.T
            TDdq = np.einsum("mi,min->mn", TG[t, k, o], JXw[t, k])
        else:
            TD = np.zeros((len(q), 0, len(self.obstacles)))
            Tact, TDdq = np.zeros((0, 3), np.int64), np.zeros((0, cell.nq))
        clay_d, clay_dq, tool_d, tool_dq = {}, {}, {}, {}
        if clay:
            W = cell.world_to_workpiece(None, kin=kin)
            Wi = np.linalg.inv(W)
            Cw = np.einsum("tij,tkj->tki", Wi[:, :3, :3], C) + Wi[:, None, :3, 3]
            # centre Jacobians relative to the workpiece: subtract what the workpiece joint does
            Jwp = cell.point_jacobian_world(kin, np.full(len(radii), cell.workpiece_joint), C)
            JCw = np.matmul(Wi[:, None, :3, :3], JC - Jwp)
            if tool is not None:
                X, JX = cell.tool_points(q, tool, kin=kin)
            for name in sorted(clay):
                sd = clay[name]
                clay_d[name], clay_dq[name] = self.surface_distances(sd, Cw, JCw, cutoff, radii)
                if tool is not None:
                    tool_d[name], tool_dq[name] = self.surface_distances(sd, X, JX, cutoff)
        return Clearance(D, Ddq, [o.name for o in self.obstacles], pairs, S, Sact, Sdq, clay_d, clay_dq,
                         tool_d, tool_dq, link, radii, TD, Tact, TDdq)
