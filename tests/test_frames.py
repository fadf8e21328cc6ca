"""Tool frames (Section 4.4) and curvature re-alignment (eq. 2) on analytic surfaces."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import grid_square
from hypothesis import given, settings
from hypothesis import strategies as st
from test_curvature import cylinder_mesh, sphere_mesh

from sculpt.geometry.curvature import principal_curvatures
from sculpt.core.errors import UserError
from sculpt.frames import Realign, lead_tilt, path_tangents, tool_frames
from sculpt.frames.surface import smooth_tangents
from sculpt.geometry.surface import SurfaceDistance
from sculpt.robot.tool import Tool


_SPHERE = sphere_mesh(0.03, 3)


def _on(V, F, P):
    """Snap points to the mesh: (points, face, bary)."""
    C, face, bary, _ = SurfaceDistance(V, F).snap(P)
    return C, face, bary


def _assert_rotations(R):
    eye = np.einsum("nji,njk->nik", R, R)
    assert np.abs(eye - np.eye(3)).max() < 1e-12
    assert np.abs(np.linalg.det(R) - 1.0).max() < 1e-12


def _angle(a, b):
    """Angle (rad) between rows of a and b, accurate near zero."""
    return np.arctan2(np.linalg.norm(np.cross(a, b), axis=1), np.einsum("ij,ij->i", a, b))


def _step_angles(R):
    """Rotation angle (rad) between consecutive frames."""
    rel = np.einsum("nji,njk->nik", R[:-1], R[1:])
    return np.arccos(np.clip((np.trace(rel, axis1=1, axis2=2) - 1) / 2, -1, 1))


# ---------------------------------------------------------------------------- plane


def test_plane_incline_is_normal_and_facing_is_tangent():
    V, F = grid_square(20, 0.1)
    t = np.linspace(0.0, 1.0, 41)
    P = np.stack([0.02 + 0.06 * t, 0.05 + 0.02 * np.sin(3 * t), np.zeros_like(t)], axis=1)
    C, face, bary = _on(V, F, P)
    fr = tool_frames(C, face, bary, np.array([0, len(t)]), V, F)
    R = fr.rotation
    _assert_rotations(R)
    np.testing.assert_allclose(R[:, :, 2], np.tile([0.0, 0.0, 1.0], (len(t), 1)), atol=1e-12)
    tangent = np.stack([0.06 * np.ones_like(t), 0.06 * np.cos(3 * t), 0 * t], axis=1)
    tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
    err = _angle(R[:, :, 0], tangent)
    assert err.max() < 2e-3                          # second order everywhere, ends included
    np.testing.assert_allclose(R[:, :, 1], np.cross(R[:, :, 2], R[:, :, 0]), atol=1e-12)
    np.testing.assert_allclose(fr.position, C)       # bottom blade: TCP on the path
    assert not fr.realigned.any() and not fr.realign_angle.any()


def test_end_tangents_have_no_one_sided_kink():
    """On a circle the end tangent is second order: far better than the end chord."""
    R0, h = 0.03, 0.1                                 # radius (m), angular step (rad)
    a = np.arange(0.0, 1.5, h)
    P = np.stack([R0 * np.cos(a), R0 * np.sin(a), np.zeros_like(a)], axis=1)
    T, ok = path_tangents(P, np.array([0, len(a)]))
    assert ok.all()
    exact = np.stack([-np.sin(a), np.cos(a), 0 * a], axis=1)
    err = _angle(T, exact)
    chord_err = h / 2                                 # what the one-sided chord would give
    assert err[0] < 0.05 * chord_err and err[-1] < 0.05 * chord_err
    assert err[1:-1].max() < 1e-9                     # centred quadratic is exact on even arcs


def test_repeated_points_keep_exact_tangents_without_nan():
    """Regression: toolpaths can repeat a point (init-paths on the bunny did, at path ends and starts)
    or crawl in sub-micrometre steps; a zero chord divided by zero in the quadratic's weights (NaN,
    then the neighbour's tangent). Repeats now share the tangent of the distinct point they repeat."""
    R0, h = 0.03, 0.1
    a = np.arange(0.0, 1.5, h)
    circle = np.stack([R0 * np.cos(a), R0 * np.sin(a), np.zeros_like(a)], axis=1)
    exact = np.stack([-np.sin(a), np.cos(a), 0 * a], axis=1)
    # path 0 repeats its last point, path 1 its first, path 2 one inner point 3 times and
    # then creeps on by 1e-9 m steps
    k = 6
    creep = circle[k] + np.outer(np.arange(1, 4) * 1e-9, exact[k])
    paths = [np.vstack([circle, circle[-1:]]), np.vstack([circle[:1], circle]),
             np.vstack([circle[:k + 1], circle[k:k + 1], circle[k:k + 1], creep, circle[k + 1:]])]
    want = [np.vstack([exact, exact[-1:]]), np.vstack([exact[:1], exact]),
            np.vstack([exact[:k + 1], np.repeat(exact[k:k + 1], 5, axis=0), exact[k + 1:]])]
    P = np.concatenate(paths)
    off = np.concatenate([[0], np.cumsum([len(p) for p in paths])])
    with np.errstate(all="raise"):
        T, ok = path_tangents(P, off)
    assert ok.all() and np.isfinite(T).all()
    err = _angle(T, np.concatenate(want))
    assert err.max() < 0.05 * h / 2                    # as accurate as without the repeats
    # the frames end to end: finite and proper (a repeated end point on a plane)
    V, F = grid_square(10, 0.1)
    Q = np.array([[0.02, 0.05, 0], [0.04, 0.05, 0], [0.06, 0.05, 0], [0.06, 0.05, 0]], dtype=float)
    C, face, bary = _on(V, F, Q)
    with np.errstate(all="raise"):
        fr = tool_frames(C, face, bary, np.array([0, 4]), V, F)
    _assert_rotations(fr.rotation)
    np.testing.assert_allclose(fr.rotation[:, :, 0], np.tile([1.0, 0, 0], (4, 1)), atol=1e-12)


