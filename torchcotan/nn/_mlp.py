"""The MLP of a DiffusionNet block as one autograd Function, and a fast dropout mask.

``Linear, (ReLU, Dropout, Linear)*`` written out by hand. At the 1,000-20,000 vertices of a mesh
dataset every pass over a (V, C) tensor costs about as much as a small matrix product, so the
Function makes as few as it can:

- the first layer takes its input in parts (``[x, diffused x, gradient features]``) and multiplies
  each by its block of columns of W_1: no concatenated copy, and no slicing of its gradient;
- ReLU and dropout act in place on the fresh output of the layer before (clamp, then multiply by
  a 0/1 mask), and the dropout scale 1 / (1 - p) is folded into the next product (its ``alpha``,
  and a scaled (C, C) weight in backward) instead of a pass over (V, C);
- backward keeps only the input of every linear layer: ReLU and dropout passed exactly where it
  is positive, which is the mask of both (zero where ``h <= 0`` or dropped).

The autograd graph of the same layers holds about twice as many (V, C) tensors and runs a dozen
more elementwise kernels per layer.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from typing import Any

import torch
from torch import Tensor
from torch.autograd.function import FunctionCtx

from .. import _backend
from .._autograd import differentiable_once
from ..kernels.torch_ops import WORD_INTS, word_bits


@functools.lru_cache(maxsize=64)
def _bit_pattern(dtype: torch.dtype, ints: torch.dtype, scale: float) -> int:
    """The bits of ``scale`` in ``dtype``, read as the integer type of its width (cached: one
    tensor round trip per dtype and scale, not per mask)."""
    return int(torch.tensor([scale], dtype=dtype).view(ints).item())


def dropout_keep(like: Tensor, p: float, scale: float = 1.0) -> Tensor:
    """A dropout keep-mask shaped like ``like``, of its dtype: ``scale`` with probability 1 - p,
    else 0, independent entries drawn from torch's default generator (``torch.manual_seed``
    fixes it). ``dropout_keep(x, p, 1 / (1 - p)) * x`` is dropout.

    For p = 0.5 (DiffusionNet's rate) the entries are the bits of random 64-bit words, one
    generator call per 64 entries, each bit times the bit pattern of ``scale`` read as a float
    (0 or scale, exactly): about 5x faster on the CPU than the one uniform float per entry that
    ``torch.rand_like`` draws, and 20x faster than the Bernoulli sampler of
    ``torch.nn.functional.dropout``. Other rates compare uniform floats with p. Float tensors
    only; no boolean tensors, whose kernels are several times slower than float ones on the CPU.
    """
    size = like.element_size()
    if p == 0.5 and size in WORD_INTS:
        bits = word_bits(random_words(like.numel(), like.device), like)  # all bits uniform
        pattern = _bit_pattern(like.dtype, WORD_INTS[size], float(scale))
        return bits.mul_(pattern).view(like.dtype).view(like.shape)
    return torch.rand_like(like).ge_(p).mul_(scale)


def random_words(n: int, device: torch.device) -> Tensor:
    """(ceil(n / 64),) int64 words of uniform random bits from torch's default generator: the
    bits of a p = 0.5 dropout mask of n entries (entry i keeps bit i % 64 of word i // 64)."""
    return torch.empty((n + 63) // 64, dtype=torch.int64, device=device).random_(-(2**63), None)


def relu_dropout_(h: Tensor, p: float) -> Tensor:
    """In place: ``relu(h)``, then zero each entry with probability p (no 1 / (1 - p) scale: the
    caller folds it into the next product). The mask is ``dropout_keep``'s, from the same draws
    (``torch.manual_seed`` gives the same mask either way); for p = 0.5 on a contiguous CPU
    float32 / float64 h, one fused pass of the backend's kernel instead of five torch passes."""
    if p == 0.0:
        return h.clamp_min_(0.0)
    if p == 0.5 and h.is_contiguous() and h.element_size() in WORD_INTS:
        kernels = _backend.select_or_torch(h)
        return kernels.relu_dropout_bits_(h, random_words(h.numel(), h.device))
    return h.clamp_min_(0.0).mul_(dropout_keep(h, p))


class _MiniMLP(torch.autograd.Function):
    """y = W_L r(... r(sum_j W_1j x_j + b_1) ...) + b_L, r(h) = dropout(relu(h)), fresh masks."""

    @staticmethod
    def forward(
        ctx: FunctionCtx, rates: tuple[float, ...], num_parts: int, *tensors: Tensor
    ) -> Tensor:
        parts, params = tensors[:num_parts], tensors[num_parts:]
        weights, biases = params[0::2], params[1::2]
        scales = tuple(1.0 / (1.0 - p) for p in rates)  # one per hidden layer
        # the first layer: its weight's column blocks, one per part
        blocks, start = [], 0
        for x in parts:
            blocks.append(weights[0][:, start : start + x.shape[1]])
            start += x.shape[1]
        h = torch.addmm(biases[0], parts[0], blocks[0].T)
        for x, w in zip(parts[1:], blocks[1:], strict=True):
            h.addmm_(x, w.T)
        inputs = []
        for w, b, p, scale in zip(weights[1:], biases[1:], rates, scales, strict=True):
            relu_dropout_(h, p)
            inputs.append(h)
            h = torch.addmm(b, h, w.T, alpha=scale)
        ctx.save_for_backward(*parts, *inputs, *weights)
        ctx.num_parts, ctx.scales = num_parts, scales  # type: ignore[attr-defined]
        return h

    @staticmethod
    @differentiable_once
    def backward(ctx: Any, grad: Tensor) -> tuple[Tensor | None, ...]:
        P, scales = ctx.num_parts, ctx.scales
        saved = ctx.saved_tensors
        L = (len(saved) - P + 1) // 2  # linear layers
        parts, inputs, weights = saved[:P], saved[P : P + L - 1], saved[P + L - 1 :]
        need = ctx.needs_input_grad[2:]
        need_parts, need_w, need_b = need[:P], need[P::2], need[P + 1 :: 2]
        gw: list[Tensor | None] = [None] * L
        gb: list[Tensor | None] = [None] * L
        g = grad.contiguous()
        for i in range(L - 1, 0, -1):
            scale = scales[i - 1]
            gb[i] = g.sum(0) if need_b[i] else None
            gw[i] = torch.mm(g.T, inputs[i - 1]).mul_(scale) if need_w[i] else None
            # through dropout and ReLU: the saved input is > 0 exactly where both passed
            g = torch.mm(g, weights[i] * scale if scale != 1.0 else weights[i])
            g = torch.ops.aten.threshold_backward(g, inputs[i - 1], 0.0)
        gb[0] = g.sum(0) if need_b[0] else None
        gparts: list[Tensor | None] = []
        blocks, start = [], 0
        for x, needed in zip(parts, need_parts, strict=True):
            w = weights[0][:, start : start + x.shape[1]]
            start += x.shape[1]
            blocks.append(torch.mm(g.T, x) if need_w[0] else None)
            gparts.append(torch.mm(g, w) if needed else None)
        gw[0] = torch.cat(blocks, 1) if need_w[0] else None  # type: ignore[arg-type]
        params = [t for pair in zip(gw, gb, strict=True) for t in pair]
        return (None, None, *gparts, *params)


def mini_mlp(
    parts: Sequence[Tensor],
    weights: Sequence[Tensor],
    biases: Sequence[Tensor],
    p: float | Sequence[float],
) -> Tensor:
    """``Linear(W_1, b_1), (ReLU, Dropout(p), Linear(W_i, b_i))*`` on the concatenation of
    ``parts`` along their last dimension, without concatenating them.

    parts: tensors (..., C_j) with the same leading shape, sum C_j = W_1's input width.
    weights, biases: ``torch.nn.Linear``'s, (out, in) and (out,). p: the dropout rate before
    every layer but the first (0 for evaluation), or one rate per such layer. Returns
    (..., C_out). Differentiable once with respect to the parts and every weight and bias.
    """
    rates = (float(p),) * (len(weights) - 1) if isinstance(p, int | float) else tuple(p)
    if len(rates) != len(weights) - 1 or not all(0.0 <= r < 1.0 for r in rates):
        raise ValueError(
            f"mini_mlp: p must be one rate or {len(weights) - 1} rates in [0, 1), got {p!r}"
        )
    widths = [int(x.shape[-1]) for x in parts]
    if sum(widths) != weights[0].shape[1]:
        raise ValueError(
            f"mini_mlp: parts of widths {widths} ({sum(widths)}), the first layer takes "
            f"{weights[0].shape[1]}"
        )
    lead = parts[0].shape[:-1]
    flat = [x.reshape(-1, x.shape[-1]) for x in parts]
    params = [t for pair in zip(weights, biases, strict=True) for t in pair]
    out: Tensor = _MiniMLP.apply(rates, len(flat), *flat, *params)
    return out.view(*lead, out.shape[-1])
