"""The wire loop tool: its geometry in one place (Section 3.1, 6.1, Fig. 6, 10, 17).

Frames
------
``flange``
    The robot's flange frame (``tool0`` on a UR: +z out of the flange).
``handle``
    ``flange @ mount``: the square handle runs along its +z from 0 to
    ``handle_length``; the wire loop lies in its y-z plane beyond that.
``tool`` (the TCP)
    Origin at the midpoint of the bottom blade. Its rotation columns are
    the three directions of Section 4.4 / Fig. 10:

    - x, the **facing** direction: normal of the loop plane, the direction
      the tool moves in while cutting;
    - y, the **aligning** direction: along the bottom blade;
    - z, the **incline** direction: from the bottom blade up the loop
      towards the handle; along the outward surface normal when cutting.

    In the tool frame the wire loop lies in the plane x = 0: the legs at
    y = +-w/2 from z = depth down to the bottom, the bottom blade along y at
    z = 0, and the handle from z = depth to z = depth + handle_length.
``blade``
    The frame that initialisation puts on the surface (Section 6.2,
    Fig. 17): for the ``bottom`` blade it is the tool frame; for the ``side``
    blade its origin is the middle of the +y leg, its aligning axis runs
    along that leg (+z of the tool) and its incline axis points into the
    loop (-y of the tool), so the leg lies in the surface. A pose of the
    blade frame ``P_wb`` gives the tool pose ``P_wb @ inv(blade_frame)``.

Profiles: ``rect`` (a U of straight wire), ``round`` (straight legs ending in
a semicircle of diameter w), ``half`` (a rect of half the width, the paper's
5 mm flat tool). Lengths are metres inside; cell.json gives millimetres.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field

import numpy as np

from ..core.artefacts import fill_defaults, load_schema
from ..core.config import CELL, pose_matrix
from ..core.errors import UserError

PROFILES = ("rect", "round", "half")
BLADES = ("bottom", "side")
#: Blade codes stored in artefacts (``path_blade`` of poses.npz).
BLADE_INDEX = {"bottom": 0, "side": 1}
#: Segments of the round profile's arc in the centre line that wire points are spaced along: the
#: polyline then lies within 1.5 um of the arc of a 10 mm loop
WIRE_ARC_SEGMENTS = 64
#: m: a sample this close above the straight legs' end still counts as on the bottom blade
#: (rounding of the arc's end point)
BLADE_SPLIT_SLACK_M = 1e-12


def _arc_resample(poly: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """n points evenly spaced by arc length along a polyline (ends included); also their arc parameter."""
    seg = np.linalg.norm(np.diff(poly, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    t = np.linspace(0.0, s[-1], n)
    k = np.clip(np.searchsorted(s, t, side="right") - 1, 0, len(seg) - 1)
    u = (t - s[k]) / np.where(seg[k] > 0, seg[k], 1.0)
    return poly[k] + u[:, None] * (poly[k + 1] - poly[k]), t


@dataclass(frozen=True, eq=False)
class Tool:
    """One loop tool. Build it with :meth:`from_config` from a cell.json ``tools`` entry."""

    name: str
    profile: str
    width: float            #: cutting width w (m)
    depth: float            #: cutting depth: leg length from bottom blade to handle end (m)
    wire_diameter: float    #: (m)
    handle_section: float   #: side of the square handle section (m)
    handle_length: float    #: flange to loop (m)
    mount: np.ndarray = field(repr=False)  #: (4, 4) handle frame in the flange frame
    n_samples: int          #: sample points on the wire (``samples``)

    @classmethod
    def from_config(cls, cfg: dict, field_prefix: str = "tools") -> "Tool":
        """The tool of a cell.json ``tools`` entry; what it leaves out is filled from the schema's
        defaults. ``field_prefix`` locates the entry in errors."""
        root = load_schema(CELL, 1)
        cfg = fill_defaults(cfg, root["$defs"]["tool"], root)
        profile = cfg["profile"]
        if profile not in PROFILES:
            raise UserError(f"unknown tool profile: expected one of {list(PROFILES)}, found {profile!r}",
                            field=f"{field_prefix}.profile")
        for key in ("width_mm", "depth_mm", "wire_diameter_mm", "handle_section_mm", "handle_length_mm"):
            if not (cfg[key] > 0):
                raise UserError(f"expected a positive length, found {cfg[key]!r}", field=f"{field_prefix}.{key}")
        width = cfg["width_mm"] * 1e-3
        if profile == "half":
            width *= 0.5
        depth = cfg["depth_mm"] * 1e-3
        if profile == "round" and depth < 0.5 * width:
            raise UserError(f"a round loop needs depth_mm >= width_mm / 2, found depth {depth * 1e3:g} mm "
                            f"for width {width * 1e3:g} mm", field=f"{field_prefix}.depth_mm")
        return cls(
            name=cfg["name"], profile=profile, width=width, depth=depth,
            wire_diameter=cfg["wire_diameter_mm"] * 1e-3,
            handle_section=cfg["handle_section_mm"] * 1e-3,
            handle_length=cfg["handle_length_mm"] * 1e-3,
            mount=pose_matrix(cfg["mount"]),
            n_samples=int(cfg["samples"]),
        )

    # ------------------------------------------------------------------ frames

    @property
    def handle_to_tool(self) -> np.ndarray:
        """(4, 4) tool frame in the handle frame: a half turn about x, at the bottom blade."""
        T = np.diag([1.0, -1.0, -1.0, 1.0])
        T[2, 3] = self.handle_length + self.depth
        return T

    @property
    def flange_to_tool(self) -> np.ndarray:
        """(4, 4) tool frame (TCP) in the flange frame: what URScript's ``set_tcp`` takes."""
        return self.mount @ self.handle_to_tool

    def blade_frame(self, blade: str) -> np.ndarray:
        """(4, 4) blade frame in the tool frame (see the module docstring).

        Its origin lies on the wire's outer surface, half a wire diameter out
        from the centre line, because that edge is what touches the target:
        a blade frame put on the surface keeps the wire just clear of it
        instead of half a wire deep.
        """
        r = 0.5 * self.wire_diameter
        if blade == "bottom":
            T = np.eye(4)
            T[2, 3] = -r
            return T
        if blade == "side":
            T = np.eye(4)
            T[:3, :3] = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])  # columns x, z, -y
            T[:3, 3] = [0.0, 0.5 * self.width + r, 0.5 * self.straight_leg_bottom + 0.5 * self.depth]
            return T
        raise UserError(f"unknown blade: expected one of {list(BLADES)}, found {blade!r}", field="blade")

    @property
    def straight_leg_bottom(self) -> float:
        """z (tool frame) where the straight legs end: 0 for rect/half, w/2 for round."""
        return 0.5 * self.width if self.profile == "round" else 0.0

    # ---------------------------------------------------------------- geometry

    def centreline(self, arc_segments: int = 16) -> np.ndarray:
        """(M, 3) the wire's centre line in the tool frame, from the top of the +y leg
        down, along the bottom, and up the -y leg."""
        h, d = 0.5 * self.width, self.depth
        if self.profile == "round":
            a = np.linspace(0.0, np.pi, arc_segments + 1)
            arc = np.stack([np.zeros_like(a), h * np.cos(a), h - h * np.sin(a)], axis=1)
            return np.vstack([[[0.0, h, d]], arc, [[0.0, -h, d]]])
        return np.array([[0.0, h, d], [0.0, h, 0.0], [0.0, -h, 0.0], [0.0, -h, d]])

    @property
    def wire_length(self) -> float:
        return float(np.linalg.norm(np.diff(self.centreline(WIRE_ARC_SEGMENTS), axis=0), axis=1).sum())

    def wire_points(self, n: int) -> np.ndarray:
        """(n, 3) points evenly spaced along the wire's centre line, tool frame (m)."""
        return _arc_resample(self.centreline(WIRE_ARC_SEGMENTS), n)[0]

    def samples(self) -> np.ndarray:
        """(S, 3) the tool's sample points (``samples`` of them) along the wire (:meth:`wire_points`)."""
        return self.wire_points(self.n_samples)

    def sample_blades(self) -> np.ndarray:
        """(S,) per sample: 0 on the bottom blade (z below the straight legs' end), 1 on a side leg."""
        z = self.samples()[:, 2]
        return np.where(z <= self.straight_leg_bottom + BLADE_SPLIT_SLACK_M, 0, 1).astype(np.int64)

    def loop_interior(self, spacing: float) -> np.ndarray:
        """(M, 3) points of the plane region the loop encloses (tool frame, x = 0), on a square
        grid of ``spacing`` (m), each at least a wire radius plus a quarter spacing inside the
        wire's centre line and half a spacing below the handle end (:func:`loop_region_sdf`):
        clay that the enclosed region sweeps is cut as surely as clay the wire touches (what the
        gouge check must see)."""
        hw, d = 0.5 * self.width, self.depth
        ny, nz = int(np.floor(2 * hw / spacing)) + 1, int(np.floor(d / spacing)) + 1
        y = -hw + 0.5 * (2 * hw - (ny - 1) * spacing) + spacing * np.arange(ny)
        z = 0.5 * (d - (nz - 1) * spacing) + spacing * np.arange(nz)
        Y, Z = (a.ravel() for a in np.meshgrid(y, z, indexing="ij"))
        inner = loop_region_sdf(self.profile == "round", hw, d, Y, Z) <= -(0.5 * self.wire_diameter + 0.25 * spacing)
        keep = inner & (Z <= d - 0.5 * spacing)
        return np.stack([np.zeros(int(keep.sum())), Y[keep], Z[keep]], axis=1)

    def half_turn_symmetric(self, tol: float = 1e-9) -> bool:
        """True when a half turn about the incline axis (x, y, z) -> (-x, -y, z) maps the wire onto
        itself (the handle lies on that axis): the tool then cuts the same moving either way along
        its facing axis, so a pose and its half-turned twin are interchangeable."""
        S = self.samples()
        T = S * np.array([-1.0, -1.0, 1.0])
        d = np.linalg.norm(T[:, None, :] - S[None, :, :], axis=2).min(axis=1)
        return bool(d.max() <= tol + 1e-6 * self.width)

    def loop_polygon(self, arc_segments: int = 32) -> np.ndarray:
        """(M, 2) closed outline (y, z) of the region the loop encloses in its plane,
        the region that removes clay when the tool sweeps along x."""
        c = self.centreline(arc_segments)
        return c[:, 1:]

    def handle_spheres(self, spacing: float | None = None) -> np.ndarray:
        """(K, 4) spheres [x, y, z, r] in the tool frame that cover the handle (a square
        section of side a, circumscribed radius a / sqrt(2), spaced at most ``spacing``)."""
        a = self.handle_section
        r = a / np.sqrt(2.0)
        spacing = spacing or r
        n = max(2, int(np.ceil(self.handle_length / spacing)) + 1)
        z = np.linspace(self.depth, self.depth + self.handle_length, n)
        return np.stack([np.zeros(n), np.zeros(n), z, np.full(n, r)], axis=1)

    def handle_box(self) -> tuple[np.ndarray, np.ndarray]:
        """(centre (3,), full size (3,)) of the handle as a box aligned with the tool frame."""
        a = self.handle_section
        return (np.array([0.0, 0.0, self.depth + 0.5 * self.handle_length]),
                np.array([a, a, self.handle_length]))

    # -------------------------------------------------------------- provenance

    def describe(self) -> dict:
        """Everything that defines the tool, in metres; stored in artefacts that depend on it."""
        return {
            "name": self.name, "profile": self.profile, "width_m": self.width, "depth_m": self.depth,
            "wire_diameter_m": self.wire_diameter, "handle_section_m": self.handle_section,
            "handle_length_m": self.handle_length, "mount": np.round(self.mount, 12).tolist(),
            "samples": self.n_samples,
        }

    def fingerprint(self) -> str:
        """sha256 of :meth:`describe`: later stages refuse poses made with another tool."""
        return hashlib.sha256(json.dumps(self.describe(), sort_keys=True).encode()).hexdigest()