def test_closed_loop_seam_is_centred():
    R0 = 0.03
    a = np.linspace(0.0, 2 * np.pi, 41)                 # last point repeats the first
    P = np.stack([R0 * np.cos(a), R0 * np.sin(a), np.zeros_like(a)], axis=1)
    P[-1] = P[0]
    exact = np.stack([-np.sin(a), np.cos(a), 0 * a], axis=1)
    T, ok = path_tangents(P, np.array([0, len(a)]), closed=np.array([True]))
    assert ok.all() and _angle(T, exact).max() < 1e-9
    np.testing.assert_allclose(T[0], T[-1], atol=1e-15)
    T_open, _ = path_tangents(P, np.array([0, len(a)]))
    assert _angle(T_open, exact)[[0, -1]].max() > 1e-4   # open treatment is one-sided at the seam


def test_smoothed_tangents_keep_a_circle_and_lose_the_corners_of_a_zigzag():
    """Averaged along the path, the tangents of an evenly sampled circle stay exact (the weights
    are symmetric about every point, the seam of a closed one too), while a line whose points
    lie up to 0.3 mm to either side at 3 mm steps (corners of over 10 deg) gets tangents within
    1.5 deg of the line a few steps from its ends, where the window narrows to keep the ends'
    own tangents; width 0 keeps a path's own."""
    R0 = 0.03
    a = np.linspace(0.0, 2 * np.pi, 61)
    P = np.stack([R0 * np.cos(a), R0 * np.sin(a), np.zeros_like(a)], axis=1)
    P[-1] = P[0]
    exact = np.stack([-np.sin(a), np.cos(a), 0 * a], axis=1)
    off = np.array([0, len(a)])
    T, ok = path_tangents(P, off, closed=np.array([True]))
    S = smooth_tangents(P, T, ok, off, 0.004, closed=np.array([True]))
    assert _angle(S, exact).max() < 1e-9
    x = 0.003 * np.arange(30)
    Z = np.stack([x, 0.0003 * np.random.default_rng(3).uniform(-1.0, 1.0, 30), 0 * x], axis=1)
    off2 = np.array([0, 30, 60])
    both = np.concatenate([Z, Z])
    T2, ok2 = path_tangents(both, off2)
    line = np.tile([1.0, 0.0, 0.0], (60, 1))
    raw = np.degrees(_angle(T2[:30], line[:30]))
    assert raw.max() > 10.0
    S2 = smooth_tangents(both, T2, ok2, off2, np.array([0.003, 0.0]))
    smoothed = np.degrees(_angle(S2[:30], line[:30]))
    assert smoothed[3:-3].max() < 1.5 and smoothed[3:-3].max() < 0.4 * raw[3:-3].max()
    np.testing.assert_allclose(S2[[0, 29]], T2[[0, 29]], atol=1e-12)      # the ends keep their own
    np.testing.assert_array_equal(S2[30:], T2[30:])
    # the facing of the frames follows the smoothed tangent
    V, F = grid_square(10, 0.12)
    C, face, bary = _on(V, F, Z + np.array([0.015, 0.06, 0.0]))
    fr = tool_frames(C, face, bary, np.array([0, 30]), V, F, tangent_smoothing=0.003)
    assert np.degrees(_angle(fr.rotation[3:-3, :, 0], line[3:27])).max() < 1.5


def test_u_turn_has_no_frame_flip():
    V, F = grid_square(30, 0.12)
    r, step = 0.01, 0.001
    x1 = np.arange(0.02, 0.07, step)
    a = np.arange(0.0, np.pi, step / r)[1:]
    leg1 = np.stack([x1, np.full_like(x1, 0.05)], 1)
    turn = np.stack([0.07 + r * np.sin(a), 0.06 - r * np.cos(a)], 1)
    leg2 = np.stack([x1[::-1], np.full_like(x1, 0.07)], 1)
    xy = np.concatenate([leg1, turn, leg2])
    P = np.concatenate([xy, np.zeros((len(xy), 1))], 1)
    C, face, bary = _on(V, F, P)
    fr = tool_frames(C, face, bary, np.array([0, len(P)]), V, F)
    R = fr.rotation
    _assert_rotations(R)
    np.testing.assert_allclose(R[:, :, 2], np.tile([0, 0, 1.0], (len(P), 1)), atol=1e-12)
    # the frame turns at most by the path's own turning per step, never jumps
    assert _step_angles(R).max() < 1.5 * step / r
    np.testing.assert_allclose(R[0, :, 0], [1, 0, 0], atol=1e-9)
    np.testing.assert_allclose(R[-1, :, 0], [-1, 0, 0], atol=1e-9)


def test_degenerate_paths_still_get_frames():
    V, F = grid_square(10, 0.1)
    P = np.array([[0.05, 0.05, 0.0], [0.02, 0.02, 0.0], [0.03, 0.02, 0.0]])
    C, face, bary = _on(V, F, P)
    fr = tool_frames(C, face, bary, np.array([0, 1, 3, 3]), V, F)    # one point, two points, empty
    _assert_rotations(fr.rotation)
    np.testing.assert_allclose(fr.rotation[1:, :, 0], [[1, 0, 0], [1, 0, 0]], atol=1e-12)
    with pytest.raises(UserError, match="path offsets"):
        tool_frames(C, face, bary, np.array([0, 2]), V, F)


