"""The Laplace-Beltrami spectrum ``L phi = lambda M phi``: ``laplacian_eigs``, differentiable."""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import numpy as np
import torch
from torch import Tensor
from torch.autograd.function import FunctionCtx

from .._autograd import differentiable_once
from .._checks import check_int, check_mass_kind, check_real
from ..linalg.eigsh import SolveInfo, generalized_eigsh
from ..linalg.pattern import SparsityPattern
from ..simplex_mesh import SimplexMesh
from ._mesh import as_mesh


class _Pairs(NamedTuple):
    evals: Tensor
    evecs: Tensor


class Eigenpairs(_Pairs):
    """``evals`` (k,) ascending and ``evecs`` (V, k), M-orthonormal: ``evecs.T @ M @ evecs = I``.

    A named pair (``evals, evecs = laplacian_eigs(...)``) that also carries ``info``, the
    solver's ``SolveInfo`` (method, shift, residual, M-orthonormality, what failed on the way),
    or None for pairs made by hand.
    """

    info: SolveInfo | None = None

    def __new__(cls, evals: Tensor, evecs: Tensor, info: SolveInfo | None = None) -> Eigenpairs:
        pairs = super().__new__(cls, evals, evecs)
        pairs.info = info
        return pairs

    def __repr__(self) -> str:
        info = (
            ""
            if self.info is None
            else f", method={self.info.method!r}, residual={self.info.residual:.2g}"
        )
        return f"Eigenpairs(k={self.evals.shape[-1]}, V={self.evecs.shape[0]}{info})"


class _Eigs(torch.autograd.Function):
    @staticmethod
    def forward(
        ctx: FunctionCtx,
        Lvals: Tensor,
        Mvals: Tensor,
        pattern: SparsityPattern,
        k: int,
        gap: float,
    ) -> tuple[Tensor, Tensor]:
        keep = (pattern.diagonal(Mvals.detach()) > 0).cpu().numpy()
        if int(keep.sum()) < k:
            raise ValueError(
                f"k must be at most the number of vertices with positive mass ({int(keep.sum())}), got {k}"
            )
        rows = np.nonzero(keep)[0]
        evals, sub, info = generalized_eigsh(
            pattern.scipy(Lvals, rows), pattern.scipy(Mvals, rows), k
        )
        _last_info[0] = info
        evecs = np.zeros((pattern.num_verts, k))
        evecs[keep] = sub
        ev = torch.from_numpy(evals).to(Lvals)
        vec = torch.from_numpy(evecs).to(Lvals)
        ctx.save_for_backward(ev, vec)
        ctx.pattern, ctx.gap = pattern, gap  # type: ignore[attr-defined]
        return ev, vec

    @staticmethod
    @differentiable_once
    def backward(
        ctx: Any, gev: Tensor | None, gvec: Tensor | None
    ) -> tuple[Tensor | None, Tensor | None, None, None, None]:
        ev, vec = ctx.saved_tensors
        rows, cols = ctx.pattern.indices
        k = ev.shape[0]
        # inner (k x k) weights: dL -> sum_lk W_lk phi_l^T dL phi_k, dM -> sum_lk Z_lk phi_l^T dM phi_k
        W = torch.zeros(k, k, dtype=ev.dtype, device=ev.device)
        Z = torch.zeros_like(W)
        if gev is not None:  # Rayleigh quotient at the solution: exact
            W = W + torch.diag(gev)
            Z = Z - torch.diag(gev * ev)
        if gvec is not None:  # first-order perturbation inside the computed subspace (approximate)
            C = vec.T @ gvec
            diff = ev[None, :] - ev[:, None]  # lambda_k - lambda_l at [l, k]
            F = torch.where(diff.abs() > ctx.gap, 1.0 / torch.where(diff == 0, 1.0, diff), 0.0)
            FC = F * C
            W = W + FC
            Z = Z - FC * ev[None, :] - 0.5 * torch.diag(torch.diagonal(C))
        left = vec.index_select(0, rows)
        right = vec.index_select(0, cols)
        gL = ((left @ W) * right).sum(-1)
        gM = ((left @ Z) * right).sum(-1)
        return gL, gM, None, None, None