def select_tool(tools: dict[str, "Tool"], name: str | None, file=None, field: str = "tool") -> "Tool":
    """The tool called ``name`` (the first tool when ``name`` is None); an unknown name is a UserError.

    A design names one tool for the whole job (``tool``) or one per patch
    (``patches.<name>.tool``, Section 7.3); :func:`sculpt.core.config.patch_settings`
    resolves that fallback, this picks the tool.
    """
    if not tools:
        raise UserError("no tools defined", file=file, field="tools")
    if name is None:
        return next(iter(tools.values()))
    if name not in tools:
        raise UserError(f"unknown tool {name!r}: the cell defines {', '.join(tools)}", file=file, field=field)
    return tools[name]


def describe_tools(tools: dict[str, "Tool"]) -> list[dict]:
    """``Tool.describe()`` plus ``fingerprint`` of every tool, in order: the ``tools`` meta field."""
    return [{**t.describe(), "fingerprint": t.fingerprint()} for t in tools.values()]


def check_tools(recorded: list[dict], tools: dict[str, "Tool"], file=None, other=None) -> None:
    """Refuse an artefact whose recorded tools (meta ``tools``) differ from the cell's tools of the
    same name (another geometry, or missing from the cell). ``file`` is the artefact, ``other`` the cell."""
    for i, rec in enumerate(recorded):
        name = rec.get("name")
        where = f" (cell {other})" if other else ""
        if name not in tools:
            raise UserError(f"made with tool {name!r}, which the cell does not define{where}",
                            file=file, field=f"tools[{i}]")
        if tools[name].fingerprint() != rec.get("fingerprint"):
            raise UserError(f"made with another geometry of tool {name!r} than the cell's{where}: "
                            f"fingerprint {str(rec.get('fingerprint'))[:12]} vs {tools[name].fingerprint()[:12]}",
                            file=file, field=f"tools[{i}].fingerprint")


