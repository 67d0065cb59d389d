"""The command line: info, features, render (bundled sample by default); exit codes."""

from __future__ import annotations

import csv
import subprocess
import sys
from pathlib import Path

import meshio
import numpy as np
import pytest
import torch
from conftest import DATA

import torchcotan
import torchcotan as tc
from torchcotan.cli import main
from torchcotan.io import load_mesh, sample_mesh_path, save_mesh


def _obj_lines(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """An independent reading of a triangle OBJ: the ``v`` lines, and ``f`` lines' vertex indices."""
    lines = path.read_text().splitlines()
    verts = np.array([ln.split()[1:4] for ln in lines if ln.startswith("v ")], dtype=float)
    faces = [
        [int(t.split("/")[0]) - 1 for t in ln.split()[1:]] for ln in lines if ln.startswith("f ")
    ]
    return verts, np.array(faces)


def _corner_angles(verts: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(F, 3) corner angles of triangles, in degrees, from dot products."""
    angles = []
    for a in range(3):
        p, q, r = (verts[faces[:, (a + j) % 3]] for j in range(3))
        u, w = q - p, r - p
        cos = np.einsum("ij,ij->i", u, w) / (np.linalg.norm(u, axis=1) * np.linalg.norm(w, axis=1))
        angles.append(np.degrees(np.arccos(np.clip(cos, -1, 1))))
    return np.stack(angles, axis=1)


def _boundary_edges(faces: np.ndarray) -> int:
    edges = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1)
    _, counts = np.unique(edges, axis=0, return_counts=True)
    return int((counts == 1).sum())


def test_info_on_bundled_sample(capsys: pytest.CaptureFixture[str]) -> None:
    verts, faces = _obj_lines(sample_mesh_path())
    assert main(["info"]) == 0
    out = capsys.readouterr().out
    assert "bundled sample" in out
    assert f"{len(verts)} vertices" in out and f"{len(faces)} simplices" in out
    assert f"boundary        {_boundary_edges(faces)} faces" in out
    lo, hi = _corner_angles(verts, faces).min(), _corner_angles(verts, faces).max()
    assert "components      1" in out
    assert f"corner angles   min {lo:.2f} deg, max {hi:.2f} deg" in out


def test_info_on_tets(capsys: pytest.CaptureFixture[str]) -> None:
    ref = meshio.read(DATA / "octopus-low.mesh")
    tets, tris = len(ref.cells_dict["tetra"]), len(ref.cells_dict["triangle"])
    assert main(["info", str(DATA / "octopus-low.mesh")]) == 0
    out = capsys.readouterr().out
    assert "n = 3 simplices in R^3" in out and f"{len(ref.points)} vertices" in out
    assert f"{tets} simplices" in out and "dihedral angles" in out
    assert f"{tets} tetra cells used; ignored {tris} triangle" in out


@pytest.mark.parametrize("suffix", [".obj", ".off"])
def test_info_counts_unreferenced_and_duplicate_vertices(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], suffix: str
) -> None:
    import torch

    verts, faces = _obj_lines(sample_mesh_path())
    rng = np.random.default_rng(1)
    extra = np.concatenate([rng.normal(size=(3, 3)), verts[[0, 9]]])  # 3 loose, 2 coincident
    all_verts = np.concatenate([verts, extra])
    path = tmp_path / f"extra{suffix}"
    save_mesh(path, torch.from_numpy(all_verts), torch.from_numpy(faces))
    assert main(["info", str(path)]) == 0
    out = capsys.readouterr().out
    unreferenced = len(all_verts) - len(np.unique(faces))
    duplicates = len(all_verts) - len(np.unique(all_verts, axis=0))
    assert f"unreferenced vertices: {unreferenced}" in out
    assert f"{unreferenced} unreferenced vertices" in out
    assert f"{duplicates} duplicate vertices" in out


def test_info_missing_file(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    assert main(["info", str(tmp_path / "nope.off")]) == 2
    assert "mesh file not found" in capsys.readouterr().err


@pytest.mark.parametrize("command", ["info", "render"])
def test_info_and_render_on_a_folder(
    capsys: pytest.CaptureFixture[str], tmp_path: Path, command: str
) -> None:
    argv = [command, str(tmp_path)]
    if command == "render":
        argv += ["--out", str(tmp_path / "x.png")]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert f"{command} takes one mesh file, got a folder: {str(tmp_path)!r}" in err


def test_version(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as code:
        main(["--version"])
    assert code.value.code == 0
    assert capsys.readouterr().out.strip() == f"torchcotan {torchcotan.__version__}"


def test_console_script_and_module_agree(tmp_path: Path) -> None:
    out = subprocess.run(
        [sys.executable, "-m", "torchcotan", "info", str(DATA / "octopus-low.mesh")],
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    assert f"{len(meshio.read(DATA / 'octopus-low.mesh').points)} vertices" in out


def test_render_default_sample(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from matplotlib.image import imread

    out = tmp_path / "spot.png"
    assert main(["render", "--out", str(out), "--k", "16"]) == 0
    assert "bundled sample" in capsys.readouterr().out
    img = imread(out)
    assert img.shape[0] > 300 and img.shape[1] > 600  # two panels side by side
    rgb = img[..., :3].reshape(-1, 3)
    assert len(np.unique(np.round(rgb, 2), axis=0)) > 50  # a coloured picture, not a blank one


def test_render_tets_cut_and_fields(tmp_path: Path) -> None:
    for field in ("evec:2", "mean-curvature", "z"):
        out = tmp_path / f"{field.replace(':', '_')}.png"
        argv = ["render", str(DATA / "octopus-low.mesh"), "--field", field, "--out", str(out)]
        assert main([*argv, "--cut", "x:0.6", "--no-spectrum", "--k", "8"]) == 0
        assert out.stat().st_size > 10_000


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--field", "hks:99"], "index must be in 0..15"),
        (["--field", "bogus"], "field must be one of"),
        (["--field", "evec:x"], "needs an integer index"),
        (["--cut", "z"], "cut applies to tetrahedral meshes"),
    ],
)
def test_render_errors(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], argv: list[str], message: str
) -> None:
    assert main(["render", "--out", str(tmp_path / "x.png"), "--k", "8", *argv]) == 2
    assert message in capsys.readouterr().err


def test_render_default_k_fits_a_small_mesh(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # a tetrahedron's surface: 4 vertices, fewer than the default 64 eigenpairs
    off = tmp_path / "tet.off"
    rows = ["0 0 0", "1 0 0", "0 1 0", "0 0 1", "3 0 2 1", "3 0 1 3", "3 0 3 2", "3 1 2 3"]
    off.write_text("OFF\n4 4 0\n" + "\n".join(rows) + "\n")
    out = tmp_path / "tet.png"
    assert main(["render", str(off), "--out", str(out), "--field", "evec:3"]) == 0
    assert out.stat().st_size > 10_000
    # an explicit --k is taken as asked
    assert main(["render", str(off), "--out", str(out), "--k", "5"]) == 2
    assert "k = 5 is more than the 4 vertices" in capsys.readouterr().err


def test_render_creates_the_output_folders(tmp_path: Path) -> None:
    out = tmp_path / "a" / "b" / "spot.png"
    assert main(["render", "--out", str(out), "--field", "z", "--no-spectrum"]) == 0
    assert out.stat().st_size > 10_000


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["features", "--k", "0"], "--k must be an integer >= 2, got 0"),
        (["features", "--k", "-5"], "--k must be an integer >= 2, got -5"),
        (["features", "--hks", "-1"], "--hks must be an integer >= 0, got -1"),
        (["features", "--wks", "-2"], "--wks must be an integer >= 0, got -2"),
        (["features", "--workers", "0"], "--workers must be an integer >= 1, got 0"),
        (["render", "--k", "1"], "--k must be an integer >= 2, got 1"),
        (["features", "--cache", __file__], "--cache must be a folder, got the file"),
    ],
)
def test_bad_arguments_exit_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], argv: list[str], message: str
) -> None:
    out = tmp_path / ("x.png" if argv[0] == "render" else "feats")
    assert main([*argv, "--out", str(out)]) == 2
    assert message in capsys.readouterr().err
    assert not out.exists()  # refused before any work


def test_features_out_must_be_a_folder(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "file"
    out.write_text("keep")
    for target in (out, out / "sub", Path("/dev/null")):
        assert main(["features", "--out", str(target)]) == 2
        assert "--out must be a folder, got" in capsys.readouterr().err
    assert out.read_text() == "keep"


def test_features_default_sample(tmp_path: Path) -> None:
    verts, faces = _obj_lines(sample_mesh_path())
    out = tmp_path / "a" / "b" / "feats"  # created with its parents
    argv = ["features", "--out", str(out), "--k", "24", "--hks", "5", "--wks", "4"]
    assert main([*argv, "--cache", str(tmp_path / "cache"), "--quiet"]) == 0
    with np.load(out / "spot.npz") as z:
        assert z["evecs"].shape == (len(verts), 24) and z["hks"].shape == (len(verts), 5)
        assert z["wks"].shape == (len(verts), 4) and z["simplices"].shape == faces.shape
        M = z["mass"]
        gram = z["evecs"].T @ (M[:, None] * z["evecs"])
        np.testing.assert_allclose(gram, np.eye(24), atol=1e-8)
    with open(out / "summary.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert [r["status"] for r in rows] == ["ok"]


def _folder(tmp_path: Path) -> Path:
    folder = tmp_path / "meshes"
    folder.mkdir()
    for name in ("octopus-low.mesh", "3holes.off"):
        (folder / name).write_bytes((DATA / name).read_bytes())
    (folder / "broken.off").write_text("OFF\n3 1 0\n0 0 0\n")
    (folder / "notes.txt").write_text("not a mesh: not picked up")
    return folder


@pytest.mark.parametrize("quiet", [True, False])
def test_features_folder_with_a_bad_mesh(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], quiet: bool
) -> None:
    folder = _folder(tmp_path)
    out = tmp_path / "out"
    out.mkdir()
    (out / "broken.npz").write_bytes(b"left over from an earlier run")
    argv = ["features", str(folder), "--out", str(out), "--k", "16", "--hks", "4", "--wks", "4"]
    code = main([*argv, "--workers", "2", "--no-cache", *(["--quiet"] if quiet else [])])
    assert code == 1  # one mesh failed; the others were written
    captured = capsys.readouterr()
    printed = captured.out + captured.err
    # each failure is printed once, with or without the progress bar
    assert printed.count("declares 3 vertices but holds 1") == 1
    assert "torchcotan: failed on" in captured.err
    # the stale output of the mesh that failed is gone: no npz beside a "failed" row
    assert sorted(p.name for p in out.glob("*.npz")) == ["3holes.npz", "octopus-low.npz"]
    with open(out / "summary.csv") as fh:
        rows = {Path(r["file"]).name: r for r in csv.DictReader(fh)}
    assert rows["broken.off"]["status"] == "failed" and "broken.off" in rows["broken.off"]["error"]
    V = len(meshio.read(DATA / "octopus-low.mesh").points)
    assert rows["octopus-low.mesh"]["status"] == "ok" and rows["octopus-low.mesh"][
        "vertices"
    ] == str(V)


def test_features_k_above_the_vertex_count(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    V = len(meshio.read(DATA / "octopus-low.mesh").points)
    out = tmp_path / "out"
    argv = ["features", str(DATA / "octopus-low.mesh"), "--out", str(out), "--no-cache"]
    assert main([*argv, "--k", str(V + 1), "--quiet"]) == 2  # one mesh: bad input
    err = capsys.readouterr().err
    assert f"k = {V + 1} is more than the {V} vertices the mesh's simplices use" in err
    assert not (out / "octopus-low.npz").exists()
    # in a folder: that mesh fails with the message, the others go on
    folder = tmp_path / "meshes"
    folder.mkdir()
    small = folder / "small.off"
    small.write_text("OFF\n4 4 0\n0 0 0\n1 0 0\n0 1 0\n0 0 1\n3 0 1 2\n3 0 3 1\n3 0 2 3\n3 1 3 2\n")
    (folder / "octopus-low.mesh").write_bytes((DATA / "octopus-low.mesh").read_bytes())
    argv = ["features", str(folder), "--out", str(out), "--k", "8", "--hks", "2", "--wks", "2"]
    assert main([*argv, "--no-cache", "--quiet"]) == 1
    assert "k = 8 is more than the 4 vertices the mesh's simplices use" in capsys.readouterr().err
    assert sorted(p.name for p in out.glob("*.npz")) == ["octopus-low.npz"]


def test_features_errors(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["features", str(tmp_path / "nothing"), "--out", str(tmp_path)]) == 2
    assert "no mesh file or folder" in capsys.readouterr().err
    (tmp_path / "empty").mkdir()
    assert main(["features", str(tmp_path / "empty"), "--out", str(tmp_path)]) == 2
    assert "holds no mesh files" in capsys.readouterr().err


def test_features_robust_matches_the_robust_operators(tmp_path: Path) -> None:
    mesh = tmp_path / "fin.off"
    verts, faces = load_mesh(DATA / "bunny.off")
    V = verts.shape[0]
    tip = (verts[faces[0, 0]] + verts[faces[0, 1]]) / 2 + torch.tensor(
        [0.0, 0.0, 0.01], dtype=verts.dtype
    )
    verts = torch.cat([verts, tip[None]])
    faces = torch.cat([faces, torch.tensor([[int(faces[0, 0]), int(faces[0, 1]), V]])])
    lines = ["OFF", f"{verts.shape[0]} {faces.shape[0]} 0"]
    lines += [" ".join(repr(float(x)) for x in v) for v in verts]
    lines += ["3 " + " ".join(str(int(i)) for i in f) for f in faces]
    mesh.write_text("\n".join(lines) + "\n")
    out = tmp_path / "out"
    argv = [
        "features",
        str(mesh),
        "--out",
        str(out),
        "--k",
        "12",
        "--robust",
        "--no-cache",
        "--quiet",
    ]
    assert main(argv) == 0
    _, M = tc.robust_laplacian(verts, faces)
    with np.load(out / "fin.npz") as z:
        np.testing.assert_allclose(z["mass"], M.to_dense().diagonal().numpy(), rtol=1e-12)
        ref = tc.compute_operators(verts, faces, k=12, robust=True)
        np.testing.assert_allclose(z["evals"], ref.evals.numpy(), rtol=1e-9, atol=1e-9)


def test_render_refuses_an_out_without_a_picture_suffix(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    for out in (tmp_path / "noext", tmp_path):  # matplotlib wrote noext.png and DIR.png
        assert main(["render", "--out", str(out)]) == 2
        assert "out must" in capsys.readouterr().err
    assert not (tmp_path / "noext.png").exists() and not Path(str(tmp_path) + ".png").exists()
