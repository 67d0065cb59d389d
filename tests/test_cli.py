"""The command line and mesh reading."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
from conftest import DATA

from torchcotan.cli import main
from torchcotan.io import load_mesh, sample_mesh_path


def test_info_on_bundled_sample(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["info"]) == 0
    out = capsys.readouterr().out
    assert "bundled sample" in out and "2930 vertices" in out and "5856 simplices" in out
    assert "boundary        0 faces" in out  # spot's seams are merged: a closed surface


def test_info_on_tets(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["info", str(DATA / "octopus-low.mesh")]) == 0
    out = capsys.readouterr().out
    assert "n = 3 simplices in R^3" in out and "452 vertices" in out and "1140 simplices" in out


def test_info_missing_file(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    assert main(["info", str(tmp_path / "nope.off")]) == 2
    assert "mesh file not found" in capsys.readouterr().err


def test_load_mesh_formats(tmp_path: Path) -> None:
    verts, tets = load_mesh(DATA / "bunny.mesh", dtype=torch.float32)
    assert verts.dtype == torch.float32 and tets.shape == (34055, 4)
    verts, faces = load_mesh(sample_mesh_path())
    assert verts.shape == (2930, 3) and faces.shape == (5856, 3)
    quads = tmp_path / "quad.vtk"
    import meshio

    meshio.write(
        quads, meshio.Mesh([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], [("quad", [[0, 1, 2, 3]])])
    )
    with pytest.raises(ValueError, match=r"holds no simplex cells \(found \['quad'\]\)"):
        load_mesh(quads)
