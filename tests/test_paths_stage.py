"""sculpt init-paths end to end: decompose -> init-paths on analytic meshes, report, refusals, determinism."""

from __future__ import annotations

import hashlib
import json

import numpy as np
import pytest

from sculpt.core.artefacts import load_json, load_npz
from sculpt.geometry.surface import SurfaceDistance
from tests.conftest import write_json
from tests.test_paths_meshes import hemisphere

R_MM = 50.0


def _mesh_file(tmp_path, closed=False):
    import trimesh

    V, F = hemisphere(R_MM, 14, 40)
    if closed:
        m = trimesh.creation.icosphere(subdivisions=3, radius=R_MM)
        V, F = m.vertices, m.faces
    path = tmp_path / ("ball.ply" if closed else "dome.ply")
    trimesh.Trimesh(V, F, process=False).export(path)
    return path


def _setup(tmp_path, patches=None, closed=False, **design_extra):
    mesh = _mesh_file(tmp_path, closed)
    design = {"schema": "sculpt.design", "version": 1, "mesh": mesh.name, "units": "mm", "placement": "none",
              "patches": patches or {}, **design_extra}
    d = write_json(tmp_path / "design.json", design)
    c = write_json(tmp_path / "cell.json", {"schema": "sculpt.cell", "version": 1,
                                            "tools": [{"name": "rect-10", "width_mm": 10.0, "depth_mm": 30.0},
                                                      {"name": "half-5", "profile": "half", "width_mm": 10.0}]})
    return d, c


def _run(run_cli, tmp_path, d, c, name="toolpaths.npz"):
    patches = tmp_path / "patches.npz"
    if not patches.exists():
        rc, _, err = run_cli("decompose", "--design", d, "-o", patches, "-q")
        assert rc == 0, err
    out = tmp_path / "out" / name
    rc, o, err = run_cli("init-paths", "--patches", patches, "--design", d, "--cell", c, "-o", out,
                         "--coverage-samples", "4000")
    return rc, err, out


def test_isoline_end_to_end_arrays_report_and_surface(tmp_path, run_cli):
    corners = [[R_MM, 0, 0], [0, R_MM, 0], [-R_MM, 0, 0], [0, -R_MM, 0]]
    d, c = _setup(tmp_path, {"all": {"corners": corners, "distribution": {"kind": "power", "exponent": 1.5}}})
    rc, err, out = _run(run_cli, tmp_path, d, c)
    assert rc == 0, err
    tp = load_npz(out, "sculpt.toolpaths")
    a = tp.arrays
    V, F = a["vertices"], a["faces"]
    assert tp.meta["patch_names"] == ["all"] and tp.meta["styles"][0]["kind"] == "isoline"
    off = a["path_offsets"]
    assert off[0] == 0 and off[-1] == len(a["points"]) and len(off) == len(a["path_patch"]) + 1
    d_surf, _, _ = SurfaceDistance(V, F).closest(a["points"])
    assert d_surf.max() < 1e-9
    np.testing.assert_allclose(np.einsum("ij,ijk->ik", a["bary"], V[F[a["face"]]]), a["points"], atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(a["normal"], axis=1), 1.0, atol=1e-12)
    # outward on a sphere: the normal is close to the radial direction
    radial = a["points"] / np.linalg.norm(a["points"], axis=1)[:, None]
    assert np.einsum("ij,ij->i", radial, a["normal"]).min() > 0.98
    # corners snapped to the boundary vertices nearest the design points (mesh mm -> m)
    cv = tp.meta["corners"][0]
    np.testing.assert_allclose(V[cv], np.array(corners) * 1e-3, atol=1e-9)
    rep = load_json(out.parent / "toolpaths-report.json", "sculpt.toolpaths-report")
    r = rep["patches"]["all"]
    assert r["n_paths"] == len(a["path_patch"]) and r["n_points"] == len(a["points"])
    assert r["min_overlap"] >= 0.3 - 1e-9 and r["coverage"] > 0.99 and r["tool_width_m"] == pytest.approx(0.01)
    lengths = [np.linalg.norm(np.diff(a["points"][off[k]:off[k + 1]], axis=0), axis=1).sum()
               for k in range(len(off) - 1)]
    assert r["total_length_m"] == pytest.approx(sum(lengths))
    # spacing figures of the report: the steps measured on the arrays, dropped paths summed over patches
    steps = np.linalg.norm(np.diff(a["points"], axis=0), axis=1)
    inside = np.ones(len(steps), dtype=bool)
    inside[off[1:-1] - 1] = False                                 # not across two paths
    assert r["step_max_m"] == pytest.approx(steps[inside].max()) and r["step_max_m"] <= 0.003 * 1.05
    assert r["step_min_m"] == pytest.approx(steps[inside].min()) and r["step_min_m"] >= 0.2 * 0.003
    assert r["max_normal_turn_deg"] <= 30.5
    assert rep["dropped_paths"] == sum(p["dropped_paths"] for p in rep["patches"].values())
    np.testing.assert_allclose(a["path_ratio"], np.array(lengths) / 0.01)
    assert rep["warnings"] == []


