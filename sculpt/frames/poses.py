"""TCP poses along toolpaths (Section 4.4): the surface frames (:mod:`.surface`), turned by the
curvature re-alignment of eq. 2 (:mod:`.realign`), limited in how fast they turn (:mod:`.turns`),
leaned by lead and tilt and placed so the cutting blade is on the path.

Roughing paths (Section 6.1; a path offset s > 0, the points on the level set
of the distance to the target at s, as init-paths' ``rough`` style makes them)
lie above the target, so the target's normal at the closest point (face/bary)
is not the surface the loop moves over: round a convex rim the layer is a
cylinder of radius s about it, whose normal turns with the path while the
interpolated target normal blends the two faces of the rim (up to 63 deg apart
on the head example). There the incline is the layer's normal (toolpaths
``normal``). Curvature re-alignment is not applied to them: eq. 2 fits the
straight blade to the finished surface, which a roughing layer is not (the
stock left on it takes up the blade's sag), and its principal directions would
be the target's at another place; their recorded curvature is the target's at
the closest point, for information only.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..core.artefacts import schema_defaults
from ..core.config import DESIGN
from ..geometry.curvature import Curvature, principal_curvatures
from ..geometry.surface import vertex_normals
from .realign import Realign, point_curvature, realignment, rotate_facing
from .surface import (check_offsets, interpolated_normals, lead_tilt, path_ids, path_tangents, smooth_tangents,
                      surface_frames, unit_rows)
from .turns import limit_frame_turns, path_layer_offsets


@dataclass
class Frames:
    """Result of :func:`tool_frames` for N path points."""

    position: np.ndarray        #: (N, 3) TCP positions (m)
    rotation: np.ndarray        #: (N, 3, 3) TCP rotations, columns facing, aligning, incline of the tool
    blade_rotation: np.ndarray  #: (N, 3, 3) blade frames on the surface (after lead/tilt)
    normal: np.ndarray          #: (N, 3) unit outward normal at each point
    tangent: np.ndarray         #: (N, 3) unit path tangent (smoothed) on the tangent plane (before re-alignment)
    realign_angle: np.ndarray   #: (N,) rad, rotation of the facing direction about the normal, |.| <= max_turn
    realigned: np.ndarray       #: (N,) bool, True where a non-zero re-alignment weight applies
    curvature: np.ndarray       #: (N,) largest absolute principal curvature at the point (1/m)
    turn_limited: np.ndarray | None = None  #: (N,) bool, frames moved by :func:`limit_frame_turns`


def tool_frames(points: np.ndarray, face: np.ndarray, bary: np.ndarray, path_offsets: np.ndarray,
                V: np.ndarray, F: np.ndarray, *, normals: np.ndarray | None = None,
                blade_frames: np.ndarray | None = None, lead: np.ndarray | float = 0.0,
                tilt: np.ndarray | float = 0.0, realign: list[Realign] | Realign | None = None,
                path_setting: np.ndarray | None = None, curvature: Curvature | None = None,
                closed: np.ndarray | None = None, path_offset: np.ndarray | None = None,
                max_step: np.ndarray | float | None = None,
                max_turn_rate: np.ndarray | float | None = None,
                tangent_smoothing: np.ndarray | float = 0.0) -> Frames:
    """TCP poses for every point of every path (Section 4.4).

    Parameters
    ----------
    points : (N, 3) path points on the surface (m), paths in cutting order
    face, bary : (N,), (N, 3) the face holding each point and its barycentric coordinates
    path_offsets : (P + 1,) points of path k are ``points[path_offsets[k]:path_offsets[k + 1]]``
    V, F : (n, 3), (m, 3) the mesh (m), outward winding
    normals : (N, 3) optional outward normals; on the target only their orientation is used (see
        :func:`interpolated_normals`); on roughing paths they are the layer's normals, the incline
        (required there)
    blade_frames : (P, 4, 4) blade frame in the tool frame per path (``Tool.blade_frame``);
        default the bottom blade (identity)
    lead, tilt : scalar or (P,) rad
    realign : one :class:`Realign` or a list of them indexed by ``path_setting`` (P,);
        default no re-alignment
    curvature : precomputed :func:`principal_curvatures` of (V, F), else computed here
        when re-alignment is enabled for some path
    closed : (P,) bool, paths that are closed loops (last point = first); their tangents wrap
    path_offset : (P,) m, height of each path above the target (toolpaths ``path_offset``); > 0 marks
        a roughing path (see the module docstring); default measured from the points
        (:func:`path_layer_offsets`)
    max_step : scalar or (P,) rad, largest turn between consecutive frames of a roughing path;
        default the design schema's ``max_normal_turn_deg``
    max_turn_rate : scalar or (P,) rad/m (inf: none), largest turn of the frames of a finishing
        path per unit of its length (see the module docstring); default none
    tangent_smoothing : scalar or (P,) m, width of the Gaussian along the path over which the
        tangents that give the facing are averaged (:func:`.surface.smooth_tangents`); 0: none

    Returns
    -------
    :class:`Frames`; ``position``/``rotation`` are TCP poses ``P_blade @ inv(blade_frame)``.
    """
    points = np.asarray(points, dtype=np.float64)
    V = np.asarray(V, dtype=np.float64)
    F = np.asarray(F, dtype=np.int64)
    face = np.asarray(face, dtype=np.int64)
    bary = np.asarray(bary, dtype=np.float64)
    n = len(points)
    off = check_offsets(path_offsets, n)
    n_paths = len(off) - 1
    pid = path_ids(off)

    if path_offset is None:
        path_offset = path_layer_offsets(points, face, bary, off, V, F) if n else np.zeros(n_paths)
    rough_path = np.asarray(path_offset, dtype=np.float64) > 0
    vn = vertex_normals(V, F)
    nrm = inclines(V, F, face, bary, normals, vn, rough_path[pid])
    T, t_ok = path_tangents(points, off, closed)
    if np.any(np.asarray(tangent_smoothing) > 0) and n:
        T = smooth_tangents(points, T, t_ok, off, tangent_smoothing, closed)
    R0, projected = surface_frames(nrm, T, t_ok, off)
    angle, realigned, kappa = facing_turns(points, face, bary, R0, off, V, F, vn, realign, path_setting,
                                           rough_path, curvature)
    Rb = rotate_facing(R0, angle) if realigned.any() else R0
    Rb, limited = limited_turns(Rb, off, points, rough_path, max_step, max_turn_rate)
    lead_p = np.broadcast_to(np.asarray(lead, dtype=np.float64), (n_paths,))[pid]
    tilt_p = np.broadcast_to(np.asarray(tilt, dtype=np.float64), (n_paths,))[pid]
    Rb = lead_tilt(Rb, lead_p, tilt_p)
    p_tool, R_tool = tcp_poses(points, Rb, blade_frames, pid)
    return Frames(position=p_tool, rotation=R_tool, blade_rotation=Rb, normal=nrm, tangent=projected,
                  realign_angle=angle, realigned=realigned, curvature=kappa, turn_limited=limited)


def inclines(V: np.ndarray, F: np.ndarray, face: np.ndarray, bary: np.ndarray, normals: np.ndarray | None,
             vn: np.ndarray, rough: np.ndarray) -> np.ndarray:
    """Unit incline (N, 3) at every point: the target's interpolated normal (:func:`.surface.interpolated_normals`,
    oriented by ``normals``), and on the points of roughing paths (``rough`` (N,) bool) the layer's
    ``normals`` themselves (required there)."""
    if rough.any() and normals is None:
        raise ValueError("roughing paths (path_offset > 0) need their layer normals")
    nrm = interpolated_normals(V, F, face, bary, hint=normals, vn=vn)
    if rough.any():
        nrm[rough], _ = unit_rows(np.asarray(normals, dtype=np.float64)[rough])
    return nrm


def facing_turns(points, face, bary, R0, off, V, F, vn, realign, path_setting, rough_path, curvature):
    """The re-alignment of eq. 2 at every point: angle (N,) rad of the facing's turn, where it
    applies (N,) bool, and the largest absolute principal curvature (N,) 1/m (zeros without
    curvature). Roughing paths get no re-alignment (module docstring)."""
    n, n_paths = len(points), len(off) - 1
    if realign is None:
        realign = [Realign(enabled=False)]
    if isinstance(realign, Realign):
        realign = [realign]
    path_setting = np.zeros(n_paths, dtype=np.int64) if path_setting is None else np.asarray(path_setting, np.int64)
    if rough_path.any():
        realign = list(realign) + [Realign(enabled=False)]
        path_setting = np.where(rough_path, len(realign) - 1, path_setting)
    need_curv = any(s.enabled for s in realign) or curvature is not None
    if curvature is None and need_curv and n:
        curvature = principal_curvatures(V, F)
    if curvature is None or not n:
        return np.zeros(n), np.zeros(n, dtype=bool), np.zeros(n)
    kappa, aniso = point_curvature(curvature, F, face, bary)
    angle, realigned = realignment(points, R0, kappa, aniso, off, realign, path_setting, V, vn, curvature)
    return angle, realigned, kappa


def limited_turns(Rb, off, points, rough_path, max_step, max_turn_rate):
    """Frames (N, 3, 3) with the turn limits applied (:mod:`.turns`): per point on roughing paths
    (``max_step`` rad, default the design schema's ``max_normal_turn_deg``), per unit of arc length
    on finishing paths with a finite ``max_turn_rate``; and the mask (N,) of frames they moved."""
    n, n_paths = len(points), len(off) - 1
    limited = np.zeros(n, dtype=bool)
    if rough_path.any():
        if max_step is None:
            max_step = np.radians(schema_defaults(DESIGN, 1, "patch")["max_normal_turn_deg"])
        Rb, limited = limit_frame_turns(Rb, off, rough_path, max_step)
    if max_turn_rate is not None and n:
        rate = np.broadcast_to(np.asarray(max_turn_rate, dtype=np.float64), (n_paths,))
        finite = np.isfinite(rate) & ~rough_path
        if finite.any():
            Rb, lim_f = limit_frame_turns(Rb, off, finite, np.where(finite, rate, 1.0), points)
            limited |= lim_f
    return Rb, limited


def tcp_poses(points: np.ndarray, Rb: np.ndarray, blade_frames: np.ndarray | None, pid: np.ndarray):
    """TCP positions (N, 3) and rotations (N, 3, 3) that put each path's blade frame (``blade_frames``
    (P, 4, 4) in the tool frame; default the bottom blade, the TCP itself) at the blade poses
    (``points``, ``Rb``): ``P_tool = P_blade @ inv(blade_frame)``."""
    if blade_frames is None:
        return points.copy(), Rb
    B = np.asarray(blade_frames, dtype=np.float64)[pid]         # (N, 4, 4)
    BR = B[:, :3, :3]
    R_tool = Rb @ np.swapaxes(BR, 1, 2)
    p_tool = points - np.einsum("nij,nj->ni", R_tool, B[:, :3, 3])
    return p_tool, R_tool
