"""A block Krylov-Schur eigensolver for the smallest eigenpairs of a sparse pencil ``L x = lambda M x``.

The problem: ``L`` (n, n) symmetric positive semi-definite, ``M`` (n, n) symmetric positive
definite (a diagonal, lumped mass or a sparse, consistent one), ``k`` eigenpairs of smallest
``lambda`` wanted. With a shift ``sigma`` below the spectrum, ``K = L - sigma M`` is positive
definite and the caller factors it; ``solve(B)`` returns ``K^{-1} B`` for many right-hand sides
at once. The method works with the shift-invert operator

    A = K^{-1} M,    A x = theta x  <=>  L x = (sigma + 1 / theta) M x,

which is self-adjoint in the M inner product ``<x, y> = x^T M y``; the wanted eigenvalues are
A's largest.

The basis ``V`` (n, m + b) is M-orthonormal and satisfies the Krylov-Schur relation

    A V_m = V_m T + Q B,    T (m, m) symmetric,  Q = V[:, m:m+b] the newest block,  B (b, m),

so the Ritz pairs of A in the basis are those of T and the residual of ``(theta, V_m s)`` is
``||B s||`` (M-norm): no product with L or A is needed to test convergence.

Expansion, b right-hand sides per solve. Blocks are made in groups of s (adaptive, up to 4)
block Lanczos steps: within a group each new block ``A Q_i`` loses its known part (the
recurrence coefficients), is projected against the group's blocks and against a few
"dangerous" old directions (see below), and is normalised (SVQB). Only at the group's end is the
group projected against the whole older basis, in one BLAS-3 product for all its s b columns,
and re-orthonormalised by a Cholesky factor N of its Gram matrix; T's new rows are then
computed from the group's recurrence coefficients H and N exactly (``(N H - correction)
N^{-1}``), so the relation holds to rounding although the old basis was ignored during the
group. What the group picked up from the old basis between projections grows fastest along
eigenvectors with much larger theta than the current ones (the null space of L above all, where
each solve also leaves its largest rounding error); the old directions measured to pick up the
most are projected against at every step, and the group length halves when too much shows up.
If a group cannot be re-orthonormalised (a new direction was almost entirely old, e.g. an
invariant subspace was exhausted), it is discarded and redone one exact step at a time, each
with a full two-pass Gram-Schmidt and SVQB that replaces dependent directions by random ones.

Convergence (tested at group ends): ``||B s|| <= tol * theta`` for the k largest Ritz values
(ARPACK's test). When the basis is full, a thick restart keeps the best Ritz vectors (T becomes
diagonal, B is multiplied by the same vectors) and locks the converged ones (their coupling,
below tol, is dropped): they leave the small eigenproblems but stay in the basis that new blocks
are orthogonalised against.

Known null vectors of L (a mesh's connected components) can be given: they start the basis as
locked vectors, so the Krylov space never holds them. Found instead, their theta ``-1 / sigma``,
far above the others' ``1 / (lambda - sigma)``, sits in the small eigenproblems, whose rounding
then limits the other residuals to about ``eps * lambda_k / |sigma|``; given, the residuals
reach those of a dense solver.

At the end the k converged Ritz vectors are purified, ``y + Q B s / theta = A y / theta`` (a
free step of inverse iteration, as in ARPACK's shift-invert mode), M-orthonormalised and
rotated by a Rayleigh-Ritz step with the original pencil, ``eig(Y^T L Y)``, which gives the
eigenvalues as Rayleigh quotients of L (accurate to the square of the residual), ascending.

Products with a diagonal M are avoided altogether by working in ``M^{1/2} x``, where the M
inner product is the Euclidean one. numpy's and scipy's BLAS run on one thread meanwhile (see
``single_threaded_blas``). The start block is drawn from a seeded generator: the same input
gives the same output.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from contextlib import AbstractContextManager, nullcontext
from typing import Any

import numpy as np
import scipy.linalg
import scipy.sparse as sp
from scipy.linalg.blas import dgemm, dtrsm
from scipy.linalg.lapack import dpotrf, dsyevd

Solve = Callable[[np.ndarray], np.ndarray]
"""``solve(B) -> K^{-1} B`` for B a C-contiguous float64 array (n, r); returns (n, r)."""

_DROP = 1e-10  # a new direction whose part outside the basis is below this (relative) is noise
_GROUP = 4  # the most block steps between projections against the whole basis
_DANGER = 1e-9  # an old direction that a group picked up more of than this is projected every step
_TOO_MUCH = 1e-5  # a group that picked up more than this from the old basis halves the next
_MAX_DANGER = 64  # at most this many old directions are projected every step
_BASIS_BYTES = 2**31  # the default basis stays within this, where k allows
DEFAULT_BLOCK = 4
"""The default block size. Measured (one thread, basis 2 k + 32, k = 32, 64, 128): b = 4 took
0.65-0.86x the time of b = 8 on surfaces of 1,500 (SHREC07), 4,800 and 19,600 vertices and on a
5,400-vertex tetrahedral bunny (0.068 s against 0.080 s at 1,500 vertices and k = 128, 0.69 s
against 0.84 s at 19,600); b = 2, 3 and 5 were slower than 4 almost everywhere."""
SAFE_BLOCK = 8  # the smallest block of a solve again for a multiple eigenvalue


def single_threaded_blas() -> AbstractContextManager[Any]:
    """A context in which numpy's and scipy's BLAS run on one thread (threadpoolctl, if installed).

    The solver's dense work is many products of tall, thin blocks and small LAPACK calls: one
    thread loses little on an idle machine, and on a shared one OpenBLAS's threads waiting for
    each other made it several times slower. The limit is process-wide while it lasts. The
    libraries are looked up once per process (a lookup reads the process's memory map: about
    3 ms, more than a whole small solve), and nothing is changed where BLAS already runs on one
    thread.
    """
    controller = _blas_controller()
    if controller is None:
        return nullcontext()
    if all(lib.get("num_threads", 1) == 1 for lib in controller.info()):
        return nullcontext()
    return controller.limit(limits=1)


_CONTROLLERS: dict[int, Any] = {}


def _blas_controller() -> Any:
    """threadpoolctl's controller of the BLAS libraries loaded in this process (None without
    threadpoolctl), made once per process id (a forked child looks them up again)."""
    pid = os.getpid()
    if pid not in _CONTROLLERS:
        try:
            from threadpoolctl import ThreadpoolController
        except ImportError:  # pragma: no cover - threadpoolctl is a dependency
            _CONTROLLERS[pid] = None
        else:
            _CONTROLLERS[pid] = ThreadpoolController().select(user_api="blas")
    return _CONTROLLERS[pid]


def _eigh(A: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """All eigenpairs of the symmetric A (lower triangle read), ascending: LAPACK's divide and
    conquer ``dsyevd`` called directly (scipy's ``eigh`` wrapper costs more than the solve on
    the small matrices here); scipy's ``eigh`` where it reports a failure."""
    w, v, info = dsyevd(A, compute_v=1, lower=1)
    if info != 0:
        return scipy.linalg.eigh(A)
    return w, v


