"""The energy of one patch's trajectory (eq. 3), as a Model / Data pair in Pinocchio's sense.

Modules:

- :mod:`.model` -- :class:`EnergyModel` (immutable: the patch's geometry, the :class:`Weights`,
  the plan of configurations between points, the term list) and :func:`evaluate`, the loop that
  sums every term into the banded :class:`~..residuals.Assembly`.
- :mod:`.data` -- :class:`EnergyData`, the scratch of one evaluation (kinematics, shared distances).
- :mod:`.patch_geometry` -- the tool samples, rows, collision sets and margins a model is made on.
- :mod:`.between` -- the configurations between points the energy checks, and their stencils.
- :mod:`.figures` -- the constraint figures of one evaluation.
- the terms, one module per family: :mod:`.matching` (pose, surface match), :mod:`.limits`
  (joint limits at and between points, and what the joint limits allow a cut), :mod:`.collision` (robot spheres, tool vs obstacles,
  workpiece and target, the table's turns), :mod:`.between_rows` (the clearances between
  points), :mod:`.secondary` (orthogonal, smooth, joint step, interpolation, tool step,
  regularisation, turntable hold).

Terms and where they apply (segment kinds of :mod:`sculpt.core.trajectory`):

=================  ==============================================  =============================
name               what (equation)                                 points
=================  ==============================================  =============================
pose               phase-1 match of TCP pose to the input (5.1)    cut (inter at a fraction)
match              H_tau of target-sample distance to S_cut (4)    target samples of T*
limits             P_lambda on joint angles (5)                    all, and between them (where
                                                                   retime checks the curve)
self               P_lambda on sphere-pair distances (5)           all, and between them in free motion
obstacles          P_lambda robot spheres vs obstacles O (5)       all, and between them in free motion
robot_workpiece    P_lambda robot spheres vs workpiece W (5)       all, and between them in free motion
tool_obstacles     P_lambda tool samples vs O (5)                  all
free_workpiece     P_lambda tool samples vs W (5)                  free, and between them
gouge              P_lambda tool samples and loop interior vs T (5) inter, cut, and between
                   them on the joint curve (S_cut, S_inter vs T)     them (swept_samples)
orthogonal         l sin^4 H*(d_W) (6)                             interior inter/cut
smooth             l alpha^2 H*(d_T) (7)                           interior points
joint_step         (r_k (1 - cos(beta / 2)))^2 (8, 9)              consecutive pairs
interpolation      P_lambda on r_k (1 - cos(beta / 2)) (8, 5)      consecutive inter/cut pairs
tool_step          P_{-delta}(-|c_i - c_i-1|) (10)                 consecutive pairs
regularisation     |c_i - c_i-1|^2 (11)                            consecutive pairs
turntable_hold     (theta_i - theta_i-1)^2                          within each cut's run
cut_timing         P_lambda on 1 - |q''(s)| / (a_max / v_min^2) and   cut runs' points and steps
                   1 - |q'(s)| / (qd_max / v_min), s tool travel    touching a cut point, and
                                                                   inside those steps on the curve
=================  ==============================================  =============================

To add a term: a frozen dataclass with ``add(model, data, asm, fig)`` in the module of its
family (its residual from :mod:`..terms`, its activation from :mod:`..residuals`), built by
:func:`.model.build_terms` at its place in the order.
"""

from .between import BETWEEN_JOINT_STEP_RAD, MAX_BETWEEN, VERDICT_BETWEEN, BetweenPlan, densify, plan_between
from .data import EnergyData
from .figures import Figures
from .model import CONSTRAINT_TERMS, EnergyModel, Weights, evaluate

__all__ = ["BETWEEN_JOINT_STEP_RAD", "MAX_BETWEEN", "VERDICT_BETWEEN", "BetweenPlan", "densify", "plan_between",
           "EnergyData", "Figures", "CONSTRAINT_TERMS", "EnergyModel", "Weights", "evaluate"]
