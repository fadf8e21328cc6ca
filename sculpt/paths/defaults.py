"""A patch's default settings from design.v1.schema.json ``$defs.patch``, in SI units.

They are the keyword defaults of the generators for direct calls; init-paths
always passes each patch's resolved settings.
"""

from __future__ import annotations

import numpy as np

from ..core.artefacts import schema_defaults
from ..core.config import DESIGN

_PATCH = schema_defaults(DESIGN, 1, "patch")

DEFAULT_MIN_OVERLAP = float(_PATCH["min_overlap"])                  #: fraction of the tool width
DEFAULT_STEP = _PATCH["step_mm"] * 1e-3                               #: m
DEFAULT_PATH_ORDER = _PATCH["path_order"]
DEFAULT_MAX_TURN = float(np.radians(_PATCH["max_normal_turn_deg"]))   #: rad
DEFAULT_CORNER_TOLERANCE = _PATCH["corner_tolerance_mm"] * 1e-3       #: m
