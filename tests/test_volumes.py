"""The volumes example: meshers in a child process (errors, crashes, timeouts reported), labels
carried from faces to tets, the tetrahedralize command and its report, pictures of cut volumes.

Tests that run TetGen skip when it is not installed (it is an optional extra); the others use
torchcotan.meshes.kuhn_grid or stand-in child scripts.
"""

from __future__ import annotations

import contextlib
import csv
import io
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
import trimesh

import torchcotan as tc
from torchcotan.examples import volumes
from torchcotan.examples.volumes import MesherError, labels_from_faces, run_mesher
from torchcotan.examples.volumes import mesher as mesher_module
from torchcotan.examples.volumes.cli import main
from torchcotan.examples.volumes.pictures import (
    draw_tet_values,
    segmentation_figure,
    tets_of_triangles,
)
from torchcotan.io import load_mesh
from torchcotan.meshes import kuhn_grid
from torchcotan.render import surface

needs_tetgen = pytest.mark.skipif(
    not volumes.mesher_available("tetgen"), reason="tetgen is not installed (optional extra)"
)


def _run(*args: str) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        rc = main(list(args))
    return rc, out.getvalue(), err.getvalue()


def _sphere() -> tuple[torch.Tensor, torch.Tensor]:
    mesh = trimesh.creation.icosphere(2)
    return torch.tensor(mesh.vertices), torch.tensor(mesh.faces)


# ----------------------------------------------------------------------------- labels to tets
def test_labels_from_faces_is_the_nearest_face_centroid() -> None:
    rng = np.random.default_rng(0)
    surface_verts = torch.tensor(rng.normal(size=(30, 3)))
    surface_faces = torch.tensor(rng.integers(0, 30, size=(20, 3)))
    face_labels = torch.tensor(rng.integers(0, 4, size=20))
    verts, tets = kuhn_grid(3, 2, jitter=0.2)
    got = labels_from_faces(surface_verts, surface_faces, face_labels, verts, tets)
    face_centroids = surface_verts[surface_faces].mean(1)
    for i, c in enumerate(verts[tets].mean(1)):  # the naive search as the reference
        nearest = int((face_centroids - c).norm(dim=1).argmin())
        assert int(got[i]) == int(face_labels[nearest])
    with pytest.raises(ValueError, match=r"face_labels must have shape \(20,\), one per face"):
        labels_from_faces(surface_verts, surface_faces, face_labels[:5], verts, tets)


# ----------------------------------------------------------------------------- pictures
@pytest.mark.parametrize("cut", [None, "x:0.5", "z:0.3"])
def test_tets_of_triangles_finds_the_tet_behind_each_drawn_triangle(cut: str | None) -> None:
    verts, tets = kuhn_grid(3, 3, jitter=0.2, seed=1)
    triangles = surface(verts, tets, cut)
    owner = tets_of_triangles(verts, tets, triangles)
    v, t = verts.numpy(), tets.numpy()
    for tri, tet in zip(triangles, owner, strict=True):
        assert set(tri) <= set(t[tet])  # a face of that tet ...
        opposite = next(iter(set(t[tet]) - set(tri)))
        normal = np.cross(v[tri[1]] - v[tri[0]], v[tri[2]] - v[tri[0]])
        assert normal @ (v[opposite] - v[tri[0]]) < 0  # ... which lies behind the normal
    with pytest.raises(ValueError, match="1 triangles are faces of no tet"):
        tets_of_triangles(verts, tets, np.array([[0, 1, 63]]))


