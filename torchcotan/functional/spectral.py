"""The Laplace-Beltrami spectrum ``L phi = lambda M phi`` and the heat and wave kernel signatures."""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np
import scipy.linalg
import scipy.sparse.linalg as sla
import torch
from torch import Tensor
from torch.autograd.function import FunctionCtx, once_differentiable

from .._checks import check_mass_kind
from ._block_eigs import NotConvergedError, block_eigsh, single_threaded_blas

if TYPE_CHECKING:
    from ..simplex_mesh import SimplexMesh

_DENSE_LIMIT = 1500  # below this many vertices, or when k is close to V, solve densely


class Eigenpairs(NamedTuple):
    """``evals`` (k,) ascending and ``evecs`` (V, k), M-orthonormal: ``evecs.T @ M @ evecs = I``."""

    evals: Tensor
    evecs: Tensor


def _pattern_scipy(mesh: SimplexMesh, values: np.ndarray) -> Any:
    import scipy.sparse as sp

    V = mesh.num_verts
    return sp.csr_matrix(
        (values, mesh.pattern.indices[1].cpu().numpy(), mesh.pattern.row_ptr.numpy()), shape=(V, V)
    )


_BLOCK_MAX_SOLVES: int | None = None  # the block solver's budget (None: its default)


def _solve_eigenproblem(
    mesh: SimplexMesh, L: np.ndarray, M: np.ndarray, k: int, keep: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """k smallest eigenpairs of (L, M) on the pattern, restricted to the vertices in ``keep``.

    Small problems (or k close to their size) are solved densely. Otherwise ``L - sigma M``,
    with a small negative sigma, is factored once (sparse Cholesky) and the block Krylov-Schur
    solver of ``_block_eigs`` runs on ``(L - sigma M)^{-1} M``, 8 right-hand sides per solve;
    it is given the indicator vectors of the connected components (L's null space) to return
    as the zero eigenpairs. Where it cannot run (k above about V / 2, too many for its basis)
    or does not converge within its budget of solves, ARPACK shift-invert with the same
    factorisation, one right-hand side per solve (the method before the block solver), computes
    the pairs instead, silently: slower, and unlike the block solver (which finds multiplicities
    up to 8 for certain) liable to miss copies of a multiple eigenvalue on symmetric meshes.
    """
    Ls = _pattern_scipy(mesh, L)[keep][:, keep]
    Ms = _pattern_scipy(mesh, M)[keep][:, keep]
    n = Ls.shape[0]
    if n <= _DENSE_LIMIT or k >= n - 1:
        evals, evecs = scipy.linalg.eigh(Ls.toarray(), Ms.toarray(), subset_by_index=(0, k - 1))
        return evals, evecs
    sigma, solve = shift_invert_solver(Ls, Ms)
    try:
        null = _component_indicators(Ls, k)
        return block_eigsh(Ls, Ms, k, sigma, solve, max_solves=_BLOCK_MAX_SOLVES, nullspace=null)
    except NotConvergedError:
        return _arpack(Ls, Ms, k, sigma, solve)


def shift_invert_solver(Ls: Any, Ms: Any) -> tuple[float, Callable[[np.ndarray], np.ndarray]]:
    """``(sigma, solve)``: a small negative shift (1e-8 times the median ``L_ii / M_ii``, so that
    ``L - sigma M`` is positive definite) and ``solve(b) = (L - sigma M)^{-1} b`` for b (n,) or
    (n, r), by one sparse Cholesky factorisation (cholespy). Ls, Ms: scipy sparse (n, n)."""
    import cholespy

    sigma = -1e-8 * float(np.median(Ls.diagonal() / Ms.diagonal()))
    A = (Ls - sigma * Ms).tocsr()
    A.sort_indices()
    factor = cholespy.CholeskySolverD(
        A.shape[0],
        A.indptr.astype(np.int32),
        A.indices.astype(np.int32),
        A.data.astype(np.float64),
        cholespy.MatrixType.CSR,
    )

    def solve(b: np.ndarray) -> np.ndarray:
        b = np.ascontiguousarray(b, dtype=np.float64)
        x = np.empty_like(b)
        factor.solve(b, x)
        return x

    return sigma, solve


def _component_indicators(Ls: Any, k: int) -> np.ndarray:
    """(n, min(c, k)): the indicators of the first connected components of the graph of L's
    nonzero off-diagonal entries, each in L's null space (its rows sum to zero)."""
    import scipy.sparse.csgraph

    graph = Ls.copy()
    graph.data = (graph.data != 0).astype(np.float64)
    graph.eliminate_zeros()
    count, label = scipy.sparse.csgraph.connected_components(graph, directed=False)
    ind = np.zeros((Ls.shape[0], min(count, k)))
    rows = np.flatnonzero(label < ind.shape[1])
    ind[rows, label[rows]] = 1.0
    return ind


def _arpack(
    Ls: Any, Ms: Any, k: int, sigma: float, solve: Callable[[np.ndarray], np.ndarray]
) -> tuple[np.ndarray, np.ndarray]:
    """ARPACK shift-invert Lanczos, ``solve`` applying ``(L - sigma M)^{-1}``: the fallback."""
    n = Ls.shape[0]
    op = sla.LinearOperator((n, n), matvec=solve, dtype=np.float64)
    v0 = np.linspace(1.0, 2.0, n)  # deterministic start: the same spectrum every run
    with single_threaded_blas():
        evals, evecs = sla.eigsh(Ls, k=k, M=Ms, sigma=sigma, OPinv=op, v0=v0, tol=1e-12)
    order = np.argsort(evals)
    return evals[order], evecs[:, order]


class _Eigs(torch.autograd.Function):
    @staticmethod
    def forward(
        ctx: FunctionCtx, Lvals: Tensor, Mvals: Tensor, mesh: SimplexMesh, k: int, gap: float
    ) -> tuple[Tensor, Tensor]:
        L = Lvals.detach().cpu().double().numpy()
        M = Mvals.detach().cpu().double().numpy()
        diag = M[mesh.pattern.diag_pos.cpu().numpy()]
        keep = diag > 0
        if int(keep.sum()) < k:
            raise ValueError(
                f"k must be at most the number of vertices with positive mass ({int(keep.sum())}), got {k}"
            )
        evals, sub = _solve_eigenproblem(mesh, L, M, k, np.nonzero(keep)[0])
        evecs = np.zeros((mesh.num_verts, k))
        evecs[keep] = sub
        ev = torch.from_numpy(evals).to(Lvals)
        vec = torch.from_numpy(evecs).to(Lvals)
        ctx.save_for_backward(ev, vec)
        ctx.mesh, ctx.gap = mesh, gap  # type: ignore[attr-defined]
        return ev, vec

    @staticmethod
    @once_differentiable
    def backward(
        ctx: Any, gev: Tensor | None, gvec: Tensor | None
    ) -> tuple[Tensor | None, Tensor | None, None, None, None]:
        ev, vec = ctx.saved_tensors
        rows, cols = ctx.mesh.pattern.indices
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
    mesh: SimplexMesh,
    verts: Tensor,
    k: int,
    kind: str = "lumped",
    degenerate_gap: float = 1e-9,
) -> Eigenpairs:
    """The k smallest eigenpairs of ``L phi = lambda M phi`` (see ``torchcotan.laplacian_eigs``)."""
    check_mass_kind(kind)
    if isinstance(k, bool) or not isinstance(k, int) or k < 1:
        raise ValueError(f"k must be a positive int, got {k!r}")
    if k > mesh.num_verts:
        raise ValueError(f"k must be at most the number of vertices ({mesh.num_verts}), got {k}")
    Lvals = mesh.cotan_laplacian(verts).values()
    if kind == "full":
        Mvals = mesh.mass_matrix(verts, "full").values()
    else:
        Mvals = torch.zeros_like(Lvals).index_add(
            0, mesh.pattern.diag_pos, mesh.mass_matrix(verts).values()
        )
    scale = float(Lvals.detach()[mesh.pattern.diag_pos].abs().max()) if Lvals.numel() else 1.0
    evals, evecs = _Eigs.apply(Lvals, Mvals, mesh, k, degenerate_gap * max(scale, 1e-300))
    return Eigenpairs(evals, evecs)


