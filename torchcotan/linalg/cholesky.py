"""One sparse Cholesky wrapper (cholespy / CHOLMOD) and differentiable SPD solves on a pattern.

The matrices are those torchcotan assembles: values on a ``SparsityPattern`` (edges plus the
diagonal), e.g. ``M + t L``. Backward follows X = A^{-1} B: ``Bbar = A^{-1} Xbar`` with the same
factorisation (A is symmetric) and ``Abar_ij = -Bbar_i . X_j`` on the pattern only, so the
gradient reaches B and, through the values, whatever they were computed from (positions, t)
without any dense matrix.
"""

from __future__ import annotations

import atexit
import weakref
from typing import Any

import numpy as np
import torch
from torch import Tensor
from torch.autograd.function import FunctionCtx

from .._autograd import differentiable_once
from .._checks import check_finite
from .pattern import SparsityPattern


class NotPositiveDefiniteError(ValueError):
    """The matrix given to ``CholeskyFactor`` is not (numerically) positive definite."""


_LIVE: weakref.WeakSet[CholeskyFactor] = weakref.WeakSet()


@atexit.register
def _release_solvers() -> None:
    """Drop the cholespy solvers of the factors still alive at exit (held, for instance, by an
    autograd graph of an implicit solve): freed before nanobind's leak check at interpreter
    shutdown, which otherwise reports them as leaked instances."""
    for factor in list(_LIVE):
        factor._solver = None


class CholeskyFactor:
    """A sparse Cholesky factorisation of one symmetric positive definite CSR matrix.

    Solves run on the CPU (cholespy/CHOLMOD) in the values' precision, float32 or float64;
    tensors on other devices are moved there and back. ``matches(values)`` tells whether this
    factor is of exactly these values, which is what makes reuse across calls safe.

    Args:
        row_ptr: (n + 1,) CSR row pointers; cols: (nnz,) column indices, sorted within rows.
        values: (nnz,) float32 or float64 tensor (both triangles of the symmetric matrix).

    Raises:
        NotPositiveDefiniteError: CHOLMOD found the matrix not positive definite.
        TypeError: values of another dtype.
    """

    def __init__(self, row_ptr: np.ndarray, cols: np.ndarray, values: Tensor) -> None:
        import cholespy

        solver_type = {
            torch.float64: cholespy.CholeskySolverD,
            torch.float32: cholespy.CholeskySolverF,
        }
        if values.dtype not in solver_type:
            raise TypeError(f"sparse solves take float32 or float64 values, got {values.dtype}")
        self.values = values.detach().clone()
        self._np_dtype = np.float64 if values.dtype == torch.float64 else np.float32
        self.num_rows = int(row_ptr.shape[0] - 1)
        try:
            self._solver = solver_type[values.dtype](
                self.num_rows,
                np.ascontiguousarray(row_ptr, dtype=np.int32),
                np.ascontiguousarray(cols, dtype=np.int32),
                self.values.cpu().numpy(),
                cholespy.MatrixType.CSR,
            )
        except ValueError as err:  # cholespy: "Matrix is not positive definite!"
            raise NotPositiveDefiniteError(
                f"the matrix ({self.num_rows} x {self.num_rows}) is not positive definite: "
                f"sparse Cholesky failed ({err}); for M + t L, a mesh with needles or "
                "degenerate simplices can do this: use robust operators "
                "(torchcotan.robust_laplacian, compute_operators(..., robust=True)) or clean "
                "the mesh (torchcotan.cleaning)"
            ) from None
        _LIVE.add(self)

    @staticmethod
    def on_pattern(pattern: SparsityPattern, values: Tensor) -> CholeskyFactor:
        """The factor of the matrix with ``values`` (nnz,) on ``pattern``; a non-positive
        diagonal entry is reported by vertex before CHOLMOD is asked."""
        if values.shape != (pattern.nnz,):
            raise ValueError(f"values must have shape ({pattern.nnz},), got {tuple(values.shape)}")
        if not bool(torch.isfinite(values.detach()).all()):
            raise ValueError(
                "the matrix's values must be finite, got NaN or Inf (a NaN or infinite step, "
                "time or mass)"
            )
        diag = pattern.diagonal(values.detach()).cpu()
        if pattern.num_verts and not bool((diag > 0).all()):
            bad = (diag <= 0).nonzero()[:, 0]
            raise NotPositiveDefiniteError(
                "the matrix must be symmetric positive definite, got a non-positive diagonal "
                f"entry at vertex {int(bad[0])}"
                + (f" and {bad.numel() - 1} others" if bad.numel() > 1 else "")
                + ": a vertex with zero mass and no edges (unreferenced, or all its simplices "
                "degenerate)"
            )
        return CholeskyFactor(pattern.layout.row_ptr.numpy(), pattern.layout.cols.numpy(), values)

    @staticmethod
    def from_scipy(A: Any) -> CholeskyFactor:
        """The factor of a scipy sparse SPD matrix, in float64."""
        A = A.tocsr()
        A.sort_indices()
        return CholeskyFactor(A.indptr, A.indices, torch.from_numpy(A.data.astype(np.float64)))

    def matches(self, values: Tensor) -> bool:
        v = values.detach()
        return (
            v.shape == self.values.shape
            and v.dtype == self.values.dtype
            and v.device == self.values.device
            and bool(torch.equal(v, self.values))
        )

    def solve_numpy(self, b: np.ndarray) -> np.ndarray:
        """A^{-1} b for a numpy array (n,) or (n, r) of the factor's dtype."""
        b = np.ascontiguousarray(b, dtype=self._np_dtype)
        x = np.empty_like(b)
        if b.size:
            if self._solver is None:
                raise RuntimeError("the factorisation was released at interpreter exit")
            self._solver.solve(b, x)
        return x

    def solve(self, B: Tensor) -> Tensor:
        """A^{-1} B for B (n,) or (n, C), on B's device, in the factor's dtype."""
        b = B.detach().to(device="cpu", dtype=self.values.dtype).contiguous()
        return torch.from_numpy(self.solve_numpy(b.numpy())).to(B.device)


