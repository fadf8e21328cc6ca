"""The decompose stage: seams, overlap rings, sphere patches, topology, errors and determinism."""

from __future__ import annotations

import hashlib
from collections import defaultdict, deque

import numpy as np
import pytest
import trimesh

from sculpt.core.artefacts import fill_defaults, load_npz, load_schema, save_npz
from sculpt.decompose import arrays_of, boundary_loops, decompose, patch_topology
from sculpt.core.errors import UserError
from tests.conftest import grid_square, write_json

SIZE, N = 0.1, 20                 # flat square 100 mm, 20 x 20 cells of 5 mm


def design(**fields) -> dict:
    doc = {"schema": "sculpt.design", "version": 1, "mesh": "m.off", **fields}
    return fill_defaults(doc, load_schema("sculpt.design", 1))


def two_stroke_square(rings=0, **extra):
    """Flat square in metres (units m, no placement) with two strokes x = 20 mm and x = 70 mm."""
    V, F = grid_square(N, SIZE)
    ys = [0.005, 0.05, 0.095]
    strokes = [{"patch": "left", "points": [[0.02, y, 0.0] for y in ys]},
               {"patch": "right", "points": [[0.07, y, 0.0] for y in ys]}]
    d = design(units="m", placement="none", overlap_rings=rings, strokes=strokes, **extra)
    return V, F, d


# --------------------------------------------------------------------------
# independent oracles


def face_components(F, faces) -> int:
    """Number of edge-connected pieces of a face set, by breadth-first search."""
    faces = set(int(f) for f in faces)
    by_edge = defaultdict(list)
    for f in faces:
        a, b, c = F[f]
        for e in ((a, b), (b, c), (c, a)):
            by_edge[tuple(sorted(e))].append(f)
    seen, pieces = set(), 0
    for f0 in sorted(faces):
        if f0 in seen:
            continue
        pieces += 1
        queue = deque([f0])
        seen.add(f0)
        while queue:
            f = queue.popleft()
            a, b, c = F[f]
            for e in ((a, b), (b, c), (c, a)):
                for g in by_edge[tuple(sorted(e))]:
                    if g not in seen:
                        seen.add(g)
                        queue.append(g)
    return pieces


def grow_rings_bfs(F, faces, k) -> set:
    """Faces within k vertex-rings of a face set: BFS over the vertex -> faces map."""
    v2f = defaultdict(set)
    for f, tri in enumerate(F):
        for v in tri:
            v2f[int(v)].add(f)
    current = set(int(f) for f in faces)
    for _ in range(k):
        verts = {int(v) for f in current for v in F[f]}
        current = current | {g for v in verts for g in v2f[v]}
    return current


# --------------------------------------------------------------------------
# the flat square


@pytest.mark.parametrize("method", ["heat", "exact", "dijkstra"])
def test_seam_lies_on_the_bisector_within_one_triangle(method):
    V, F, d = two_stroke_square(geodesic=method)
    r = decompose(V, F, d)
    assert r.patch_names == ["left", "right"]
    cx = V[F].mean(axis=1)[:, 0]
    cell = SIZE / N
    bisector = 0.5 * (0.02 + 0.07)
    assert np.all(r.face_label[cx < bisector - cell] == 0)
    assert np.all(r.face_label[cx > bisector + cell] == 1)
    # and the seam really is there: both labels occur within one cell of it
    near = np.abs(cx - bisector) < cell
    assert set(r.face_label[near].tolist()) == {0, 1}
    # distance fields: distance from the stroke segments x = 20 mm and x = 70 mm, y in [5, 95] mm
    dy = np.maximum(0.0, np.maximum(0.005 - V[:, 1], V[:, 1] - 0.095))
    for p, x in enumerate((0.02, 0.07)):
        true = np.hypot(V[:, 0] - x, dy)
        if method == "dijkstra":                          # edge paths: exact along the grid, longer off it
            # (sources are the stroke's samples, half an edge apart: a vertex between two is up
            # to a quarter edge from the nearest one)
            assert np.all(r.distance[p] >= true - 1e-12)
            np.testing.assert_allclose(r.distance[p][dy == 0], true[dy == 0], atol=0.3 * cell)
        else:
            np.testing.assert_allclose(r.distance[p], true, atol=0.5 * cell)


