"""Operators with gradients, PackedOperators, and diffusion / gradients on packed batches."""

from __future__ import annotations

import pickle

import pytest
import torch
from conftest import kuhn_mesh, load

import torchcotan as tc
from torchcotan.functional import diffusion as diffusion_module
from torchcotan.functional.diffusion import implicit_diffusion, spectral_diffusion
from torchcotan.functional.gradients import apply_vertex_gradient, vertex_gradient_values


def _surfaces() -> list[tuple[torch.Tensor, torch.Tensor]]:
    a = load("spot.obj")
    b = load("bunny.off")
    c = kuhn_mesh(2, k=6, jitter=0.2, seed=3)
    c = (torch.cat([c[0], 0.2 * c[0][:, :1] ** 2], 1), c[1])
    return [a, b, c]


def test_operators_hold_the_gradient_operator() -> None:
    verts, faces = load("spot.obj")
    ops = tc.compute_operators(verts, faces, k=16)
    assert ops.grad_values is not None and ops.frames is not None and ops.simplices is not None
    mesh = tc.SimplexMesh(faces)
    torch.testing.assert_close(ops.grad_values, vertex_gradient_values(verts, mesh))
    assert ops.frames.shape == (verts.shape[0], 2, 3) and torch.equal(ops.simplices, faces)
    bare = tc.compute_operators(verts, faces, k=16, gradients=False)
    assert bare.grad_values is None and torch.equal(bare.evals, ops.evals)
    again = pickle.loads(pickle.dumps(ops))
    assert torch.equal(again.grad_values, ops.grad_values)  # type: ignore[arg-type]
    assert "gradient d=2" in repr(ops) and "tensor(" not in repr(ops)


def test_cache_keeps_the_gradient_operator(tmp_path) -> None:  # type: ignore[no-untyped-def]
    verts, tets = load("octopus-low.mesh")
    a = tc.compute_operators(verts, tets, k=8, cache_dir=tmp_path)
    b = tc.compute_operators(verts, tets, k=8, cache_dir=tmp_path)
    assert torch.equal(a.grad_values, b.grad_values)  # type: ignore[arg-type]
    assert torch.equal(a.frames, b.frames) and torch.equal(a.simplices, b.simplices)  # type: ignore[arg-type]
    c = tc.compute_operators(verts, tets, k=8, cache_dir=tmp_path, gradients=False)
    assert c.grad_values is None and len(list(tmp_path.glob("*.pt"))) == 2


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
@pytest.mark.parametrize("per_mesh_from", [0, 10**9])  # spectral: per-mesh or batched products
def test_packed_equals_meshes_one_by_one(
    dtype: torch.dtype, per_mesh_from: int, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(diffusion_module, "PACKED_PER_MESH_VERTS", per_mesh_from)
    meshes = _surfaces()
    ops = [
        tc.compute_operators(v, f, k=k).to(dtype=dtype)
        for (v, f), k in zip(meshes, (12, 20, 8), strict=True)
    ]
    packed = tc.pack_operators(ops)
    assert packed.num_meshes == 3 and packed.evecs.shape == (3, max(o.num_verts for o in ops), 20)
    gen = torch.Generator().manual_seed(0)
    xs = [torch.randn(o.num_verts, 4, generator=gen, dtype=dtype) for o in ops]
    x = torch.cat(xs)
    t = torch.tensor([1e-3, 3e-3, 1e-2, 1e-3], dtype=dtype)
    tol = {"rtol": 1e-9, "atol": 1e-10} if dtype == torch.float64 else {"rtol": 1e-4, "atol": 1e-5}
    for f in (spectral_diffusion, implicit_diffusion):
        ref = torch.cat([f(xi, t, o) for xi, o in zip(xs, ops, strict=True)])
        torch.testing.assert_close(f(x, t, packed), ref, **tol)
    ref = torch.cat(
        [apply_vertex_gradient(o.pattern, o.grad_values, xi) for xi, o in zip(xs, ops, strict=True)]  # type: ignore[arg-type]
    )
    got = apply_vertex_gradient(packed.pattern, packed.grad_values, x)  # type: ignore[arg-type]
    torch.testing.assert_close(got, ref, **tol)
    torch.testing.assert_close(packed.L_values, torch.cat([o.L_values for o in ops]))
    layer = tc.nn.LearnedDiffusion(4).to(dtype)
    torch.testing.assert_close(layer(x, ops), layer(x, packed))
    assert "tensor(" not in repr(packed)


def test_packing_mixed_dimensions_keeps_diffusion_drops_gradients() -> None:
    tri = kuhn_mesh(2, k=4, jitter=0.2)
    tet = kuhn_mesh(3, k=3, jitter=0.2)
    packed = tc.pack_operators([tc.compute_operators(v, s, k=6) for v, s in (tri, tet)])
    assert packed.grad_values is None and packed.simplices is None
    x = torch.randn(packed.num_verts, 2, dtype=torch.float64)
    assert (
        spectral_diffusion(x, torch.tensor([0.1, 0.2], dtype=torch.float64), packed).shape
        == x.shape
    )


def test_packing_surfaces_with_flat_meshes_drops_gradients_and_the_net_says_so() -> None:
    # both have d = 2 gradient components, but the surface's frames are (2, 3) (complex
    # gradient features), the flat mesh's (2, 2) (real ones): one batch cannot take both
    flat_v, flat_s = kuhn_mesh(2, k=4, jitter=0.2)
    surf_v = torch.cat([flat_v, 0.3 * (flat_v[:, :1] * flat_v[:, 1:]).sin()], 1)
    surf, flat = (tc.compute_operators(v, flat_s, k=6) for v in (surf_v, flat_v))
    packed = tc.pack_operators([surf, flat])
    assert packed.grad_values is None and packed.frames is None
    net = tc.nn.DiffusionNet(3, 2, C_width=8, N_block=1).double()
    x = torch.randn(packed.num_verts, 3, dtype=torch.float64)
    with pytest.raises(ValueError, match="frames of one shape"):
        net(x, [surf, flat])


def test_pack_operators_errors() -> None:
    v, f = kuhn_mesh(2, k=3)
    ops = tc.compute_operators(v, f, k=4)
    with pytest.raises(ValueError, match=r"non-empty sequence of Operators"):
        tc.pack_operators([])
    with pytest.raises(TypeError, match=r"takes Operators, got str at 1"):
        tc.pack_operators([ops, "x"])  # type: ignore[list-item]
    with pytest.raises(ValueError, match=r"ops\[1\] is torch.float32"):
        tc.pack_operators([ops, ops.to(dtype=torch.float32)])
    packed = tc.pack_operators([ops, ops])
    with pytest.raises(ValueError, match=r"packed x must have shape \(32, C\) for meshes"):
        spectral_diffusion(
            torch.zeros(16, 1, dtype=torch.float64), torch.ones(1, dtype=torch.float64), packed
        )
