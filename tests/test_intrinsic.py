"""The intrinsic kernel (edge lengths only) equals the extrinsic one on embedded meshes."""

from __future__ import annotations

import pytest
import torch
from conftest import dense, embed, kuhn_mesh, load

import torchcotan as tc


@pytest.mark.parametrize("n", [1, 2, 3, 4, 5])
def test_intrinsic_equals_extrinsic(n: int, backend: str) -> None:
    verts, simplices = kuhn_mesh(n, k=2 if n <= 4 else 1, jitter=0.2, seed=n)
    verts = embed(verts, n + 1, seed=n)
    sq = tc.squared_edge_lengths(verts, simplices)
    assert sq.shape == (simplices.shape[0], n * (n + 1) // 2)
    edges, w = tc.cotan_weights(verts, simplices)
    edges_i, w_i = tc.cotan_weights_intrinsic(sq, simplices)
    assert torch.equal(edges, edges_i)
    torch.testing.assert_close(w_i, w, rtol=1e-9, atol=1e-9 * float(w.abs().max()))
    L = dense(tc.cotan_laplacian(verts, simplices))
    Li = dense(tc.cotan_laplacian_intrinsic(sq, simplices))
    assert abs(L - Li).max() <= 1e-9 * abs(L).max()
    mesh = tc.SimplexMesh(simplices)
    torch.testing.assert_close(mesh.simplex_volumes_intrinsic(sq), mesh.simplex_volumes(verts))


def test_intrinsic_on_real_mesh_and_batched() -> None:
    verts, faces = load("spot.obj")
    mesh = tc.SimplexMesh(faces)
    sq = mesh.squared_edge_lengths(torch.stack([verts, 2 * verts]))
    w = mesh.cotan_weights_intrinsic(sq)
    torch.testing.assert_close(w[0], mesh.cotan_weights(verts), rtol=1e-9, atol=1e-9)
    torch.testing.assert_close(w[1], w[0])  # 2D weights are scale invariant


def test_edge_order_is_lexicographic() -> None:
    assert tc.simplex_edge_order(3).tolist() == [[0, 1], [0, 2], [0, 3], [1, 2], [1, 3], [2, 3]]
    with pytest.raises(ValueError, match=r"n must be an integer >= 1, got 0"):
        tc.simplex_edge_order(0)
