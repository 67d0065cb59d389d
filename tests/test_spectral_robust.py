"""laplacian_eigs on damaged input: shifts escalate, results are checked and refined, failures
name the vertices; every SHREC07 mesh as given."""

from __future__ import annotations

import os
import warnings
from pathlib import Path

import numpy as np
import pytest
import scipy.linalg
import torch
import trimesh
from conftest import load
from test_robust import CORRUPTIONS, _corrupt

import torchcotan as tc
from torchcotan.io import MeshFileWarning, load_mesh
from torchcotan.linalg import eigsh
from torchcotan.linalg.cholesky import NotPositiveDefiniteError

SHREC07 = Path(
    os.environ.get(
        "TORCHCOTAN_SHREC07", Path(__file__).resolve().parent.parent.parent / "shared/data/shrec07"
    )
)


def _check(verts: torch.Tensor, simplices: torch.Tensor, k: int) -> tc.Eigenpairs:
    pairs = tc.laplacian_eigs(verts, simplices, k=k)
    evals, evecs = pairs
    assert bool(torch.isfinite(evals).all()) and bool(torch.isfinite(evecs).all())
    L = tc.cotan_laplacian(verts, simplices).to_dense()
    M = tc.mass_matrix(verts, simplices).to_dense()
    used = M.diagonal() > 0
    R = (L @ evecs - (M @ evecs) * evals)[used]
    res = float((R.abs().max(0).values / (L.abs().max() * evecs.abs().max(0).values)).max())
    orth = float((evecs.T @ M @ evecs - torch.eye(k, dtype=evecs.dtype)).abs().max())
    assert res <= 1e-8 and orth <= 1e-8, (res, orth, pairs.info)
    assert pairs.info is not None
    assert pairs.info.residual <= 1e-8 and pairs.info.orthogonality <= 1e-8
    return pairs


@pytest.mark.parametrize("kind", CORRUPTIONS)
@pytest.mark.parametrize("name", ["spot.obj", "bunny.off"])
def test_corrupted_surfaces(name: str, kind: str) -> None:
    verts, faces = _corrupt(kind, *load(name), seed=4)
    _check(verts, faces, 24)


def test_needles_escalate_the_shift_and_say_so() -> None:
    verts, faces = _corrupt("needles", *load("bunny.off"), seed=4)
    verts = verts.clone()
    pick = faces[::9]  # collapse more corners: cotan weights above 1e12
    verts[pick[:, 0]] = verts[pick[:, 1]] + 1e-11 * (verts[pick[:, 0]] - verts[pick[:, 1]])
    pairs = _check(verts, faces, 24)
    assert pairs.info is not None
    assert any("not positive definite" in note for note in pairs.info.notes), pairs.info
    assert pairs.info.shift < -1e-8 * 1.0  # escalated past the first shift


def test_a_real_failure_names_the_vertices(monkeypatch: pytest.MonkeyPatch) -> None:
    verts, faces = load("bunny.off")
    verts = verts.clone()
    pick = faces[::5]
    verts[pick[:, 0]] = verts[pick[:, 1]] + 1e-14 * (verts[pick[:, 0]] - verts[pick[:, 1]])
    monkeypatch.setattr(eigsh, "DENSE_FALLBACK_LIMIT", 0)
    monkeypatch.setattr(eigsh, "SHIFTS", (1e-12,))
    with pytest.raises(NotPositiveDefiniteError, match=r"around vertices \[\d+(, \d+)*\].*robust"):
        tc.laplacian_eigs(verts, faces, k=24)


def test_corrupted_tets() -> None:
    verts, tets = load("octopus-low.mesh")
    verts = torch.cat([verts, torch.rand(3, 3, dtype=verts.dtype)])  # unreferenced
    tiny = torch.tensor([[0.0, 0, 0], [1e-4, 0, 0], [0, 1e-4, 0], [0, 0, 1e-4]], dtype=verts.dtype)
    V = verts.shape[0]
    verts = torch.cat([verts, tiny + 3.0])
    tets = torch.cat([tets, torch.tensor([[V, V + 1, V + 2, V + 3]])])  # a tiny component
    sliver = tets[0].clone()
    verts[sliver[0]] = (verts[sliver[1]] + verts[sliver[2]] + verts[sliver[3]]) / 3 + 1e-6
    pairs = _check(verts, tets, 16)
    assert (
        int((pairs.evals.abs() < 1e-6 * float(pairs.evals.max())).sum()) == 2
    )  # one per component


@pytest.mark.skipif(not SHREC07.is_dir(), reason=f"SHREC 2007 data not found at {SHREC07}")
def test_every_shrec07_mesh_as_given() -> None:
    files = sorted(SHREC07.glob("*.off"))
    assert len(files) >= 280
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", MeshFileWarning)
        for path in files:
            verts, faces = load_mesh(path)
            _check(verts, faces, 8)


def test_needles_raise_the_named_error_where_even_the_dense_solve_fails() -> None:
    # the needle mesh with the default dense fallback: LAPACK's answer was rounding too (every
    # eigenvalue 6e16, residual 9e-5) and came back as the result
    verts, faces = load("bunny.off")
    verts = verts.clone()
    pick = faces[::5]
    verts[pick[:, 0]] = verts[pick[:, 1]] + 1e-14 * (verts[pick[:, 0]] - verts[pick[:, 1]])
    with pytest.raises(NotPositiveDefiniteError, match=r"dense solve fails .*around vertices"):
        tc.laplacian_eigs(verts, faces, k=24)


