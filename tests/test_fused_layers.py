"""The hand-written Functions of the network layers against autograd on the same expressions:
the fused MLP, the dropout mask, the complex gradient features."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
import torch
from conftest import kuhn_mesh
from torch import nn

import torchcotan as tc
from torchcotan.nn import DiffusionNet, DiffusionNetBlock
from torchcotan.nn._mlp import dropout_keep, mini_mlp


def _gen(seed: int = 0) -> torch.Generator:
    return torch.Generator().manual_seed(seed)


# ----------------------------------------------------------------------------- dropout mask
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64, torch.float16, torch.bfloat16])
@pytest.mark.parametrize("p", [0.5, 0.3])
def test_dropout_keep_takes_two_values_at_the_rate(dtype: torch.dtype, p: float) -> None:
    like = torch.empty(301, 67, dtype=dtype)  # not a multiple of 64 entries
    torch.manual_seed(0)
    keep = dropout_keep(like, p, 1.0 / (1.0 - p))
    assert keep.shape == like.shape and keep.dtype == dtype
    scale = torch.tensor(1.0 / (1.0 - p), dtype=dtype)
    assert bool(((keep == 0) | (keep == scale)).all())
    kept = float((keep != 0).double().mean())
    sigma = math.sqrt(p * (1 - p) / like.numel())
    assert abs(kept - (1 - p)) < 5 * sigma
    # the default generator decides it: the same seed gives the same mask, another seed not
    torch.manual_seed(0)
    assert torch.equal(dropout_keep(like, p, float(scale)), keep)
    assert not torch.equal(dropout_keep(like, p, float(scale)), keep)


def test_dropout_keep_entries_are_independent() -> None:
    # neighbouring entries (bits of one word for p = 0.5) are uncorrelated
    torch.manual_seed(1)
    keep = dropout_keep(torch.empty(4096, 64), 0.5).double() - 0.5
    for shift in (1, 7, 8, 31, 32, 63, 64):
        a, b = keep.view(-1)[:-shift], keep.view(-1)[shift:]
        assert abs(float((a * b).mean()) / 0.25) < 5 / math.sqrt(a.numel())


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("n", [1, 63, 64, 65, 1000, 70_001])  # the last: the parallel kernel
def test_relu_dropout_kernels_agree_with_the_torch_ops(dtype: torch.dtype, n: int) -> None:
    # the numba kernel (one pass) and the torch backend's ops: the same entries, NaN and
    # infinities as clamp_min_(0).mul_(mask) leave them; and the mask is dropout_keep's
    import torchcotan.kernels.numba_cpu as numba_kernels
    import torchcotan.kernels.torch_ops as torch_kernels
    from torchcotan.nn._mlp import random_words, relu_dropout_

    h = torch.randn(n, dtype=dtype, generator=_gen(n))
    h[::7] = float("nan")
    h[1::11] = float("inf")
    h[2::13] = float("-inf")
    h[3::17] = -0.0
    words = random_words(n, h.device)
    threads = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        a = numba_kernels.relu_dropout_bits_(h.clone(), words)
    finally:
        torch.set_num_threads(threads)
    b = torch_kernels.relu_dropout_bits_(h.clone(), words)
    assert torch.equal(a.isnan(), b.isnan()) and torch.equal(a.nan_to_num(), b.nan_to_num())
    assert torch.equal(a.signbit(), b.signbit())  # -0.0 stays -0.0
    assert bool((a.nan_to_num() >= 0).all())
    torch.manual_seed(4)
    fused = relu_dropout_(h.clone().view(-1, 1), 0.5)
    torch.manual_seed(4)
    plain = h.clone().view(-1, 1).clamp_min_(0.0).mul_(dropout_keep(h.view(-1, 1), 0.5))
    assert torch.equal(fused.isnan(), plain.isnan())
    assert torch.equal(fused.nan_to_num(), plain.nan_to_num())


# ----------------------------------------------------------------------------- the fused MLP
def _linears(sizes: tuple[int, ...], dtype: torch.dtype = torch.float64) -> list[nn.Linear]:
    torch.manual_seed(3)
    return [nn.Linear(a, b).to(dtype) for a, b in itertools.pairwise(sizes)]


@pytest.mark.parametrize("sizes", [(9, 5, 4), (9, 4), (9, 6, 5, 4)], ids=["one", "none", "two"])
def test_mini_mlp_gradcheck(sizes: tuple[int, ...]) -> None:
    layers = _linears(sizes)
    parts = [torch.randn(11, c, dtype=torch.float64, generator=_gen(c)) for c in (4, 2, 3)]
    params = [t for lin in layers for t in (lin.weight, lin.bias)]

    def f(*args: torch.Tensor) -> torch.Tensor:
        xs, ps = list(args[:3]), args[3:]
        return mini_mlp(xs, list(ps[0::2]), list(ps[1::2]), 0.0)

    inputs = tuple(t.detach().requires_grad_(True) for t in (*parts, *params))
    assert torch.autograd.gradcheck(f, inputs)


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
@pytest.mark.parametrize("p", [0.5, 0.25])
def test_mini_mlp_in_training_is_the_sequential_with_the_same_masks(
    dtype: torch.dtype, p: float
) -> None:
    # the block's nn.Sequential and the fused Function draw the same masks from the same seed:
    # outputs and every gradient agree
    block = DiffusionNetBlock(4, (6, 5), dropout=p, with_gradient_features=True)
    block = block.to(dtype).train()
    x = torch.randn(3, 17, 12, dtype=dtype, generator=_gen(1))  # (B, V, 3 C) leading dims
    parts = [x[..., :4], x[..., 4:8], x[..., 8:]]
    grad_out = torch.randn(3, 17, 4, dtype=dtype, generator=_gen(2))
    results = []
    for fused in (True, False):
        block.zero_grad()
        inputs = [t.clone().requires_grad_(True) for t in parts]
        torch.manual_seed(5)
        out = block._mlp(inputs) if fused else block.mlp(torch.cat(inputs, -1))
        out.backward(grad_out)
        grads = [t.grad for t in inputs] + [q.grad for q in block.mlp.parameters()]
        results.append([out.detach(), *grads])
    tol = {"rtol": 1e-12, "atol": 1e-12} if dtype == torch.float64 else {}
    for a, b in zip(*results, strict=True):
        torch.testing.assert_close(a, b, **tol)
    assert float((results[0][0] != 0).double().mean()) > 0.5  # the masks did act


def test_mini_mlp_takes_a_rate_per_layer() -> None:
    # dropout layers given different rates (or some in eval mode) are followed by the fused path
    block = DiffusionNetBlock(4, (6, 5), dropout=0.5, with_gradient_features=True).double()
    drops = [m for m in block.mlp if isinstance(m, nn.Dropout)]
    drops[0].p = 0.2
    drops[1].eval()
    x = torch.randn(23, 12, dtype=torch.float64, generator=_gen(3))
    parts = [x[:, :4], x[:, 4:8], x[:, 8:]]
    torch.manual_seed(1)
    fused = block._mlp(parts)
    torch.manual_seed(1)
    plain = block.mlp(x)
    torch.testing.assert_close(fused, plain, rtol=1e-12, atol=1e-12)
    with pytest.raises(ValueError, match=r"p must be one rate or 2 rates in \[0, 1\), got \[0.5\]"):
        mini_mlp(
            parts,
            [m.weight for m in block.mlp if isinstance(m, nn.Linear)],
            [m.bias for m in block.mlp if isinstance(m, nn.Linear)],
            [0.5],
        )


def test_mini_mlp_checks_the_widths() -> None:
    layers = _linears((5, 4, 2))
    with pytest.raises(
        ValueError, match=r"parts of widths \[3, 1\] \(4\), the first layer takes 5"
    ):
        mini_mlp(
            [torch.ones(2, 3, dtype=torch.float64), torch.ones(2, 1, dtype=torch.float64)],
            [lin.weight for lin in layers],
            [lin.bias for lin in layers],
            0.0,
        )


def test_mini_mlp_is_once_differentiable() -> None:
    layers = _linears((3, 4, 2))
    x = torch.randn(5, 3, dtype=torch.float64, requires_grad=True)
    weights = [lin.weight for lin in layers]
    out = mini_mlp([x], weights, [lin.bias for lin in layers], 0.0)
    # refused where the graph of its backward is asked for, also where only the weights'
    # second derivative is wanted (torch's once_differentiable silently dropped it there)
    with pytest.raises(RuntimeError, match=r"_MiniMLP has a hand-written backward"):
        torch.autograd.grad(out.square().sum(), x, create_graph=True)
    again = mini_mlp([x], weights, [lin.bias for lin in layers], 0.0)
    (g,) = torch.autograd.grad(again.square().sum(), x)  # first order: fine
    assert g.shape == x.shape


# ----------------------------------------------------------------------------- gradient features
@pytest.mark.parametrize("rotations", [True, False])
@pytest.mark.parametrize("complex_form", [True, False])
def test_gradient_features_gradcheck(rotations: bool, complex_form: bool) -> None:
    layer = tc.nn.SpatialGradientFeatures(3, with_rotations=rotations).double()
    d = 2 if complex_form else 3
    g = torch.randn(7, d, 3, dtype=torch.float64, generator=_gen(4), requires_grad=True)
    weights = [layer.A_re.weight] + ([layer.A_im.weight] if layer.A_im is not None else [])
    assert torch.autograd.gradcheck(lambda g, *w: layer(g, complex_form), (g, *weights))


@pytest.mark.parametrize("rotations", [True, False])
def test_complex_gradient_features_match_the_complex_formula(rotations: bool) -> None:
    layer = tc.nn.SpatialGradientFeatures(5, with_rotations=rotations).double()
    g = torch.randn(30, 2, 5, dtype=torch.float64, generator=_gen(6))
    A = layer.A_re.weight.to(torch.complex128)
    if layer.A_im is not None:
        A = A + 1j * layer.A_im.weight
    u = torch.complex(g[:, 0], g[:, 1])
    torch.testing.assert_close(layer(g, True), torch.tanh((u.conj() * (u @ A.T)).real))


def test_float32_tanh_kernel_is_within_one_ulp() -> None:
    import torchcotan.kernels.numba_cpu as numba_kernels

    rng = np.random.default_rng(0)
    x = np.concatenate(
        [
            np.linspace(-12.0, 12.0, 1_000_001),
            3.0 * rng.standard_normal(500_000),
            10.0 ** np.linspace(-38.0, 1.2, 50_000),
            -(10.0 ** np.linspace(-38.0, 1.2, 50_000)),
            [0.0, -0.0, np.inf, -np.inf, np.nan, 9.05, 9.1, 9.2, 1e-45],
        ]
    ).astype(np.float32)
    # dot_tanh(g, b) with g = [x, -0], b = [1, 0] is tanh(x + -0) = tanh(x): its own tanh
    C = x.size
    g = torch.full((1, 2, C), -0.0)
    g[0, 0] = torch.from_numpy(x)
    b = torch.zeros(1, 2, C)
    b[0, 0] = 1.0
    out = numba_kernels.dot_tanh(g, b)[0].numpy()
    ref = np.tanh(x.astype(np.float64))
    finite = np.isfinite(ref)
    ulp = np.spacing(np.abs(ref[finite]).astype(np.float32)).astype(np.float64)
    err = np.abs(out[finite].astype(np.float64) - ref[finite]) / ulp
    assert err.max() <= 1.0, (err.max(), x[finite][err.argmax()])
    assert np.isnan(out[np.isnan(x)]).all()
    assert np.array_equal(np.signbit(out[x == 0]), np.signbit(x[x == 0]))  # -0.0 stays
    assert np.array_equal(out[np.abs(x) >= 9.1], np.sign(x[np.abs(x) >= 9.1]))  # saturated


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("d", [0, 1, 2, 3])
@pytest.mark.parametrize("V", [3, 1000])  # the second: the parallel kernels (V d C > 2^16)
def test_dot_tanh_kernels_agree_with_the_torch_ops(dtype: torch.dtype, d: int, V: int) -> None:
    import torchcotan.kernels.numba_cpu as numba_kernels
    import torchcotan.kernels.torch_ops as torch_kernels

    C = 40
    a, b = (3.0 * torch.randn(V, d, C, dtype=dtype, generator=_gen(i)) for i in (1, 2))
    df = torch.randn(V, C, dtype=dtype, generator=_gen(3))
    dg = torch.randn(V, d, C, dtype=dtype, generator=_gen(4))
    threads = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        ours = numba_kernels.dot_tanh(a, b)
        f = torch_kernels.dot_tanh(a, b)
        grad_ours = numba_kernels.dot_tanh_grad(df, f, b)
        add_ours = numba_kernels.dot_tanh_grad_add_(dg.clone(), df, f, b)
    finally:
        torch.set_num_threads(threads)
    # (torch's sum and addcmul may order or fuse differently: rounding-level differences)
    tol = {"rtol": 3e-7, "atol": 2e-6} if dtype == torch.float32 else {"rtol": 1e-15, "atol": 1e-13}
    if dtype == torch.float32:  # (float64 forward is torch's tanh on both sides)
        torch.testing.assert_close(ours, f, **tol)
    torch.testing.assert_close(grad_ours, torch_kernels.dot_tanh_grad(df, f, b), **tol)
    torch.testing.assert_close(add_ours, torch_kernels.dot_tanh_grad_add_(dg, df, f, b), **tol)


@pytest.mark.parametrize("form", ["complex", "real", "real without rotations"])
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_fused_gradient_features_match_the_autograd_graph(form: str, dtype: torch.dtype) -> None:
    torch.manual_seed(5)
    rotations = form != "real without rotations"
    fused = tc.nn.SpatialGradientFeatures(16, with_rotations=rotations).to(dtype)
    plain = tc.nn.SpatialGradientFeatures(16, with_rotations=rotations, fused=False).to(dtype)
    plain.load_state_dict(fused.state_dict())
    d = 2 if form == "complex" else 3
    g = torch.randn(500, d, 16, generator=_gen(8), dtype=dtype)
    results = []
    for layer in (fused, plain):
        gr = g.clone().requires_grad_(True)
        out = layer(gr, form == "complex")
        grads = torch.autograd.grad(out.sin().sum(), [gr, *layer.parameters()])
        results.append([out.detach(), *grads])
    tol = {"rtol": 2e-5, "atol": 1e-5} if dtype == torch.float32 else {"rtol": 1e-12, "atol": 1e-12}
    for a, b in zip(*results, strict=True):
        torch.testing.assert_close(a, b, **tol)


# ----------------------------------------------------------------------------- fused=False
def _small_ops() -> tc.Operators:
    verts, simplices = kuhn_mesh(2, k=3, jitter=0.2, seed=0)
    verts = torch.cat([verts, 0.1 * verts[:, :1] ** 2], 1)  # a surface in R^3
    return tc.compute_operators(verts, simplices, k=6)


@pytest.mark.parametrize("gradient_features", [False, True])
def test_fused_and_unfused_blocks_agree(gradient_features: bool) -> None:
    ops = _small_ops()
    torch.manual_seed(0)
    fused = DiffusionNetBlock(4, with_gradient_features=gradient_features).double().eval()
    plain = DiffusionNetBlock(4, with_gradient_features=gradient_features, fused=False)
    plain = plain.double().eval()
    plain.load_state_dict(fused.state_dict())
    x = torch.randn(ops.num_verts, 4, dtype=torch.float64, generator=_gen(7))
    results = []
    for block in (fused, plain):
        xr = x.clone().requires_grad_(True)
        out = block(xr, ops)
        grads = torch.autograd.grad(out.square().sum(), [xr, *block.parameters()])
        results.append([out.detach(), *grads])
    for a, b in zip(*results, strict=True):
        torch.testing.assert_close(a, b, rtol=1e-12, atol=1e-12)


def test_unfused_block_takes_double_backward_and_vmap() -> None:
    ops = _small_ops()
    torch.manual_seed(0)
    block = DiffusionNetBlock(3, (5,), dropout=False, fused=False).double()
    x = torch.randn(ops.num_verts, 3, dtype=torch.float64, generator=_gen(8), requires_grad=True)
    assert torch.autograd.gradgradcheck(lambda t: block(t, ops), (x,))
    xb = torch.randn(2, ops.num_verts, 3, dtype=torch.float64, generator=_gen(9))
    mapped = torch.func.vmap(lambda t: block(t, ops))(xb)
    torch.testing.assert_close(mapped, torch.stack([block(t, ops) for t in xb]))
    # the fused block says so when asked for a second derivative
    fused = DiffusionNetBlock(3, (5,), dropout=False).double()
    with pytest.raises(RuntimeError, match=r"differentiable once: create_graph=True"):
        torch.autograd.grad(fused(x, ops).square().sum(), x, create_graph=True)


def test_block_runs_under_cpu_autocast() -> None:
    # autocast takes the autograd graph (the fused Function's in-place products would mix dtypes)
    ops = _small_ops().to(dtype=torch.float32)
    torch.manual_seed(0)
    block = DiffusionNetBlock(8).eval()
    x = torch.randn(ops.num_verts, 8, generator=_gen(10))
    expected = block(x, ops).detach()
    with torch.autocast("cpu", dtype=torch.bfloat16):
        out = block(x, ops)
    assert out.dtype in (torch.float32, torch.bfloat16) and bool(out.isfinite().all())
    torch.testing.assert_close(
        out.float(), expected, rtol=0.05, atol=0.05 * float(expected.abs().max())
    )


@pytest.mark.parametrize("method", ["spectral", "implicit"])
def test_network_with_gradient_features_trains_under_cpu_autocast(method: str) -> None:
    # the sparse products and solves take float32: reduced-precision operands are widened
    ops = _small_ops().to(dtype=torch.float32)
    torch.manual_seed(0)
    net = DiffusionNet(4, 3, C_width=8, N_block=2, diffusion_method=method).eval()
    x = torch.randn(ops.num_verts, 4, generator=_gen(11))
    expected = net(x, ops).detach()
    for dtype in (torch.bfloat16, torch.float16):
        with torch.autocast("cpu", dtype=dtype):
            out = net(x, ops)
        assert bool(out.isfinite().all())
        torch.testing.assert_close(
            out.float(), expected, rtol=0.1, atol=0.05 * float(expected.abs().max())
        )
        grads = torch.autograd.grad(out.float().square().sum(), list(net.parameters()))
        assert all(bool(g.isfinite().all()) for g in grads)


def test_relu_dropout_takes_the_torch_ops_where_a_forced_backend_cannot() -> None:
    # use_backend("numba") with a bfloat16 h: the fused MLP's ReLU-dropout falls back to the
    # torch ops (it raised "the numba backend takes CPU float32/float64 tensors")
    from torchcotan.nn._mlp import relu_dropout_

    h = torch.randn(40, 8, generator=_gen(7)).to(torch.bfloat16)
    torch.manual_seed(2)
    with tc.use_backend("numba"):
        got = relu_dropout_(h.clone(), 0.5)
    torch.manual_seed(2)
    want = h.clone().clamp_min_(0.0).mul_(dropout_keep(h, 0.5))
    assert torch.equal(got, want)


def _penalty_gradient(net: torch.nn.Module, x: torch.Tensor, ops: tc.Operators) -> torch.Tensor:
    """d/d(first weight) of |d sum(net(x)) / dx|^2 (a gradient penalty)."""
    (g,) = torch.autograd.grad(net(x, ops).sum(), x, create_graph=True)
    weight = next(net.parameters())
    (d,) = torch.autograd.grad(g.square().sum(), weight)
    return d


def test_gradient_penalties_are_exact_or_refused() -> None:
    """The fused net's penalty gradient with respect to its weights came out wrong (torch's
    once_differentiable dropped the weights' part where the incoming gradients needed none):
    now refused; torch's graph (fused=False, no gradient features) matches finite
    differences."""
    ops = _small_ops()
    x = torch.randn(ops.num_verts, 3, dtype=torch.float64, generator=_gen(3), requires_grad=True)

    def net(fused: bool, **kw: object) -> torch.nn.Module:
        torch.manual_seed(0)
        return tc.nn.DiffusionNet(
            3,
            2,
            C_width=6,
            N_block=1,
            dropout=False,
            fused=fused,
            **kw,  # type: ignore[arg-type]
        ).double()

    plain = net(False, with_gradient_features=False)
    d = _penalty_gradient(plain, x, ops)
    weight = next(plain.parameters())
    h, (i, j) = 1e-6, (1, 2)

    def value() -> float:
        (g,) = torch.autograd.grad(plain(x, ops).sum(), x)
        return float(g.square().sum())

    with torch.no_grad():
        weight[i, j] += h
    up = value()
    with torch.no_grad():
        weight[i, j] -= 2 * h
    down = value()
    assert abs(float(d[i, j]) - (up - down) / (2 * h)) <= 1e-6 * max(1.0, abs(float(d[i, j])))
    for refused in (
        net(True, with_gradient_features=False),
        net(False, with_gradient_features=True),
        net(False, with_gradient_features=False, diffusion_method="implicit"),
    ):
        with pytest.raises(RuntimeError, match=r"differentiable once: create_graph=True"):
            _penalty_gradient(refused, x, ops)
