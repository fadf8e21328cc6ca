"""The scratch of one evaluation of an :class:`~.model.EnergyModel` (Pinocchio's Data).

:class:`EnergyData` holds the cell's own scratch and, for the q being evaluated, the kinematics
every term reads (tool pose, tool samples, collision spheres, workpiece frame, with their
Jacobians when derivatives are asked) and the quantities several terms share, computed on first
use: the tool samples' distances to the clay, the secondary terms' subset of them.
"""

from __future__ import annotations

import numpy as np


class EnergyData:
    """Per-evaluation scratch of one model (make one per model and per thread: ``model.create_data()``).

    After :meth:`compute` (q (T, nq)): ``kin`` (the cell's kinematics), ``pose`` (T, 4, 4) TCP
    poses and ``Jt`` (T, 6, nq) their Jacobians, ``X`` (T, S, 3) collision samples of the tool,
    ``Xm`` wire points of the swept surface, ``Xi`` loop-interior points (each with its Jacobian
    ``JX``, ``JXm``, ``JXi`` (T, S, 3, nq)), ``C`` (T, K, 3) sphere centres, ``radii`` (K,),
    ``JC`` their Jacobians, ``W`` (T, 4, 4) world to workpiece; the Jacobians are None without
    derivatives. ``shared`` holds what the terms share for this q (cleared by compute)."""

    def __init__(self, model):
        self.cell_data = model.cell.make_data()
        self.q = None
        self.derivatives = False
        self.figures = False
        self.shared: dict = {}

    def compute(self, model, q: np.ndarray, derivatives: bool, figures: bool) -> None:
        """The kinematics of q (T, nq) for the terms of ``model``."""
        cell, tool = model.cell, model.tool
        self.q, self.derivatives, self.figures = q, derivatives, figures
        self.shared = {}
        kin = cell.forward(q, self.cell_data, jacobians=derivatives)
        if derivatives:
            pose, Jt = cell.tool_jacobians(q, tool, kin=kin)
            X, JX = cell.tool_points(q, tool, model.P_coll, tcp=(pose, Jt))
            Xm, JXm = cell.tool_points(q, tool, model.P_wire, tcp=(pose, Jt))
            Xi, JXi = cell.tool_points(q, tool, model.P_in, tcp=(pose, Jt))
            C, radii, _, JC = cell.spheres(q, tool=tool, kin=kin)
        else:
            pose = cell.tool_poses(q, tool, kin=kin)
            Jt = JX = JXm = JXi = JC = None
            X, Xm, Xi = (cell.tool_positions(q, tool, P, poses=pose)
                         for P in (model.P_coll, model.P_wire, model.P_in))
            C, radii, _ = cell.sphere_centres(None, tool, kin=kin)
        self.kin, self.pose, self.Jt = kin, pose, Jt
        self.X, self.JX, self.Xm, self.JXm, self.Xi, self.JXi = X, JX, Xm, JXm, Xi, JXi
        self.C, self.radii, self.JC = C, radii, JC
        self.W = cell.world_to_workpiece(None, kin=kin)
