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

if TYPE_CHECKING:
    from ..simplex_mesh import SimplexMesh


class CholeskyFactor:
    """A sparse Cholesky factorisation of one SPD matrix on a ``SimplexMesh``'s pattern.

    Solves run on the CPU (cholespy/CHOLMOD) in the values' precision, float32 or float64;
    tensors on other devices are moved there and back. ``matches(values)`` tells whether this
    factor is of exactly these values, which is what makes reuse across calls safe.
    """

    def __init__(self, mesh: SimplexMesh, values: Tensor) -> None:
        import cholespy

        if values.shape != (mesh.nnz,):
            raise ValueError(f"values must have shape ({mesh.nnz},), got {tuple(values.shape)}")
        self.values = values.detach().clone()
        vals = self.values.cpu()
        diag = vals[mesh._positions[2].cpu()]
        if mesh.num_verts and not bool((diag > 0).all()):
            bad = int((diag <= 0).nonzero()[0])
            raise ValueError(
                "the matrix must be symmetric positive definite, got a non-positive diagonal "
                f"entry at vertex {bad} (an unreferenced vertex has zero mass and no edges)"
            )
        solver_type = {
            torch.float64: cholespy.CholeskySolverD,
            torch.float32: cholespy.CholeskySolverF,
        }
        if vals.dtype not in solver_type:
            raise TypeError(f"sparse solves take float32 or float64 values, got {vals.dtype}")
        self._solver = solver_type[vals.dtype](
            mesh.num_verts,
            mesh._row_ptr.numpy().astype(np.int32),
            mesh._indices[1].cpu().numpy().astype(np.int32),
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


def cached_factor(mesh: SimplexMesh, values: Tensor, slot: str = "default") -> CholeskyFactor:
    """The factor of ``values``, reused while the values are unchanged (one per mesh, slot, dtype)."""
    cache: dict[Any, CholeskyFactor] = mesh.__dict__.setdefault("_factor_cache", {})
    key = (slot, values.dtype, values.device)
    factor = cache.get(key)
    if factor is None or not factor.matches(values):
        factor = CholeskyFactor(mesh, values)
        cache[key] = factor
    return factor


class _SPDSolve(torch.autograd.Function):
    @staticmethod
    def forward(
        ctx: FunctionCtx, values: Tensor, B: Tensor, mesh: SimplexMesh, slot: str
    ) -> Tensor:
        factor = cached_factor(mesh, values, slot)
        X = factor.solve(B).to(B.dtype)
        ctx.save_for_backward(X)
        ctx.factor, ctx.mesh = factor, mesh  # type: ignore[attr-defined]
        return X

    @staticmethod
    @once_differentiable
    def backward(ctx: Any, Xbar: Tensor) -> tuple[Tensor | None, Tensor | None, None, None]:
        (X,) = ctx.saved_tensors
        Bbar = ctx.factor.solve(Xbar).to(Xbar.dtype)
        gvals = None
        if ctx.needs_input_grad[0]:
            rows, cols = ctx.mesh._indices
            b2, x2 = (Bbar, X) if Bbar.ndim == 2 else (Bbar[:, None], X[:, None])
            gvals = -(b2.index_select(0, rows) * x2.index_select(0, cols)).sum(-1)
        return gvals, Bbar if ctx.needs_input_grad[1] else None, None, None


def spd_solve(mesh: SimplexMesh, values: Tensor, B: Tensor, slot: str = "default") -> Tensor:
    """Solve A X = B for the SPD matrix A with ``values`` (nnz,) on ``mesh``'s pattern of L.

    Differentiable with respect to ``values`` and ``B``; the factorisation is cached on the mesh
    (per ``slot`` and dtype) and reused for as long as the values are unchanged, including by the
    backward pass.

    Args:
        mesh: the connectivity; ``values`` are in the order of ``mesh.cotan_laplacian(...)``'s.
        values: (nnz,) matrix values, e.g. ``mass + t * L`` on the pattern.
        B: (V,) or (V, C) right-hand sides.

    Returns:
        X with the shape, dtype and device of B.
    """
    if not isinstance(B, Tensor) or not B.is_floating_point():
        raise TypeError(f"B must be a floating tensor, got {type(B).__name__}")
    if B.ndim not in (1, 2) or B.shape[0] != mesh.num_verts:
        raise ValueError(
            f"B must have shape ({mesh.num_verts},) or ({mesh.num_verts}, C), got {tuple(B.shape)}"
        )
    return _SPDSolve.apply(values, B, mesh, slot)
