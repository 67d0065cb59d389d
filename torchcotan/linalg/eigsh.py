"""The k smallest eigenpairs of a sparse pencil ``L x = lambda M x`` given on a pattern.

``L`` symmetric positive semidefinite (a Laplacian: its rows sum to zero), ``M`` symmetric
positive definite on the rows kept (a lumped or consistent mass). Small problems, or k close to
their size, are solved densely (LAPACK). Otherwise ``L - sigma M``, with a small negative sigma,
is factored (QDLDL's LDL^T for ARPACK, CHOLMOD's Cholesky for the block solver) and one of two
shift-invert solvers runs on ``(L - sigma M)^{-1} M`` with that factor:

- few pairs (k <= ``ARPACK_MAX_K``, or k n <= ``ARPACK_MAX_KN``) of a small (n <=
  ``ARPACK_MAX_N``), sparse pencil (at most ``ARPACK_MAX_ROW`` entries per row of L: surfaces
  and curves, whose factors fill in little) on one connected component:
  ARPACK, one right-hand side per solve, two to three times faster there than the block
  solver. Single-vector Lanczos can miss copies of an eigenvalue of exact multiplicity
  (symmetric meshes), so its result is checked by Sylvester's law of inertia: the number of
  eigenvalues below ``tau`` (just above the k-th found) is the number of negative pivots of a
  symmetric LDL^T factorisation of ``L - tau M`` (``count_below``). If that number is not the
  number of pairs found below tau, or cannot be had, the block solver runs instead
  (``SolveInfo.notes`` says so).
- otherwise the block Krylov-Schur solver of ``block_eigs``, 4 right-hand sides per solve,
  given the indicator vectors of the connected components of L's graph (its null space) as the
  zero eigenpairs. Where an eigenvalue comes out 4 times or more (a symmetric mesh's exact
  multiplicity, which could have more copies than a block of 4 finds), the inertia count
  checks that no copy is missing below the k-th eigenvalue, and where it cannot confirm that
  the solver runs again with a block of twice that multiplicity (at least 8): every copy is
  found. Where it cannot run (k above about n / 2, too many for its basis, or no block wide
  enough for a multiplicity) or does not converge within its budget of solves, ARPACK computes
  the pairs instead, checked by the same inertia count, and where that fails a dense solve
  (up to ``DENSE_FALLBACK_LIMIT`` rows; above, ``NotConvergedError``).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import numpy as np
import scipy.linalg
import scipy.sparse as sp
import scipy.sparse.linalg as sla
from scipy.sparse.csgraph import connected_components

from .block_eigs import (
    NotConvergedError,
    block_eigsh,
    mass_diagonal,
    single_threaded_blas,
    sparse_times_dense,
)
from .cholesky import CholeskyFactor, NotPositiveDefiniteError
from .ldl import PIVOT_TOL, LDLFactor, ZeroPivotError

# Crossovers measured on one thread (simplified ellipsoids and SHREC07 surfaces of 300 to
# 6000 vertices, k = 16, 64, 128): LAPACK's dense eigh wins up to about 500 rows and wherever
# k is above a quarter of them (n = 600, k = 128: 0.067 s dense, 0.068 s ARPACK, 0.115 s block);
# above, the block solver, with a basis of 2 k + 32 on meshes up to 20k vertices (at n = 1500,
# k = 128: 0.155 s against 0.229 s with its large-mesh default of 4 k + 96, whose Ritz steps cost
# more than they save there). ARPACK can miss copies of multiple eigenvalues (symmetric
# meshes): it runs only where an inertia count checks it. Tets (about 15 entries per row of L)
# fill in more: their LDL^T for the check costs as much as ARPACK saves, so they keep the block
# solver; so do surfaces with several components (ARPACK would find their null space too).
# ARPACK's crossover with the block solver (block size 4, CHOLMOD), ARPACK with QDLDL's factor
# and its inertia check, measured as compute_operators without gradients, one thread, in ms
# (3 SHREC07 meshes of 1,500 vertices; bunnies simplified to 3k, 5k and 10k vertices):
#   n = 1500: k = 16: 12-14 against 17-19, k = 48: 25-31 / 33-37, k = 64: 36-44 / 44-45,
#             k = 80: 52-71 / 52-62, k = 96: 71-104 / 62-71;
#   n = 3000: k = 16: 26 / 36, k = 32: 39 / 48, k = 48: 66 / 60;
#   n = 5000: k = 24: 52 / 67, k = 32: 70 / 79, k = 48: 126 / 96;
#   n = 10k:  k = 16: 95 / 112, k = 24: 126 / 127, k = 32: 170 / 149.
# (With CHOLMOD's factor for ARPACK too, the block solver won from k = 16 at 20k vertices:
# 223 against 280.) So ARPACK up to k = 24, or further while k n <= 100k, on connected surfaces
# of at most 10,000 vertices.
DENSE_LIMIT = 500
ARPACK_MAX_K = 24
ARPACK_MAX_KN = 100_000
ARPACK_MAX_N = 10_000
ARPACK_MAX_ROW = 10.0  # mean entries per row of L (diagonal included)
INERTIA_MARGIN = 1e-4  # tau = lambda_k (1 + margin): the window where a near-multiple counts
SMALL_BASIS_LIMIT = 20_000
BLOCK_MAX_SOLVES: int | None = None  # the block solver's budget (None: its default)


SHIFTS = (1e-8, 1e-6, 1e-4)  # -sigma relative to the median L_ii / M_ii, tried in turn
DENSE_FALLBACK_LIMIT = 8000  # the last resort where no shifted matrix factors
# the spread of L_ii / M_ii (largest over median) beyond which the dense solve shift-inverts:
# LAPACK's reduction by M rounds eigenvalues by about eps times the largest ratio
DENSE_SPREAD = 1e4
TOLERANCE = 1e-8  # the residual and M-orthonormality every result is checked against


class SolveInfo(NamedTuple):
    """What ``generalized_eigsh`` did.

    Attributes:
        method: "dense", "block" (block Krylov-Schur), "arpack" (its fallback), with
            "+refined" when one more shift-invert step and a Rayleigh-Ritz were needed.
        shift: the sigma of ``L - sigma M`` that was factored (0 for "dense" alone; a dense
            fallback keeps the shift it fell back from).
        residual: ``max_k max_i |L phi_k - lambda_k M phi_k|_i / (max |L| max_i |phi_k|)``.
        orthogonality: ``max |Phi^T M Phi - I|``.
        notes: what was tried and failed on the way, and the checks of multiple eigenvalues
            (empty where the first try needed neither).
    """

    method: str
    shift: float
    residual: float
    orthogonality: float
    notes: tuple[str, ...]


def choose_method(n: int, k: int, row_entries: float = 7.0, components: int = 1) -> str:
    """The solver ``generalized_eigsh`` tries first for k pairs of an n-row pencil whose L has
    ``row_entries`` entries per row on average and ``components`` connected components:
    "dense", "arpack" (checked by inertia, the block solver where the check fails) or "block"
    (see the crossovers above)."""
    if n <= DENSE_LIMIT or 4 * k >= n or k >= n - 1:
        return "dense"
    small = n <= ARPACK_MAX_N and 2 <= k <= max(ARPACK_MAX_K, ARPACK_MAX_KN // max(n, 1))
    if small and row_entries <= ARPACK_MAX_ROW and components == 1:
        return "arpack"
    return "block"


def quality(L: Any, M: Any, evals: np.ndarray, evecs: np.ndarray) -> tuple[float, float]:
    """(relative residual, M-orthonormality error) of eigenpairs (see ``SolveInfo``)."""
    if evecs.size == 0:
        return 0.0, 0.0
    diag = mass_diagonal(M) if sp.issparse(M) else None
    with single_threaded_blas():  # as the solvers: threads waiting for a busy core cost 3-8x
        MX = diag[:, None] * evecs if diag is not None else np.asarray(M @ evecs)
        R = sparse_times_dense(L, evecs) - MX * evals[None, :]
        scale = float(abs(L).max()) * np.abs(evecs).max(axis=0)
        res = float((np.abs(R).max(axis=0) / np.maximum(scale, np.finfo(float).tiny)).max())
        G = evecs.T @ MX
    return res, float(np.abs(G - np.eye(G.shape[0])).max())


def generalized_eigsh(L: Any, M: Any, k: int) -> tuple[np.ndarray, np.ndarray, SolveInfo]:
    """The k smallest eigenpairs of the scipy sparse pencil (L, M), ascending, and how they
    were found.

    The eigenvalues of L's known null space (the indicator vectors of the connected components
    of its graph, ``component_indicators``) are returned as exact zeros where the solver's are
    rounding noise (below 1e-9 of the median ``L_ii / M_ii``): noise can have either sign, and
    features such as the heat kernel signature must not take it for a tiny positive eigenvalue.

    The shift-invert solvers factor ``L - sigma M``; where that fails (numerically indefinite:
    needles make L's entries reach 1e14 and more beside masses of 1e-10, and a tiny shift is lost
    in rounding), sigma is escalated (``SHIFTS``); where every shift fails, a dense solve is the
    last resort up to ``DENSE_FALLBACK_LIMIT`` rows. Every result is checked (residual and
    M-orthonormality against ``TOLERANCE``); one more shift-invert step with a Rayleigh-Ritz
    refines a result that misses it.

    Returns:
        evals (k,), M-orthonormal evecs (n, k) (float64 numpy arrays) and a ``SolveInfo``.

    Raises:
        NotPositiveDefiniteError: no shifted matrix could be factored and the problem is too
            large to solve densely; the message names the vertices with the largest
            ``L_ii / M_ii`` (the needles).
        NotConvergedError: (a RuntimeError) neither the block solver nor ARPACK found the k
            smallest pairs for certain (out of budget, or the inertia check failed) and the
            problem is too large to solve densely; never a spectrum with copies missing.
    """
    ind = component_indicators(L, k)  # the solvers' known null space, and the snap's
    evals, evecs, info = _generalized_eigsh(L, M, k, ind)
    c = ind.shape[1]
    if c:
        ratio = L.diagonal() / np.maximum(M.diagonal(), np.finfo(float).tiny)
        scale = float(np.median(ratio[ratio > 0])) if (ratio > 0).any() else 1.0
        noise = np.abs(evals[:c]) <= 1e-9 * scale
        evals = evals.copy()
        evals[:c][noise] = 0.0
    return evals, evecs, info


def _generalized_eigsh(
    L: Any, M: Any, k: int, null: np.ndarray
) -> tuple[np.ndarray, np.ndarray, SolveInfo]:
    n = L.shape[0]
    notes: list[str] = []
    if choose_method(n, k) == "dense":
        return _robust_dense(L, M, k, notes, "the dense solve fails")
    first = choose_method(n, k, L.nnz / max(n, 1), null.shape[1])
    ratio = L.diagonal() / M.diagonal()
    median = float(np.median(ratio)) if n else 1.0
    for rel in SHIFTS:
        sigma = -rel * median
        arpack = first == "arpack" and rel == SHIFTS[0]
        try:
            # ARPACK solves one right-hand side at a time: QDLDL's cheaper set-up pays there
            factor: LDLFactor | CholeskyFactor = (
                LDLFactor(L - sigma * M, positive_definite=True)
                if arpack
                else CholeskyFactor.from_scipy(L - sigma * M)
            )
        except (NotPositiveDefiniteError, ZeroPivotError):
            notes.append(f"L - sigma M not positive definite at sigma = {sigma:.3g}")
            continue
        evals, evecs, method = _shift_invert(L, M, k, sigma, factor, null, arpack, notes)
        res, orth = quality(L, M, evals, evecs)
        for _ in range(2):
            if res <= TOLERANCE and orth <= TOLERANCE:
                break
            notes.append(f"{method}: residual {res:.2g}, orthogonality {orth:.2g}; refined")
            evals, evecs = _refine(L, M, evecs, factor.solve_numpy)
            method = method.split("+")[0] + "+refined"
            res, orth = quality(L, M, evals, evecs)
        if not (res <= TOLERANCE and orth <= TOLERANCE) and n <= DENSE_FALLBACK_LIMIT:
            notes.append(f"{method}: residual {res:.2g} after refinement: dense solve")
            return _checked_dense(L, M, k, notes, "no shift gave eigenpairs that pass")
        return evals, evecs, SolveInfo(method, sigma, res, orth, tuple(notes))
    if n <= DENSE_FALLBACK_LIMIT:
        notes.append("no shift factored: dense solve")
        return _checked_dense(L, M, k, notes, "no shifted matrix L - sigma M factored")
    raise _needles(ratio, median, "no shifted matrix L - sigma M could be factored")


def _robust_dense(
    L: Any, M: Any, k: int, notes: list[str], why: str
) -> tuple[np.ndarray, np.ndarray, SolveInfo]:
    """A dense solve that must pass the check. LAPACK's generalized eigh reduces by M's
    Cholesky factor, whose rounding (eps max_i L_ii / M_ii) is absolute: where needles make
    some L_ii / M_ii 1e16 times the median, every small eigenvalue is lost in it (a square with
    one needle: [-2.8e8, -2.8e8, -2.8e8] for [0, 3, 6], with a residual that can pass the
    check). Where the ratios spread beyond ``DENSE_SPREAD``, or LAPACK's answer fails the
    check, the dense solve shift-inverts instead (``_dense_shift_invert``, the largest shift of
    ``SHIFTS`` that factors first: its rounding, about eps (lambda - sigma)^2 / |sigma|, is the
    smallest), and LAPACK's answer is the last resort where it passes (k = n on a needle mesh:
    shift-inversion rounds the needles' huge eigenvalues away). On a pencil so extreme that
    nothing passes (every eigenvalue 6e16 with residual 9e-5), that is said, not returned."""
    ratio = L.diagonal() / np.maximum(M.diagonal(), np.finfo(float).tiny)
    positive = ratio[ratio > 0]
    median = float(np.median(positive)) if positive.size else 1.0
    spread = float(ratio.max()) / median if positive.size else 1.0
    plain = None
    if spread <= DENSE_SPREAD:
        plain = _dense(L, M, k, notes)
        if _passes(plain[2]):
            return plain
        notes.append(f"dense: residual {plain[2].residual:.2g}: dense shift-invert")
    else:
        notes.append(f"L_ii / M_ii up to {spread:.3g} times the median: dense shift-invert")
    for rel in SHIFTS[::-1]:
        sigma = -rel * median
        got = _dense_shift_invert(L, M, k, sigma)
        if isinstance(got, str):
            notes.append(f"dense shift-invert at sigma = {sigma:.3g}: {got}")
            continue
        evals, evecs = got
        res, orth = quality(L, M, evals, evecs)
        if res <= TOLERANCE and orth <= TOLERANCE:
            return evals, evecs, SolveInfo("dense", sigma, res, orth, tuple(notes))
        notes.append(f"dense shift-invert at sigma = {sigma:.3g}: residual {res:.2g}")
    if plain is None:
        plain = _dense(L, M, k, notes)
        if _passes(plain[2]):
            notes.append("LAPACK's generalized eigh passes")
            return plain[0], plain[1], plain[2]._replace(notes=tuple(notes))
    raise _needles(ratio, median, f"{why} (residual {plain[2].residual:.2g})")


def _passes(info: SolveInfo) -> bool:
    return info.residual <= TOLERANCE and info.orthogonality <= TOLERANCE


def _dense_shift_invert(
    L: Any, M: Any, k: int, sigma: float
) -> tuple[np.ndarray, np.ndarray] | str:
    """The k smallest pairs from the largest of ``T = R^{-T} M R^{-1}``, ``L - sigma M = R^T R``
    (dense Cholesky): T's eigenvalues are ``1 / (lambda - sigma)``, with rounding relative to
    the largest, so the small lambdas are accurate whatever the spread of L_ii / M_ii; phi =
    R^{-1} y / sqrt(mu) is M-orthonormal. Where it cannot be had, why (a string)."""
    Md = M.toarray()
    try:
        R = scipy.linalg.cholesky(L.toarray() - sigma * Md, lower=False)
    except np.linalg.LinAlgError:
        return "L - sigma M not positive definite"
    n = Md.shape[0]
    W = scipy.linalg.solve_triangular(R, Md, trans="T")  # R^{-T} M
    T = scipy.linalg.solve_triangular(R, W.T, trans="T").T  # R^{-T} M R^{-1}
    mu, Y = scipy.linalg.eigh(0.5 * (T + T.T), subset_by_index=(n - k, n - 1))
    mu, Y = mu[::-1], Y[:, ::-1]
    if not bool((mu > 0).all()):
        return f"{int((mu <= 0).sum())} eigenvalues of the inverse are not positive (rounding)"
    evecs = scipy.linalg.solve_triangular(R, Y) / np.sqrt(mu)[None, :]
    return sigma + 1.0 / mu, np.ascontiguousarray(evecs)


def _checked_dense(
    L: Any, M: Any, k: int, notes: list[str], why: str
) -> tuple[np.ndarray, np.ndarray, SolveInfo]:
    """The dense solve of a fallback (``_robust_dense``), which must pass the check too."""
    return _robust_dense(L, M, k, notes, f"{why}, and the dense solve fails")


def _needles(ratio: np.ndarray, median: float, why: str) -> NotPositiveDefiniteError:
    worst = np.argsort(-ratio)[:5]
    return NotPositiveDefiniteError(
        f"{why} (shifts sigma tried down to {-SHIFTS[-1] * median:.3g}): the mesh has "
        "degenerate simplices or needles whose cotan "
        f"weights dwarf their masses, around vertices {worst.tolist()} (L_ii / M_ii up to "
        f"{float(ratio[worst[0]]):.3g}, median {median:.3g}); use robust operators "
        "(torchcotan.robust_laplacian, compute_operators(..., robust=True)) or clean the mesh "
        "(torchcotan.cleaning)"
    )


def _dense(L: Any, M: Any, k: int, notes: list[str]) -> tuple[np.ndarray, np.ndarray, SolveInfo]:
    evals, evecs = scipy.linalg.eigh(L.toarray(), M.toarray(), subset_by_index=(0, k - 1))
    res, orth = quality(L, M, evals, evecs)
    return evals, evecs, SolveInfo("dense", 0.0, res, orth, tuple(notes))


def _shift_invert(
    L: Any,
    M: Any,
    k: int,
    sigma: float,
    factor: LDLFactor | CholeskyFactor,
    null: np.ndarray,
    arpack_first: bool,
    notes: list[str],
) -> tuple[np.ndarray, np.ndarray, str]:
    """(evals, evecs, method) by ARPACK checked by inertia (``arpack_first``: only with the
    first shift, so on a pencil whose matrices are not extreme) or the block solver, with the
    factor of ``L - sigma M``."""
    n = L.shape[0]
    solve = factor.solve_numpy
    ldl = factor if isinstance(factor, LDLFactor) else None
    if arpack_first:
        try:
            evals, evecs, ok = _arpack_checked(L, M, k, sigma, solve, notes, ldl)
        except sla.ArpackError as err:
            notes.append(f"arpack failed ({err}): block solver")
        else:
            if ok:
                return evals, evecs, "arpack"
            notes.append("block solver")
        # the block solver's multi-column solves want CHOLMOD's factor, not QDLDL's
        try:
            solve = CholeskyFactor.from_scipy(L - sigma * M).solve_numpy
        except NotPositiveDefiniteError:  # rounding, in another order, found a pivot <= 0
            notes.append("CHOLMOD: L - sigma M not positive definite; QDLDL's factor kept")
    basis = 2 * k + 32 if n <= SMALL_BASIS_LIMIT else None
    try:
        evals, evecs = block_eigsh(
            L,
            M,
            k,
            sigma,
            solve,
            max_solves=BLOCK_MAX_SOLVES,
            nullspace=null,
            max_basis=basis,
            notes=notes,
            check=lambda evals: all_found_below_last(L, M, evals),
        )
        return evals, evecs, "block"
    except NotConvergedError as err:
        notes.append(f"block solver: {err}")
    if not arpack_first:  # not run yet (a rerun would fail the same way)
        notes.append("arpack")
        try:
            evals, evecs, ok = _arpack_checked(L, M, k, sigma, solve, notes)
        except sla.ArpackError as err:  # ArpackNoConvergence included
            notes.append(f"arpack failed ({err})")
        else:
            if ok:
                return evals, evecs, "arpack"
    if n <= DENSE_FALLBACK_LIMIT:
        notes.append("dense solve")
        evals, evecs, _ = _dense(L, M, k, notes)
        return evals, evecs, "dense"
    raise NotConvergedError(
        f"no solver found the {k} smallest eigenpairs of this {n}-row pencil for certain, and "
        f"it is too large for the dense fallback (at most {DENSE_FALLBACK_LIMIT} rows): "
        + "; ".join(notes)
        + ". Ask for fewer pairs, or see SolveInfo's notes of a smaller k for what fails"
    )


def _arpack_checked(
    L: Any,
    M: Any,
    k: int,
    sigma: float,
    solve: Callable[[np.ndarray], np.ndarray],
    notes: list[str],
    ldl: LDLFactor | None = None,
) -> tuple[np.ndarray, np.ndarray, bool]:
    """ARPACK's k pairs (it computes one more, for the gap) and whether Sylvester's law of
    inertia confirms them: the count of eigenvalues below ``tau``, just above the k-th, is the
    number found there (a failure is noted). k + 1 < n (the sparse paths have 4 k < n).
    ``ldl``: the QDLDL factor behind ``solve``, whose analysis the count reuses."""
    evals, evecs = arpack_eigsh(L, M, k + 1, sigma, solve)
    tau = float(evals[k - 1]) * (1.0 + INERTIA_MARGIN)
    below = count_below(L, M, tau, ldl)
    found = int(np.count_nonzero(evals < tau))
    ok = below is not None and below == found
    if not ok:
        why = "no symmetric LDL^T" if below is None else f"{below} below it, {found} found"
        notes.append(f"arpack: inertia check at tau = {tau:.6g} failed ({why})")
    return evals[:k], evecs[:, :k], ok


def _refine(
    L: Any, M: Any, X: np.ndarray, solve: Callable[[np.ndarray], np.ndarray]
) -> tuple[np.ndarray, np.ndarray]:
    """One shift-invert step ``Y = (L - sigma M)^{-1} M X``, M-orthonormalised, then the
    Rayleigh-Ritz pairs of (L, M) in span(Y)."""
    with single_threaded_blas():
        Y = solve(np.ascontiguousarray(np.asarray(M @ X)))
        G = Y.T @ np.asarray(M @ Y)
        R = scipy.linalg.cholesky(0.5 * (G + G.T), lower=False)
        Y = scipy.linalg.solve_triangular(R, Y.T, trans="T", lower=False).T
        H = Y.T @ np.asarray(L @ Y)
        evals, U = scipy.linalg.eigh(0.5 * (H + H.T))
        return evals, Y @ U


def shift_invert_solver(L: Any, M: Any) -> tuple[float, Callable[[np.ndarray], np.ndarray]]:
    """``(sigma, solve)``: a small negative shift (1e-8 times the median ``L_ii / M_ii``, so that
    ``L - sigma M`` is positive definite) and ``solve(b) = (L - sigma M)^{-1} b`` for b (n,) or
    (n, r), by one sparse Cholesky factorisation. L, M: scipy sparse (n, n)."""
    sigma = -1e-8 * float(np.median(L.diagonal() / M.diagonal()))
    factor = CholeskyFactor.from_scipy(L - sigma * M)
    return sigma, factor.solve_numpy


def count_below(L: Any, M: Any, tau: float, ldl: LDLFactor | None = None) -> int | None:
    """The number of eigenvalues of the pencil (L, M) below ``tau`` (M positive definite), by
    Sylvester's law of inertia: the negative pivots of a symmetric factorisation ``P (L - tau M)
    P^T = L D L^T``, QDLDL's (``LDLFactor``; 2.0 ms against SuperLU's 3.0 ms on a 1,500-vertex
    surface), or where it meets a zero pivot SuperLU's with diagonal pivots only and a symmetric
    minimum-degree ordering (D the diagonal of its U). None where that is not symmetric either (a
    zero pivot made SuperLU pivot off the diagonal), fails, or meets a pivot at the rounding
    level (``PIVOT_TOL``: tau at an eigenvalue, where the sign is noise): no count, rather than
    a wrong one. ``ldl``: the QDLDL factor of ``L - sigma M``, whose ordering and symbolic
    analysis are reused (``LDLFactor.inertia_of``, and ``inertia_with_diagonal`` where M is
    diagonal)."""
    try:
        if ldl is not None:
            # where M is diagonal, L - tau M differs from ldl's L - sigma M on the diagonal only
            diag = mass_diagonal(M)
            if diag is not None:
                count = ldl.inertia_with_diagonal(L.diagonal() - tau * diag)
                if count is not None:
                    return count
            return ldl.inertia_of(L - tau * M)
        return LDLFactor(L - tau * M).negative_pivots()
    except ZeroPivotError:
        pass
    A = L - tau * M
    A = sp.csc_matrix(A)
    try:
        lu = sla.splu(
            A,
            permc_spec="MMD_AT_PLUS_A",
            diag_pivot_thresh=0.0,
            options={"SymmetricMode": True},
        )
    except RuntimeError:  # exactly singular
        return None
    if not np.array_equal(lu.perm_r, lu.perm_c):
        return None
    pivots = lu.U.diagonal()
    row = np.empty_like(lu.perm_c)
    row[lu.perm_c] = np.arange(row.size)  # pivot i eliminates row row[i] of A
    diag = np.maximum(np.abs(A.diagonal())[row], np.finfo(float).tiny)
    if bool((np.abs(pivots) <= PIVOT_TOL * diag).any()):  # tau at an eigenvalue: rounding
        return None
    return int(np.count_nonzero(pivots < 0))


def all_found_below_last(L: Any, M: Any, evals: np.ndarray) -> bool:
    """Whether the ascending ``evals`` hold every eigenvalue of the pencil below their last
    value, copies included: the inertia count (``count_below``) halfway between the last value
    and the one before it (the k-th eigenvalue may have more copies past k, which the check must
    not count) equals the number found there. False where no count can be had."""
    last = evals[-1]
    lower = np.flatnonzero(evals < last - 1e-8 * max(abs(last), 1e-300))
    if lower.size == 0:
        return False
    j = int(lower[-1]) + 1  # evals[j:] are the last value's copies
    below = count_below(L, M, 0.5 * (float(evals[j - 1]) + float(last)))
    return below == j


def component_indicators(L: Any, k: int) -> np.ndarray:
    """(n, min(c, k)): the indicators of the first c connected components of the graph of L's
    nonzero off-diagonal entries that lie in L's null space (the rows of all their vertices sum
    to zero, to 1e-10 of L's largest absolute row sum; a vertex without edges but with
    L_ii > 0, as the robust Laplacian gives one, is a component that does not). L symmetric."""
    A = sp.csr_matrix(L)
    n = A.shape[0]
    if not A.has_canonical_format:
        A = A.copy()
        A.sum_duplicates()
    if (A.data == 0).any():  # explicit zeros (edges flipped away) are no edges
        A = A.copy()
        A.eliminate_zeros()
    count, label = connected_components(A, directed=False)
    rows = np.repeat(np.arange(n), np.diff(A.indptr))
    size = float(np.bincount(rows, np.abs(A.data), minlength=n).max()) if n else 0.0
    rowsum = np.abs(np.bincount(rows, A.data, minlength=n))
    null = np.ones(count, dtype=bool)
    null[label[rowsum > 1e-10 * size]] = False
    keep = np.flatnonzero(null)[:k]
    column = np.full(count, -1)
    column[keep] = np.arange(keep.size)
    ind = np.zeros((n, keep.size))
    rows = np.flatnonzero(column[label] >= 0)
    ind[rows, column[label[rows]]] = 1.0
    return ind


def arpack_eigsh(
    L: Any, M: Any, k: int, sigma: float, solve: Callable[[np.ndarray], np.ndarray]
) -> tuple[np.ndarray, np.ndarray]:
    """ARPACK shift-invert Lanczos, ``solve`` applying ``(L - sigma M)^{-1}``.

    A diagonal M (lumped masses, also when stored on L's pattern) is taken into the operator:
    with ``D = M^{1/2}`` the pencil is the standard problem of ``D^{-1} L D^{-1}``, whose
    shift-invert operator is ``D (L - sigma M)^{-1} D`` and whose eigenvectors y give
    ``x = D^{-1} y`` (M-orthonormal as the y are orthonormal). ARPACK then asks for no
    products with M: on small meshes those, one Python round trip each, cost as much as the
    solves.
    """
    n = L.shape[0]
    v0 = np.linspace(1.0, 2.0, n)  # deterministic start: the same spectrum every run
    diag = mass_diagonal(M)
    with single_threaded_blas():
        if diag is not None:
            d = np.sqrt(diag)  # > 0: rows without mass are left out by the callers
            op = sla.LinearOperator((n, n), matvec=lambda y: d * solve(d * y), dtype=np.float64)
            A = sla.LinearOperator(
                (n, n), matvec=lambda y: np.asarray(L @ (y / d)) / d, dtype=np.float64
            )
            evals, Y = sla.eigsh(A, k=k, sigma=sigma, OPinv=op, v0=v0, tol=1e-12)
            evecs = Y / d[:, None]
        else:
            op = sla.LinearOperator((n, n), matvec=solve, dtype=np.float64)
            evals, evecs = sla.eigsh(L, k=k, M=M, sigma=sigma, OPinv=op, v0=v0, tol=1e-12)
    order = np.argsort(evals)
    return evals[order], evecs[:, order]
