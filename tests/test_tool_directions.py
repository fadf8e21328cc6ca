"""The tool-directions stage end to end: toolpaths.npz in, poses.npz out; bad input refused."""

from __future__ import annotations

import hashlib
import numpy as np
import pytest
from conftest import grid_square, write_json
from test_curvature import cylinder_mesh

from sculpt.core.artefacts import load_npz, make_meta, save_npz, sha256_arrays
from sculpt.geometry.surface import SurfaceDistance, vertex_normals
from sculpt.robot.tool import tools_from_cell

def _write_toolpaths(path, V, F, paths, path_patch, names, mesh_sha=None, tools=None, offsets=None):
    """A toolpaths.npz (schemas/toolpaths.v1, owner init-paths) with paths snapped onto (V, F);
    a path with an offset s > 0 (``offsets`` (P,) m) is moved off the surface by s along the normal
    (a roughing layer of a surface flat under it)."""
    sd = SurfaceDistance(V, F)
    pts, face, bary, normal, value = [], [], [], [], []
    vn = vertex_normals(V, F)
    offsets = np.zeros(len(paths)) if offsets is None else np.asarray(offsets, dtype=np.float64)
    for P, s in zip(paths, offsets):
        C, f, b, _ = sd.snap(P)
        face.append(f), bary.append(b)
        n = np.einsum("nk,nkd->nd", b, vn[F[f]])
        n /= np.linalg.norm(n, axis=1, keepdims=True)
        pts.append(C + s * n if s > 0 else C)
        normal.append(n)
        value.append(np.linspace(0, 1, len(P)))
    off = np.concatenate([[0], np.cumsum([len(p) for p in paths])]).astype(np.int64)
    meta = make_meta("sculpt.toolpaths", 1, inputs={}, params={}, patch_names=names,
                     mesh_sha256=mesh_sha or sha256_arrays(V, F),
                     styles=[{"kind": "isoline"} for _ in names],
                     **({"tools": tools} if tools is not None else {}))
    lengths = [np.linalg.norm(np.diff(p, axis=0), axis=1).sum() for p in paths]
    save_npz(path, meta, {
        "points": np.concatenate(pts), "face": np.concatenate(face).astype(np.int64),
        "bary": np.concatenate(bary), "normal": np.concatenate(normal), "value": np.concatenate(value),
        "path_offsets": off, "path_patch": np.asarray(path_patch, dtype=np.int64),
        "path_offset": offsets, "path_closed": np.zeros(len(paths), dtype=bool),
        "path_ratio": np.asarray(lengths) / 0.01, "vertices": V, "faces": F,
    })
    return path


def _cell(tmp_path, tools=None):
    tools = tools or [{"name": "flat", "profile": "half"}, {"name": "round", "profile": "round"}]
    return write_json(tmp_path / "cell.json", {"schema": "sculpt.cell", "version": 1, "tools": tools})


def _design(tmp_path, patches=None, **extra):
    patches = patches if patches is not None else {
        "*": {"realign": {"threshold_per_m": 30.0, "r_near_mm": 5.0}},
        "left": {"tool": "round", "blade": "side", "lead_deg": 10.0},
    }
    return write_json(tmp_path / "design.json", {"schema": "sculpt.design", "version": 1, "mesh": "none.obj",
                                                 "patches": patches, **extra})


def _job(tmp_path):
    """Two patches on a cylinder r = 20 mm (curvature 50 1/m): 'right' helices, 'left' one axial line."""
    r = 0.02
    V, F = cylinder_mesh(r)
    s = np.linspace(-0.012, 0.012, 17)
    helix = lambda a0: np.stack([r * np.cos(a0 + s / r * np.cos(0.5)), r * np.sin(a0 + s / r * np.cos(0.5)),
                                 0.04 + s * np.sin(0.5)], 1)
    axial = np.stack([np.full_like(s, r), np.zeros_like(s), 0.04 + s], 1)
    paths = [helix(0.0), helix(1.0), axial]
    tp = _write_toolpaths(tmp_path / "toolpaths.npz", V, F, paths, [0, 0, 1], ["right", "left"])
    return tp, V, F


