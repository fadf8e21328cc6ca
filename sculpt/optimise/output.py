"""What an optimisation writes: the trajectory arrays of a job, their meta and the optimise report.

:class:`JobInputs` holds what the meta of every trajectory of one job says about its inputs (the
loaded patches, poses and cell): the whole job's trajectory, a per-patch part (with the
fingerprint :func:`.merge.patch_inputs_sha256` of what that patch's optimisation reads) and the
report beside either. :func:`trajectory_arrays` turns a :class:`.patch.JobResult` into the
arrays of trajectory.npz; :func:`failure_summary` says which hard constraint fails first.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .. import __version__
from ..core.artefacts import make_meta
from ..core.config import public
from .merge import patch_inputs_sha256
from .patch import WORKPIECE_MODEL


def job_poses(poses, tool_names: list) -> dict:
    """What :func:`.patch.optimise_patches` reads of poses.npz (``poses``, a loaded artefact):
    TCP ``position`` (N, 3) m and ``rotation`` (N, 3, 3), ``path_offsets`` (P + 1,),
    ``path_patch`` (P,), ``path_tool_name`` (P names, ``tool_names``) and the roughing offset
    ``path_offset`` (P,) m (zeros where the poses carry none: every path cuts the target)."""
    return {"position": poses["position"], "rotation": poses["rotation"], "path_offsets": poses["path_offsets"],
            "path_patch": poses["path_patch"], "path_tool_name": tool_names,
            "path_offset": (np.asarray(poses["path_offset"], np.float64) if "path_offset" in poses
                            else np.zeros(len(poses["path_patch"])))}


@dataclass(frozen=True)
class JobInputs:
    """The inputs of one job, as the meta of its trajectories and reports records them.

    inputs : role -> file name (as given); params : the cell's ``optimise`` section (defaults
    filled); cell_cfg : the loaded cell.json; joint_names, tools (:func:`..robot.tool.describe_tools`),
    patch_names : as the trajectory meta lists them; mesh_sha256, cell_sha256, poses_sha256 : the
    inputs' fingerprints; V (V, 3) m, F (F, 3), face_label (F,), patch_faces (per patch its faces),
    poses (:func:`job_poses`) : what a patch's optimisation reads, for its part's fingerprint;
    pedestal : patches.npz ``meta.pedestal`` (the stem in the clay), or None.
    """

    inputs: dict
    params: dict
    cell_cfg: dict
    joint_names: list
    tools: list
    patch_names: list
    mesh_sha256: str
    cell_sha256: str
    poses_sha256: str
    V: np.ndarray
    F: np.ndarray
    face_label: np.ndarray
    patch_faces: list
    poses: dict
    pedestal: dict | None = None

    def trajectory_meta(self, patch_name: str | None, feasible: bool, patches_optimised: list) -> dict:
        """The meta of a trajectory of these inputs: the whole job's when ``patch_name`` is None,
        else the part of that patch (with its ``patch_inputs_sha256``)."""
        part = {}
        if patch_name is not None:
            pid = self.patch_names.index(patch_name)
            part = {"patch_inputs_sha256": patch_inputs_sha256(
                self.V, self.F, self.face_label, self.patch_faces[pid], pid, patch_name, self.poses,
                public(self.cell_cfg), __version__, self.pedestal)}
        return make_meta("sculpt.trajectory", 1, self.inputs, {"optimise": self.params, "patch": patch_name},
                         joint_names=list(self.joint_names), tools=self.tools, patch_names=self.patch_names,
                         mesh_sha256=self.mesh_sha256, cell_sha256=self.cell_sha256,
                         poses_sha256=self.poses_sha256, feasible=feasible,
                         patches_optimised=patches_optimised, **part)

    def report(self, patch_name: str | None, feasible: bool, written, seconds: float, points: int,
               patch_docs: list) -> dict:
        """The optimise report of a trajectory of ``points`` points (``written``: where it was
        written, None when it was not) and its patches' entries ``patch_docs``."""
        return make_meta("sculpt.optimise-report", 1, self.inputs, {"optimise": public(self.params),
                                                                    "patch": patch_name},
                         mesh_sha256=self.mesh_sha256, feasible=feasible,
                         written=None if written is None else str(written), seconds=round(seconds, 3),
                         trajectory_points=int(points), workpiece_model=WORKPIECE_MODEL, patches=patch_docs)


def trajectory_arrays(cell, tool_names: list, job) -> dict:
    """The trajectory.npz arrays of a job (:class:`.patch.JobResult`): its q (T, nq) rad, segment,
    cut_id, patch_id and stop (T,), the index of each point's tool among ``tool_names`` (the cell's
    tools, in order) and that tool's TCP position (T, 3) m and rotation (T, 3, 3) by forward
    kinematics."""
    tool_index = np.array([tool_names.index(n) for n in job.tool_name], np.int64)
    pos = np.zeros((len(job.q), 3))
    rot = np.zeros((len(job.q), 3, 3))
    for i, n in enumerate(tool_names):
        sel = tool_index == i
        if sel.any():
            P = cell.tool_poses(job.q[sel], n)
            pos[sel], rot[sel] = P[:, :3, 3], P[:, :3, :3]
    return {"q": job.q, "segment": job.segment, "cut_id": job.cut_id, "patch_id": job.patch_id,
            "tool_index": tool_index, "tool_position": pos, "tool_rotation": rot, "stop": job.stop}


def empty_trajectory_arrays(nq: int) -> dict:
    """The arrays of a trajectory without points (a job whose patches have no paths)."""
    return {"q": np.zeros((0, nq)), "segment": np.zeros(0, np.int8), "cut_id": np.zeros(0, np.int64),
            "patch_id": np.zeros(0, np.int64), "tool_index": np.zeros(0, np.int64),
            "tool_position": np.zeros((0, 3)), "tool_rotation": np.zeros((0, 3, 3))}


def failure_summary(patch_docs: list) -> tuple[int, str]:
    """The number of failing hard constraints in the patches' report entries and where the first
    one fails, as a sentence."""
    first = next(f for r in patch_docs for f in r["failures"])
    where = (f"{first['what']} at trajectory point {first['point']} ({first['segment']}, cut {first['cut_id']}): "
             f"{first['value']:.4g} < {first['limit']:.4g}")
    return sum(len(r["failures"]) for r in patch_docs), where
