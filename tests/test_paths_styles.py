"""init-paths styles: Poisson-disk strokes, ratios, contours, roughing layers, overlap, order, on-surface points."""

from __future__ import annotations

import numpy as np
import pytest

from sculpt.paths import boundary as bnd
from sculpt.paths import styles as st
from sculpt.paths.coverage import coverage
from sculpt.geometry.surface import SurfaceDistance
from tests.conftest import grid_square
from tests.test_paths_core import SQUARE_CORNERS
from tests.test_paths_meshes import hemisphere

W = 0.01  # tool width (m)


def _hemi_patch(R=0.05, n_lat=16, n_lon=48):
    V, F = hemisphere(R, n_lat, n_lon)
    loop = bnd.boundary_loops(F)[0]
    return V, F, st.PatchMesh.from_arrays(V, F, np.arange(len(F)), loop)


def _square_patch(n=30, size=0.1, **kw):
    V, F = grid_square(n, size)
    loop = bnd.boundary_loops(F)[0]
    return V, F, st.PatchMesh.from_arrays(V, F, np.arange(len(F)), loop, SQUARE_CORNERS * size, 1e-6, **kw)


def _on_surface(V, F, paths):
    P = np.concatenate([p.points for p in paths])
    d, _, _ = SurfaceDistance(V, F).closest(P)
    face = np.concatenate([p.face for p in paths])
    bary = np.concatenate([p.bary for p in paths])
    return d.max(), np.abs(np.einsum("ij,ijk->ik", bary, V[F[face]]) - P).max(), bary.min()


def _segment_gap(A: np.ndarray, B: np.ndarray) -> float:
    """Largest distance from a point of polyline A to polyline B (exact point-to-segment)."""
    a, b = B[:-1], B[1:]
    ab = b - a
    t = np.clip(np.einsum("pkj,kj->pk", A[:, None, :] - a[None], ab) / np.einsum("kj,kj->k", ab, ab), 0, 1)
    C = a[None] + t[..., None] * ab[None]
    return float(np.linalg.norm(A[:, None, :] - C, axis=2).min(axis=1).max())


def test_isoline_spacing_gives_min_overlap_everywhere_on_hemisphere():
    V, F, patch = _hemi_patch()
    res = st.isoline(patch, W, n_paths=None, spacing=None, min_overlap=0.3, step=0.003)
    assert res.min_overlap >= 0.3 - 1e-9
    by_level = {}
    for p, g in zip(res.paths, res.group):
        by_level.setdefault(int(g), []).append(p.points)
    levels = sorted(by_level)
    worst = 0.0
    for k0, k1 in zip(levels[:-1], levels[1:]):
        A, B = np.concatenate(by_level[k0]), np.concatenate(by_level[k1])
        worst = max(worst, _segment_gap(A, by_level[k1][0]), _segment_gap(B, by_level[k0][0]))
    assert 1 - worst / W >= 0.3 - 1e-3           # independent exact measure agrees
    assert 1 - worst / W == pytest.approx(res.min_overlap, abs=0.01)
    dmax, drec, bmin = _on_surface(V, F, res.paths)
    assert dmax < 1e-9 and drec < 1e-12 and bmin >= -1e-12
    assert coverage(V, F, [p.points for p in res.paths], W / 2) > 0.99


def test_zigzag_alternates_and_one_way_keeps_direction():
    _, _, patch = _square_patch()
    zz = st.isoline(patch, W, n_paths=6, step=0.003, path_order="zigzag")
    ow = st.isoline(patch, W, n_paths=6, step=0.003, path_order="one-way")
    starts_zz = [p.points[0, 1] for p in zz.paths]
    starts_ow = [p.points[0, 1] for p in ow.paths]
    assert starts_zz == pytest.approx([starts_zz[0], 0.1 - starts_zz[0]] * 3, abs=1e-12)
    assert starts_ow == pytest.approx([starts_ow[0]] * 6, abs=1e-12)
    xs = [p.points[0, 0] for p in zz.paths]
    np.testing.assert_allclose(xs, (np.arange(6) + 0.5) / 6 * 0.1, atol=1e-12)   # even levels, in order


