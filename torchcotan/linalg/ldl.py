"""A sparse LDL^T factorisation (QDLDL) for the small pencils of the eigensolvers.

QDLDL (the factorisation inside the OSQP solver) factors a symmetric quasi-definite matrix as
``P A P^T = (I + L) D (I + L)^T`` with an AMD ordering and no pivoting. On the 1,000-5,000-vertex
surfaces of mesh datasets it is much cheaper to set up than CHOLMOD (a 1,500-vertex cotan
Laplacian: 1.75 ms against 4.5 ms, one right-hand side solved in the same 27 us), and D's signs
give the inertia of an indefinite ``L - tau M`` (Sylvester's law), which the eigensolvers use
to count eigenvalues. Its solves take one right-hand side at a time, so CHOLMOD
(``CholeskyFactor``) stays the solver of the block eigensolver and of larger meshes.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .cholesky import NotPositiveDefiniteError

PIVOT_TOL = 1e-12
"""A pivot d_i at or below this fraction of its row's diagonal entry is rounding: the matrix is
numerically singular there. Measured on ``L - sigma M`` (sigma = -1e-8 times the median
``L_ii / M_ii``): the smallest ratio is 3e-5 to 4e-5 on spot, the bunny and a 2,562-vertex
icosphere, 5e-6 to 7e-6 on smaller icospheres and the octopus tets, 4e-7 to 7e-7 on strongly
graded meshes and triangles of aspect 1e4 (it shrinks about as 1e-8 n), and 3e-16 on the bunny
with needles (a fifth of its faces collapsed to 1e-14), which CHOLMOD finds
not positive definite in its order and whose eigenpairs from QDLDL's factor were garbage."""


def _upper(A: Any) -> Any:
    """The upper triangle of the symmetric scipy sparse A as CSC, for QDLDL's ``upper=True``:
    the CSR arrays of A's lower triangle (for a symmetric A, CSC of the upper one), made with a
    mask instead of ``scipy.sparse.triu``, which QDLDL calls otherwise (0.17 against 0.4 ms,
    and 0.5 ms less in its factorisation, at 1,500 vertices)."""
    import scipy.sparse as sp

    A = sp.csr_matrix(A, dtype=np.float64, copy=True)  # the caller's arrays stay as they are
    A.sum_duplicates()  # canonical: sorted, duplicates summed (QDLDL would keep only the last)
    n = A.shape[0]
    row = np.repeat(np.arange(n, dtype=A.indices.dtype), np.diff(A.indptr))
    keep = A.indices <= row
    indptr = np.zeros(n + 1, dtype=A.indptr.dtype)
    np.cumsum(np.bincount(row[keep], minlength=n), out=indptr[1:])
    return sp.csc_matrix((A.data[keep], A.indices[keep], indptr), shape=A.shape)