def laplacian_eigs(
    verts: Tensor,
    simplices: Tensor | SimplexMesh,
    k: int,
    kind: str = "lumped",
    degenerate_gap: float = 1e-9,
) -> Eigenpairs:
    """The k smallest eigenpairs of the generalized problem ``L phi = lambda M phi``.

    Shift-invert around a small negative shift with one sparse factorisation: ARPACK checked by
    an inertia count for few pairs of small connected surfaces, else a block Krylov-Schur solver
    (4 right-hand sides per solve, every copy of a multiple eigenvalue found, BLAS-3
    orthogonalisation, the components' indicators given as the null space) with ARPACK as its
    fallback; a dense solver for small meshes or k close to V (``torchcotan.linalg.eigsh``). Disconnected meshes give one zero eigenvalue
    per component; vertices with zero mass (unreferenced) are left out and get zero in every
    eigenvector.

    Gradients w.r.t. verts: exact for the eigenvalues (``dlambda = phi^T (dL - lambda dM) phi``);
    for the eigenvectors, first-order perturbation theory inside the computed subspace (the
    components along eigenvectors beyond k are neglected, HodgeNet-style; pairs closer than
    ``degenerate_gap`` times the largest diagonal entry of L are treated as degenerate and skipped).

    Args:
        verts: (V, m); simplices: (S, n + 1) (or a ``SimplexMesh``); k: number of eigenpairs,
            1 <= k <= V.
        kind: mass matrix, "lumped" (default) or "full".

    Returns:
        ``Eigenpairs(evals (k,) ascending, evecs (V, k))`` with ``evecs.T @ M @ evecs = I``, in
        the dtype of verts (computed in float64); ``.info`` says how (``SolveInfo``: the method
        chosen from n and k, the shift, shifts that failed to factor, the residual and
        M-orthonormality, both checked against 1e-8).

    Raises:
        ValueError: k out of range; ``NotPositiveDefiniteError`` (a ValueError) naming the
            vertices of the needles when no shifted matrix factors and the mesh is too large
            to solve densely.
        torchcotan.linalg.NotConvergedError: (a RuntimeError) no solver found the k smallest
            pairs for certain (copies of a multiple eigenvalue unconfirmed) and the mesh is too
            large to solve densely.
    """
    check_mass_kind(kind)
    mesh = as_mesh(verts, simplices)
    k = check_int(k, "k")
    if k < 1:
        raise ValueError(f"k must be a positive int, got {k!r}")
    if k > mesh.num_verts:
        raise ValueError(f"k must be at most the number of vertices ({mesh.num_verts}), got {k}")
    if verts.ndim != 2:
        raise ValueError(f"laplacian_eigs takes verts of shape (V, m), got {tuple(verts.shape)}")
    if not verts.is_floating_point():  # checked here: the solve below casts to float64 first
        raise TypeError(f"verts must have a floating dtype (float32 or float64), got {verts.dtype}")
    # the solve runs in float64 whatever the input: rounded to float32, L's rows no longer sum
    # to zero and its null space (the components' indicators) is no longer exact
    work = verts if verts.dtype == torch.float64 else verts.to(torch.float64)
    L, mass = mesh.operator_values(work, kind)
    M = mass if kind == "full" else mesh.pattern.diagonal_values(mass)
    pairs = pattern_eigs(mesh.pattern, L, M, k, degenerate_gap)
    return Eigenpairs(pairs.evals.to(verts.dtype), pairs.evecs.to(verts.dtype), info=pairs.info)


def pattern_eigs(
    pattern: SparsityPattern, L: Tensor, M: Tensor, k: int, degenerate_gap: float = 1e-9
) -> Eigenpairs:
    """``laplacian_eigs`` for any L and M given by their values (nnz,) on a pattern (the robust
    operators, for instance), float64; differentiable w.r.t. both (see ``laplacian_eigs``)."""
    k = check_int(k, "k")
    if not 1 <= k <= pattern.num_verts:
        raise ValueError(f"k must be an int in [1, {pattern.num_verts}], got {k!r}")
    gap = check_real(degenerate_gap, "degenerate_gap")
    if not math.isfinite(gap) or gap < 0:
        raise ValueError(f"degenerate_gap must be a finite number >= 0, got {gap!r}")
    diag = pattern.diagonal(L.detach())
    scale = float(diag.abs().max()) if diag.numel() else 1.0
    evals, evecs = _Eigs.apply(L, M, pattern, k, gap * max(scale, 1e-300))
    pairs = Eigenpairs(evals, evecs)
    pairs.info = _last_info[0]
    return pairs


_last_info: list[SolveInfo | None] = [None]  # autograd.Function.apply returns tensors only