@pytest.mark.parametrize("k", [1, 3])
def test_overlap_of_k_rings_adds_exactly_k_rings(k):
    V, F, d0 = two_stroke_square(rings=0)
    core = decompose(V, F, d0)
    _, _, dk = two_stroke_square(rings=k)
    grown = decompose(V, F, dk)
    np.testing.assert_array_equal(grown.face_label, core.face_label)     # overlap never moves the core
    for p in range(2):
        core_faces = np.flatnonzero(core.face_label == p)
        np.testing.assert_array_equal(core.patch_faces[p], core_faces)   # 0 rings: the core itself
        want = grow_rings_bfs(F, core_faces, k)
        assert set(grown.patch_faces[p].tolist()) == want
        assert want != grow_rings_bfs(F, core_faces, k - 1)             # the k-th ring is not empty
        assert grown.patch_is_disk[p] and grown.patch_euler[p] == 1
    # cores partition the faces, overlapped patches cover them with the seam band twice
    assert np.all(np.isin(core.face_label, [0, 1]))


def test_boundary_loops_of_the_square_halves():
    V, F, d = two_stroke_square(rings=1)
    r = decompose(V, F, d)
    assert r.boundary_patch.tolist() == [0, 1]
    for p, loop in enumerate(r.boundary):
        faces = r.patch_faces[p]
        # ordered: consecutive loop vertices are joined by an edge of exactly one patch face
        edges = defaultdict(int)
        for a, b, c in F[faces]:
            for e in ((a, b), (b, c), (c, a)):
                edges[tuple(sorted(map(int, e)))] += 1
        boundary_edges = {e for e, n in edges.items() if n == 1}
        walked = {tuple(sorted((int(loop[i]), int(loop[(i + 1) % len(loop)])))) for i in range(len(loop))}
        assert walked == boundary_edges
        assert len(set(loop.tolist())) == len(loop)


# --------------------------------------------------------------------------
# the sphere


def test_sphere_with_four_strokes_gives_four_connected_patches_covering_every_face_once():
    s = trimesh.creation.icosphere(subdivisions=4, radius=0.05)
    V, F = np.asarray(s.vertices), np.asarray(s.faces, dtype=np.int64)
    dirs = np.array([[1, 1, 1], [1, -1, -1], [-1, 1, -1], [-1, -1, 1]], dtype=float) / np.sqrt(3)
    tang = np.cross(dirs, [0.3, 0.5, 0.8])
    tang /= np.linalg.norm(tang, axis=1, keepdims=True)
    strokes = []
    for k in range(4):
        pts = [0.05 * (dirs[k] + t * tang[k]) / np.linalg.norm(dirs[k] + t * tang[k]) for t in (-0.2, 0.0, 0.2)]
        strokes.append({"points": np.round(pts, 6).tolist()})               # unnamed strokes
    r = decompose(V, F, design(units="m", placement="none", overlap_rings=2, strokes=strokes))
    assert r.patch_names == [f"stroke-{k}" for k in range(4)]
    assert r.face_label.shape == (len(F),)
    assert sorted(np.unique(r.face_label).tolist()) == [0, 1, 2, 3]          # every face exactly one label
    for p in range(4):
        core = np.flatnonzero(r.face_label == p)
        assert face_components(F, core) == 1
        assert set(core.tolist()) <= set(r.patch_faces[p].tolist())
        assert r.patch_is_disk[p] and r.core_is_disk[p]
    # faces clearly nearer one stroke (great-circle angle to its direction) belong to its patch
    c = V[F].mean(axis=1)
    c /= np.linalg.norm(c, axis=1, keepdims=True)
    ang = np.arccos(np.clip(c @ dirs.T, -1, 1))                            # (F, 4)
    srt = np.sort(ang, axis=1)
    clear = srt[:, 1] - srt[:, 0] > 0.15
    np.testing.assert_array_equal(r.face_label[clear], np.argmin(ang, axis=1)[clear])


def test_open_tube_is_not_a_disk_and_is_reported(capsys):
    tube = trimesh.creation.cylinder(radius=0.02, height=0.05, sections=24)
    V, F = np.asarray(tube.vertices), np.asarray(tube.faces, dtype=np.int64)
    side = np.abs(tube.face_normals[:, 2]) < 0.5                            # drop the caps: an open tube
    r = decompose(V, F[side], design(units="m", placement="none", overlap_rings=0,
                                     strokes=[{"patch": "tube", "points": [[0.02, 0.0, 0.0]]}]))
    assert r.patch_names == ["tube"]
    assert not r.patch_is_disk[0] and r.patch_euler[0] == 0
    loops, chi, disk = patch_topology(r.faces, np.arange(len(r.faces)))
    assert len(loops) == 2 and chi == 0 and not disk
    err = capsys.readouterr().err
    assert "'tube' is not a topological disk" in err and "add a stroke" in err


