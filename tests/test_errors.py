"""Bad input raises a ValueError/TypeError naming the argument, what was expected and what came."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from conftest import kuhn_mesh

import torchcotan as tc

V3 = torch.rand(4, 3, dtype=torch.float64)
TET = torch.tensor([[0, 1, 2, 3]])


def test_simplices_must_be_integer() -> None:
    with pytest.raises(
        TypeError, match=r"simplices must have an integer dtype .*got torch.float32"
    ):
        tc.cotan_laplacian(V3, TET.float())


def test_simplices_must_be_tensor() -> None:
    with pytest.raises(TypeError, match=r"simplices must be a torch.Tensor .*got ndarray"):
        tc.cotan_laplacian(V3, np.array([[0, 1, 2]]))


@pytest.mark.parametrize("bad", [torch.tensor([0, 1, 2]), torch.zeros((2, 1), dtype=torch.int64)])
def test_simplices_rank_and_width(bad: torch.Tensor) -> None:
    with pytest.raises(ValueError, match=r"simplices must have shape \(S, n\+1\) with n >= 1, got"):
        tc.cotan_laplacian(V3, bad)


def test_index_out_of_range() -> None:
    with pytest.raises(
        ValueError,
        match=r"simplices index out of range: expected values in \[0, 4\), got values in \[0, 7\]",
    ):
        tc.cotan_laplacian(torch.rand(4, 3), torch.tensor([[0, 1, 2, 7]]))
    with pytest.raises(ValueError, match=r"simplices index out of range.*\[-1, 2\]"):
        tc.cotan_laplacian(torch.rand(4, 3), torch.tensor([[0, -1, 2]]))


def test_n_greater_than_m() -> None:
    with pytest.raises(
        ValueError, match=r"ambient dimension m >= n: simplices have n = 3, verts have m = 2"
    ):
        tc.cotan_laplacian(torch.rand(4, 2), TET)


def test_compute_operators_checks_its_inputs_first() -> None:
    verts, faces = torch.rand(4, 3, dtype=torch.float64), torch.tensor([[0, 1, 2], [0, 2, 3]])
    with pytest.raises(TypeError, match=r"verts must be a torch.Tensor, got ndarray"):
        tc.compute_operators(verts.numpy(), faces, k=2)
    with pytest.raises(TypeError, match=r"simplices must be a torch.Tensor .*got ndarray"):
        tc.compute_operators(verts, faces.numpy(), k=2)
    for robust in (False, True):  # the robust path would give every vertex its isolated value
        with pytest.raises(ValueError, match=r"at least one simplex, got shape \(0, 3\)"):
            tc.compute_operators(verts, faces[:0], k=2, robust=robust)
    with pytest.raises(ValueError, match=r"n = 319, verts have m = 3 .*shape \(S, n \+ 1\)"):
        tc.compute_operators(verts, torch.zeros(2, 320, dtype=torch.int64), k=2)


def test_signatures_and_layers_check_their_tensors() -> None:
    verts, tris = kuhn_mesh(2, k=3)
    ops = tc.compute_operators(verts, tris, k=6)
    evals, evecs = ops.evals, ops.evecs
    for fn in (tc.heat_kernel_signature, tc.wave_kernel_signature):
        with pytest.raises(TypeError, match=r"evals must be a floating point torch.Tensor, got nd"):
            fn(evals.numpy(), evecs)
        with pytest.raises(
            TypeError, match=r"evecs must be a floating point torch.Tensor, got torch.int64"
        ):
            fn(evals, evecs.long())
        with pytest.raises(
            ValueError, match=r"shapes \(k,\) and \(V, k\), got \(6,\) and \(16, 5\)"
        ):
            fn(evals, evecs[:, :5])
    with pytest.raises(TypeError, match=r"times must be an int or a 1-D torch.Tensor, got list"):
        tc.heat_kernel_signature(evals, evecs, [0.1, 1.0])  # type: ignore[arg-type]
    with pytest.raises(ValueError, match=r"energies must be a 1-D floating point tensor"):
        tc.wave_kernel_signature(evals, evecs, torch.tensor([1, 2]))
    layer = tc.nn.LearnedDiffusion(3)
    with pytest.raises(
        TypeError, match=r"x must be a floating point torch.Tensor, got torch.int64"
    ):
        layer(torch.zeros(16, 3, dtype=torch.int64), ops)


def test_verts_must_be_floating_tensor() -> None:
    whole = torch.tensor([[0, 0, 0], [9, 0, 0], [0, 9, 0], [0, 0, 9]])  # integer coordinates
    for call in (
        lambda v: tc.cotan_laplacian(v, TET),
        lambda v: tc.mass_matrix(v, TET),
        lambda v: tc.laplacian_eigs(v, TET, 2),  # cast to float64 inside: results were all 0
        lambda v: tc.compute_operators(v, TET, k=2),
        lambda v: tc.laplacian_smoothing(v, TET, "explicit"),
    ):
        with pytest.raises(TypeError, match=r"verts must have a floating dtype .*got torch.int64"):
            call(whole)
    with pytest.raises(TypeError, match=r"verts must be a torch.Tensor, got list"):
        tc.cotan_laplacian([[0.0, 0.0, 0.0]], TET)
    with pytest.raises(
        ValueError, match=r"verts must have shape \(V, m\) or \(B, V, m\), got \(12,\)"
    ):
        tc.cotan_laplacian(torch.rand(12), TET)


@pytest.mark.parametrize("value", [float("nan"), float("inf")])
def test_verts_must_be_finite(value: float) -> None:
    v = V3.clone()
    v[2, 1] = value
    with pytest.raises(ValueError, match=r"verts must be finite, got NaN or Inf"):
        tc.cotan_laplacian(v, TET)


def test_vertex_count_mismatch() -> None:
    mesh = tc.SimplexMesh(TET)
    with pytest.raises(ValueError, match=r"verts must have 4 vertices .*got shape \(5, 3\)"):
        mesh.cotan_laplacian(torch.rand(5, 3))


def test_field_shape_and_batch_mismatch() -> None:
    verts, tets = kuhn_mesh(3, k=1)
    mesh = tc.SimplexMesh(tets)
    with pytest.raises(
        ValueError, match=r"X must have shape \(8, C\) or \(B, 8, C\), got \(7, 2\)"
    ):
        mesh.apply_laplacian(verts, torch.rand(7, 2, dtype=torch.float64))
    batch = torch.stack([verts, verts, verts])
    with pytest.raises(ValueError, match=r"X has batch size 2 but verts has batch size 3"):
        mesh.dirichlet_energy(batch, torch.rand(2, 8, 1, dtype=torch.float64))
    with pytest.raises(TypeError, match=r"X must have a floating dtype"):
        mesh.apply_laplacian(verts, torch.ones(8, 2, dtype=torch.int64))
    with pytest.raises(
        ValueError, match=r"weights must have shape \(19,\) or \(B, 19\), got \(3,\)"
    ):
        mesh.laplacian_from_weights(torch.ones(3))


def test_sq_lengths_width_and_values() -> None:
    with pytest.raises(
        ValueError, match=r"sq_lengths must have shape \(1, 6\) or \(B, 1, 6\).*got \(1, 5\)"
    ):
        tc.cotan_laplacian_intrinsic(torch.ones(1, 5), TET)
    with pytest.raises(ValueError, match=r"sq_lengths must be non-negative"):
        tc.cotan_laplacian_intrinsic(-torch.ones(1, 6), TET)
    with pytest.raises(ValueError, match=r"sq_lengths must be finite"):
        tc.cotan_laplacian_intrinsic(torch.full((1, 6), float("nan")), TET)
    with pytest.raises(TypeError, match=r"sq_lengths must have a floating dtype"):
        tc.cotan_laplacian_intrinsic(torch.ones(1, 6, dtype=torch.int64), TET)


def test_sq_lengths_violating_triangle_inequality(backend: str) -> None:
    # a "triangle" with sides 1, 1, 3 is not realisable
    sq = torch.tensor([[1.0, 1.0, 9.0]], dtype=torch.float64)
    with pytest.raises(ValueError, match=r"realisable in Euclidean space .*the first is simplex 0"):
        tc.cotan_weights_intrinsic(sq, torch.tensor([[0, 1, 2]]))
    # four faces that are triangles but no tetrahedron (Cayley-Menger determinant < 0)
    sq4 = torch.tensor([[1.0, 1.0, 1.0, 1.0, 1.0, 3.9]], dtype=torch.float64)
    with pytest.raises(ValueError, match=r"Cayley-Menger"):
        tc.cotan_weights_intrinsic(sq4, TET)


def test_mass_kind() -> None:
    with pytest.raises(ValueError, match=r'kind must be "lumped" or "full", got \'consistent\''):
        tc.mass_matrix(V3, TET, kind="consistent")


def test_num_verts() -> None:
    with pytest.raises(ValueError, match=r"num_verts must be a non-negative int, got -1"):
        tc.SimplexMesh(TET, num_verts=-1)


def test_pack_errors() -> None:
    with pytest.raises(ValueError, match=r"pack needs at least one"):
        tc.pack([])
    tri = (torch.rand(3, 3), torch.tensor([[0, 1, 2]]))
    with pytest.raises(
        ValueError, match=r"meshes\[1\] has m = 3, n = 3 but meshes\[0\] has m = 3, n = 2"
    ):
        tc.pack([tri, (V3, TET)])
    with pytest.raises(ValueError, match=r"meshes\[1\]: simplices index out of range"):
        tc.pack([tri, (tri[0], tri[1] + 1)])
    with pytest.raises(TypeError, match=r"meshes\[1\]: simplices must have an integer dtype"):
        tc.pack([tri, (tri[0], tri[1].float())])


def test_pattern_assembly_checks_the_value_shapes() -> None:
    # a per-simplex array where per-edge values belong: a clear error, not a huge allocation
    verts, simplices = kuhn_mesh(2, k=2)
    mesh = tc.SimplexMesh(simplices, verts.shape[0])
    p = mesh.pattern
    per_simplex = torch.ones(simplices.shape[0], 3, dtype=torch.float64)
    with pytest.raises(
        ValueError,
        match=rf"off must have shape \(B, {p.num_edges}\).*got \({simplices.shape[0]}, 3\)",
    ):
        p.laplacian_values(per_simplex)
    with pytest.raises(ValueError, match=rf"off must have shape \(B, {p.num_edges}\)"):
        p.assemble(torch.ones(p.num_edges, dtype=torch.float64))
    off = torch.ones(2, p.num_edges, dtype=torch.float64)
    with pytest.raises(ValueError, match=rf"diag must have shape \(2, {p.num_verts}\)"):
        p.assemble(off, torch.ones(p.num_verts, dtype=torch.float64))
    assert p.assemble(off, torch.zeros(2, p.num_verts, dtype=torch.float64)).shape == (2, p.nnz)


def test_counts_take_numpy_and_tensor_integers_and_reject_others(tmp_path) -> None:  # type: ignore[no-untyped-def]
    verts, tris = kuhn_mesh(2, k=3)
    for k in (np.int64(5), torch.tensor(5), 5):
        assert tc.compute_operators(verts, tris, k=k).k == 5
        assert tc.laplacian_eigs(verts, tris, k).evals.shape == (5,)
    for bad in (5.0, True, "5", torch.tensor(5.0), torch.tensor([5])):
        with pytest.raises(TypeError, match="k must be an int"):
            tc.compute_operators(verts, tris, k=bad)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match=r"verts must have shape \(V, m\) \(one mesh\)"):
        tc.compute_operators(verts[None], tris, k=5)
    not_a_folder = tmp_path / "file"
    not_a_folder.write_text("")
    with pytest.raises(ValueError, match="cache_dir must be a folder"):
        tc.compute_operators(verts, tris, k=5, cache_dir=not_a_folder)
    with pytest.raises(ValueError, match="cache_dir must name a folder, got an empty path"):
        tc.compute_operators(verts, tris, k=5, cache_dir="")  # wrote into the current folder
    with pytest.raises(TypeError, match=r"cache_dir must be a folder's path .* got int"):
        tc.compute_operators(verts, tris, k=5, cache_dir=3)  # type: ignore[arg-type]
    # a SimplexMesh's num_verts counts, as in laplacian_eigs (it was ignored)
    mesh = tc.SimplexMesh(tris, num_verts=verts.shape[0] + 2)
    with pytest.raises(ValueError, match=rf"verts must have {verts.shape[0] + 2} vertices"):
        tc.compute_operators(verts, mesh, k=5)
    padded = torch.cat([verts, torch.zeros(2, verts.shape[1], dtype=verts.dtype)])
    assert tc.compute_operators(padded, mesh, k=5).num_verts == verts.shape[0] + 2


def test_smoothing_pins_solves_and_signatures_check_their_numbers() -> None:
    verts, tris = kuhn_mesh(2, k=3)
    for bad in (
        torch.tensor([0, 99]),
        torch.tensor([-1]),
        torch.tensor([0.0, 1.0]),
        torch.zeros(2, 2, dtype=torch.int64),
    ):
        with pytest.raises(ValueError, match="pinned indices must be"):  # IndexError, or silent
            tc.laplacian_smoothing(verts, tris, "implicit", pinned=bad)
    B = torch.ones(verts.shape[0], 1, dtype=torch.float64)
    for t in (float("nan"), float("inf")):
        with pytest.raises(ValueError, match="t must be positive and finite"):
            tc.solve_shifted(verts, tris, B, t)
    evals, evecs = tc.laplacian_eigs(verts, tris, 4)
    with pytest.raises(ValueError, match="times must be finite and >= 0"):
        tc.heat_kernel_signature(evals, evecs, torch.tensor([-1.0, 1.0], dtype=torch.float64))
    with pytest.raises(ValueError, match="must share dtype and device"):
        tc.heat_kernel_signature(evals.float(), evecs, 3)


def test_compute_operators_takes_a_simplex_mesh() -> None:
    verts, tris = kuhn_mesh(2, k=3)
    mesh = tc.SimplexMesh(tris, verts.shape[0])
    a, b = tc.compute_operators(verts, mesh, k=5), tc.compute_operators(verts, tris, k=5)
    assert torch.equal(a.evals, b.evals) and torch.equal(a.grad_values, b.grad_values)  # type: ignore[arg-type]