def test_lead_and_tilt_turn_the_incline():
    V, F = grid_square(10, 0.1)
    P = np.stack([np.linspace(0.02, 0.08, 7), np.full(7, 0.05), np.zeros(7)], 1)
    C, face, bary = _on(V, F, P)
    lead, tilt = np.radians(20.0), np.radians(-10.0)
    fr = tool_frames(C, face, bary, np.array([0, 7]), V, F, lead=lead, tilt=tilt)
    R = fr.rotation
    _assert_rotations(R)
    z = R[:, :, 2]
    # incline towards facing (+x) by the lead, then towards aligning (+y) by the tilt
    np.testing.assert_allclose(z, np.tile([np.sin(lead) * np.cos(tilt), np.sin(tilt), np.cos(lead) * np.cos(tilt)],
                                          (7, 1)), atol=1e-12)
    np.testing.assert_allclose(lead_tilt(R, 0.0, 0.0), R)


def test_side_blade_puts_the_plus_y_leg_along_the_surface():
    V, F = grid_square(10, 0.1)
    P = np.stack([np.linspace(0.02, 0.08, 7), np.full(7, 0.05), np.zeros(7)], 1)
    C, face, bary = _on(V, F, P)
    tool = Tool.from_config({"name": "t", "width_mm": 10, "depth_mm": 30})
    B = tool.blade_frame("side")
    fr = tool_frames(C, face, bary, np.array([0, 7]), V, F, blade_frames=B[None])
    _assert_rotations(fr.rotation)
    # the leg's outer edge (half a wire out from its centre line) is what touches the surface
    leg = np.stack([np.zeros(11), np.full(11, 0.5 * (tool.width + tool.wire_diameter)), np.linspace(0, tool.depth, 11)], 1)
    for k in range(7):
        W = fr.position[k] + leg @ fr.rotation[k].T
        np.testing.assert_allclose(W[:, 2], 0.0, atol=1e-12)            # the +y leg lies in the surface
        np.testing.assert_allclose(W.mean(axis=0), C[k], atol=1e-12)     # centred on the path point
        # the leg runs along the blade's aligning direction, across the path
        d = (W[-1] - W[0]) / tool.depth
        np.testing.assert_allclose(d, fr.blade_rotation[k][:, 1], atol=1e-12)
        assert abs(d @ [1.0, 0, 0]) < 1e-12
        # the wire's centre line is half a wire above the surface, the rest of the loop beyond it
        loop = fr.position[k] + tool.samples() @ fr.rotation[k].T
        r = 0.5 * tool.wire_diameter
        assert loop[:, 2].min() == pytest.approx(r) and loop[:, 2].max() == pytest.approx(tool.width + r)


# ---------------------------------------------------------------------------- sphere


def test_sphere_incline_is_radial():
    r = 0.05
    V, F = sphere_mesh(r, 4)
    a = np.linspace(0.0, 2 * np.pi, 120, endpoint=False)
    lat = np.radians(30.0)
    P = r * np.stack([np.cos(lat) * np.cos(a), np.cos(lat) * np.sin(a), np.full_like(a, np.sin(lat))], 1)
    C, face, bary = _on(V, F, P)
    fr = tool_frames(C, face, bary, np.array([0, len(a)]), V, F)
    _assert_rotations(fr.rotation)
    radial = C / np.linalg.norm(C, axis=1, keepdims=True)
    assert _angle(fr.rotation[:, :, 2], radial).max() < 0.01
    east = np.stack([-np.sin(a), np.cos(a), 0 * a], 1)
    assert np.einsum("ij,ij->i", fr.rotation[:, :, 0], east).min() > 0.999
    # continuous across faces: per step the frame turns about as much as the sphere does (no jumps)
    turn = np.linalg.norm(np.diff(C, axis=0), axis=1) / r
    assert np.all(_step_angles(fr.rotation) < 1.5 * turn + 1e-3)
    # interpolated normals flipped inward are put back outward by the hint
    fr2 = tool_frames(C, face, bary[:, ::-1].copy(), np.array([0, len(a)]), V, F[:, ::-1].copy(), normals=radial)
    np.testing.assert_allclose(fr2.rotation[:, :, 2], fr.rotation[:, :, 2], atol=1e-12)


def test_sphere_is_not_realigned_umbilic():
    """Every direction is principal on a sphere: incoherent directions, no re-alignment."""
    r = 0.02
    V, F = sphere_mesh(r, 4)
    a = np.linspace(0.2, 2.0, 40)
    P = r * np.stack([np.cos(a), np.sin(a), 0 * a], 1)
    C, face, bary = _on(V, F, P)
    fr = tool_frames(C, face, bary, np.array([0, len(a)]), V, F,
                     realign=Realign(threshold_per_m=10.0, r_near=0.006))
    assert fr.curvature.min() > 40.0
    assert not fr.realigned.any()
    # without the anisotropy guard the mesh's own grain would steer the tool
    fr = tool_frames(C, face, bary, np.array([0, len(a)]), V, F,
                     realign=Realign(threshold_per_m=10.0, r_near=0.006, min_anisotropy=0.0, min_coherence=0.0))
    assert fr.realigned.all()


# ---------------------------------------------------------------------------- cylinder, eq. 2


def _helix(r, alpha, n=40, step=0.0015):
    """Points on a helix of radius r at angle alpha from the circumferential direction, mid-cylinder."""
    s = (np.arange(n) - n / 2) * step
    th = s * np.cos(alpha) / r
    return np.stack([r * np.cos(th), r * np.sin(th), 0.04 + s * np.sin(alpha)], 1), th