def test_pinched_face_set_is_not_a_disk():
    V, F = grid_square(2, 0.1)
    # two triangles touching at the centre vertex only: one boundary walk, Euler characteristic 1
    c = V[F].mean(axis=1)
    a = np.flatnonzero((c[:, 0] < 0.05) & (c[:, 1] < 0.05))[:1]
    b = np.flatnonzero((c[:, 0] > 0.05) & (c[:, 1] > 0.05))[:1]
    faces = np.concatenate([a, b])
    assert len(np.intersect1d(F[a[0]], F[b[0]])) == 1
    loops, chi, disk = patch_topology(F, faces)
    assert chi == 1 and not disk
    assert sum(len(l) for l in boundary_loops(F[faces])) == 6


# --------------------------------------------------------------------------
# strokes: grouping and refusal


def test_crossing_strokes_form_one_group_and_same_name_joins():
    V, F = grid_square(N, SIZE)
    strokes = [
        {"points": [[0.02, 0.01, 0], [0.02, 0.09, 0]]},                     # 0
        {"points": [[0.01, 0.05, 0], [0.04, 0.05, 0]]},                     # 1 crosses 0
        {"patch": "far", "points": [[0.08, 0.01, 0], [0.08, 0.03, 0]]},     # 2
        {"patch": "far", "points": [[0.08, 0.07, 0], [0.08, 0.09, 0]]},     # 3 same name as 2, apart
    ]
    r = decompose(V, F, design(units="m", placement="none", overlap_rings=0, strokes=strokes))
    assert r.patch_names == ["stroke-0", "far"]
    assert r.stroke_patch.tolist() == [0, 0, 1, 1]
    assert r.summary["touching"] == [[0, 1]]


def test_touching_strokes_with_different_names_are_refused():
    V, F = grid_square(N, SIZE)
    strokes = [{"patch": "a", "points": [[0.02, 0.01, 0], [0.02, 0.09, 0]]},
               {"patch": "b", "points": [[0.01, 0.05, 0], [0.04, 0.05, 0]]}]
    with pytest.raises(UserError, match="touch") as e:
        decompose(V, F, design(units="m", placement="none", strokes=strokes))
    assert e.value.field == "strokes[1]"


def test_component_without_stroke_is_refused():
    V, F = grid_square(4, SIZE)
    V2 = np.concatenate([V, V + [0, 0, 0.5]])
    F2 = np.concatenate([F, F + len(V)])
    with pytest.raises(UserError, match="no stroke"):
        decompose(V2, F2, design(units="m", placement="none",
                                 strokes=[{"points": [[0.05, 0.05, 0.0]]}]))


def test_no_strokes_means_one_patch_named_all():
    V, F = grid_square(6, SIZE)
    r = decompose(V, F, design(units="m", placement="none", overlap_rings=3))
    assert r.patch_names == ["all"]
    assert np.all(r.face_label == 0)
    np.testing.assert_array_equal(r.patch_faces[0], np.arange(len(F)))
    assert r.patch_is_disk.tolist() == [True]
    assert r.distance.shape == (1, len(V)) and np.all(r.distance == 0)


def test_units_and_fit_size_scale_the_mesh_and_the_strokes():
    V, F = grid_square(N, 10.0)                                            # 10 "units" across
    ys = [0.5, 5.0, 9.5]
    strokes = [{"patch": "left", "points": [[2.0, y, 0.0] for y in ys]},
               {"patch": "right", "points": [[7.0, y, 0.0] for y in ys]}]
    r = decompose(V, F, design(units="mm", fit_size=100.0, placement="base", overlap_rings=0, strokes=strokes))
    ext = r.vertices.max(axis=0) - r.vertices.min(axis=0)
    assert ext[:2] == pytest.approx([0.1, 0.1])                             # 100 mm
    np.testing.assert_allclose(r.vertices.mean(axis=0)[:2], 0.0, atol=1e-12)
    # raw stroke points map through mesh_to_workpiece onto the stroke samples
    T = r.mesh_to_workpiece
    p = T[:3, :3] @ [2.0, 5.0, 0.0] + T[:3, 3]
    assert np.min(np.linalg.norm(r.strokes.points - p, axis=1)) < 1e-9
    cx = r.vertices[r.faces].mean(axis=1)[:, 0]
    mid = T[:3, :3][0, 0] * 4.5 + T[0, 3]
    assert np.all(r.face_label[cx < mid - 0.005] == 0) and np.all(r.face_label[cx > mid + 0.005] == 1)


