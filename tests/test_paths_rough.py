"""init-paths rough: layers on the true offset of the target (Section 6.1), on analytic and real patches.

Oracles: a sphere's offset by s is the sphere of radius R + s; the distance of
every path point to the target (libigl, independent of the grid) is its
layer's offset; an offset surface never folds (its triangles face the way the
distance grows); a concave patch whose vertex-normal offset folds gets a
number of paths in proportion to its area over the path spacing.
"""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from sculpt.geometry.mesh import height_field_mesh, load_mesh
from sculpt.paths import styles as st
from sculpt.paths.job import PatchJob, init_paths
from sculpt.paths.offset import layer_voxel, offset_layer
from sculpt.geometry.surface import SurfaceDistance, face_normals, vertex_normals
from tests.conftest import ROOT

W = 0.01       # tool width (m)
STEP = 0.003   # path step (m)


def _block(V, stock):
    """The clay block of sculpt.paths.job: the target's box grown by the stock except below."""
    return V.min(axis=0) - np.array([stock, stock, 0.0]), V.max(axis=0) + stock


def _folded_area(L) -> float:
    """Area fraction of a layer's triangles facing against the distance gradient (a fold; a few
    marching-cubes slivers across a crease of the offset may turn over, but no sheet)."""
    fn, area = face_normals(L.V, L.F)
    back = np.einsum("ij,ij->i", fn, L.normal[L.F].mean(axis=1)) <= 0
    return float(area[back].sum() / area.sum())


def _check_on_layers(res, target, faces):
    """Every path point at its layer's distance from the target, above the patch, normal = way out."""
    for p, off, n in zip(res.paths, res.offset, res.normals):
        np.testing.assert_allclose(target.closest(p.points)[0], off, atol=1e-9)
        foot = np.einsum("ij,ijk->ik", p.bary, target.V[target.F[p.face]])
        np.testing.assert_allclose(foot + off * n, p.points, atol=1e-12)
        np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1.0, atol=1e-12)
        assert np.isin(p.face, faces).all()


def test_sphere_cap_offset_is_the_sphere_of_radius_R_plus_s():
    R, stock, depth = 0.04, 0.008, 0.01
    m = trimesh.creation.icosphere(subdivisions=4, radius=R)
    V, F = np.asarray(m.vertices), np.asarray(m.faces, dtype=np.int64)
    cap = np.flatnonzero(V[F].mean(axis=1)[:, 2] > 0.3 * R)
    patch = st.PatchMesh.from_arrays(V, F, cap, None)
    target = SurfaceDistance(V, F)
    lo, hi = _block(V, stock)
    res = st.rough(patch, W, depth, lo, hi, stock, step=STEP, target=target)
    assert len(res.paths) > 0 and len(res.layers) >= 2
    _check_on_layers(res, target, cap)
    sag = R * (1 - np.cos(np.radians(3.0)))         # the icosphere's facets lie inside the sphere by < this
    for p, off, n in zip(res.paths, res.offset, res.normals):
        r = np.linalg.norm(p.points, axis=1)
        assert np.all(r <= R + off + 1e-9) and np.all(r >= R + off - sag), (r.min(), r.max(), R + off)
        assert np.einsum("ij,ij->i", n, p.points / r[:, None]).min() > 0.999       # radial normals
        assert np.all((p.points >= lo - 1e-9) & (p.points <= hi + 1e-9))
    for L in res.layers:
        assert _folded_area(L) == 0.0
        assert L.core.any() and np.isin(L.foot_face[L.core], cap).all()
    assert res.min_overlap >= 0.3 - 1e-9


def _channel(r=0.004, size=0.08, n=81, z0=0.02):
    """A flat top with a half-cylindrical channel of radius r along x: curvature radius r, concave."""
    u = np.linspace(-size / 2, size / 2, n)
    y = np.unique(np.concatenate([u, r * np.sin(np.linspace(-np.pi / 2, np.pi / 2, 25))]))
    X, Y = np.meshgrid(u, y, indexing="xy")
    Z = z0 - np.sqrt(np.maximum(r * r - Y * Y, 0.0))
    return height_field_mesh(X, Y, Z)


def test_concave_channel_does_not_fold_and_keeps_few_paths():
    V, F = _channel()
    stock = 0.01                                     # offset 10 mm over a concave radius of 4 mm
    # the vertex-normal offset folds: its triangles over the channel turn over
    VN = vertex_normals(V, F)
    fn_old, _ = face_normals(V + stock * VN, F)
    assert (np.einsum("ij,ij->i", fn_old, face_normals(V, F)[0]) < 0).any()
    patch = st.PatchMesh.from_arrays(V, F, np.arange(len(F)), None)
    target = SurfaceDistance(V, F)
    lo, hi = _block(V, stock)
    res = st.rough(patch, W, 0.01, lo, hi, stock, step=STEP, target=target, direction_deg=90.0)
    _check_on_layers(res, target, np.arange(len(F)))
    for L in res.layers:
        assert _folded_area(L) < 1e-3
    # an 80 x 80 mm layer at spacings of at most 7 mm: about 12 paths of 80 mm per layer
    per_layer = np.bincount(res.path_layer)
    assert per_layer.max() <= 20
    assert res.min_overlap >= 0.3 - 1e-9


def _head_chin():
    """The head example's decomposition: its mesh and the chin patch's faces (with overlap)."""
    from sculpt.core.config import load_design
    from sculpt.decompose import decompose

    design = load_design(ROOT / "examples" / "head" / "design.json")
    r = decompose(*load_mesh(ROOT / "examples" / "head" / "head.off"), design)
    return r.vertices, r.faces, np.asarray(r.patch_faces[r.patch_names.index("chin")], dtype=np.int64)


