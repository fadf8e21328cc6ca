"""The toolpath styles of a patch (Section 4.3, Section 7.1 Table 2; roughing, Section 6.1).

One module per style; each declares its name and generator with
:func:`.style.style`, and every module of this package is imported here, so
:data:`STYLES` holds them all by name.
Adding a style is adding a module (and its ``style`` branch in
schemas/design.v1.schema.json, which holds its fields and their defaults).

- :mod:`.isoline` isolines of the harmonic field of eq. (1)
- :mod:`.contour` lines of equal geodesic distance from the patch boundary
- :mod:`.stipple` scoops about one tool width long on a Poisson-disk set
- :mod:`.short_stroke` straight strokes of 1.5-3 widths along an alignment map
- :mod:`.rough` parallel paths on true offsets of the target, layer by layer

The generators are also importable here by name for direct calls
(``isoline``, ``contour``, ``strokes``, ``rough``).
"""

from __future__ import annotations

import importlib
import pkgutil

from ...core.errors import UserError
from ..patch import PatchMesh, PatchPaths  # noqa: F401
from ..strokes import poisson_disk, strokes  # noqa: F401
from .contour import contour  # noqa: F401
from .isoline import isoline  # noqa: F401
from .rough import rough  # noqa: F401
from .style import REGISTRY, Style, StyleInput, Target  # noqa: F401


def _import_all() -> None:
    """Import every module of this package (module names sorted), declaring its style."""
    for info in sorted(pkgutil.iter_modules(__path__), key=lambda m: m.name):
        importlib.import_module(f"{__name__}.{info.name}")


_import_all()
#: The styles by name.
STYLES: dict[str, Style] = dict(sorted(REGISTRY.items()))


def style_named(kind: str, field: str) -> Style:
    """The style called ``kind``; a :class:`UserError` at ``field`` listing the known ones otherwise."""
    if kind not in STYLES:
        raise UserError(f"unknown style {kind!r} (known styles: {', '.join(sorted(STYLES))})", field=field)
    return STYLES[kind]