def test_poisson_disk_minimum_distance_and_density():
    V, F = hemisphere(0.05, 16, 48)
    r = 0.006
    pts, face, bary = st.poisson_disk(V, F, r, seed=3)
    from scipy.spatial.distance import pdist

    assert pdist(pts).min() >= r
    np.testing.assert_allclose(np.einsum("ij,ijk->ik", bary, V[F[face]]), pts, atol=1e-15)
    # maximal: a hexagonal packing of radius r covers area sqrt(3)/2 r^2 per point; dart throwing
    # reaches roughly half to three quarters of that density
    area = 2 * np.pi * 0.05 ** 2
    assert 0.4 < len(pts) / (area / (np.sqrt(3) / 2 * r ** 2)) < 0.95


@pytest.mark.parametrize("kind,ratio,direction,align", [("stipple", 1.0, "random", "field"),
                                                         ("short-stroke", 2.0, "aligned", "radial"),
                                                         ("short-stroke", 2.5, "aligned", "contour"),
                                                         ("short-stroke", 1.5, "aligned", "field")])
def test_stroke_ratios_in_range_and_points_on_surface(kind, ratio, direction, align):
    V, F, patch = _hemi_patch()
    res = st.strokes(patch, W, ratio, 0.7 * W, direction, align, seed=1)
    assert len(res.paths) > 50
    assert np.all(np.abs(res.ratios - ratio) < 0.05 * ratio)
    if kind == "short-stroke":
        assert np.all((res.ratios >= 1.5 * 0.97) & (res.ratios <= 3.0))
    dmax, drec, _ = _on_surface(V, F, res.paths)
    assert dmax < 1e-9 and drec < 1e-12
    # strokes slide inside where the rim clips them, so their ends stay on the patch
    rim = np.concatenate([p.points[[0, -1]] for p in res.paths])
    assert np.all(rim[:, 2] >= -1e-12)


