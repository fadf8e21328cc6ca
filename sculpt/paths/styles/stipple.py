"""The stipple style: scoops of length ``ratio * width`` (about 1) centred on a Poisson-disk set
over the patch, in random or aligned directions (:func:`..strokes.strokes`)."""

from __future__ import annotations

from ..patch import PatchPaths
from ..strokes import centre_spacing, strokes, workpiece_centre
from .style import StyleInput, style


@style("stipple")
def stipple_paths(job: StyleInput) -> PatchPaths:
    s = job.style
    return strokes(job.patch, job.width, s["ratio"], centre_spacing(s["spacing_mm"], job.width, job.min_overlap),
                   s["direction"], s["align"], workpiece_centre(s.get("center"), job.mesh_to_workpiece), s["seed"],
                   job.step, job.max_turn)
