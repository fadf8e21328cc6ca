"""Tool frames along toolpaths: the facing / aligning / incline directions of
Section 4.4 (Fig. 10) and the curvature re-alignment of eq. 2 (Fig. 11).

Modules, in the order the frames are made:

- :mod:`.surface` normals, path tangents, the frames [facing, aligning, incline], lead and tilt
- :mod:`.realign` the curvature re-alignment of eq. 2 (:class:`Realign` settings)
- :mod:`.turns` limits on how fast the frames turn along a path
- :mod:`.poses` :func:`tool_frames`: all of it, from path points to TCP poses
"""

from .poses import Frames, tool_frames  # noqa: F401
from .realign import Realign, capped_turn, direction_samples, realignment  # noqa: F401
from .surface import frames_from, interpolated_normals, lead_tilt, path_tangents, surface_frames  # noqa: F401
from .turns import limit_frame_turns, lipschitz_midpoint, path_layer_offsets  # noqa: F401