def test_isolated_vertices_numbered_first_do_not_hide_the_null_space() -> None:
    # 20 unreferenced vertices before an icosphere, robust operators (L_ii = 1 there): the
    # sphere's constant vector must still be given as the null space and snapped to 0
    s = trimesh.creation.icosphere(3)
    extra = torch.rand(20, 3, dtype=torch.float64, generator=torch.Generator().manual_seed(0))
    verts = torch.cat([extra + 5.0, torch.tensor(s.vertices)])
    faces = torch.from_numpy(s.faces.astype(np.int64)) + 20
    ops = tc.compute_operators(verts, faces, k=16, robust=True)
    assert float(ops.evals[0]) == 0.0 and float(ops.evals[1]) > 1.0


@pytest.mark.parametrize("height", [1e-8, 1e-10, 1e-12])
def test_dense_solve_of_a_needle_mesh_keeps_the_small_eigenvalues(height: float) -> None:
    """A unit square and one needle triangle on its diagonal: LAPACK's generalized eigh (the
    dense path's first choice at this size) lost every small eigenvalue in the needle's
    rounding ([-2.8e8] * 3 at height 1e-12, [1.2, 1.2, 5.8] at 1e-8 with a passing residual).
    The reference: the same float64 pencil's eigenvalues in 60-digit arithmetic."""
    mpmath = pytest.importorskip("mpmath")
    verts = torch.tensor(
        [[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [0.5, 0.5, height]], dtype=torch.float64
    )
    faces = torch.tensor([[0, 1, 2], [0, 2, 3], [0, 2, 4]])
    pairs = _check(verts, faces, k=3)
    assert pairs.info is not None and pairs.info.method == "dense"
    L = tc.cotan_laplacian(verts, faces).to_dense().numpy()
    m = tc.mass_matrix(verts, faces).to_dense().numpy().diagonal()
    with mpmath.workdps(60):
        root = [1 / mpmath.sqrt(mpmath.mpf(float(x))) for x in m]
        A = mpmath.matrix(5, 5)
        for i in range(5):
            for j in range(5):
                A[i, j] = mpmath.mpf(float(L[i, j])) * root[i] * root[j]
        exact = sorted(float(x) for x in mpmath.eigsy(A, eigvals_only=True))[:3]
    # a backward-stable solve is as good as L's own rounding, eps max |L_ij| (5e11 at 1e-12)
    atol = 10 * np.finfo(float).eps * float(np.abs(L).max())
    assert abs(float(pairs.evals[0])) <= atol
    np.testing.assert_allclose(pairs.evals[1:].numpy(), exact[1:], rtol=1e-8, atol=atol)


def test_dense_solve_keeps_lapacks_path_on_ordinary_meshes() -> None:
    sphere = trimesh.creation.icosphere(2)  # 162 vertices: the dense path
    verts = torch.tensor(sphere.vertices) * torch.tensor([1.0, 2.0, 0.5], dtype=torch.float64)
    faces = torch.tensor(sphere.faces)
    pairs = _check(verts, faces, k=12)
    assert pairs.info is not None and pairs.info.method == "dense"
    assert pairs.info.shift == 0.0 and pairs.info.notes == ()  # no shift-invert needed
    L = tc.cotan_laplacian(verts, faces).to_dense().numpy()
    M = tc.mass_matrix(verts, faces).to_dense().numpy()
    want = scipy.linalg.eigh(L, M, eigvals_only=True, subset_by_index=(0, 11))
    np.testing.assert_allclose(pairs.evals[1:].numpy(), want[1:], rtol=1e-10)


def _grid_with_a_squashed_row(n: int, height: float) -> tuple[torch.Tensor, torch.Tensor]:
    """An n x n grid of the unit square whose vertex (1, 1) sits ``height`` above row 0."""
    xs = torch.linspace(0, 1, n, dtype=torch.float64)
    Y, X = torch.meshgrid(xs, xs, indexing="ij")
    verts = torch.stack([X.reshape(-1), Y.reshape(-1), torch.zeros(n * n, dtype=torch.float64)], 1)
    verts[n + 1, 1] = height
    a = (torch.arange(n - 1)[:, None] * n + torch.arange(n - 1)[None, :]).reshape(-1)
    faces = torch.cat(
        [torch.stack([a, a + 1, a + n + 1], 1), torch.stack([a, a + n + 1, a + n], 1)]
    )
    return verts, faces


def test_dense_solve_of_every_pair_of_a_needle_mesh() -> None:
    """k = n with needles: shift-inversion rounds the needles' huge eigenvalues away (its
    checks fail at every shift), and LAPACK's answer, which passes, is the last resort (this
    raised NotPositiveDefiniteError while the dense path shift-inverted only)."""
    verts, faces = _grid_with_a_squashed_row(8, 1e-5)
    L = tc.cotan_laplacian(verts, faces).to_dense().numpy()
    M = tc.mass_matrix(verts, faces).to_dense().numpy()
    pairs = _check(verts, faces, k=64)
    assert pairs.info is not None and "LAPACK's generalized eigh passes" in pairs.info.notes
    want = scipy.linalg.eigh(L, M, eigvals_only=True)
    np.testing.assert_allclose(pairs.evals[1:].numpy(), want[1:], rtol=1e-9)
    few = _check(verts, faces, k=9)  # shift-inverted: the small ones to 1e-12
    assert few.info is not None and few.info.shift < 0
    np.testing.assert_allclose(few.evals[1:].numpy(), want[1:9], rtol=1e-9)
