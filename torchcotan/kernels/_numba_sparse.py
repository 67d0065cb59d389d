"""Sparse kernels compiled with numba: unique edges and the CSR layout in O(S), assembly, L @ X.

``torch.unique`` sorts all S * n(n+1)/2 local pairs (0.3 s for a million tetrahedra on two cores);
a bucket pass over the lower endpoint followed by a tiny sort per vertex does the same work in a
fraction of that and also yields, for free, the row layout used to assemble the coalesced matrix.
"""

from __future__ import annotations

import numba as nb
import numpy as np

# Compile time: numba compiles every numpy helper a kernel calls (np.zeros, np.full, np.cumsum,
# min, max, .copy(), reshape) along with it, 0.05-0.25 s each in a fresh environment. The
# kernels a first call needs therefore allocate with np.empty only and write the rest as loops,
# which halves their compile time (measured on _bucket_pairs: 1.3-1.8 s -> 0.8-1.3 s).


@nb.njit(cache=True, inline="always")
def _prefix_sum(a):  # type: ignore[no-untyped-def]
    """In place: a[i] = a[0] + ... + a[i]."""
    for i in range(1, a.shape[0]):
        a[i] += a[i - 1]


@nb.njit(cache=True, inline="always")
def _bucket_pairs(simp, pa, pb, V):  # type: ignore[no-untyped-def]
    S = simp.shape[0]
    P = pa.shape[0]
    ptr = np.empty(V + 1, dtype=np.int64)
    for i in range(V + 1):
        ptr[i] = 0
    for s in range(S):
        for p in range(P):
            a = simp[s, pa[p]]
            b = simp[s, pb[p]]
            if a < b:
                ptr[a + 1] += 1
            elif b < a:
                ptr[b + 1] += 1
    _prefix_sum(ptr)
    fill = np.empty(V, dtype=np.int64)
    for i in range(V):
        fill[i] = ptr[i]
    hi = np.empty(ptr[V], dtype=np.int64)
    src = np.empty(ptr[V], dtype=np.int64)
    for s in range(S):
        for p in range(P):
            a = simp[s, pa[p]]
            b = simp[s, pb[p]]
            if a == b:
                continue
            lo, h = (a, b) if a < b else (b, a)
            hi[fill[lo]] = h
            src[fill[lo]] = s * P + p
            fill[lo] += 1
    return ptr, hi, src


@nb.njit(cache=True, inline="always")
def _collect(ptr, hi, lo, mark, buf):  # type: ignore[no-untyped-def]
    """Distinct upper endpoints of vertex lo into buf (unsorted); returns how many."""
    u = 0
    for pos in range(ptr[lo], ptr[lo + 1]):
        h = hi[pos]
        if mark[h] < 0:
            mark[h] = 0
            buf[u] = h
            u += 1
    return u


