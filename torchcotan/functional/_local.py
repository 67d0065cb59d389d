"""Private autograd Functions for per-simplex quantities, and their backend dispatch.

Each Function saves only its inputs and recomputes the local factorisation in backward, so no
graph of intermediates is kept: memory is O(S) for the inputs and the output.
"""

from __future__ import annotations

from typing import Any

import numba
import numpy as np
import torch
from torch import Tensor
from torch.autograd.function import FunctionCtx, once_differentiable

from .. import _backend
from . import _kernels_numba as nbk
from . import _kernels_torch as tk
from .edges import pair_index_table, simplex_edge_order


def degeneracy_tol(dtype: torch.dtype) -> float:
    """Relative volume sqrt(det G) / prod |e_a| at or below which a simplex counts as degenerate."""
    return 8.0 * torch.finfo(dtype).eps


def _np(t: Tensor) -> np.ndarray:
    return t.detach().contiguous().numpy()


def _np_pairs(n: int) -> tuple[np.ndarray, np.ndarray]:
    order = simplex_edge_order(n).numpy()
    return np.ascontiguousarray(order[:, 0]), np.ascontiguousarray(order[:, 1])


# (n, m) -> unrolled kernel; other shapes take the generic loops.
_SPECIALISED_EDGE_WEIGHTS = {
    (2, 3): nbk.edge_weights_forward_tri3,
    (3, 3): nbk.edge_weights_forward_tet3,
}
_SPECIALISED_VOLUMES = {(2, 3): nbk.volumes_forward_tri3, (3, 3): nbk.volumes_forward_tet3}


