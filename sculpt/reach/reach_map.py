"""The reach map of a target: per face, whether the cell holds the tool on it clear, and why not.

The faces are sampled (:func:`.poses.face_samples`), each sample is searched with its patch's
tool, blade, lead and tilt (:func:`.search.search`), and every face takes its sample's verdict.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .poses import Samples, face_samples
from .reasons import PEDESTAL_JOIN, area_summary, reason_of_stage
from .search import Settings, Verdict, search


@dataclass(frozen=True)
class PatchTooling:
    """What one patch cuts with: the tool, the blade tried first, lead and tilt (rad)."""

    tool: object
    blade: int
    lead: float
    tilt: float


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