def test_part_pictures_colour_each_triangle_by_its_tet() -> None:
    from matplotlib.figure import Figure

    verts, tets = kuhn_grid(3, 3)
    labels = (verts[tets].mean(1)[:, 0] > 0.5).long()
    fig = Figure()
    ax = fig.add_subplot(projection="3d")
    mappable = draw_tet_values(ax, verts, tets, labels, "z:0.5", cmap="tab10", limits=(-0.5, 9.5))
    drawn = ax.collections[0].get_facecolors()
    triangles = surface(verts, tets, "z:0.5")
    assert drawn.shape[0] == len(triangles)
    owner = tets_of_triangles(verts, tets, triangles)
    # shading scales a colour; its hue (r : g : b) is that of the tet's part. Matplotlib may
    # order the triangles by depth, so compare how many triangles take each part's hue.
    part_colours = mappable.to_rgba(np.array([0.0, 1.0]))[:, :3]
    hue = drawn[:, :3] / drawn[:, :3].max(1, keepdims=True)
    expected = part_colours / part_colours.max(1, keepdims=True)
    distance = np.linalg.norm(hue[:, None] - expected[None], axis=2)  # (F, 2)
    assert distance.min(1).max() < 1e-6
    counts = np.bincount(distance.argmin(1), minlength=2)
    assert counts.tolist() == np.bincount(labels[owner].numpy(), minlength=2).tolist()
    with pytest.raises(ValueError, match=r"values must have shape \(162,\), one per tet"):
        draw_tet_values(ax, verts, tets, labels[:3])
    fig = segmentation_figure(verts, tets, [("a", labels), ("b", 1 - labels)], ["left", "right"])
    assert len(fig.axes) == 2 and [t.get_text() for t in fig.legends[0].texts] == ["left", "right"]


# ----------------------------------------------------------------------------- the mesher process
def _stand_in(monkeypatch: pytest.MonkeyPatch, tmp_path: Path, code: str) -> None:
    """Make run_mesher run ``code`` as its child, as if tetgen were installed."""
    child = tmp_path / "child.py"
    child.write_text(code)
    monkeypatch.setattr(mesher_module, "_CHILD", child)
    monkeypatch.setattr(mesher_module, "mesher_available", lambda name: True)