def _cholesky(A: np.ndarray) -> np.ndarray | None:
    """The upper Cholesky factor R (``A = R^T R``) of the symmetric A, or None where A is not
    positive definite (LAPACK ``dpotrf``)."""
    R, info = dpotrf(A, lower=0, clean=1)
    return None if info != 0 else R


class NotConvergedError(RuntimeError):
    """An eigensolver did not converge within its budget of solves (or could not run); from
    ``generalized_eigsh``: no solver found the k smallest pairs for certain."""


class _Mass:
    """Products with M: the identity (``None``) or a sparse matrix."""

    def __init__(self, M: Any = None) -> None:
        self.matrix: Any = M

    def apply(self, X: np.ndarray) -> np.ndarray:
        """M X for X (n, r) (X itself for the identity), Fortran-ordered."""
        if self.matrix is None:
            return X
        return np.asarray(self.matrix @ X, order="F")

    def norms(self, X: np.ndarray) -> np.ndarray:
        """The M-norms of the columns of X (n, r), (r,)."""
        return np.sqrt(np.maximum(np.einsum("ij,ij->j", X, self.apply(X)), 0.0))


def _project_out(X: np.ndarray, V: np.ndarray, mass: _Mass) -> np.ndarray:
    """One classical Gram-Schmidt pass: ``X -= V (V^T M X)`` in place; returns ``V^T M X`` (j, r).

    X (n, r) and V (n, j) are Fortran-ordered (views allowed), so the update is one in-place GEMM.
    """
    if V.shape[1] == 0:
        return np.zeros((0, X.shape[1]))
    # C^T = (M X)^T V, (r, j): this orientation of the skinny product runs 20-25% faster in
    # OpenBLAS than V^T (M X) (1,500 rows, j = 60-280, r = 4-16, one thread)
    Ct = dgemm(alpha=1.0, a=mass.apply(X), b=V, trans_a=1)
    dgemm(alpha=-1.0, a=V, b=Ct, trans_b=1, beta=1.0, c=X, overwrite_c=True)
    return Ct.T


def _subtract(X: np.ndarray, V: np.ndarray, C: np.ndarray) -> None:
    """``X -= V C`` in place, X (n, r) and V (n, j) Fortran-ordered, C (j, r)."""
    if V.shape[1]:
        dgemm(alpha=-1.0, a=V, b=C, beta=1.0, c=X, overwrite_c=True)


