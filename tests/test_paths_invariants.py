"""init-paths point spacing, continuity, seams and normal turns (downstream defects), and invariants over all styles.

Each defect test builds the case that showed it on the examples on a small
analytic mesh: strokes that leave a narrow strip (repeated points), strokes
over ridges closer than their length (jumps), contour loops of a rectangle
(seams on the corners), isolines across a 2 mm fillet (normal jumps).
"""

from __future__ import annotations

import numpy as np
import pytest

from sculpt.paths import boundary as bnd
from sculpt.paths import styles as st
from sculpt.paths.job import PatchJob, init_paths
from sculpt.geometry.surface import SurfaceDistance, vertex_normals
from tests.conftest import grid_square
from tests.test_paths_meshes import corrugated_sheet, folded_sheet, grid_mesh, hemisphere

W = 0.01      # tool width (m)
STEP = 0.003  # step (m)


def _steps(p):
    return np.linalg.norm(np.diff(p.points, axis=0), axis=1)


def _turns_deg(V, F, p, VN=None):
    VN = vertex_normals(V, F) if VN is None else VN
    n = np.einsum("ij,ijk->ik", p.bary, VN[F[p.face]])
    n /= np.linalg.norm(n, axis=1)[:, None]
    return np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", n[1:], n[:-1]), -1, 1)))


def _patch(V, F, corners=None):
    loop = bnd.boundary_loops(F)[0]
    return st.PatchMesh.from_arrays(V, F, np.arange(len(F)), loop, corners, 1e-6)


def _rectangle(lx, ly, h=0.002):
    nx, ny = int(round(lx / h)), int(round(ly / h))
    X, Y = np.meshgrid(np.linspace(0, lx, nx + 1), np.linspace(0, ly, ny + 1), indexing="ij")
    return grid_mesh(np.stack([X, Y, np.zeros_like(X)], axis=-1))


# ---- defect 1: repeated points, creeping steps, degenerate paths


def test_strokes_leaving_a_narrow_strip_have_no_repeated_points_and_too_short_ones_are_dropped():
    # an 8 mm strip, strokes 25 mm long in random directions: those across it cannot lie inside it
    V, F = _rectangle(0.1, 0.008, h=0.001)
    patch = _patch(V, F)
    res = st.strokes(patch, W, 2.5, 0.6 * W, "random", "field", seed=2, step=STEP)
    assert res.info["dropped_paths"] > 0 and len(res.paths) > 0
    assert res.info["dropped_paths"] + len(res.paths) == res.info["centres"]
    for p in res.paths:
        s = _steps(p)
        assert s.min() >= 0.2 * STEP and s.max() <= STEP * (1 + 1e-9)
        assert p.length >= 0.5 * 2.5 * W * 0.97
    pts = np.concatenate([p.points for p in res.paths])
    assert np.all((pts[:, 1] >= -1e-12) & (pts[:, 1] <= 0.008 + 1e-12))


def test_isoline_and_contour_paths_shorter_than_1_5_widths_are_dropped_and_counted():
    # contours of a 60 mm square: the innermost of 20 levels is a loop ~ 6 mm round
    V, F = grid_square(30, 0.06)
    res = st.contour(_patch(V, F), W, n_paths=20, step=STEP)
    assert res.info["dropped_paths"] >= 1
    assert min(p.length for p in res.paths) >= 1.5 * W
    for p in res.paths:
        assert _steps(p).min() >= 0.2 * STEP


# ---- defect 2: jumps


def test_strokes_over_close_ridges_follow_the_surface_without_jumps():
    V, F = corrugated_sheet()
    patch = _patch(V, F)
    res = st.strokes(patch, W, 2.0, 0.8 * W, "random", "field", seed=4, step=STEP)
    assert len(res.paths) > 20
    sd = SurfaceDistance(V, F)
    for p in res.paths:
        s = _steps(p)
        assert s.max() <= STEP * (1 + 1e-9), s.max()
        # dense check between the points: every midpoint of a step is near the surface (no chord across a valley)
        mid = 0.5 * (p.points[1:] + p.points[:-1])
        assert sd.closest(mid)[0].max() < 0.2 * STEP
    # geodesic length: the walked arc is the stroke length (the chord polyline a little shorter)
    assert np.all(res.ratios <= 2.0 + 1e-9) and np.median(res.ratios) > 0.9 * 2.0


# ---- defect 3: seams of closed loops


def _seam_turn_deg(p):
    a, b = p.points[-1] - p.points[-2], p.points[1] - p.points[0]
    return np.degrees(np.arccos(np.clip(a @ b / np.linalg.norm(a) / np.linalg.norm(b), -1, 1)))


def test_contour_loops_of_a_rectangle_start_on_a_straight_run():
    V, F = _rectangle(0.08, 0.04)
    res = st.contour(_patch(V, F), W, step=STEP)
    closed = [p for p in res.paths if p.closed]
    assert len(closed) >= 2
    for p in closed:
        assert np.array_equal(p.points[0], p.points[-1])
        assert _seam_turn_deg(p) <= 10.0
        s = _steps(p)
        assert s.min() >= 0.2 * STEP and s.max() <= STEP * (1 + 1e-9)


# ---- defect 4: normal turns across creases


