"""nn.SpatialGradientFeatures and nn.DiffusionNet on surfaces and tets, one mesh and packed."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from conftest import kuhn_mesh, load

import torchcotan as tc
from torchcotan.functional.gradients import apply_vertex_gradient


def _rotation(seed: int) -> torch.Tensor:
    q, r = np.linalg.qr(np.random.default_rng(seed).normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    if np.linalg.det(q) < 0:
        q[:, 0] = -q[:, 0]
    return torch.tensor(q)


def _hks(ops: tc.Operators, count: int = 8) -> torch.Tensor:
    return tc.heat_kernel_signature(ops.evals, ops.evecs, count, mass=ops.mass).log()


def test_gradient_features_are_invariant_to_tangent_rotations() -> None:
    gen = torch.Generator().manual_seed(0)
    layer = tc.nn.SpatialGradientFeatures(5).double()
    g = torch.randn(40, 2, 5, dtype=torch.float64, generator=gen)
    angle = torch.rand(40, generator=gen, dtype=torch.float64) * 2 * math.pi
    c, s = angle.cos()[:, None], angle.sin()[:, None]
    rotated = torch.stack([c * g[:, 0] - s * g[:, 1], s * g[:, 0] + c * g[:, 1]], 1)
    torch.testing.assert_close(layer(rotated, True), layer(g, True))
    # the complex form is DiffusionNet's: tanh(Re(conj(u) (A u)))
    u = torch.complex(g[:, 0], g[:, 1])
    A = torch.complex(layer.A_re.weight, layer.A_im.weight)  # type: ignore[union-attr]
    torch.testing.assert_close(layer(g, True), torch.tanh((u.conj() * (u @ A.T)).real))
    # the real form: any rotation or reflection of the frames
    g3 = torch.randn(40, 3, 5, dtype=torch.float64, generator=gen)
    Q = _rotation(1) @ torch.diag(torch.tensor([1.0, -1.0, 1.0], dtype=torch.float64))
    torch.testing.assert_close(layer(torch.einsum("ij,vjc->vic", Q, g3), False), layer(g3, False))
    with pytest.raises(ValueError, match=r"grads must have shape \(V, d, 5\)"):
        layer(g[:, :, :4], True)
    with pytest.raises(ValueError, match=r"complex form takes tangent gradients \(V, 2, C\)"):
        layer(g3, True)


@pytest.mark.parametrize("name", ["spot.obj", "octopus-low.mesh"])
def test_diffusion_net_is_invariant_to_rigid_motions(name: str) -> None:
    verts, simplices = load(name)
    torch.manual_seed(0)
    net = tc.nn.DiffusionNet(8, 3, C_width=16, N_block=2, dropout=False).double().eval()
    moved = verts @ _rotation(2).T + torch.tensor([0.3, -1.0, 2.0], dtype=torch.float64)
    outs = []
    for v in (verts, moved):
        ops = tc.compute_operators(v, simplices, k=24)
        outs.append(net(_hks(ops), ops))
    torch.testing.assert_close(outs[1], outs[0], rtol=1e-6, atol=1e-7)


def test_packed_batch_equals_meshes_one_by_one() -> None:
    meshes = [load("spot.obj"), load("bunny.off"), load("3holes.off")]
    ops = [tc.compute_operators(v, f, k=16) for v, f in meshes]
    xs = [_hks(o) for o in ops]
    torch.manual_seed(1)
    for outputs_at in ("vertices", "faces", "global_mean"):
        net = tc.nn.DiffusionNet(8, 4, C_width=12, N_block=2, outputs_at=outputs_at).double().eval()
        one = [net(x, o) for x, o in zip(xs, ops, strict=True)]
        packed = net(torch.cat(xs), tc.pack_operators(ops))
        listed = net(torch.cat(xs), ops)
        ref = torch.stack(one) if outputs_at == "global_mean" else torch.cat(one)
        torch.testing.assert_close(packed, ref, rtol=1e-9, atol=1e-10)
        torch.testing.assert_close(listed, packed)
    assert one[0].shape == (4,)  # one mesh, global_mean: (C_out,)


def test_outputs_at_faces_and_volumes() -> None:
    verts, tets = load("octopus-low.mesh")
    ops = tc.compute_operators(verts, tets, k=16)
    net = tc.nn.DiffusionNet(8, 5, C_width=8, N_block=1, outputs_at="faces").double().eval()
    out = net(_hks(ops), ops)
    assert out.shape == (tets.shape[0], 5)
    per_vertex = tc.nn.DiffusionNet(8, 5, C_width=8, N_block=1).double().eval()
    per_vertex.load_state_dict(net.state_dict())
    torch.testing.assert_close(out, per_vertex(_hks(ops), ops)[tets].mean(1))


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("method", ["spectral", "implicit"])
def test_diffusion_net_trains_and_gradchecks(method: str, dtype: torch.dtype) -> None:
    verts, tris = kuhn_mesh(2, k=4, jitter=0.2, seed=1)
    verts = torch.cat([verts, 0.3 * verts[:, :1] ** 2], 1)
    ops = tc.compute_operators(verts, tris, k=10).to(dtype=dtype)
    torch.manual_seed(0)
    net = tc.nn.DiffusionNet(3, 2, C_width=4, N_block=1, dropout=False, diffusion_method=method)
    net = net.to(dtype)
    x = torch.randn(verts.shape[0], 3, dtype=dtype)
    out = net(x, ops)
    assert out.dtype == dtype and out.shape == (verts.shape[0], 2)
    out.square().sum().backward()
    grads = [p.grad for p in net.parameters()]
    assert all(g is not None and bool(torch.isfinite(g).all()) for g in grads)
    if dtype == torch.float64:
        x.requires_grad_(True)
        assert torch.autograd.gradcheck(lambda a: net(a, ops), (x,))


def test_gradient_features_use_the_operator() -> None:
    # the block's third input is SpatialGradientFeatures of the diffused field's gradients
    verts, tets = kuhn_mesh(3, k=3, jitter=0.2)
    ops = tc.compute_operators(verts, tets, k=8)
    block = tc.nn.DiffusionNetBlock(3, dropout=False, with_gradient_features=True).double()
    x = torch.randn(verts.shape[0], 3, dtype=torch.float64)
    diffused = block.diffusion(x, ops)
    grads = apply_vertex_gradient(ops.pattern, ops.grad_values, diffused)  # type: ignore[arg-type]
    features = block.gradient_features(grads, False)  # type: ignore[misc]
    ref = x + block.mlp(torch.cat([x, diffused, features], -1))
    torch.testing.assert_close(block(x, ops), ref)
    batched = torch.stack([x, 2 * x])
    torch.testing.assert_close(block(batched, ops)[1], block(2 * x, ops))


def test_errors_name_the_argument() -> None:
    verts, tris = kuhn_mesh(2, k=3)
    ops = tc.compute_operators(verts, tris, k=6)
    net = tc.nn.DiffusionNet(3, 2, C_width=4, N_block=1)
    with pytest.raises(ValueError, match=r"x must have shape \(16, 3\)"):
        net(torch.zeros(15, 3), ops.to(dtype=torch.float32))
    with pytest.raises(
        TypeError, match=r"x must be a floating point torch.Tensor, got torch.int64"
    ):
        net(torch.zeros(16, 3, dtype=torch.int64), ops.to(dtype=torch.float32))
    with pytest.raises(TypeError, match=r"x must be a floating point torch.Tensor, got ndarray"):
        net(np.zeros((16, 3), dtype=np.float32), ops.to(dtype=torch.float32))  # type: ignore[arg-type]
    with pytest.raises(TypeError, match=r"ops must be Operators, PackedOperators"):
        net(torch.zeros(16, 3), "ops")  # type: ignore[arg-type]
    # x of another dtype than the parameters: named, with the two ways out
    with pytest.raises(
        TypeError,
        match=r"x is torch.float64 but the parameters of the DiffusionNet are torch.float32: convert one, e.g. net.to\(torch.float64\)",
    ):
        net(torch.zeros(16, 3, dtype=torch.float64), ops)
    block = net.blocks[0]
    with pytest.raises(
        TypeError, match=r"x is torch.float64 but the parameters of the DiffusionNetBlock"
    ):
        block(torch.zeros(16, 4, dtype=torch.float64), ops)
    assert block.gradient_features is not None
    with pytest.raises(
        TypeError, match=r"grads is torch.float64 but the parameters of the SpatialGradientFeatures"
    ):
        block.gradient_features(torch.zeros(16, 2, 4, dtype=torch.float64), True)
    with pytest.raises(TypeError, match=r"grads must be a floating point torch.Tensor"):
        block.gradient_features(np.zeros((16, 2, 4)), True)  # type: ignore[arg-type]
    # under autocast the dtypes may differ: it casts them
    with torch.autocast("cpu", dtype=torch.bfloat16):
        out = net(torch.zeros(16, 3, dtype=torch.bfloat16), ops.to(dtype=torch.float32))
    assert out.shape == (16, 2)
    bare = tc.compute_operators(verts, tris, k=6, gradients=False).to(dtype=torch.float32)
    with pytest.raises(ValueError, match=r"with_gradient_features needs the gradient operator"):
        net(torch.zeros(16, 3), bare)
    with pytest.raises(ValueError, match=r"outputs_at must be one of"):
        tc.nn.DiffusionNet(3, 2, outputs_at="edges")
    with pytest.raises(ValueError, match=r"C_width must be a positive int, got 0"):
        tc.nn.DiffusionNet(3, 2, C_width=0)
