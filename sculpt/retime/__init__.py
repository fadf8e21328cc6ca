"""Time-optimal timing of joint trajectories under joint and cut-speed limits.

``path`` cuts a labelled waypoint list into pieces, each on its joint curve
(``sculpt.core.joint_path``),
``constraints`` holds the limits and their toppra constraints (the tool-speed
constraint from the tool Jacobian), ``profile`` runs toppra on one piece, ``algorithm`` times the pieces,
samples at the control period and makes every sample respect the limits,
``checks`` measures the samples' use of each limit, ``baseline`` is the
paper's movej-at-1-rad/s timing, ``report`` sums it all up.
"""

from .algorithm import Retimed, retime
from .baseline import baseline_duration, movej_time
from .checks import limit_usage, slow_cut_runs, violations
from .constraints import Limits, ToolJacobians, ToolSpeedConstraint, tool_speed_gain
from .path import CUT, FREE, INTER, JointPath, Piece, split_pieces
from .report import summarise

__all__ = ["CUT", "FREE", "INTER", "JointPath", "Limits", "Piece", "Retimed", "ToolJacobians",
           "ToolSpeedConstraint", "baseline_duration", "limit_usage", "movej_time", "retime",
           "slow_cut_runs", "split_pieces", "summarise", "tool_speed_gain", "violations"]
