"""Cut points beyond any configuration (:mod:`sculpt.optimise.reach`): the TCP body is part of the
robot, an undercut at the table is refused whatever the tilt, a side cut is kept by a tilt, and
paths are split around what is dropped."""

from __future__ import annotations

import numpy as np
import pytest

from sculpt.core.config import load_cell
from sculpt.optimise.reach import body_clearance, reachable_runs
from sculpt.robot.clearance import tcp_body
from sculpt.robot import Cell
from sculpt.robot.tool import tools_from_cell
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


def _ring(radius, height, n):
    """TCP poses round a vertical cylinder of the workpiece frame: on its side at ``height``,
    the handle along the outward normal, facing along the ring."""
    th = np.linspace(0.0, 2.0 * np.pi, n, endpoint=False)
    P = np.column_stack([radius * np.cos(th), radius * np.sin(th), np.full(n, height)])
    R = np.stack([_frame([np.cos(t), np.sin(t), 0.0], [-np.sin(t), np.cos(t), 0.0]) for t in th])
    return P, R


@pytest.fixture(scope="module")
def post():
    """Clay: a vertical cylinder 10 cm in radius, 12 cm tall, on the turntable."""
    import trimesh

    from sculpt.geometry.clay import Clay

    m = trimesh.creation.cylinder(radius=0.10, height=0.12, sections=64)
    m.apply_translation([0.0, 0.0, 0.06])
    return Clay(np.asarray(m.vertices), np.asarray(m.faces), 0.003)


def _params(cell):
    cfg = load_cell(ROOT / "examples" / "eye" / "cell.json")
    return cfg["optimise"]


def test_a_ring_round_the_clay_is_cut_in_pieces_each_carried_clear(cell, post):
    """No one branch, table angle and tilt carries a ring round a post (the arm would reach
    behind the clay): the pieces cover the ring in order, and each one's hint, followed by the
    seed's branch_run, is a run whose robot clears obstacles, workpiece and itself (measured
    independently at every pose, not just the measured ones)."""
    from sculpt.robot.clearance import sphere_clearance_arrays
    from sculpt.optimise.reach import configuration_pieces
    from sculpt.optimise.seed import branch_run
    from sculpt.robot.tool import pose_matrices

    tool = cell.tool("rect-10")
    p = _params(cell)
    P, R = _ring(0.1005, 0.06, 48)
    pieces, left = configuration_pieces(cell, tool, post, P, R, p)
    assert len(pieces) >= 2
    spans = sorted([(a, b) for a, b, _ in pieces] + list(left))
    assert spans[0][0] == 0 and spans[-1][1] == len(P)
    assert all(b0 == a1 for (_, b0), (a1, _) in zip(spans[:-1], spans[1:]))       # contiguous, no overlap
    assert sum(b - a for a, b in left) <= 2
    for a, b, (Rt, angle, br) in pieces:
        q, ok = branch_run(cell, tool, pose_matrices(P[a:b], R[a:b] @ Rt), angle, br)
        assert np.all(ok)
        np.testing.assert_allclose(cell.tool_poses(q, tool), pose_matrices(P[a:b], R[a:b] @ Rt), atol=1e-7)
        assert np.abs(np.diff(q, axis=0)).max() <= 1.0 + 1e-9
        clear = np.min(list(sphere_clearance_arrays(cell, tool, post, q).values()), axis=0)
        assert clear.min() > -0.002          # between measured poses (every second) a little may be lost


