"""Autograd Functions of the per-simplex quantities; each runs the kernels of ``_backend.select``.

Each Function saves only its inputs and recomputes the local factorisation in backward, so no
graph of intermediates is kept: memory is O(S) for the inputs and the output. The backward
formulas are those of ``docs/MATH.md`` (the volume gradient is the note's eq. (1)).
Shapes: verts (B, V, m), simplices (S, n + 1), pair_edge (S, P), sq (B, S, P), P = n(n+1)/2.
"""

from __future__ import annotations

from typing import Any

import torch
from torch import Tensor
from torch.autograd.function import FunctionCtx

from .. import _backend
from .._autograd import differentiable_once


class EdgeWeights(torch.autograd.Function):
    """verts (B, V, m) -> cotan edge weights (B, E); pairs mapped to E (a repeated vertex) drop."""

    @staticmethod
    def forward(
        ctx: FunctionCtx,
        verts: Tensor,
        simplices: Tensor,
        pair_edge: Tensor,
        num_edges: int,
        tol: float,
    ) -> Tensor:
        ctx.save_for_backward(verts, simplices, pair_edge)
        ctx.tol = tol  # type: ignore[attr-defined]
        return _backend.select(verts).edge_weights(verts, simplices, pair_edge, num_edges, tol)

    @staticmethod
    @differentiable_once
    def backward(ctx: Any, wbar: Tensor) -> tuple[Tensor | None, None, None, None, None]:
        verts, simplices, pair_edge = ctx.saved_tensors
        if not ctx.needs_input_grad[0]:
            return None, None, None, None, None
        kernels = _backend.select(verts)
        grad = kernels.edge_weights_backward(
            verts, simplices, pair_edge, ctx.tol, wbar.to(verts.dtype).contiguous()
        )
        return grad, None, None, None, None


class SimplexVolumes(torch.autograd.Function):
    """verts (B, V, m) -> volumes (B, S); backward is the note's eq. (1), the cotan formula."""

    @staticmethod
    def forward(ctx: FunctionCtx, verts: Tensor, simplices: Tensor, tol: float) -> Tensor:
        ctx.save_for_backward(verts, simplices)
        ctx.tol = tol  # type: ignore[attr-defined]
        return _backend.select(verts).volumes(verts, simplices, tol)

    @staticmethod
    @differentiable_once
    def backward(ctx: Any, volbar: Tensor) -> tuple[Tensor | None, None, None]:
        verts, simplices = ctx.saved_tensors
        if not ctx.needs_input_grad[0]:
            return None, None, None
        kernels = _backend.select(verts)
        return kernels.volumes_backward(verts, simplices, ctx.tol, volbar.contiguous()), None, None


def raise_if_not_realisable(status: Tensor) -> None:
    """A clear error for squared lengths that no Euclidean simplex has (status 2)."""
    bad = (status == 2).nonzero()
    if bad.numel():
        b, s = (int(x) for x in bad[0])
        raise ValueError(
            "sq_lengths must be realisable in Euclidean space (triangle / Cayley-Menger "
            f"inequalities), got {bad.shape[0]} simplices that are not, the first is simplex {s}"
            + (f" of batch {b}" if status.shape[0] > 1 else "")
        )


class IntrinsicPairWeights(torch.autograd.Function):
    """Squared edge lengths (B, S, P) -> pair weights (B, S, P)."""

    @staticmethod
    def forward(ctx: FunctionCtx, sq: Tensor, n: int, tol: float) -> Tensor:
        w, _, status = _backend.select(sq).intrinsic(sq, n, tol)
        raise_if_not_realisable(status)
        ctx.save_for_backward(sq)
        ctx.n, ctx.tol = n, tol  # type: ignore[attr-defined]
        return w

    @staticmethod
    @differentiable_once
    def backward(ctx: Any, wbar: Tensor) -> tuple[Tensor | None, None, None]:
        (sq,) = ctx.saved_tensors
        if not ctx.needs_input_grad[0]:
            return None, None, None
        return _backend.select(sq).intrinsic_backward(sq, ctx.n, ctx.tol, wbar), None, None


class IntrinsicVolumes(torch.autograd.Function):
    """Squared edge lengths (B, S, P) -> volumes (B, S); backward dV/d(l_ab^2) = w_ab / 2."""

    @staticmethod
    def forward(ctx: FunctionCtx, sq: Tensor, n: int, tol: float) -> Tensor:
        _, vol, status = _backend.select(sq).intrinsic(sq, n, tol)
        raise_if_not_realisable(status)
        ctx.save_for_backward(sq)
        ctx.n, ctx.tol = n, tol  # type: ignore[attr-defined]
        return vol

    @staticmethod
    @differentiable_once
    def backward(ctx: Any, volbar: Tensor) -> tuple[Tensor | None, None, None]:
        # The intrinsic eq. (1): dV/dG = V/2 G^{-1} with G_ab = (l_0a + l_0b - l_ab)/2 gives
        # dV/d(l_ab^2) = w_ab / 2 for every local edge ab, w the pair weight.
        (sq,) = ctx.saved_tensors
        if not ctx.needs_input_grad[0]:
            return None, None, None
        w, _, _ = _backend.select(sq).intrinsic(sq, ctx.n, ctx.tol)
        return 0.5 * volbar[..., None] * w, None, None
