"""Elementwise kernels on dense feature tensors compiled with numba (the network's hot loops).

One pass where the torch ops of the same computation take several: at the 1,000-20,000 vertices
of a mesh dataset a pass over a (V, C) feature tensor costs about as much as a small matrix
product, because the tensors do not stay in cache between passes. Rows (or words) in parallel;
``numba_cpu`` runs the serial twins on one thread and on small inputs.
"""

from __future__ import annotations

import numba as nb
import numpy as np


@nb.njit(cache=True, parallel=True, nogil=True, error_model="numpy")
def relu_dropout_bits(h, words):  # type: ignore[no-untyped-def]
    """In place on the flat h (n,): ``relu(h)`` where bit ``i % 64`` of ``words[i // 64]`` is
    set, ``0 * relu(h)`` where it is not: bit for bit what the torch ops
    ``clamp_min_(0).mul_(mask)`` give (-0.0 kept, NaN where h is NaN or infinite)."""
    n = h.shape[0]
    for w in nb.prange((n + 63) // 64):
        word = words[w]
        base = w * 64
        for b in range(min(64, n - base)):
            x = h[base + b]
            r = 0.0 if x < 0.0 else x  # -0.0 and NaN pass, as clamp_min_ leaves them
            if (word >> b) & 1 == 0:
                r = r * 0.0
            h[base + b] = r


# tanh(x) ~ x P(x^2) / Q(x^2) on |x| <= 9.1 (beyond, float32 tanh is +-1): a rational fit of
# the relative error (2.4e-8 at most, evaluated in float64), so that the float32 result is
# within 0.9 ulp of tanh (measured on 4.4 million float32 values in [-12, 12] and down to
# 1e-38); 3-10x faster than torch's float32 tanh on AVX2 (0.3-1 against 3.4 ns per entry).
_P1, _P2, _P3, _P4 = (
    0.13377490519736618,
    0.0034912792957854104,
    2.053390375539252e-05,
    1.324259274156428e-08,
)
_Q1, _Q2, _Q3, _Q4 = (
    0.4671081079398013,
    0.025860872369882448,
    0.0003278402528945909,
    7.732355634756005e-07,
)
_TANH_CLAMP = 9.1


@nb.njit(inline="always", nogil=True, error_model="numpy")
def _tanh_of_float32(x):  # type: ignore[no-untyped-def]
    """tanh of a float32 value, in float64 within 0.9 ulp of float32 (NaN stays NaN)."""
    c = _TANH_CLAMP if x > _TANH_CLAMP else np.float64(x)  # NaN fails both tests: stays
    c = -_TANH_CLAMP if c < -_TANH_CLAMP else c
    s = c * c
    return (
        c
        * (1.0 + s * (_P1 + s * (_P2 + s * (_P3 + s * _P4))))
        / (1.0 + s * (_Q1 + s * (_Q2 + s * (_Q3 + s * _Q4))))
    )


@nb.njit(cache=True, parallel=True, nogil=True, error_model="numpy")
def dot_tanh_f32(a, b, f):  # type: ignore[no-untyped-def]
    """``f[i, c] = tanh(sum_k a[i, k, c] b[i, k, c])`` for float32 a, b (V, d, C) and f (V, C):
    the products and sum in float32 as the torch ops, tanh within 0.9 ulp. (Every inner loop
    runs over c, so that it vectorises.)"""
    V, d, C = a.shape
    for i in nb.prange(V):
        if d == 0:
            f[i, :] = 0.0
            continue
        for c in range(C):  # the first term, not 0 + it: -0.0 stays
            f[i, c] = a[i, 0, c] * b[i, 0, c]
        for k in range(1, d):
            for c in range(C):
                f[i, c] += a[i, k, c] * b[i, k, c]
        for c in range(C):
            f[i, c] = _tanh_of_float32(f[i, c])


@nb.njit(cache=True, parallel=True, nogil=True, error_model="numpy")
def dot_tanh_grad(df, f, b, q):  # type: ignore[no-untyped-def]
    """``q[i, k, c] = b[i, k, c] t_ic`` with ``t = df (1 - f^2)``, the derivative of tanh at
    its value f: the gradient ``dot_tanh`` gives a (and b, with a and b swapped). b, q (V, d, C),
    df, f (V, C), float32 or float64, in the dtype of the inputs. (t is recomputed for every
    k, so that the inner loops run over c and vectorise.)"""
    V, d, C = b.shape
    one = np.float32(1.0)  # typed: a float64 literal would compute float32 in float64
    for i in nb.prange(V):
        for k in range(d):
            for c in range(C):
                y = f[i, c]
                q[i, k, c] = b[i, k, c] * (df[i, c] * (one - y * y))


@nb.njit(cache=True, parallel=True, nogil=True, error_model="numpy")
def dot_tanh_grad_add(dg, df, f, b):  # type: ignore[no-untyped-def]
    """In place ``dg[i, k, c] += b[i, k, c] t_ic``, t as in ``dot_tanh_grad``."""
    V, d, C = b.shape
    one = np.float32(1.0)
    for i in nb.prange(V):
        for k in range(d):
            for c in range(C):
                y = f[i, c]
                dg[i, k, c] += b[i, k, c] * (df[i, c] * (one - y * y))