@pytest.mark.parametrize("direction", ["max", "min"])
@pytest.mark.parametrize("cap_deg", [20.0, 45.0, 90.0])
@pytest.mark.parametrize("reverse", [False, True])
def test_cylinder_realignment_turns_facing_to_principal_direction(direction, cap_deg, reverse):
    """A helix at 45 deg to the axis: the facing turns by the analytic 45 deg to the chosen principal
    direction (signed towards the travel), capped at max_turn."""
    r, alpha = 0.02, np.radians(45.0)
    V, F = cylinder_mesh(r)
    P, th = _helix(r, alpha)
    if reverse:
        P, th = P[::-1].copy(), th[::-1].copy()
    C, face, bary = _on(V, F, P)
    curv = principal_curvatures(V, F)
    cap = np.radians(cap_deg)
    settings = Realign(threshold_per_m=30.0, r_near=0.006, direction=direction, blend=0.005, max_turn=cap)
    fr = tool_frames(C, face, bary, np.array([0, len(P)]), V, F, realign=settings, curvature=curv)
    R = fr.rotation
    _assert_rotations(R)
    np.testing.assert_allclose(fr.curvature, 1.0 / r, rtol=0.06)
    assert fr.realigned.all()
    # analytic: the principal direction with the sign nearer the travel, 45 deg from the tangent
    circ = np.stack([-np.sin(th), np.cos(th), 0 * th], 1)
    axial = np.tile([0.0, 0.0, 1.0], (len(th), 1))
    want = circ if direction == "max" else axial
    want = want * np.sign(np.einsum("ij,ij->i", want, fr.tangent))[:, None]
    # signed angle from the tangent to it about the normal (positive towards aligning)
    aligning0 = np.cross(R[:, :, 2], fr.tangent)
    analytic = np.arctan2(np.einsum("ij,ij->i", want, aligning0), np.einsum("ij,ij->i", want, fr.tangent))
    np.testing.assert_allclose(np.abs(analytic), alpha, atol=1e-3)
    expect = np.sign(analytic) * min(alpha, cap)
    np.testing.assert_allclose(fr.realign_angle, expect, atol=np.radians(1.5))
    assert np.abs(fr.realign_angle).max() <= cap + 1e-15
    np.testing.assert_allclose(np.einsum("ij,ij->i", fr.tangent, R[:, :, 0]), np.cos(expect), atol=0.01)
    if cap_deg >= 45.0:                       # the facing reaches the principal direction
        assert np.einsum("ij,ij->i", R[:, :, 0], want).min() > 0.999
    # incline stays the outward normal
    radial = np.stack([np.cos(th), np.sin(th), 0 * th], 1)
    assert np.einsum("ij,ij->i", R[:, :, 2], radial).min() > 0.999
    # below the threshold nothing happens
    fr0 = tool_frames(C, face, bary, np.array([0, len(P)]), V, F, curvature=curv,
                      realign=Realign(threshold_per_m=70.0, r_near=0.006, direction=direction))
    assert not fr0.realigned.any()
    assert np.einsum("ij,ij->i", fr0.rotation[:, :, 0], fr0.tangent).min() > 1 - 1e-12


@pytest.mark.parametrize("alpha_deg", [0.0, 30.0, 60.0, 80.0, 90.0])
def test_cylinder_turn_never_exceeds_cap_and_vanishes_across_the_motion(alpha_deg):
    """Helices from circumferential (0) to axial (90): with direction max the principal direction is
    alpha from the tangent; the turn is alpha up to the cap, then tapers to 0 at 90 deg."""
    r, alpha, cap = 0.02, np.radians(alpha_deg), np.radians(45.0)
    V, F = cylinder_mesh(r)
    P, _ = _helix(r, alpha)
    C, face, bary = _on(V, F, P)
    fr = tool_frames(C, face, bary, np.array([0, len(P)]), V, F,
                     realign=Realign(threshold_per_m=30.0, r_near=0.006, blend=0.005, max_turn=cap))
    turn = np.abs(fr.realign_angle)
    assert turn.max() <= cap + 1e-15
    expect = min(alpha, cap, np.pi / 2 - alpha)          # the taper of capped_turn for a 45 deg cap
    np.testing.assert_allclose(turn, expect, atol=np.radians(1.5))
    assert _step_angles(fr.rotation).max() < np.radians(5.0)


def test_capped_turn_is_signed_towards_the_tangent_capped_and_continuous():
    from sculpt.frames import capped_turn

    th = np.linspace(-3 * np.pi, 3 * np.pi, 20001)
    for cap_deg in (0.0, 10.0, 45.0, 60.0, 89.0):
        cap = np.radians(cap_deg)
        t = capped_turn(th, cap)
        assert np.abs(t).max() <= cap + 1e-15
        np.testing.assert_allclose(capped_turn(th + np.pi, cap), t, atol=1e-9)     # the axis has no sign
        np.testing.assert_allclose(capped_turn(-th, cap), -t, atol=1e-9)
        red = np.mod(th + np.pi / 2, np.pi) - np.pi / 2                             # nearest sign
        small = np.abs(red) <= cap
        np.testing.assert_allclose(t[small], red[small], atol=1e-12)
        # continuous everywhere, also where the axis is perpendicular to the travel (no +-cap flip)
        slope = max(1.0, cap / (np.pi / 2 - cap))
        assert np.abs(np.diff(t)).max() <= slope * (th[1] - th[0]) + 1e-12
    # a 90 deg cap is eq. 2 unmodified (the nearest-sign axis itself)
    t = capped_turn(np.radians([10.0, 80.0, 100.0, -170.0]), np.pi / 2)
    np.testing.assert_allclose(np.degrees(t), [10.0, 80.0, -80.0, 10.0], atol=1e-9)


