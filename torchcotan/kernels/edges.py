"""The local edge order of an n-simplex, squared edge lengths and the degeneracy rule."""

from __future__ import annotations

import functools

import torch
from torch import Tensor


@functools.cache
def _edge_order_list(n: int) -> tuple[tuple[int, int], ...]:
    return tuple((a, b) for a in range(n + 1) for b in range(a + 1, n + 1))


def simplex_edge_order(n: int) -> Tensor:
    """The local edges of an n-simplex: all pairs (a, b) of local vertices with a < b.

    Pairs are listed lexicographically, so for a triangle (n = 2) the order is
    (0, 1), (0, 2), (1, 2) and for a tetrahedron (0, 1), (0, 2), (0, 3), (1, 2), (1, 3), (2, 3).
    Every per-simplex edge quantity in torchcotan (``squared_edge_lengths``,
    ``cotan_weights_intrinsic``'s input) uses this order.

    Args:
        n: the simplex dimension, n >= 1.

    Returns:
        (n(n+1)/2, 2) int64 tensor of local vertex indices.
    """
    if not isinstance(n, int) or isinstance(n, bool) or n < 1:
        raise ValueError(f"n must be an integer >= 1, got {n!r}")
    return torch.tensor(_edge_order_list(n), dtype=torch.int64)


@functools.cache
def pair_index_table(n: int) -> tuple[tuple[int, ...], ...]:
    """(n+1) x (n+1) table: entry [a][b] is the position of pair (min, max) in the edge order."""
    table = [[0] * (n + 1) for _ in range(n + 1)]
    for p, (a, b) in enumerate(_edge_order_list(n)):
        table[a][b] = table[b][a] = p
    return tuple(tuple(row) for row in table)


def squared_edge_lengths_unchecked(verts: Tensor, simplices: Tensor) -> Tensor:
    """(..., S, P) squared lengths of the local edges, in ``simplex_edge_order(n)``."""
    order = simplex_edge_order(simplices.shape[1] - 1).to(simplices.device)
    d = verts[..., simplices[:, order[:, 1]], :] - verts[..., simplices[:, order[:, 0]], :]
    return (d * d).sum(-1)


def degeneracy_tol(dtype: torch.dtype) -> float:
    """Relative volume ``sqrt(det G) / prod |e_a|`` at or below which a simplex is degenerate.

    Degenerate simplices (zero volume, a repeated vertex, collinear or coplanar corners up to
    rounding in the input's precision) get zero volume, zero weights and a zero gradient.
    """
    return 8.0 * torch.finfo(dtype).eps