class LDLFactor:
    """``A = P^T (I + L) D (I + L)^T P`` of a symmetric scipy sparse matrix A (float64; its
    lower triangle is read).

    Raises:
        NotPositiveDefiniteError: with ``positive_definite=True``, where a pivot of D is not
            positive, or not above ``PIVOT_TOL`` of its diagonal entry (A is not numerically
            positive definite).
        ZeroPivotError: where the factorisation meets a zero pivot, or one at or below
            ``PIVOT_TOL`` of its diagonal entry (A is numerically singular, or not
            quasi-definite in QDLDL's ordering).
    """

    def __init__(self, A: Any, positive_definite: bool = False) -> None:
        import qdldl

        U = _upper(A)
        self.num_rows = int(U.shape[0])
        self._matrix = U
        self._stale = False  # the solver holds another matrix's factor (``inertia_of``)
        try:
            self._solver = qdldl.Solver(U, upper=True)
        except RuntimeError as err:  # "Input matrix is not quasi-definite"
            raise ZeroPivotError(f"LDL^T factorisation failed: {err}") from None
        self.pivots = self._read_pivots(U, positive_definite)

    def _read_pivots(self, A: Any, positive_definite: bool) -> np.ndarray:
        """D of the solver's current factor, checked (see the class docstring) against A."""
        _, pivots, order = self._solver.factors()
        pivots = np.asarray(pivots)
        if not bool(np.isfinite(pivots).all()):  # overflow: no inertia to read
            raise ZeroPivotError("LDL^T factorisation failed: a pivot is not finite")
        diag = np.abs(A.diagonal())[np.asarray(order)]
        tiny = np.abs(pivots) <= PIVOT_TOL * np.maximum(diag, np.finfo(float).tiny)
        if positive_definite and not bool((pivots > 0).all() and not tiny.any()):
            raise NotPositiveDefiniteError(
                f"the matrix ({self.num_rows} x {self.num_rows}) is not numerically positive "
                f"definite: {int(((pivots <= 0) | tiny).sum())} pivots of its LDL^T are not "
                f"above {PIVOT_TOL:g} of their diagonal entries"
            )
        if tiny.any():  # numerically singular: its inertia is rounding
            raise ZeroPivotError("LDL^T factorisation met a pivot at the rounding level")
        return pivots

    def negative_pivots(self) -> int:
        """The number of negative entries of D: A's number of negative eigenvalues."""
        return int(np.count_nonzero(self.pivots < 0))

    def inertia_of(self, B: Any) -> int:
        """The number of negative eigenvalues of another symmetric matrix B, by a numeric
        refactorisation in A's ordering and symbolic analysis where B has A's sparsity pattern
        (0.7 ms against 2.5 ms for a new factorisation of a 1,500-vertex surface's
        ``L - tau M``; a new ``LDLFactor`` where it has not). A's factor is restored before the
        next solve. Raises ``ZeroPivotError`` as the constructor does."""
        U, A = _upper(B), self._matrix
        same = (
            U.shape == A.shape
            and np.array_equal(U.indptr, A.indptr)
            and np.array_equal(U.indices, A.indices)
        )
        if not same:
            return LDLFactor(B).negative_pivots()
        self._stale = True
        # qdldl's update does not raise (a zero pivot leaves D with zeros): the pattern check
        # above and the pivot check of _read_pivots carry the safety
        self._solver.update(U, upper=True)
        return int(np.count_nonzero(self._read_pivots(U, False) < 0))

    def inertia_with_diagonal(self, diagonal: np.ndarray) -> int | None:
        """``inertia_of`` the matrix equal to A off the diagonal and to ``diagonal`` (n,) on it
        (``L - tau M`` from the factor of ``L - sigma M`` for a diagonal M: their off-diagonal
        entries are L's, exactly), without forming it: A's stored upper triangle with its
        diagonal replaced (0.5 ms less than ``inertia_of`` at 1,500 vertices). None where A
        does not store its whole diagonal or ``diagonal`` is not (n,) (use ``inertia_of``).
        Raises ``ZeroPivotError`` as the constructor does."""
        A = self._matrix
        n = self.num_rows
        if diagonal.shape != (n,) or not bool((A.indptr[1:] > A.indptr[:-1]).all()):
            return None
        last = A.indptr[1:] - 1  # CSC of the upper triangle: a column's diagonal comes last
        if not np.array_equal(A.indices[last], np.arange(n)):
            return None
        U = A.copy()
        U.data[last] = diagonal
        self._stale = True
        self._solver.update(U, upper=True)
        return int(np.count_nonzero(self._read_pivots(U, False) < 0))

    def solve_numpy(self, b: np.ndarray) -> np.ndarray:
        """A^{-1} b for b (n,) or (n, r) (one QDLDL solve per column), float64."""
        if self._stale:  # an inertia count left another factor: A's again (numeric only)
            self._solver.update(self._matrix, upper=True)
            self._stale = False
        b = np.asarray(b, dtype=np.float64)
        if b.ndim == 1:
            return np.asarray(self._solver.solve(b))
        out = np.empty(b.shape)
        for j in range(b.shape[1]):
            out[:, j] = self._solver.solve(np.ascontiguousarray(b[:, j]))
        return out


class ZeroPivotError(ValueError):
    """QDLDL met a zero pivot: the matrix is singular or not quasi-definite in its ordering."""