def _ridge_mesh(n=100, size=0.1, height=0.005, sigma=0.008):
    """Height field z = height * exp(-(x / sigma)^2) over [-size/2, size/2]^2, faces wound upward."""
    V, F = grid_square(n, size)
    V = V - [size / 2, size / 2, 0.0]
    V[:, 2] = height * np.exp(-(V[:, 0] / sigma) ** 2)
    return V, F


def test_realignment_blends_in_and_out():
    V, F = _ridge_mesh()
    s = np.linspace(-0.035, 0.035, 100)
    P = np.stack([s, s, 0.005 * np.exp(-(s / 0.008) ** 2)], 1)      # 45 deg across the ridge
    C, face, bary = _on(V, F, P)
    blend = 0.006
    fr = tool_frames(C, face, bary, np.array([0, len(s)]), V, F,
                     realign=Realign(threshold_per_m=40.0, r_near=0.003, blend=blend))
    _assert_rotations(fr.rotation)
    core = fr.curvature > 40.0
    assert core.any() and (~fr.realigned).any()
    assert fr.realigned.sum() > core.sum()                           # the blend reaches beyond the core
    # on the ridge the facing runs across it (the direction of largest curvature, +-x)
    crest = np.argmin(np.abs(s))
    assert abs(fr.rotation[crest, 0, 0]) > 0.98
    assert abs(abs(fr.realign_angle[crest]) - np.pi / 4) < 0.1
    # never a snap: the angle changes at most by its full size per blend length
    arc = np.linalg.norm(np.diff(C, axis=0), axis=1)
    rate = np.abs(np.diff(fr.realign_angle)) / arc
    assert rate.max() < 1.3 * (np.pi / 4) / blend
    assert np.all(fr.realign_angle[~fr.realigned] == 0.0)
    # far from the ridge the frames follow the path tangent again
    assert np.einsum("ij,ij->i", fr.rotation[:5, :, 0], fr.tangent[:5]).min() > 1 - 1e-12


def test_determinism():
    V, F = _ridge_mesh(60)
    s = np.linspace(-0.03, 0.03, 50)
    P = np.stack([s, 0.5 * s, np.full_like(s, 0.01)], 1)
    C, face, bary = _on(V, F, P)
    runs = [tool_frames(C, face, bary, np.array([0, 20, 50]), V, F, realign=Realign(threshold_per_m=40.0))
            for _ in range(2)]
    for name in ("position", "rotation", "realign_angle", "realigned", "curvature"):
        assert getattr(runs[0], name).tobytes() == getattr(runs[1], name).tobytes()


def test_realign_settings_refused_out_of_range():
    assert Realign.from_config({}) == Realign()          # dataclass defaults = schema defaults
    with pytest.raises(UserError, match="unknown field"):
        Realign.from_config({"radius": 3})
    s = Realign.from_config({"r_near_mm": 4, "blend_mm": 0, "direction": "min", "max_turn_deg": 30})
    assert s.r_near == pytest.approx(0.004) and s.blend == 0.0 and s.direction == "min"
    assert s.max_turn == pytest.approx(np.radians(30.0))
    for cfg, field in (({"r_near_mm": 0}, "r_near_mm"), ({"r_near_mm": 500}, "r_near_mm"),
                       ({"threshold_per_m": -1}, "threshold_per_m"), ({"blend_mm": -2}, "blend_mm"),
                       ({"min_coherence": 2}, "min_coherence"), ({"min_anisotropy": -0.1}, "min_anisotropy"),
                       ({"direction": "mean"}, "direction"),
                       ({"max_turn_deg": 91}, "max_turn_deg"), ({"max_turn_deg": -1}, "max_turn_deg")):
        with pytest.raises(UserError) as e:
            Realign.from_config(cfg, field_prefix="patches.a.realign")
        assert e.value.field == f"patches.a.realign.{field}"


def test_turning_principal_field_is_followed_within_the_cap_without_flips():
    """A synthetic direction field turning by 170 deg along the path: the facing follows the
    nearest-signed axis up to the cap, tapers through 0 where the axis crosses perpendicular to the
    travel (no +-cap flip), and fades back to the tangent at no more than the cap per blend length."""
    from sculpt.geometry.curvature import Curvature
    from sculpt.frames import capped_turn

    V, F = grid_square(100, 0.1)
    x = V[:, 0]
    band = (x > 0.03) & (x < 0.07)
    phi = np.clip((x - 0.03) / 0.04, 0, 1) * np.radians(170.0)
    curv = Curvature(k_max=np.where(band, 100.0, 0.0), k_min=np.zeros(len(V)),
                     d_max=np.stack([np.cos(phi), np.sin(phi), 0 * phi], 1),
                     d_min=np.stack([-np.sin(phi), np.cos(phi), 0 * phi], 1), valid=np.ones(len(V), bool))
    xs = np.arange(0.005, 0.0951, 0.001)
    P = np.stack([xs, np.full_like(xs, 0.0505), 0 * xs], 1)
    C, face, bary = _on(V, F, P)
    blend, cap = 0.005, np.radians(45.0)
    fr = tool_frames(C, face, bary, np.array([0, len(xs)]), V, F, curvature=curv,
                     realign=Realign(threshold_per_m=50.0, r_near=0.0015, blend=blend, min_anisotropy=0.5,
                                     max_turn=cap))
    ang = fr.realign_angle
    assert np.abs(ang).max() <= cap + 1e-15
    inside = (xs > 0.032) & (xs < 0.068)
    field = np.clip((xs - 0.03) / 0.04, 0, 1) * np.radians(170.0)      # axis angle from the tangent (+x)
    np.testing.assert_allclose(ang[inside], capped_turn(field[inside], cap), atol=np.radians(5.0))
    # the axis passes 90 deg at x = 0.03 + 0.04 * 90 / 170: there the turn is about 0, not +-45 deg
    across = np.argmin(np.abs(field - np.pi / 2))
    assert abs(ang[across]) < np.radians(5.0)
    rate = np.abs(np.diff(ang)) / 0.001
    assert rate.max() < 1.15 * max(np.radians(170.0) / 0.04, cap / blend)
    # the fade-out after the band: the last turn (-10 deg) returns to 0 within one blend length
    assert np.all(ang[xs > 0.07 + blend + 0.001] == 0.0)
    assert fr.realigned[xs > 0.07].any()
    _assert_rotations(fr.rotation)
    assert _step_angles(fr.rotation).max() < np.radians(10.0)


