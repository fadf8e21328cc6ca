"""Trajectory optimisation of Section 5: the energy of eq. 3 and Newton's method.

Modules by topic:

- :mod:`.activations` -- the scalar penalties of eqs. 4, 5 (smooth step
  H_tau, its inverted shifted form H*_{a,tau}, one-sided quadratic P_lambda,
  quadratic), value and first and second derivatives, vectorised.
- :mod:`.residuals` -- residual vectors with sparse Jacobians over trajectory
  points (the Crocoddyl-like residual x activation split) and their assembly
  into energy, gradient and banded Gauss-Newton Hessian.
- :mod:`.terms` -- the residuals of eqs. 4-11 on plain arrays of points and
  their Jacobians with respect to q.
- :mod:`.swept_surface` -- the swept tool surface S_cut and closest points on it.
- :mod:`.energy` -- the energy of one patch on a robot cell: an immutable model
  (geometry, weights, term list) apart from the data of one evaluation.
- :mod:`.solver` -- damped Newton with backtracking line search on banded systems.

The steps of a patch solve, called in order by :func:`.patch.optimise_patch`:

- :mod:`.reach` -- what the cell reaches clear: unreachable cut points, cuts split by configuration;
- :mod:`.layout` -- the trajectory layout of Fig. 12: segment kinds, reference poses, leads;
- :mod:`.seed` -- the initial joint trajectory: IK per cut, branch and table angle choice
  (:mod:`.turns`: whole turns of the revolute joints; :mod:`.free_motion`: the free runs
  between cuts and the table's stops; :mod:`.clearances`: the scores the seed and the plans ask);
- :mod:`.solve` -- phase 1, phase 2 and the turntable's grid (:mod:`.turntable`);
- :mod:`.repair` -- penalty continuation on the hard constraints of :mod:`.hard`,
  then the rebuild around what still fails (:mod:`.rebuild`);
- :mod:`.merge` -- per-patch trajectories joined into the job's.
"""
