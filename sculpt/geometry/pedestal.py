"""The pedestal: a stem of clay between the turntable top and the model (design.json ``pedestal``).

The paper carves its ring standing on a thin connection to the base (Section 6.2): the model
stands on a stem instead of on the turntable or on a whole uncarved block, so that the tool
reaches its underside. The stem is a vertical prism (a cylinder, or a box of square section)
from the turntable top z = 0 up into the model. Its axis goes through the *join*: the lowest
point of the model on the vertical through the design's ``join_point`` (mesh coordinates), or
under the model's lowest point by default (the middle of its lowest vertices: a flat bottom's
centre). The model is placed with the join over the turntable's axis, ``height_mm`` above its
top; the stem reaches up to where its whole footprint is inside the model (the highest point of
the model's underside over the footprint), so that it is one piece of clay with it. That
underside may rise at most the stem's half width above the join: a vertical beside it would
meet the model's far side (a ring's, through its hole).

The stem is clay that is neither cut nor hit: the workpiece model (:class:`.clay.Clay`) and the
stock of the simulated carving take it in, by its exact signed distance (:meth:`Pedestal.signed`).
The faces of the target it covers or comes near (within ``join_band_mm``: the *join*) are no
target: decompose leaves them out of every patch.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..core.errors import UserError
from .mesh import workpiece_transform
from .rays import ray_hit

#: vertices within this fraction of the model's height of its lowest are its lowest: their middle
#: is the default join (a flat bottom's centre, not one of its corners)
LOWEST_FRACTION = 1e-3
#: rings and spokes of the footprint's samples whose rays up must all meet the model
FOOTPRINT_RINGS, FOOTPRINT_SPOKES = 4, 24


@dataclass(frozen=True)
class Pedestal:
    """A stem in the workpiece frame (m): its ``shape``, the (2,) ``centre`` of its axis in x, y,
    its ``half_width`` (the cylinder's radius, half the box's side), the height ``join_z`` of the
    join (the model's lowest point on the axis), the stem's ``top`` (>= join_z, inside the model)
    and the ``band`` within which target faces count as joined."""

    shape: str
    centre: np.ndarray
    half_width: float
    join_z: float
    top: float
    band: float

    def footprint_distance(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Signed distance (N,) in the plane of points xy (N, 2) to the footprint (negative
        inside) and its gradient (N, 2)."""
        r = np.asarray(xy, dtype=np.float64).reshape(-1, 2) - self.centre
        if self.shape == "cylinder":
            rho = np.hypot(r[:, 0], r[:, 1])
            g = np.where(rho[:, None] > 0, r / np.maximum(rho, 1e-300)[:, None], [1.0, 0.0])
            return rho - self.half_width, g
        q = np.abs(r) - self.half_width
        outside = np.maximum(q, 0.0)
        n_out = np.linalg.norm(outside, axis=1)
        sgn = np.where(r >= 0, 1.0, -1.0)
        inner = q.max(axis=1)
        axis = np.argmax(q, axis=1)
        g_in = np.zeros_like(r)
        g_in[np.arange(len(r)), axis] = sgn[np.arange(len(r)), axis]
        g_out = sgn * outside / np.maximum(n_out, 1e-300)[:, None]
        out = n_out > 0
        return np.where(out, n_out, inner), np.where(out[:, None], g_out, g_in)

    def signed(self, P: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Exact signed distance (N,) of points P (N, 3) to the stem's solid (negative inside) and
        its gradient (N, 3): the footprint's distance extruded over z in [0, top]."""
        P = np.asarray(P, dtype=np.float64).reshape(-1, 3)
        a, ga = self.footprint_distance(P[:, :2])
        mid = 0.5 * self.top
        b = np.abs(P[:, 2] - mid) - mid
        gb = np.where(P[:, 2] >= mid, 1.0, -1.0)
        oa, ob = np.maximum(a, 0.0), np.maximum(b, 0.0)
        n_out = np.hypot(oa, ob)
        out = n_out > 0
        d = np.where(out, n_out, np.maximum(a, b))
        g = np.zeros((len(P), 3))
        w = np.maximum(n_out, 1e-300)
        g_out = np.column_stack([ga * (oa / w)[:, None], gb * ob / w])
        side = a >= b
        g_in = np.column_stack([ga * side[:, None], gb * ~side])
        g[:] = np.where(out[:, None], g_out, g_in)
        return d, g

    def join_faces(self, V: np.ndarray, F: np.ndarray) -> np.ndarray:
        """(F,) bool: the target faces the stem joins: their centroid within ``band`` of the
        footprint in x, y and at most ``band`` above the stem's top."""
        c = V[F].mean(axis=1)
        a, _ = self.footprint_distance(c[:, :2])
        return (a <= self.band) & (c[:, 2] <= self.top + self.band)

    def to_meta(self, V: np.ndarray, F: np.ndarray, join: np.ndarray) -> dict:
        """The stem as patches.npz records it, with the join's face count and area (m^2)."""
        A = 0.5 * np.linalg.norm(np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]]), axis=1)
        return {"shape": self.shape, "centre_m": [float(x) for x in self.centre],
                "half_width_m": float(self.half_width), "join_z_m": float(self.join_z), "top_m": float(self.top),
                "band_m": float(self.band), "join_faces": int(join.sum()), "join_area_m2": float(A[join].sum())}

    @classmethod
    def from_meta(cls, meta: dict | None) -> "Pedestal | None":
        """The stem of a patches.npz meta (its ``pedestal``), or None when it has none."""
        p = (meta or {}).get("pedestal")
        if not p:
            return None
        return cls(p["shape"], np.asarray(p["centre_m"], dtype=np.float64), float(p["half_width_m"]),
                   float(p["join_z_m"]), float(p["top_m"]), float(p["band_m"]))


