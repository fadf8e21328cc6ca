"""The whole simulation on plain arrays: stock, sweep, carved surface, fidelity.

:func:`carve` is what the ``simulate`` stage and the benchmark call. Settings
are the ``simulate`` section of cell.json (millimetres and degrees, defaults
filled in by :func:`sculpt.core.config.load_cell`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..core import log
from ..core.artefacts import fill_defaults, load_schema
from ..core.config import CELL
from ..core.errors import UserError
from ..geometry.grid import BrickGrid
from ..geometry.mesh_out import extract_surface
from ..geometry.pedestal import Pedestal, StemAndTarget
from ..geometry.stock import BRICK, build_stock
from ..geometry.surface import SurfaceDistance, face_normals
from ..robot.tool import Tool
from .fidelity import carved_at, fidelity
from .sweep import LoopProfile, SweepResult, segments_near, substeps, sweep, thin_poses

MM = 1e-3


def _schema_defaults() -> dict:
    """cell.json's ``simulate`` section when nothing is given: every default, from the schema."""
    root = load_schema(CELL, 1)
    return fill_defaults({}, root["$defs"]["simulate"], root)


#: the cell.json ``simulate`` defaults (read from the schema), for callers without a cell
#: (tests, benchmarks)
DEFAULTS = _schema_defaults()

#: a timed trajectory samples the motion every control period, far closer than the sweep needs:
#: it moves the loop along straight screw motions between the samples it keeps, which stay close
#: to the sampled curve when they are at most this many voxels (but at least THIN_STEP_MIN_MM)
#: and THIN_TURN_DEG apart
THIN_STEP_VOXELS = 4
THIN_STEP_MIN_MM = 2.0
THIN_TURN_DEG = 2.0


@dataclass
class Simulation:
    """Result of :func:`carve`.

    grid : the carved band grid
    result : the sweep (removed voxels per sub-step)
    step_tool : (K,) tool index of each sub-step
    breaks_at_step : (K,) True where a sub-step does not continue the previous one
    V, F : the carved surface (m)
    figures : the fidelity figures (see :func:`sculpt.simulate.fidelity.fidelity`)
    poses_used : number of input poses after thinning
    stock_at : points (N, 3) -> exact stock value (m)
    """

    grid: BrickGrid
    result: SweepResult
    step_tool: np.ndarray
    breaks_at_step: np.ndarray
    V: np.ndarray
    F: np.ndarray
    figures: dict
    poses_used: int
    stock_at: object = None

    def deviation(self, P: np.ndarray, on_target: bool = False) -> np.ndarray:
        """Signed distance (N,) from points P (N, 3) to the carved surface, negative in clay (m);
        ``on_target``: the points lie on the target surface."""
        return carved_at(self.grid, P, lambda X: self.stock_at(X, on_target=on_target))


def check_stock(settings: dict, tools: list[Tool], used: np.ndarray) -> None:
    """The stock thickness must not exceed the cutting depth of any tool that cuts (Section 6.1)."""
    depth = min(tools[i].depth for i in np.unique(used)) if len(used) else min(t.depth for t in tools)
    if settings["stock_mesh"] is None and settings["stock_mm"] * MM > depth + 1e-12:
        raise UserError(f"stock thickness {settings['stock_mm']:g} mm exceeds the cutting depth "
                        f"{depth * 1e3:g} mm of the tool: the roughed stock must lie within the loop's depth",
                        field="simulate.stock_mm")


#: most band voxels a simulation may hold (two float32 fields: about 1.2 GiB)
MAX_BAND_VOXELS = 150_000_000
#: voxels the band's bricks add to its thickness: on each side up to a voxel and a brick's
#: diagonal, 2 (1 + sqrt(3) BRICK) in all, about 4 BRICK
BAND_SLACK_VOXELS = 4 * BRICK
#: the voxel size suggested when the grid is too large leaves this factor of room below the limit
SUGGESTION_HEADROOM = 1.1


def check_grid_size(V: np.ndarray, F: np.ndarray, settings: dict, cut_depth: float) -> None:
    """Refuse a voxel size whose band (target area times band thickness) would not fit in memory."""
    h = settings["voxel_mm"] * MM
    outer = cut_depth if settings["stock_mesh"] is not None else settings["stock_mm"] * MM
    area = float(face_normals(V, F)[1].sum())
    est = area * (outer + settings["below_mm"] * MM + BAND_SLACK_VOXELS * h) / h ** 3
    if est > MAX_BAND_VOXELS:
        h_min = (area * (outer + settings["below_mm"] * MM) / MAX_BAND_VOXELS) ** (1 / 3)
        raise UserError(f"a {settings['voxel_mm']:g} mm grid needs about {est / 1e6:.0f} M voxels for this "
                        f"{area * 1e4:.0f} cm^2 target (limit {MAX_BAND_VOXELS / 1e6:.0f} M): use voxel_mm >= "
                        f"{np.ceil(h_min * 1e4 * SUGGESTION_HEADROOM) / 10:g}", field="simulate.voxel_mm")