def test_a_short_arc_in_reach_stays_one_piece(cell, post):
    """An arc on the robot's side of the post: one piece, hint's run clear by the margin."""
    from sculpt.robot.clearance import sphere_clearance_arrays
    from sculpt.optimise.reach import configuration_pieces
    from sculpt.optimise.seed import branch_run
    from sculpt.robot.tool import pose_matrices

    tool = cell.tool("rect-10")
    p = _params(cell)
    P, R = _ring(0.1005, 0.06, 48)
    # the side facing the robot (its base at the world origin, the table at +x): angles about pi
    q0 = np.zeros((1, cell.nq))
    W = cell.world_to_workpiece(q0)[0]
    towards = -(W[:3, :3].T @ W[:3, 3])[:2]
    th = np.arctan2(P[:, 1], P[:, 0])
    near = np.abs((th - np.arctan2(towards[1], towards[0]) + np.pi) % (2 * np.pi) - np.pi) < 0.5
    sel = np.flatnonzero(near)
    pieces, left = configuration_pieces(cell, tool, post, P[sel], R[sel], p)
    assert left == [] and len(pieces) == 1 and pieces[0][:2] == (0, len(sel))
    Rt, angle, br = pieces[0][2]
    q, ok = branch_run(cell, tool, pose_matrices(P[sel], R[sel] @ Rt), angle, br)
    clear = np.min(list(sphere_clearance_arrays(cell, tool, post, q).values()), axis=0)
    assert ok.all() and clear.min() >= p["clearance_margin_m"] - 1e-9


def test_floored_clearances_agree_where_they_are_measured(cell, post):
    """sphere_clearance_arrays with a floor: the same values where every class before is above
    it, -inf after the first class below it."""
    from sculpt.robot.clearance import sphere_clearance_arrays

    tool = cell.tool("rect-10")
    rng = np.random.default_rng(5)
    q = cell.rest_q + rng.uniform(-1.2, 1.2, (200, cell.nq))
    full = sphere_clearance_arrays(cell, tool, post, q, cutoff=0.01)
    part = sphere_clearance_arrays(cell, tool, post, q, cutoff=0.01, floor=0.0)
    assert list(full) == list(part)
    alive = np.ones(len(q), bool)
    for name in full:
        np.testing.assert_allclose(part[name][alive], full[name][alive])
        assert np.all(np.isneginf(part[name][~alive]))
        alive &= full[name] >= 0.0
    assert 0 < alive.sum() < len(q)          # some configurations pass, some are cut short


def test_the_seed_puts_every_piece_on_a_clear_configuration(cell, post):
    """split_by_configuration over a ring: pieces of path 7 with their starts; the seed, given the
    hints, puts every piece's approach, cut and retract on a configuration clear of the post,
    the table and the robot."""
    from sculpt.robot.clearance import sphere_clearance
    from sculpt.optimise.reach import split_by_configuration
    from sculpt.optimise.layout import build_layout
    from sculpt.optimise.seed import seed

    tool = cell.tool("rect-10")
    p = _params(cell)
    P, R = _ring(0.1005, 0.06, 48)
    # the run starts at point 3 of its path (as after reachable_runs): the starts count from there
    runs, starts, hints, left = split_by_configuration(cell, tool, post, [(7, P, R)], [3], p)
    assert len(runs) >= 2 and all(k == 7 for k, _, _ in runs) and starts[0] == 3 and not left
    assert [s - 3 for s in starts[1:]] == list(np.cumsum([len(x) for _, x, _ in runs])[:-1])
    from sculpt.optimise.reach import split_paths
    assert split_paths(runs + [(9, P, R)], starts + [0]) == [{"path": 7, "pieces": len(runs), "starts": starts}]
    lay = build_layout(runs, p)

    def score(q_run):
        return min(p["clearance_margin_m"], sphere_clearance(cell, tool, post, q_run))

    score.enough = p["clearance_margin_m"]

    q, out, unreachable = seed(cell, tool, lay, p, score=score, hints=hints)
    assert not unreachable and len(out.cuts) == len(runs)
    assert min(sphere_clearance(cell, tool, post, q[a:b]) for _, a, b in out.cuts) >= 0.0


def _clearances(cell, tool, clay, P, R, Rt, angle):
    """Every IK branch of the TCP poses (P (n, 3), R (n, 3, 3)) tilted by Rt, on one table angle,
    and its whole-robot clearance, measured all at once: (n, 8) clearances (-inf where the branch
    does not exist) and the configurations (n, 8, nq)."""
    from sculpt.robot.clearance import sphere_clearance_arrays
    from sculpt.robot.ik import ik_branches
    from sculpt.robot.tool import pose_matrices

    Q, valid = ik_branches(cell, tool, pose_matrices(P, R @ Rt), angle)
    C = np.full(valid.shape, -np.inf)
    if valid.any():
        C[valid] = np.min(list(sphere_clearance_arrays(cell, tool, clay, Q[valid], cutoff=0.01,
                                                       floor=0.0).values()), axis=0)
    return C, Q