def test_stroke_alignment_maps():
    V, F, patch = _hemi_patch()
    res = st.strokes(patch, W, 2.0, 0.7 * W, "aligned", "radial", center=np.array([0, 0, 0.05]), seed=0)
    for p in res.paths:
        d = p.points[-1] - p.points[0]
        mid = p.points[len(p.points) // 2]
        radial = mid - np.array([0, 0, 0.05])
        n = mid / np.linalg.norm(mid)
        radial -= radial.dot(n) * n
        if np.linalg.norm(radial) > 0.01:  # away from the pole, strokes point away from the centre
            assert d.dot(radial) / (np.linalg.norm(d) * np.linalg.norm(radial)) > 0.9
    # contour alignment on a hemisphere: along circles of latitude (z nearly constant along a stroke)
    res = st.strokes(patch, W, 2.0, 0.7 * W, "aligned", "contour", seed=0)
    dz = np.array([abs(p.points[-1, 2] - p.points[0, 2]) for p in res.paths])
    assert np.median(dz) < 0.1 * 2 * W


def test_stroke_determinism_and_seed():
    _, _, patch = _hemi_patch(n_lat=8, n_lon=24)
    a = st.strokes(patch, W, 1.0, 0.7 * W, "random", "field", seed=5)
    b = st.strokes(patch, W, 1.0, 0.7 * W, "random", "field", seed=5)
    c = st.strokes(patch, W, 1.0, 0.7 * W, "random", "field", seed=6)
    pa = np.concatenate([p.points for p in a.paths])
    assert np.array_equal(pa, np.concatenate([p.points for p in b.paths]))
    pc = np.concatenate([p.points for p in c.paths])
    assert pa.shape != pc.shape or not np.array_equal(pa, pc)


def test_contour_follows_lines_of_equal_boundary_distance_on_hemisphere():
    R = 0.05
    V, F, patch = _hemi_patch(R, 24, 72)
    res = st.contour(patch, W, n_paths=None, spacing=None, min_overlap=0.3, step=0.003)
    assert all(p.closed for p in res.paths)
    for p in res.paths:
        arc = R * (np.pi / 2 - np.arccos(np.clip(p.points[:, 2] / np.linalg.norm(p.points, axis=1), -1, 1)))
        assert np.ptp(arc) < 0.05 * W          # a circle of latitude
        assert np.allclose(p.points[0], p.points[-1])
    assert res.min_overlap >= 0.3 - 1e-9
    assert coverage(V, F, [p.points for p in res.paths], W / 2) > 0.99
    dmax, drec, _ = _on_surface(V, F, res.paths)
    assert dmax < 1e-9 and drec < 1e-12
    # one-way keeps the winding of every loop
    w = [_turn(p.points) for p in st.contour(patch, W, n_paths=4, step=0.003, path_order="one-way").paths]
    assert len(set(w)) == 1
    w = [_turn(p.points) for p in res.paths]
    assert all(w[k] == -w[k + 1] for k in range(len(w) - 1))


def _turn(P):
    """Sign of a loop's turning about +z."""
    d = np.diff(P, axis=0)
    return np.sign((P[:-1, 0] * d[:, 1] - P[:-1, 1] * d[:, 0]).sum())


def test_rough_layers_offset_and_block():
    R, stock, depth = 0.05, 0.01, 0.01
    V, F = hemisphere(R, 24, 72)
    patch = st.PatchMesh.from_arrays(V, F, np.arange(len(F)), None)
    lo = V.min(axis=0) - np.array([stock, stock, 0])
    hi = V.max(axis=0) + stock
    res = st.rough(patch, W, depth, lo, hi, stock, step=0.003)
    # the clay is thickest at the block's top corners (R + stock)(1, 1, 1): from the stock shape
    # (radius R + stock) to the corner, (R + stock)(sqrt 3 - 1)
    assert res.info["layers"] == int(np.ceil((R + stock) * (np.sqrt(3) - 1) / depth))
    offs = sorted(set(np.round(res.offset, 12)))
    # (the outermost layer only grazes the block's corners, where no path may fall inside)
    assert len(offs) >= res.info["layers"] - 1
    np.testing.assert_allclose(offs, stock + depth * np.arange(len(offs)))
    assert np.all(np.diff(res.offset) <= 1e-12)                     # outermost layer first
    target = SurfaceDistance(V, F)
    for p, off, n in zip(res.paths, res.offset, res.normals):
        # on the true offset of the (faceted) hemisphere: a sphere of radius R + off, less the facets' sag
        r = np.linalg.norm(p.points, axis=1)
        assert np.all(r <= R + off + 1e-9) and np.all(r >= R * np.cos(np.pi / 48) + off - 1e-9)
        np.testing.assert_allclose(target.closest(p.points)[0], off, atol=1e-9)
        assert np.all((p.points >= lo - 1e-9) & (p.points <= hi + 1e-9))
        # face/bary give the closest target point, the normal the way out to the path point
        foot = np.einsum("ij,ijk->ik", p.bary, V[F[p.face]])
        np.testing.assert_allclose(foot + off * n, p.points, atol=1e-12)
        np.testing.assert_allclose(np.einsum("ij,ij->i", n, p.points / r[:, None]), 1.0, atol=2e-3)
    # direction 0 deg: paths run along x, i.e. each lies in a plane y = const (to the grid's rounding)
    assert max(np.ptp(p.points[:, 1]) for p in res.paths) < 1e-4
    assert res.min_overlap >= 0.3 - 1e-9

def test_styles_registry_matches_the_schema_and_names_the_known_styles():
    import json
    from pathlib import Path

    import pytest

    from sculpt.core.errors import UserError
    from sculpt.paths.styles import STYLES, style_named

    schema = json.loads((Path(__file__).parents[1] / "schemas" / "design.v1.schema.json").read_text())
    assert sorted(STYLES) == sorted(schema["$defs"]["style"]["properties"]["kind"]["enum"])
    assert style_named("rough", field="x").needs_boundary is False
    with pytest.raises(UserError) as e:
        style_named("zigzag", field="patches.a.style.kind")
    assert e.value.field == "patches.a.style.kind"
    assert all(name in str(e.value) for name in STYLES)
