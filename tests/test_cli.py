"""The command line: info, features, render (bundled sample by default); exit codes."""

from __future__ import annotations

import csv
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import DATA

from torchcotan.cli import main


def test_info_on_bundled_sample(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["info"]) == 0
    out = capsys.readouterr().out
    assert "bundled sample" in out and "2930 vertices" in out and "5856 simplices" in out
    assert "boundary        0 faces" in out  # spot's seams are merged: a closed surface
    assert "components      1" in out and "corner angles   min 10.21 deg" in out


def test_info_on_tets(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["info", str(DATA / "octopus-low.mesh")]) == 0
    out = capsys.readouterr().out
    assert "n = 3 simplices in R^3" in out and "452 vertices" in out and "1140 simplices" in out
    assert "1140 tetra cells used; ignored 898 triangle" in out and "dihedral angles" in out


def test_info_missing_file(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    assert main(["info", str(tmp_path / "nope.off")]) == 2
    assert "mesh file not found" in capsys.readouterr().err


def test_console_script_and_module_agree(tmp_path: Path) -> None:
    out = subprocess.run(
        [sys.executable, "-m", "torchcotan", "info", str(DATA / "octopus-low.mesh")],
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    assert "452 vertices" in out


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


def test_features_default_sample(tmp_path: Path) -> None:
    out = tmp_path / "feats"
    argv = ["features", "--out", str(out), "--k", "24", "--hks", "5", "--wks", "4"]
    assert main([*argv, "--cache", str(tmp_path / "cache"), "--quiet"]) == 0
    with np.load(out / "spot.npz") as z:
        assert z["evecs"].shape == (2930, 24) and z["hks"].shape == (2930, 5)
        assert z["wks"].shape == (2930, 4) and z["simplices"].shape == (5856, 3)
        M = z["mass"]
        gram = z["evecs"].T @ (M[:, None] * z["evecs"])
        np.testing.assert_allclose(gram, np.eye(24), atol=1e-8)
    with open(out / "summary.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert [r["status"] for r in rows] == ["ok"]


def test_features_folder_with_a_bad_mesh(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    folder = tmp_path / "meshes"
    folder.mkdir()
    for name in ("octopus-low.mesh", "3holes.off"):
        (folder / name).write_bytes((DATA / name).read_bytes())
    (folder / "broken.off").write_text("OFF\n3 1 0\n0 0 0\n")
    (folder / "notes.txt").write_text("not a mesh: not picked up")
    out = tmp_path / "out"
    argv = ["features", str(folder), "--out", str(out), "--k", "16", "--hks", "4", "--wks", "4"]
    code = main([*argv, "--workers", "2", "--no-cache", "--quiet"])
    assert code == 1  # one mesh failed; the others were written
    assert "failed on" in capsys.readouterr().err
    assert sorted(p.name for p in out.glob("*.npz")) == ["3holes.npz", "octopus-low.npz"]
    with open(out / "summary.csv") as fh:
        rows = {Path(r["file"]).name: r for r in csv.DictReader(fh)}
    assert rows["broken.off"]["status"] == "failed" and "broken.off" in rows["broken.off"]["error"]
    assert (
        rows["octopus-low.mesh"]["status"] == "ok" and rows["octopus-low.mesh"]["vertices"] == "452"
    )


def test_features_errors(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["features", str(tmp_path / "nothing"), "--out", str(tmp_path)]) == 2
    assert "no mesh file or folder" in capsys.readouterr().err
    (tmp_path / "empty").mkdir()
    assert main(["features", str(tmp_path / "empty"), "--out", str(tmp_path)]) == 2
    assert "holds no mesh files" in capsys.readouterr().err
