"""What a style is: its name, its generator, and what init-paths checks of the paths it makes.

A style module (one per style in this package) declares its generator with
:func:`style`, which registers it by name in :data:`REGISTRY`. A generator
takes a :class:`StyleInput` (the patch and its resolved settings, SI units)
and returns a :class:`~sculpt.paths.patch.PatchPaths`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from ...geometry.surface import SurfaceDistance
from ..patch import PatchMesh, PatchPaths


@dataclass
class Target:
    """The whole target mesh a job's patches lie on.

    V (n, 3) m, F (m, 3); lo, hi (3,): its bounding box (m). ``distance``:
    closest-point queries to it, built on first use (only roughing asks) and
    shared by every patch of the job.
    """

    V: np.ndarray
    F: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    _distance: SurfaceDistance | None = field(default=None, repr=False)

    @classmethod
    def of(cls, V: np.ndarray, F: np.ndarray) -> "Target":
        return cls(V, F, V.min(axis=0), V.max(axis=0))

    @property
    def distance(self) -> SurfaceDistance:
        if self._distance is None:
            self._distance = SurfaceDistance(self.V, self.F)
        return self._distance


@dataclass(frozen=True)
class StyleInput:
    """One patch's settings as a style reads them (design.json ``$defs.patch``, defaults filled, in SI units)."""

    patch: PatchMesh
    style: dict                   #: the patch's ``style`` object (lengths in mm, as in design.json)
    width: float                  #: m, tool width
    tool_depth: float             #: m, the tool's cutting depth
    n_paths: int | None
    spacing: float | None         #: m, largest spacing of neighbouring paths
    min_overlap: float            #: fraction of the tool width
    step: float                   #: m, largest step between path points
    path_order: str
    max_turn: float               #: rad, largest normal turn between path points
    mesh_to_workpiece: np.ndarray  #: (4, 4) design points (mesh coordinates) to workpiece metres
    target: Target


def core_coverage_surface(res: PatchPaths, V: np.ndarray, F: np.ndarray, core: np.ndarray):
    """The surface a style's coverage is measured on: the patch's core faces ``core`` of the
    target (V, F), covered by all its paths. Returns (vertices, faces, polylines)."""
    return V, F[core], [p.points for p in res.paths]


@dataclass(frozen=True)
class Style:
    """A toolpath style: ``name`` (design.json ``style.kind``) and ``generate``.

    needs_boundary : the style needs the patch's boundary loop and cutting points (a disk patch)
    warn_coverage : a coverage below init-paths' threshold is warned (styles meant to cover the patch)
    warn_overlap : a neighbour overlap below ``min_overlap`` is warned (styles that space by overlap)
    coverage_surface : (paths, V, F, core faces) -> (vertices, faces, polylines) the coverage is
        measured on (default :func:`core_coverage_surface`)
    """

    name: str
    generate: Callable[[StyleInput], PatchPaths]
    needs_boundary: bool = True
    warn_coverage: bool = False
    warn_overlap: bool = False
    coverage_surface: Callable = core_coverage_surface


#: Every declared style, by name (filled as the style modules are imported).
REGISTRY: dict[str, Style] = {}


def style(name: str, **checks):
    """Declare the decorated function the generator of style ``name`` (``checks``: the other
    fields of :class:`Style`) and register it in :data:`REGISTRY`."""
    def declare(generate: Callable[[StyleInput], PatchPaths]) -> Callable[[StyleInput], PatchPaths]:
        if name in REGISTRY:
            raise ValueError(f"style {name!r} is declared twice")
        REGISTRY[name] = Style(name, generate, **checks)
        return generate
    return declare
