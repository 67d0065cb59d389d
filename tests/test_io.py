"""Mesh files in and out: load_mesh / read_mesh / save_mesh."""

from __future__ import annotations

import logging
from pathlib import Path

import meshio
import numpy as np
import pytest
import torch
from conftest import DATA, kuhn_mesh

from torchcotan.io import load_mesh, read_mesh, sample_mesh_path, save_mesh


def _obj_lines(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """An independent reading of a triangle OBJ: the ``v`` lines, and ``f`` lines' vertex indices."""
    lines = path.read_text().splitlines()
    verts = np.array([ln.split()[1:4] for ln in lines if ln.startswith("v ")], dtype=float)
    faces = [[int(t.split("/")[0]) for t in ln.split()[1:]] for ln in lines if ln.startswith("f ")]
    f = np.array(faces)
    return verts, np.where(f < 0, f + len(verts), f - 1)


def test_load_mesh_formats() -> None:
    ref = meshio.read(DATA / "bunny.mesh")
    verts, tets = load_mesh(DATA / "bunny.mesh", dtype=torch.float32)
    assert verts.dtype == torch.float32 and tets.shape == ref.cells_dict["tetra"].shape
    v_ref, f_ref = _obj_lines(sample_mesh_path())
    verts, faces = load_mesh(sample_mesh_path())
    assert faces.dtype == torch.int64
    np.testing.assert_array_equal(verts.numpy(), v_ref)
    np.testing.assert_array_equal(faces.numpy(), f_ref)


def test_obj_keeps_the_file_vertices(tmp_path: Path) -> None:
    # texture seams (one v with several vt), an unreferenced vertex, a coincident duplicate,
    # negative (relative) indices, v/vt/vn and v//vn corners, an object and a group
    text = """# seams
o square
v 0 0 0
v 1 0 0
v 9 9 9
v 1 1 0
v 0 1 0
v 1 0 0
vt 0 0
vt 1 0
vt 1 1
vt 0 1
vt 0.5 0.5
vn 0 0 1
g half
f 1/1/1 2/2/1 4/3/1
f 1//1 4//1 5//1
f -1/4 -2/5 -5/1
"""
    path = tmp_path / "seams.obj"
    path.write_text(text)
    v_ref, f_ref = _obj_lines(path)
    m = read_mesh(path)
    np.testing.assert_array_equal(m.verts.numpy(), v_ref)
    np.testing.assert_array_equal(m.simplices.numpy(), f_ref)
    unreferenced = len(v_ref) - len(np.unique(f_ref))
    duplicates = len(v_ref) - len(np.unique(v_ref, axis=0))
    assert (m.unreferenced_verts, m.duplicate_verts) == (unreferenced, duplicates) == (1, 1)


def test_spot_obj_in_file_order_matches_trimesh() -> None:
    import trimesh

    # trimesh keeps the file's vertex order when asked to (its default splits at the UV seams)
    ref = trimesh.load(sample_mesh_path(), process=False, maintain_order=True, skip_materials=True)
    verts, faces = load_mesh(sample_mesh_path())
    np.testing.assert_array_equal(verts.numpy(), ref.vertices)
    np.testing.assert_array_equal(faces.numpy(), ref.faces)


@pytest.mark.parametrize("suffix", [".obj", ".off", ".ply", ".vtu", ".mesh"])
def test_unreferenced_and_duplicate_vertices_are_kept_and_reported(
    tmp_path: Path, suffix: str
) -> None:
    verts, faces = load_mesh(DATA / "3holes.off")
    rng = np.random.default_rng(0)
    # three unreferenced vertices and two vertices at an earlier vertex's position, shuffled in
    extra = np.concatenate([rng.normal(size=(3, 3)), verts[[5, 17]].numpy()])
    order = rng.permutation(len(verts) + len(extra))
    all_verts = np.concatenate([verts.numpy(), extra])[order]
    new_index = np.argsort(order)  # old position -> new position
    all_faces = new_index[faces.numpy()]
    path = tmp_path / f"extra{suffix}"
    save_mesh(path, torch.from_numpy(all_verts), torch.from_numpy(all_faces))
    m = read_mesh(path)
    np.testing.assert_allclose(m.verts.numpy(), all_verts, rtol=0, atol=1e-6)
    np.testing.assert_array_equal(m.simplices.numpy(), all_faces)
    unreferenced = len(all_verts) - len(np.unique(all_faces))
    duplicates = len(all_verts) - len(np.unique(m.verts.numpy(), axis=0))
    assert (m.unreferenced_verts, m.duplicate_verts) == (unreferenced, duplicates)
    assert unreferenced >= 3 and duplicates >= 2
    assert f"{unreferenced} unreferenced vertices" in m.report
    assert f"{duplicates} duplicate vertices" in m.report


def test_stl_corners_are_merged_and_said(tmp_path: Path) -> None:
    verts, faces = load_mesh(sample_mesh_path())
    save_mesh(tmp_path / "s.stl", verts, faces)
    m = read_mesh(tmp_path / "s.stl")
    corners = 3 * faces.shape[0]
    assert m.verts.shape == verts.shape and m.merged_corners == corners
    assert f"STL: {corners} corners merged into {verts.shape[0]} vertices" in m.report
    assert m.duplicate_verts == 0


def test_mixed_cells_use_the_highest_dimension_and_say_so(caplog: pytest.LogCaptureFixture) -> None:
    # the Medit file holds tetrahedra and the boundary triangles
    found = meshio.read(DATA / "octopus-low.mesh")
    counts = {c.type: len(c.data) for c in found.cells}
    with caplog.at_level(logging.INFO, logger="torchcotan.io"):
        m = read_mesh(DATA / "octopus-low.mesh")
    assert m.used == "tetra" and m.simplices.shape == (counts["tetra"], 4)
    expected = f"{counts['tetra']} tetra cells used; ignored {counts['triangle']} triangle"
    assert m.report == expected
    assert expected in caplog.text


def test_non_simplex_cells_are_named(tmp_path: Path) -> None:
    quads = tmp_path / "quad.vtk"
    meshio.write(
        quads, meshio.Mesh([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], [("quad", [[0, 1, 2, 3]])])
    )
    with pytest.raises(ValueError, match=r"holds no simplex cells \(found \['quad'\]\).*split"):
        load_mesh(quads)
    cube = np.array([[i & 1, (i >> 1) & 1, (i >> 2) & 1] for i in range(8)], dtype=float)
    hexes = tmp_path / "hex.vtu"
    meshio.write(hexes, meshio.Mesh(cube, [("hexahedron", [[0, 1, 3, 2, 4, 5, 7, 6]])]))
    with pytest.raises(ValueError, match=r"found \['hexahedron'\]"):
        load_mesh(hexes)
    # hexahedra beside tetrahedra are refused: tests/test_io_damaged.py


def test_read_errors(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError, match="mesh file not found"):
        load_mesh(tmp_path / "nope.off")
    bad = tmp_path / "bad.xyz123"
    bad.write_text("not a mesh")
    with pytest.raises(ValueError, match="cannot read"):
        load_mesh(bad)
    empty = tmp_path / "empty.vtu"
    meshio.write(empty, meshio.Mesh(np.zeros((3, 3)), [("triangle", np.zeros((0, 3), int))]))
    with pytest.raises(ValueError, match=r"empty\.vtu"):
        load_mesh(empty)
    garbage = tmp_path / "garbage.off"
    garbage.write_text("OFF\n3 1 0\n0 0 0\n1 0 0\n")
    with pytest.raises(ValueError, match=r"garbage\.off"):
        load_mesh(garbage)


@pytest.mark.parametrize("suffix", [".vtu", ".vtk", ".ply", ".msh", ".obj", ".off", ".mesh"])
def test_save_and_load_round_trip(tmp_path: Path, suffix: str) -> None:
    verts, faces = load_mesh(sample_mesh_path())
    path = tmp_path / f"spot{suffix}"
    fields = None
    if suffix in (".vtu", ".vtk", ".ply"):
        fields = {"u": torch.arange(verts.shape[0], dtype=torch.float64), "g": verts * 2}
    save_mesh(path, verts, faces, fields)
    v2, f2 = load_mesh(path)
    assert torch.equal(f2, faces)
    torch.testing.assert_close(v2, verts, rtol=0, atol=1e-6)
    if fields is not None:
        data = meshio.read(path).point_data
        np.testing.assert_allclose(data["u"], fields["u"].numpy())
        if suffix == ".ply":  # scalars only: a (V, 3) field becomes g_0, g_1, g_2
            np.testing.assert_allclose(data["g_1"], fields["g"][:, 1].numpy())
        else:
            np.testing.assert_allclose(data["g"], fields["g"].numpy())


def test_save_tets_and_stl_soup(tmp_path: Path) -> None:
    verts, tets = load_mesh(DATA / "octopus-low.mesh")
    save_mesh(tmp_path / "o.vtu", verts, tets, {"x": verts[:, 0]})
    v2, t2 = load_mesh(tmp_path / "o.vtu")
    assert torch.equal(t2, tets) and torch.equal(v2, verts)
    # STL stores every triangle's corners separately: reading merges them back
    verts, faces = load_mesh(sample_mesh_path())
    save_mesh(tmp_path / "s.stl", verts, faces)
    v3, f3 = load_mesh(tmp_path / "s.stl")
    assert v3.shape == verts.shape and f3.shape == faces.shape


def test_save_errors(tmp_path: Path) -> None:
    verts, faces = load_mesh(sample_mesh_path())
    for suffix in (".obj", ".msh"):
        with pytest.raises(ValueError, match=rf"\{suffix} files cannot hold per-vertex fields"):
            save_mesh(tmp_path / f"a{suffix}", verts, faces, {"u": verts[:, 0]})
    with pytest.raises(ValueError, match=rf"field 'u' must have shape \({verts.shape[0]},\)"):
        save_mesh(tmp_path / "a.vtu", verts, faces, {"u": verts[:10, 0]})
    with pytest.raises(ValueError, match="got n = 4 simplices"):
        save_mesh(tmp_path / "a.vtu", torch.zeros(5, 4), torch.tensor([[0, 1, 2, 3, 4]]))
    with pytest.raises(ValueError, match=r"verts must be \(V, m\)"):
        save_mesh(tmp_path / "a.vtu", verts[0], faces)


def test_save_mesh_refuses_what_a_format_cannot_hold(tmp_path: Path) -> None:
    verts, tets = kuhn_mesh(3, 2)
    for suffix in (".off", ".ply", ".stl", ".obj"):  # these wrote the points and no cells
        with pytest.raises(ValueError, match=rf"\{suffix} files hold triangles, got tetra"):
            save_mesh(tmp_path / f"t{suffix}", verts, tets)
    with pytest.raises(ValueError, match="cannot write"):  # was meshio's ReadError
        save_mesh(tmp_path / "t.glb", verts, tets)
    save_mesh(tmp_path / "t.msh", verts, tets)  # Gmsh's format, not ANSYS Fluent's
    assert (tmp_path / "t.msh").read_bytes().startswith(b"$MeshFormat")
    v2, t2 = load_mesh(tmp_path / "t.msh")
    assert torch.equal(t2, tets) and torch.allclose(v2, verts)


def test_obj_polylines_are_curves_and_are_ignored_beside_faces(tmp_path: Path) -> None:
    curve = tmp_path / "square.obj"
    curve.write_text("v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nl 1 2 3 4 1\n")
    verts, segments = load_mesh(curve)  # "holds an empty mesh" before
    assert segments.tolist() == [[0, 1], [1, 2], [2, 3], [3, 0]] and verts.shape == (4, 3)
    both = tmp_path / "both.obj"
    both.write_text("v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nf 1 2 3\nl 1 4\n")
    loaded = read_mesh(both)
    assert loaded.simplices.tolist() == [[0, 1, 2]] and "ignored 1 line" in loaded.report
