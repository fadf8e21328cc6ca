"""Mesh loading, placement in the workpiece frame, and hygiene (sculpt.geometry.mesh)."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from sculpt.core.errors import UserError
from sculpt.geometry.mesh import (apply_transform, clean_mesh, close_base, load_mesh, mean_edge_length,
    up_rotation, workpiece_transform)
from tests.conftest import ROOT, grid_square


def test_clean_mesh_passes_a_clean_mesh_unchanged():
    V, F = grid_square(6, 0.1)
    c = clean_mesh(V, F)
    np.testing.assert_array_equal(c.vertices, V)
    np.testing.assert_array_equal(c.faces, F)
    h = c.hygiene
    assert (h["duplicate_vertices_merged"], h["degenerate_faces_removed"], h["duplicate_faces_removed"],
            h["unreferenced_vertices_removed"]) == (0, 0, 0, 0)
    assert (h["components"], h["boundary_loops"], h["non_manifold_edges"]) == (1, 1, 0)
    assert h["boundary_edges"] == 4 * 6
    assert h["euler_characteristic"] == 1


def test_duplicate_vertices_are_merged():
    # "triangle soup": every face gets its own three vertex copies, as STL files store them
    V, F = grid_square(5, 0.1)
    soup_V = V[F.ravel()]
    soup_F = np.arange(3 * len(F)).reshape(-1, 3)
    c = clean_mesh(soup_V, soup_F)
    assert c.hygiene["duplicate_vertices_merged"] == len(soup_V) - len(V)
    assert len(c.vertices) == len(V)
    # same triangles as the indexed mesh, up to vertex numbering
    ref = {tuple(sorted(map(tuple, np.round(V[f], 12)))) for f in F}
    got = {tuple(sorted(map(tuple, np.round(c.vertices[f], 12)))) for f in c.faces}
    assert ref == got
    assert c.hygiene["boundary_loops"] == 1 and c.hygiene["components"] == 1
    # every input vertex maps to a vertex at the same place
    np.testing.assert_allclose(c.vertices[c.vertex_map], soup_V)


def test_degenerate_duplicate_faces_and_unreferenced_vertices_are_removed():
    V, F = grid_square(4, 0.1)
    n = len(V)
    extra_V = np.array([[0.05, 0.2, 0.0], [0.15, 0.2, 0.0], [0.5, 0.5, 0.5]])  # two collinear with V[0..]; one unused
    V2 = np.concatenate([V, extra_V, V[:1]])               # last one duplicates vertex 0
    collinear = [n, n + 1, n + 1]                          # repeated index
    sliver = [0, 1, 2]                                     # three collinear grid vertices on y = 0
    F2 = np.concatenate([F, [collinear, sliver, F[3], F[5][::-1], [n + 3, 1, n + 2]]]).astype(np.int64)
    c = clean_mesh(V2, F2)
    h = c.hygiene
    assert h["degenerate_faces_removed"] == 2
    assert h["duplicate_faces_removed"] == 2              # F[3] again and F[5] reversed
    assert h["duplicate_vertices_merged"] == 1            # V2[-1] == V[0]
    assert h["unreferenced_vertices_removed"] == 2        # the extra vertices no face uses any more
    assert len(c.faces) == len(F) + 1                      # the face [dup of 0, 1, extra] stays
    assert len(c.vertices) == len(V) + 1
    assert set(c.faces[-1].tolist()) == {0, 1, len(V)}


def test_non_manifold_edges_components_and_loops_are_counted():
    V, F = grid_square(2, 0.1)
    # a fin: a third face on the interior diagonal (0, 4)
    Vf = np.concatenate([V, [[0.025, 0.025, 0.05]]])
    Ff = np.concatenate([F, [[0, 4, len(V)]]])
    assert clean_mesh(Vf, Ff).hygiene["non_manifold_edges"] == 1
    # two separate squares
    V2 = np.concatenate([V, V + [1.0, 0, 0]])
    F2 = np.concatenate([F, F + len(V)])
    h = clean_mesh(V2, F2).hygiene
    assert h["components"] == 2 and h["boundary_loops"] == 2
    # a closed surface has no boundary
    s = trimesh.creation.icosphere(subdivisions=1)
    h = clean_mesh(s.vertices, s.faces).hygiene
    assert (h["boundary_loops"], h["euler_characteristic"], h["components"]) == (0, 2, 1)


def test_square_with_a_hole_has_two_boundary_loops():
    V, F = grid_square(6, 0.1)
    c = V[F].mean(axis=1)
    keep = ~((np.abs(c[:, 0] - 0.05) < 0.02) & (np.abs(c[:, 1] - 0.05) < 0.02))
    h = clean_mesh(V, F[keep]).hygiene
    assert h["boundary_loops"] == 2


def test_unusable_meshes_are_refused():
    V, F = grid_square(2, 0.1)
    with pytest.raises(UserError, match="NaN"):
        clean_mesh(np.where(np.arange(len(V))[:, None] == 3, np.nan, V), F)
    with pytest.raises(UserError, match="no faces"):
        clean_mesh(V, np.zeros((0, 3), np.int64))
    with pytest.raises(UserError, match="out of range"):
        clean_mesh(V, F + 100)
    with pytest.raises(UserError, match="degenerate"):
        clean_mesh(V, np.array([[0, 0, 1], [0, 1, 2]]))   # a repeated index and a collinear triple


def test_load_mesh_files(tmp_path):
    V, F = grid_square(3, 0.1)
    p = tmp_path / "sq.off"
    trimesh.Trimesh(V, F, process=False).export(p)
    V2, F2 = load_mesh(p)
    np.testing.assert_allclose(V2, V)
    np.testing.assert_array_equal(F2, F)
    (tmp_path / "points.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\n")
    with pytest.raises(UserError, match="no faces") as e:
        load_mesh(tmp_path / "points.obj")
    assert "points.obj" in str(e.value)
    (tmp_path / "nan.obj").write_text("v 0 0 0\nv nan 0 0\nv 0 1 0\nf 1 2 3\n")
    with pytest.raises(UserError, match="NaN"):
        load_mesh(tmp_path / "nan.obj")
    with pytest.raises(UserError, match="not found"):
        load_mesh(tmp_path / "missing.stl")


@pytest.mark.parametrize("up", ["x", "-x", "y", "-y", "z", "-z"])
def test_up_rotation_turns_the_axis_onto_z(up):
    R = up_rotation(up)
    axis = np.zeros(3)
    axis["xyz".index(up[-1])] = -1.0 if up.startswith("-") else 1.0
    np.testing.assert_allclose(R @ axis, [0, 0, 1], atol=1e-15)
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-15)
    assert np.linalg.det(R) == pytest.approx(1.0)


def test_workpiece_transform_units_fit_size_and_base():
    rng = np.random.default_rng(0)
    V = rng.uniform([-3, 10, 2], [5, 30, 4], size=(50, 3))          # extents 8, 20, 2 (y is largest)
    T = workpiece_transform(V, units="mm", fit_size=150.0, up="y", placement="base")
    P = apply_transform(T, V)
    ext = P.max(axis=0) - P.min(axis=0)
    assert ext.max() == pytest.approx(0.150)                        # 150 mm
    assert ext[2] == pytest.approx(0.150)                           # y became the height
    assert P[:, 2].min() == pytest.approx(0.0, abs=1e-15)
    np.testing.assert_allclose(0.5 * (P.max(axis=0) + P.min(axis=0))[:2], 0.0, atol=1e-15)
    # a base height stands the lowest point that far above the origin, nothing else changes
    Tb = workpiece_transform(V, units="mm", fit_size=150.0, up="y", placement="base", base_height=0.02)
    np.testing.assert_allclose(apply_transform(Tb, V), P + [0.0, 0.0, 0.02], atol=1e-15)
    # scale is used without fit_size; placement none keeps the origin
    T = workpiece_transform(V, units="cm", scale=2.0, up="z", placement="none")
    np.testing.assert_allclose(apply_transform(T, V), V * 0.02)


def test_head_mesh_of_the_example_is_clean():
    # examples/head/head.off is shared/data/meshes/head.off copied unchanged (see its README)
    V, F = load_mesh(ROOT / "examples" / "head" / "head.off")
    c = clean_mesh(V, F)
    # the two eye openings (10 edges each) are closed by fans, the neck stays open
    assert c.hygiene["faces"] == 2918 + 20 and c.hygiene["vertices"] == 1487 + 2
    assert c.hygiene["holes_filled"] == 2 and c.hygiene["boundary_loops"] == 1
    assert c.hygiene["unreferenced_vertices_removed"] == 0
    assert mean_edge_length(V, F) > 0


def test_height_field_mesh_faces_up_and_covers_the_grid():
    from sculpt.geometry.mesh import height_field_mesh
    from sculpt.geometry.surface import face_normals

    X, Y = np.meshgrid(np.linspace(0, 2, 5), np.linspace(0, 1, 3), indexing="xy")
    V, F = height_field_mesh(X, Y, 0.1 * X)
    assert V.shape == (15, 3) and F.shape == (2 * 4 * 2, 3)
    n, area = face_normals(V, F)
    assert np.all(n[:, 2] > 0)                                     # counter-clockwise seen from +z
    np.testing.assert_allclose(area.sum(), 2.0 * np.hypot(1.0, 0.1))  # the tilted rectangle's area


def test_inside_out_meshes_are_turned_outward():
    """A sphere wound inwards is turned outwards (volume positive again); one wound outwards, an
    open relief either way up, and the same sphere with its winding kept pass unchanged."""
    import trimesh

    from sculpt.geometry.mesh import clean_mesh, height_field_mesh, inside_out, winding_numbers

    s = trimesh.creation.icosphere(2, 0.05)
    V, F = np.asarray(s.vertices), np.asarray(s.faces)
    np.testing.assert_allclose(winding_numbers(V, F, np.array([[0.0, 0, 0], [0.2, 0, 0]])), [1.0, 0.0], atol=1e-9)
    assert not inside_out(V, F) and inside_out(V, F[:, ::-1])
    c = clean_mesh(V, F[:, ::-1])
    assert c.hygiene["faces_turned_outward"]
    np.testing.assert_array_equal(c.faces, F)
    assert trimesh.Trimesh(c.vertices, c.faces).volume > 0
    assert not clean_mesh(V, F).hygiene["faces_turned_outward"]
    x = np.linspace(-0.05, 0.05, 12)
    X, Y = np.meshgrid(x, x, indexing="ij")
    Vr, Fr = height_field_mesh(X, Y, 0.01 * np.sin(40 * X) * np.cos(30 * Y))
    assert not inside_out(Vr, Fr) and not inside_out(Vr, Fr[:, ::-1])


def test_small_holes_are_closed_and_large_ones_left_open():
    """A sphere with two small holes (the faces around two vertices removed) comes out closed,
    consistently wound outwards, with the sphere's volume to within the two fans' flattening and
    a signed distance that no longer flips just past the holes' rims; a hemisphere (its hole as
    large as the mesh) and a relief keep their boundaries."""
    import trimesh

    from sculpt.geometry.mesh import clean_mesh, fill_small_holes, height_field_mesh
    from sculpt.geometry.surface import SurfaceDistance

    s = trimesh.creation.icosphere(3, 0.05)
    V, F = np.asarray(s.vertices), np.asarray(s.faces)
    top, side = int(np.argmax(V[:, 2])), int(np.argmax(V[:, 0]))
    Fh = F[~np.isin(F, [top, side]).any(axis=1)]
    c = clean_mesh(V, Fh)
    assert c.hygiene["holes_filled"] == 2 and c.hygiene["boundary_edges"] == 0
    assert c.hygiene["inconsistently_oriented_edges"] == 0
    m = trimesh.Trimesh(c.vertices, c.faces, process=False)
    assert m.is_watertight and m.is_winding_consistent
    assert m.volume == pytest.approx(s.volume, rel=2e-3)
    # just above the top hole's rim, off-centre: outside (the open mesh's sign was a coin toss there)
    P = V[top] * 1.02 + np.array([0.004, 0.0, 0.0])
    assert SurfaceDistance(c.vertices, c.faces).signed(P[None])[0][0] > 0
    # a hole as large as the mesh stays open, so does a relief's rim
    half = F[(V[F][:, :, 2] > -1e-9).all(axis=1)]
    assert fill_small_holes(V, half)[2] == 0
    x = np.linspace(-0.05, 0.05, 12)
    X, Y = np.meshgrid(x, x, indexing="ij")
    Vr, Fr = height_field_mesh(X, Y, 0.01 * np.sin(40 * X) * np.cos(30 * Y))
    assert clean_mesh(Vr, Fr).hygiene["holes_filled"] == 0


def _open_cylinder(r=0.02, z0=0.03, z1=0.07, n=48, bottom_dip=0.0):
    """A cylinder's side and top, open at the bottom (its rim dips by up to ``bottom_dip``)."""
    m = trimesh.creation.cylinder(radius=r, height=z1 - z0, sections=n)
    m.apply_translation([0, 0, 0.5 * (z0 + z1)])
    keep = ~(m.face_normals[:, 2] < -0.99)                 # drop the bottom cap
    V, F = m.vertices.copy(), m.faces[keep]
    low = V[:, 2] < z0 + 1e-9
    V[low, 2] -= bottom_dip * (0.5 + 0.5 * np.cos(np.arctan2(V[low, 1], V[low, 0])))
    used = np.unique(F)
    remap = np.full(len(V), -1)
    remap[used] = np.arange(len(used))
    return V[used], remap[F]


