"""Face samples of the target and the tool poses that could hold the tool on each.

Samples: the faces are grouped by the cube of side ``spacing`` their centroid falls in and by the
axis and sign of their normal's largest component (so that the two sides of a wall thinner than
a cube stay apart); each group is one sample, at the face nearest the group's area-weighted mean
centroid, with the normal interpolated there. Every face takes its group's verdict.

Poses: the blade frame on a sample (incline z along the outward normal, facing x a tangent) is
rolled about the normal by each of ``rolls`` equal steps, turned by the patch's lead and tilt
(:func:`sculpt.frames.lead_tilt`), and then tilted about its facing axis by each of the tilt
magnitudes (0 first); the tool pose is that blade frame times the inverse of the blade's frame
in the tool (:meth:`sculpt.robot.tool.Tool.blade_frame`), as in :func:`sculpt.frames.tool_frames`.
A signed tilt needs no second sign: the roll half a turn on tilts the handle the other way.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..frames import interpolated_normals, lead_tilt
from ..geometry.surface import face_normals

#: a normal whose z component is at least this is treated as vertical when a tangent is chosen
VERTICAL = 0.9


@dataclass(frozen=True)
class Samples:
    """Where the reach is tested: S samples of F faces (workpiece frame, m)."""

    face: np.ndarray         #: (S,) the face each sample stands on
    position: np.ndarray     #: (S, 3) its centroid
    normal: np.ndarray       #: (S, 3) unit outward normal there
    face_sample: np.ndarray  #: (F,) the sample whose verdict each face takes
    area: np.ndarray         #: (F,) face areas (m^2)


def face_samples(V: np.ndarray, F: np.ndarray, spacing: float) -> Samples:
    """Samples about ``spacing`` (m) apart over the mesh V (n, 3), F (m, 3) (see the module docstring)."""
    V = np.asarray(V, dtype=np.float64)
    F = np.asarray(F, dtype=np.int64)
    fn, area = face_normals(V, F)
    centroid = V[F].mean(axis=1)
    axis = np.argmax(np.abs(fn), axis=1)
    side = fn[np.arange(len(F)), axis] > 0
    cube = np.floor((centroid - centroid.min(axis=0)) / spacing).astype(np.int64)
    keys = np.column_stack([cube, 2 * axis + side])
    _, group = np.unique(keys, axis=0, return_inverse=True)
    group = group.ravel()
    n = int(group.max()) + 1
    w = np.maximum(area, 1e-300)
    mean = np.zeros((n, 3))
    np.add.at(mean, group, centroid * w[:, None])
    mean /= np.bincount(group, weights=w, minlength=n)[:, None]
    # the face nearest its group's mean: sort by (group, distance), first of each group
    d = np.linalg.norm(centroid - mean[group], axis=1)
    order = np.lexsort((d, group))
    first = order[np.r_[True, np.diff(group[order]) != 0]]
    face = first[np.argsort(group[first])]
    bary = np.full((len(face), 3), 1.0 / 3.0)
    normal = interpolated_normals(V, F, face, bary, hint=fn[face])
    return Samples(face=face, position=centroid[face], normal=normal, face_sample=group, area=area)


def surface_frames(normal: np.ndarray) -> np.ndarray:
    """(S, 3, 3) frames with incline z = ``normal`` (S, 3) and facing x a tangent (the world x or y
    projected into the tangent plane)."""
    ref = np.where((np.abs(normal[:, 2]) >= VERTICAL)[:, None], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0])
    x = np.cross(ref, normal)
    x /= np.linalg.norm(x, axis=1, keepdims=True)
    y = np.cross(normal, x)
    return np.stack([x, y, normal], axis=2)


def roll_rotations(rolls: int) -> np.ndarray:
    """(rolls, 3, 3) rotations about z by equal steps from 0."""
    a = 2.0 * np.pi * np.arange(rolls) / rolls
    c, s = np.cos(a), np.sin(a)
    R = np.zeros((rolls, 3, 3))
    R[:, 0, 0], R[:, 0, 1], R[:, 1, 0], R[:, 1, 1], R[:, 2, 2] = c, -s, s, c, 1.0
    return R


def tool_poses(position: np.ndarray, normal: np.ndarray, blade_frame: np.ndarray, rolls: int,
               lead: np.ndarray, tilt: np.ndarray, extra_tilt: float) -> tuple[np.ndarray, np.ndarray]:
    """Tool poses of S samples at ``rolls`` rolls: positions (S, rolls, 3) and rotations
    (S, rolls, 3, 3) of the TCP (workpiece frame) for blade frames ``blade_frame`` (S, 4, 4) (in
    the tool frame), the patch's ``lead`` and ``tilt`` (S,) rad and a further tilt ``extra_tilt``
    (rad) about the facing axis."""
    S = len(position)
    R0 = surface_frames(normal)
    Rb = np.einsum("sij,rjk->srik", R0, roll_rotations(rolls)).reshape(-1, 3, 3)
    Rb = lead_tilt(Rb, np.repeat(lead, rolls), np.repeat(tilt, rolls))
    Rb = lead_tilt(Rb, 0.0, extra_tilt)
    B = np.repeat(blade_frame, rolls, axis=0)
    R_tool = Rb @ np.swapaxes(B[:, :3, :3], 1, 2)
    p_tool = np.repeat(position, rolls, axis=0) - np.einsum("nij,nj->ni", R_tool, B[:, :3, 3])
    return p_tool.reshape(S, rolls, 3), R_tool.reshape(S, rolls, 3, 3)


def coaxial(tool) -> bool:
    """True when the tool's axis is the flange's axis (a roll of the bottom blade about the normal
    then only turns the last joint, and changes neither reach nor clearance of the spheres)."""
    M = tool.flange_to_tool
    return bool(np.allclose(np.abs(M[:3, 2]), [0.0, 0.0, 1.0], atol=1e-9) and np.allclose(M[:2, 3], 0.0, atol=1e-9))


def turntable_angles(cell, step_deg: float) -> tuple:
    """Turntable angles (rad) every ``step_deg`` within the table's limits, on its step grid; (None,)
    without a turntable."""
    if not cell.has_turntable:
        return (None,)
    a = cell.clamp_turntable(np.radians(step_deg) * np.arange(int(np.ceil(360.0 / step_deg - 1e-9))))
    a = np.unique(a[(a >= cell.lower[-1] - 1e-12) & (a <= cell.upper[-1] + 1e-12)])
    if not len(a):
        a = cell.clamp_turntable(np.array([0.5 * (cell.lower[-1] + cell.upper[-1])]))
    return tuple(float(x) for x in a)
