"""Differentiable sparse SPD solves on a mesh's matrix pattern, by sparse Cholesky (cholespy).

The matrices are those torchcotan assembles: values on the coalesced pattern of L (edges plus the
diagonal), e.g. ``M + t L``. Backward follows X = A^{-1} B: ``Bbar = A^{-1} Xbar`` with the same
factorisation (A is symmetric) and ``Abar_ij = -Bbar_i . X_j`` on the pattern only, so the
gradient reaches B and, through the values, ``verts`` and ``t`` without any dense matrix.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np
import torch
from torch import Tensor
from torch.autograd.function import FunctionCtx, once_differentiable

from .pattern import SparsityPattern

if TYPE_CHECKING:
    from ..simplex_mesh import SimplexMesh


def as_pattern(where: SimplexMesh | SparsityPattern) -> SparsityPattern:
    return where if isinstance(where, SparsityPattern) else where.pattern


class CholeskyFactor:
    """A sparse Cholesky factorisation of one SPD matrix on a ``SparsityPattern``.

    Solves run on the CPU (cholespy/CHOLMOD) in the values' precision, float32 or float64;
    tensors on other devices are moved there and back. ``matches(values)`` tells whether this
    factor is of exactly these values, which is what makes reuse across calls safe.
    """

    def __init__(self, pattern: SparsityPattern, values: Tensor) -> None:
        import cholespy

        if values.shape != (pattern.nnz,):
            raise ValueError(f"values must have shape ({pattern.nnz},), got {tuple(values.shape)}")
        self.values = values.detach().clone()
        vals = self.values.cpu()
        diag = vals[pattern.diag_pos.cpu()]
        if pattern.num_verts and not bool((diag > 0).all()):
            bad = int((diag <= 0).nonzero()[0])
            raise ValueError(
                "the matrix must be symmetric positive definite, got a non-positive diagonal "
                f"entry at vertex {bad} (a vertex with zero mass and no edges: unreferenced, or all its simplices degenerate)"
            )
        solver_type = {
            torch.float64: cholespy.CholeskySolverD,
            torch.float32: cholespy.CholeskySolverF,
        }
        if vals.dtype not in solver_type:
            raise TypeError(f"sparse solves take float32 or float64 values, got {vals.dtype}")
        self._solver = solver_type[vals.dtype](
            pattern.num_verts,
            pattern.row_ptr.numpy().astype(np.int32),
            pattern.indices[1].cpu().numpy().astype(np.int32),
            vals.numpy(),
            cholespy.MatrixType.CSR,
        )

    def matches(self, values: Tensor) -> bool:
        v = values.detach()
        return (
            v.shape == self.values.shape
            and v.dtype == self.values.dtype
            and v.device == self.values.device
            and bool(torch.equal(v, self.values))
        )

    def solve(self, B: Tensor) -> Tensor:
        """A^{-1} B for B (V,) or (V, C)."""
        b = B.detach().to(device="cpu", dtype=self.values.dtype).contiguous()
        x = torch.empty_like(b)
        if b.numel():
            self._solver.solve(b.numpy(), x.numpy())
        return x.to(B.device)


def cached_factor(
    where: SimplexMesh | SparsityPattern, values: Tensor, slot: str = "default"
) -> CholeskyFactor:
    """The factor of ``values``, reused while they are unchanged (one per pattern, slot, dtype)."""
    pattern = as_pattern(where)
    key = (slot, values.dtype, values.device)
    factor = pattern.factors.get(key)
    if factor is None or not factor.matches(values):
        factor = CholeskyFactor(pattern, values)
        pattern.factors[key] = factor
    return factor


class _SPDSolve(torch.autograd.Function):
    @staticmethod
    def forward(
        ctx: FunctionCtx,
        values: Tensor,
        B: Tensor,
        pattern: SparsityPattern,
        factor: CholeskyFactor,
        keep: bool,
    ) -> Tensor:
        X = factor.solve(B).to(B.dtype)
        ctx.save_for_backward(X, values)
        # keep=False frees the factorisation now and refactors in backward: memory for time
        ctx.factor, ctx.pattern = (factor if keep else None), pattern  # type: ignore[attr-defined]
        return X

    @staticmethod
    @once_differentiable
    def backward(ctx: Any, Xbar: Tensor) -> tuple[Tensor | None, Tensor | None, None, None, None]:
        X, values = ctx.saved_tensors
        factor = ctx.factor if ctx.factor is not None else CholeskyFactor(ctx.pattern, values)
        Bbar = factor.solve(Xbar).to(Xbar.dtype)
        gvals = None
        if ctx.needs_input_grad[0]:
            rows, cols = ctx.pattern.indices
            b2, x2 = (Bbar, X) if Bbar.ndim == 2 else (Bbar[:, None], X[:, None])
            gvals = -(b2.index_select(0, rows) * x2.index_select(0, cols)).sum(-1)
        return gvals, Bbar if ctx.needs_input_grad[1] else None, None, None, None


def spd_solve(
    where: SimplexMesh | SparsityPattern,
    values: Tensor,
    B: Tensor,
    slot: str = "default",
    factor: CholeskyFactor | None = None,
    keep: bool = True,
) -> Tensor:
    """Solve A X = B for the SPD matrix A with ``values`` (nnz,) on a mesh's pattern of L.

    Differentiable with respect to ``values`` and ``B``. By default the factorisation is cached
    on the pattern (per ``slot`` and dtype), reused while the values are unchanged, and kept for
    the backward pass. ``keep=False`` (with a ``factor`` made by the caller, or a fresh one) holds
    no factorisation after the call: backward factors again, trading time for memory when many
    distinct matrices are solved (per-channel diffusion on large meshes).

    Args:
        where: a ``SimplexMesh`` or its ``SparsityPattern``; ``values`` are in the order of
            ``mesh.cotan_laplacian(...).values()``.
        values: (nnz,) matrix values, e.g. ``mass + t * L`` on the pattern.
        B: (V,) or (V, C) right-hand sides.
        factor: a ``CholeskyFactor`` of exactly these values, to reuse.

    Returns:
        X with the shape, dtype and device of B.
    """
    if not isinstance(B, Tensor) or not B.is_floating_point():
        raise TypeError(f"B must be a floating tensor, got {type(B).__name__}")
    pattern = as_pattern(where)
    V = pattern.num_verts
    if B.ndim not in (1, 2) or B.shape[0] != V:
        raise ValueError(f"B must have shape ({V},) or ({V}, C), got {tuple(B.shape)}")
    if factor is None:
        factor = cached_factor(pattern, values, slot) if keep else CholeskyFactor(pattern, values)
    return _SPDSolve.apply(values, B, pattern, factor, keep)