def lowest_hits(V: np.ndarray, F: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """Height (N,) of the lowest point of the mesh (V, F) on the vertical line through each point
    of xy (N, 2): the first hit of a ray up from below the mesh (:func:`.rays.ray_hit`); NaN where
    the line misses it."""
    xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    below = float(V[:, 2].min()) - 1.0
    out = np.full(len(xy), np.nan)
    for i, (x, y) in enumerate(xy.tolist()):
        hit = ray_hit(V, F, (x, y, below), (0.0, 0.0, 1.0))
        if hit is not None:
            out[i] = float(hit[0][2])
    return out


def footprint_samples(shape: str, centre: np.ndarray, half_width: float) -> np.ndarray:
    """(N, 2) points over the footprint: its centre, rings (a cylinder) or square rings (a box)
    out to its edge."""
    t = 2 * np.pi * np.arange(FOOTPRINT_SPOKES) / FOOTPRINT_SPOKES
    ring = np.column_stack([np.cos(t), np.sin(t)])
    if shape == "box":
        ring = ring / np.abs(ring).max(axis=1)[:, None]
    pts = [np.zeros((1, 2))] + [half_width * k / FOOTPRINT_RINGS * ring for k in range(1, FOOTPRINT_RINGS + 1)]
    return np.concatenate(pts) + centre


def place_model(V_raw: np.ndarray, F_raw: np.ndarray, design: dict) -> tuple[np.ndarray, Pedestal | None]:
    """``mesh_to_workpiece`` (4, 4) of a design's (defaults filled) units, scale, up, tilt and
    placement, and its stem when it has a ``pedestal``: then the model stands on the stem
    instead of on the block, which needs placement base and no base_height_mm."""
    ped = design.get("pedestal")
    tilt = design.get("up_tilt_deg") or (0.0, 0.0)
    if ped is None:
        return workpiece_transform(V_raw, design["units"], design["scale"], design["fit_size"], design["up"],
                                   design["placement"], design["base_height_mm"] * 1e-3, tilt), None
    if design["placement"] != "base":
        raise UserError("a pedestal places the model on its stem: expected placement 'base', found "
                        f"{design['placement']!r}", field="placement")
    if design["base_height_mm"] != 0:
        raise UserError(f"a pedestal replaces the clay block: expected base_height_mm 0 with it, found "
                        f"{design['base_height_mm']:g}", field="base_height_mm")
    T = workpiece_transform(V_raw, design["units"], design["scale"], design["fit_size"], design["up"], "none",
                            tilt_deg=tilt)
    return stand_on_stem(V_raw, np.asarray(F_raw, dtype=np.int64), T, ped)


def stand_on_stem(V_raw: np.ndarray, F: np.ndarray, T: np.ndarray, settings: dict) -> tuple[np.ndarray, Pedestal]:
    """The model (V_raw (n, 3) in its own coordinates, F) on the stem of ``settings`` (design.json
    ``pedestal``, defaults filled): ``mesh_to_workpiece`` (4, 4), T's turn and scale with the
    translation that puts the join over the origin ``height_mm`` up, and the stem in the
    workpiece frame. Refuses (``UserError`` naming the field) an axis that misses the model, a
    footprint that reaches beyond its underside, and a model that would reach down to the
    turntable beside the stem."""
    R = T[:3, :3]
    P = np.asarray(V_raw, dtype=np.float64) @ R.T
    if settings.get("join_point") is None:
        low = P[:, 2] <= P[:, 2].min() + LOWEST_FRACTION * float(np.ptp(P[:, 2]))
        axis_xy = 0.5 * (P[low, :2].min(axis=0) + P[low, :2].max(axis=0))
    else:
        axis_xy = (np.asarray(settings["join_point"], dtype=np.float64) @ R.T)[:2]
    half = 0.5 * settings["diameter_mm"] * 1e-3
    height = settings["height_mm"] * 1e-3
    z_join = lowest_hits(P, F, axis_xy[None])[0]
    if not np.isfinite(z_join):
        raise UserError("the vertical through the join point misses the model", field="pedestal.join_point")
    xy = footprint_samples(settings["shape"], axis_xy, half)
    z = lowest_hits(P, F, xy)
    # a vertical beside the underside may meet the model higher up (a ring's far side): the
    # underside over the footprint rises no more than the stem's half width (45 degrees on average)
    off = ~(z <= z_join + half)
    if off.any():
        miss = np.round(xy[np.argmax(off)] * 1e3, 1).tolist()
        raise UserError(f"the stem's footprint reaches beyond the model's underside at the join (nothing within "
                        f"{half * 1e3:g} mm above the join over {miss} mm, x and y turned up but unplaced); choose a "
                        f"smaller diameter_mm or another join_point", field="pedestal.diameter_mm")
    shift = np.array([-axis_xy[0], -axis_xy[1], height - z_join])
    low = float(P[:, 2].min()) + shift[2]
    if low <= 0.0:
        raise UserError(f"the model reaches {-low * 1e3:.1f} mm below the turntable top beside the stem; raise "
                        f"height_mm to more than {(height - low) * 1e3:.1f} mm or join it at its lowest point",
                        field="pedestal.height_mm")
    out = T.copy()
    out[:3, 3] = shift
    return out, Pedestal(settings["shape"], np.zeros(2), half, height, float(z.max()) + shift[2],
                         settings["join_band_mm"] * 1e-3)


class StemAndTarget:
    """The target's signed distances joined with a stem's, the stem's grown by ``stock``: in the
    form :func:`sculpt.geometry.stock.build_stock` asks of a target (``V`` spans the box of
    both; :meth:`signed` gives the distance and its gradient), so that the offset of the target
    by the stock (d - stock) meets the stem at its own surface: the stem carries no stock."""

    def __init__(self, target, stem: Pedestal, stock: float):
        self.target, self.stem, self.stock = target, stem, float(stock)
        lo = np.minimum(target.V.min(axis=0), np.r_[stem.centre - stem.half_width, 0.0])
        hi = np.maximum(target.V.max(axis=0), np.r_[stem.centre + stem.half_width, stem.top])
        self.V = np.stack([lo, hi])

    def signed(self, P: np.ndarray, *args, **kwargs):
        """(d (N,), None, None, gradient (N, 3)) at points P (N, 3): the smaller of the target's
        signed distance and the stem's plus the stock (no closest face or point)."""
        d, _, _, g = self.target.signed(P, *args, **kwargs)
        ds, gs = self.stem.signed(P)
        ds = ds + self.stock
        k = ds < d
        d, g = np.where(k, ds, d), np.where(k[:, None], gs, g)
        return d, None, None, g
