"""The sparsity pattern shared by L, the full mass matrix and ``M + t L``."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import torch
from torch import Tensor


@dataclass(eq=False)
class SparsityPattern:
    """The coalesced pattern of L: both directions of every edge plus the diagonal, row-major.

    Attributes:
        num_verts: V.
        row_ptr: (V + 1,) int64 CSR row pointers, on the CPU.
        indices: (2, nnz) int64 COO (row, column) indices, sorted row-major, on the device.
        diag_pos: (V,) int64 position of each diagonal entry among the nnz values.
        factors: sparse Cholesky factorisations cached by ``solve.cached_factor``; not pickled.
    """

    num_verts: int
    row_ptr: Tensor
    indices: Tensor
    diag_pos: Tensor
    factors: dict[Any, Any] = field(default_factory=dict, repr=False)

    @property
    def nnz(self) -> int:
        return int(self.indices.shape[1])

    @property
    def device(self) -> torch.device:
        return self.indices.device

    def matvec(self, values: Tensor, x: Tensor) -> Tensor:
        """A x for the matrix with ``values`` (nnz,) on this pattern; x (V,) or (V, C).

        A gather-scatter, O(nnz C), differentiable with respect to values and x.
        """
        rows, cols = self.indices
        xs = x if x.ndim == 2 else x[:, None]
        y = torch.zeros_like(xs).index_add(0, rows, values[:, None] * xs.index_select(0, cols))
        return y if x.ndim == 2 else y[:, 0]

    def to(self, device: torch.device | str) -> SparsityPattern:
        """The same pattern with its index tensors on ``device`` (factorisations are not moved)."""
        return SparsityPattern(
            self.num_verts, self.row_ptr, self.indices.to(device), self.diag_pos.to(device)
        )

    def __getstate__(self) -> dict[str, Any]:
        state = dict(self.__dict__)
        state["factors"] = {}  # solver handles are process-local
        return state
