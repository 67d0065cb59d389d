"""Elementwise kernels on dense feature tensors compiled with numba (the network's hot loops).

One pass where the torch ops of the same computation take several: at the 1,000-20,000 vertices
of a mesh dataset a pass over a (V, C) feature tensor costs about as much as a small matrix
product, because the tensors do not stay in cache between passes. Rows (or words) in parallel;
``numba_cpu`` runs the serial twins on one thread and on small inputs.
"""

from __future__ import annotations

import numba as nb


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
