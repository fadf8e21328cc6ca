"""The primary terms: phase-1 pose matching of the cut points to the input toolpath (Section 5.1)
and phase-2 surface matching of the target samples to the swept surface S_cut (eq. 4)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .. import terms
from ..residuals import QUADRATIC, Activation


@dataclass(frozen=True)
class PoseMatch:
    """``pose``: quadratic on TCP position and rotation of the points ``rows`` against the layout's
    reference poses, each row weighted by ``row_weights`` (inter points at a fraction)."""

    weight: float
    rows: np.ndarray
    row_weights: np.ndarray
    rotation_length: float

    def add(self, model, data, asm, fig):
        D, T, pose, Jt, lay = data.derivatives, model.T, data.pose, data.Jt, model.layout
        Jv = Jt[:, :3] if D else np.zeros((T, 3, 0))
        Jw = Jt[:, 3:] if D else np.zeros((T, 3, 0))
        res = terms.pose_match(self.rows, pose[:, :3, 3], pose[:, :3, :3], Jv, Jw,
                               lay.ref_position[self.rows], lay.ref_rotation[self.rows], self.rotation_length)
        res.w = self.row_weights
        asm.add("pose", self.weight, res, QUADRATIC, D)


@dataclass(frozen=True)
class SurfaceMatch:
    """``match``: H_tau of each target sample's distance to S_cut (eq. 4). A sample farther than
    tau costs its whole weight whatever q does nearby: a constant, without rows."""

    weight: float
    tau: float

    def add(self, model, data, asm, fig):
        D, Xm = data.derivatives, data.Xm
        dist, cp, cs, bc = model.sweep.closest(Xm, model.targets)
        near = dist < self.tau
        asm.add_constant("match", self.weight * float(model.target_w[~near].sum()))
        JXm_ = data.JXm if D else np.zeros(Xm.shape + (0,))
        res = terms.surface_match(model.targets[near], cs[near], cp[near], bc[near], Xm, JXm_, model.target_w[near])
        asm.add("match", self.weight, res, Activation("smooth_step_norm", self.tau), D)
