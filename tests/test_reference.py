"""L against independent references: the note's dihedral formula simplex by simplex, libigl, scikit-fem."""

from __future__ import annotations

import igl
import mpmath
import numpy as np
import pytest
import scipy.sparse as sp
import torch
from conftest import (
    SURFACES,
    dense,
    embed,
    kuhn_mesh,
    load,
    naive_laplacian,
    random_simplices,
)

import torchcotan as tc


def rel_err(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.abs(a - b).max() / np.abs(b).max())


@pytest.mark.parametrize("n", [1, 2, 3, 4, 5, 6])
def test_matches_dihedral_formula_flat(n: int, backend: str) -> None:
    verts, simplices = kuhn_mesh(n, k=2 if n <= 4 else 1, jitter=0.15, seed=n)
    L = tc.cotan_laplacian(verts, simplices)
    assert rel_err(dense(L), naive_laplacian(verts, simplices)) <= 1e-10


@pytest.mark.parametrize(("n", "m"), [(1, 2), (1, 3), (2, 3), (2, 5), (3, 4), (4, 6)])
def test_matches_dihedral_formula_random(n: int, m: int, backend: str) -> None:
    verts, simplices = random_simplices(n, m, num=8, seed=10 * n + m)
    L = tc.cotan_laplacian(verts, simplices)
    assert rel_err(dense(L), naive_laplacian(verts, simplices)) <= 1e-10


@pytest.mark.parametrize(("n", "extra"), [(1, 2), (2, 1), (3, 2), (4, 1), (5, 2), (6, 1)])
def test_matches_dihedral_formula_embedded(n: int, extra: int, backend: str) -> None:
    verts, simplices = kuhn_mesh(n, k=2 if n <= 4 else 1, jitter=0.15, seed=n)
    verts = embed(verts, n + extra, seed=n)
    L = tc.cotan_laplacian(verts, simplices)
    assert rel_err(dense(L), naive_laplacian(verts, simplices)) <= 1e-10


@pytest.mark.parametrize("n", [2, 3, 4])
def test_isometric_embedding_gives_same_operator(n: int) -> None:
    verts, simplices = kuhn_mesh(n, jitter=0.2, seed=3)
    flat = dense(tc.cotan_laplacian(verts, simplices))
    lifted = dense(tc.cotan_laplacian(embed(verts, n + 3), simplices))
    assert rel_err(lifted, flat) <= 1e-12


@pytest.mark.parametrize("name", SURFACES)
def test_matches_libigl_surfaces(name: str, backend: str) -> None:
    verts, faces = load(name)
    L = tc.cotan_laplacian(verts, faces)
    ref = -igl.cotmatrix(verts.numpy(), faces.numpy())  # libigl returns -L
    diff = sp.csr_matrix(L.to_dense().numpy() if verts.shape[0] < 4000 else _to_scipy(L)) - ref
    assert abs(diff).max() / abs(ref).max() <= 1e-10


# bunny.mesh holds slivers (relative volume 1e-6) on which libigl's dihedral-angle formula loses
# about six digits; test_sliver_weights_match_exact_arithmetic shows torchcotan keeps them.
@pytest.mark.parametrize(("name", "tol"), [("octopus-low.mesh", 1e-10), ("bunny.mesh", 1e-5)])
def test_matches_libigl_tets(name: str, tol: float, backend: str) -> None:
    verts, tets = load(name)
    L = _to_scipy(tc.cotan_laplacian(verts, tets))
    ref = -igl.cotmatrix(verts.numpy(), tets.numpy())
    assert abs(L - ref).max() / abs(ref).max() <= tol


def _exact_pair_weights(points: list[list[float]]) -> dict[tuple[int, int], mpmath.mpf]:
    """K = V G^{-1} in 40-digit arithmetic for one simplex; the weights are -K off the diagonal."""
    n = len(points) - 1
    P = [[mpmath.mpf(x) for x in p] for p in points]
    E = mpmath.matrix([[P[a + 1][c] - P[0][c] for c in range(len(P[0]))] for a in range(n)])
    G = E * E.T
    K = mpmath.sqrt(mpmath.det(G)) / mpmath.factorial(n) * G**-1
    w = {}
    for a in range(n + 1):
        for b in range(a + 1, n + 1):
            if a == 0:
                w[(a, b)] = sum(K[r, b - 1] for r in range(n))
            else:
                w[(a, b)] = -K[a - 1, b - 1]
    return w


