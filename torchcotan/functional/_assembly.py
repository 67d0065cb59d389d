"""Sparse assembly on a ``SimplexMesh``'s pattern: coalesced values, products, the edge topology
when numba's thread pool is unavailable. Private: ``SimplexMesh`` is the interface."""

from __future__ import annotations

import warnings
from typing import TYPE_CHECKING, Any

import numpy as np
import torch
from torch import Tensor
from torch.autograd.function import FunctionCtx, once_differentiable

from .. import _backend
from . import _topology_numba as topo

if TYPE_CHECKING:
    from ..simplex_mesh import SimplexMesh


def edges_with_torch(
    simplices: Tensor, pa: np.ndarray, pb: np.ndarray, V: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``topo.build_edges`` by sorting (torch.unique), for processes that cannot use numba's
    thread pool; the same edges, order and pair map."""
    a, b = simplices[:, torch.from_numpy(pa)], simplices[:, torch.from_numpy(pb)]
    lo, hi = torch.minimum(a, b), torch.maximum(a, b)
    key = torch.where(lo == hi, V * V, lo * V + hi)  # a repeated vertex sorts last and is dropped
    uniq, inverse = torch.unique(key.reshape(-1), sorted=True, return_inverse=True)
    uniq = uniq[uniq < V * V]
    edges = torch.stack([uniq // V, uniq % V], dim=1) if V else uniq.new_zeros((0, 2))
    counts = torch.bincount(edges[:, 0], minlength=V)
    edge_ptr = torch.cat([counts.new_zeros(1), counts.cumsum(0)])
    pair_edge = inverse.reshape(a.shape)
    return edges.numpy(), np.ascontiguousarray(pair_edge.numpy()), edge_ptr.numpy()


def matrix_positions(
    edges: np.ndarray,
    edge_ptr: np.ndarray,
    lower_ptr: np.ndarray,
    lower_edge: np.ndarray,
    row_ptr: np.ndarray,
    device: torch.device,
) -> tuple[Tensor, Tensor, Tensor]:
    """Where each edge's upper and lower entry and each diagonal entry sit among the nnz values."""
    V = row_ptr.shape[0] - 1
    lower_count = np.diff(lower_ptr)
    diag_pos = row_ptr[:-1] + lower_count
    E = edges.shape[0]
    upper_pos = diag_pos[edges[:, 0]] + 1 + (np.arange(E) - edge_ptr[edges[:, 0]])
    lower_pos = np.empty(E, dtype=np.int64)
    rows = np.repeat(np.arange(V), lower_count)
    lower_pos[lower_edge] = row_ptr[rows] + (np.arange(E) - lower_ptr[rows])
    return tuple(torch.from_numpy(a).to(device) for a in (upper_pos, lower_pos, diag_pos))  # type: ignore[return-value]


class _AssembleRows(torch.autograd.Function):
    """Values (B, nnz) of a symmetric matrix from off-diagonal edge values and its diagonal."""

    @staticmethod
    def forward(
        ctx: FunctionCtx, off: Tensor, diag: Tensor | None, sign: float, mesh: SimplexMesh
    ) -> Tensor:
        ctx.sign, ctx.mesh, ctx.row_sum = sign, mesh, diag is None  # type: ignore[attr-defined]
        B = off.shape[0]
        out = np.empty((B, mesh.nnz), dtype=torch.empty(0, dtype=off.dtype).numpy().dtype)
        d = diag if diag is not None else off.new_zeros((1, 1))
        topo.assemble_rows(
            off.detach().contiguous().numpy(),
            d.detach().contiguous().numpy(),
            sign,
            diag is None,
            mesh._edge_ptr.numpy(),
            mesh._lower_ptr.numpy(),
            mesh._lower_edge.numpy(),
            mesh._row_ptr.numpy(),
            out,
        )
        return torch.from_numpy(out)

    @staticmethod
    @once_differentiable
    def backward(ctx: Any, gv: Tensor) -> tuple[Tensor | None, Tensor | None, None, None]:
        upper, lower, diag_pos = ctx.mesh._positions
        goff = ctx.sign * (gv[:, upper] + gv[:, lower])
        gdiag = gv[:, diag_pos]
        if ctx.row_sum:
            edges = ctx.mesh.edges
            goff = goff + gdiag[:, edges[:, 0]] + gdiag[:, edges[:, 1]]
            return goff, None, None, None
        return goff, gdiag, None, None


def assemble(mesh: SimplexMesh, off: Tensor, diag: Tensor | None, sign: float) -> Tensor:
    """Coalesced values (B, nnz): sign * off on the edges, diag (or the row sums of off) on it."""
    if _backend.uses_numba(off):
        return _AssembleRows.apply(off.contiguous(), diag, sign, mesh)
    upper, lower, diag_pos = mesh._positions
    if diag is None:
        edges = mesh.edges
        diag = off.new_zeros((off.shape[0], mesh.num_verts))
        diag = diag.index_add(1, edges[:, 0], off).index_add(1, edges[:, 1], off)
    vals = off.new_zeros((off.shape[0], mesh.nnz))
    vals = vals.index_copy(1, upper, sign * off).index_copy(1, lower, sign * off)
    return vals.index_copy(1, diag_pos, diag)


class ApplyLaplacian(torch.autograd.Function):
    """Y = L(w) X with a sparse CSR product; the weight gradient stays on the edges."""

    @staticmethod
    def forward(ctx: FunctionCtx, w: Tensor, X: Tensor, mesh: SimplexMesh) -> Tensor:
        ctx.save_for_backward(w, X)
        ctx.mesh = mesh  # type: ignore[attr-defined]
        with torch.no_grad():
            return _csr_matmul(mesh, w, X)

    @staticmethod
    @once_differentiable
    def backward(ctx: Any, gY: Tensor) -> tuple[Tensor | None, Tensor | None, None]:
        w, X = ctx.saved_tensors
        mesh = ctx.mesh
        gw = gX = None
        if ctx.needs_input_grad[1]:
            gX = _csr_matmul(mesh, w, gY)  # L is symmetric
            if X.shape[0] == 1 and gX.shape[0] > 1:
                gX = gX.sum(0, keepdim=True)
        if ctx.needs_input_grad[0]:
            lo, hi = mesh.edges[:, 0], mesh.edges[:, 1]
            dY = gY.index_select(1, lo) - gY.index_select(1, hi)
            dX = X.index_select(1, lo) - X.index_select(1, hi)
            gw = (dY * dX).sum(-1)
            if gw.shape[0] != w.shape[0]:
                gw = gw.sum(0, keepdim=True)
        return gw, gX, None


def _csr_matmul(mesh: SimplexMesh, w: Tensor, X: Tensor) -> Tensor:
    """L(w) @ X for w (B, E) and X (B', V, C), B' in (1, B), as (max(B, B'), V, C)."""
    values = assemble(mesh, w.detach(), None, sign=-1.0)
    V = mesh.num_verts
    B = max(values.shape[0], X.shape[0])
    out = []
    for b in range(B):
        vals = values[min(b, values.shape[0] - 1)]
        x = X[min(b, X.shape[0] - 1)].to(vals.dtype)
        if _backend.uses_numba(vals):
            y = np.empty(tuple(x.shape), dtype=vals.numpy().dtype)
            topo.csr_matmul(
                mesh._row_ptr.numpy(),
                mesh._indices[1].numpy(),
                vals.numpy(),
                x.detach().contiguous().numpy(),
                y,
            )
            out.append(torch.from_numpy(y))
        else:
            with warnings.catch_warnings():
                warnings.filterwarnings("ignore", message="Sparse CSR tensor support is in beta")
                L = torch.sparse_csr_tensor(
                    mesh._row_ptr.to(vals.device),
                    mesh._indices[1],
                    vals,
                    (V, V),
                    check_invariants=False,
                )
            out.append(L @ x)
    return torch.stack(out)
