"""The reach map of a target: per face, whether the cell holds the tool on it clear, and why not.

The faces are sampled (:func:`.poses.face_samples`), each sample is searched with its patch's
tool, blade, lead and tilt (:func:`.search.search`), and every face takes its sample's verdict.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..core.artefacts import schema_defaults
from ..core.config import patch_settings
from ..robot.tool import BLADE_INDEX, BLADES, select_tool
from .poses import Samples, face_samples, turntable_angles
from .reasons import PEDESTAL_JOIN, area_summary, reason_of_stage
from .search import Settings, Verdict, search


@dataclass(frozen=True)
class PatchTooling:
    """What one patch cuts with: the tool, the blade tried first, lead and tilt (rad)."""

    tool: object
    blade: int
    lead: float
    tilt: float


def patch_tooling(names: list, design: dict | None, tools: dict, design_path=None) -> list:
    """A :class:`PatchTooling` per patch name, from the design's patch settings (or the schema's
    without a design); an unknown tool is refused naming ``design_path``."""
    out = []
    for name in names:
        st = patch_settings(design, name) if design is not None else schema_defaults("sculpt.design", 1, "patch")
        tool = select_tool(tools, st.get("tool"), file=design_path, field=f"patches.{name}.tool")
        out.append(PatchTooling(tool, BLADE_INDEX[st["blade"]], float(np.radians(st["lead_deg"])),
                                float(np.radians(st["tilt_deg"]))))
    return out


def search_settings(cell, reach: dict, optimise: dict) -> Settings:
    """The search on ``cell`` of cell.json's ``reach`` settings (rolls, turntable_step_deg,
    blades, margin_mm) and its ``optimise`` section: the seed's tilt magnitudes
    (seed_tilt_deg, 0 first) and the tool's margin from the obstacles (tool_obstacle_margin_m)."""
    tilts = (0.0,) + tuple(float(np.radians(t)) for t in sorted({abs(x) for x in optimise["seed_tilt_deg"]} - {0.0}))
    blades = BLADES if reach["blades"] == "both" else BLADES[:1]
    return Settings(rolls=int(reach["rolls"]), tilts=tilts, angles=turntable_angles(cell, reach["turntable_step_deg"]),
                    blades=tuple(blades), margin=reach["margin_mm"] * 1e-3,
                    tool_margin=float(optimise["tool_obstacle_margin_m"]))


def sample_spacing(reach: dict, tooling: list) -> float:
    """Distance (m) between the samples searched: ``reach['spacing_mm']``, or half the narrowest
    tool's width when it is null."""
    return reach["spacing_mm"] * 1e-3 if reach["spacing_mm"] else 0.5 * min(t.tool.width for t in tooling)


@dataclass
class ReachMap:
    """Per face (F faces): reachable (F,) bool, reason (F,) int8 (:data:`.reasons.REASONS`), the
    best configuration q (F, nq), its turntable angle (F,) rad and blade code (F,); and the
    samples with their verdicts."""

    samples: Samples
    verdict: Verdict
    reachable: np.ndarray
    reason: np.ndarray
    q: np.ndarray
    angle: np.ndarray
    blade: np.ndarray


def reach_map(cell, clay, V: np.ndarray, F: np.ndarray, face_label: np.ndarray, tooling: list,
              spacing: float, settings: Settings) -> ReachMap:
    """The reach map of the target V (n, 3), F (m, 3) (workpiece frame, m) on ``clay`` (its Clay)
    for patches ``face_label`` (m,) cut with ``tooling`` (a :class:`PatchTooling` per patch),
    samples ``spacing`` (m) apart. Faces of no patch (label -1: a pedestal's join) are not
    searched; their reason is ``pedestal_join``."""
    smp = face_samples(V, F, spacing)
    patch = np.asarray(face_label, dtype=np.int64)[smp.face]
    verdict = Verdict.empty(len(smp.face), cell.nq)
    tools = {}
    for p, t in enumerate(tooling):
        tools.setdefault(t.tool.name, []).append(p)
    for name, patches in tools.items():
        rows = np.flatnonzero(np.isin(patch, patches))
        if not len(rows):
            continue
        pt = patch[rows]
        blade = np.array([tooling[p].blade for p in pt], dtype=np.int8)
        lead = np.array([tooling[p].lead for p in pt])
        tilt = np.array([tooling[p].tilt for p in pt])
        got = search(cell, tooling[patches[0]].tool, clay, smp.position[rows], smp.normal[rows], blade, lead, tilt,
                     settings)
        verdict.take(rows, got)
    per_face = smp.face_sample
    reason = reason_of_stage(verdict.stage)[per_face]
    reason[np.asarray(face_label) < 0] = PEDESTAL_JOIN
    return ReachMap(samples=smp, verdict=verdict, reachable=reason == 0, reason=reason, q=verdict.q[per_face],
                    angle=verdict.angle[per_face], blade=verdict.blade[per_face])


def summary(rm: ReachMap, face_label: np.ndarray, patch_names: list) -> dict:
    """Areas per reason overall and per patch (:func:`.reasons.area_summary`), and sample counts."""
    area = rm.samples.area
    label = np.asarray(face_label, dtype=np.int64)
    return {"overall": {**area_summary(area, rm.reason), "faces": int(len(area)), "samples": int(len(rm.samples.face))},
            "patches": [{"name": name, **area_summary(area[label == p], rm.reason[label == p]),
                         "faces": int((label == p).sum())} for p, name in enumerate(patch_names)]}
