"""DiffusionNetBlock and global_pool: the formula, packed batches, gradients, errors."""

from __future__ import annotations

import pytest
import torch
import torch.nn.functional as F
from conftest import kuhn_mesh, load
from torch import nn

import torchcotan as tc
from torchcotan.nn import DiffusionNetBlock, LearnedDiffusion, global_pool


def _ops(n: int = 2, k: int = 3, seed: int = 0, num_evecs: int = 8) -> tc.Operators:
    verts, simplices = kuhn_mesh(n, k=k, jitter=0.2, seed=seed)
    return tc.compute_operators(verts, simplices, k=num_evecs)


def _x(rows: int, channels: int, seed: int = 0) -> torch.Tensor:
    gen = torch.Generator().manual_seed(seed)
    return torch.randn(rows, channels, dtype=torch.float64, generator=gen)


def _reference_block(block: DiffusionNetBlock, x: torch.Tensor, ops: tc.Operators) -> torch.Tensor:
    """x + MLP([x, diffuse(x)]), written out: a fresh LearnedDiffusion with the block's times and
    the block's linear layers applied with ReLU between them (dropout is off in eval mode)."""
    diffusion = LearnedDiffusion(block.C_width, method=block.diffusion.method).double()
    with torch.no_grad():
        diffusion.log_time.copy_(block.diffusion.log_time)
    h = torch.cat([x, diffusion(x, ops)], dim=-1)
    linears = [m for m in block.mlp if isinstance(m, nn.Linear)]
    for i, layer in enumerate(linears):
        h = F.linear(h, layer.weight, layer.bias)
        if i < len(linears) - 1:
            h = F.relu(h)
    return x + h


# ----------------------------------------------------------------------------- the block
@pytest.mark.parametrize("method", ["spectral", "implicit"])
@pytest.mark.parametrize("hidden", [None, (5,), ()], ids=["default", "one", "none"])
@pytest.mark.parametrize("n", [2, 3])
def test_block_matches_formula(method: str, hidden: tuple[int, ...] | None, n: int) -> None:
    ops = _ops(n, k=2 if n == 3 else 3)
    times = torch.logspace(-3, -1, 4)
    block = DiffusionNetBlock(4, hidden, diffusion_method=method, init_time=times).double().eval()
    x = _x(ops.num_verts, 4)
    torch.testing.assert_close(block(x, ops), _reference_block(block, x, ops))
    expected = [8, *(hidden if hidden is not None else (4, 4)), 4]
    linears = [m for m in block.mlp if isinstance(m, nn.Linear)]
    assert [lin.in_features for lin in linears] + [linears[-1].out_features] == expected


def test_block_times_and_dropout_options() -> None:
    times = torch.tensor([1e-3, 2e-3, 5e-2])
    block = DiffusionNetBlock(3, init_time=times)
    torch.testing.assert_close(block.diffusion.time, times)
    torch.testing.assert_close(
        DiffusionNetBlock(3, init_time=0.02).diffusion.time, torch.full((3,), 0.02)
    )
    rates = {
        d: [m.p for m in DiffusionNetBlock(3, dropout=d).mlp if isinstance(m, nn.Dropout)]
        for d in (True, False, 0.25)
    }
    assert rates == {True: [0.5, 0.5], False: [0.0, 0.0], 0.25: [0.25, 0.25]}
    # the state-dict keys do not depend on the dropout rate
    assert DiffusionNetBlock(3, dropout=False).state_dict().keys() == block.state_dict().keys()


def test_block_dropout_is_active_in_training_only() -> None:
    ops = _ops()
    block = DiffusionNetBlock(4, dropout=0.5).double()
    x = _x(ops.num_verts, 4)
    torch.manual_seed(0)
    assert not torch.equal(block.train()(x, ops), block.eval()(x, ops))
    torch.testing.assert_close(block(x, ops), _reference_block(block, x, ops))


