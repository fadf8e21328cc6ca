"""The loop tool model: frames, centre lines and sample points against hand-computed geometry."""

from __future__ import annotations

import numpy as np
import pytest

from sculpt.core.errors import UserError
from sculpt.robot.tool import Tool


def _tool(**kw):
    return Tool.from_config({"name": "t", **kw})


def test_rect_geometry():
    t = _tool()
    c = t.centreline()
    np.testing.assert_allclose(c, [[0, 0.005, 0.03], [0, 0.005, 0], [0, -0.005, 0], [0, -0.005, 0.03]])
    assert t.wire_length == pytest.approx(0.07)
    s = t.samples()
    assert s.shape == (140, 3)
    np.testing.assert_allclose(s[:, 0], 0.0)
    step = np.linalg.norm(np.diff(s, axis=0), axis=1)
    # evenly spaced by arc length: chords equal except where a sample straddles a corner
    assert np.median(step) == pytest.approx(0.07 / 139, rel=1e-9)
    blades = t.sample_blades()
    assert set(blades) == {0, 1} and np.all(np.abs(s[blades == 0, 2]) < 1e-12)


def test_round_and_half():
    r = _tool(profile="round")
    c = r.centreline(64)
    # the end is a semicircle of radius w/2 about (y, z) = (0, w/2)
    arc = c[1:-1]
    np.testing.assert_allclose(np.hypot(arc[:, 1], arc[:, 2] - 0.005), 0.005, atol=1e-15)
    assert r.wire_length == pytest.approx(2 * 0.025 + np.pi * 0.005, rel=1e-3)
    assert _tool(profile="half").width == pytest.approx(0.005)


def test_frames_are_rigid_and_compose():
    t = _tool(mount={"xyz_m": [0, 0, 0.01], "rpy_deg": [0, 0, 90]})
    for T in (t.handle_to_tool, t.flange_to_tool, t.blade_frame("bottom"), t.blade_frame("side")):
        R = T[:3, :3]
        np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
        assert np.linalg.det(R) == pytest.approx(1.0, abs=1e-12)
    # the TCP lies handle_length + depth along the handle axis from the mount
    tcp = t.flange_to_tool[:3, 3]
    np.testing.assert_allclose(tcp, [0, 0, 0.01 + 0.12 + 0.03], atol=1e-12)
    # tool z (incline) points back up the handle, towards the flange
    np.testing.assert_allclose(t.flange_to_tool[:3, 2], [0, 0, -1], atol=1e-12)


def test_side_blade_frame_lies_along_the_leg():
    t = _tool()
    B = t.blade_frame("side")
    np.testing.assert_allclose(B[:3, 1], [0, 0, 1])     # aligning along the leg
    np.testing.assert_allclose(B[:3, 2], [0, -1, 0])    # incline into the loop
    np.testing.assert_allclose(B[:3, 3], [0, 0.0055, 0.015])   # the leg's outer edge
    np.testing.assert_allclose(t.blade_frame("bottom")[:3, 3], [0, 0, -0.0005])  # under the wire


def test_bad_tools_refused():
    with pytest.raises(UserError, match="unknown tool profile"):
        _tool(profile="star")
    with pytest.raises(UserError, match="width_mm: expected a positive length"):
        _tool(width_mm=0)
    with pytest.raises(UserError, match="depth_mm"):
        _tool(profile="round", depth_mm=2)
    with pytest.raises(UserError, match="unknown blade"):
        _tool().blade_frame("top")


def test_fingerprint_changes_with_geometry():
    assert _tool().fingerprint() == _tool().fingerprint()
    assert _tool().fingerprint() != _tool(width_mm=11).fingerprint()


def test_select_tool_per_patch_and_provenance():
    from sculpt.robot.tool import check_tools, describe_tools, select_tool, tools_from_cell

    cell = {"tools": [{"name": "flat", "profile": "half"}, {"name": "round", "profile": "round"}]}
    tools = tools_from_cell(cell)
    assert select_tool(tools, None).name == "flat"              # the first tool is the default
    assert select_tool(tools, "round").profile == "round"
    with pytest.raises(UserError, match="unknown tool 'star'") as e:
        select_tool(tools, "star", field="patches.nose.tool")
    assert e.value.field == "patches.nose.tool"
    rec = describe_tools(tools)
    assert [r["name"] for r in rec] == ["flat", "round"]
    assert rec[1]["fingerprint"] == tools["round"].fingerprint()
    check_tools(rec, tools)                                      # same cell: fine
    other = tools_from_cell({"tools": [{"name": "flat", "profile": "half", "width_mm": 12},
                                       {"name": "round", "profile": "round"}]})
    with pytest.raises(UserError, match="another geometry of tool 'flat'") as e:
        check_tools(rec, other, file="poses.npz")
    assert e.value.field == "tools[0].fingerprint"
    with pytest.raises(UserError, match="does not define"):
        check_tools(rec, {"flat": tools["flat"]})


def test_bad_tool_in_cell_names_its_index():
    from sculpt.robot.tool import tools_from_cell

    with pytest.raises(UserError) as e:
        tools_from_cell({"tools": [{"name": "a"}, {"name": "b", "width_mm": -1}], "_path": "cell.json"})
    assert e.value.field == "tools[1].width_mm" and e.value.file == "cell.json"


def test_pose_matrices_are_rigid_transforms():
    from scipy.spatial.transform import Rotation

    from sculpt.robot.tool import pose_matrices

    R = Rotation.from_rotvec(np.random.default_rng(0).normal(size=(5, 3))).as_matrix()
    P = np.arange(15.0).reshape(5, 3)
    T = pose_matrices(P, R)
    np.testing.assert_array_equal(T[:, :3, :3], R)
    np.testing.assert_array_equal(T[:, :3, 3], P)
    np.testing.assert_array_equal(T[:, 3], np.tile([0.0, 0.0, 0.0, 1.0], (5, 1)))
    # applying T maps the tool-frame origin to P and a tool-frame point x to R x + P
    x = np.array([0.1, -0.2, 0.3, 1.0])
    np.testing.assert_allclose((T @ x)[:, :3], np.einsum("nij,j->ni", R, x[:3]) + P, atol=1e-12)