@nb.njit(cache=True, parallel=True, nogil=True)
def build_edges(simp, pa, pb, V, nthreads):  # type: ignore[no-untyped-def]
    """Unique edges (E, 2), lo < hi, lexicographic; pair_edge (S * P,) flat (E for a repeated
    vertex); and edge_ptr (V + 1): edges of lower endpoint i are edge_ptr[i]:edge_ptr[i+1]."""
    S = simp.shape[0]
    P = pa.shape[0]
    ptr, hi, src = _bucket_pairs(simp, pa, pb, V)
    widest = 0
    for i in range(V):
        if ptr[i + 1] - ptr[i] > widest:
            widest = ptr[i + 1] - ptr[i]
    nparts = V // 1024
    if nparts > nthreads:
        nparts = nthreads
    if nparts < 1:
        nparts = 1
    edge_ptr = np.empty(V + 1, dtype=np.int64)  # counts first, then their prefix sums
    edge_ptr[0] = 0
    for part in nb.prange(nparts):
        mark = np.empty(V, dtype=np.int64)
        for i in range(V):
            mark[i] = -1
        buf = np.empty(widest, dtype=np.int64)
        for lo in range((V * part) // nparts, (V * (part + 1)) // nparts):
            u = _collect(ptr, hi, lo, mark, buf)
            for t in range(u):
                mark[buf[t]] = -1
            edge_ptr[lo + 1] = u
    _prefix_sum(edge_ptr)
    E = edge_ptr[V]
    edges = np.empty((E, 2), dtype=np.int64)
    pair_edge = np.empty(S * P, dtype=np.int64)
    for t in range(S * P):
        pair_edge[t] = E
    for part in nb.prange(nparts):
        mark = np.empty(V, dtype=np.int64)
        for i in range(V):
            mark[i] = -1
        buf = np.empty(widest, dtype=np.int64)
        for lo in range((V * part) // nparts, (V * (part + 1)) // nparts):
            u = _collect(ptr, hi, lo, mark, buf)
            for t in range(1, u):  # insertion sort: rows hold a handful of neighbours
                x = buf[t]
                j = t - 1
                while j >= 0 and buf[j] > x:
                    buf[j + 1] = buf[j]
                    j -= 1
                buf[j + 1] = x
            base = edge_ptr[lo]
            for t in range(u):
                mark[buf[t]] = t
                edges[base + t, 0] = lo
                edges[base + t, 1] = buf[t]
            for pos in range(ptr[lo], ptr[lo + 1]):
                pair_edge[src[pos]] = base + mark[hi[pos]]
            for t in range(u):
                mark[buf[t]] = -1
    return edges, pair_edge, edge_ptr


@nb.njit(cache=True)
def build_rows(edges, edge_ptr, V):  # type: ignore[no-untyped-def]
    """Row layout of the symmetric matrix with the edges' pattern plus the diagonal (serial).

    Returns lower_ptr (V + 1) and lower_edge (E) (the edges (j, i), j < i, of row i, sorted by j),
    row_ptr (V + 1), the column of every entry (2E + V), and the positions of every edge's upper
    and lower entry and of every diagonal entry (see ``RowLayout``)."""
    E = edges.shape[0]
    lower_ptr = np.empty(V + 1, dtype=np.int64)
    for i in range(V + 1):
        lower_ptr[i] = 0
    for e in range(E):
        lower_ptr[edges[e, 1] + 1] += 1
    _prefix_sum(lower_ptr)
    fill = np.empty(V, dtype=np.int64)
    for i in range(V):
        fill[i] = lower_ptr[i]
    lower_edge = np.empty(E, dtype=np.int64)
    for e in range(E):  # edges are sorted by their lower endpoint, so rows come out sorted
        h = edges[e, 1]
        lower_edge[fill[h]] = e
        fill[h] += 1
    row_ptr = np.empty(V + 1, dtype=np.int64)
    for i in range(V + 1):
        row_ptr[i] = lower_ptr[i] + edge_ptr[i] + i
    nnz = 2 * E + V
    cols = np.empty(nnz, dtype=np.int64)
    upper_pos = np.empty(E, dtype=np.int64)
    lower_pos = np.empty(E, dtype=np.int64)
    diag_pos = np.empty(V, dtype=np.int64)
    for i in range(V):
        pos = row_ptr[i]
        for t in range(lower_ptr[i], lower_ptr[i + 1]):
            e = lower_edge[t]
            cols[pos] = edges[e, 0]
            lower_pos[e] = pos
            pos += 1
        cols[pos] = i
        diag_pos[i] = pos
        pos += 1
        for e in range(edge_ptr[i], edge_ptr[i + 1]):
            cols[pos] = edges[e, 1]
            upper_pos[e] = pos
            pos += 1
    return lower_ptr, lower_edge, row_ptr, cols, upper_pos, lower_pos, diag_pos


@nb.njit(cache=True, parallel=True, nogil=True)
def assemble_rows(off, diag, sign, diag_is_row_sum, edge_ptr, lower_ptr, lower_edge, row_ptr, out):  # type: ignore[no-untyped-def]
    """Values (B, nnz) of the coalesced symmetric matrix: sign * off (B, E) off the diagonal and,
    on it, either the row sums of off or diag (B, V)."""
    B = off.shape[0]
    V = row_ptr.shape[0] - 1
    for job in nb.prange(B * V):
        b = job // V
        i = job % V
        pos = row_ptr[i]
        acc = 0.0
        for t in range(lower_ptr[i], lower_ptr[i + 1]):
            x = off[b, lower_edge[t]]
            out[b, pos] = sign * x
            acc += x
            pos += 1
        dpos = pos
        pos += 1
        for e in range(edge_ptr[i], edge_ptr[i + 1]):
            x = off[b, e]
            out[b, pos] = sign * x
            acc += x
            pos += 1
        out[b, dpos] = acc if diag_is_row_sum else diag[b, i]


@nb.njit(cache=True, parallel=True, nogil=True, error_model="numpy")
def csr_matmul(row_ptr, col, values, X, out):  # type: ignore[no-untyped-def]
    """out (V, C) = A X for the CSR matrix (row_ptr, col, values); rows in parallel.

    ``csr_matmul_multi`` with d = 1 computes the same, but its extra loop costs its inner loop
    the vectorisation at few columns (1.9 against 1.2 ms for C = 3 on 41k vertices): kept."""
    V = row_ptr.shape[0] - 1
    C = X.shape[1]
    for i in nb.prange(V):
        for c in range(C):
            out[i, c] = 0.0
        for t in range(row_ptr[i], row_ptr[i + 1]):
            a = values[t]
            j = col[t]
            for c in range(C):
                out[i, c] += a * X[j, c]


@nb.njit(cache=True, parallel=True, nogil=True, error_model="numpy")
def csr_matmul_multi(row_ptr, col, values, X, out):  # type: ignore[no-untyped-def]
    """out (V, d, C): out[:, k] = A_k X for the d CSR matrices (row_ptr, col, values[k]) of one
    pattern, in one pass over it (each row of X is read once for all k)."""
    V = row_ptr.shape[0] - 1
    d = values.shape[0]
    C = X.shape[1]
    for i in nb.prange(V):
        for k in range(d):
            for c in range(C):
                out[i, k, c] = 0.0
        for t in range(row_ptr[i], row_ptr[i + 1]):
            j = col[t]
            for k in range(d):
                a = values[k, t]
                for c in range(C):
                    out[i, k, c] += a * X[j, c]


@nb.njit(cache=True, parallel=True, nogil=True, error_model="numpy")
def csr_matmul_multi_t(row_ptr, col, tpos, values, G, out):  # type: ignore[no-untyped-def]
    """out (V, C) = sum_k A_k^T G[:, k] for the d CSR matrices (row_ptr, col, values[k]) of one
    structurally symmetric pattern and G (V, d, C): the adjoint of ``csr_matmul_multi``.
    ``tpos[t]`` is the position of the transposed entry of entry t."""
    V = row_ptr.shape[0] - 1
    d = values.shape[0]
    C = G.shape[2]
    for i in nb.prange(V):
        for c in range(C):
            out[i, c] = 0.0
        for t in range(row_ptr[i], row_ptr[i + 1]):
            j = col[t]
            s = tpos[t]
            for k in range(d):
                a = values[k, s]
                for c in range(C):
                    out[i, c] += a * G[j, k, c]


@nb.njit(cache=True, parallel=True, nogil=True, error_model="numpy")
def csr_sampled_dots(row_ptr, col, G, X, out):  # type: ignore[no-untyped-def]
    """out (d, nnz): out[k, t] = G[i, k] . X[j] for every entry t = (i, j) of the pattern, with
    G (V, d, C) and X (V, C): the gradient of ``csr_matmul_multi`` for its values."""
    V = row_ptr.shape[0] - 1
    d = G.shape[1]
    C = X.shape[1]
    for i in nb.prange(V):
        for t in range(row_ptr[i], row_ptr[i + 1]):
            j = col[t]
            for k in range(d):
                acc = 0.0
                for c in range(C):
                    acc += G[i, k, c] * X[j, c]
                out[k, t] = acc
