"""``RowLayout``: where the entries of a symmetric matrix on an edge graph sit in CSR order."""

from __future__ import annotations

from typing import NamedTuple

from torch import Tensor


class RowLayout(NamedTuple):
    """The coalesced (row-major, CSR) layout of a symmetric matrix whose off-diagonal pattern is
    a set of unique edges (lo, hi), lo < hi, sorted lexicographically, plus the full diagonal.

    Row i holds, in column order, its lower entries (edges (j, i), j < i), the diagonal, then its
    upper entries (edges (i, j), j > i). All fields are int64 tensors on the CPU.

    Attributes:
        edge_ptr: (V + 1,) edges of lower endpoint i are ``edge_ptr[i]:edge_ptr[i + 1]``.
        lower_ptr: (V + 1,) and lower_edge (E,): the edges (j, i) of row i, sorted by j, are
            ``lower_edge[lower_ptr[i]:lower_ptr[i + 1]]``.
        row_ptr: (V + 1,) CSR row pointers; cols: (nnz,) column of every entry, nnz = 2E + V.
        upper_pos, lower_pos: (E,) position of the entries (lo, hi) and (hi, lo) of every edge.
        diag_pos: (V,) position of every diagonal entry.
    """

    edge_ptr: Tensor
    lower_ptr: Tensor
    lower_edge: Tensor
    row_ptr: Tensor
    cols: Tensor
    upper_pos: Tensor
    lower_pos: Tensor
    diag_pos: Tensor