def test_block_packed_batch_equals_per_mesh() -> None:
    a, b = _ops(2, k=3, seed=0), _ops(2, k=4, seed=1)
    block = DiffusionNetBlock(3, (6,), dropout=False, init_time=[1e-3, 1e-2, 1e-1]).double()
    xa, xb = _x(a.num_verts, 3, seed=1), _x(b.num_verts, 3, seed=2)
    torch.testing.assert_close(
        block(torch.cat([xa, xb]), [a, b]), torch.cat([block(xa, a), block(xb, b)])
    )
    torch.testing.assert_close(
        block(torch.cat([xa, xb]), tc.pack_operators([a, b])),
        torch.cat([block(xa, a), block(xb, b)]),
    )
    batch = torch.stack([xa, 2 * xa])  # B fields on one mesh
    torch.testing.assert_close(block(batch, a)[1], block(2 * xa, a))


@pytest.mark.parametrize("method", ["spectral", "implicit"])
def test_block_gradcheck(method: str) -> None:
    ops = _ops(2, k=2)
    block = DiffusionNetBlock(
        2, (3,), dropout=False, diffusion_method=method, init_time=[0.01, 0.05]
    )
    block = block.double()
    names = [name for name, _ in block.named_parameters()]
    params = [p.detach().clone().requires_grad_(True) for p in block.parameters()]
    x = _x(ops.num_verts, 2).requires_grad_(True)

    def run(x: torch.Tensor, *values: torch.Tensor) -> torch.Tensor:
        return torch.func.functional_call(block, dict(zip(names, values, strict=True)), (x, ops))

    assert torch.autograd.gradcheck(run, (x, *params))


def test_block_on_a_real_surface_keeps_dtype_and_shape() -> None:
    verts, faces = load("spot.obj")
    ops = tc.compute_operators(verts, faces, k=16).to(dtype=torch.float32)
    block = DiffusionNetBlock(8)
    out = block(torch.randn(ops.num_verts, 8), ops)
    assert out.shape == (ops.num_verts, 8) and out.dtype == torch.float32
    assert bool(torch.isfinite(out).all())


def test_block_errors() -> None:
    ops = _ops()
    with pytest.raises(ValueError, match=r"C_width must be an int >= 1, got 0"):
        DiffusionNetBlock(0)
    with pytest.raises(ValueError, match=r"mlp_hidden_dims must be ints >= 1, got \(4, 0\)"):
        DiffusionNetBlock(3, (4, 0))
    with pytest.raises(
        ValueError, match=r"dropout must be a bool or a probability in \[0, 1\), got 1.0"
    ):
        DiffusionNetBlock(3, dropout=1.0)
    with pytest.raises(
        ValueError,
        match=r"init_time must be a positive float or 3 positive times, got shape \(2,\)",
    ):
        DiffusionNetBlock(3, init_time=[1e-3, 1e-2])
    with pytest.raises(
        ValueError, match=r"init_time must be positive and finite, got \[0.001, 0.0, "
    ):
        DiffusionNetBlock(3, init_time=[1e-3, 0.0, 1e-2])
    with pytest.raises(ValueError, match=r"init_time must be positive and finite, got -1.0"):
        DiffusionNetBlock(3, init_time=-1.0)
    with pytest.raises(ValueError, match=r"method must be one of"):
        DiffusionNetBlock(3, diffusion_method="dense")
    block = DiffusionNetBlock(3).double()
    with pytest.raises(ValueError, match=r"x must have shape \(V, 3\).*got \(\d+, 4\)"):
        block(_x(ops.num_verts, 4), ops)
    with pytest.raises(
        TypeError, match=r"x must be a floating point torch.Tensor, got torch.int64"
    ):
        block(torch.zeros(ops.num_verts, 3, dtype=torch.int64), ops)
    with pytest.raises(ValueError, match=r"packed x must have shape"):
        block(_x(ops.num_verts, 3), [ops, ops])