def test_a_crashing_mesher_is_reported_not_fatal(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    _stand_in(
        monkeypatch,
        tmp_path,
        "import os, sys\nprint('heap corrupted', file=sys.stderr, flush=True)\nos.abort()\n",
    )
    with pytest.raises(MesherError, match=r"tetgen crashed \(SIGABRT: heap corrupted\)"):
        run_mesher(*_sphere())


def test_a_mesher_that_hangs_is_killed(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    _stand_in(monkeypatch, tmp_path, "import time\ntime.sleep(30)\n")
    with pytest.raises(MesherError, match=r"tetgen did not finish in 0.5 s \(killed\)"):
        run_mesher(*_sphere(), timeout=0.5)


def test_an_absent_mesher_says_what_to_install(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(mesher_module, "mesher_available", lambda name: False)
    with pytest.raises(MesherError, match=r"pytetwild is not installed \(pip install"):
        run_mesher(*_sphere(), mesher="pytetwild")
    with pytest.raises(ModuleNotFoundError, match=r"optional package 'tetgen'.*pip install tetgen"):
        volumes.require_mesher("tetgen")
    with pytest.raises(ValueError, match=r"mesher must be one of \('tetgen', 'pytetwild'\)"):
        run_mesher(*_sphere(), mesher="gmsh")
    with pytest.raises(ValueError, match=r"expected verts \(V, 3\) and triangles"):
        run_mesher(*kuhn_grid(3, 1))


@needs_tetgen
def test_tetgen_fills_a_sphere_keeping_its_surface() -> None:
    verts, faces = _sphere()
    tet_verts, tets = run_mesher(verts, faces)
    assert tets.shape[1] == 4 and tets.shape[0] > faces.shape[0]
    torch.testing.assert_close(tet_verts[: verts.shape[0]], verts)  # Y: the surface is kept
    enclosed = float(trimesh.Trimesh(verts.numpy(), faces.numpy()).volume)
    assert float(tc.simplex_volumes(tet_verts, tets).sum()) == pytest.approx(enclosed, rel=1e-9)
    boundary = np.sort(surface(tet_verts, tets), axis=1)
    assert {tuple(f) for f in boundary.tolist()} == {
        tuple(f) for f in faces.sort(1).values.tolist()
    }
    from torchcotan.quality import dihedral_angles

    smallest = torch.rad2deg(dihedral_angles(tet_verts, tets)).min(1).values
    assert float((smallest < volumes.mesher.TETGEN_MIN_DIHEDRAL).float().mean()) < 0.01


@needs_tetgen
def test_tetgen_reports_a_self_intersecting_or_open_surface() -> None:
    a = trimesh.creation.icosphere(1)
    b = trimesh.creation.icosphere(1)
    b.vertices += [0.5, 0.0, 0.0]
    both = trimesh.util.concatenate([a, b])  # two overlapping spheres
    with pytest.raises(MesherError, match=r"^tetgen"):
        run_mesher(torch.tensor(both.vertices), torch.tensor(both.faces))
    keep = a.triangles_center[:, 2] < 0.5  # a sphere with a hole
    with pytest.raises(MesherError, match=r"^tetgen"):
        run_mesher(torch.tensor(a.vertices), torch.tensor(a.faces[keep]))


# ----------------------------------------------------------------------------- the command
@pytest.fixture(scope="module")
def surfaces(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Capsules and spheres with per-face parts, and one surface TetGen cannot mesh."""
    root = tmp_path_factory.mktemp("surfaces")
    (root / "seg").mkdir()
    rows = []
    for i in range(2):
        cap = trimesh.creation.capsule(2.0 + 0.2 * i, 0.5, count=[8, 8])
        cap.export(root / f"capsule_{i}.off")
        ends = (np.abs(cap.triangles_center[:, 2]) > 1.0).astype(int)
        (root / "seg" / f"capsule_{i}.seg").write_text("\n".join(map(str, ends)) + "\n")
        rows.append((f"capsule_{i}.off", "capsule"))
    ball = trimesh.creation.icosphere(1)
    ball.export(root / "ball.off")
    (root / "seg" / "ball.seg").write_text("0\n" * len(ball.faces))
    rows.append(("ball.off", "ball"))
    a, b = trimesh.creation.icosphere(1), trimesh.creation.icosphere(1)
    b.vertices += [0.5, 0.0, 0.0]
    trimesh.util.concatenate([a, b]).export(root / "overlap.off")
    (root / "seg" / "overlap.seg").write_text("0\n" * 160)
    rows.append(("overlap.off", "ball"))
    with open(root / "labels.csv", "w", newline="") as fh:
        csv.writer(fh).writerows([("file", "category"), *rows])
    parts = [("category", "part", "name"), ("capsule", 0, "body"), ("capsule", 1, "end")]
    parts.append(("ball", 0, "all"))
    with open(root / "seg" / "parts.csv", "w", newline="") as fh:
        csv.writer(fh).writerows(parts)
    return root


@needs_tetgen
def test_tetrahedralize_writes_volumes_labels_and_a_report_of_failures(
    surfaces: Path, tmp_path: Path
) -> None:
    out = tmp_path / "out"
    out.mkdir()
    (out / "overlap.mesh").write_text("from an earlier run")  # removed: not this run's result
    rc, stdout, stderr = _run(
        "tetrahedralize",
        str(surfaces),
        str(out),
        "--seg",
        str(surfaces / "seg"),
        "--meshers",
        "tetgen",
    )
    assert rc == 1  # the overlapping spheres fail
    assert "3 of 4 meshes tetrahedralised (0 by the fallback), 1 failed" in stdout
    assert "1 meshes could not be tetrahedralised:" in stderr and "  overlap.off: tetgen" in stderr
    with open(out / "report.csv", newline="") as fh:
        report = {row["file"]: row for row in csv.DictReader(fh)}
    assert list(report) == ["capsule_0.off", "capsule_1.off", "ball.off", "overlap.off"]
    assert report["overlap.off"]["status"] == "failed" and report["overlap.off"]["reason"]
    assert report["overlap.off"]["vertices"] == "0" and not (out / "overlap.mesh").exists()
    with open(out / "labels.csv", newline="") as fh:
        assert list(csv.reader(fh)) == [
            ["file", "category"],
            ["capsule_0.mesh", "capsule"],
            ["capsule_1.mesh", "capsule"],
            ["ball.mesh", "ball"],
        ]
    assert (out / "seg" / "parts.csv").read_text() == (surfaces / "seg" / "parts.csv").read_text()
    for name in ("capsule_0", "capsule_1", "ball"):
        row = report[f"{name}.off"]
        verts, tets = load_mesh(out / f"{name}.mesh")
        assert row["status"] == "ok" and row["mesher"] == "tetgen" and row["reason"] == ""
        assert (int(row["vertices"]), int(row["tets"])) == (verts.shape[0], tets.shape[0])
        labels = np.array((out / "seg" / f"{name}.seg").read_text().split(), dtype=int)
        assert labels.shape == (tets.shape[0],)
        surface_verts, surface_faces = load_mesh(surfaces / f"{name}.off")
        face_labels = torch.tensor(np.loadtxt(surfaces / "seg" / f"{name}.seg", dtype=int))
        carried = labels_from_faces(surface_verts, surface_faces, face_labels, verts, tets)
        assert labels.tolist() == carried.tolist()
        if name.startswith("capsule"):
            assert set(labels.tolist()) == {0, 1}
    assert volumes.read_report(out / "report.csv")[3].status == "failed"


@needs_tetgen
def test_the_fallback_meshes_what_tetgen_cannot(
    surfaces: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    real = mesher_module.run_mesher

    def fake_pytetwild(verts, faces, mesher="tetgen", timeout=None, options=None):  # type: ignore[no-untyped-def]
        if mesher == "pytetwild":  # a stand-in: mesh the convex hull with tetgen
            hull = trimesh.Trimesh(verts.numpy(), faces.numpy()).convex_hull
            return real(torch.tensor(hull.vertices), torch.tensor(hull.faces), "tetgen")
        return real(verts, faces, mesher, timeout, options)

    monkeypatch.setattr("torchcotan.examples.volumes.dataset.run_mesher", fake_pytetwild)
    rows = volumes.tetrahedralize_dataset(surfaces, tmp_path / "out", workers=2)
    assert [r.status for r in rows] == ["ok"] * 4
    assert [r.mesher for r in rows] == ["tetgen", "tetgen", "tetgen", "pytetwild"]
    assert rows[3].reason.startswith("tetgen")  # why the fallback was needed


def test_tetrahedralize_reports_bad_input(surfaces: Path, tmp_path: Path) -> None:
    rc, _, err = _run("tetrahedralize", str(tmp_path / "none"), str(tmp_path / "out"))
    assert rc == 2 and "data directory not found" in err
    rc, _, err = _run("tetrahedralize", str(surfaces), str(tmp_path / "out"), "--workers", "0")
    assert rc == 2 and "workers must be >= 1, got 0" in err
    rc, _, err = _run("tetrahedralize", str(surfaces), str(tmp_path / "o"), "--meshers", "gmsh")
    assert (
        rc == 2 and "meshers must name one or more of ('tetgen', 'pytetwild'), got ['gmsh']" in err
    )
    with pytest.raises(
        ValueError, match=r"meshers must name one or more of .*got \['tetgen', 'x'\]"
    ):
        volumes.tetrahedralize_dataset(surfaces, tmp_path / "o", meshers=("tetgen", "x"))


def test_runs_as_a_module() -> None:
    cmd = [sys.executable, "-m", "torchcotan.examples.volumes", "tetrahedralize", "--help"]
    done = subprocess.run(cmd, capture_output=True, text=True, check=False, timeout=120)
    assert done.returncode == 0, done.stderr
    assert "--workers" in done.stdout and "report.csv" in done.stdout