def test_orthogonal_or_isotropic_directions_are_not_coherent():
    """Coherence is the axial (doubled-angle) resultant length: two equal clusters at right angles
    (where k_max and k_min swap) and isotropic axes are incoherent and steer nothing; a spread of
    +-15 deg about one axis is coherent. (The sign-aligned mean is 0.71 and 2/pi there.)"""
    from sculpt.geometry.curvature import Curvature

    V, F = grid_square(60, 0.06)
    rng = np.random.default_rng(3)
    xs = np.arange(0.01, 0.0501, 0.001)
    P = np.stack([xs, np.full_like(xs, 0.0305), 0 * xs], 1)
    C, face, bary = _on(V, F, P)
    cross = (np.arange(len(V)) % 2) * (np.pi / 2)                    # 0 / 90 deg, alternating
    fields = {"orthogonal": (cross, False), "isotropic": (rng.uniform(0, np.pi, len(V)), False),
              "spread": (np.radians(30.0) + rng.uniform(-1, 1, len(V)) * np.radians(15.0), True)}
    for name, (phi, coherent) in fields.items():
        d = np.stack([np.cos(phi), np.sin(phi), 0 * phi], 1)
        curv = Curvature(k_max=np.full(len(V), 100.0), k_min=np.zeros(len(V)), d_max=d,
                         d_min=np.stack([-d[:, 1], d[:, 0], 0 * phi], 1), valid=np.ones(len(V), bool))
        fr = tool_frames(C, face, bary, np.array([0, len(xs)]), V, F, curvature=curv,
                         realign=Realign(threshold_per_m=50.0, r_near=0.004, min_coherence=0.5))
        assert fr.realigned.all() == coherent and fr.realigned.any() == coherent, name
        if coherent:
            np.testing.assert_allclose(fr.realign_angle, np.radians(30.0), atol=np.radians(6.0))


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), lead=st.floats(-1.0, 1.0), tilt=st.floats(-1.0, 1.0),
       side=st.booleans(), cap_deg=st.floats(0.0, 90.0))
def test_every_rotation_is_proper_orthonormal(seed, lead, tilt, side, cap_deg):
    V, F = _SPHERE
    rng = np.random.default_rng(seed)
    P = rng.normal(size=(30, 3))
    P = 0.03 * P / np.linalg.norm(P, axis=1, keepdims=True)
    C, face, bary = _on(V, F, P)
    B = Tool.from_config({"name": "t"}).blade_frame("side" if side else "bottom")
    fr = tool_frames(C, face, bary, np.array([0, 7, 8, 30]), V, F, lead=lead, tilt=tilt, blade_frames=np.stack([B] * 3),
                     realign=Realign(threshold_per_m=1.0, min_anisotropy=0.0, min_coherence=0.0,
                                     max_turn=np.radians(cap_deg)))
    _assert_rotations(fr.rotation)
    _assert_rotations(fr.blade_rotation)
    assert np.isfinite(fr.position).all()
    assert np.abs(fr.realign_angle).max() <= np.radians(cap_deg) + 1e-15     # no turn beyond the cap


# ---------------------------------------------------------------------------- roughing layers (Section 6.1)


def _profile_mesh(profile, normals_yz, half=0.05, nx=11):
    """A polyline profile (K, 2) in the (y, z) plane extruded along x over [-half, half]: the
    surface of an edge. ``normals_yz`` (K - 1, 2): outward normal of each segment (sets the winding)."""
    profile = np.asarray(profile, dtype=np.float64)
    xs = np.linspace(-half, half, nx)
    K = len(profile)
    V = np.array([[x, y, z] for x in xs for y, z in profile])
    F = []
    for i in range(nx - 1):
        for k in range(K - 1):
            a, b, c, d = i * K + k, i * K + k + 1, (i + 1) * K + k + 1, (i + 1) * K + k
            F += [[a, b, c], [a, c, d]]
    F = np.array(F, dtype=np.int64)
    fn = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    want = np.array([[0.0, *normals_yz[k]] for _ in range(nx - 1) for k in range(K - 1) for _ in range(2)])
    flip = np.einsum("ij,ij->i", fn, want) < 0
    F[flip] = F[flip][:, ::-1]
    return V, F


def _layer_path(V, F, points, normals, s):
    """A roughing path's toolpaths arrays: face/bary of each point's foot (point - s * normal)."""
    _, face, bary, dist = SurfaceDistance(V, F).snap(points - s * normals)
    assert dist.max() < 1e-12
    np.testing.assert_allclose(SurfaceDistance(V, F).closest(points)[0], s, atol=1e-12)   # on the layer
    return face, bary