def _num_parts(S: int) -> int:
    """Slabs for the deterministic parallel scatter: one per thread, none idle on small meshes."""
    return max(1, min(numba.get_num_threads(), S // 4096))


def edge_weights(
    verts: Tensor, simplices: Tensor, pair_edge: Tensor, num_edges: int, tol: float
) -> Tensor:
    """Cotan weights summed onto the edges, (B, E); pair_edge (S, P) maps local pairs to edges.

    Pairs mapped to index num_edges (a repeated vertex) are dropped.
    """
    B = verts.shape[0]
    if not _backend.uses_numba(verts):
        w, _ = tk.weights_forward(verts, simplices, tol)
        out = w.new_zeros((B, num_edges + 1))
        out.index_add_(1, pair_edge.reshape(-1), w.reshape(B, -1))
        return out[:, :num_edges]
    v, s = _np(verts), _np(simplices)
    pa, pb = _np_pairs(s.shape[1] - 1)
    partial = np.zeros((_num_parts(s.shape[0]), B, num_edges + 1), dtype=v.dtype)
    kernel = _SPECIALISED_EDGE_WEIGHTS.get((s.shape[1] - 1, v.shape[2]), nbk.edge_weights_forward)
    kernel(v, s, _np(pair_edge), pa, pb, tol, partial)
    total = partial[0] if partial.shape[0] == 1 else partial.sum(0)
    return torch.from_numpy(total[:, :num_edges])


def edge_weights_backward(
    verts: Tensor, simplices: Tensor, pair_edge: Tensor, tol: float, wbar: Tensor
) -> Tensor:
    """Gradient (B, V, m) of <wbar, edge_weights(verts)> with respect to verts."""
    B, V, m = verts.shape
    wbar = torch.cat([wbar, wbar.new_zeros((B, 1))], dim=1)  # the dropped-pair slot
    if not _backend.uses_numba(verts):
        local_bar = wbar[:, pair_edge]
        local = tk.weights_backward(verts, simplices, tol, local_bar)
        return _scatter_to_verts(local, simplices, V)
    v, s = _np(verts), _np(simplices)
    pa, pb = _np_pairs(s.shape[1] - 1)
    partial = np.zeros((_num_parts(s.shape[0]), B, V, m), dtype=v.dtype)
    nbk.edge_weights_backward(v, s, _np(pair_edge), pa, pb, tol, _np(wbar.to(verts.dtype)), partial)
    return torch.from_numpy(partial[0] if partial.shape[0] == 1 else partial.sum(0))


def volumes_forward(verts: Tensor, simplices: Tensor, tol: float) -> Tensor:
    if not _backend.uses_numba(verts):
        return tk.volumes_forward(verts, simplices, tol)
    v, s = _np(verts), _np(simplices)
    vol = np.empty((v.shape[0], s.shape[0]), dtype=v.dtype)
    kernel = _SPECIALISED_VOLUMES.get((s.shape[1] - 1, v.shape[2]), nbk.volumes_forward)
    kernel(v, s, tol, vol)
    return torch.from_numpy(vol)


def volumes_backward(verts: Tensor, simplices: Tensor, tol: float, volbar: Tensor) -> Tensor:
    """The note's eq. (1) applied to volbar (B, S): gradient (B, V, m)."""
    B, V, m = verts.shape
    if not _backend.uses_numba(verts):
        return _scatter_to_verts(tk.volumes_backward(verts, simplices, tol, volbar), simplices, V)
    v, s = _np(verts), _np(simplices)
    pa, pb = _np_pairs(s.shape[1] - 1)
    partial = np.zeros((_num_parts(s.shape[0]), B, V, m), dtype=v.dtype)
    nbk.volumes_backward(v, s, pa, pb, tol, _np(volbar.to(verts.dtype)), partial)
    return torch.from_numpy(partial[0] if partial.shape[0] == 1 else partial.sum(0))


def _scatter_to_verts(local: Tensor, simplices: Tensor, num_verts: int) -> Tensor:
    """Sum per-simplex vertex gradients (B, S, k, m) into (B, V, m)."""
    B, S, k, m = local.shape
    out = local.new_zeros((B, num_verts, m))
    return out.index_add_(1, simplices.reshape(-1), local.reshape(B, S * k, m))


class EdgeWeights(torch.autograd.Function):
    """verts (B, V, m) -> cotan edge weights (B, E); backward from MATH.md, no graph kept."""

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
        return edge_weights(verts, simplices, pair_edge, num_edges, tol)

    @staticmethod
    @once_differentiable
    def backward(ctx: Any, wbar: Tensor) -> tuple[Tensor | None, None, None, None, None]:
        verts, simplices, pair_edge = ctx.saved_tensors
        if not ctx.needs_input_grad[0]:
            return None, None, None, None, None
        grad = edge_weights_backward(verts, simplices, pair_edge, ctx.tol, wbar.contiguous())
        return grad, None, None, None, None


class SimplexVolumes(torch.autograd.Function):
    """verts (B, V, m) -> volumes (B, S); backward is the note's eq. (1), the cotan formula."""

    @staticmethod
    def forward(ctx: FunctionCtx, verts: Tensor, simplices: Tensor, tol: float) -> Tensor:
        ctx.save_for_backward(verts, simplices)
        ctx.tol = tol  # type: ignore[attr-defined]
        return volumes_forward(verts, simplices, tol)

    @staticmethod
    @once_differentiable
    def backward(ctx: Any, volbar: Tensor) -> tuple[Tensor | None, None, None]:
        verts, simplices = ctx.saved_tensors
        if not ctx.needs_input_grad[0]:
            return None, None, None
        return volumes_backward(verts, simplices, ctx.tol, volbar.contiguous()), None, None


def intrinsic_forward(sq: Tensor, n: int, tol: float) -> tuple[Tensor, Tensor, Tensor]:
    """Pair weights (B, S, P), volumes (B, S) and status (B, S) from squared lengths (B, S, P)."""
    if not _backend.uses_numba(sq):
        return tk.intrinsic_forward(sq, n, tol)
    s = _np(sq)
    pa, pb = _np_pairs(n)
    pidx = np.asarray(pair_index_table(n), dtype=np.int64)
    w = np.empty(s.shape, dtype=s.dtype)
    vol = np.empty(s.shape[:2], dtype=s.dtype)
    status = np.empty(s.shape[:2], dtype=np.int8)
    nbk.intrinsic_forward(s, pa, pb, pidx, tol, w, vol, status)
    return torch.from_numpy(w), torch.from_numpy(vol), torch.from_numpy(status)


def _raise_if_not_realisable(status: Tensor) -> None:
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
        w, _, status = intrinsic_forward(sq, n, tol)
        _raise_if_not_realisable(status)
        ctx.save_for_backward(sq)
        ctx.n, ctx.tol = n, tol  # type: ignore[attr-defined]
        return w

    @staticmethod
    @once_differentiable
    def backward(ctx: Any, wbar: Tensor) -> tuple[Tensor | None, None, None]:
        (sq,) = ctx.saved_tensors
        if not ctx.needs_input_grad[0]:
            return None, None, None
        if _backend.uses_numba(sq):
            s = _np(sq)
            pa, pb = _np_pairs(ctx.n)
            pidx = np.asarray(pair_index_table(ctx.n), dtype=np.int64)
            out = np.empty(s.shape, dtype=s.dtype)
            nbk.intrinsic_backward(s, pa, pb, pidx, ctx.tol, _np(wbar.to(sq.dtype)), out)
            return torch.from_numpy(out), None, None
        return tk.intrinsic_backward(sq, ctx.n, ctx.tol, wbar), None, None


class IntrinsicVolumes(torch.autograd.Function):
    """Squared edge lengths (B, S, P) -> volumes (B, S); backward dV/d(l_ab^2) = w_ab / 2."""

    @staticmethod
    def forward(ctx: FunctionCtx, sq: Tensor, n: int, tol: float) -> Tensor:
        _, vol, status = intrinsic_forward(sq, n, tol)
        _raise_if_not_realisable(status)
        ctx.save_for_backward(sq)
        ctx.n, ctx.tol = n, tol  # type: ignore[attr-defined]
        return vol

    @staticmethod
    @once_differentiable
    def backward(ctx: Any, volbar: Tensor) -> tuple[Tensor | None, None, None]:
        # The intrinsic eq. (1): dV/dG = V/2 G^{-1} with G_ab = (l_0a + l_0b - l_ab)/2 gives
        # dV/d(l_ab^2) = w_ab / 2 for every local edge ab, w the pair weight.
        (sq,) = ctx.saved_tensors
        if not ctx.needs_input_grad[0]:
            return None, None, None
        w, _, _ = intrinsic_forward(sq, ctx.n, ctx.tol)
        return 0.5 * volbar[..., None] * w, None, None