def _positive(evals: Tensor) -> Tensor:
    tol = 1e-8 * float(evals.detach().abs().max())
    return evals > tol


def heat_kernel_signature(
    evals: Tensor,
    evecs: Tensor,
    times: Tensor | int = 16,
    mass: Tensor | None = None,
) -> Tensor:
    """HKS(x, t) = sum_k exp(-lambda_k t) phi_k(x)^2.

    Args:
        evals: (k,) eigenvalues, ascending; evecs: (V, k) M-orthonormal eigenvectors.
        times: (T,) diffusion times, or a count T for the usual log-spaced times from
            ``4 ln 10 / lambda_max`` to ``4 ln 10 / lambda_1`` (lambda_1 the first non-zero one).
        mass: (V,) lumped vertex masses; when given, the signature is made scale invariant:
            multiplied by the total mass and divided by the heat trace ``sum_k exp(-lambda_k t)``
            (with the default times, a uniformly scaled shape then has the same signature).

    Returns:
        (V, T) signatures, differentiable w.r.t. evals and evecs.
    """
    t = default_times(evals, times) if isinstance(times, int) else times.to(evals)
    decay = torch.exp(-evals[:, None] * t[None, :])  # (k, T)
    hks = (evecs * evecs) @ decay
    if mass is not None:
        hks = hks * (_total_mass(mass, evecs) / decay.sum(0, keepdim=True))
    return hks