def test_end_to_end(tmp_path, run_cli):
    tp, V, F = _job(tmp_path)
    cell, design = _cell(tmp_path), _design(tmp_path, tool="flat")
    out = tmp_path / "poses.npz"
    rc, _, err = run_cli("tool-directions", "--toolpaths", tp, "--design", design, "--cell", cell, "-o", out)
    assert rc == 0, err
    poses = load_npz(out, "sculpt.poses")
    a, meta = poses.arrays, poses.meta
    src = load_npz(tp, "sculpt.toolpaths").arrays
    n = len(src["points"])
    assert a["position"].shape == (n, 3) and a["rotation"].shape == (n, 3, 3)
    R = a["rotation"]
    assert np.abs(np.einsum("nji,njk->nik", R, R) - np.eye(3)).max() < 1e-12
    assert np.abs(np.linalg.det(R) - 1).max() < 1e-12
    np.testing.assert_array_equal(a["path_offsets"], src["path_offsets"])
    np.testing.assert_array_equal(a["path_patch"], [0, 0, 1])
    np.testing.assert_array_equal(a["point_index"][:17], np.arange(17))
    # one tool for the job, another for the patch that names its own (Section 7.3)
    names = [t["name"] for t in meta["tools"]]
    assert names == ["flat", "round"]
    np.testing.assert_array_equal([names[k] for k in a["path_tool"]], ["flat", "flat", "round"])
    np.testing.assert_array_equal(a["path_blade"], [0, 0, 1])
    tools = tools_from_cell({"tools": [{"name": "flat", "profile": "half"}, {"name": "round", "profile": "round"}]})
    assert [t["fingerprint"] for t in meta["tools"]] == [t.fingerprint() for t in tools.values()]
    assert meta["mesh_sha256"] == sha256_arrays(V, F) and meta["patch_names"] == ["right", "left"]
    # bottom blade: the TCP is half a wire above the path, along the incline; side blade: the +y leg's middle is
    bottom = slice(0, 34)
    r = 0.5 * tools["flat"].wire_diameter
    np.testing.assert_allclose(a["position"][bottom], src["points"][bottom] + r * R[bottom][:, :, 2], atol=1e-12)
    side = slice(34, 51)
    B = tools["round"].blade_frame("side")
    leg_mid = a["position"][side] + np.einsum("nij,j->ni", R[side], B[:3, 3])
    np.testing.assert_allclose(leg_mid, src["points"][side], atol=1e-12)
    # curvature 1/r everywhere, above the threshold: re-aligned, facing around the cylinder
    np.testing.assert_allclose(a["curvature"], 50.0, rtol=0.06)
    assert a["realigned"].all() and meta["realigned_points"] == n
    assert np.abs(R[bottom, 2, 0]).max() < 0.05                       # facing has no axial part
    np.testing.assert_allclose(np.abs(a["realign_angle"][bottom]), 0.5, atol=0.05)
    # the axial path: the circumferential direction is perpendicular to the travel, where turning
    # would only cut a slit (eq. 6): the turn tapers to 0 there, never the 90 deg of plain eq. 2
    assert np.abs(a["realign_angle"][side]).max() < 0.02
    # the largest turn is within the default cap (45 deg), in meta and on the progress line
    largest = np.degrees(np.abs(a["realign_angle"]).max())
    assert meta["largest_turn_deg"] == pytest.approx(largest, abs=1e-6) and 0 <= largest <= 45.0
    assert f"largest turn from the path tangent {largest:.1f} deg" in err


