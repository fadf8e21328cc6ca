"""Which way up, and how high on a pedestal, a model is best carved in a given cell.

Each candidate *mounting* (the design's ``up`` axis, a tilt of it (``up_tilt_deg``) and a
pedestal of a given height, or the design's own mounting) places the model as decompose does
(:func:`sculpt.geometry.pedestal.place_model`), cleans it, and maps the cell's reach on it
(:func:`.reach_map.reach_map`, on the workpiece with the stem). A candidate's figure is its *target reachable fraction*: the area
the cell reaches as a fraction of the target outside the stem's join (the join is no target).
Every face is searched with the tooling of the design's ``patches['*']`` settings (the strokes'
patches are not grown for the comparison), at the sample spacing the caller gives: a coarse
one keeps the comparison fast, and only the figures' ranking is asked of it.

A stem's diameter is the first of the ones given whose footprint fits under the model at its
lowest point; a mounting none fits, or in which the model would reach down to the turntable
beside the stem, is refused and reported with decompose's reason. The best mounting has the
largest figure; of equal figures the design's own wins, then the lowest stem (the stiffest), then
the least tilt, then the earlier candidate, so the choice is deterministic.
"""

from __future__ import annotations

import copy
import time
from dataclasses import dataclass

import numpy as np

from ..core import log
from ..core.artefacts import schema_defaults
from ..core.errors import UserError
from ..geometry.clay import Clay
from ..geometry.mesh import apply_transform, clean_mesh
from ..geometry.pedestal import place_model
from .reach_map import PatchTooling, reach_map
from .reasons import PEDESTAL_JOIN, REASONS, area_summary
from .search import Settings

#: the six axes a mesh can stand on (design.json ``up``)
UPS = ("z", "-z", "x", "-x", "y", "-y")


@dataclass(frozen=True)
class Mounting:
    """A candidate: the ``up`` axis, its ``tilt_deg`` (design.json ``up_tilt_deg``) and the stem's
    ``height_mm``, or the design's own mounting (``own``: its up, tilt, placement and pedestal as
    they are)."""

    up: str
    height_mm: float | None = None
    own: bool = False
    tilt_deg: tuple = (0.0, 0.0)


@dataclass
class Outcome:
    """What one mounting gives: the design fields it sets (``up``, ``placement``,
    ``base_height_mm``, ``pedestal``), the reach map's area summary (:func:`.reasons.area_summary`),
    its target reachable fraction, or why it is refused; and the seconds it took."""

    mounting: Mounting
    fields: dict
    figures: dict | None = None
    target_reachable_fraction: float = 0.0
    refused: str | None = None
    seconds: float = 0.0


def mounting_fields(design: dict, mounting: Mounting, diameter_mm: float | None) -> dict:
    """The design fields (defaults filled) that a mounting sets: the design's own, or ``up``, its
    tilt (None: none) and a pedestal of ``height_mm`` and ``diameter_mm`` (the design's pedestal's
    other fields, else the schema's) standing the model with placement base."""
    if mounting.own:
        return {k: copy.deepcopy(design.get(k)) for k in ("up", "up_tilt_deg", "placement", "base_height_mm",
                                                          "pedestal")}
    ped = {**schema_defaults("sculpt.design", 1, "pedestal"), **copy.deepcopy(design.get("pedestal") or {})}
    ped.update(height_mm=float(mounting.height_mm), diameter_mm=float(diameter_mm))
    tilt = [float(t) for t in mounting.tilt_deg] if any(mounting.tilt_deg) else None
    return {"up": mounting.up, "up_tilt_deg": tilt, "placement": "base", "base_height_mm": 0.0, "pedestal": ped}


def mounted_reach(V_raw: np.ndarray, F_raw: np.ndarray, design: dict, cell, stock: float, tooling: PatchTooling,
                  spacing: float, settings: Settings) -> dict:
    """The reach map's area summary of the model (V_raw, F_raw in its own coordinates) mounted as
    ``design`` (defaults filled) says, every face with ``tooling``, samples ``spacing`` (m) apart,
    on the workpiece of ``stock`` (m) with its stem; plus ``target_reachable_fraction``."""
    T, stem = place_model(V_raw, F_raw, design)
    clean = clean_mesh(apply_transform(T, V_raw), F_raw, hole_fraction=design["fill_holes_fraction"])
    V, F = clean.vertices, clean.faces
    label = np.zeros(len(F), np.int64)
    if stem is not None:
        label[stem.join_faces(V, F)] = -1
    rm = reach_map(cell, Clay(V, F, stock, stem), V, F, label, [tooling], spacing, settings)
    figures = area_summary(rm.samples.area, rm.reason)
    target = figures["area_m2"] - figures["area_m2_by_reason"][REASONS[PEDESTAL_JOIN]]
    figures["target_reachable_fraction"] = figures["area_m2_by_reason"]["reachable"] / target if target > 0 else 0.0
    return figures