# --------------------------------------------------------------------------
# the command line


@pytest.fixture
def square_files(tmp_path):
    V, F = grid_square(N, SIZE * 1000)                                     # in mm
    trimesh.Trimesh(V, F, process=False).export(tmp_path / "m.off")
    ys = [5.0, 50.0, 95.0]
    doc = {"schema": "sculpt.design", "version": 1, "mesh": "m.off", "units": "mm", "overlap_rings": 2,
           "strokes": [{"patch": "left", "points": [[20.0, y, 0.0] for y in ys]},
                       {"patch": "right", "points": [[70.0, y, 0.0] for y in ys]}]}
    return tmp_path, doc


def test_cli_writes_a_valid_patches_npz_and_identical_bytes_twice(square_files, run_cli):
    tmp, doc = square_files
    dpath = write_json(tmp / "design.json", doc)
    outs = []
    for name in ("a.npz", "b.npz"):
        rc, out, err = run_cli("decompose", "--design", dpath, "-o", tmp / name)
        assert rc == 0, err
        outs.append(hashlib.sha256((tmp / name).read_bytes()).hexdigest())
    assert outs[0] == outs[1]
    art = load_npz(tmp / "a.npz", "sculpt.patches")
    assert art.meta["patch_names"] == ["left", "right"]
    assert art.meta["hygiene"]["faces"] == 2 * N * N
    assert art.meta["params"]["overlap_rings"] == 2 and art.meta["params"]["geodesic"] == "heat"
    assert set(art.meta["inputs"]) == {"design", "mesh"}
    F = art["faces"]
    assert art["face_label"].shape == (len(F),)
    flat, off = art["patch_faces"], art["patch_faces_offsets"]
    assert off.tolist()[0] == 0 and off[-1] == len(flat) and len(off) == 3
    assert art["distance"].shape == (2, len(art["vertices"]))
    assert art["patch_is_disk"].tolist() == [True, True]
    assert len(art.ragged("boundary")) == len(art["boundary_patch"]) == 2
    np.testing.assert_allclose(art["vertices"].max(axis=0)[:2] - art["vertices"].min(axis=0)[:2], 0.1)


def test_cli_mesh_override(square_files, run_cli):
    tmp, doc = square_files
    (tmp / "m.off").rename(tmp / "other.off")
    dpath = write_json(tmp / "design.json", doc)
    rc, _, err = run_cli("decompose", "--design", dpath, "-o", tmp / "p.npz")
    assert rc == 2 and "m.off" in err and "not found" in err
    rc, _, err = run_cli("decompose", "--design", dpath, "--mesh", tmp / "other.off", "-o", tmp / "p.npz")
    assert rc == 0, err


def test_cli_stroke_point_off_the_surface(square_files, run_cli):
    tmp, doc = square_files
    doc["strokes"][1]["points"][2] = [70.0, 95.0, 12.0]                    # 12 mm above, tolerance 5 mm
    dpath = write_json(tmp / "design.json", doc)
    rc, out, err = run_cli("decompose", "--design", dpath, "-o", tmp / "p.npz")
    assert rc == 2
    assert "design.json: strokes[1].points[2]:" in err and "12 mm from the surface" in err
    assert "Traceback" not in err
    assert not (tmp / "p.npz").exists()


def test_cli_empty_strokes_is_one_patch(square_files, run_cli):
    tmp, doc = square_files
    doc["strokes"] = []
    dpath = write_json(tmp / "design.json", doc)
    rc, _, err = run_cli("decompose", "--design", dpath, "-o", tmp / "p.npz")
    assert rc == 0, err
    art = load_npz(tmp / "p.npz", "sculpt.patches")
    assert art.meta["patch_names"] == ["all"]
    assert np.all(art["face_label"] == 0)


def test_cli_unknown_design_version(square_files, run_cli):
    tmp, doc = square_files
    doc["version"] = 7
    dpath = write_json(tmp / "design.json", doc)
    rc, _, err = run_cli("decompose", "--design", dpath, "-o", tmp / "p.npz")
    assert rc == 2 and "design.json: version:" in err and "7" in err
    assert not (tmp / "p.npz").exists()


