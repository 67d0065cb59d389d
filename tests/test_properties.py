"""The properties MATH.md lists, in every dimension."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from conftest import dense, embed, kuhn_mesh, load, random_simplices
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial import Delaunay

import torchcotan as tc

DIMS = [1, 2, 3, 4, 5]


def _mesh(n: int, seed: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
    return kuhn_mesh(n, k=3 if n <= 3 else 2, jitter=0.2, seed=seed)


@pytest.mark.parametrize("n", DIMS)
def test_symmetric_zero_row_sums_psd(n: int, backend: str) -> None:
    verts, simplices = _mesh(n)
    L = dense(tc.cotan_laplacian(verts, simplices))
    scale = np.abs(L).max()
    np.testing.assert_allclose(L, L.T, atol=1e-14 * scale)
    np.testing.assert_allclose(L.sum(1), 0.0, atol=1e-12 * scale)
    eig = np.linalg.eigvalsh(L)
    assert eig.min() >= -1e-12 * scale
    # one connected component: exactly one zero eigenvalue
    assert (eig < 1e-9 * scale).sum() == 1


@pytest.mark.parametrize("n", DIMS)
def test_linear_precision(n: int, backend: str) -> None:
    verts, simplices = _mesh(n, seed=1)
    mesh = tc.SimplexMesh(simplices)
    rng = np.random.default_rng(n)
    x = verts @ torch.tensor(rng.normal(size=(n, 2))) + torch.tensor(rng.normal(size=2))
    y = mesh.apply_laplacian(verts, x)
    interior = ~mesh.boundary_vertices
    assert interior.any()
    assert float(y[interior].abs().max()) <= 1e-12 * float(y.abs().max() + 1)
    # and it fails at the boundary: the test can tell the difference
    assert float(y[~interior].abs().max()) > 1e-6


def test_delaunay_weights_positive_and_flip_negative() -> None:
    rng = np.random.default_rng(0)
    pts = rng.uniform(size=(200, 2))
    tri = Delaunay(pts)
    verts, faces = torch.tensor(pts), torch.from_numpy(tri.simplices.astype(np.int64))
    _, w = tc.cotan_weights(verts, faces)
    mesh = tc.SimplexMesh(faces)
    interior_edge = ~(mesh.boundary_vertices[mesh.edges].all(1))
    assert float(w[interior_edge].min()) >= -1e-12
    # a non-Delaunay quad: the diagonal opposite two obtuse angles gets a negative weight
    quad = torch.tensor([[0.0, 0.0], [1.0, -0.2], [2.0, 0.0], [1.0, 0.2]], dtype=torch.float64)
    edges, wq = tc.cotan_weights(quad, torch.tensor([[0, 1, 2], [0, 2, 3]]))
    diag = edges.tolist().index([0, 2])
    assert float(wq[diag]) < 0
    _, flipped = tc.cotan_weights(quad, torch.tensor([[0, 1, 3], [1, 2, 3]]))  # the Delaunay one
    assert float(flipped.min()) > 0


@pytest.mark.parametrize("n", [1, 2, 3, 4])
def test_rigid_motion_invariance(n: int) -> None:
    verts, simplices = _mesh(n)
    verts = embed(verts, n + 1, seed=2)
    moved = embed(verts, n + 1, seed=5)  # another isometry of R^{n+1}
    a = dense(tc.cotan_laplacian(verts, simplices))
    b = dense(tc.cotan_laplacian(moved, simplices))
    np.testing.assert_allclose(a, b, atol=1e-12 * np.abs(a).max())
    # scaling by s multiplies weights by s^(n-2)
    c = dense(tc.cotan_laplacian(3.0 * verts, simplices))
    np.testing.assert_allclose(c, 3.0 ** (n - 2) * a, atol=1e-12 * np.abs(c).max())


@pytest.mark.parametrize("n", [1, 2, 3, 4])
def test_permutation_equivariance(n: int) -> None:
    verts, simplices = _mesh(n)
    V = verts.shape[0]
    g = torch.Generator().manual_seed(n)
    perm = torch.randperm(V, generator=g)
    inv = torch.empty_like(perm)
    inv[perm] = torch.arange(V)
    # relabel vertices, reorder simplices, and rotate each simplex's local vertex order
    s2 = inv[simplices][torch.randperm(simplices.shape[0], generator=g)]
    s2 = s2.roll(1, dims=1)
    L = dense(tc.cotan_laplacian(verts, simplices))
    L2 = dense(tc.cotan_laplacian(verts[perm], s2))
    np.testing.assert_allclose(L2, L[perm][:, perm], atol=1e-12 * np.abs(L).max())


@pytest.mark.parametrize("n", [1, 2, 3])
def test_batched_equals_looped(n: int, backend: str) -> None:
    verts, simplices = _mesh(n)
    batch = torch.stack([verts, 1.5 * verts, embed(verts, n, seed=3)])
    mesh = tc.SimplexMesh(simplices)
    Lb = mesh.cotan_laplacian(batch)
    Mb = mesh.mass_matrix(batch, kind="full")
    assert Lb.shape == (3, verts.shape[0], verts.shape[0])
    for b in range(3):
        np.testing.assert_allclose(dense(Lb)[b], dense(mesh.cotan_laplacian(batch[b])), atol=1e-13)
        np.testing.assert_allclose(
            dense(Mb)[b], dense(mesh.mass_matrix(batch[b], "full")), atol=1e-15
        )
    X = torch.randn(3, verts.shape[0], 2, dtype=torch.float64)
    Y = mesh.apply_laplacian(batch, X)
    e = mesh.dirichlet_energy(batch, X)
    for b in range(3):
        torch.testing.assert_close(Y[b], mesh.apply_laplacian(batch[b], X[b]))
        torch.testing.assert_close(e[b], mesh.dirichlet_energy(batch[b], X[b]))


def test_volume_gradient_is_mean_curvature_normal_on_spot(backend: str) -> None:
    verts, faces = load("spot.obj")
    v = verts.clone().requires_grad_(True)
    (grad,) = torch.autograd.grad(tc.simplex_volumes(v, faces).sum(), v)
    LV = tc.apply_laplacian(verts, faces, verts)
    torch.testing.assert_close(grad, LV, atol=1e-12, rtol=0)
    # it is the mean-curvature normal: on a closed surface it points inwards-ish, and
    # sum_i (L V)_i . v_i = 2 * area (Euler's homogeneity: area is quadratic in the positions)
    area = tc.simplex_volumes(verts, faces).sum()
    torch.testing.assert_close((LV * verts).sum(), 2 * area)


@pytest.mark.parametrize("n", [1, 2, 3, 4])
def test_volume_gradient_vanishes_inside_flat_mesh(n: int, backend: str) -> None:
    verts, simplices = _mesh(n, seed=4)
    v = verts.clone().requires_grad_(True)
    (grad,) = torch.autograd.grad(tc.simplex_volumes(v, simplices).sum(), v)
    mesh = tc.SimplexMesh(simplices)
    interior = ~mesh.boundary_vertices
    assert float(grad[interior].abs().max()) <= 1e-12
    torch.testing.assert_close(grad, mesh.apply_laplacian(verts, verts), atol=1e-12, rtol=0)


def test_volume_gradient_on_tets_embedded(backend: str) -> None:
    verts, simplices = random_simplices(3, 5, num=10, seed=7)
    v = verts.clone().requires_grad_(True)
    (grad,) = torch.autograd.grad(tc.simplex_volumes(v, simplices).sum(), v)
    torch.testing.assert_close(
        grad, tc.apply_laplacian(verts, simplices, verts), atol=1e-12, rtol=0
    )


def test_mass_matrices_integrate_constants_and_agree() -> None:
    verts, tets = load("octopus-low.mesh")
    total = tc.simplex_volumes(verts, tets).sum()
    for kind in ("lumped", "full"):
        M = tc.mass_matrix(verts, tets, kind=kind)
        torch.testing.assert_close(dense(M).sum(), float(total))
    Ml, Mf = dense(tc.mass_matrix(verts, tets)), dense(tc.mass_matrix(verts, tets, kind="full"))
    np.testing.assert_allclose(Ml.diagonal(), Mf.sum(1), rtol=1e-12)  # lumping = row sums
    assert np.linalg.eigvalsh(Mf).min() > 0


@settings(max_examples=25, deadline=None)
@given(n=st.integers(1, 4), extra=st.integers(0, 2), seed=st.integers(0, 10_000))
def test_identity_and_row_sums_on_random_meshes(n: int, extra: int, seed: int) -> None:
    verts, simplices = random_simplices(n, n + extra, num=5, seed=seed)
    mesh = tc.SimplexMesh(simplices, verts.shape[0])
    v = verts.clone().requires_grad_(True)
    (grad,) = torch.autograd.grad(mesh.simplex_volumes(v).sum(), v)
    LV = mesh.apply_laplacian(verts, verts)
    scale = float(LV.abs().max()) + 1e-300
    assert float((grad - LV).abs().max()) <= 1e-9 * scale
    L = dense(mesh.cotan_laplacian(verts))
    assert np.abs(L.sum(1)).max() <= 1e-9 * np.abs(L).max()
    assert np.linalg.eigvalsh(L).min() >= -1e-9 * np.abs(L).max()
