"""``SparsityPattern``: the coalesced pattern of a symmetric matrix on an edge graph, and the
differentiable assembly and products on it (L, the full mass matrix and ``M + t L`` share it)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch
from torch import Tensor
from torch.autograd.function import FunctionCtx

from .. import _backend
from .._autograd import differentiable_once
from .._checks import widest_float
from ..kernels.layout import RowLayout


@dataclass(eq=False, repr=False)
class SparsityPattern:
    """Both directions of every edge plus the diagonal, row-major (CSR order), coalesced.

    Values on the pattern are (nnz,) tensors (or (B, nnz) for batches) in the order of
    ``indices``; ``torch.sparse_coo_tensor(indices, values)`` is then coalesced as it stands.

    Attributes:
        num_verts: V.
        edges: (E, 2) int64 unique edges, ``edges[:, 0] < edges[:, 1]``, sorted, on the device.
        indices: (2, nnz) int64 COO (row, column) indices, nnz = 2E + V, on the device.
        diag_pos: (V,) int64 position of each diagonal entry among the nnz values, on the device.
        upper_pos, lower_pos: (E,) positions of the entries (lo, hi) and (hi, lo), on the device.
        layout: the ``RowLayout`` (CSR pointers and positions) on the CPU.
        factors: sparse Cholesky factorisations cached by ``linalg.cholesky.cached_factor``;
            process-local, not pickled.
    """

    num_verts: int
    edges: Tensor
    indices: Tensor
    diag_pos: Tensor
    upper_pos: Tensor
    lower_pos: Tensor
    layout: RowLayout
    factors: dict[Any, Any] = field(default_factory=dict)
    _layouts: dict[str, RowLayout] = field(default_factory=dict)

    @staticmethod
    def from_edges(
        edges: Tensor,
        num_verts: int,
        edge_ptr: Tensor | None = None,
        device: torch.device | str | None = None,
    ) -> SparsityPattern:
        """The pattern of the unique, sorted edges (E, 2) (``lo < hi``) of a graph on V vertices.

        ``edge_ptr`` (V + 1,), the start of each lower endpoint's edges, is computed if omitted.
        """
        e = edges.detach().cpu().to(torch.int64).contiguous()
        if edge_ptr is None:
            counts = torch.bincount(e[:, 0], minlength=num_verts)
            edge_ptr = torch.cat([counts.new_zeros(1), counts.cumsum(0)])
        layout = _backend.select(e).row_layout(e, edge_ptr.cpu().contiguous(), num_verts)
        dev = edges.device if device is None else torch.device(device)
        rows = torch.repeat_interleave(
            torch.arange(num_verts, dtype=torch.int64), layout.row_ptr.diff()
        )
        return SparsityPattern(
            num_verts,
            e.to(dev),
            torch.stack([rows, layout.cols]).to(dev),
            layout.diag_pos.to(dev),
            layout.upper_pos.to(dev),
            layout.lower_pos.to(dev),
            layout,
        )

    @property
    def nnz(self) -> int:
        return int(self.indices.shape[1])

    @property
    def num_edges(self) -> int:
        return int(self.edges.shape[0])

    @property
    def row_ptr(self) -> Tensor:
        """(V + 1,) int64 CSR row pointers, on the CPU."""
        return self.layout.row_ptr

    @property
    def device(self) -> torch.device:
        return self.indices.device

    def layout_on(self, device: torch.device) -> RowLayout:
        """The ``RowLayout`` with its tensors on ``device`` (copied once per device)."""
        if device.type == "cpu":
            return self.layout
        key = str(device)
        if key not in self._layouts:
            self._layouts[key] = RowLayout(*(t.to(device) for t in self.layout))
        return self._layouts[key]

    def __repr__(self) -> str:
        return (
            f"SparsityPattern(num_verts={self.num_verts}, num_edges={self.num_edges}, "
            f"nnz={self.nnz}, device={self.device})"
        )

    # ------------------------------------------------------------------------- values
    def assemble(self, off: Tensor, diag: Tensor | None = None, sign: float = 1.0) -> Tensor:
        """Coalesced values (B, nnz) of the symmetric matrix with ``sign * off`` (B, E) on the
        edges and ``diag`` (B, V) (default: the row sums of ``off``) on the diagonal.

        ``assemble(w, sign=-1.0)`` is the weighted graph Laplacian of the edges (L for the cotan
        weights w). Differentiable with respect to off and diag.
        """
        E, V = self.num_edges, self.num_verts
        if off.ndim != 2 or off.shape[1] != E:
            raise ValueError(
                f"off must have shape (B, {E}), a value per edge of the pattern for each of B "
                f"matrices, got {tuple(off.shape)}"
            )
        if diag is not None and tuple(diag.shape) != (off.shape[0], V):
            raise ValueError(
                f"diag must have shape ({off.shape[0]}, {V}) like off's batch, got {tuple(diag.shape)}"
            )
        return _Assemble.apply(off.contiguous(), diag, sign, self)

    def laplacian_values(self, weights: Tensor) -> Tensor:
        """Values (B, nnz) of the weighted graph Laplacian: -w off the diagonal, row sums on it."""
        return self.assemble(weights, None, -1.0)

    def diagonal(self, values: Tensor) -> Tensor:
        """The diagonal (..., V) of the matrix with ``values`` (..., nnz)."""
        return values[..., self.diag_pos]

    def add_diagonal(self, values: Tensor, diag: Tensor) -> Tensor:
        """``values + diag(d)`` on the pattern, values (nnz,) and d (V,) (differentiable)."""
        return values.index_add(0, self.diag_pos, diag.to(values.dtype))

    def wide_laplacian(self, L: Tensor) -> Tensor:
        """A Laplacian's values L (nnz,) on the pattern in float64 (float32 on MPS, which has
        no float64), its rows summing to zero there where they did to L's rounding.

        For the implicit solves (``shifted_laplacian``) and products with L beside them: float32
        values of L leave row sums of about eps |L_ii|, which ``t L`` lifts past M's entries for
        long times (a 10k-vertex sphere, t = 1e4: a relative error of 7 in a float32 solve of
        the diffusion step, 7e-8 from these values) and which dominate ``L Y`` for a smooth Y.
        A row whose sum is at that level (at most 64 eps times the sum of its entries' sizes,
        eps of L's dtype) gets minus the sum of its other entries as its diagonal; other rows
        are kept as given (the robust Laplacian's ``L_ii = 1`` at a vertex without edges, an L
        with a potential term). Differentiable; where a diagonal entry was replaced, its
        gradient goes to the row's other entries. The row sums are deterministic (a segment
        sum in CSR order), so that equal inputs give bitwise equal values on every device (the
        factorisation caches compare them exactly).
        """
        Lw = L.to(widest_float(L.device))
        off = Lw.index_fill(0, self.diag_pos, 0.0)
        row_sum = self._row_sums(off)
        diag = Lw[self.diag_pos]
        size = self._row_sums(Lw.abs().detach())
        noise = (diag + row_sum).abs().detach() <= 64.0 * torch.finfo(L.dtype).eps * size
        return off.index_add(0, self.diag_pos, torch.where(noise, -row_sum, diag))

    def _row_sums(self, values: Tensor) -> Tensor:
        """(V,) the sums of the rows of the matrix with ``values`` (nnz,) (every row holds its
        diagonal entry): deterministic, also where ``index_add`` is not (CUDA's atomics)."""
        if values.device.type == "mps" or self.num_verts == 0:  # (segment_reduce takes no rows)
            return values.new_zeros(self.num_verts).index_add(0, self.indices[0], values)
        lengths = self.layout_on(values.device).row_ptr.diff()
        return torch.segment_reduce(values, "sum", lengths=lengths)

    def shifted_laplacian(self, base: Tensor, t: Tensor | float, L: Tensor) -> Tensor:
        """Values (nnz,) of ``A + t L`` for the implicit solves, in float64 (``wide_laplacian``)
        whatever the inputs' precision: L (nnz,) a Laplacian on the pattern, A (nnz,) the rest
        (M, with identity rows for isolated vertices), t a scalar. Differentiable with respect
        to base, t and L's off-diagonal entries; the factorisation of float64 values costs what
        float32's does (CHOLMOD).
        """
        lap = self.wide_laplacian(L)
        scale = t.to(lap.dtype) if isinstance(t, Tensor) else float(t)
        return base.to(lap.dtype) + scale * lap

    def diagonal_values(self, diag: Tensor) -> Tensor:
        """Values (nnz,) of the diagonal matrix diag(d), d (V,)."""
        return self.add_diagonal(diag.new_zeros(self.nnz), diag)

    def matvec(self, values: Tensor, x: Tensor) -> Tensor:
        """A x for the matrix with ``values`` (nnz,) on this pattern; x (V,) or (V, C).

        A CSR product (the backend's kernel), differentiable with respect to values and x:
        ``xbar = A^T ybar`` on the same pattern (its transpose is a permutation of the values),
        ``values_bar_p = ybar_row(p) . x_col(p)``.
        """
        xs = x if x.ndim == 2 else x[:, None]
        y = _apply_matmul(values[None], xs, self)[:, 0]
        return y if x.ndim == 2 else y[:, 0]

    def matmul(self, values: Tensor, X: Tensor) -> Tensor:
        """``A_c X`` for d matrices on this pattern at once: values (d, nnz), X (V, C) -> (d, V, C);
        differentiable as ``matvec``. A permuted view of ``gradient_matmul``."""
        return self.gradient_matmul(values, X).permute(1, 0, 2)

    def gradient_matmul(self, values: Tensor, X: Tensor) -> Tensor:
        """``matmul`` with the output laid out (V, d, C) (contiguous): ``out[:, c] = A_c X``, in
        one pass over the pattern for all d matrices; differentiable as ``matvec``."""
        if values.ndim != 2 or values.shape[1] != self.nnz:
            raise ValueError(
                f"values must have shape (d, {self.nnz}) for this pattern, got {tuple(values.shape)}"
            )
        if X.ndim != 2 or X.shape[0] != self.num_verts:
            raise ValueError(f"X must have shape ({self.num_verts}, C), got {tuple(X.shape)}")
        return _apply_matmul(values, X, self)

    def edge_positions(self, edges: Tensor) -> tuple[Tensor, Tensor]:
        """The positions (upper, lower) among the nnz values of the entries (lo, hi) and
        (hi, lo) of every given edge (E', 2), ``lo < hi``, all of which must be in the pattern."""
        V = self.num_verts
        keys = self.edges[:, 0] * V + self.edges[:, 1]  # sorted: the edges are lexicographic
        wanted = edges[:, 0].to(keys) * V + edges[:, 1].to(keys)
        idx = torch.searchsorted(keys, wanted)
        found = idx < keys.numel()
        if not bool(found.all()) or not bool(
            (keys[idx.clamp_max(keys.numel() - 1)] == wanted).all()
        ):
            raise ValueError("edge_positions: some edges are not in the pattern")
        return self.upper_pos[idx], self.lower_pos[idx]

    def union(self, edges: Tensor) -> SparsityPattern:
        """The pattern of both this pattern's edges and the given ones (E', 2), ``lo < hi``."""
        both = torch.cat([self.edges, edges.to(self.edges)])
        V = self.num_verts
        keys = torch.unique(both[:, 0] * V + both[:, 1])
        merged = torch.stack([keys // V, keys % V], 1)
        return SparsityPattern.from_edges(merged, V, device=self.device)

    def transfer(self, values: Tensor, target: SparsityPattern) -> Tensor:
        """Values (nnz,) of a matrix on this pattern, moved onto ``target`` (a pattern holding
        all of this one's entries, e.g. a ``union``); zeros elsewhere. Differentiable."""
        up, lo = target.edge_positions(self.edges)
        out = values.new_zeros(target.nnz)
        out = out.index_copy(0, up, values[self.upper_pos]).index_copy(
            0, lo, values[self.lower_pos]
        )
        return out.index_copy(0, target.diag_pos, values[self.diag_pos])

    @property
    def transpose_positions(self) -> Tensor:
        """(nnz,) int64: ``values[transpose_positions]`` are the values of the transposed matrix."""
        perm = self.__dict__.get("_transpose")
        if perm is None or perm.device != self.device:
            perm = torch.empty(self.nnz, dtype=torch.int64, device=self.device)
            perm[self.upper_pos] = self.lower_pos
            perm[self.lower_pos] = self.upper_pos
            perm[self.diag_pos] = self.diag_pos
            self.__dict__["_transpose"] = perm
        return perm

    def laplacian_matmul(self, weights: Tensor, X: Tensor) -> Tensor:
        """``L(w) X`` for edge weights w (B, E) and X (B', V, C), B' in (1, B): (max(B, B'), V, C).

        A CSR product; the gradient with respect to w stays on the edges (O(E C) memory),
        ``wbar_ij = -(Ybar_i - Ybar_j) . (X_i - X_j)``.
        """
        return _LaplacianMatmul.apply(weights, X.to(weights.dtype), self)

    def sparse(self, values: Tensor) -> Tensor:
        """A coalesced sparse COO tensor (V, V) from values (nnz,), or (B, V, V) from (B, nnz)."""
        V = self.num_verts
        if values.ndim == 1:
            return torch.sparse_coo_tensor(
                self.indices, values, (V, V), is_coalesced=True, check_invariants=False
            )
        B = values.shape[0]
        b = torch.arange(B, device=self.device).repeat_interleave(self.nnz)
        return torch.sparse_coo_tensor(
            torch.cat([b[None], self.indices.repeat(1, B)]),
            values.reshape(-1),
            (B, V, V),
            is_coalesced=True,
            check_invariants=False,
        )

    def sparse_diagonal(self, diag: Tensor) -> Tensor:
        """A coalesced sparse COO diagonal matrix (V, V) from d (V,), or (B, V, V) from (B, V)."""
        V = self.num_verts
        idx = torch.arange(V, device=diag.device)
        if diag.ndim == 1:
            return torch.sparse_coo_tensor(
                torch.stack([idx, idx]), diag, (V, V), is_coalesced=True, check_invariants=False
            )
        B = diag.shape[0]
        b = torch.arange(B, device=diag.device).repeat_interleave(V)
        ind = torch.stack([b, idx.repeat(B), idx.repeat(B)])
        return torch.sparse_coo_tensor(
            ind, diag.reshape(-1), (B, V, V), is_coalesced=True, check_invariants=False
        )

    def scipy(self, values: Tensor | np.ndarray, keep: np.ndarray | None = None) -> Any:
        """The matrix as a scipy CSR matrix (float64), optionally restricted to rows and columns
        ``keep`` (sorted indices)."""
        import scipy.sparse as sp

        v = values.detach().cpu().double().numpy() if isinstance(values, Tensor) else values
        V = self.num_verts
        A = sp.csr_matrix((v, self.layout.cols.numpy(), self.layout.row_ptr.numpy()), shape=(V, V))
        if keep is None or keep.shape[0] == V:  # every row kept (sorted, unique): no copy
            return A
        return A[keep][:, keep]

    def to(self, device: torch.device | str) -> SparsityPattern:
        """The same pattern with its index tensors on ``device`` (factorisations are not moved)."""
        return SparsityPattern(
            self.num_verts,
            self.edges.to(device),
            self.indices.to(device),
            self.diag_pos.to(device),
            self.upper_pos.to(device),
            self.lower_pos.to(device),
            self.layout,
        )

    def __getstate__(self) -> dict[str, Any]:
        state = dict(self.__dict__)
        state["factors"] = {}  # solver handles are process-local
        state["_layouts"] = {}
        state.pop("_transpose", None)
        return state


class _Assemble(torch.autograd.Function):
    """Values (B, nnz) of a symmetric matrix from off-diagonal edge values and its diagonal."""

    @staticmethod
    def forward(
        ctx: FunctionCtx, off: Tensor, diag: Tensor | None, sign: float, pattern: SparsityPattern
    ) -> Tensor:
        ctx.sign, ctx.pattern, ctx.row_sum = sign, pattern, diag is None  # type: ignore[attr-defined]
        kernels = _backend.select(off)
        d = None if diag is None else diag.to(off.dtype).contiguous()
        layout = pattern.layout_on(off.device)
        return kernels.assemble(layout, pattern.edges, off.detach(), d, sign)

    @staticmethod
    @differentiable_once
    def backward(ctx: Any, gv: Tensor) -> tuple[Tensor | None, Tensor | None, None, None]:
        p = ctx.pattern
        goff = ctx.sign * (gv[:, p.upper_pos] + gv[:, p.lower_pos])
        gdiag = gv[:, p.diag_pos]
        if ctx.row_sum:
            goff = goff + gdiag[:, p.edges[:, 0]] + gdiag[:, p.edges[:, 1]]
            return goff, None, None, None
        return goff, gdiag, None, None


_REDUCED = (torch.float16, torch.bfloat16)


def _apply_matmul(values: Tensor, X: Tensor, pattern: SparsityPattern) -> Tensor:
    """``_PatternMatmul`` (V, d, C); float16 / bfloat16 operands (CPU autocast) are multiplied
    in float32, which the kernels take, and the result returned in X's dtype."""
    if values.dtype in _REDUCED or X.dtype in _REDUCED:
        out: Tensor = _PatternMatmul.apply(values.float(), X.float(), pattern)
        return out.to(X.dtype)
    out = _PatternMatmul.apply(values, X, pattern)
    return out


class _PatternMatmul(torch.autograd.Function):
    """Y[:, c] = A_c X for values (d, nnz) on a pattern, X (V, C): (V, d, C), one CSR pass."""

    @staticmethod
    def forward(ctx: FunctionCtx, values: Tensor, X: Tensor, pattern: SparsityPattern) -> Tensor:
        ctx.save_for_backward(values, X)
        ctx.pattern = pattern  # type: ignore[attr-defined]
        layout = pattern.layout_on(values.device)
        return _backend.select(values).csr_matmul_multi(layout, values.detach().contiguous(), X)

    @staticmethod
    @differentiable_once
    def backward(ctx: Any, gY: Tensor) -> tuple[Tensor | None, Tensor | None, None]:
        values, X = ctx.saved_tensors
        p = ctx.pattern
        layout = p.layout_on(values.device)
        kernels = _backend.select(values)
        gY = gY.to(values.dtype).contiguous()
        gvals = gX = None
        if ctx.needs_input_grad[1]:
            tpos = p.transpose_positions
            gX = kernels.csr_matmul_multi_t(layout, tpos, values.contiguous(), gY).to(X.dtype)
        if ctx.needs_input_grad[0]:
            gvals = kernels.csr_sampled_dots(layout, gY, X)
        return gvals, gX, None


class _LaplacianMatmul(torch.autograd.Function):
    """Y = L(w) X with a sparse CSR product; the weight gradient stays on the edges."""

    @staticmethod
    def forward(ctx: FunctionCtx, w: Tensor, X: Tensor, pattern: SparsityPattern) -> Tensor:
        ctx.save_for_backward(w, X)
        ctx.pattern = pattern  # type: ignore[attr-defined]
        return _csr_matmul(pattern, w, X)

    @staticmethod
    @differentiable_once
    def backward(ctx: Any, gY: Tensor) -> tuple[Tensor | None, Tensor | None, None]:
        w, X = ctx.saved_tensors
        p = ctx.pattern
        gw = gX = None
        if ctx.needs_input_grad[1]:
            gX = _csr_matmul(p, w, gY)  # L is symmetric
            if X.shape[0] == 1 and gX.shape[0] > 1:
                gX = gX.sum(0, keepdim=True)
        if ctx.needs_input_grad[0]:
            lo, hi = p.edges[:, 0], p.edges[:, 1]
            dY = gY.index_select(1, lo) - gY.index_select(1, hi)
            dX = X.index_select(1, lo) - X.index_select(1, hi)
            gw = (dY * dX).sum(-1)
            if gw.shape[0] != w.shape[0]:
                gw = gw.sum(0, keepdim=True)
        return gw, gX, None


def _csr_matmul(pattern: SparsityPattern, w: Tensor, X: Tensor) -> Tensor:
    """L(w) @ X for w (B, E) and X (B', V, C), batches broadcast (one of them 1 or both
    equal), as (B'', V, C): an empty batch (B or B' = 0) gives an empty result."""
    with torch.no_grad():
        values = pattern.laplacian_values(w.detach())
        if 0 in (values.shape[0], X.shape[0]):
            return X.new_zeros((0, *X.shape[1:]), dtype=torch.promote_types(w.dtype, X.dtype))
        B = max(values.shape[0], X.shape[0])
        out = []
        for b in range(B):
            vals = values[min(b, values.shape[0] - 1)]
            x = X[min(b, X.shape[0] - 1)]
            layout = pattern.layout_on(vals.device)
            out.append(_backend.select(vals).csr_matmul(layout, vals, x))
        return torch.stack(out)
