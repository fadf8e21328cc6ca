"""The robot's collision geometry: the primitives of its URDF and the spheres that cover them
(Section 5, "Physical limits").

About ``robot.spheres_per_link`` spheres per link, given in cell.json (``robot.collision_spheres``:
link name -> [[x, y, z, r], ...] in the link frame) or fitted to the link's URDF collision geometry
by :func:`fit_spheres`: a cylinder or box is cut into n equal slabs along its longest axis and each
slab gets its circumscribed sphere, so the spheres cover the primitive exactly and overshoot it by
at most the slab's half-diagonal; meshes get k-means clusters of surface samples.
:func:`coverage_report` measures how tightly (Monte Carlo).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: Points inside the geometry that :func:`coverage_report` samples per primitive at least
COVERAGE_MIN_SAMPLES = 50
#: m: slack of "inside a sphere" in :func:`coverage_report` (a point on a sphere's surface is held)
COVERAGE_SLACK_M = 1e-12

@dataclass
class Primitive:
    """A collision primitive in its link (joint) frame: kind 'cylinder' (dims r, length; axis z),
    'box' (dims full sides), 'sphere' (dims r) or 'mesh' (points on its surface)."""

    kind: str
    placement: np.ndarray            # (4, 4) in the joint frame
    dims: np.ndarray
    points: np.ndarray | None = None  # mesh surface samples, primitive frame

    @property
    def volume(self) -> float:
        if self.kind == "cylinder":
            return float(np.pi * self.dims[0] ** 2 * self.dims[1])
        if self.kind == "box":
            return float(np.prod(self.dims))
        if self.kind == "sphere":
            return float(4.0 / 3.0 * np.pi * self.dims[0] ** 3)
        lo, hi = self.points.min(0), self.points.max(0)
        return float(np.prod(hi - lo))

    @property
    def length(self) -> float:
        if self.kind == "cylinder":
            return float(max(self.dims[1], 2 * self.dims[0]))
        if self.kind == "box":
            return float(self.dims.max())
        if self.kind == "sphere":
            return float(2 * self.dims[0])
        return float(np.ptp(self.points, axis=0).max())

    def contains(self, P: np.ndarray) -> np.ndarray:
        """(N,) bool: points P (N, 3) (joint frame) inside the primitive (a mesh: its box)."""
        Q = (P - self.placement[:3, 3]) @ self.placement[:3, :3]
        if self.kind == "cylinder":
            return (np.hypot(Q[:, 0], Q[:, 1]) <= self.dims[0]) & (np.abs(Q[:, 2]) <= 0.5 * self.dims[1])
        if self.kind == "box":
            return (np.abs(Q) <= 0.5 * self.dims).all(1)
        if self.kind == "sphere":
            return np.linalg.norm(Q, axis=1) <= self.dims[0]
        lo, hi = self.points.min(0), self.points.max(0)
        return ((Q >= lo) & (Q <= hi)).all(1)

    def sample_inside(self, n: int, rng) -> np.ndarray:
        """(n, 3) uniform points inside the primitive, joint frame."""
        if self.kind == "cylinder":
            r = self.dims[0] * np.sqrt(rng.uniform(size=n))
            a = rng.uniform(0, 2 * np.pi, size=n)
            P = np.stack([r * np.cos(a), r * np.sin(a), rng.uniform(-0.5, 0.5, n) * self.dims[1]], 1)
        elif self.kind == "box":
            P = rng.uniform(-0.5, 0.5, size=(n, 3)) * self.dims
        elif self.kind == "sphere":
            u = rng.normal(size=(n, 3))
            u /= np.linalg.norm(u, axis=1)[:, None]
            P = u * (self.dims[0] * rng.uniform(size=n) ** (1 / 3))[:, None]
        else:
            P = self.points[rng.integers(0, len(self.points), n)]
        return P @ self.placement[:3, :3].T + self.placement[:3, 3]


def _slab_spheres(half_extent_cross: float, length: float, n: int) -> np.ndarray:
    """n spheres (n, 4) along z covering a prism of cross-section circumradius ``half_extent_cross``."""
    s = length / n
    z = -0.5 * length + s * (np.arange(n) + 0.5)
    r = np.hypot(half_extent_cross, 0.5 * s)
    return np.stack([np.zeros(n), np.zeros(n), z, np.full(n, r)], 1)


def fit_primitive(prim: Primitive, n: int, seed: int = 0) -> np.ndarray:
    """n spheres (n, 4) [x, y, z, r] in the joint frame that cover ``prim``."""
    if prim.kind == "sphere":
        S = np.array([[0.0, 0.0, 0.0, prim.dims[0]]])
    elif prim.kind == "cylinder":
        r, L = prim.dims
        S = _slab_spheres(r, L, n)
    elif prim.kind == "box":
        ax = int(np.argmax(prim.dims))
        other = [k for k in range(3) if k != ax]
        S = _slab_spheres(0.5 * np.hypot(*prim.dims[other]), prim.dims[ax], n)
        perm = np.eye(3)[:, [other[0], other[1], ax]]          # maps slab z to the long axis
        S[:, :3] = S[:, :3] @ perm.T
    else:
        from scipy.cluster.vq import kmeans2

        P = prim.points
        cent, lab = kmeans2(P, min(n, len(P)), seed=seed, minit="++")
        r = np.array([np.linalg.norm(P[lab == k] - cent[k], axis=1).max(initial=0.0) for k in range(len(cent))])
        S = np.concatenate([cent, r[:, None]], 1)
    S[:, :3] = S[:, :3] @ prim.placement[:3, :3].T + prim.placement[:3, 3]
    return S


def fit_spheres(prims: list[Primitive], n: int) -> tuple[np.ndarray, np.ndarray]:
    """About n spheres (m, 4) covering a link's primitives, shared out by their lengths (>= 1
    each), and the index (m,) of the primitive each sphere covers."""
    if not prims:
        return np.zeros((0, 4)), np.zeros(0, np.int64)
    L = np.array([p.length for p in prims])
    share = np.maximum(1, np.round(n * L / L.sum()).astype(int))
    S = np.concatenate([fit_primitive(p, int(k)) for p, k in zip(prims, share)])
    return S, np.repeat(np.arange(len(prims)), share)


def coverage_report(prims: list[Primitive], spheres: np.ndarray, n: int = 4000, seed: int = 0) -> dict:
    """How well spheres (m, 4) cover primitives (joint frame), by Monte Carlo.

    ``covered``: fraction of points inside the geometry that some sphere holds (1 = full cover);
    ``overshoot``: volume of the union of spheres outside the geometry over the geometry's volume
    (0 = tight).
    """
    rng = np.random.default_rng(seed)
    if not prims or not len(spheres):
        return {"covered": 1.0 if not prims else 0.0, "overshoot": 0.0, "spheres": int(len(spheres))}
    vol = np.array([p.volume for p in prims])
    inside = np.concatenate([p.sample_inside(max(COVERAGE_MIN_SAMPLES, int(n * v / vol.sum())), rng)
                             for p, v in zip(prims, vol)])
    C, r = spheres[:, :3], spheres[:, 3]

    def in_spheres(P):
        return (np.linalg.norm(P[:, None] - C[None], axis=2) <= r[None] + COVERAGE_SLACK_M).any(1)

    def in_geometry(P):
        hit = np.zeros(len(P), bool)
        for p in prims:
            hit |= p.contains(P)
        return hit

    lo, hi = (C - r[:, None]).min(0), (C + r[:, None]).max(0)
    box = rng.uniform(lo, hi, size=(n, 3))
    union = in_spheres(box)
    outside = union & ~in_geometry(box)
    return {"covered": float(in_spheres(inside).mean()),
            "overshoot": float(outside.mean() * np.prod(hi - lo) / vol.sum()),
            "spheres": int(len(spheres))}


def urdf_primitives(urdf_path, arm_model) -> dict[int, list[Primitive]]:
    """Collision primitives of each joint's body from the URDF (joint id -> list), joint frames."""
    import coal
    import pinocchio as pin

    try:
        geom = pin.buildGeomFromUrdf(arm_model, str(urdf_path), pin.COLLISION)
    except Exception:  # meshes that cannot be found: no geometry, spheres must come from cell.json
        geom = None
    out: dict[int, list[Primitive]] = {}
    if geom is None:
        return out
    for o in geom.geometryObjects:
        g = o.geometry
        M = np.array(o.placement.homogeneous)
        if isinstance(g, coal.Cylinder):
            p = Primitive("cylinder", M, np.array([g.radius, 2 * g.halfLength]))
        elif isinstance(g, coal.Box):
            p = Primitive("box", M, 2 * np.asarray(g.halfSide, float))
        elif isinstance(g, coal.Sphere):
            p = Primitive("sphere", M, np.array([g.radius]))
        elif isinstance(g, coal.Capsule):
            p = Primitive("cylinder", M, np.array([g.radius, 2 * g.halfLength + 2 * g.radius]))
        else:
            try:
                V = np.asarray(g.vertices(), float) * np.asarray(o.meshScale, float)
            except Exception:
                continue
            p = Primitive("mesh", M, np.zeros(0), points=V)
        out.setdefault(int(o.parentJoint), []).append(p)
    return out


def primitive_shape(p: Primitive):
    """The coal shape of a robot primitive (not a mesh), centred in its own frame."""
    import coal

    if p.kind == "cylinder":
        return coal.Cylinder(float(p.dims[0]), float(p.dims[1]))
    if p.kind == "box":
        return coal.Box(*(float(x) for x in p.dims))
    return coal.Sphere(float(p.dims[0]))
