"""Degenerate and empty input: zero weight and mass, never NaN or Inf, forward or backward."""

from __future__ import annotations

import pytest
import torch
from conftest import dense, kuhn_mesh

import torchcotan as tc


def _all_outputs_finite(verts: torch.Tensor, simplices: torch.Tensor) -> dict[str, torch.Tensor]:
    mesh = tc.SimplexMesh(simplices, verts.shape[0])
    v = verts.clone().requires_grad_(True)
    X = torch.randn(verts.shape[0], 2, generator=torch.Generator().manual_seed(0)).to(verts.dtype)
    out = {
        "w": mesh.cotan_weights(v),
        "vol": mesh.simplex_volumes(v),
        "L": mesh.cotan_laplacian(v).values(),
        "M": mesh.mass_matrix(v, "full").values(),
        "LX": mesh.apply_laplacian(v, X),
        "E": mesh.dirichlet_energy(v, X),
    }
    loss = sum(o.sum() for o in out.values())
    (grad,) = torch.autograd.grad(loss, v)
    for name, o in {**out, "grad": grad}.items():
        assert torch.isfinite(o).all(), name
    return {**{k: o.detach() for k, o in out.items()}, "grad": grad}


@pytest.mark.parametrize("n", [1, 2, 3, 4])
def test_repeated_vertex_contributes_nothing(n: int, backend: str, dtype: torch.dtype) -> None:
    verts, simplices = kuhn_mesh(n, k=1, jitter=0.0, dtype=dtype)
    bad = simplices[:1].clone()
    bad[0, -1] = bad[0, 0]  # a repeated vertex
    out = _all_outputs_finite(verts, torch.cat([simplices, bad]))
    ref = _all_outputs_finite(verts, simplices)
    assert out["vol"][-1] == 0
    mesh = tc.SimplexMesh(torch.cat([simplices, bad]))
    assert (mesh.edges[:, 0] < mesh.edges[:, 1]).all()  # no self-loop edges
    torch.testing.assert_close(out["E"], ref["E"])
    torch.testing.assert_close(out["grad"], ref["grad"], rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("n", [2, 3])
def test_flat_simplex_has_zero_weight_and_mass(n: int, backend: str, dtype: torch.dtype) -> None:
    # a simplex whose vertices are affinely dependent (all in a hyperplane), alone
    verts = torch.zeros(n + 1, 3, dtype=dtype)
    verts[1:, 0] = torch.arange(1, n + 1, dtype=dtype)  # collinear / coplanar points
    verts[-1, 1] = 0.0
    simplices = torch.arange(n + 1)[None]
    out = _all_outputs_finite(verts, simplices)
    assert (out["w"] == 0).all() and (out["vol"] == 0).all() and (out["M"] == 0).all()
    assert (out["grad"] == 0).all()


def test_near_degenerate_is_large_but_finite(backend: str) -> None:
    verts = torch.tensor([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0.3, 0.3, 1e-9]], dtype=torch.float64)
    out = _all_outputs_finite(verts, torch.tensor([[0, 1, 2, 3]]))
    assert float(out["w"].abs().max()) > 1e6
    assert float(out["vol"][0]) > 0


@pytest.mark.parametrize("n", [1, 2, 3])
def test_empty_mesh_gives_zero_operator(n: int, backend: str) -> None:
    verts = torch.randn(5, 3, dtype=torch.float64)
    simplices = torch.zeros((0, n + 1), dtype=torch.int64)
    L = tc.cotan_laplacian(verts, simplices)
    assert L.shape == (5, 5) and (dense(L) == 0).all()
    assert (dense(tc.mass_matrix(verts, simplices, kind="full")) == 0).all()
    edges, w = tc.cotan_weights(verts, simplices)
    assert edges.shape == (0, 2) and w.shape == (0,)
    assert tc.simplex_volumes(verts, simplices).shape == (0,)
    X = torch.randn(5, 2, dtype=torch.float64)
    assert (tc.apply_laplacian(verts, simplices, X) == 0).all()
    assert float(tc.dirichlet_energy(verts, simplices, X)) == 0.0


def test_unreferenced_vertices_get_zero_rows(backend: str) -> None:
    verts, tets = kuhn_mesh(3, k=1)
    extra = torch.cat([verts, torch.randn(3, 3, dtype=verts.dtype)])
    L = dense(tc.cotan_laplacian(extra, tets))
    assert (L[-3:] == 0).all() and (L[:, -3:] == 0).all()
    M = dense(tc.mass_matrix(extra, tets))
    assert (M[-3:] == 0).all()