@pytest.mark.parametrize("dip", [0.0, 0.002])
def test_an_open_base_is_closed_by_the_block_down_to_the_floor(dip):
    """A cylinder open at its bottom rim (flat, or dipping 2 mm) standing 3 cm above the floor:
    closed down to z = 0, watertight, wound outward, the given faces first; its volume is that
    of the prism of the rim's polygon from the floor to the top (the dip moves where the wall
    ends and the block begins, not the solid)."""
    V, F = _open_cylinder(bottom_dip=dip)
    V2, F2, n = close_base(V, F, floor_z=0.0)
    assert n == 1 and np.array_equal(V2[:len(V)], V) and np.array_equal(F2[:len(F)], F)
    m = trimesh.Trimesh(V2, F2, process=False)
    assert m.is_watertight and m.is_winding_consistent
    ring = V[V[:, 2] < 0.03 + 1e-9]
    k = len(ring)
    area = 0.5 * k * 0.02 ** 2 * np.sin(2 * np.pi / k)     # the rim's regular polygon
    volume = area * 0.07
    assert abs(m.volume - volume) < 1e-9 * volume + 1e-15
    assert V2[:, 2].min() == 0.0


def test_a_base_standing_on_the_floor_is_capped_in_place_and_high_loops_stay_open():
    V, F = _open_cylinder(z0=0.0)
    V2, F2, n = close_base(V, F, floor_z=0.0)
    m = trimesh.Trimesh(V2, F2, process=False)
    assert n == 1 and m.is_watertight and m.volume > 0 and len(V2) == len(V) + 1
    Vt, Ft = V.copy(), F.copy()
    Vt[:, 2] = 0.1 - Vt[:, 2]                              # upside down: the open rim at the top
    Ft = Ft[:, ::-1]
    V3, F3, n3 = close_base(Vt, Ft, floor_z=0.0)
    assert n3 == 0 and len(F3) == len(Ft)