def _svqb(X: np.ndarray, ref: np.ndarray, mass: _Mass) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """M-orthonormalise the columns of X (n, r) against each other, dropping dependent ones.

    ``ref`` (r,) are the norms each column is measured against (a direction whose part left in X
    is below ``_DROP * ref`` is dropped). Returns ``Q`` (n, q) with ``Q^T M Q = I``, ``R`` (q, r)
    with ``X ~ Q R`` (exact but for the dropped directions), q <= r, and the kept singular values
    of ``X diag(1 / ref)``, ascending (q,).
    """
    G = X.T @ mass.apply(X)
    d = 1.0 / np.maximum(ref, np.finfo(float).tiny)
    ev, U = _eigh(G * d[:, None] * d[None, :])
    keep = ev > _DROP**2
    ev, U = ev[keep], U[:, keep]
    s = np.sqrt(ev)
    Q = np.asfortranarray(X @ (d[:, None] * U / s[None, :]))
    R = (s[:, None] * U.T) / d[None, :]
    return Q, R, s


def _orthonormalise(
    X: np.ndarray, V: np.ndarray, mass: _Mass, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Split a new block X (n, b) into the basis V (n, j) and an M-orthonormal remainder.

    Returns ``C`` (j, b), ``Q`` (n, b) and ``R`` (b, b) with ``X = V C + Q R`` (up to rounding and
    the dropped, numerically dependent directions), ``V^T M Q = 0`` and ``Q^T M Q = I``. Each pass
    is one block Gram-Schmidt projection followed by SVQB; a further pass (three at most) runs
    only where a pass took away much of the block's norm, the case in which one projection leaves
    an error above rounding. Where X has fewer than b independent directions outside V, Q is
    completed with random vectors and R's rows for them are 0.
    """
    n, b = X.shape
    X = np.array(X, dtype=np.float64, order="F", copy=True)
    C = np.zeros((V.shape[1], b))
    R = np.eye(b)
    for npass in range(3):
        before = mass.norms(X) if npass == 0 else np.ones(X.shape[1])
        C += _project_out(X, V, mass) @ R
        X, r, s = _svqb(X, before, mass)
        R = r @ R
        if s.size == 0 or s[0] > 0.5:
            break  # the projection took little away: orthogonal to working precision
    missing = b - X.shape[1]
    if missing:
        R = np.vstack([R, np.zeros((missing, b))])
    while X.shape[1] < b:  # random directions, orthogonal to V and X (a miss is next to impossible)
        fill = np.asfortranarray(rng.standard_normal((n, b - X.shape[1])))
        for _ in range(2):
            _project_out(fill, V, mass)
            _project_out(fill, X, mass)
        F, _, _ = _svqb(fill, mass.norms(fill), mass)
        X = np.asfortranarray(np.hstack([X, F]))
    return C, X, R


def mass_diagonal(M: Any) -> np.ndarray | None:
    """M's diagonal (float64) where M is diagonal: given as its diagonal (n,), or as a sparse
    matrix whose other stored entries are all zero (a lumped mass stored on L's pattern); None
    for a sparse M with nonzeros off the diagonal."""
    if isinstance(M, np.ndarray) and M.ndim == 1:
        return np.asarray(M, dtype=np.float64)
    if not sp.issparse(M):
        raise TypeError(f"M must be a sparse matrix or a 1-D array of its diagonal, got {type(M)}")
    Ms = sp.csr_matrix(M, dtype=np.float64)
    d = Ms.diagonal()
    if np.count_nonzero(Ms.data) == np.count_nonzero(d):  # explicit zeros off the diagonal
        return d
    return None


def _operator(
    M: Any, n: int, solve: Solve
) -> tuple[np.ndarray | None, _Mass, Callable[[np.ndarray], np.ndarray]]:
    """The coordinates to work in and the operator A in them.

    A diagonal M (given as its diagonal, or as a sparse matrix with no other nonzeros) is
    absorbed: with ``D = M^{1/2}`` the solver works on ``D x``, where the M inner product is
    the Euclidean one and A becomes ``D K^{-1} D``. Returns (the diagonal of D or None, the
    inner product's matrix, ``Q -> A Q`` for Fortran-ordered (n, r) Q, Fortran-ordered).
    """
    diag = mass_diagonal(M)
    if diag is not None:
        if diag.shape != (n,) or not bool((diag > 0).all()):
            raise ValueError(f"the diagonal of M must be ({n},) and positive")
        D = np.sqrt(diag)[:, None]

        def scaled(Q: np.ndarray) -> np.ndarray:
            rhs = np.empty(Q.shape)  # C-ordered for the solver
            np.multiply(Q, D, out=rhs)
            out = np.empty(Q.shape, order="F")
            np.multiply(solve(rhs), D, out=out)
            return out

        return D[:, 0], _Mass(), scaled
    Ms = sp.csr_matrix(M, dtype=np.float64)
    if Ms.shape != (n, n):
        raise ValueError(f"M must be ({n}, {n}), got {Ms.shape}")

    def general(Q: np.ndarray) -> np.ndarray:
        return np.asfortranarray(solve(np.ascontiguousarray(Ms @ Q)))

    return None, _Mass(Ms), general


class _KrylovSchur:
    """The state of one run of ``block_eigsh`` (see the module's docstring for the method).

    Columns of ``V`` (n, cap), Fortran-ordered: ``[0, nlock)`` locked, ``[nlock, m)`` active,
    ``[m, m + b)`` the newest block Q. ``T`` (cap, cap) holds the symmetric ``T`` of the
    relation on ``[0, m)``, ``B`` (b, cap) the coupling of Q, zero outside ``[lo, m)``.
    """

    def __init__(
        self,
        n: int,
        b: int,
        cap: int,
        mass: _Mass,
        op: Callable[[np.ndarray], np.ndarray],
        rng: np.random.Generator,
        null: np.ndarray,
        theta0: float,
        k: int,
    ) -> None:
        self.n, self.b, self.cap = n, b, cap
        self.mass, self.op, self.rng = mass, op, rng
        self.V = np.empty((n, cap), order="F")
        self.T = np.zeros((cap, cap))
        self.B = np.zeros((b, cap))
        c = self.nnull = null.shape[1]  # known null vectors: locked from the start
        self.V[:, :c] = null
        self.T[np.arange(c), np.arange(c)] = theta0
        start = rng.standard_normal((n, b))
        _, Q, _ = _orthonormalise(start, self.V[:, :c], mass, rng)
        self.V[:, c : c + b] = Q
        self.m = self.lo = self.nlock = c
        self.solves = 0
        # the locked vectors, purified (see purify), in their order: at most k are ever locked
        self.purified = np.empty((n, max(k, c)), order="F")
        self.purified[:, :c] = null
        self.danger = np.arange(c)  # old columns projected against at every step
        self.Vd = np.array(null, order="F")  # their copy, contiguous

    def _apply(self, Q: np.ndarray) -> np.ndarray:
        """A Q, Fortran-ordered (n, b)."""
        self.solves += Q.shape[1]
        return self.op(Q)

    def _set_danger(self, cols: np.ndarray) -> None:
        others = np.setdiff1d(cols, np.arange(self.nnull))[:_MAX_DANGER]
        self.danger = np.concatenate([np.arange(self.nnull), others])
        self.Vd = np.asfortranarray(self.V[:, self.danger])

    def exact_step(self) -> None:
        """One block step with a full projection against the basis (two passes, refills)."""
        V, T, B, m, b = self.V, self.T, self.B, self.m, self.b
        Q = V[:, m : m + b]
        Y = self._apply(Q)
        _subtract(Y, V[:, self.lo : m], B[:, self.lo : m].T)
        Cq = _project_out(Y, Q, self.mass)
        C, W, R = _orthonormalise(Y, V[:, : m + b], self.mass, self.rng)
        T[m : m + b, :m] = B[:, :m]
        T[:m, m : m + b] = B[:, :m].T
        Cq += C[m:]
        T[m : m + b, m : m + b] = 0.5 * (Cq + Cq.T)
        self.lo, self.m = m, m + b
        V[:, m + b : m + 2 * b] = W
        B[:] = 0.0
        B[:, m : m + b] = R

    def group(self, s: int) -> float | None:
        """s block steps with a deferred projection against the old basis (see the docstring).

        Returns the largest component a new column had along the old basis, or None (nothing
        changed but the solve count) where the group could not be completed.
        """
        V, b, g0, mass = self.V, self.b, self.m, self.mass
        sb = s * b
        H = np.zeros((sb + b, sb))  # A Q_i = (old) + sum_l Q_l H[l, i], blocks l, i of b columns
        for i in range(s):
            c = g0 + i * b
            Y = self._apply(V[:, c : c + b])
            ref = mass.norms(Y)
            if i == 0:
                _subtract(Y, V[:, self.lo : g0], self.B[:, self.lo : g0].T)
            else:
                Rp = H[i * b : c - g0 + b, (i - 1) * b : i * b]
                _subtract(Y, V[:, c - b : c], Rp.T)
                H[(i - 1) * b : i * b, i * b : (i + 1) * b] += Rp.T
            if self.danger.size:
                _project_out(Y, self.Vd, mass)
            H[: (i + 1) * b, i * b : (i + 1) * b] += _project_out(Y, V[:, g0 : c + b], mass)
            Qn, R, _ = _svqb(Y, ref, mass)
            if Qn.shape[1] < b:
                return None
            V[:, c + b : c + 2 * b] = Qn
            H[(i + 1) * b : (i + 2) * b, i * b : (i + 1) * b] = R
        # the deferred projection of Q_2 .. Q_{s+1} against the old basis, then Cholesky-QR
        new = V[:, g0 + b : g0 + sb + b]
        E = _project_out(new, V[:, :g0], mass)
        worst = float(np.abs(E).max()) if E.size else 0.0
        if worst > 1e-3:
            E += _project_out(new, V[:, :g0], mass)
        grp = V[:, g0 : g0 + sb + b]
        G = grp.T @ mass.apply(grp)
        N = _cholesky(0.5 * (G + G.T))
        if N is None or float(np.diagonal(N).min()) < 0.5:
            return None
        dtrsm(alpha=1.0, a=N, b=grp, side=1, lower=0, overwrite_b=True)  # grp := grp N^{-1}
        # T's new rows: A Q''_s = V_o (...) + Q'' (N H - corr) N_s^{-1}
        Es = np.zeros((g0, sb))
        Es[:, b:] = E[:, : sb - b]
        NH = N @ H
        NH[:b] -= N[:b, :b] @ (self.B[:, :g0] @ Es)
        Y = dtrsm(alpha=1.0, a=N[:sb, :sb], b=NH, side=1, lower=0)  # NH N_s^{-1}
        T = self.T
        T[g0 : g0 + b, :g0] = N[:b, :b] @ self.B[:, :g0]
        T[:g0, g0 : g0 + b] = T[g0 : g0 + b, :g0].T
        T[g0 : g0 + sb, g0 : g0 + sb] = 0.5 * (Y[:sb] + Y[:sb].T)
        self.m = g0 + sb
        self.lo = self.m - b
        self.B[:] = 0.0
        self.B[:, self.lo : self.m] = Y[sb:, sb - b :]
        if E.size:
            hot = np.flatnonzero(np.abs(E).max(axis=1) > _DANGER)
            if hot.size and not np.isin(hot, self.danger).all():
                self._set_danger(np.concatenate([self.danger, hot]))
        return worst

    def ritz(self, top: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The ``top`` largest active Ritz values (descending), their vectors in the active
        coordinates (m - nlock, top) and residual norms ``||B s||`` (top,)."""
        a, m = self.nlock, self.m
        ma = m - a
        top = min(top, ma)
        # all pairs by divide and conquer: about twice as fast as the subset driver here
        theta, S = _eigh(self.T[a:m, a:m])
        theta, S = theta[ma - top :], S[:, ma - top :]
        theta, S = theta[::-1], S[:, ::-1]
        res = np.linalg.norm(self.B[:, self.lo : m] @ S[self.lo - a :], axis=0)
        return theta, S, res

    def purify(self, theta: np.ndarray, S: np.ndarray, out: np.ndarray) -> None:
        """The Ritz vectors ``y = V_act s`` for the columns s of S, purified: ``A y / theta``,
        written into ``out`` (n, len(theta)), Fortran-contiguous (a column slice of an F array).

        From the relation, ``A y = theta y + Q B s``: one step of inverse iteration for free, as
        ARPACK's shift-invert mode does. It damps what rounding left along eigenvectors of
        large lambda, which L magnifies in the residual ``L y - lambda M y``.
        """
        a, m = self.nlock, self.m
        _gemm_into(out, self.V[:, a:m], S, beta=0.0)
        self._purified(out, theta, S)

    def _purified(self, Y: np.ndarray, theta: np.ndarray, S: np.ndarray) -> np.ndarray:
        """``Y + Q B s / theta`` in place for Y = V_act S (n, len(theta)), Fortran-contiguous."""
        a, m, lo, b = self.nlock, self.m, self.lo, self.b
        coef = (self.B[:, lo:m] @ S[lo - a :]) / theta[None, :]
        _gemm_into(Y, self.V[:, m : m + b], coef, beta=1.0)
        return Y

    def restart(
        self, theta: np.ndarray, S: np.ndarray, lock: np.ndarray, keep: int, edge: float
    ) -> None:
        """Keep the first ``keep`` Ritz vectors, locking those indexed by ``lock``; locked ones
        with theta above ``100 edge`` (far above the wanted end) join the danger set."""
        V, T, B, b, a, m = self.V, self.T, self.B, self.b, self.nlock, self.m
        order = np.concatenate([lock, np.setdiff1d(np.arange(keep), lock)])
        p, nl = order.size, lock.size
        Snew = np.asfortranarray(S[:, order])
        Bnew = B[:, self.lo : m] @ Snew[self.lo - a :]
        _rotate_in_place(V, a, m, Snew)  # V[:, a : a + p] = V[:, a:m] Snew
        if nl:  # the locked vectors come first: their purification starts from the rotation
            fresh = self.purified[:, a : a + nl]
            fresh[:] = V[:, a : a + nl]
            self._purified(fresh, theta[lock], S[:, lock])  # (Q, columns m .. m + b: intact)
        V[:, a + p : a + p + b] = V[:, m : m + b]
        T[a:, :] = 0.0
        T[:, a:] = 0.0
        idx = np.arange(a, a + p)
        T[idx, idx] = theta[order]
        B[:] = 0.0
        B[:, a + nl : a + p] = Bnew[:, nl:]
        self.m, self.nlock, self.lo = a + p, a + nl, a + nl
        self._set_danger(np.flatnonzero(np.diagonal(T)[: self.nlock] > 100.0 * edge))


def _gemm_into(C: np.ndarray, A: np.ndarray, B: np.ndarray, beta: float) -> None:
    """``C = A B + beta C`` in place (C a Fortran-contiguous float64 array or column slice of
    one; scipy's dgemm returns a copy otherwise, written back)."""
    out = dgemm(alpha=1.0, a=A, b=B, beta=beta, c=C, overwrite_c=True)
    if out is not C:
        C[:] = out


_ROTATION_BLOCK_BYTES = 4 * 2**20


def _rotate_in_place(V: np.ndarray, a: int, m: int, S: np.ndarray) -> None:
    """``V[:, a : a + p] = V[:, a:m] S`` for S (m - a, p), p <= m - a, V Fortran-ordered: by
    blocks of rows (about 4 MiB of V each), so that the restart needs no (n, p) copy of the
    rotated basis (at 100k vertices and k = 128, 300 MB)."""
    n, p = V.shape[0], S.shape[1]
    rows = max(64, _ROTATION_BLOCK_BYTES // (8 * max(m - a, 1)))
    out = np.empty((min(rows, n), p), order="F")
    for r0 in range(0, n, rows):
        r1 = min(n, r0 + rows)
        blk = out[: r1 - r0]
        np.matmul(V[r0:r1, a:m], S, out=blk)
        V[r0:r1, a : a + p] = blk


def block_eigsh(
    L: Any,
    M: Any,
    k: int,
    sigma: float,
    solve: Solve,
    *,
    block_size: int | None = None,
    max_basis: int | None = None,
    tol: float = 1e-12,
    max_solves: int | None = None,
    seed: int = 0,
    nullspace: np.ndarray | None = None,
    notes: list[str] | None = None,
    check: Callable[[np.ndarray], bool] | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """The k smallest eigenpairs of ``L x = lambda M x`` by block Krylov-Schur on ``(L - sigma M)^{-1} M``.

    Args:
        L: (n, n) symmetric sparse matrix (anything with ``L @ X`` for X (n, r)).
        M: (n, n) symmetric positive definite sparse matrix, or its diagonal (n,).
        k: how many eigenpairs, 1 <= k.
        sigma: the shift, below the smallest eigenvalue (so that ``L - sigma M`` is positive
            definite; the caller has factored it into ``solve``).
        solve: ``solve(B)`` = ``(L - sigma M)^{-1} B`` for a C-contiguous (n, r) float64 B.
        block_size: b, the right-hand sides per solve. A block Krylov space holds at most b
            directions of an eigenspace, so eigenvalues of multiplicity up to b are found for
            certain; beyond, only as rounding reveals them. None (the default): b = 4
            (``DEFAULT_BLOCK``, the fastest measured), and where the result holds an eigenvalue
            b times or more (an exact multiplicity, such as a symmetric mesh's, that may have
            more copies than the block could find), ``check`` decides, and where it does not
            accept them the problem is solved again with a block of twice that multiplicity,
            at least ``SAFE_BLOCK`` (or a narrower one, of more than the multiplicity, that the
            basis can hold), until no eigenvalue fills its block: every copy of a multiple eigenvalue
            is found for certain, or ``NotConvergedError`` says that no block wide enough could
            run.
        max_basis: the most basis vectors kept before a thick restart (default 4 k + 96, at
            most n / 2: a basis nearly as large as the space, where eigenvectors can be missed
            for good at a restart, is left to other methods; and at most what fits in 2 GiB
            where that still leaves k + 4 b).
        tol: convergence when the residual ``||A y - theta y||_M <= tol * theta`` for each
            of the k wanted Ritz pairs of ``A = (L - sigma M)^{-1} M``.
        max_solves: the most right-hand sides solved before giving up (default 40 k + 1000),
            in each solve.
        seed: seeds the random start block (and any refills of dependent directions).
        nullspace: (n, c) vectors known to span part of L's null space (for a Laplacian, the
            indicator vectors of the connected components), or None. They are returned as the
            eigenvalue-0 pairs and kept out of the Krylov space from the start. Worth giving:
            their theta ``-1 / sigma`` dwarfs the others, and a null vector found by the
            iteration stays in its small eigenproblems, whose rounding then limits the
            residuals of the others to about ``eps * lambda_k / |sigma|``.
        notes: a list that gets a line for each solve again with a larger block, or None.
        check: with ``block_size=None``, called with the eigenvalues (k,) where one fills its
            block: True accepts them (say, a count of the eigenvalues below a bound by
            Sylvester's law of inertia, as ``eigsh`` does); None solves again.

    Returns:
        ``evals`` (k,) ascending and ``evecs`` (n, k) with ``evecs^T M evecs = I``.

    Raises:
        NotConvergedError: not converged within ``max_solves``, or k too large for the basis
            (which must hold ``k + 2 block_size`` vectors), or (default block size) an
            eigenvalue that filled its block could not be solved again with a wider one.
    """
    with single_threaded_blas():
        if block_size is not None:
            return _block_eigsh(
                L, M, k, sigma, solve, block_size, max_basis, tol, max_solves, seed, nullspace
            )
        b = DEFAULT_BLOCK
        evals, evecs = _block_eigsh(
            L, M, k, sigma, solve, b, max_basis, tol, max_solves, seed, nullspace
        )
        # the given null vectors come first, as the eigenvalue-0 pairs: not found by the blocks
        given = 0 if nullspace is None else np.asarray(nullspace).reshape(L.shape[0], -1).shape[1]
        while True:
            copies = largest_multiplicity(evals[min(given, k) :])
            if copies < b:
                return evals, evecs
            if check is not None and check(evals):
                if notes is not None:
                    notes.append(f"block: an eigenvalue found {copies} times, checked")
                return evals, evecs
            wider = max(SAFE_BLOCK, 2 * copies)
            while True:  # twice the copies, or halfway towards copies + 1 until one fits
                try:
                    evals, evecs = _block_eigsh(
                        L, M, k, sigma, solve, wider, max_basis, tol, max_solves, seed, nullspace
                    )
                    break
                except NotConvergedError as err:
                    if wider <= copies + 1:
                        raise NotConvergedError(
                            f"an eigenvalue found {copies} times with block size {b} may have "
                            f"more copies, and no block of more than {copies} could run ({err})"
                        ) from None
                    wider = max(copies + 1, (wider + copies) // 2)
            if notes is not None:
                notes.append(
                    f"block: an eigenvalue found {copies} times with block size {b}: "
                    f"solved again with block size {wider}"
                )
            b = wider


def largest_multiplicity(evals: np.ndarray, rtol: float = 1e-8) -> int:
    """The length of the longest run of equal values in the ascending ``evals`` (neighbours
    within ``rtol`` of their size, or within 1e-10 of the largest size near zero); 0 for none."""
    if evals.size == 0:
        return 0
    size = np.abs(evals)
    # near zero, an absolute floor: a zero eigenvalue's copies come out as noise of 1e-15 times
    # the largest, of either sign
    floor = 1e-10 * float(size.max())
    tol = np.maximum(rtol * np.maximum(size[1:], size[:-1]), floor)
    best = run = 1
    for equal in np.diff(evals) <= tol:
        run = run + 1 if equal else 1
        best = max(best, run)
    return best


def _block_eigsh(
    L: Any,
    M: Any,
    k: int,
    sigma: float,
    solve: Solve,
    block_size: int,
    max_basis: int | None,
    tol: float,
    max_solves: int | None,
    seed: int,
    nullspace: np.ndarray | None,
) -> tuple[np.ndarray, np.ndarray]:
    n = L.shape[0]
    if isinstance(k, bool) or not isinstance(k, int | np.integer) or not 1 <= k <= n:
        raise ValueError(f"k must be an int in [1, {n}], got {k!r}")
    scale, mass, op = _operator(M, n, solve)
    null = _null_basis(L, nullspace, n, scale, mass)
    if null.shape[1] >= k:  # nothing to iterate for
        return _rayleigh_ritz(L, null[:, :k], scale)
    b = block_size
    if max_basis is None:  # 4 k + 96, within half the space and (past k + 4 b) 2 GiB
        mmax = min(4 * k + 96, n // 2, max(k + 4 * b, _BASIS_BYTES // (8 * n)))
    else:
        mmax = min(max(max_basis, k + 2 * b), n - b)
    budget = max_solves if max_solves is not None else 40 * k + 1000
    if b < 1 or mmax < k + 2 * b:
        raise NotConvergedError(f"no room for a basis of {k} + 2 * {b} vectors among n = {n}")
    ks = _KrylovSchur(n, b, mmax + b, mass, op, np.random.default_rng(seed), null, -1.0 / sigma, k)
    s, exact_left = 1, 2  # the first steps are exact (cheap: the basis is small)
    last: tuple[int, float] | None = None  # (solves, worst relative residual) at the last test
    # the Ritz pairs (an eigh of T, the dearest step on small meshes) are tested at restarts and
    # once the basis could hold the wanted pairs, then where the residuals' rate predicts
    next_test = ks.solves + (k - ks.nlock + 2 * b)
    while True:
        room = (mmax - ks.m) // b
        if exact_left > 0:
            ks.exact_step()
            exact_left -= 1
        else:
            got = ks.group(min(s, room))
            if got is None:
                exact_left, s = 1, 1
                continue
            s = max(1, s // 2) if got > _TOO_MUCH else min(2 * s, _GROUP)
        want = k - ks.nlock
        restart = ks.m + b > mmax
        if not restart and ks.solves < next_test and ks.solves < budget:
            continue
        keep = min(ks.m - ks.nlock - b, want + max(b, (mmax - k) // 2))
        theta, S, res = ks.ritz(keep if restart else want)
        conv = res[:want] <= tol * np.abs(theta[:want])
        if theta.size >= want and bool(conv.all()):
            break
        if ks.solves >= budget:
            raise NotConvergedError(f"{int(conv.sum()) + ks.nlock} of {k} converged")
        # the next group ends where the residuals, shrinking as fast as since the last test,
        # would reach tol: fewer solves past convergence
        worst = float(np.max(res[:want] / np.abs(theta[:want]))) if theta.size >= want else np.inf
        next_test = ks.solves + b
        if last is not None and worst < last[1] and np.isfinite(worst):
            rate = np.log(last[1] / worst) / (ks.solves - last[0])
            needed = int(np.ceil(np.log(worst / tol) / rate))
            s = max(1, min(s, int(np.ceil(needed / b))))
            next_test = ks.solves + max(b, int(0.8 * needed))
        last = (ks.solves, worst)
        if restart:
            ks.restart(theta, S, np.flatnonzero(conv), keep, float(theta[want - 1]))

    # the k largest converged: locked ones and the converged active Ritz pairs
    a = ks.nlock
    best = np.concatenate([np.diagonal(ks.T)[:a], theta[:want]])
    pick = np.argsort(-best, kind="stable")[:k]
    X = np.empty((n, k), order="F")
    locked = pick[pick < a]
    X[:, : locked.size] = ks.purified[:, locked]
    active = pick[pick >= a] - a
    ks.purify(theta[active], S[:, active], X[:, locked.size :])
    del ks  # the basis (n, up to 4 k + 100): not held through the Rayleigh-Ritz step's copies
    # purification moved the vectors by about tol: M-orthonormalise (Cholesky QR) before the
    # Rayleigh-Ritz step with L
    R = _cholesky(X.T @ mass.apply(X))
    if R is None:
        raise NotConvergedError("the converged Ritz vectors are numerically dependent")
    dtrsm(alpha=1.0, a=R, b=X, side=1, lower=0, overwrite_b=True)
    return _rayleigh_ritz(L, X, scale)


def sparse_times_dense(A: Any, X: np.ndarray) -> np.ndarray:
    """``A @ X`` for a sparse A (n, n') and a dense X (n', r), C-ordered: the numba backend's
    serial CSR kernel where A is a float64 CSR matrix, scipy's product otherwise. About 1.6x
    faster than scipy's for many columns (20k rows, 128 columns: 5 ms against 8 ms)."""
    real = X.dtype.kind == "f" or X.dtype.kind in "iu"
    fits = X.ndim == 2 and X.shape[0] == A.shape[1]
    if sp.issparse(A) and A.format == "csr" and A.dtype == np.float64 and real and fits:
        from ..kernels.numba_cpu import csr_dense_product

        return csr_dense_product(A.indptr, A.indices, A.data, X)
    return np.ascontiguousarray(A @ X)


def _rayleigh_ritz(
    L: Any, X: np.ndarray, scale: np.ndarray | None
) -> tuple[np.ndarray, np.ndarray]:
    """Rayleigh-Ritz with L on the M-orthonormal X (n, k) in working coordinates: ascending
    eigenvalues (k,) and vectors (n, k) in the original ones."""
    X = np.array(X, order="C")
    if scale is not None:
        X /= scale[:, None]
    H = X.T @ sparse_times_dense(L, X)
    evals, U = _eigh(0.5 * (H + H.T))
    return evals, X @ U


def _null_basis(
    L: Any, nullspace: np.ndarray | None, n: int, scale: np.ndarray | None, mass: _Mass
) -> np.ndarray:
    """The given null vectors, checked, in working coordinates and M-orthonormal (n, c)."""
    if nullspace is None:
        return np.empty((n, 0), order="F")
    Z = np.asarray(nullspace, dtype=np.float64).reshape(n, -1)
    size = float(abs(L).sum(axis=0).max()) if L.shape[0] else 0.0
    if (np.abs(np.asarray(L @ Z)) > 1e-10 * size * np.abs(Z).max(axis=0)).any():
        raise ValueError("nullspace: L @ nullspace is not zero")
    if scale is not None:
        Z = Z * scale[:, None]
    Q, _, _ = _svqb(np.asfortranarray(Z), mass.norms(Z), mass)
    if Q.shape[1] < Z.shape[1]:
        raise ValueError(
            f"nullspace: its {Z.shape[1]} columns are linearly dependent (give linearly "
            "independent null vectors, e.g. one indicator per component)"
        )
    return Q