def test_isolines_across_a_fillet_turn_the_normal_at_most_30_deg_per_step():
    V, F, n_prof = folded_sheet(radius=0.002)
    ids = np.arange(len(V)).reshape(n_prof, -1)
    # corners so that the field is the y fraction: isolines run along the profile, across the fillet
    corners = V[[ids[0, 0], ids[0, -1], ids[-1, -1], ids[-1, 0]]]
    patch = _patch(V, F, corners)
    assert np.abs(patch.field - V[:, 1] / 0.04).max() < 1e-9
    res = st.isoline(patch, W, n_paths=4, step=STEP)
    assert len(res.paths) == 4
    for p in res.paths:
        t = _turns_deg(V, F, p, patch.normals)
        assert t.max() <= 30.0 + 0.5, t.max()
        s = _steps(p)
        assert s.max() <= STEP * (1 + 1e-9) and s.min() >= 0.2 * STEP
        assert np.ptp(p.points[:, 1]) < 1e-9                  # still the straight isoline y = const
        # finer only where the normal turns: on the flat parts the steps stay near step
        assert np.median(s) > 0.9 * STEP
    # a larger allowed turn leaves the steps long
    coarse = st.isoline(patch, W, n_paths=4, step=STEP, max_turn=np.radians(89.0))
    assert max(_turns_deg(V, F, p, patch.normals).max() for p in coarse.paths) > 30.0


# ---- invariants of every style


def _bumpy_square(n=36, size=0.09):
    u = np.linspace(0, size, n + 1)
    X, Y = np.meshgrid(u, u, indexing="ij")
    Z = 0.006 * np.sin(2 * np.pi * X / 0.045) * np.sin(2 * np.pi * Y / 0.06) + 0.01
    return grid_mesh(np.stack([X, Y, Z], axis=-1))


STYLES = [
    {"kind": "isoline"},
    {"kind": "contour"},
    {"kind": "stipple", "ratio": 1.0, "direction": "random", "seed": 1},
    {"kind": "short-stroke", "alignment": "field", "ratio": 2.0},
    {"kind": "short-stroke", "alignment": "radial", "ratio": 3.0, "seed": 2},
    {"kind": "short-stroke", "alignment": "contour", "ratio": 1.5},
    {"kind": "rough", "stock_mm": 5.0},
]


@pytest.mark.parametrize("style", STYLES, ids=lambda s: f"{s['kind']}-{s.get('alignment', '')}")
def test_every_style_no_repeats_no_long_steps_points_on_surface(style):
    V, F = _bumpy_square()
    loop = bnd.boundary_loops(F)[0]
    s = {"step_mm": STEP * 1e3, "min_overlap": 0.3, "path_order": "zigzag", "style": style, "max_normal_turn_deg": 30.0}
    job = PatchJob(0, "p", s, "rect-10", W, 0.01, "patches.p.")
    out = init_paths(V, F, np.zeros(len(F), dtype=np.int64), [np.arange(len(F))], [[loop]], np.array([True]),
                     np.eye(4), [job], coverage_samples=2000)
    a, rep = out["arrays"], out["patches"]["p"]
    off = a["path_offsets"]
    assert len(off) > 2
    for k in range(len(off) - 1):
        P = a["points"][off[k]:off[k + 1]]
        step = np.linalg.norm(np.diff(P, axis=0), axis=1)
        assert len(P) >= 2 and step.min() >= 0.2 * STEP, (k, step.min())      # no repeats, no creeping
        assert step.max() <= 1.05 * STEP, (k, step.max())                     # no jumps
        n = a["normal"][off[k]:off[k + 1]]
        assert np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", n[1:], n[:-1]), -1, 1))).max() <= 30.5
    # on the surface, and the barycentric coordinates say where (roughing: on its offset layer,
    # path_offset along the layer normal from the closest target point that face/bary give)
    offset = np.repeat(a["path_offset"], np.diff(off))
    foot = np.einsum("ij,ijk->ik", a["bary"], V[F[a["face"]]])
    np.testing.assert_allclose(foot + offset[:, None] * a["normal"], a["points"], atol=1e-12)
    np.testing.assert_allclose(SurfaceDistance(V, F).closest(a["points"])[0], offset, atol=1e-9)
    assert rep["step_max_m"] <= 1.05 * STEP and rep["step_min_m"] >= 0.2 * STEP
    assert rep["max_normal_turn_deg"] <= 30.5 and rep["dropped_paths"] >= 0
    if style["kind"] in ("isoline", "contour", "rough"):
        lengths = np.array([np.linalg.norm(np.diff(a["points"][off[k]:off[k + 1]], axis=0), axis=1).sum()
                            for k in range(len(off) - 1)])
        assert lengths.min() >= 1.5 * W


# ---- defect 5: contour levels running away on a patch with a neck


def test_contour_of_a_dumbbell_keeps_a_sane_number_of_levels():
    # two 35 x 40 mm blocks joined by a 30 x 16 mm neck: the boundary distance has a ridge of height
    # 8 mm along the neck under peaks of ~18 mm; level 8 mm + dc does not reach into the neck, so an
    # overlap measured both ways between levels could only be met by levels packed under the ridge
    # (it made 420 levels and 24 000 points here, 431 levels on the head's chin)
    from sculpt.paths.coverage import coverage
    from sculpt.paths.laplacian import submesh

    V, F = _rectangle(0.1, 0.04)
    c = V[F].mean(axis=1)
    neck = (c[:, 0] > 0.035) & (c[:, 0] < 0.065)
    keep = ~(neck & ((c[:, 1] < 0.012) | (c[:, 1] > 0.028)))
    F, vids = submesh(F, np.flatnonzero(keep))
    V = V[vids]
    res = st.contour(_patch(V, F), W, min_overlap=0.3, step=STEP)
    # max distance ~19.5 mm at a spacing of at most 7 mm: 3 levels at least, a handful at most
    assert 3 <= res.info["levels"] <= 10
    assert sum(len(p.points) for p in res.paths) < 1000
    assert res.min_overlap >= 0.3 - 1e-9
    assert coverage(V, F, [p.points for p in res.paths], W / 2) >= 0.99