def fidelity_thresholds(settings: dict) -> dict:
    """The thresholds of :func:`sculpt.simulate.fidelity.fidelity` (m) from a ``simulate`` section (mm)."""
    return dict(below=settings["below_mm"] * MM, within=settings["within_mm"] * MM, gouge=settings["gouge_mm"] * MM,
                touch=settings["touch_mm"] * MM, sample=settings["sample_mm"] * MM,
                seam_radius=settings["seam_radius_mm"] * MM)


@dataclass
class _Setup:
    """A simulation ready to sweep: the stock grid, the loop profiles and the sub-steps."""

    cfg: dict
    target: SurfaceDistance
    grid: BrickGrid
    profiles: list
    steps: object
    step_tool: np.ndarray
    near: float
    cut_depth: float
    kept: np.ndarray             #: (N,) index of each swept pose in the poses given
    solid: object                #: the stock's solid: the target, or the target and a pedestal's stem


def _setup(V, F, poses, breaks, pose_tool, tools, settings, stock_surface, dense, pedestal=None) -> _Setup:
    cfg = {**DEFAULTS, **(settings or {})}
    h = cfg["voxel_mm"] * MM
    pose_tool = np.asarray(pose_tool, dtype=np.int64)
    breaks = np.asarray(breaks, dtype=bool).copy()
    if len(breaks):
        breaks[0] = True
    check_stock(cfg, tools, pose_tool)
    kept = np.arange(len(poses))
    if dense and len(poses) > 2:
        change = breaks | np.r_[True, pose_tool[1:] != pose_tool[:-1]]
        kept = thin_poses(poses, change,
                          step=min(cfg["max_step_mm"] * MM, max(THIN_STEP_VOXELS * h, THIN_STEP_MIN_MM * MM)),
                          turn=np.radians(min(cfg["max_turn_deg"], THIN_TURN_DEG)))
        log.info(f"simulate: {len(kept)} of {len(poses)} trajectory samples kept")
        poses, pose_tool, breaks = poses[kept], pose_tool[kept], breaks[kept]     # breaks are always kept
    check_grid_size(V, F, cfg, min(t.depth for t in tools))
    target = SurfaceDistance(V, F)
    log.info("simulate: stock")
    cut_depth = min(t.depth for t in tools)
    # a pedestal's stem is clay of the stock too, at its final shape
    solid = target if pedestal is None else StemAndTarget(target, pedestal, cfg["stock_mm"] * MM)
    grid = build_stock(solid, h, cfg["stock_mm"] * MM, cfg["below_mm"] * MM,
                       stock_surface=stock_surface, cut_depth=cut_depth)
    tool_reach = max(float(np.hypot(t.depth + t.wire_diameter, 0.5 * t.width + t.wire_diameter)) for t in tools)
    wire = max(0.5 * t.wire_diameter for t in tools)
    profiles = [LoopProfile.from_tool(t) for t in tools]
    corners = np.stack([p.corners() for p in profiles])[pose_tool] if len(poses) else np.zeros((0, 8, 3))
    near = cfg["touch_mm"] * MM + h
    relevant = segments_near(grid, poses, corners, tool_reach, near + h)
    steps = substeps(poses, breaks, h, cfg["max_step_mm"] * MM, np.radians(cfg["max_turn_deg"]), tool_reach, wire,
                     relevant=relevant)
    step_tool = pose_tool[steps.segment] if len(steps.segment) else np.zeros(0, dtype=np.int64)
    return _Setup(cfg, target, grid, profiles, steps, step_tool, near, cut_depth, np.asarray(kept), solid)


