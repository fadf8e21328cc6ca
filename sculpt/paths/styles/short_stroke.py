"""The short-stroke style: straight strokes of ratio 1.5-3 along an alignment map
(:func:`..strokes.strokes`): ``radial`` (away from a centre point), ``contour`` (along lines of
equal boundary distance) or ``field`` (along the harmonic isolines)."""

from __future__ import annotations

from ..patch import PatchPaths
from ..strokes import centre_spacing, strokes, workpiece_centre
from .style import StyleInput, style


@style("short-stroke")
def short_stroke_paths(job: StyleInput) -> PatchPaths:
    s = job.style
    return strokes(job.patch, job.width, s["ratio"], centre_spacing(s["spacing_mm"], job.width, job.min_overlap),
                   "aligned", s["alignment"], workpiece_centre(s.get("center"), job.mesh_to_workpiece), s["seed"],
                   job.step, job.max_turn)
