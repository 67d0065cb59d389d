"""Mesh files that are damaged, odd or not meshes at all: each gets a clear word, nothing silent."""

from __future__ import annotations

import sys
import warnings
from pathlib import Path

import meshio
import numpy as np
import pytest
import torch
from conftest import DATA

from torchcotan.io import MeshFileWarning, load_mesh, read_mesh, save_mesh

# a unit square of two triangles, an unreferenced vertex between the square's corners
SQUARE = np.array([[0.0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [0.5, 0.5, 7]])
TRIS = np.array([[0, 1, 2], [0, 2, 3]])


def _off(verts: np.ndarray, faces: list[list[int]], header: str | None = None) -> str:
    head = header if header is not None else f"{len(verts)} {len(faces)} 0"
    rows = [" ".join(repr(float(x)) for x in v) for v in verts]
    rows += [" ".join(str(i) for i in [len(f), *f]) for f in faces]
    return "OFF\n" + head + "\n" + "\n".join(rows) + "\n"


def _obj(verts: np.ndarray, faces: list[list[int]]) -> str:
    rows = ["v " + " ".join(repr(float(x)) for x in v) for v in verts]
    rows += ["f " + " ".join(str(i + 1) for i in f) for f in faces]
    return "\n".join(rows) + "\n"


def _write_triangles(path: Path, faces: list[list[int]]) -> None:
    """The unit square's vertices with these faces, as listed: OFF and OBJ written here (a
    face as given), other suffixes through save_mesh."""
    if path.suffix == ".off":
        path.write_text(_off(SQUARE, faces))
    elif path.suffix == ".obj":
        path.write_text(_obj(SQUARE, faces))
    else:
        save_mesh(path, torch.from_numpy(SQUARE), torch.tensor(faces))


@pytest.fixture
def no_warnings():  # type: ignore[no-untyped-def]
    """Fail if any warning at all escapes the block."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        yield
    assert [str(w.message) for w in caught] == []


# ----------------------------------------------------------------------------- text encodings
@pytest.mark.parametrize("suffix", [".obj", ".off"])
def test_latin1_comment_loads_without_charset_normalizer(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, suffix: str
) -> None:
    # a fresh machine without charset_normalizer: trimesh's text decoding needed it
    monkeypatch.setitem(sys.modules, "charset_normalizer", None)
    text = _obj(SQUARE, TRIS.tolist()) if suffix == ".obj" else _off(SQUARE, TRIS.tolist())
    head, _, rest = text.partition("\n")
    path = tmp_path / f"latin1{suffix}"
    # the comment holds a Latin-1 "é" (0xE9), which is not valid UTF-8
    path.write_bytes(head.encode() + b"\n# mod\xe9lis\xe9 par Ren\xe9\n" + rest.encode())
    verts, faces = load_mesh(path)
    np.testing.assert_array_equal(verts.numpy(), SQUARE)
    np.testing.assert_array_equal(faces.numpy(), TRIS)


@pytest.mark.parametrize(
    ("suffix", "fmt"), [(".obj", "OBJ"), (".off", "OFF"), (".stl", "STL"), (".ply", "PLY")]
)
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_random_bytes_are_named_as_unparseable(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, suffix: str, fmt: str, seed: int
) -> None:
    monkeypatch.setitem(sys.modules, "charset_normalizer", None)
    path = tmp_path / f"noise{suffix}"
    path.write_bytes(np.random.default_rng(seed).bytes(4096))
    with pytest.raises(
        ValueError, match=rf"noise\{suffix}' could not be parsed as an? {fmt} file"
    ) as err:
        load_mesh(path)
    assert "module" not in str(err.value)


# ----------------------------------------------------------------------------- OFF
def test_truncated_off_face_list(tmp_path: Path) -> None:
    lines = (DATA / "3holes.off").read_text().splitlines()
    V, F = (int(t) for t in lines[1].split()[:2])
    path = tmp_path / "cut.off"
    path.write_text("\n".join(lines[: 2 + V + F - 27]) + "\n")
    with pytest.raises(ValueError, match=rf"cut\.off' declares {F} faces but holds {F - 27}"):
        load_mesh(path)


def test_truncated_off_vertex_list_and_face_line(tmp_path: Path) -> None:
    path = tmp_path / "short.off"
    path.write_text("OFF\n3 1 0\n0 0 0\n1 0 0\n")
    with pytest.raises(ValueError, match=r"short\.off' declares 3 vertices but holds 2"):
        load_mesh(path)
    path.write_text(_off(SQUARE, TRIS.tolist()).replace("3 0 2 3", "3 0 2"))
    with pytest.raises(ValueError, match=r"short\.off': face 2 declares 3 corners but lists 2"):
        load_mesh(path)


def test_off_with_more_faces_than_declared_warns_and_binary_off_is_named(
    tmp_path: Path,
) -> None:
    """Lines past the declared faces were dropped without a word; "OFF BINARY" was refused as
    a bad count line."""
    path = tmp_path / "more.off"
    path.write_text(_off(SQUARE, TRIS.tolist()).replace("OFF\n5 2 0", "OFF\n5 1 0"))
    with pytest.warns(MeshFileWarning, match=r"more\.off' holds 1 more lines after the 1 faces"):
        _, faces = load_mesh(path)
    assert faces.shape == (1, 3)
    binary = tmp_path / "bin.off"
    binary.write_text("OFF BINARY\n")
    with pytest.raises(ValueError, match=r"binary OFF is not read here"):
        load_mesh(binary)


def test_off_header_variants_and_colours(tmp_path: Path) -> None:
    # counts on the OFF line, comments, blank lines, per-face colours after the indices
    text = "OFF 5 2 0\n# a comment\n\n" + "\n".join(" ".join(map(str, v)) for v in SQUARE)
    text += "\n3 0 1 2 255 0 0\n3 0 2 3 0 255 0  # green\n"
    path = tmp_path / "colours.off"
    path.write_text(text)
    verts, faces = load_mesh(path)
    np.testing.assert_array_equal(verts.numpy(), SQUARE)
    np.testing.assert_array_equal(faces.numpy(), TRIS)
    coff = tmp_path / "c.off"
    coff.write_text(_off(SQUARE, TRIS.tolist()).replace("OFF", "COFF"))
    np.testing.assert_array_equal(load_mesh(coff)[1].numpy(), TRIS)


@pytest.mark.parametrize("name", ["bunny.off", "3holes.off", "camelhead.off"])
def test_off_matches_meshio(name: str) -> None:
    # an independent reader of the same files
    ref = meshio.read(DATA / name)
    verts, faces = load_mesh(DATA / name)
    np.testing.assert_array_equal(verts.numpy(), ref.points)
    np.testing.assert_array_equal(faces.numpy(), ref.cells_dict["triangle"])


# ----------------------------------------------------------------------------- polygons
@pytest.mark.parametrize("suffix", [".off", ".obj", ".ply"])
def test_quads_in_a_surface_file_are_refused(tmp_path: Path, suffix: str) -> None:
    faces = [[0, 1, 2], [0, 2, 3, 4], [1, 2, 3, 4]]  # one triangle, two quads
    path = tmp_path / f"quads{suffix}"
    if suffix == ".off":
        path.write_text(_off(SQUARE, faces))
    elif suffix == ".obj":
        path.write_text(_obj(SQUARE, faces))
    else:
        cells = [("triangle", np.array(faces[:1])), ("quad", np.array(faces[1:]))]
        meshio.write(path, meshio.Mesh(SQUARE, cells), binary=False)
    with pytest.raises(
        ValueError,
        match=rf"quads\{suffix}' holds 2 faces with more than three corners \(quads or polygons\); "
        r"torchcotan reads simplices only: triangulate them first",
    ):
        load_mesh(path)


@pytest.mark.parametrize("other", ["hexahedron", "wedge", "pyramid"])
def test_non_simplex_cells_beside_tetrahedra_are_refused(tmp_path: Path, other: str) -> None:
    cube = np.array([[i & 1, (i >> 1) & 1, (i >> 2) & 1] for i in range(8)], dtype=float)
    corners = {
        "hexahedron": [0, 1, 3, 2, 4, 5, 7, 6],
        "wedge": [0, 1, 2, 4, 5, 6],
        "pyramid": [0, 1, 3, 2, 4],
    }
    path = tmp_path / "mixed.vtu"
    cells = [("tetra", np.array([[0, 1, 2, 4]])), (other, np.array([corners[other]] * 2))]
    meshio.write(path, meshio.Mesh(cube, cells))
    with pytest.raises(
        ValueError,
        match=rf"mixed\.vtu' holds 2 {other} cells beside its 1 tetra cells; torchcotan reads "
        r"simplices only: split them into tetrahedra first",
    ):
        load_mesh(path)


def test_quads_beside_triangles_in_a_volume_format(tmp_path: Path) -> None:
    path = tmp_path / "mixed.vtk"
    cells = [("triangle", TRIS), ("quad", np.array([[0, 1, 2, 3]]))]
    meshio.write(path, meshio.Mesh(SQUARE, cells))
    with pytest.raises(ValueError, match=r"mixed\.vtk' holds 1 faces with more than three corners"):
        load_mesh(path)


def test_lower_dimensional_cells_are_still_ignored(tmp_path: Path) -> None:
    # quads on the boundary of a tet mesh are not the mesh: the tets are used, the rest reported
    cube = np.array([[i & 1, (i >> 1) & 1, (i >> 2) & 1] for i in range(8)], dtype=float)
    path = tmp_path / "tets.vtu"
    cells = [("tetra", np.array([[0, 1, 2, 4]])), ("quad", np.array([[0, 1, 3, 2]]))]
    meshio.write(path, meshio.Mesh(cube, cells))
    m = read_mesh(path)
    assert m.simplices.tolist() == [[0, 1, 2, 4]] and "ignored 1 quad" in m.report


# ----------------------------------------------------------------------------- duplicates
@pytest.mark.parametrize("suffix", [".off", ".obj", ".ply", ".vtu"])
def test_duplicate_faces_warn_and_are_counted(tmp_path: Path, suffix: str) -> None:
    faces = np.array([[0, 1, 2], [0, 2, 3], [2, 0, 1], [3, 2, 0], [1, 2, 0]])  # 3 repeats
    path = tmp_path / f"twice{suffix}"
    _write_triangles(path, faces.tolist())
    expected = len(faces) - len(np.unique(np.sort(faces, axis=1), axis=0))
    with pytest.warns(
        MeshFileWarning, match=rf"twice\{suffix}' lists {expected} duplicate simplices"
    ):
        m = read_mesh(path)
    assert m.duplicate_simplices == expected and f"{expected} duplicate simplices" in m.report
    assert m.simplices.shape[0] == len(faces)  # kept as listed: the warning says so


def test_duplicate_tetrahedra(tmp_path: Path) -> None:
    verts, tets = load_mesh(DATA / "octopus-low.mesh")
    path = tmp_path / "twice.vtu"
    save_mesh(path, verts, torch.cat([tets, tets[:5].flip(1)]))
    with pytest.warns(MeshFileWarning, match=r"lists 5 duplicate simplices"):
        assert read_mesh(path).duplicate_simplices == 5


@pytest.mark.parametrize("suffix", [".off", ".obj", ".ply", ".vtu"])
def test_simplices_repeating_a_vertex_warn_and_are_counted(tmp_path: Path, suffix: str) -> None:
    faces = [[0, 1, 2], [0, 2, 3], [1, 1, 2], [3, 0, 3]]  # the last two repeat a corner
    path = tmp_path / f"corner{suffix}"
    _write_triangles(path, faces)
    with pytest.warns(MeshFileWarning, match=rf"corner\{suffix}' lists 2 simplices that repeat"):
        m = read_mesh(path)
    assert m.repeated_corners == 2 and "2 simplices repeating a vertex" in m.report
    assert m.duplicate_simplices == 0 and m.simplices.tolist() == faces  # kept as listed


def test_a_tetrahedron_repeating_a_vertex_warns(tmp_path: Path) -> None:
    verts, tets = load_mesh(DATA / "octopus-low.mesh")
    flat = tets[:3].clone()
    flat[:, 3] = flat[:, 0]
    path = tmp_path / "flat.vtu"
    save_mesh(path, verts, torch.cat([tets, flat]))
    with pytest.warns(MeshFileWarning, match="lists 3 simplices that repeat a vertex"):
        assert read_mesh(path).repeated_corners == 3


def test_clean_files_do_not_warn(no_warnings: None) -> None:
    for name in ("spot.obj", "bunny.off", "octopus-low.mesh"):
        m = read_mesh(DATA / name)
        assert m.duplicate_simplices == 0 and m.repeated_corners == 0


# ----------------------------------------------------------------------------- non-finite
@pytest.mark.parametrize("suffix", [".off", ".obj", ".stl", ".ply", ".vtu"])
def test_nan_coordinates_raise_without_a_warning(
    tmp_path: Path, suffix: str, no_warnings: None
) -> None:
    verts = SQUARE[:4].copy()
    verts[1, 0] = np.nan
    path = tmp_path / f"nan{suffix}"
    if suffix == ".off":
        path.write_text(_off(verts, TRIS.tolist()))
    elif suffix == ".obj":
        path.write_text(_obj(verts, TRIS.tolist()))
    else:
        meshio.write(path, meshio.Mesh(verts, [("triangle", TRIS)]))
    with pytest.raises(
        ValueError, match=rf"nan\{suffix}' holds vertex positions that are not finite"
    ):
        load_mesh(path)


# ----------------------------------------------------------------------------- writing
def test_xdmf_without_h5py(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "h5py", None)  # as if h5py were not installed
    with pytest.raises(
        ValueError, match=r"writing \.xdmf needs the h5py package: pip install h5py"
    ):
        save_mesh(tmp_path / "a.xdmf", torch.from_numpy(SQUARE), torch.from_numpy(TRIS))
    assert not (tmp_path / "a.xdmf").exists()


@pytest.mark.parametrize(
    ("suffix", "text", "message"),
    [
        (".obj", "v 0 0\n", r"line 1: a vertex needs three coordinates"),
        (".obj", "v 0 0 0\nv 1 0 0\nf 1 2\n", r"line 3: a face needs three corners"),
        (".obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 x\n", r"line 4: face corners must be integers"),
        (
            ".obj",
            "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 0 1 2\n",
            r"line 4: vertex index 0 \(OBJ counts from 1\)",
        ),
        (".obj", "vt 0 0\n# only texture coordinates\n", r"it holds no vertex \('v'\) lines"),
        (".obj", "v 0 0 zero\nv 1 0 0\nv 0 1 0\nf 1 2 3\n", r"vertex coordinates must be numbers"),
        (".off", "PLY\n3 1 0\n", r"it starts with 'PLY', not OFF \(or COFF, NOFF, STOFF\)"),
        (".off", "OFF\n", r"the counts of vertices and faces are missing"),
        (".off", "OFF\nthree 1 0\n", r"expected the counts 'vertices faces edges', got \['three'"),
        (".off", "OFF\n-3 1 0\n", r"negative counts -3 vertices, 1 faces"),
        (
            ".off",
            "OFF\n3 1 0\n0 0\n1 0 0\n0 1 0\n3 0 1 2\n",
            r"line 3: a vertex needs three coordinates",
        ),
        (
            ".off",
            "OFF\n3 1 0\n0 0 a\n1 0 0\n0 1 0\n3 0 1 2\n",
            r"line 3: vertex coordinates must be numbers",
        ),
        (
            ".off",
            "OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 b\n",
            r"line 6: face indices must be integers",
        ),
        (".off", "OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n2 0 1\n", r"line 6: face 1 has 2 corners"),
    ],
)
def test_text_format_errors_name_the_file_and_line(
    tmp_path: Path, suffix: str, text: str, message: str
) -> None:
    path = tmp_path / f"bad{suffix}"
    path.write_text(text)
    fmt = "OBJ" if suffix == ".obj" else "OFF"
    with pytest.raises(
        ValueError, match=rf"bad\{suffix}' could not be parsed as an {fmt} file: {message}"
    ):
        load_mesh(path)


def test_non_simplex_cells_without_simplices_of_their_dimension(tmp_path: Path) -> None:
    # hexahedra and boundary triangles: the triangles are not the mesh
    cube = np.array([[i & 1, (i >> 1) & 1, (i >> 2) & 1] for i in range(8)], dtype=float)
    path = tmp_path / "hexes.vtu"
    cells = [
        ("hexahedron", np.array([[0, 1, 3, 2, 4, 5, 7, 6]])),
        ("triangle", np.array([[0, 1, 2]])),
    ]
    meshio.write(path, meshio.Mesh(cube, cells))
    with pytest.raises(
        ValueError,
        match=r"hexes\.vtu' holds 1 hexahedron cells and no tetra cells; torchcotan reads "
        r"simplices only: split them into tetrahedra first",
    ):
        load_mesh(path)


def test_reading_xdmf_without_h5py(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    path = tmp_path / "a.xdmf"
    path.write_text("<Xdmf/>")
    monkeypatch.setitem(sys.modules, "h5py", None)
    with pytest.raises(
        ValueError, match=r"reading \.xdmf needs the h5py package: pip install h5py"
    ):
        load_mesh(path)


# ----------------------------------------------------------------------------- review findings
def test_a_byte_order_mark_is_not_part_of_the_first_line(tmp_path: Path) -> None:
    obj = tmp_path / "bom.obj"
    obj.write_bytes("\ufeffv 9 9 9\nv 0 0 0\nv 1 0 0\nv 0 1 0\nf 2 3 4\n".encode())
    verts, faces = load_mesh(obj)  # the first vertex was dropped and every index shifted
    assert verts.shape == (4, 3) and verts[0].tolist() == [9.0, 9.0, 9.0]
    assert faces.tolist() == [[1, 2, 3]]
    off = tmp_path / "bom.off"
    off.write_bytes("\ufeffOFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n".encode())
    assert load_mesh(off)[1].tolist() == [[0, 1, 2]]


@pytest.mark.parametrize(
    "suffix", [".ply", ".vtk", ".mesh", ".vtu", ".msh", ".inp", ".obj", ".off", ".stl"]
)
def test_an_empty_file_is_named_empty(tmp_path: Path, suffix: str) -> None:
    path = tmp_path / f"empty{suffix}"
    path.write_bytes(b"")
    with pytest.raises(ValueError, match=r"empty\..*could not be parsed .*the file is empty"):
        load_mesh(path)  # meshio's readers called sys.exit(1) on some


@pytest.mark.parametrize(
    ("suffix", "reason"),
    [(".ply", "Expected ply"), (".vtu", "vtu reader"), (".vtk", "VTK header"), (".msh", "gmsh")],
)
def test_garbage_read_by_meshio_gives_its_reason_and_prints_nothing(
    tmp_path: Path, capfd: pytest.CaptureFixture[str], suffix: str, reason: str
) -> None:
    path = tmp_path / f"garbage{suffix}"
    path.write_text("not a mesh at all\n")
    with pytest.raises(ValueError, match="could not be parsed") as err:
        load_mesh(path)
    assert reason in str(err.value)
    assert "SystemExit" not in str(err.value)
    out, errors = capfd.readouterr()  # meshio.read printed its reasons and exited
    assert out == "" and errors == ""


@pytest.mark.parametrize("suffix", [".obj", ".off"])
def test_an_index_beyond_64_bits_is_a_parse_error(tmp_path: Path, suffix: str) -> None:
    path = tmp_path / f"big{suffix}"
    big = "99999999999999999999"
    text = (
        f"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 {big}\n"
        if suffix == ".obj"
        else f"OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 {big}\n"
    )
    path.write_text(text)
    with pytest.raises(ValueError, match="could not be parsed"):
        load_mesh(path)


def test_gltf_scene_nodes_are_placed_by_their_transforms(tmp_path: Path) -> None:
    import trimesh

    box = trimesh.creation.box()
    scene = trimesh.Scene()
    for name, x in (("a", 10.0), ("b", -10.0)):  # one geometry, placed twice
        scene.add_geometry(
            box,
            node_name=name,
            geom_name="box",
            transform=trimesh.transformations.translation_matrix([x, 0, 0]),
        )
    path = tmp_path / "scene.glb"
    scene.export(path)
    verts, faces = load_mesh(path)
    assert verts.shape == (16, 3) and faces.shape == (24, 3)
    assert sorted({round(float(x), 6) for x in verts[:, 0]}) == [-10.5, -9.5, 9.5, 10.5]
    # a mirroring node reverses the winding (glTF): both copies keep outward normals
    sphere = trimesh.creation.icosphere(subdivisions=1)
    mirrored = trimesh.Scene()
    mirror = np.diag([-1.0, 1, 1, 1])
    mirror[0, 3] = -3.0
    for name, tf in (("a", trimesh.transformations.translation_matrix([3.0, 0, 0])), ("b", mirror)):
        mirrored.add_geometry(sphere, node_name=name, geom_name="s", transform=tf)
    mirrored.export(tmp_path / "mirrored.glb")
    verts, faces = load_mesh(tmp_path / "mirrored.glb")
    p = verts[faces]
    normal = torch.linalg.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    centre = torch.tensor([3.0, 0, 0], dtype=verts.dtype) * torch.sign(p.mean(1)[:, :1])
    assert bool(((p.mean(1) - centre) * normal).sum(1).gt(0).all())


def test_load_mesh_dtype_is_checked_and_overflow_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "huge.obj"
    path.write_text("v 0 0 0\nv 1e39 0 0\nv 0 1 0\nf 1 2 3\n")
    assert load_mesh(path)[0].dtype == torch.float64
    with pytest.raises(ValueError, match=r"beyond the range of torch\.float32"):
        load_mesh(path, dtype=torch.float32)  # was inf
    with pytest.raises(TypeError, match="dtype must be a floating torch dtype"):
        load_mesh(path, dtype=torch.int64)


@pytest.mark.parametrize("encoding", ["utf-16", "utf-16-be"])
def test_utf16_text_with_a_byte_order_mark_is_read(tmp_path: Path, encoding: str) -> None:
    path = tmp_path / "wide.obj"
    text = "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n"
    data = text.encode(encoding)
    path.write_bytes(data if encoding == "utf-16" else b"\xfe\xff" + data)
    verts, faces = load_mesh(path)  # refused as binary before
    assert verts.shape == (3, 3) and faces.tolist() == [[0, 1, 2]]


def test_ascii_stl_cut_short_is_said(tmp_path: Path) -> None:
    """Two whole facets and a third cut off were refused as "an empty mesh (no faces)"."""
    facet = "facet normal 0 0 1\n outer loop\n  vertex {0} 0 0\n  vertex {1} 0 0\n  vertex {0} 1 0\n endloop\nendfacet\n"
    whole = "solid t\n" + facet.format(0, 1) + facet.format(1, 2)
    (tmp_path / "whole.stl").write_text(whole + "endsolid t\n")
    verts, faces = load_mesh(tmp_path / "whole.stl")
    assert faces.shape == (2, 3) and verts.shape == (5, 3)
    (tmp_path / "cut.stl").write_text(
        whole + "facet normal 0 0 1\n outer loop\n  vertex 5 0 0\n  ver"
    )
    with pytest.raises(
        ValueError, match=r"ASCII STL cut short or malformed: 3 facets, 2 'endfacet'"
    ):
        load_mesh(tmp_path / "cut.stl")


@pytest.mark.parametrize("suffix", [".vtu", ".vtk", ".off", ".ply", ".msh", ".mesh", ".inp"])
def test_flat_positions_are_written_without_console_output(
    tmp_path: Path, capfd: pytest.CaptureFixture[str], suffix: str
) -> None:
    verts = torch.from_numpy(SQUARE[:4, :2].copy())  # m = 2
    path = tmp_path / f"flat{suffix}"
    save_mesh(path, verts, torch.from_numpy(TRIS))
    out, err = capfd.readouterr()  # meshio printed "VTU requires 3D points" for .vtu, .vtk
    assert out == "" and err == ""
    back, tris = load_mesh(path)
    assert tris.tolist() == TRIS.tolist()
    keeps_m = suffix in (".mesh", ".inp")  # the formats that store the dimension
    assert back.shape == ((4, 2) if keeps_m else (4, 3))
    assert torch.equal(back[:, :2], verts) and (keeps_m or bool((back[:, 2] == 0).all()))
