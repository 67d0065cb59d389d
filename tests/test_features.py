"""Spectral features of mesh files: layout, values, cache reuse, worker processes."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch
from conftest import DATA, load

from torchcotan.features import features_to_files, mesh_features, mesh_files
from torchcotan.render import surface


def test_mesh_features_values() -> None:
    verts, tets = load("octopus-low.mesh")
    f = mesh_features(verts, tets, k=20, hks=6, wks=5)
    ev, phi, M = f["evals"], f["evecs"], f["mass"]
    # the eigenpairs solve L phi = lambda M phi
    from torchcotan import cotan_laplacian

    L = cotan_laplacian(verts, tets).to_dense().numpy()
    np.testing.assert_allclose(L @ phi, M[:, None] * phi * ev[None, :], atol=1e-8 * ev.max())
    t = f["hks_times"]
    np.testing.assert_allclose(
        [t[0], t[-1]], [4 * math.log(10) / ev[-1], 4 * math.log(10) / ev[1]], rtol=1e-12
    )
    # scale invariant HKS: total mass * sum_k e^{-l t} phi^2 / sum_k e^{-l t}, by hand
    decay = np.exp(-ev[:, None] * t[None, :])
    np.testing.assert_allclose(f["hks"], M.sum() * (phi**2 @ decay) / decay.sum(0), rtol=1e-10)
    assert math.isclose(float(f["wks_sigma"]), 7 * (np.log(ev[-1]) - np.log(ev[1])) / 5)
    # the M-weighted mean of the scale-invariant WKS over the mesh is 1 at every energy
    np.testing.assert_allclose(M @ f["wks"] / M.sum(), np.ones(5), rtol=1e-8)


def test_features_scale_invariant() -> None:
    verts, faces = load("3holes.off")
    a = mesh_features(verts, faces, k=16, hks=4, wks=4)
    b = mesh_features(verts * 3.0, faces, k=16, hks=4, wks=4)
    np.testing.assert_allclose(a["hks"], b["hks"], rtol=1e-8)
    np.testing.assert_allclose(a["wks"], b["wks"], rtol=1e-8)
    raw = mesh_features(verts * 3.0, faces, k=16, hks=4, wks=0, scale_invariant=False)
    assert "wks" not in raw and not np.allclose(raw["hks"], a["hks"])


def test_k_above_the_referenced_vertices_is_refused() -> None:
    # a tetrahedron's surface and one vertex no face uses
    verts = torch.tensor(
        [[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1], [5, 5, 5]], dtype=torch.float64
    )
    faces = torch.tensor([[0, 1, 2], [0, 3, 1], [0, 2, 3], [1, 3, 2]])
    referenced = torch.unique(faces).numel()
    for k in (referenced + 1, 128):
        with pytest.raises(
            ValueError,
            match=rf"k = {k} is more than the {referenced} vertices the mesh's simplices use",
        ):
            mesh_features(verts, faces, k=k, hks=2, wks=2)
    f = mesh_features(verts, faces, k=referenced, hks=2, wks=2)
    assert f["evals"].shape == (referenced,)


def test_operators_stage_is_shown_before_it_runs(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    import torchcotan.features as features

    seen: list[str] = []
    real = features.mesh_operators

    def spy(*args: Any, **kwargs: Any) -> Any:
        seen.append(capsys.readouterr().err)  # what the bar showed when the stage began
        return real(*args, **kwargs)

    monkeypatch.setattr(features, "mesh_operators", spy)
    paths = mesh_files(DATA / "octopus-low.mesh")
    [result] = features_to_files(paths, tmp_path / "out", k=8, hks=2, wks=2, progress=True)
    assert result.error is None and len(seen) == 1
    assert "octopus-low.mesh: operators" in seen[0].rsplit("\r", 1)[-1]


def test_cache_is_reused(tmp_path: Path) -> None:
    paths = mesh_files(DATA / "octopus-low.mesh")
    cache = tmp_path / "cache"
    first = features_to_files(
        paths, tmp_path / "a", k=12, hks=3, wks=3, cache_dir=cache, progress=False
    )
    files = sorted(cache.iterdir())
    assert len(files) == 1 and first[0].error is None
    stamp = files[0].stat().st_mtime_ns
    features_to_files(paths, tmp_path / "b", k=12, hks=3, wks=3, cache_dir=cache, progress=False)
    assert sorted(cache.iterdir()) == files and files[0].stat().st_mtime_ns == stamp
    with (
        np.load(tmp_path / "a" / "octopus-low.npz") as za,
        np.load(tmp_path / "b" / "octopus-low.npz") as zb,
    ):
        np.testing.assert_array_equal(za["evecs"], zb["evecs"])


def test_duplicate_stems_are_refused(tmp_path: Path) -> None:
    a = tmp_path / "x.off"
    b = tmp_path / "x.obj"
    a.write_bytes((DATA / "3holes.off").read_bytes())
    b.write_bytes((DATA / "spot.obj").read_bytes())
    with pytest.raises(ValueError, match=r"distinct names.*\['x'\]"):
        features_to_files([a, b], tmp_path / "out")


def test_boundary_surface_is_closed_and_outward() -> None:
    verts, tets = load("octopus-low.mesh")
    faces = surface(verts, tets)
    v = verts.numpy()
    a, b, c = (v[faces[:, i]] for i in range(3))
    # divergence theorem: the oriented boundary encloses the tets' volume (positive: outward)
    enclosed = np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6
    from torchcotan import simplex_volumes

    assert math.isclose(enclosed, float(simplex_volumes(verts, tets).sum()), rel_tol=1e-10)
    cut = surface(verts, tets, cut="z:0.5")
    assert len(cut) > 0 and not np.array_equal(np.sort(cut, 1), np.sort(faces, 1))
