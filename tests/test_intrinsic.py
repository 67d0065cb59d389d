"""The intrinsic kernel (edge lengths only) equals the extrinsic one on embedded meshes."""

from __future__ import annotations

import math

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


def test_a_flat_tetrahedron_on_a_thin_triangle_gets_zero_weights(backend: str) -> None:
    # four points in the plane z = 0, the first three nearly collinear: the rounding of the
    # squared lengths, amplified by the thin triangle, passed for a height (weights up to 6e6)
    verts = torch.tensor(
        [[1.041, -1.075, 0.0], [-0.178, 0.668, 0.0], [-0.3, 1.119, 0.0], [0.761, -1.577, 0.0]],
        dtype=torch.float64,
    )
    verts = torch.cat([verts, torch.tensor([[0.0, 0.0, 1.0]], dtype=torch.float64)])
    tets = torch.tensor([[0, 1, 2, 3], [0, 1, 2, 4]])
    sq = tc.squared_edge_lengths(verts, tets)
    _, w_flat = tc.cotan_weights_intrinsic(sq[:1], tets[:1])
    assert bool((w_flat == 0).all())
    volumes = tc.SimplexMesh(tets).simplex_volumes_intrinsic(sq)
    assert volumes[0] == 0 and volumes[1] > 0
    L = dense(tc.cotan_laplacian(verts, tets))
    Li = dense(tc.cotan_laplacian_intrinsic(sq, tets))
    assert abs(L - Li).max() <= 1e-9 * abs(L).max()


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
@pytest.mark.parametrize(("n", "m"), [(2, 2), (2, 3), (3, 3), (3, 4), (4, 4)])
def test_flat_simplices_get_zero_intrinsic_weights(
    n: int, m: int, dtype: torch.dtype, backend: str
) -> None:
    """Simplices in an (n-1)-plane, on a half-integer grid and random, some rotated: every one
    degenerate by its lengths too (1.8% of the tets and 2.3% of the 4-simplices were not)."""
    gen = torch.Generator().manual_seed(10 * n + m)
    count = 400
    grid = torch.randint(-3, 4, (count // 2, n + 1, n - 1), generator=gen) * 0.5
    rand = torch.randn(count // 2, n + 1, n - 1, generator=gen, dtype=torch.float64)
    flat = torch.cat([grid.double(), rand])
    X = torch.cat([flat, flat.new_zeros(count, n + 1, m - n + 1)], -1)
    Q, _ = torch.linalg.qr(torch.randn(count, m, m, generator=gen, dtype=torch.float64))
    X = torch.where(torch.arange(count)[:, None, None] % 3 == 0, X @ Q, X)
    verts = X.reshape(-1, m).to(dtype)
    simplices = torch.arange(count * (n + 1)).reshape(count, n + 1)
    flat_ones = tc.simplex_volumes(verts, simplices) == 0
    assert int(flat_ones.sum()) >= count - 2  # (float32 rounding of a rotation may lift one)
    verts = verts.reshape(count, n + 1, m)[flat_ones].reshape(-1, m)
    simplices = simplices[: int(flat_ones.sum())]
    mesh = tc.SimplexMesh(simplices)
    sq = mesh.squared_edge_lengths(verts)
    assert bool((mesh.simplex_volumes_intrinsic(sq) == 0).all())
    assert bool((mesh.cotan_weights_intrinsic(sq) == 0).all())


@pytest.mark.parametrize("n", [2, 3, 4])
def test_thin_simplices_keep_their_intrinsic_weights(n: int, backend: str) -> None:
    """Slivers whose last vertex is 1e-3 of the way out of the others' plane: valid by their
    lengths, with the extrinsic volumes and weights."""
    gen = torch.Generator().manual_seed(n)
    X = torch.randn(500, n + 1, n, generator=gen, dtype=torch.float64)
    centre = X[:, :n].mean(1, keepdim=True)
    X[:, n:] = centre + 1e-3 * (X[:, n:] - centre)
    verts = X.reshape(-1, n)
    mesh = tc.SimplexMesh(torch.arange(500 * (n + 1)).reshape(500, n + 1))
    sq = mesh.squared_edge_lengths(verts)
    vol, vol_i = mesh.simplex_volumes(verts), mesh.simplex_volumes_intrinsic(sq)
    assert bool((vol > 0).all()) and bool((vol_i > 0).all())  # none zeroed
    # (the lengths hold a sliver's height to about eps / height^2 relative)
    torch.testing.assert_close(vol_i, vol, rtol=1e-2, atol=0.0)
    w, w_i = mesh.cotan_weights(verts), mesh.cotan_weights_intrinsic(sq)
    torch.testing.assert_close(w_i, w, rtol=1e-2, atol=1e-6 * float(w.abs().max()))


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_both_backends_judge_near_flat_tetrahedra_alike(dtype: torch.dtype) -> None:
    """Flat tets on thin triangles and nearly flat ones: the same simplices are degenerate by
    their lengths on both backends (the torch twin once used |y| in its back substitution and
    disagreed on 72 of 20,000 float32 tets)."""
    gen = torch.Generator().manual_seed(3)
    P = torch.randn(3000, 4, 3, generator=gen, dtype=torch.float64)
    kind = torch.arange(3000) % 3
    P[kind == 0, :, 2] = 0.0
    stretch = torch.rand(3000, generator=gen, dtype=torch.float64)[:, None] * 1.5 + 0.5
    wobble = 10.0 ** (-4 + 3 * torch.rand(3000, 1, generator=gen, dtype=torch.float64))
    thin = (
        P[:, 0, :2]
        + stretch * (P[:, 1, :2] - P[:, 0, :2])
        + wobble * torch.randn(3000, 2, generator=gen, dtype=torch.float64)
    )
    P[kind == 0, 2, :2] = thin[kind == 0]
    P[kind == 1, :, 2] *= 10.0 ** (-5 + 4 * torch.rand(1000, 1, generator=gen, dtype=torch.float64))
    mesh = tc.SimplexMesh(torch.arange(12000).reshape(3000, 4))
    sq = mesh.squared_edge_lengths(P.reshape(-1, 3).to(dtype))
    zero = {}
    for backend in ("numba", "torch"):
        with tc.use_backend(backend):
            zero[backend] = mesh.simplex_volumes_intrinsic(sq) == 0
    assert torch.equal(zero["numba"], zero["torch"])
    assert bool(zero["numba"][kind == 0].all())  # every flat one


def test_float32_tetrahedra_on_thin_bases_keep_their_weights(backend: str) -> None:
    """Apex 0.3 to 1 above a triangle with a 0.01 rad angle: valid, and their float32 lengths
    say so (a bound that took the lengths' rounding as independent for each Gram entry zeroed
    8% of them, the old rule 0.65%)."""
    gen = torch.Generator().manual_seed(4)
    count, angle = 2000, 0.01
    P = torch.zeros(count, 4, 3, dtype=torch.float64)
    P[:, 1, 0] = 1.0
    r = 0.5 + torch.rand(count, generator=gen, dtype=torch.float64)
    P[:, 2, 0], P[:, 2, 1] = r * math.cos(angle), r * math.sin(angle)
    P[:, 3, :2] = 2 * torch.rand(count, 2, generator=gen, dtype=torch.float64) - 1
    P[:, 3, 2] = 0.3 + 0.7 * torch.rand(count, generator=gen, dtype=torch.float64)
    Q, _ = torch.linalg.qr(torch.randn(count, 3, 3, generator=gen, dtype=torch.float64))
    mesh = tc.SimplexMesh(torch.arange(4 * count).reshape(count, 4))
    sq = mesh.squared_edge_lengths((P @ Q).reshape(-1, 3).float())
    assert int((mesh.simplex_volumes_intrinsic(sq) == 0).sum()) <= count // 200
