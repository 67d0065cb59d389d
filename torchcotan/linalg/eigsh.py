"""The k smallest eigenpairs of a sparse pencil ``L x = lambda M x`` given on a pattern.

``L`` symmetric positive semidefinite (a Laplacian: its rows sum to zero), ``M`` symmetric
positive definite on the rows kept (a lumped or consistent mass). Small problems, or k close to
their size, are solved densely (LAPACK). Otherwise ``L - sigma M``, with a small negative sigma,
is factored once (sparse Cholesky) and the block Krylov-Schur solver of ``block_eigs`` runs on
``(L - sigma M)^{-1} M``, 8 right-hand sides per solve, given the indicator vectors of the
connected components of L's graph (its null space) as the zero eigenpairs. Where it cannot run
(k above about n / 2, too many for its basis) or does not converge within its budget of solves,
ARPACK shift-invert with the same factorisation, one right-hand side per solve, computes the
pairs instead: slower, and unlike the block solver (which finds multiplicities up to 8 for
certain) liable to miss copies of a multiple eigenvalue on symmetric meshes.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import scipy.linalg
import scipy.sparse.linalg as sla

from ..topology import connected_components
from .block_eigs import NotConvergedError, block_eigsh, single_threaded_blas
from .cholesky import CholeskyFactor

# Crossovers measured on one thread (simplified ellipsoids and SHREC07 surfaces of 300 to
# 6000 vertices, k = 16, 64, 128): LAPACK's dense eigh wins up to about 500 rows and wherever
# k is above a quarter of them (n = 600, k = 128: 0.067 s dense, 0.068 s ARPACK, 0.115 s block);
# above, the block solver, with a basis of 2 k + 32 on meshes up to 20k vertices (at n = 1500,
# k = 128: 0.155 s against 0.229 s with its large-mesh default of 4 k + 96, whose Ritz steps cost
# more than they save there). ARPACK is faster for k <= 32 (0.010 s against 0.024 s at n = 1500,
# k = 16) but can miss copies of multiple eigenvalues (symmetric meshes), so it stays the fallback.
DENSE_LIMIT = 500
SMALL_BASIS_LIMIT = 20_000
BLOCK_MAX_SOLVES: int | None = None  # the block solver's budget (None: its default)


def choose_method(n: int, k: int) -> str:
    """The solver ``generalized_eigsh`` uses for k pairs of an n-row pencil: "dense" or "block"
    (see the crossovers above; ARPACK is the block solver's fallback)."""
    return "dense" if n <= DENSE_LIMIT or 4 * k >= n or k >= n - 1 else "block"


def generalized_eigsh(L: Any, M: Any, k: int) -> tuple[np.ndarray, np.ndarray]:
    """The k smallest eigenpairs of the scipy sparse pencil (L, M), ascending.

    Returns:
        evals (k,) and M-orthonormal evecs (n, k), float64 numpy arrays.
    """
    n = L.shape[0]
    if choose_method(n, k) == "dense":
        return scipy.linalg.eigh(L.toarray(), M.toarray(), subset_by_index=(0, k - 1))
    sigma, solve = shift_invert_solver(L, M)
    basis = 2 * k + 32 if n <= SMALL_BASIS_LIMIT else None
    try:
        null = component_indicators(L, k)
        return block_eigsh(
            L, M, k, sigma, solve, max_solves=BLOCK_MAX_SOLVES, nullspace=null, max_basis=basis
        )
    except NotConvergedError:
        return arpack_eigsh(L, M, k, sigma, solve)


def shift_invert_solver(L: Any, M: Any) -> tuple[float, Callable[[np.ndarray], np.ndarray]]:
    """``(sigma, solve)``: a small negative shift (1e-8 times the median ``L_ii / M_ii``, so that
    ``L - sigma M`` is positive definite) and ``solve(b) = (L - sigma M)^{-1} b`` for b (n,) or
    (n, r), by one sparse Cholesky factorisation. L, M: scipy sparse (n, n)."""
    sigma = -1e-8 * float(np.median(L.diagonal() / M.diagonal()))
    factor = CholeskyFactor.from_scipy(L - sigma * M)
    return sigma, factor.solve_numpy


def component_indicators(L: Any, k: int) -> np.ndarray:
    """(n, min(c, k)): the indicators of the first connected components of the graph of L's
    nonzero off-diagonal entries, each in L's null space (its rows sum to zero)."""
    A = L.tocoo()
    off = (A.row < A.col) & (A.data != 0)
    count, label = connected_components(np.stack([A.row[off], A.col[off]], 1), L.shape[0])
    ind = np.zeros((L.shape[0], min(count, k)))
    rows = np.flatnonzero(label < ind.shape[1])
    ind[rows, label[rows]] = 1.0
    return ind


def arpack_eigsh(
    L: Any, M: Any, k: int, sigma: float, solve: Callable[[np.ndarray], np.ndarray]
) -> tuple[np.ndarray, np.ndarray]:
    """ARPACK shift-invert Lanczos, ``solve`` applying ``(L - sigma M)^{-1}``: the fallback."""
    n = L.shape[0]
    op = sla.LinearOperator((n, n), matvec=solve, dtype=np.float64)
    v0 = np.linspace(1.0, 2.0, n)  # deterministic start: the same spectrum every run
    with single_threaded_blas():
        evals, evecs = sla.eigsh(L, k=k, M=M, sigma=sigma, OPinv=op, v0=v0, tol=1e-12)
    order = np.argsort(evals)
    return evals[order], evecs[:, order]