def test_head_chin_bounded_paths_overlap_and_coverage():
    # the chin meets the neck in a concave fold of a few mm radius: the vertex-normal layers folded
    # there and the level spacing ran to its 5000-level cap (65 876 paths on the example's chin)
    from sculpt.paths.coverage import coverage

    V, F, faces = _head_chin()
    stock = 0.01
    # moved along the vertex normals by the stock, about a fiftieth of the chin turns over
    fn_old, area_old = face_normals(V + stock * vertex_normals(V, F), F[faces])
    back = np.einsum("ij,ij->i", fn_old, face_normals(V, F[faces])[0]) < 0
    assert area_old[back].sum() > 0.01 * area_old.sum()
    patch = st.PatchMesh.from_arrays(V, F, faces, None)
    target = SurfaceDistance(V, F)
    lo, hi = _block(V, stock)
    res = st.rough(patch, W, 0.03, lo, hi, stock, step=STEP, target=target)
    _check_on_layers(res, target, faces)
    assert res.min_overlap >= 0.3 - 1e-9
    for li, L in enumerate(res.layers):
        assert _folded_area(L) < 1e-3
        Fc = L.F[np.all(L.core[L.F], axis=1)]
        on = [p.points for p, k in zip(res.paths, res.path_layer) if k == li]
        # parallel paths at spacing s cover an area A with about A / s of length; the levels are spaced
        # for the steepest part of the layer in each band of the slicing coordinate, so on the chin,
        # which wraps round that coordinate, the rest of a level runs closer (2.2 times here): allow 3
        length = sum(np.linalg.norm(np.diff(q, axis=0), axis=1).sum() for q in on)
        area = float(face_normals(L.V, Fc)[1].sum())
        assert length <= 3.0 * area / ((1 - 0.3) * W)
        # (0.986 on the outermost layer since the head's inward-wound faces are turned outwards)
        assert coverage(L.V, Fc, on, 0.5 * W, n_samples=4000) >= 0.98
    assert len(res.paths) < 100
    # no path doubles back on itself (thin loops round extrema of the slicing coordinate are opened,
    # points thrown across a crease of the layer dropped)
    for q in res.paths:
        d = np.diff(q.points, axis=0)
        d /= np.linalg.norm(d, axis=1)[:, None]
        assert np.einsum("ij,ij->i", d[:-1], d[1:]).min() >= np.cos(np.radians(150.0)) - 1e-9
    # same inputs, same paths
    again = st.rough(patch, W, 0.03, lo, hi, stock, step=STEP, target=target)
    assert len(again.paths) == len(res.paths)
    for p1, p2 in zip(res.paths, again.paths):
        assert p1.points.tobytes() == p2.points.tobytes() and p1.face.tobytes() == p2.face.tobytes()


def _channel_job():
    V, F = _channel()
    s = {"step_mm": 3.0, "min_overlap": 0.3, "path_order": "zigzag", "style": {"kind": "rough", "stock_mm": 10.0}}
    job = PatchJob(0, "p", s, "rect-10", W, 0.01, "patches.p.")
    out = init_paths(V, F, np.zeros(len(F), dtype=np.int64), [np.arange(len(F))], [[]], np.array([True]),
                     np.eye(4), [job], coverage_samples=2000)
    return V, F, out["arrays"], out["patches"]["p"]


def test_job_artefact_rough_contract_and_frames():
    # the arrays of init-paths: face/bary = closest target point, normal = layer normal; and
    # tool-directions' frames (sculpt.frames) incline along that normal where the foot is inside
    # the target's faces, not on its boundary (there see the next test)
    from sculpt.frames import tool_frames

    V, F, a, rep = _channel_job()
    k = np.repeat(np.arange(len(a["path_patch"])), np.diff(a["path_offsets"]))
    foot = np.einsum("ij,ijk->ik", a["bary"], V[F[a["face"]]])
    np.testing.assert_allclose(foot + a["path_offset"][k][:, None] * a["normal"], a["points"], atol=1e-12)
    np.testing.assert_allclose(SurfaceDistance(V, F).closest(a["points"])[0], a["path_offset"][k], atol=1e-9)
    assert rep["coverage"] >= 0.99 and rep["min_overlap"] >= 0.3 - 1e-9
    fr = tool_frames(a["points"], a["face"], a["bary"], a["path_offsets"], V, F, normals=a["normal"])
    np.testing.assert_allclose(fr.position, a["points"], atol=1e-12)
    incline = fr.rotation[:, :, 2]
    # away from the crease over the channel and from the target's rim
    inner = (np.abs(foot[:, 1]) > 0.006) & np.all(np.abs(foot[:, :2]) < 0.039, axis=1)
    assert inner.sum() > 100
    assert np.einsum("ij,ij->i", incline[inner], a["normal"][inner]).min() > np.cos(np.radians(1.0))


def test_frames_incline_along_the_layer_normal_round_the_rim():
    from sculpt.frames import tool_frames

    V, F, a, _ = _channel_job()
    fr = tool_frames(a["points"], a["face"], a["bary"], a["path_offsets"], V, F, normals=a["normal"])
    assert np.einsum("ij,ij->i", fr.rotation[:, :, 2], a["normal"]).min() > np.cos(np.radians(5.0))


def test_layer_voxel_follows_width_and_step():
    assert layer_voxel(0.01, 0.003) == pytest.approx(0.00125)
    assert layer_voxel(0.01, 0.002) == pytest.approx(0.001)
    V, F = _channel()
    with pytest.raises(ValueError):
        offset_layer(SurfaceDistance(V, F), np.arange(len(F)), 0.003, 0.00125, V.min(axis=0), V.max(axis=0))