def candidates(ups, heights_mm, tilts_deg=()) -> list[Mounting]:
    """The design's own mounting first, then every up axis, untilted and tilted by each of
    ``tilts_deg`` both ways about x and about y, on a stem of every height."""
    tilts = [(0.0, 0.0)] + [t for a in tilts_deg if a for t in ((a, 0.0), (-a, 0.0), (0.0, a), (0.0, -a))]
    return [Mounting("own", own=True)] + [Mounting(u, float(h), tilt_deg=(float(t[0]), float(t[1])))
                                          for u in ups for t in tilts for h in heights_mm]


def compare(V_raw: np.ndarray, F_raw: np.ndarray, design: dict, cell, stock: float, tooling: PatchTooling,
            spacing: float, settings: Settings, mountings: list, diameters_mm) -> list[Outcome]:
    """The outcome of every mounting (see the module), in their order; one progress step each."""
    bar = log.Progress("orient", len(mountings))
    out = []
    for m in mountings:
        t0 = time.perf_counter()
        outcome = _try_diameters(V_raw, F_raw, design, cell, stock, tooling, spacing, settings, m,
                                 [None] if m.own else list(diameters_mm))
        outcome.seconds = time.perf_counter() - t0
        out.append(outcome)
        what = outcome.refused or f"{100 * outcome.target_reachable_fraction:.1f} % of the target reachable"
        log.info(f"orient: {describe(outcome)}: {what} ({outcome.seconds:.1f} s)")
        bar.update(1, describe(outcome))
    bar.close()
    return out


def _try_diameters(V_raw, F_raw, design, cell, stock, tooling, spacing, settings, m: Mounting, diameters) -> Outcome:
    """The outcome of mounting ``m`` on the first of ``diameters`` that decompose accepts."""
    refused = None
    for d in diameters:
        fields = mounting_fields(design, m, d)
        try:
            figures = mounted_reach(V_raw, F_raw, {**design, **fields}, cell, stock, tooling, spacing, settings)
        except UserError as e:
            refused = f"{e.field}: {e.message}" if e.field else e.message
            if e.field != "pedestal.diameter_mm":
                break
            continue
        return Outcome(m, fields, figures, figures["target_reachable_fraction"])
    return Outcome(m, mounting_fields(design, m, diameters[-1]), refused=refused)


def best(outcomes: list[Outcome]) -> int:
    """Index of the outcome with the largest target reachable fraction; of equals the design's own,
    then the lowest stem, then the first. The first outcome when every one is refused."""
    ok = [i for i, o in enumerate(outcomes) if o.refused is None]
    if not ok:
        return 0

    def rank(i):
        o = outcomes[i]
        return (-o.target_reachable_fraction, not o.mounting.own, o.mounting.height_mm or 0.0,
                float(np.hypot(*o.mounting.tilt_deg)), i)
    return min(ok, key=rank)


def describe(o: Outcome) -> str:
    """A mounting in words: 'as designed (up z, ...)' or 'up -x on a 40 mm cylinder stem 12 mm wide'."""
    f = o.fields
    ped = f.get("pedestal")
    if o.mounting.own:
        mount = (f"on a {ped['height_mm']:g} mm {ped['shape']} stem" if ped else
                 f"placement {f['placement']}, base {f['base_height_mm']:g} mm")
        return f"as designed (up {f['up']}{_tilt(f)}, {mount})"
    return f"up {f['up']}{_tilt(f)} on a {ped['height_mm']:g} mm {ped['shape']} stem {ped['diameter_mm']:g} mm wide"


def _tilt(fields: dict) -> str:
    t = fields.get("up_tilt_deg")
    return f" tilted {t[0]:g}, {t[1]:g} deg" if t else ""