def test_truncated_or_wrong_version_patches_npz_is_refused(square_files, run_cli):
    tmp, doc = square_files
    dpath = write_json(tmp / "design.json", doc)
    assert run_cli("decompose", "--design", dpath, "-o", tmp / "p.npz")[0] == 0
    data = (tmp / "p.npz").read_bytes()
    (tmp / "cut.npz").write_bytes(data[: len(data) // 2])
    with pytest.raises(UserError, match="truncated or corrupt") as e:
        load_npz(tmp / "cut.npz", "sculpt.patches")
    assert "cut.npz" in str(e.value)
    art = load_npz(tmp / "p.npz", "sculpt.patches")
    bad = dict(art.meta, version=2)
    from sculpt.core.artefacts import encode_npz

    (tmp / "v2.npz").write_bytes(encode_npz(bad, art.arrays))
    with pytest.raises(UserError, match="unknown version") as e:
        load_npz(tmp / "v2.npz", "sculpt.patches")
    assert e.value.field == "version"
    # a missing array is named too
    arrays = dict(art.arrays)
    del arrays["face_label"]
    (tmp / "short.npz").write_bytes(encode_npz(art.meta, arrays))
    with pytest.raises(UserError, match="missing array") as e:
        load_npz(tmp / "short.npz", "sculpt.patches")
    assert e.value.field == "face_label"


def test_arrays_match_the_schema_without_strokes(tmp_path):
    V, F = grid_square(3, SIZE)
    r = decompose(V, F, design(units="m", placement="none"))
    from sculpt.core.artefacts import make_meta, sha256_arrays

    meta = make_meta("sculpt.patches", 1, {}, {}, patch_names=r.patch_names,
                     mesh_sha256=sha256_arrays(r.vertices, r.faces), hygiene=r.hygiene, strokes=r.summary)
    save_npz(tmp_path / "p.npz", meta, arrays_of(r))
    assert load_npz(tmp_path / "p.npz", "sculpt.patches").meta["patch_names"] == ["all"]


def test_overlap_is_reduced_where_it_would_wrap_a_patch_around_a_small_hole(capsys):
    # a square with a one-cell hole right on the seam between the two patches
    V, F = grid_square(N, SIZE)
    c = V[F].mean(axis=1)
    cell = SIZE / N
    hole = (np.abs(c[:, 0] - 0.0475) < 0.5 * cell) & (np.abs(c[:, 1] - 0.0525) < 0.5 * cell)
    assert hole.sum() == 2
    F = F[~hole]
    ys = [0.005, 0.05, 0.095]
    strokes = [{"patch": "left", "points": [[0.02, y, 0.0] for y in ys]},
               {"patch": "right", "points": [[0.07, y, 0.0] for y in ys]}]
    r = decompose(V, F, design(units="m", placement="none", overlap_rings=3, strokes=strokes,
                               fill_holes_fraction=0.0))          # keep the hole
    assert r.patch_is_disk.all()
    assert r.patch_rings.min() < 3                      # at least one patch had to give up rings
    for p in range(2):
        # what it got is exactly that many BFS rings (no ring was silently cut short)
        want = grow_rings_bfs(F, np.flatnonzero(r.face_label == p), int(r.patch_rings[p]))
        assert set(r.patch_faces[p].tolist()) == want
        loops, chi, disk = patch_topology(F, r.patch_faces[p])
        assert disk and len(loops) == 1
    assert "overlap rings would make it a non-disk" in capsys.readouterr().err


def test_stroke_chord_across_a_gap_is_bridged_along_the_surface():
    # a U-shaped strip: a stroke from one arm to the other has a chord through the air
    V, F = grid_square(N, SIZE)
    c = V[F].mean(axis=1)
    keep = ~((c[:, 0] > 0.04) & (c[:, 0] < 0.06) & (c[:, 1] > 0.02))       # slot cut from the top
    F = F[keep]
    stroke = {"points": [[0.03, 0.06, 0.0], [0.07, 0.06, 0.0]]}             # chord crosses the slot
    r = decompose(V, F, design(units="m", placement="none", overlap_rings=0, strokes=[stroke]))
    P = r.strokes.points
    steps = np.linalg.norm(np.diff(P, axis=0), axis=1)
    assert steps.max() < 2.5 * SIZE / N                                     # a connected trail...
    assert P[:, 1].min() < 0.02 + 1e-9                                      # ...around the slot's bottom
    # without the bridge the trail would jump the 20 mm slot in one step
    assert r.summary["samples"] > 20


def test_settings_for_unknown_patches_are_warned_and_star_is_reserved(capsys):
    V, F, d = two_stroke_square()
    d["patches"] = {"*": {}, "lefft": {}}
    d["patch_order"] = ["right", "middle"]
    decompose(V, F, d)
    err = capsys.readouterr().err
    assert "patches.lefft" in err and "'middle'" in err
    d["strokes"][0]["patch"] = "*"
    with pytest.raises(UserError, match="reserved") as e:
        decompose(V, F, d)
    assert e.value.field == "strokes[0].patch"


def test_cli_consumer_refuses_a_truncated_patches_npz(square_files, run_cli):
    # the first stage that reads patches.npz (init-paths) must stop at load_npz with exit 2
    from tests.conftest import ROOT

    tmp, doc = square_files
    dpath = write_json(tmp / "design.json", doc)
    assert run_cli("decompose", "--design", dpath, "-o", tmp / "p.npz")[0] == 0
    data = (tmp / "p.npz").read_bytes()
    (tmp / "cut.npz").write_bytes(data[: len(data) // 3])
    rc, _, err = run_cli("init-paths", "--patches", tmp / "cut.npz", "--design", dpath,
                         "--cell", ROOT / "examples" / "head" / "cell.json", "-o", tmp / "toolpaths.npz")
    assert rc == 2
    assert "cut.npz" in err and "truncated or corrupt" in err and "Traceback" not in err
    assert not (tmp / "toolpaths.npz").exists()


def test_hygiene_of_a_triangle_soup_is_reported_and_recorded(tmp_path, run_cli):
    V, F = grid_square(6, 60.0)
    soup = trimesh.Trimesh(V[F.ravel()], np.arange(3 * len(F)).reshape(-1, 3), process=False)
    soup.export(tmp_path / "soup.stl")
    doc = {"schema": "sculpt.design", "version": 1, "mesh": "soup.stl", "overlap_rings": 1,
           "strokes": [{"points": [[30.0, 30.0, 0.0]]}]}
    rc, _, err = run_cli("decompose", "--design", write_json(tmp_path / "d.json", doc), "-o", tmp_path / "p.npz")
    assert rc == 0, err
    assert f"{3 * len(F) - len(V)} duplicate vertices merged" in err
    art = load_npz(tmp_path / "p.npz", "sculpt.patches")
    assert art.meta["hygiene"]["duplicate_vertices_merged"] == 3 * len(F) - len(V)
    assert len(art["vertices"]) == len(V) and art.meta["hygiene"]["boundary_loops"] == 1


def test_labels_agree_with_a_priority_queue_growth_on_the_head():
    """The paper's growth, written out with heapq on the example head, as an oracle for grow_core_patches."""
    import heapq

    from sculpt.core.config import load_design
    from sculpt.geometry.mesh import load_mesh
    from tests.conftest import ROOT

    design = load_design(ROOT / "examples" / "head" / "design.json")
    V_raw, F_raw = load_mesh(ROOT / "examples" / "head" / "head.off")
    r = decompose(V_raw, F_raw, design)
    F = r.faces
    face_d = r.distance[:, F].mean(axis=2)                     # (G, F) key of face f for group g
    by_edge = defaultdict(list)
    for f, (a, b, c) in enumerate(F.tolist()):
        for e in ((a, b), (b, c), (c, a)):
            by_edge[tuple(sorted(e))].append(f)
    nbrs = [[] for _ in range(len(F))]
    for fs in by_edge.values():
        for i in fs:
            nbrs[i].extend(j for j in fs if j != i)
    label = np.full(len(F), -1)
    heap = [(0.0, int(f), int(g)) for f, g in zip(r.strokes.face, r.stroke_patch[r.strokes.stroke_of_sample()])]
    heapq.heapify(heap)
    while heap:
        _, f, g = heapq.heappop(heap)
        if label[f] >= 0:
            continue
        label[f] = g
        for n in nbrs[f]:
            if label[n] < 0:
                heapq.heappush(heap, (face_d[g, n], n, g))
    assert np.all(label >= 0)
    differ = np.flatnonzero(label != r.face_label)
    assert len(differ) < 0.02 * len(F)
    # and only along seams: every differing face touches a face of the other labelling's patch
    on_seam = [any(r.face_label[n] != r.face_label[f] for n in nbrs[f]) or
               any(label[n] != label[f] for n in nbrs[f]) for f in differ.tolist()]
    assert all(on_seam)