def test_repeated_toolpath_points_give_finite_poses_without_warnings(tmp_path, run_cli):
    """Regression (bunny example): init-paths repeated a path's last point; the tangent stencil
    divided by the zero chord (RuntimeWarning, NaN). Poses must be finite and warning-free."""
    import warnings

    r = 0.02
    V, F = cylinder_mesh(r)
    s = np.linspace(-0.012, 0.012, 9)
    helix = np.stack([r * np.cos(s / r * np.cos(0.5)), r * np.sin(s / r * np.cos(0.5)), 0.04 + s * np.sin(0.5)], 1)
    paths = [np.vstack([helix, helix[-1:]]), np.vstack([helix[:1], helix[:1], helix])]
    tp = _write_toolpaths(tmp_path / "toolpaths.npz", V, F, paths, [0, 0], ["right"])
    out = tmp_path / "poses.npz"
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        rc, _, err = run_cli("tool-directions", "--toolpaths", tp, "--design", _design(tmp_path, {}),
                             "--cell", _cell(tmp_path), "-o", out)
    assert rc == 0, err
    a = load_npz(out, "sculpt.poses").arrays
    assert np.isfinite(a["position"]).all() and np.isfinite(a["rotation"]).all()
    # the repeated points carry the frame of the point they repeat
    np.testing.assert_array_equal(a["rotation"][9], a["rotation"][8])
    np.testing.assert_array_equal(a["rotation"][10], a["rotation"][11])


def test_same_inputs_same_bytes(tmp_path, run_cli):
    tp, _, _ = _job(tmp_path)
    cell, design = _cell(tmp_path), _design(tmp_path)
    h = []
    for name in ("a.npz", "b.npz"):
        rc, _, err = run_cli("tool-directions", "--toolpaths", tp, "--design", design, "--cell", cell,
                             "-o", tmp_path / name)
        assert rc == 0, err
        h.append(hashlib.sha256((tmp_path / name).read_bytes()).hexdigest())
    assert h[0] == h[1]


def test_toolpaths_from_another_mesh_refused(tmp_path, run_cli):
    V, F = grid_square(10, 0.1)
    P = np.stack([np.linspace(0.02, 0.08, 9), np.full(9, 0.05), np.zeros(9)], 1)
    tp = _write_toolpaths(tmp_path / "tp.npz", V, F, [P], [0], ["a"], mesh_sha=sha256_arrays(V * 2, F))
    out = tmp_path / "poses.npz"
    rc, _, err = run_cli("tool-directions", "--toolpaths", tp, "--design", _design(tmp_path, {}),
                         "--cell", _cell(tmp_path), "-o", out)
    assert rc == 2 and "mesh_sha256" in err and str(tp) in err and "Traceback" not in err
    assert not out.exists()


@pytest.mark.parametrize("tools, design_patches, field", [
    ([{"name": "t", "profile": "star"}], {}, "tools[0].profile"),
    ([{"name": "t", "width_mm": 0}], {}, "tools[0].width_mm"),
    ([{"name": "t", "width_mm": -3}], {}, "tools[0].width_mm"),
    ([{"name": "t"}], {"a": {"tool": "nope"}}, "patches.a.tool"),
    ([{"name": "t"}], {"*": {"realign": {"r_near_mm": 0}}}, "r_near_mm"),
    ([{"name": "t"}], {"a": {"realign": {"r_near_mm": 900}}}, "r_near_mm"),
    ([{"name": "t"}], {"a": {"realign": {"threshold_per_m": -5}}}, "threshold_per_m"),
    ([{"name": "t"}], {"a": {"lead_deg": 80}}, "lead_deg"),
])
def test_bad_input_exit_2_nothing_written(tmp_path, run_cli, tools, design_patches, field):
    V, F = grid_square(10, 0.1)
    P = np.stack([np.linspace(0.02, 0.08, 9), np.full(9, 0.05), np.zeros(9)], 1)
    tp = _write_toolpaths(tmp_path / "tp.npz", V, F, [P], [0], ["a"])
    out = tmp_path / "poses.npz"
    rc, _, err = run_cli("tool-directions", "--toolpaths", tp, "--design", _design(tmp_path, design_patches),
                         "--cell", _cell(tmp_path, tools), "-o", out)
    assert rc == 2, err
    assert field in err and "Traceback" not in err
    assert not out.exists()