def test_lipschitz_midpoint_is_the_closest_capped_sequence():
    from sculpt.frames import lipschitz_midpoint

    # one jump of 90 spread at a cap of 30 per step: half of it before, half after, (90 - 30) / 2 short
    phi = np.repeat([0.0, 90.0], 5)
    psi, same = lipschitz_midpoint(phi, 30.0)
    np.testing.assert_allclose(psi, [0, 0, 0, 15, 30, 60, 75, 90, 90, 90], atol=1e-12)
    np.testing.assert_array_equal(same, [1, 1, 1, 0, 0, 0, 0, 1, 1, 1])
    # within the cap already: itself, bit for bit
    rng = np.random.default_rng(5)
    phi = np.cumsum(rng.uniform(0.0, 0.3, 50))
    psi, same = lipschitz_midpoint(phi, 0.3)
    assert same.all() and psi.tobytes() == phi.tobytes()
    # random rising sequences: steps within the cap, and the error is the least any capped sequence
    # can have, half the largest excess of a rise over the cap's allowance (brute force over all pairs)
    for _ in range(20):
        phi = np.cumsum(rng.exponential(0.2, 30) * (rng.uniform(size=30) < 0.5) + rng.uniform(0, 2.0, 30) * (rng.uniform(size=30) < 0.1))
        cap = 0.25
        psi, _ = lipschitz_midpoint(phi, cap)
        assert np.all(np.abs(np.diff(psi)) <= cap + 1e-12) and np.all(np.diff(psi) >= -1e-12)
        i, j = np.triu_indices(len(phi), 1)
        least = 0.5 * max(0.0, float((phi[j] - phi[i] - cap * (j - i)).max()))
        assert np.abs(psi - phi).max() == pytest.approx(least, abs=1e-12)


def test_roughing_path_round_a_sharp_convex_edge_inclines_along_the_layer():
    """A target with a 90 deg convex edge (top z = 0 for y < 0, side y = 0 for z < 0): its layer at
    offset s is the cylinder of radius s about the edge, whose normal turns with the path. The incline
    is that normal (the target's interpolated normal blends the two faces there, 45 deg off), and
    the frames turn by the layer's own turn per step, within the cap."""
    s, h = 0.01, 0.0025
    V, F = _profile_mesh([(-0.05, 0.0), (0.0, 0.0), (0.0, -0.05)], [(0.0, 1.0), (1.0, 0.0)])
    # arc length u along the layer in the plane x = 0.004: 30 mm on top, a quarter circle, 30 mm down
    arc = 0.5 * np.pi * s
    u = np.arange(0.0, 0.06 + arc + 1e-12, h)
    th = np.clip((u - 0.03) / s, 0.0, 0.5 * np.pi)
    n = np.stack([0 * u, np.sin(th), np.cos(th)], 1)
    y = np.where(u < 0.03, u - 0.03, 0.0)
    z = np.where(u > 0.03 + arc, -(u - 0.03 - arc), 0.0)
    P = np.stack([np.full_like(u, 0.004), y, z], 1) + s * n
    face, bary = _layer_path(V, F, P, n, s)
    off = np.array([0, len(P)])
    cap = np.radians(30.0)
    fr = tool_frames(P, face, bary, off, V, F, normals=n, path_offset=np.array([s]), max_step=cap)
    _assert_rotations(fr.rotation)
    np.testing.assert_allclose(fr.position, P, atol=1e-15)
    assert _angle(fr.rotation[:, :, 2], n).max() < 1e-9            # the layer's normal, round the edge too
    steps = _step_angles(fr.rotation)
    assert steps.max() <= min(cap, h / s) + 1e-6                   # the layer turns h / s per step (14 deg)
    assert not fr.turn_limited.any() and not fr.realigned.any()
    # the same from the points alone (offset measured from face/bary), and from the stage's default cap
    again = tool_frames(P, face, bary, off, V, F, normals=n)
    assert again.rotation.tobytes() == fr.rotation.tobytes()
    # the test can fail: inclined along the target (offset 0), the tool leans up to 45 deg off the layer
    target = tool_frames(P, face, bary, off, V, F, normals=n, path_offset=np.array([0.0]))
    assert np.degrees(_angle(target.rotation[:, :, 2], n).max()) > 40.0
    # a roughing path is not re-aligned, even where its patch asks for it (curvature 1/s > threshold)
    re = tool_frames(P, face, bary, off, V, F, normals=n, path_offset=np.array([s]),
                     realign=Realign(threshold_per_m=1.0, min_anisotropy=0.0, min_coherence=0.0))
    assert re.rotation.tobytes() == fr.rotation.tobytes() and not re.realigned.any()


@pytest.mark.parametrize("cap_deg", [15.0, 30.0, 45.0])
def test_roughing_path_through_a_concave_crease_turns_within_the_cap(cap_deg):
    """A 90 deg concave corner (floor z = 0 for y > 0, wall y = 0 for z > 0): its layer at offset s is
    two planes meeting in a crease, where the normal and the path both turn 90 deg between two points.
    The frames spread that turn symmetrically over the points around it, never more than the cap per
    step, and are the unlimited ones (incline = layer normal) away from it."""
    s, h = 0.008, 0.003
    V, F = _profile_mesh([(0.0, 0.05), (0.0, 0.0), (0.05, 0.0)], [(1.0, 0.0), (0.0, 1.0)])
    k = 8
    u = (np.arange(k) + 0.5) * h                                   # the crease falls between two points
    floor = np.stack([np.zeros(k), s + u[::-1], np.full(k, s)], 1)  # along the floor towards the wall
    wall = np.stack([np.zeros(k), np.full(k, s), s + u], 1)         # then up the wall
    P = np.vstack([floor, wall])
    n = np.vstack([np.tile([0.0, 0.0, 1.0], (k, 1)), np.tile([0.0, 1.0, 0.0], (k, 1))])
    face, bary = _layer_path(V, F, P, n, s)
    off = np.array([0, 2 * k])
    cap = np.radians(cap_deg)
    free = tool_frames(P, face, bary, off, V, F, normals=n, path_offset=np.array([s]), max_step=np.pi)
    assert np.degrees(_step_angles(free.rotation).max()) > 80.0    # unlimited: the crease in one step
    fr = tool_frames(P, face, bary, off, V, F, normals=n, path_offset=np.array([s]), max_step=cap)
    _assert_rotations(fr.rotation)
    assert _step_angles(fr.rotation).max() <= cap + 1e-9
    # away from the crease the frames are the unlimited ones, bit for bit; the spread reaches no
    # farther than the turn needs (90 deg at cap / 2 per step on each side, plus the tangent stencil)
    reach = int(np.ceil(np.pi / 2 / cap)) + 1
    away = np.abs(np.arange(2 * k) - (k - 0.5)) > reach
    assert away.any() and fr.rotation[away].tobytes() == free.rotation[away].tobytes()
    assert not fr.turn_limited[away].any() and fr.turn_limited.any()
    # symmetric: the incline's angle from the floor normal mirrors its angle from the wall normal
    a_floor = _angle(fr.rotation[:, :, 2], np.tile([0.0, 0.0, 1.0], (2 * k, 1)))
    a_wall = _angle(fr.rotation[:, :, 2], np.tile([0.0, 1.0, 0.0], (2 * k, 1)))
    np.testing.assert_allclose(a_floor, a_wall[::-1], atol=1e-9)
    # the incline stays between the two normals, turning one way (no wobble)
    assert np.all(np.diff(a_floor) >= -1e-12) and a_floor.max() <= np.pi / 2 + 1e-12
    # off the layer normal by no more than the least any capped sequence must be (half the excess)
    assert _angle(fr.rotation[:, :, 2], n).max() <= 0.5 * max(0.0, np.pi / 2 - cap) + 1e-9