def test_measured_on_demand_is_what_the_batched_clearances_give(cell, post):
    """configuration_pieces measures each pose's branches only where asked (_Measures): the
    values it has are those of measuring every branch of the same poses at once, the cut's per
    pose and branch, the approach's and retract's the least over their poses."""
    from sculpt.optimise.reach import _Measures
    from sculpt.optimise.layout import lead_poses, tilt_rotations

    tool = cell.tool("rect-10")
    p = _params(cell)
    P, R = _ring(0.1005, 0.06, 24)
    idx = np.arange(len(P))
    combos = [(Rt, a) for Rt in tilt_rotations([20.0]) for a in (0.0, np.pi)]
    lead = (int(p["inter_points"]), p["inter_lift_m"], p["inter_lead_m"])
    ms = _Measures(cell, tool, post, P, R, idx, combos, lead)
    rng = np.random.default_rng(2)
    wants = [((int(r), int(c)), rng.random(8) < 0.5)
             for r, c in zip(rng.integers(0, 24, 30), rng.integers(0, 4, 30))]
    wants += [((int(r), int(c), bool(i)), rng.random(8) < 0.5)
              for r, c, i in zip(rng.integers(0, 24, 10), rng.integers(0, 4, 10), rng.integers(0, 2, 10))]
    assert ms.measure(wants)
    for key, mask in wants:
        r, c = key[0], key[1]
        if len(key) == 2:
            C, Q = _clearances(cell, tool, post, P[r:r + 1], R[r:r + 1], *combos[c])
            C, Q = C[0], Q[0]
        else:
            Pl, Rl = lead_poses(P[r], R[r], *lead, into=key[2])
            C, Q = _clearances(cell, tool, post, Pl, Rl, *combos[c])
            C, Q = C.min(axis=0), Q
        got = ms.C(key)
        assert np.array_equal(ms.Q(key), Q, equal_nan=True)
        assert np.array_equal(got[mask], C[mask])              # measured where asked (or -inf: no branch)
        assert np.all(np.isnan(got[~mask]) | (got[~mask] == C[~mask]))     # elsewhere not yet, or the same


def test_body_clearance_is_the_best_over_every_angle_and_tilt(cell, post):
    """body_clearance skips the angles and tilts that cannot raise a point's best: the same values,
    bit for bit, as measuring every one."""
    from sculpt.robot.primitives import primitive_distance
    from sculpt.optimise.reach import _angles
    from sculpt.optimise.layout import tilt_rotations

    tool = cell.tool("rect-10")
    P, R = _ring(0.1005, 0.06, 48)
    down = P * [1.0, 1.0, 0.0] + [0.0, 0.0, 0.002]        # under the clay, the handle into the table
    P = np.vstack([P, down])
    R = np.concatenate([R, np.repeat(_frame([0, 0, -1], [0, 1, 0])[None], len(down), axis=0)])
    tilts = [20.0, -20.0, 40.0]
    got = body_clearance(cell, tool, post, P, R, tilts)
    centres, radii = tcp_body(cell, tool)
    n, K = len(P), len(radii)
    obstacles = [ob for ob in cell.collision.obstacles if cell.flange_joint not in ob.exclude_links]
    best = np.full(n, -np.inf)
    for Rt in tilt_rotations(tilts):
        X = np.einsum("nij,kj->nki", R @ Rt, centres) + P[:, None]
        clear_w = (post.query(X.reshape(-1, 3), 0.01)[1] - np.tile(radii, n)).reshape(n, K).min(axis=1)
        for a in _angles(cell):
            q = np.zeros((1, cell.nq))
            q[0, -1] = a
            W = cell.world_to_workpiece(q)[0]
            D = primitive_distance(obstacles, X.reshape(-1, 3) @ W[:3, :3].T + W[:3, 3])[0].min(axis=1) \
                - np.tile(radii, n)
            best = np.maximum(best, np.minimum(clear_w, D.reshape(n, K).min(axis=1)))
    assert np.array_equal(got, best)
    assert (got < 0).any() and (got > 0).any()