def test_sliver_weights_match_exact_arithmetic(backend: str) -> None:
    verts, tets = load("bunny.mesh")
    p = verts[tets]
    e = p[:, 1:] - p[:, :1]
    quality = 6 * tc.simplex_volumes(verts, tets) / e.norm(dim=-1).prod(-1)
    worst = tets[quality.argsort()[:8]]
    assert float(quality.min()) < 1e-5  # these really are slivers
    _, local = torch.unique(worst, return_inverse=True)
    sub_verts = verts[torch.unique(worst)]
    edges, w = tc.cotan_weights(sub_verts, local)
    with mpmath.workdps(40):
        exact: dict[tuple[int, int], mpmath.mpf] = {}
        for simplex in local.tolist():
            for (a, b), wab in _exact_pair_weights(sub_verts[simplex].tolist()).items():
                key = (min(simplex[a], simplex[b]), max(simplex[a], simplex[b]))
                exact[key] = exact.get(key, 0) + wab
        ref = np.array([float(exact[tuple(e)]) for e in edges.tolist()])
    assert np.abs(w.numpy() - ref).max() / np.abs(ref).max() <= 1e-9


def test_matches_libigl_mass() -> None:
    verts, faces = load("spot.obj")
    M = _to_scipy(tc.mass_matrix(verts, faces, kind="lumped"))
    ref = igl.massmatrix(verts.numpy(), faces.numpy(), igl.MASSMATRIX_TYPE_BARYCENTRIC)
    assert abs(M - ref).max() / abs(ref).max() <= 1e-12
    Mf = _to_scipy(tc.mass_matrix(verts, faces, kind="full"))
    ref_full = igl.massmatrix(verts.numpy(), faces.numpy(), igl.MASSMATRIX_TYPE_FULL)
    assert abs(Mf - ref_full).max() / abs(ref_full).max() <= 1e-12


def _to_scipy(A: torch.Tensor) -> sp.csr_matrix:
    A = A.coalesce()
    i, j = A.indices().numpy()
    return sp.csr_matrix((A.values().detach().double().numpy(), (i, j)), shape=A.shape)


def _skfem(verts: np.ndarray, cells: np.ndarray) -> tuple[sp.csr_matrix, sp.csr_matrix]:
    import skfem
    from skfem.models.poisson import laplace, mass

    mesh_type = {1: skfem.MeshLine, 2: skfem.MeshTri, 3: skfem.MeshTet}[cells.shape[1] - 1]
    element = {1: skfem.ElementLineP1, 2: skfem.ElementTriP1, 3: skfem.ElementTetP1}[
        cells.shape[1] - 1
    ]()
    mesh = mesh_type(np.ascontiguousarray(verts.T), np.ascontiguousarray(cells.T))
    basis = skfem.Basis(mesh, element)
    # scikit-fem renumbers nothing for P1: its dofs are the mesh vertices
    return laplace.assemble(basis).tocsr(), mass.assemble(basis).tocsr()


@pytest.mark.parametrize("n", [1, 2, 3])
def test_matches_scikit_fem(n: int, backend: str) -> None:
    verts, cells = kuhn_mesh(n, k=4, jitter=0.2, seed=n)
    K, M = _skfem(verts.numpy(), cells.numpy())
    L = _to_scipy(tc.cotan_laplacian(verts, cells))
    assert abs(L - K).max() / abs(K).max() <= 1e-10
    Mf = _to_scipy(tc.mass_matrix(verts, cells, kind="full"))
    assert abs(Mf - M).max() / abs(M).max() <= 1e-10


def test_matches_scikit_fem_real_tets() -> None:
    verts, tets = load("octopus-low.mesh")
    K, M = _skfem(verts.numpy(), tets.numpy())
    assert abs(_to_scipy(tc.cotan_laplacian(verts, tets)) - K).max() / abs(K).max() <= 1e-10
    Mf = _to_scipy(tc.mass_matrix(verts, tets, kind="full"))
    assert abs(Mf - M).max() / abs(M).max() <= 1e-10