def test_roughing_without_layer_normals_refused():
    s = 0.01
    V, F = _profile_mesh([(-0.05, 0.0), (0.0, 0.0), (0.0, -0.05)], [(0.0, 1.0), (1.0, 0.0)])
    P = np.array([[0.0, -0.02, s], [0.0, -0.01, s]])
    face, bary = _layer_path(V, F, P, np.tile([0.0, 0.0, 1.0], (2, 1)), s)
    with pytest.raises(ValueError, match="layer normals"):
        tool_frames(P, face, bary, np.array([0, 2]), V, F)


def test_lipschitz_midpoint_at_positions_bounds_the_rate():
    """With positions (arc length), consecutive values rise by at most the rate times their gap,
    and the error is the least any such sequence can have (brute force over all pairs)."""
    from sculpt.frames import lipschitz_midpoint

    rng = np.random.default_rng(8)
    for _ in range(20):
        at = np.cumsum(rng.uniform(0.2, 2.0, 30))
        phi = np.cumsum(rng.exponential(0.3, 30) * (rng.uniform(size=30) < 0.6))
        rate = 0.2
        psi, same = lipschitz_midpoint(phi, rate, at)
        assert np.all(np.diff(psi) <= rate * np.diff(at) + 1e-12) and np.all(np.diff(psi) >= -1e-12)
        i, j = np.triu_indices(len(phi), 1)
        least = 0.5 * max(0.0, float((phi[j] - phi[i] - rate * (at[j] - at[i])).max()))
        assert np.abs(psi - phi).max() == pytest.approx(least, abs=1e-12)
        assert psi[same].tobytes() == phi[same].tobytes()


def test_finishing_path_over_a_sharp_edge_turns_within_the_rate():
    """A finishing path over a chamfered 90 deg convex edge (2 mm chamfer): the interpolated
    normal turns 90 deg within a few millimetres. With max_turn_rate the frames turn by at most
    the rate times the step, the turn is spread symmetrically over the points around the edge and
    the frames beyond the spread are the normal's, bit for bit; without it (the default) a step
    turns more than twice as much."""
    c = 0.002
    V, F = _profile_mesh([(-0.05, 0.0), (-c, 0.0), (0.0, -c), (0.0, -0.05)],
                         [(0.0, 1.0), (np.sqrt(0.5), np.sqrt(0.5)), (1.0, 0.0)])
    h = 0.001
    u = np.arange(-0.03, 0.03 + 1e-12, h)                  # arc length from the chamfer's middle
    half = c * np.sqrt(0.5)                                 # half the chamfer's length
    y = np.where(u < -half, u + half - c, np.where(u > half, 0.0, -c + (u + half) * np.sqrt(0.5)))
    z = np.where(u < -half, 0.0, np.where(u > half, -c - (u - half), -(u + half) * np.sqrt(0.5)))
    P = np.stack([np.full_like(u, 0.004), y, z], 1)
    _, face, bary, dist = SurfaceDistance(V, F).snap(P)
    assert dist.max() < 1e-12
    off = np.array([0, len(P)])
    rate = np.radians(5.0) / 1e-3                          # 5 deg per mm
    free = tool_frames(P, face, bary, off, V, F)
    assert _step_angles(free.rotation).max() > 2.0 * rate * h          # the default follows the normal
    lim = tool_frames(P, face, bary, off, V, F, max_turn_rate=rate)
    _assert_rotations(lim.rotation)
    assert _step_angles(lim.rotation).max() <= rate * h + 1e-9
    assert lim.turn_limited.any() and not lim.turn_limited.all()
    keep = ~lim.turn_limited
    assert lim.rotation[keep].tobytes() == free.rotation[keep].tobytes()
    # spread symmetrically: at the chamfer's middle the incline is half way between the faces
    mid = len(u) // 2
    assert np.degrees(_angle(lim.rotation[mid:mid + 1, :, 2], np.array([[0.0, np.sqrt(0.5), np.sqrt(0.5)]]))[0]) < 1.0
    # an infinite rate is none
    inf = tool_frames(P, face, bary, off, V, F, max_turn_rate=np.inf)
    assert inf.rotation.tobytes() == free.rotation.tobytes()