def _total_mass(mass: Tensor, evecs: Tensor) -> Tensor:
    if mass.shape != evecs.shape[:1]:
        raise ValueError(f"mass must have shape ({evecs.shape[0]},), got {tuple(mass.shape)}")
    return mass.to(evecs).sum()


def default_times(evals: Tensor, count: int) -> Tensor:
    """``count`` log-spaced times from ``4 ln 10 / lambda_max`` to ``4 ln 10 / lambda_1``."""
    pos = evals[_positive(evals)].detach()
    if pos.numel() < 1:
        raise ValueError("the heat kernel signature needs at least one non-zero eigenvalue")
    lo, hi = 4 * math.log(10) / float(pos.max()), 4 * math.log(10) / float(pos.min())
    return torch.logspace(
        math.log10(lo), math.log10(hi), count, dtype=evals.dtype, device=evals.device
    )


def wave_kernel_signature(
    evals: Tensor,
    evecs: Tensor,
    energies: Tensor | int = 16,
    sigma: float | None = None,
    mass: Tensor | None = None,
) -> Tensor:
    """WKS(x, e) = sum_k phi_k(x)^2 g_e(lambda_k) / sum_k g_e(lambda_k), with the log-normal band
    ``g_e(lambda) = exp(-(e - log lambda)^2 / (2 sigma^2))`` (Aubry et al. 2011).

    Args:
        evals, evecs: as for ``heat_kernel_signature``; zero eigenvalues are left out.
        energies: (E,) log-energies, or a count E spread evenly over ``[log lambda_1, log lambda_max]``.
        sigma: band width; default ``7 (e_max - e_min) / E``.
        mass: (V,) lumped vertex masses; when given, the signature is multiplied by the total
            mass, which with the default energies makes it invariant to a uniform scaling.

    Returns:
        (V, E) signatures, differentiable w.r.t. evals and evecs.
    """
    pos = _positive(evals)
    if int(pos.sum()) < 1:
        raise ValueError("the wave kernel signature needs at least one non-zero eigenvalue")
    log_ev = torch.log(evals[pos])
    phi2 = (evecs * evecs)[:, pos]
    if isinstance(energies, int):
        lo, hi = float(log_ev.detach().min()), float(log_ev.detach().max())
        e = torch.linspace(lo, hi, energies, dtype=evals.dtype, device=evals.device)
        width = 7 * (hi - lo) / energies if sigma is None else sigma
    else:
        e = energies.to(evals)
        width = 7 * float(e.max() - e.min()) / e.numel() if sigma is None else sigma
    if width <= 0:
        raise ValueError(f"sigma must be positive, got {width}")
    g = torch.exp(-((e[None, :] - log_ev[:, None]) ** 2) / (2 * width**2))  # (k, E)
    wks = (phi2 @ g) / g.sum(0, keepdim=True)
    return wks if mass is None else wks * _total_mass(mass, evecs)