def _box_sdf(y, z, cz, hy, hz):
    """Signed distance to the rectangle |y| <= hy, |z - cz| <= hz (in place on temporaries)."""
    qy = np.abs(y)
    qy -= hy
    qz = z - cz
    np.abs(qz, out=qz)
    qz -= hz
    inside = np.maximum(qy, qz)
    np.minimum(inside, 0.0, out=inside)
    np.maximum(qy, 0.0, out=qy)
    np.maximum(qz, 0.0, out=qz)
    out = np.hypot(qy, qz, out=qy)
    out += inside
    return out


def loop_region_sdf(round_: bool, hw: float, d: float, y: np.ndarray, z: np.ndarray) -> np.ndarray:
    """Signed distance (m, same shape as y) in the loop plane to the region a loop encloses,
    negative inside: the rectangle |y| <= hw, 0 <= z <= d (``rect``, ``half``), or for ``round``
    the same above z = hw closed below by the half disc of radius hw centred at (0, hw)."""
    if not round_:
        return _box_sdf(y, z, 0.5 * d, hw, 0.5 * d)
    disc = np.hypot(y, z - hw) - hw
    outside = np.minimum(_box_sdf(y, z, 0.5 * (hw + d), hw, 0.5 * (d - hw)), disc)
    # inside the union, the nearest boundary is the top, a leg (above the disc's centre) or the arc
    depth = np.minimum(d - z, np.where(z >= hw, hw - np.abs(y), -disc))
    return np.where(outside < 0, -depth, outside)


def pose_matrices(position: np.ndarray, rotation: np.ndarray) -> np.ndarray:
    """(N, 4, 4) homogeneous tool poses from positions (N, 3) (m) and rotations (N, 3, 3)."""
    T = np.zeros((len(position), 4, 4))
    T[:, :3, :3] = rotation
    T[:, :3, 3] = position
    T[:, 3, 3] = 1.0
    return T


def tools_from_cell(cell: dict) -> dict[str, Tool]:
    """Every tool of a loaded cell.json by name, in file order."""
    out = {}
    for i, cfg in enumerate(cell["tools"]):
        try:
            out[cfg["name"]] = Tool.from_config(cfg, field_prefix=f"tools[{i}]")
        except UserError as e:
            raise e.located(file=cell.get("_path"))
    return out