def test_deterministic_bytes(tmp_path, run_cli):
    d, c = _setup(tmp_path, {"all": {"style": {"kind": "stipple", "seed": 4}}})
    rc1, err, out1 = _run(run_cli, tmp_path, d, c, "a.npz")
    assert rc1 == 0, err
    (out1.parent / "toolpaths-report.json").rename(out1.parent / "a.json")
    rc2, _, out2 = _run(run_cli, tmp_path, d, c, "b.npz")
    h = lambda p: hashlib.sha256(p.read_bytes()).hexdigest()  # noqa: E731
    assert h(out1) == h(out2)
    assert h(out1.parent / "a.json") == h(out2.parent / "toolpaths-report.json")


def test_low_coverage_warning_names_patch(tmp_path, run_cli):
    d, c = _setup(tmp_path, {"all": {"n_paths": 3}})
    rc, err, out = _run(run_cli, tmp_path, d, c)
    assert rc == 0
    assert "warning: patch 'all': coverage" in err
    rep = json.loads((out.parent / "toolpaths-report.json").read_text())
    assert any("'all'" in w and "coverage" in w for w in rep["warnings"])
    assert rep["patches"]["all"]["coverage"] < 0.99


@pytest.mark.parametrize("kind", ["contour", "short-stroke", "rough"])
def test_other_styles_end_to_end(tmp_path, run_cli, kind):
    style = {"kind": kind}
    if kind == "short-stroke":
        style.update(alignment="radial", center=[0, 0, R_MM], ratio=2.5)
    d, c = _setup(tmp_path, {"*": {"style": style, "tool": "half-5"}})
    rc, err, out = _run(run_cli, tmp_path, d, c)
    assert rc == 0, err
    a = load_npz(out, "sculpt.toolpaths").arrays
    rep = json.loads((out.parent / "toolpaths-report.json").read_text())["patches"]["all"]
    assert rep["tool"] == "half-5" and rep["tool_width_m"] == pytest.approx(0.005)
    if kind == "short-stroke":
        assert 2.5 * 0.95 <= rep["ratio"]["min"] and rep["ratio"]["max"] <= 3.0
        assert np.all(a["value"] >= 0) and np.all(a["value"] <= 1)
    if kind == "contour":
        assert a["path_closed"].all() and rep["coverage"] > 0.99
    if kind == "rough":
        assert a["path_offset"].min() == pytest.approx(0.01) and rep["layers"] >= 2
        # rough points lie on the true offset of the target by path_offset: path_offset along the
        # (unit) layer normal from the closest target point that face/bary give
        from sculpt.geometry.surface import SurfaceDistance

        k = np.repeat(np.arange(len(a["path_patch"])), np.diff(a["path_offsets"]))
        foot = np.einsum("ij,ijk->ik", a["bary"], a["vertices"][a["faces"][a["face"]]])
        np.testing.assert_allclose(foot + a["path_offset"][k][:, None] * a["normal"], a["points"], atol=1e-12)
        d = SurfaceDistance(a["vertices"], a["faces"]).closest(a["points"])[0]
        np.testing.assert_allclose(d, a["path_offset"][k], atol=1e-9)


@pytest.mark.parametrize("patch,field,needle", [
    ({"corners": [[R_MM, 0, 0], [0, R_MM, 0], [-R_MM, 0, 20], [0, -R_MM, 0]]}, "patches.all.corners[2]", "tolerance"),
    ({"corners": [[R_MM, 0, 0], [0, R_MM, 0], [0, R_MM, 0.5], [0, -R_MM, 0]]}, "patches.all.corners[2]", "same boundary vertex"),
    ({"distribution": {"kind": "breakpoints", "points": [[0, 0], [0.5, 0.7], [1, 0.6]]}},
     "patches.all.distribution.points[2][1]", "monotone"),
    ({"distribution": {"kind": "breakpoints", "points": [[0, 0], [0.5, 1.5], [1, 1]]}},
     "patches.all.distribution.points[1][1]", "[0, 1]"),
    ({"tool": "nope"}, "patches.all.tool", "unknown tool"),
])
def test_refusals_name_the_field_and_write_nothing(tmp_path, run_cli, patch, field, needle):
    d, c = _setup(tmp_path, {"all": patch})
    rc, err, out = _run(run_cli, tmp_path, d, c)
    assert rc == 2, err
    assert f"{d}: {field}:" in err and needle in err and "Traceback" not in err
    assert not out.exists() and not (out.parent / "toolpaths-report.json").exists()


def test_star_defaults_are_named_where_written(tmp_path, run_cli):
    d, c = _setup(tmp_path, {"*": {"distribution": {"kind": "breakpoints", "points": [[0, 0.5], [1, 0.2]]}}})
    rc, err, out = _run(run_cli, tmp_path, d, c)
    assert rc == 2 and "patches.*.distribution.points[1][1]" in err


def test_non_disk_patch_refused_but_rough_allowed(tmp_path, run_cli):
    d, c = _setup(tmp_path, closed=True)
    rc, err, out = _run(run_cli, tmp_path, d, c)
    assert rc == 2 and "patches.all" in err and "not a topological disk" in err and not out.exists()
    write_json(d, {**json.loads(d.read_text()), "patches": {"all": {"style": {"kind": "rough", "stock_mm": 5}}}})
    rc, err, out = _run(run_cli, tmp_path, d, c)
    assert rc == 0, err