# ----------------------------------------------------------------------------- pooling
def _reference_pool(x: torch.Tensor, ops: list[tc.Operators], mode: str) -> torch.Tensor:
    """One mesh at a time: sum m x / sum m, and the maximum over the vertices."""
    out = []
    start = 0
    for o in ops:
        part = x[start : start + o.num_verts]
        start += o.num_verts
        m = o.mass.to(x.dtype)
        mean = (m[:, None] * part).sum(0) / m.sum()
        peak = part.max(0).values
        out.append({"mean": mean, "max": peak, "mean+max": torch.cat([mean, peak])}[mode])
    return torch.stack(out)


@pytest.mark.parametrize("mode", ["mean", "max", "mean+max"])
def test_pool_matches_per_mesh_loop(mode: str) -> None:
    ops = [_ops(2, k=3, seed=0), _ops(3, k=2, seed=1), _ops(2, k=4, seed=2)]
    x = _x(sum(o.num_verts for o in ops), 5)
    pooled = global_pool(x, ops, mode)
    assert pooled.shape == (3, 10 if mode == "mean+max" else 5)
    torch.testing.assert_close(pooled, _reference_pool(x, ops, mode))
    single = global_pool(x[: ops[0].num_verts], ops[0], mode)
    torch.testing.assert_close(single, pooled[0])
    torch.testing.assert_close(global_pool(x, tc.pack_operators(ops), mode), pooled)


def test_pool_mean_is_the_integral_over_the_volume() -> None:
    ops = _ops(2, k=3)
    three = torch.full((ops.num_verts, 2), 3.0, dtype=torch.float64)
    torch.testing.assert_close(global_pool(three, ops), torch.full((2,), 3.0, dtype=torch.float64))
    # the eigenvectors past the constant one are M-orthogonal to it: their integrals vanish
    means = global_pool(ops.evecs[:, 1:], ops)
    torch.testing.assert_close(means, torch.zeros_like(means), atol=1e-10, rtol=0)


@pytest.mark.parametrize("mode", ["mean", "max", "mean+max"])
def test_pool_gradcheck(mode: str) -> None:
    ops = [
        _ops(2, k=2, seed=0).to(dtype=torch.float64),
        _ops(2, k=3, seed=1).to(dtype=torch.float64),
    ]
    x = _x(sum(o.num_verts for o in ops), 3).requires_grad_(True)
    assert torch.autograd.gradcheck(lambda a: global_pool(a, ops, mode), (x,))


def test_pool_follows_float32() -> None:
    ops = _ops().to(dtype=torch.float32)
    assert global_pool(torch.randn(ops.num_verts, 2), [ops], "mean+max").dtype == torch.float32


def test_pool_errors() -> None:
    ops = _ops()
    x = _x(ops.num_verts, 2)
    with pytest.raises(
        ValueError, match=r"mode must be one of \('mean', 'max', 'mean\+max'\), got 'sum'"
    ):
        global_pool(x, ops, "sum")
    with pytest.raises(ValueError, match=rf"x must have {2 * ops.num_verts} rows for meshes of"):
        global_pool(x, [ops, ops])
    with pytest.raises(ValueError, match=r"x must have shape \(V, C\), got \(\d+,\)"):
        global_pool(x[:, 0], ops)
    with pytest.raises(
        TypeError, match=r"x must be a floating point tensor \(V, C\), got torch.int64"
    ):
        global_pool(x.long(), ops)
    with pytest.raises(ValueError, match=r"x must be finite, got \d+ NaN"):
        global_pool(torch.where(torch.arange(x.shape[0])[:, None] == 0, float("nan"), x), ops)
    with pytest.raises(ValueError, match=r"at least one Operators, got an empty sequence"):
        global_pool(x, [])
    with pytest.raises(TypeError, match=r"sequence of Operators, got elements of type \['str'\]"):
        global_pool(x, ["mesh"])  # type: ignore[list-item]
    with pytest.raises(TypeError, match=r"ops must be Operators, PackedOperators or a sequence"):
        global_pool(x, 3)  # type: ignore[arg-type]
