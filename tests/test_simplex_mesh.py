"""SimplexMesh's topology against torch.unique, its methods against the functional API, packing."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from conftest import dense, kuhn_mesh, load

import torchcotan as tc


@pytest.mark.parametrize("name", ["spot.obj", "camelhead.off", "octopus-low.mesh"])
def test_edges_match_torch_unique(name: str) -> None:
    verts, simplices = load(name)
    mesh = tc.SimplexMesh(simplices)
    order = tc.simplex_edge_order(mesh.n)
    pairs = torch.stack([simplices[:, order[:, 0]], simplices[:, order[:, 1]]], -1)
    pairs = pairs.sort(-1).values.reshape(-1, 2)
    ref, inv = torch.unique(pairs, dim=0, return_inverse=True)
    assert torch.equal(mesh.edges, ref)
    assert torch.equal(mesh.pair_edges.reshape(-1), inv)
    L = tc.cotan_laplacian(verts, simplices)
    idx = L.indices()
    key = idx[0] * mesh.num_verts + idx[1]
    assert L.is_coalesced() and bool((key[1:] > key[:-1]).all())
    assert L._nnz() == 2 * mesh.num_edges + mesh.num_verts


def test_boundary() -> None:
    verts, faces = load("camelhead.off")
    mesh = tc.SimplexMesh(faces)
    bfaces = mesh.boundary_faces
    assert bfaces.shape[1] == 2 and bfaces.shape[0] > 0
    closed = tc.SimplexMesh(load("spot.obj")[1])
    assert closed.boundary_faces.shape[0] == 0 and not closed.boundary_vertices.any()
    # a Kuhn grid's boundary vertices are those on the cube's faces
    verts, tets = kuhn_mesh(3, k=3)
    on_face = ((verts == 0) | (verts == 1)).any(1)
    assert torch.equal(tc.SimplexMesh(tets).boundary_vertices, on_face)


def test_methods_match_functional_api() -> None:
    verts, tets = load("octopus-low.mesh")
    mesh = tc.SimplexMesh(tets)
    X = torch.randn(verts.shape[0], 3, dtype=torch.float64)
    np.testing.assert_array_equal(
        dense(mesh.cotan_laplacian(verts)), dense(tc.cotan_laplacian(verts, tets))
    )
    np.testing.assert_array_equal(
        dense(mesh.mass_matrix(verts, "full")), dense(tc.mass_matrix(verts, tets, "full"))
    )
    torch.testing.assert_close(mesh.apply_laplacian(verts, X), tc.apply_laplacian(verts, tets, X))
    torch.testing.assert_close(
        mesh.apply_laplacian(verts, X), dense_matmul(mesh.cotan_laplacian(verts), X)
    )
    torch.testing.assert_close(
        mesh.dirichlet_energy(verts, X),
        0.5 * (X * dense_matmul(mesh.cotan_laplacian(verts), X)).sum(),
    )
    edges, w = tc.cotan_weights(verts, tets)
    assert torch.equal(edges, mesh.edges)
    assert torch.equal(
        mesh.laplacian_from_weights(w).values(), mesh.cotan_laplacian(verts).values()
    )
    assert "num_edges" in repr(mesh)


def dense_matmul(A: torch.Tensor, X: torch.Tensor) -> torch.Tensor:
    return A.to_dense() @ X


def test_int32_simplices_accepted() -> None:
    verts, faces = load("bunny.off")
    a = tc.cotan_laplacian(verts, faces.int())
    b = tc.cotan_laplacian(verts, faces)
    assert torch.equal(a.values(), b.values())


def test_pack_is_block_diagonal(backend: str) -> None:
    a = load("octopus-low.mesh")
    b = kuhn_mesh(3, k=2, jitter=0.1)
    packed = tc.pack([a, b])
    L = dense(tc.cotan_laplacian(packed.verts, packed.simplices))
    na = a[0].shape[0]
    np.testing.assert_array_equal(L[:na, na:], 0)
    np.testing.assert_allclose(L[:na, :na], dense(tc.cotan_laplacian(*a)), atol=1e-13)
    np.testing.assert_allclose(L[na:, na:], dense(tc.cotan_laplacian(*b)), atol=1e-13)
    assert packed.vert_to_mesh.tolist() == [0] * na + [1] * b[0].shape[0]
    parts = packed.split(packed.verts)
    assert torch.equal(parts[1], b[0]) and packed.vert_offsets.tolist() == [
        0,
        na,
        na + b[0].shape[0],
    ]
    assert (
        packed.mesh().num_edges == tc.SimplexMesh(a[1]).num_edges + tc.SimplexMesh(b[1]).num_edges
    )


def test_torch_topology_matches_numba() -> None:
    from torchcotan.kernels import torch_ops

    for name in ("spot.obj", "octopus-low.mesh"):
        _, simplices = load(name)
        bad = simplices[:1].clone()
        bad[0, 1] = bad[0, 0]  # with a repeated vertex too
        simplices = torch.cat([simplices, bad])
        mesh = tc.SimplexMesh(simplices)
        edges, pair_edge, edge_ptr = torch_ops.unique_edges(simplices, mesh.num_verts)
        assert torch.equal(edges, mesh.edges)
        assert torch.equal(pair_edge, mesh.pair_edges)
        assert torch.equal(edge_ptr, mesh.pattern.layout.edge_ptr)
        # and the CSR layout built from them by either backend
        numba_layout = mesh.pattern.layout
        torch_layout = torch_ops.row_layout(edges, edge_ptr, mesh.num_verts)
        for a, b in zip(numba_layout, torch_layout, strict=True):
            assert torch.equal(a, b)


def _child(queue) -> None:  # type: ignore[no-untyped-def]
    torch.set_num_threads(1)  # as DataLoader workers do: torch's own OpenMP is not fork safe
    verts, faces = load("spot.obj")
    queue.put(tc.cotan_laplacian(verts, faces).values().numpy())


def test_forked_child_after_parent_used_numba() -> None:
    import multiprocessing as mp

    verts, faces = load("spot.obj")
    parent = tc.cotan_laplacian(verts, faces).values()  # the parent's numba thread pool is up
    ctx = mp.get_context("fork")
    queue = ctx.Queue()
    proc = ctx.Process(target=_child, args=(queue,))
    proc.start()
    child = queue.get(timeout=120)
    proc.join(timeout=60)
    assert proc.exitcode == 0  # numba would have terminated it; the torch kernels ran instead
    np.testing.assert_allclose(child, parent.numpy(), rtol=1e-12, atol=1e-12)
