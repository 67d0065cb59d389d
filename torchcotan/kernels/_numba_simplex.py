"""Fused per-simplex kernels for the CPU, compiled with numba (the numba backend's inner loops).

Every kernel loops over simplices and does, for one simplex, exactly what ``torch_ops`` does
for a whole batch with tensor ops; the two are tested against each other. Local work is always
done in float64, whatever the input dtype, which is what keeps float32 slivers accurate.

Conventions shared by all kernels (see docs/MATH.md):
- a simplex has k = n + 1 vertices p_0..p_n; ``E`` holds the rows e_a = p_{a+1} - p_0 (n x m);
- ``E^T = Q R`` (modified Gram-Schmidt), so ``G = E E^T = R^T R``;
- ``U = R^{-1}``; the rows t_a of ``U`` satisfy g_a . g_b = t_a . t_b for the barycentric
  gradients g of vertices 1..n, and t for vertex 0 is minus their sum;
- the local weight of pair (a, b) is w_ab = -V t_a . t_b (the cotan weight with its 1/(n(n-1))
  factor included); pairs are listed in ``simplex_edge_order(n)`` order;
- a simplex whose relative volume sqrt(det G) / prod |e_a| is <= ``tol`` is degenerate: it gets
  zero volume, zero weights and zero gradient.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

_CHUNK = 2048  # simplices per work item: amortises scratch allocation, keeps threads busy

_INVALID = np.int8(2)
_DEGENERATE = np.int8(1)


@nb.njit(cache=True, inline="always", error_model="numpy")
def _factorial(n: int) -> float:
    f = 1.0
    for i in range(2, n + 1):
        f *= i
    return f


@nb.njit(cache=True, inline="always", error_model="numpy")
def _load_edges(verts, simp, s, E) -> None:  # type: ignore[no-untyped-def]
    n, m = E.shape
    i0 = simp[s, 0]
    for a in range(n):
        ia = simp[s, a + 1]
        for c in range(m):
            E[a, c] = np.float64(verts[ia, c]) - np.float64(verts[i0, c])


@nb.njit(cache=True, inline="always", error_model="numpy")
def _qr(E, Q, R, tol) -> tuple[float, bool]:  # type: ignore[no-untyped-def]
    """Fill Q (rows q_j) and upper-triangular R with E^T = Q^T R; return (sqrt det G, valid)."""
    n, m = E.shape
    sqrtdet = 1.0
    scale = 1.0
    for j in range(n):
        nrm2 = 0.0
        for c in range(m):
            Q[j, c] = E[j, c]
            nrm2 += E[j, c] * E[j, c]
        scale *= math.sqrt(nrm2)
        for i in range(j):  # modified Gram-Schmidt: R is backward stable without re-orthogonalising
            r = 0.0
            for c in range(m):
                r += Q[i, c] * Q[j, c]
            R[i, j] = r
            for c in range(m):
                Q[j, c] -= r * Q[i, c]
        nv = 0.0
        for c in range(m):
            nv += Q[j, c] * Q[j, c]
        nv = math.sqrt(nv)
        R[j, j] = nv
        sqrtdet *= nv
        if nv > 0.0:
            inv = 1.0 / nv
            for c in range(m):
                Q[j, c] *= inv
        for i in range(j + 1, n):
            R[i, j] = 0.0
    return sqrtdet, sqrtdet > tol * scale


@nb.njit(cache=True, inline="always", error_model="numpy")
def _cholesky_from_sq_lengths(sq, pair_index, R, tol) -> tuple[float, np.int8]:  # type: ignore[no-untyped-def]
    """Cholesky G = R^T R of the Gram matrix built from squared edge lengths of one simplex.

    Returns (sqrt det G, status) with status 0 valid, 1 degenerate, 2 not realisable
    (a squared height clearly negative: the Cayley-Menger / triangle inequalities fail).

    The pivot ``acc`` is the squared height of vertex j + 1 over the earlier edges; it counts
    as zero (degenerate) up to its rounding (``_pivot_noise``): the squared lengths' relative
    rounding tol and the float64 arithmetic's, amplified by the coordinates of e_j along the
    earlier edges (a flat tetrahedron on a thin triangle: measured against ``16 tol |e_j|^2``
    alone, its noise passed for a height, and its weights were 1e6).
    """
    n = R.shape[0]
    sqrtdet = 1.0
    neg_tol = math.sqrt(tol)
    status = np.int8(0)
    for j in range(n):
        gjj = sq[pair_index[0, j + 1]]
        for i in range(j + 1):
            if i == j:
                gij = gjj
            else:
                gij = 0.5 * (sq[pair_index[0, i + 1]] + gjj - sq[pair_index[i + 1, j + 1]])
            acc = gij
            for k in range(i):
                acc -= R[k, i] * R[k, j]
            if i < j:
                R[i, j] = acc / R[i, i] if R[i, i] > 0.0 else 0.0
            else:
                noise = _pivot_noise(sq, pair_index, R, j, gjj, tol)
                if acc < -max(neg_tol * gjj, noise):
                    return 0.0, _INVALID
                if acc <= noise or gjj <= 0.0:
                    status = _DEGENERATE
                    R[j, j] = 0.0
                else:
                    R[j, j] = math.sqrt(acc)
                sqrtdet *= R[j, j]
        for i in range(j + 1, n):
            R[i, j] = 0.0
    return sqrtdet, status


_EPS64 = float(np.finfo(np.float64).eps)


@nb.njit(cache=True, inline="always", error_model="numpy")
def _pivot_noise(sq, pair_index, R, j, gjj, tol) -> float:  # type: ignore[no-untyped-def]
    """How far rounding can move pivot j of ``_cholesky_from_sq_lengths``, the squared height
    of vertex j + 1 over vertices 0 .. j: ``4 tol eta_c + 32 eps64 eta_u``.

    With y the coordinates of e_j along the earlier edges (``R_j y = R[:j, j]``, R_j the
    leading j x j block), the height is the affine combination ``sum_v c_v p_v`` with
    ``c_{j+1} = 1``, ``c_{a+1} = -y_a``, ``c_0 = sum_a y_a - 1`` (summing to 0), whose squared
    length is ``-1/2 sum_vw c_v c_w l_vw^2``: a relative rounding tol of the squared lengths
    moves it by at most ``tol eta_c``, ``eta_c = sum_{v<w} |c_v c_w| l_vw^2``. The float64
    arithmetic rounds every Gram entry ``G_ab = (l_0a^2 + l_0b^2 - l_ab^2) / 2`` apart, by
    about ``eps64 M_ab^2`` (M_ab the longer of e_a, e_b): first order ``eps64 eta_u``,
    ``eta_u = |e_j|^2 + 2 sum_a |y_a| M_aj^2 + sum_ab |y_a| |y_b| M_ab^2``. (A flat simplex's
    computed pivot stayed within 1.7 eps64 eta_u of zero for float64 input, in 12,000 random
    and grid cases; measured against ``16 tol |e_j|^2`` alone, as before, the noise on a thin
    earlier pivot passed for a height, and the weights of a flat tetrahedron were 1e6.)
    ``4 tol + 32 eps64`` times ``|e_j|^2`` where an earlier pivot is zero (the simplex is
    degenerate then anyway). y is kept in R's zero lower triangle, row j, and cleared.
    """
    if j == 0 or gjj <= 0.0:
        return (4.0 * tol + 32.0 * _EPS64) * gjj
    if j == 1:  # the second pivot of every simplex (a triangle's only other): the sums unrolled
        if R[0, 0] <= 0.0:
            return (4.0 * tol + 32.0 * _EPS64) * gjj
        y = R[0, 1] / R[0, 0]
        l01, l12 = sq[pair_index[0, 1]], sq[pair_index[1, 2]]
        c0 = abs(y - 1.0)
        eta_u = gjj + 2.0 * abs(y) * max(l01, gjj) + y * y * l01
        eta_c = c0 * gjj + c0 * abs(y) * l01 + abs(y) * l12
        return 4.0 * tol * eta_c + 32.0 * _EPS64 * eta_u
    for a in range(j - 1, -1, -1):
        if R[a, a] <= 0.0:
            for c in range(j):
                R[j, c] = 0.0
            return (4.0 * tol + 32.0 * _EPS64) * gjj
        acc = R[a, j]
        for b in range(a + 1, j):
            acc -= R[a, b] * R[j, b]
        R[j, a] = acc / R[a, a]
    eta_u = gjj
    c0 = -1.0
    for a in range(j):
        ya = abs(R[j, a])
        c0 += R[j, a]
        eta_u += 2.0 * ya * max(sq[pair_index[0, a + 1]], gjj)
        for b in range(j):
            eta_u += ya * abs(R[j, b]) * max(sq[pair_index[0, a + 1]], sq[pair_index[0, b + 1]])
    # eta_c over the vertex pairs: vertex 0 (c0), a + 1 (-y_a), j + 1 (1)
    eta_c = abs(c0) * sq[pair_index[0, j + 1]]
    for a in range(j):
        ya = abs(R[j, a])
        eta_c += abs(c0) * ya * sq[pair_index[0, a + 1]] + ya * sq[pair_index[a + 1, j + 1]]
        for b in range(a + 1, j):
            eta_c += ya * abs(R[j, b]) * sq[pair_index[a + 1, b + 1]]
    for a in range(j):
        R[j, a] = 0.0
    return 4.0 * tol * eta_c + 32.0 * _EPS64 * eta_u


@nb.njit(cache=True, inline="always", error_model="numpy")
def _inverse_rows(R, T) -> None:  # type: ignore[no-untyped-def]
    """T[1:] = rows of U = R^{-1}; T[0] = -sum of them (the gradient of vertex 0)."""
    n = R.shape[0]
    for j in range(n):
        T[j + 1, j] = 1.0 / R[j, j]
        for i in range(j - 1, -1, -1):
            acc = 0.0
            for k in range(i + 1, j + 1):
                acc += R[i, k] * T[k + 1, j]
            T[i + 1, j] = -acc / R[i, i]
        for i in range(j + 1, n):
            T[i + 1, j] = 0.0
    for c in range(n):
        acc = 0.0
        for a in range(n):
            acc += T[a + 1, c]
        T[0, c] = -acc


@nb.njit(cache=True, inline="always", error_model="numpy")
def _pair_weights(T, vol, pa, pb, w) -> None:  # type: ignore[no-untyped-def]
    n = T.shape[1]
    for p in range(pa.shape[0]):
        a = pa[p]
        b = pb[p]
        acc = 0.0
        for c in range(n):
            acc += T[a, c] * T[b, c]
        w[p] = -vol * acc


@nb.njit(cache=True, inline="always", error_model="numpy")
def _gram_bar(T, vol, wbar, pa, pb, Kfb, A, Kbar, M, Gbar) -> None:  # type: ignore[no-untyped-def]
    """Gbar = V (<Kbar, A>/2 A - A Kbar A) for the upstream gradient wbar of the pair weights."""
    n = T.shape[1]
    k = n + 1
    for a in range(k):
        for b in range(k):
            Kfb[a, b] = 0.0
    for p in range(pa.shape[0]):
        half = -0.5 * wbar[p]
        Kfb[pa[p], pb[p]] = half
        Kfb[pb[p], pa[p]] = half
    for i in range(n):
        for j in range(n):
            Kbar[i, j] = Kfb[i + 1, j + 1] - Kfb[0, j + 1] - Kfb[i + 1, 0] + Kfb[0, 0]
            acc = 0.0
            for c in range(n):
                acc += T[i + 1, c] * T[j + 1, c]
            A[i, j] = acc
    cbar = 0.0
    for i in range(n):
        for j in range(n):
            cbar += Kbar[i, j] * A[i, j]
    for i in range(n):  # M = Kbar A
        for j in range(n):
            acc = 0.0
            for c in range(n):
                acc += Kbar[i, c] * A[c, j]
            M[i, j] = acc
    for i in range(n):  # Gbar = V (cbar/2 A - A M)
        for j in range(n):
            acc = 0.0
            for c in range(n):
                acc += A[i, c] * M[c, j]
            Gbar[i, j] = vol * (0.5 * cbar * A[i, j] - acc)


@nb.njit(cache=True, inline="always", error_model="numpy")
def _part_range(part, nparts, S):  # type: ignore[no-untyped-def]
    return (S * part) // nparts, (S * (part + 1)) // nparts


@nb.njit(cache=True, parallel=True, nogil=True, error_model="numpy")
def edge_weights_forward(verts, simp, pair_edge, pa, pb, tol, partial):  # type: ignore[no-untyped-def]
    """Accumulate pair weights into edges: partial (nparts, B, E), zeroed, one slab per part.

    Simplices are split into nparts contiguous ranges, each summed into its own slab, so the
    result (the sum of the slabs) does not depend on thread scheduling.
    """
    nparts, B, _ = partial.shape
    S, k = simp.shape
    n = k - 1
    m = verts.shape[2]
    P = pa.shape[0]
    nfact = _factorial(n)
    for job in nb.prange(nparts * B):
        part = job // B
        bi = job % B
        s0, s1 = _part_range(part, nparts, S)
        E = np.empty((n, m))
        Q = np.empty((n, m))
        R = np.empty((n, n))
        T = np.empty((k, n))
        w = np.empty(P)
        vb = verts[bi]
        out = partial[part, bi]
        for s in range(s0, s1):
            _load_edges(vb, simp, s, E)
            sqrtdet, valid = _qr(E, Q, R, tol)
            if not valid:
                continue
            _inverse_rows(R, T)
            _pair_weights(T, sqrtdet / nfact, pa, pb, w)
            for p in range(P):
                out[pair_edge[s, p]] += w[p]


@nb.njit(cache=True, parallel=True, nogil=True, error_model="numpy")
def volumes_forward(verts, simp, tol, vol_out):  # type: ignore[no-untyped-def]
    """Volumes (B, S) from verts (B, V, m) and simplices (S, n+1)."""
    B = verts.shape[0]
    S, k = simp.shape
    n = k - 1
    m = verts.shape[2]
    nfact = _factorial(n)
    nchunks = (S + _CHUNK - 1) // _CHUNK
    for job in nb.prange(B * nchunks):
        bi = job // nchunks
        c0 = (job % nchunks) * _CHUNK
        E = np.empty((n, m))
        Q = np.empty((n, m))
        R = np.empty((n, n))
        vb = verts[bi]
        for s in range(c0, min(S, c0 + _CHUNK)):
            _load_edges(vb, simp, s, E)
            sqrtdet, valid = _qr(E, Q, R, tol)
            vol_out[bi, s] = sqrtdet / nfact if valid else 0.0


@nb.njit(cache=True, parallel=True, nogil=True, error_model="numpy")
def edge_weights_backward(verts, simp, pair_edge, pa, pb, tol, wbar, partial):  # type: ignore[no-untyped-def]
    """Vertex gradients for upstream edge-weight gradients wbar (B, E): partial (nparts, B, V, m)."""
    nparts, B, _, m = partial.shape
    S, k = simp.shape
    n = k - 1
    P = pa.shape[0]
    nfact = _factorial(n)
    for job in nb.prange(nparts * B):
        part = job // B
        bi = job % B
        s0, s1 = _part_range(part, nparts, S)
        E = np.empty((n, m))
        Q = np.empty((n, m))
        R = np.empty((n, n))
        T = np.empty((k, n))
        Kfb = np.empty((k, k))
        A = np.empty((n, n))
        Kbar = np.empty((n, n))
        M = np.empty((n, n))
        Gbar = np.empty((n, n))
        wb = np.empty(P)
        vb = verts[bi]
        out = partial[part, bi]
        for s in range(s0, s1):
            _load_edges(vb, simp, s, E)
            sqrtdet, valid = _qr(E, Q, R, tol)
            if not valid:
                continue
            _inverse_rows(R, T)
            for p in range(P):
                wb[p] = wbar[bi, pair_edge[s, p]]
            _gram_bar(T, sqrtdet / nfact, wb, pa, pb, Kfb, A, Kbar, M, Gbar)
            i0 = simp[s, 0]
            for c in range(m):  # Ebar = 2 Gbar E; pbar_{a+1} = Ebar_a, pbar_0 = -sum
                total = 0.0
                for a in range(n):
                    acc = 0.0
                    for j in range(n):
                        acc += Gbar[a, j] * E[j, c]
                    out[simp[s, a + 1], c] += 2.0 * acc
                    total += 2.0 * acc
                out[i0, c] -= total


@nb.njit(cache=True, parallel=True, nogil=True, error_model="numpy")
def volumes_backward(verts, simp, pa, pb, tol, volbar, partial):  # type: ignore[no-untyped-def]
    """The note's eq. (1), grad_{p_a} V = sum_b w_ab (p_a - p_b), times volbar (B, S).

    Accumulates into partial (nparts, B, V, m), zeroed, one slab per contiguous simplex range.
    """
    nparts, B, _, m = partial.shape
    S, k = simp.shape
    n = k - 1
    P = pa.shape[0]
    nfact = _factorial(n)
    for job in nb.prange(nparts * B):
        part = job // B
        bi = job % B
        s0, s1 = _part_range(part, nparts, S)
        E = np.empty((n, m))
        Q = np.empty((n, m))
        R = np.empty((n, n))
        T = np.empty((k, n))
        w = np.empty(P)
        vb = verts[bi]
        out = partial[part, bi]
        for s in range(s0, s1):
            _load_edges(vb, simp, s, E)
            sqrtdet, valid = _qr(E, Q, R, tol)
            if not valid:
                continue
            _inverse_rows(R, T)
            _pair_weights(T, sqrtdet / nfact, pa, pb, w)
            g = volbar[bi, s]
            for p in range(P):
                a = pa[p]
                b = pb[p]
                ia = simp[s, a]
                ib = simp[s, b]
                for c in range(m):
                    # p_a - p_b, with p_x - p_0 = E[x-1] (and 0 for x = 0)
                    d = (E[a - 1, c] if a > 0 else 0.0) - E[b - 1, c]
                    out[ia, c] += g * w[p] * d
                    out[ib, c] -= g * w[p] * d


@nb.njit(cache=True, parallel=True, nogil=True, error_model="numpy")
def intrinsic_forward(sq, pa, pb, pair_index, tol, w_out, vol_out, status_out):  # type: ignore[no-untyped-def]
    """Pair weights and volumes (B, S, P), (B, S) from squared edge lengths (B, S, P)."""
    B, S, P = sq.shape
    k = pair_index.shape[0]
    n = k - 1
    nfact = _factorial(n)
    nchunks = (S + _CHUNK - 1) // _CHUNK
    for job in nb.prange(B * nchunks):
        bi = job // nchunks
        c0 = (job % nchunks) * _CHUNK
        R = np.empty((n, n))
        T = np.empty((k, n))
        w = np.empty(P)
        row = np.empty(P)
        for s in range(c0, min(S, c0 + _CHUNK)):
            for p in range(P):
                row[p] = np.float64(sq[bi, s, p])
            sqrtdet, status = _cholesky_from_sq_lengths(row, pair_index, R, tol)
            status_out[bi, s] = status
            if status != 0:
                vol_out[bi, s] = 0.0
                for p in range(P):
                    w_out[bi, s, p] = 0.0
                continue
            vol = sqrtdet / nfact
            vol_out[bi, s] = vol
            _inverse_rows(R, T)
            _pair_weights(T, vol, pa, pb, w)
            for p in range(P):
                w_out[bi, s, p] = w[p]


@nb.njit(cache=True, parallel=True, nogil=True, error_model="numpy")
def intrinsic_backward(sq, pa, pb, pair_index, tol, wbar, sqbar_out):  # type: ignore[no-untyped-def]
    """Gradient (B, S, P) with respect to the squared edge lengths for upstream wbar."""
    B, S, P = sq.shape
    k = pair_index.shape[0]
    n = k - 1
    nfact = _factorial(n)
    nchunks = (S + _CHUNK - 1) // _CHUNK
    for job in nb.prange(B * nchunks):
        bi = job // nchunks
        c0 = (job % nchunks) * _CHUNK
        R = np.empty((n, n))
        T = np.empty((k, n))
        Kfb = np.empty((k, k))
        A = np.empty((n, n))
        Kbar = np.empty((n, n))
        M = np.empty((n, n))
        Gbar = np.empty((n, n))
        wb = np.empty(P)
        row = np.empty(P)
        for s in range(c0, min(S, c0 + _CHUNK)):
            for p in range(P):
                row[p] = np.float64(sq[bi, s, p])
                sqbar_out[bi, s, p] = 0.0
            sqrtdet, status = _cholesky_from_sq_lengths(row, pair_index, R, tol)
            if status != 0:
                continue
            _inverse_rows(R, T)
            for p in range(P):
                wb[p] = wbar[bi, s, p]
            _gram_bar(T, sqrtdet / nfact, wb, pa, pb, Kfb, A, Kbar, M, Gbar)
            # G_ij = (l_0i + l_0j - l_ij) / 2 (vertices i+1, j+1), G_ii = l_0i
            for i in range(n):
                acc = 0.0
                for j in range(n):
                    acc += Gbar[i, j]
                sqbar_out[bi, s, pair_index[0, i + 1]] = acc
                for j in range(i + 1, n):
                    sqbar_out[bi, s, pair_index[i + 1, j + 1]] = -0.5 * (Gbar[i, j] + Gbar[j, i])


# --------------------------------------------------------------------------------------------
# The same computation unrolled for triangles and tetrahedra in R^3, the common cases: scalar
# locals stay in registers, which makes these about 3x faster than the generic loops above.
# Tested against the generic kernels.


@nb.njit(cache=True, inline="always", error_model="numpy")
def _tri3_mgs(vb, simp, s):  # type: ignore[no-untyped-def]
    """Modified Gram-Schmidt of triangle s's edges e1 = p1 - p0, e2 = p2 - p0, in float64:
    (|e1|, |e2|, 1 / |e1| (0 for a zero edge), q1 = e1 / |e1|, r01 = q1 . e2, v = e2 - r01 q1,
    |v|), as in ``_qr``."""
    i0, i1, i2 = simp[s, 0], simp[s, 1], simp[s, 2]
    x0, y0, z0 = np.float64(vb[i0, 0]), np.float64(vb[i0, 1]), np.float64(vb[i0, 2])
    ax, ay, az = vb[i1, 0] - x0, vb[i1, 1] - y0, vb[i1, 2] - z0
    bx, by, bz = vb[i2, 0] - x0, vb[i2, 1] - y0, vb[i2, 2] - z0
    r00 = math.sqrt(ax * ax + ay * ay + az * az)
    nb_ = math.sqrt(bx * bx + by * by + bz * bz)
    i00 = 1.0 / r00 if r00 > 0.0 else 0.0
    qx, qy, qz = ax * i00, ay * i00, az * i00
    r01 = qx * bx + qy * by + qz * bz
    vx, vy, vz = bx - r01 * qx, by - r01 * qy, bz - r01 * qz
    r11 = math.sqrt(vx * vx + vy * vy + vz * vz)
    return r00, nb_, i00, qx, qy, qz, r01, vx, vy, vz, r11


@nb.njit(cache=True, inline="always", error_model="numpy")
def _tri3(vb, simp, s, tol):  # type: ignore[no-untyped-def]
    """(valid, vol, w01, w02, w12) for triangle s: MGS of (e1, e2), as in ``_qr``."""
    r00, nb_, i00, _, _, _, r01, _, _, _, r11 = _tri3_mgs(vb, simp, s)
    sqrtdet = r00 * r11
    if not sqrtdet > tol * r00 * nb_:
        return False, 0.0, 0.0, 0.0, 0.0
    vol = 0.5 * sqrtdet
    u11 = 1.0 / r11
    u01 = -r01 * u11 * i00
    # rows t1 = (i00, u01), t2 = (0, u11), t0 = -(t1 + t2)
    t0a, t0b = -i00, -(u01 + u11)
    w01 = -vol * (t0a * i00 + t0b * u01)
    w02 = -vol * (t0b * u11)
    w12 = -vol * (u01 * u11)
    return True, vol, w01, w02, w12


@nb.njit(cache=True, inline="always", error_model="numpy")
def _tet3(vb, simp, s, tol):  # type: ignore[no-untyped-def]
    """(valid, vol, w01, w02, w03, w12, w13, w23) for tetrahedron s, as in ``_qr``."""
    i0, i1, i2, i3 = simp[s, 0], simp[s, 1], simp[s, 2], simp[s, 3]
    x0, y0, z0 = np.float64(vb[i0, 0]), np.float64(vb[i0, 1]), np.float64(vb[i0, 2])
    ax, ay, az = vb[i1, 0] - x0, vb[i1, 1] - y0, vb[i1, 2] - z0
    bx, by, bz = vb[i2, 0] - x0, vb[i2, 1] - y0, vb[i2, 2] - z0
    cx, cy, cz = vb[i3, 0] - x0, vb[i3, 1] - y0, vb[i3, 2] - z0
    r00 = math.sqrt(ax * ax + ay * ay + az * az)
    scale = r00 * math.sqrt(bx * bx + by * by + bz * bz) * math.sqrt(cx * cx + cy * cy + cz * cz)
    i00 = 1.0 / r00 if r00 > 0.0 else 0.0
    q1x, q1y, q1z = ax * i00, ay * i00, az * i00
    r01 = q1x * bx + q1y * by + q1z * bz
    vx, vy, vz = bx - r01 * q1x, by - r01 * q1y, bz - r01 * q1z
    r11 = math.sqrt(vx * vx + vy * vy + vz * vz)
    i11 = 1.0 / r11 if r11 > 0.0 else 0.0
    q2x, q2y, q2z = vx * i11, vy * i11, vz * i11
    r02 = q1x * cx + q1y * cy + q1z * cz
    ux, uy, uz = cx - r02 * q1x, cy - r02 * q1y, cz - r02 * q1z
    r12 = q2x * ux + q2y * uy + q2z * uz
    ux, uy, uz = ux - r12 * q2x, uy - r12 * q2y, uz - r12 * q2z
    r22 = math.sqrt(ux * ux + uy * uy + uz * uz)
    sqrtdet = r00 * r11 * r22
    if not sqrtdet > tol * scale:
        return False, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    vol = sqrtdet / 6.0
    u22 = 1.0 / r22
    u12 = -r12 * u22 * i11
    u01 = -r01 * i11 * i00
    u02 = -(r01 * u12 + r02 * u22) * i00
    # rows t1 = (i00, u01, u02), t2 = (0, i11, u12), t3 = (0, 0, u22), t0 = -(t1 + t2 + t3)
    t0a, t0b, t0c = -i00, -(u01 + i11), -(u02 + u12 + u22)
    w01 = -vol * (t0a * i00 + t0b * u01 + t0c * u02)
    w02 = -vol * (t0b * i11 + t0c * u12)
    w03 = -vol * (t0c * u22)
    w12 = -vol * (u01 * i11 + u02 * u12)
    w13 = -vol * (u02 * u22)
    w23 = -vol * (u12 * u22)
    return True, vol, w01, w02, w03, w12, w13, w23


@nb.njit(cache=True, parallel=True, nogil=True, error_model="numpy")
def edge_weights_forward_tri3(verts, simp, pair_edge, pa, pb, tol, partial):  # type: ignore[no-untyped-def]
    """``edge_weights_forward`` for triangles in R^3."""
    nparts, B, _ = partial.shape
    S = simp.shape[0]
    for job in nb.prange(nparts * B):
        part = job // B
        bi = job % B
        s0, s1 = _part_range(part, nparts, S)
        vb = verts[bi]
        out = partial[part, bi]
        for s in range(s0, s1):
            valid, _, w01, w02, w12 = _tri3(vb, simp, s, tol)
            if valid:
                out[pair_edge[s, 0]] += w01
                out[pair_edge[s, 1]] += w02
                out[pair_edge[s, 2]] += w12


@nb.njit(cache=True, parallel=True, nogil=True, error_model="numpy")
def edge_weights_forward_tet3(verts, simp, pair_edge, pa, pb, tol, partial):  # type: ignore[no-untyped-def]
    """``edge_weights_forward`` for tetrahedra in R^3."""
    nparts, B, _ = partial.shape
    S = simp.shape[0]
    for job in nb.prange(nparts * B):
        part = job // B
        bi = job % B
        s0, s1 = _part_range(part, nparts, S)
        vb = verts[bi]
        out = partial[part, bi]
        for s in range(s0, s1):
            valid, _, w01, w02, w03, w12, w13, w23 = _tet3(vb, simp, s, tol)
            if valid:
                out[pair_edge[s, 0]] += w01
                out[pair_edge[s, 1]] += w02
                out[pair_edge[s, 2]] += w03
                out[pair_edge[s, 3]] += w12
                out[pair_edge[s, 4]] += w13
                out[pair_edge[s, 5]] += w23


@nb.njit(cache=True, parallel=True, nogil=True, error_model="numpy")
def volumes_forward_tri3(verts, simp, tol, vol_out):  # type: ignore[no-untyped-def]
    B = verts.shape[0]
    S = simp.shape[0]
    for bi in range(B):
        vb = verts[bi]
        for s in nb.prange(S):
            vol_out[bi, s] = _tri3(vb, simp, s, tol)[1]


@nb.njit(cache=True, parallel=True, nogil=True, error_model="numpy")
def volumes_forward_tet3(verts, simp, tol, vol_out):  # type: ignore[no-untyped-def]
    B = verts.shape[0]
    S = simp.shape[0]
    for bi in range(B):
        vb = verts[bi]
        for s in nb.prange(S):
            vol_out[bi, s] = _tet3(vb, simp, s, tol)[1]


@nb.njit(cache=True, parallel=True, nogil=True, error_model="numpy")
def vertex_gradient(  # type: ignore[no-untyped-def]
    verts, simp, pair_edge, pidx, upper_pos, lower_pos, diag_pos, frames, scale, tol, partial
):
    """The vertex gradient operator's values: partial (nparts, d, nnz), zeroed, one slab per
    contiguous simplex range.

    Entry (s_a, s_b) of the pattern (``diag_pos[s_a]`` for a = b, else ``upper_pos[e]`` or
    ``lower_pos[e]`` of the pair's edge ``e = pair_edge[s, pidx[a, b]]``, skipped where e = E: a
    repeated vertex) gets, for each frame direction c, ``scale[s, a] * frames[s_a, c] . g_b(s)``,
    with g_b the barycentric gradients of simplex s (``g_b = sum_j T[b, j] q_j`` from the QR of
    its edges; none for degenerate simplices). verts (V, m), frames (V, d, m), scale (S, k)
    float64.
    """
    nparts, d, _ = partial.shape
    S, k = simp.shape
    n = k - 1
    m = verts.shape[1]
    E_count = upper_pos.shape[0]
    for part in nb.prange(nparts):
        s0, s1 = _part_range(part, nparts, S)
        E = np.empty((n, m))
        Q = np.empty((n, m))
        R = np.empty((n, n))
        T = np.empty((k, n))
        G = np.empty((k, m))
        FG = np.empty((k, d))
        out = partial[part]
        for s in range(s0, s1):
            _load_edges(verts, simp, s, E)
            _, valid = _qr(E, Q, R, tol)
            if not valid:
                continue
            _inverse_rows(R, T)
            for b in range(k):
                for c in range(m):
                    acc = 0.0
                    for j in range(n):
                        acc += T[b, j] * Q[j, c]
                    G[b, c] = acc
            for a in range(k):
                ia = simp[s, a]
                w = scale[s, a]
                if w == 0.0:
                    continue
                for b in range(k):
                    for c in range(d):
                        acc = 0.0
                        for x in range(m):
                            acc += frames[ia, c, x] * G[b, x]
                        FG[b, c] = acc
                for b in range(k):
                    if b == a:
                        p = diag_pos[ia]
                    else:
                        e = pair_edge[s, pidx[a, b]]
                        if e == E_count:  # a repeated vertex
                            continue
                        p = upper_pos[e] if ia < simp[s, b] else lower_pos[e]
                    for c in range(d):
                        out[c, p] += w * FG[b, c]


@nb.njit(cache=True, parallel=True, nogil=True, error_model="numpy")
def vertex_gradient_tri3(  # type: ignore[no-untyped-def]
    verts, simp, pair_edge, pidx, upper_pos, lower_pos, diag_pos, frames, scale, tol, partial
):
    """``vertex_gradient`` for triangles in R^3: the QR of ``_tri3`` in scalars (a third of the
    generic kernel's compile time, the first call's largest)."""
    nparts, d, _ = partial.shape
    S = simp.shape[0]
    E_count = upper_pos.shape[0]
    for part in nb.prange(nparts):
        s0, s1 = _part_range(part, nparts, S)
        G = np.empty((3, 3))
        out = partial[part]
        for s in range(s0, s1):
            r00, nb_, i00, qx, qy, qz, r01, vx, vy, vz, r11 = _tri3_mgs(verts, simp, s)
            if not r00 * r11 > tol * r00 * nb_:
                continue
            u11 = 1.0 / r11
            px, py, pz = vx * u11, vy * u11, vz * u11  # q2
            u01 = -(r01 * u11) / r00
            # g_b = T[b, 0] q1 + T[b, 1] q2, rows t1 = (i00, u01), t2 = (0, u11), t0 = -(t1 + t2)
            t0a, t0b = -i00, -(u01 + u11)
            G[0, 0], G[0, 1], G[0, 2] = (
                t0a * qx + t0b * px,
                t0a * qy + t0b * py,
                t0a * qz + t0b * pz,
            )
            G[1, 0], G[1, 1], G[1, 2] = (
                i00 * qx + u01 * px,
                i00 * qy + u01 * py,
                i00 * qz + u01 * pz,
            )
            G[2, 0], G[2, 1], G[2, 2] = u11 * px, u11 * py, u11 * pz
            for a in range(3):
                ia = simp[s, a]
                w = scale[s, a]
                if w == 0.0:
                    continue
                for b in range(3):
                    # the entry's position as in vertex_gradient, written out: an inline helper
                    # shared by the two made this loop twice as slow (0.9 -> 1.9 ms a mesh)
                    if b == a:
                        p = diag_pos[ia]
                    else:
                        e = pair_edge[s, pidx[a, b]]
                        if e == E_count:  # a repeated vertex
                            continue
                        p = upper_pos[e] if ia < simp[s, b] else lower_pos[e]
                    for c in range(d):
                        f = (
                            frames[ia, c, 0] * G[b, 0]
                            + frames[ia, c, 1] * G[b, 1]
                            + frames[ia, c, 2] * G[b, 2]
                        )
                        out[c, p] += w * f
