"""Hand-written backward passes against gradcheck (float64) and against torch.autograd."""

from __future__ import annotations

import pytest
import torch
from conftest import autograd_edge_weights, autograd_volumes, embed, kuhn_mesh, random_simplices

import torchcotan as tc

CASES = [(1, 1), (1, 3), (2, 2), (2, 3), (3, 3), (3, 4), (4, 4), (4, 5)]


def _small(n: int, m: int, seed: int) -> tuple[torch.Tensor, torch.Tensor]:
    if n == m:
        return kuhn_mesh(n, k=1 if n >= 3 else 2, jitter=0.2, seed=seed)
    return random_simplices(n, m, num=4, seed=seed)


@pytest.mark.parametrize(("n", "m"), CASES)
@pytest.mark.parametrize("seed", [0, 1])
def test_gradcheck_weights_volumes_and_matrices(n: int, m: int, seed: int, backend: str) -> None:
    verts, simplices = _small(n, m, seed)
    verts = verts + 0.05 * torch.randn(
        verts.shape, generator=torch.Generator().manual_seed(seed), dtype=verts.dtype
    )
    mesh = tc.SimplexMesh(simplices, verts.shape[0])
    v = verts.clone().requires_grad_(True)
    assert torch.autograd.gradcheck(mesh.cotan_weights, (v,))
    assert torch.autograd.gradcheck(mesh.simplex_volumes, (v,))
    assert torch.autograd.gradcheck(lambda x: mesh.cotan_laplacian(x).values(), (v,))
    for kind in ("lumped", "full"):
        assert torch.autograd.gradcheck(lambda x, k=kind: mesh.mass_matrix(x, k).values(), (v,))


@pytest.mark.parametrize(("n", "m"), CASES)
def test_gradcheck_energy_and_apply(n: int, m: int, backend: str) -> None:
    verts, simplices = _small(n, m, 3)
    mesh = tc.SimplexMesh(simplices, verts.shape[0])
    v = verts.clone().requires_grad_(True)
    X = torch.randn(verts.shape[0], 2, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(mesh.apply_laplacian, (v, X))
    assert torch.autograd.gradcheck(mesh.dirichlet_energy, (v, X))


@pytest.mark.parametrize(("n", "m"), CASES)
def test_gradients_match_plain_autograd(n: int, m: int, backend: str) -> None:
    verts, simplices = _small(n, m, 5)
    mesh = tc.SimplexMesh(simplices, verts.shape[0])
    g = torch.Generator().manual_seed(n * 10 + m)
    wbar = torch.randn(mesh.num_edges, generator=g, dtype=torch.float64)
    volbar = torch.randn(simplices.shape[0], generator=g, dtype=torch.float64)

    v1 = verts.clone().requires_grad_(True)
    ((mesh.cotan_weights(v1) * wbar).sum() + (mesh.simplex_volumes(v1) * volbar).sum()).backward()
    v2 = verts.clone().requires_grad_(True)
    w_ref = autograd_edge_weights(v2, simplices, mesh)
    ((w_ref * wbar).sum() + (autograd_volumes(v2, simplices) * volbar).sum()).backward()
    torch.testing.assert_close(mesh.cotan_weights(verts), w_ref.detach())
    torch.testing.assert_close(v1.grad, v2.grad)


def test_batched_gradients(backend: str) -> None:
    verts, tets = kuhn_mesh(3, k=1, jitter=0.2, seed=2)
    batch = torch.stack([verts, embed(verts, 3, seed=4)]).requires_grad_(True)
    mesh = tc.SimplexMesh(tets)
    assert torch.autograd.gradcheck(mesh.cotan_weights, (batch,))
    X = torch.randn(2, verts.shape[0], 3, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(mesh.dirichlet_energy, (batch, X))
    Xshared = torch.randn(1, verts.shape[0], 3, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(mesh.apply_laplacian, (batch, Xshared))


@pytest.mark.parametrize("n", [1, 2, 3, 4])
def test_gradcheck_intrinsic(n: int, backend: str) -> None:
    verts, simplices = kuhn_mesh(n, k=1, jitter=0.2, seed=n)
    mesh = tc.SimplexMesh(simplices, verts.shape[0])
    sq = mesh.squared_edge_lengths(verts).clone().requires_grad_(True)
    assert torch.autograd.gradcheck(mesh.cotan_weights_intrinsic, (sq,))
    assert torch.autograd.gradcheck(mesh.simplex_volumes_intrinsic, (sq,))
    # chained through the lengths, the gradient w.r.t. verts is the extrinsic one
    v1 = verts.clone().requires_grad_(True)
    mesh.cotan_weights_intrinsic(mesh.squared_edge_lengths(v1)).sum().backward()
    v2 = verts.clone().requires_grad_(True)
    mesh.cotan_weights(v2).sum().backward()
    torch.testing.assert_close(v1.grad, v2.grad)


def test_apply_laplacian_backward_never_densifies() -> None:
    # 164k vertices: a dense V x V gradient would need 215 GB, so this only passes if it stays sparse
    import trimesh

    sphere = trimesh.creation.icosphere(subdivisions=7)
    verts = torch.tensor(sphere.vertices, requires_grad=True)
    faces = torch.from_numpy(sphere.faces.astype("int64"))
    X = torch.randn(verts.shape[0], 4, dtype=torch.float64, requires_grad=True)
    Y = tc.apply_laplacian(verts, faces, X)
    (Y * Y).sum().backward()
    assert verts.grad is not None and X.grad is not None
    assert torch.isfinite(verts.grad).all() and torch.isfinite(X.grad).all()
    e = tc.dirichlet_energy(verts, faces, X)
    (gv,) = torch.autograd.grad(e, verts)
    assert torch.isfinite(gv).all()
