"""Cut points beyond any configuration (:mod:`sculpt.optimise.reach`): the TCP body is part of the
robot, an undercut at the table is refused whatever the tilt, a side cut is kept by a tilt, and
paths are split around what is dropped."""

from __future__ import annotations

import numpy as np
import pytest

from sculpt.config import load_cell
from sculpt.optimise.reach import body_clearance, reachable_runs, tcp_body
from sculpt.robot import Cell
from sculpt.tool import tools_from_cell
from tests.conftest import ROOT


@pytest.fixture(scope="module")
def cell():
    cfg = load_cell(ROOT / "examples" / "eye" / "cell.json")
    return Cell.from_config(cfg, tools_from_cell(cfg))


def test_tcp_body_lies_inside_the_robots_spheres(cell):
    """Every sphere of the TCP body, placed by the TCP pose alone, is inside a sphere of the flange
    link, the link before it or the handle, at any joint angles: the body's clearance bounds the
    robot's from above."""
    tool = cell.tool("rect-10")
    centres, radii = tcp_body(cell, tool)
    rng = np.random.default_rng(3)
    q = rng.uniform(-3.0, 3.0, (20, cell.nq))
    T = cell.tool_world_poses(q, tool)
    C, rad, link, _ = cell.spheres(q, tool=tool)
    parent = int(cell.model.parents[cell.flange_joint])
    mine = np.isin(link, [cell.flange_joint, parent])
    for t in range(len(q)):
        X = centres @ T[t, :3, :3].T + T[t, :3, 3]
        gap = np.linalg.norm(X[:, None] - C[t, mine][None], axis=2) + radii[:, None] - rad[mine][None]
        assert gap.min(axis=1).max() < 1e-9
    # the handle and both links are represented
    assert len(radii) > len(tool.handle_spheres()) and radii.max() > tool.handle_section


def _frame(incline, facing):
    z = np.asarray(incline, float) / np.linalg.norm(incline)
    x = np.asarray(facing, float)
    x = x - (x @ z) * z
    x /= np.linalg.norm(x)
    return np.column_stack([x, np.cross(z, x), z])


def test_an_undercut_at_the_table_is_refused_and_a_side_cut_kept_by_a_tilt(cell):
    tool = cell.tool("rect-10")
    W = cell.world_to_workpiece(np.zeros((1, cell.nq)))[0]
    assert np.isclose(W[2, 3], cell.turntable_pose[2, 3])      # the clay stands on the table's top
    P = np.array([[0.02, 0.0, 0.002],      # under the clay, handle straight down into the table
                  [0.02, 0.0, 0.010],      # a side face 1 cm above the table, handle horizontal
                  [0.0, 0.0, 0.050]])      # the top, handle up
    R = np.stack([_frame([0, 0, -1], [0, 1, 0]), _frame([1, 0, 0], [0, 1, 0]), _frame([0, 0, 1], [1, 0, 0])])
    tilted = body_clearance(cell, tool, None, P, R, [20.0, -20.0, 40.0, -40.0])
    assert tilted[0] < -0.02 and tilted[1] > 0 and tilted[2] > 0.05
    # untilted, the wrist behind the horizontal handle (radius ~38 mm, 1 cm up) is in the table
    flat = body_clearance(cell, tool, None, P, R, [])
    assert flat[1] < 0 and np.isclose(flat[2], tilted[2], atol=0.05)


def test_reachable_runs_split_paths_and_name_what_is_left():
    P = np.arange(24.0).reshape(8, 3)
    R = np.repeat(np.eye(3)[None], 8, axis=0)
    ok = np.array([1, 1, 0, 1, 1, 1, 0, 1], bool)        # the last run is one point: dropped too
    runs, dropped, starts = reachable_runs([(5, P, R), (6, P[:3], R[:3])], [ok, np.zeros(3, bool)])
    assert [(k, len(p)) for k, p, _ in runs] == [(5, 2), (5, 3)]
    assert np.array_equal(runs[1][1], P[3:6])
    assert dropped == [(5, 2, 3), (5, 6, 8), (6, 0, 3)]
    assert starts == [0, 3]