def test_paths_spaced_for_another_tool_refused(tmp_path, run_cli):
    V, F = grid_square(10, 0.1)
    P = np.stack([np.linspace(0.02, 0.08, 9), np.full(9, 0.05), np.zeros(9)], 1)
    cell = _cell(tmp_path)
    flat = tools_from_cell({"tools": [{"name": "flat", "profile": "half"}]})["flat"]
    rec = {"name": "flat", "width_m": flat.width, "depth_m": flat.depth, "fingerprint": flat.fingerprint()}
    # spaced for 'flat', the design now asks for 'round'
    tp = _write_toolpaths(tmp_path / "tp.npz", V, F, [P], [0], ["a"], tools=[rec])
    out = tmp_path / "poses.npz"
    rc, _, err = run_cli("tool-directions", "--toolpaths", tp, "--design", _design(tmp_path, {"a": {"tool": "round"}}),
                         "--cell", cell, "-o", out)
    assert rc == 2 and "tools[0]" in err and "spaced for tool 'flat'" in err and not out.exists()
    # the same tool: accepted
    rc, _, err = run_cli("tool-directions", "--toolpaths", tp, "--design", _design(tmp_path, {"a": {"tool": "flat"}}),
                         "--cell", cell, "-o", out)
    assert rc == 0, err


def test_roughing_paths_keep_their_offset_and_layer_normal(tmp_path, run_cli):
    """A roughing path 10 mm over a plane and a finishing path on it: poses.npz carries path_offset,
    the roughing path's TCP rides on its layer along the layer's normal; without roughing paths
    the array is left out (absent = every path on the target)."""
    V, F = grid_square(10, 0.1)
    P = np.stack([np.linspace(0.02, 0.08, 9), np.full(9, 0.05), np.zeros(9)], 1)
    cell, design = _cell(tmp_path), _design(tmp_path, {}, tool="flat")
    tp = _write_toolpaths(tmp_path / "tp.npz", V, F, [P, P[::-1]], [0, 0], ["a"], offsets=[0.01, 0.0])
    out = tmp_path / "poses.npz"
    rc, _, err = run_cli("tool-directions", "--toolpaths", tp, "--design", design, "--cell", cell, "-o", out)
    assert rc == 0, err
    assert "1 roughing paths inclined along their layer's normal" in err
    a = load_npz(out, "sculpt.poses").arrays
    assert a["path_offset"].dtype == np.float64
    np.testing.assert_array_equal(a["path_offset"], [0.01, 0.0])
    src = load_npz(tp, "sculpt.toolpaths").arrays
    r = 0.5 * tools_from_cell({"tools": [{"name": "flat", "profile": "half"}]})["flat"].wire_diameter
    np.testing.assert_allclose(a["rotation"][:, :, 2], np.tile([0.0, 0.0, 1.0], (18, 1)), atol=1e-12)
    np.testing.assert_allclose(a["position"][:, 2], [0.01 + r] * 9 + [r] * 9, atol=1e-12)
    np.testing.assert_allclose(a["position"][:9, :2], src["points"][:9, :2], atol=1e-12)
    # no roughing path: no array, the file as before
    tp0 = _write_toolpaths(tmp_path / "tp0.npz", V, F, [P, P[::-1]], [0, 0], ["a"])
    rc, _, err = run_cli("tool-directions", "--toolpaths", tp0, "--design", design, "--cell", cell,
                         "-o", tmp_path / "p0.npz")
    assert rc == 0, err
    assert "roughing" not in err
    a0 = load_npz(tmp_path / "p0.npz", "sculpt.poses").arrays
    assert "path_offset" not in a0
    np.testing.assert_array_equal(a0["rotation"][9:], a["rotation"][9:])