def carve(V: np.ndarray, F: np.ndarray, face_label: np.ndarray, patch_names: list[str],
          poses: np.ndarray, breaks: np.ndarray, pose_tool: np.ndarray, tools: list[Tool],
          settings: dict | None = None, stock_surface: SurfaceDistance | None = None,
          dense: bool = False, reach: tuple[np.ndarray, tuple[str, ...]] | None = None,
          pedestal: Pedestal | None = None) -> Simulation:
    """Simulate the carving of the target (V, F) by the tool poses.

    Parameters
    ----------
    V, F : target mesh, workpiece frame (m)
    face_label : (F,) patch of each face; patch_names : name of each patch id
    poses : (N, 4, 4) TCP poses relative to the workpiece, in motion order
    breaks : (N,) bool, True where pose i starts a new, unconnected motion (a path start)
    pose_tool : (N,) index into ``tools`` of the tool at each pose
    tools : the tools
    settings : cell.json ``simulate`` (mm, deg); missing keys take :data:`DEFAULTS`
    stock_surface : a closed stock mesh's distance queries (else the offset stock)
    dense : the poses are densely sampled (a timed trajectory): thin them first
    reach : (reason per face (F,), reason names) of a reach map: the fidelity figures then split
        the untouched area into unreachable and reachable (:func:`~sculpt.simulate.fidelity.reach_figures`)
    pedestal : the stem the model stands on (its clay is in the stock); the faces it joins (label
        -1) are reported apart in the fidelity figures
    """
    su = _setup(V, F, poses, breaks, pose_tool, tools, settings, stock_surface, dense, pedestal)
    cfg, grid, steps, step_tool = su.cfg, su.grid, su.steps, su.step_tool
    log.info(f"simulate: sweeping {len(steps.segment)} sub-steps of {len(su.kept)} poses")
    result = sweep(grid, su.profiles, steps, near=su.near, tool_of_step=step_tool)
    log.info("simulate: carved surface")
    Vc, Fc = extract_surface(grid)
    brk = steps.breaks
    stock_at = _stock_function(su.solid, cfg["stock_mm"] * MM, stock_surface, su.cut_depth)
    figures = fidelity(grid, su.target, face_label, patch_names, result, brk, **fidelity_thresholds(cfg),
                       stock_at=lambda P: stock_at(P, on_target=True), reach=reach,
                       join=None if pedestal is None else np.asarray(face_label) < 0)
    return Simulation(grid=grid, result=result, step_tool=step_tool, breaks_at_step=brk, V=Vc, F=Fc,
                      figures=figures, poses_used=len(su.kept), stock_at=stock_at)


def carve_stages(V: np.ndarray, F: np.ndarray, poses: np.ndarray, breaks: np.ndarray, pose_tool: np.ndarray,
                 tools: list[Tool], stops, settings: dict | None = None,
                 stock_surface: SurfaceDistance | None = None, dense: bool = False):
    """The carved surface as it grows: for each ``stops[j]`` (ascending pose counts), the surface
    (Vc, Fc) after the motion through ``poses[:stops[j]]``; one sweep, the surface extracted at
    every stop. Arguments as :func:`carve`."""
    su = _setup(V, F, poses, breaks, pose_tool, tools, settings, stock_surface, dense)
    steps = su.steps
    # the sub-steps of the motion up to each stop; a motion split at a stop is swept as two, the
    # loop's extent at the stop closing both (where the tool is at that moment)
    kept_before = np.searchsorted(su.kept, np.asarray(stops, dtype=np.int64), side="left")
    ends = np.searchsorted(steps.segment, np.maximum(kept_before - 1, 0), side="left")
    ends[np.asarray(stops) >= len(poses)] = len(steps.segment)
    done = 0
    for end in np.maximum.accumulate(ends).tolist():
        if end > done:
            part = type(steps)(steps.start[done:end], steps.end[done:end], steps.segment[done:end])
            sweep(su.grid, su.profiles, part, near=su.near, tool_of_step=su.step_tool[done:end])
            done = end
        yield extract_surface(su.grid)


def table_turns(table: np.ndarray, stop: np.ndarray | None = None, step_rad: float | None = None) -> np.ndarray:
    """(N,) bool: the poses of a motion that the table's turn with the arm at rest reaches (the
    trajectory's ``stop``; in timed samples, where the table angle ``table`` (N,) rad jumps by
    more than half a grid step ``step_rad`` between two samples, which no motion at rest does).

    The tool's way there relative to the workpiece is an arc round the table's axis, which the
    optimiser and the exporter keep clear of the workpiece, not the chord between the two poses
    that a sweep would carve: :func:`carve` takes them as breaks."""
    out = np.zeros(len(table), bool)
    if stop is not None:
        out |= np.asarray(stop, bool)
    if step_rad:
        out[1:] |= np.abs(np.diff(table)) > 0.5 * step_rad
    return out


def _stock_function(target: SurfaceDistance, stock: float, stock_surface, cut_depth: float):
    """points (N, 3) -> exact stock value (negative in clay, m), as :func:`build_stock` defines it;
    ``on_target``: the points lie on the target (its distance there is 0, no query needed)."""
    def at(P, on_target: bool = False):
        d = np.zeros(len(P)) if on_target else target.signed(P)[0]
        if stock_surface is None:
            return d - stock
        ds, *_ = stock_surface.signed(P)
        return np.maximum(ds, d - cut_depth)
    return at