def cached_factor(
    pattern: SparsityPattern, values: Tensor, slot: str = "default"
) -> CholeskyFactor:
    """The factor of ``values``, reused while they are unchanged (one per pattern, slot, dtype)."""
    key = (slot, values.dtype, values.device)
    factor = pattern.factors.get(key)
    if factor is None or not factor.matches(values):
        factor = CholeskyFactor.on_pattern(pattern, values)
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
        exact = factor.solve(B)  # in the factor's precision, which may be wider than B's
        # the values' gradient sums products of X times L's entries, which cancel along L's
        # rows: it takes X before rounding to B's dtype (kept only where it is needed)
        needed = bool(ctx.needs_input_grad[0])  # type: ignore[attr-defined]
        ctx.save_for_backward(exact if needed else values.new_empty(0), values)
        # keep=False frees the factorisation now and refactors in backward: memory for time
        ctx.factor, ctx.pattern = (factor if keep else None), pattern  # type: ignore[attr-defined]
        return exact.to(B.dtype)

    @staticmethod
    @differentiable_once
    def backward(ctx: Any, Xbar: Tensor) -> tuple[Tensor | None, Tensor | None, None, None, None]:
        X, values = ctx.saved_tensors
        factor = ctx.factor
        if factor is None:
            factor = CholeskyFactor.on_pattern(ctx.pattern, values)
        ctx.factor = None  # a graph kept alive after backward does not keep the factorisation
        exact = factor.solve(Xbar)
        gvals = None
        if ctx.needs_input_grad[0]:
            rows, cols = ctx.pattern.indices
            dtype = torch.promote_types(values.dtype, exact.dtype)
            b2, x2 = exact.to(dtype), X.to(dtype)
            if b2.ndim == 1:
                b2, x2 = b2[:, None], x2[:, None]
            gvals = -(b2.index_select(0, rows) * x2.index_select(0, cols)).sum(-1)
            gvals = gvals.to(values.dtype)
        Bbar = exact.to(Xbar.dtype) if ctx.needs_input_grad[1] else None
        return gvals, Bbar, None, None, None


def spd_solve(
    pattern: SparsityPattern,
    values: Tensor,
    B: Tensor,
    slot: str = "default",
    factor: CholeskyFactor | None = None,
    keep: bool = True,
) -> Tensor:
    """Solve A X = B for the SPD matrix A with ``values`` (nnz,) on ``pattern``.

    Differentiable with respect to ``values`` and ``B``. By default the factorisation is cached
    on the pattern (per ``slot`` and dtype), reused while the values are unchanged, and kept for
    the backward pass. ``keep=False`` (with a ``factor`` made by the caller, or a fresh one) holds
    no factorisation after the call: backward factors again, trading time for memory when many
    distinct matrices are solved (per-channel diffusion on large meshes).

    Args:
        pattern: the ``SparsityPattern``; ``values`` are in the order of its ``indices``.
        values: (nnz,) matrix values, e.g. ``M + t L`` on the pattern.
        B: (V,) or (V, C) right-hand sides.
        factor: a ``CholeskyFactor`` of exactly these values, to reuse.

    Returns:
        X with the shape, dtype and device of B.
    """
    if not isinstance(B, Tensor) or not B.is_floating_point():
        got = f"a {B.dtype} tensor" if isinstance(B, Tensor) else type(B).__name__
        raise TypeError(f"B must be a floating point tensor (float32 or float64), got {got}")
    V = pattern.num_verts
    if B.ndim not in (1, 2) or B.shape[0] != V:
        raise ValueError(f"B must have shape ({V},) or ({V}, C), got {tuple(B.shape)}")
    check_finite(B, "B")
    if V == 0:  # the empty system: its solution is as empty as B
        return B.clone()
    if factor is None:
        factor = (
            cached_factor(pattern, values, slot)
            if keep
            else CholeskyFactor.on_pattern(pattern, values)
        )
    return _SPDSolve.apply(values, B, pattern, factor, keep)
