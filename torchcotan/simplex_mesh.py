"""``SimplexMesh``: the connectivity of an n-simplicial mesh, computed once, values recomputed fast."""

from __future__ import annotations

import functools
from typing import Any

import numba
import numpy as np
import torch
from torch import Tensor

from . import _backend
from ._checks import (
    check_field,
    check_mass_kind,
    check_simplices,
    check_sq_lengths,
    check_verts,
)
from .functional import _local, smoothing, spectral
from .functional import _topology_numba as topo
from .functional._assembly import ApplyLaplacian, assemble, edges_with_torch, matrix_positions
from .functional.edges import simplex_edge_order, squared_edge_lengths_unchecked
from .functional.pattern import SparsityPattern
from .functional.solve import spd_solve


class SimplexMesh:
    """Connectivity of a mesh of n-simplices, computed once for many evaluations.

    Building a ``SimplexMesh`` finds the unique edges, the map from each simplex's local edges to
    them, and the layout of the coalesced sparse matrices; its methods then only compute values
    from vertex positions (or squared edge lengths). This is the fast path for training loops and
    optimisation with fixed connectivity; the functional API (``torchcotan.cotan_laplacian`` ...)
    builds one internally.

    Conventions (MATH.md): the stiffness matrix L is positive semidefinite, ``L_ij = -w_ij`` on each
    edge and ``L_ii = sum_j w_ij``, with ``w_ij = 1/(n(n-1)) sum_{s ∋ ij} vol(s_ij) cot(theta_ij)``
    (n >= 2; ``1/2 (cot alpha + cot beta)`` for triangles) and ``w_ij = 1 / l_ij`` for n = 1.
    libigl's ``cotmatrix`` is ``-L``. Simplices whose relative volume is at rounding level
    (degenerate: zero volume, repeated vertex) contribute zero weight, zero mass, zero gradient.

    Args:
        simplices: (S, n + 1) integer vertex indices, n >= 1 (int64; int32 accepted).
        num_verts: V; defaults to ``simplices.max() + 1``. Give it when vertices past the last
            referenced one exist (they get zero rows).

    Attributes:
        pattern: the ``SparsityPattern`` of L (and of the full mass matrix and ``M + t L``).
        simplices: (S, n + 1) int64. edges: (E, 2) int64, unique, ``edges[:, 0] < edges[:, 1]``,
        sorted lexicographically. pair_edges: (S, n(n+1)/2) int64, the edge of each local pair
        in ``simplex_edge_order(n)`` (E for a pair of repeated vertices). n, num_verts,
        num_simplices, num_edges: ints.
    """

    def __init__(self, simplices: Tensor, num_verts: int | None = None) -> None:
        simp = check_simplices(simplices, num_verts)
        cpu = simp.cpu()
        S, k = cpu.shape
        self.n: int = k - 1
        self.num_verts: int = (
            num_verts if num_verts is not None else (int(cpu.max()) + 1 if S else 0)
        )
        self.num_simplices: int = S
        pa, pb = (np.ascontiguousarray(c) for c in simplex_edge_order(self.n).numpy().T)
        if _backend.numba_parallel_ok():
            edges, pair_edge, edge_ptr = topo.build_edges(
                cpu.numpy(), pa, pb, self.num_verts, numba.get_num_threads()
            )
        else:
            edges, pair_edge, edge_ptr = edges_with_torch(cpu, pa, pb, self.num_verts)
        lower_ptr, lower_edge, row_ptr, indices = topo.build_rows(edges, edge_ptr, self.num_verts)
        dev = simp.device
        self.simplices: Tensor = simp
        self.edges: Tensor = torch.from_numpy(edges).to(dev)
        self.pair_edges: Tensor = torch.from_numpy(pair_edge).to(dev)
        self.num_edges: int = int(edges.shape[0])
        self._edge_ptr = torch.from_numpy(edge_ptr)
        self._lower_ptr = torch.from_numpy(lower_ptr)
        self._lower_edge = torch.from_numpy(lower_edge)
        self._row_ptr = torch.from_numpy(row_ptr)
        self._indices = torch.from_numpy(indices).to(dev)
        self._positions = matrix_positions(edges, edge_ptr, lower_ptr, lower_edge, row_ptr, dev)
        self.pattern = SparsityPattern(
            self.num_verts, self._row_ptr, self._indices, self._positions[2]
        )

    @property
    def device(self) -> torch.device:
        return self.simplices.device

    @property
    def nnz(self) -> int:
        """Stored entries of L and of the full mass matrix: 2E + V."""
        return 2 * self.num_edges + self.num_verts

    def __repr__(self) -> str:
        return (
            f"SimplexMesh(n={self.n}, num_verts={self.num_verts}, "
            f"num_simplices={self.num_simplices}, num_edges={self.num_edges})"
        )

    # ----------------------------------------------------------------------------- values
    def _verts(self, verts: Tensor) -> tuple[Tensor, bool]:
        v, batched = check_verts(verts, self.num_verts, self.n)
        if v.device != self.device:
            raise ValueError(f"verts are on {v.device} but the mesh is on {self.device}")
        return v.contiguous(), batched

    def simplex_volumes(self, verts: Tensor) -> Tensor:
        """n-volume of each simplex, (S,) or (B, S); differentiable, backward the note's eq. (1)."""
        v, batched = self._verts(verts)
        vol = _local.SimplexVolumes.apply(v, self.simplices, _local.degeneracy_tol(v.dtype))
        return vol if batched else vol[0]

    def squared_edge_lengths(self, verts: Tensor) -> Tensor:
        """Squared length of each local edge, (S, P) or (B, S, P), in ``simplex_edge_order(n)``."""
        v, batched = self._verts(verts)
        sq = squared_edge_lengths_unchecked(v, self.simplices)
        return sq if batched else sq[0]

    def cotan_weights(self, verts: Tensor) -> Tensor:
        """Cotan weight of each edge in ``self.edges``, (E,) or (B, E); differentiable."""
        v, batched = self._verts(verts)
        w = _local.EdgeWeights.apply(
            v, self.simplices, self.pair_edges, self.num_edges, _local.degeneracy_tol(v.dtype)
        )
        return w if batched else w[0]

    def cotan_weights_intrinsic(self, sq_lengths: Tensor) -> Tensor:
        """Cotan edge weights (E,) or (B, E) from squared edge lengths (S, P) or (B, S, P) alone."""
        sq, batched = check_sq_lengths(sq_lengths, self.num_simplices, self.n)
        sq = sq.contiguous()
        local = _local.IntrinsicPairWeights.apply(sq, self.n, _local.degeneracy_tol(sq.dtype))
        B = local.shape[0]
        w = local.new_zeros((B, self.num_edges + 1))
        w = w.index_add(1, self.pair_edges.reshape(-1), local.reshape(B, -1))[:, : self.num_edges]
        return w if batched else w[0]

    def simplex_volumes_intrinsic(self, sq_lengths: Tensor) -> Tensor:
        """n-volumes (S,) or (B, S) from squared edge lengths; differentiable."""
        sq, batched = check_sq_lengths(sq_lengths, self.num_simplices, self.n)
        vol = _local.IntrinsicVolumes.apply(
            sq.contiguous(), self.n, _local.degeneracy_tol(sq.dtype)
        )
        return vol if batched else vol[0]

    def cotan_laplacian(self, verts: Tensor) -> Tensor:
        """Cotan stiffness matrix L (positive semidefinite), sparse COO (V, V) or (B, V, V)."""
        w = self.cotan_weights(verts)
        return self.laplacian_from_weights(w)

    def cotan_laplacian_intrinsic(self, sq_lengths: Tensor) -> Tensor:
        """L from squared edge lengths alone, sparse COO (V, V) or (B, V, V)."""
        return self.laplacian_from_weights(self.cotan_weights_intrinsic(sq_lengths))

    def laplacian_from_weights(self, weights: Tensor) -> Tensor:
        """The weighted graph Laplacian of ``self.edges``: -w off the diagonal, row sums on it.

        Args:
            weights: (E,) or (B, E) edge weights.

        Returns:
            Coalesced sparse COO (V, V) or (B, V, V), differentiable with respect to weights.
        """
        batched = weights.ndim == 2
        w = weights if batched else weights.unsqueeze(0)
        if w.shape[-1] != self.num_edges:
            raise ValueError(
                f"weights must have shape ({self.num_edges},) or (B, {self.num_edges}), "
                f"got {tuple(weights.shape)}"
            )
        values = assemble(self, w, None, sign=-1.0)
        return self._sparse(values, batched)

    def mass_matrix(self, verts: Tensor, kind: str = "lumped") -> Tensor:
        """Mass matrix M, sparse COO (V, V) or (B, V, V); differentiable with respect to verts.

        ``kind="lumped"``: diagonal, ``M_ii = 1/(n+1) sum_{s ∋ i} vol(s)``.
        ``kind="full"``: the consistent P1 mass, ``M_ab = vol(s) (1 + delta_ab) / ((n+1)(n+2))``
        summed over simplices, with the sparsity pattern of L.
        """
        kind = check_mass_kind(kind)
        vol = self.simplex_volumes(verts)
        batched = vol.ndim == 2
        vol = vol if batched else vol.unsqueeze(0)
        B, k = vol.shape[0], self.n + 1
        flat = self.simplices.reshape(-1)
        per_vertex = vol.repeat_interleave(k, dim=1)
        if kind == "lumped":
            diag = vol.new_zeros((B, self.num_verts)).index_add(1, flat, per_vertex / k)
            idx = torch.arange(self.num_verts, device=self.device)
            return self._sparse_diagonal(diag, idx, batched)
        scale = 1.0 / (k * (k + 1))
        diag = vol.new_zeros((B, self.num_verts)).index_add(1, flat, per_vertex * (2 * scale))
        P = self.pair_edges.shape[1]
        off = vol.new_zeros((B, self.num_edges + 1)).index_add(
            1, self.pair_edges.reshape(-1), (vol * scale).repeat_interleave(P, dim=1)
        )[:, : self.num_edges]
        return self._sparse(assemble(self, off.contiguous(), diag, sign=1.0), batched)

    def apply_laplacian(self, verts: Tensor, X: Tensor) -> Tensor:
        """L @ X for X (V, C) or (B, V, C), without forming L's gradient as a dense V x V matrix.

        Differentiable with respect to verts and X; memory O(E C) forward and backward.
        """
        w = self.cotan_weights(verts)
        wb = w if w.ndim == 2 else w.unsqueeze(0)
        Xb, x_batched = check_field(X, self.num_verts, wb.shape[0])
        if Xb.device != wb.device:
            raise ValueError(f"X is on {Xb.device} but verts are on {wb.device}")
        Y = ApplyLaplacian.apply(wb, Xb.to(wb.dtype), self)
        return Y if (w.ndim == 2 or x_batched) else Y[0]

    def dirichlet_energy(self, verts: Tensor, X: Tensor) -> Tensor:
        """1/2 tr(X^T L X) = 1/2 sum_edges w_ij |x_i - x_j|^2; a scalar, or (B,) for batches."""
        w = self.cotan_weights(verts)
        wb = w if w.ndim == 2 else w.unsqueeze(0)
        Xb, x_batched = check_field(X, self.num_verts, wb.shape[0])
        d = Xb.index_select(1, self.edges[:, 0]) - Xb.index_select(1, self.edges[:, 1])
        energy = 0.5 * (wb * (d * d).sum(-1)).sum(-1)
        return energy if (w.ndim == 2 or x_batched) else energy[0]

    def solve(self, values: Tensor, B: Tensor) -> Tensor:
        """Solve A X = B for an SPD matrix with ``values`` (nnz,) on this mesh's pattern of L.

        Sparse Cholesky, cached while the values are unchanged; differentiable w.r.t. values and B.
        """
        return spd_solve(self, values, B)

    def solve_shifted(
        self, verts: Tensor, B: Tensor, t: float | Tensor, kind: str = "lumped"
    ) -> Tensor:
        """Solve ``(M + t L) X = B``; differentiable w.r.t. verts, t and B (see ``solve_shifted``)."""
        return smoothing.solve_shifted(self, verts, B, t, kind)

    def laplacian_smoothing(
        self, verts: Tensor, method: str = "implicit", **options: Any
    ) -> Tensor:
        """Explicit, implicit or Taubin smoothing; see ``torchcotan.laplacian_smoothing``."""
        return smoothing.laplacian_smoothing(self, verts, method, **options)

    def laplacian_eigs(
        self, verts: Tensor, k: int, kind: str = "lumped", degenerate_gap: float = 1e-9
    ) -> spectral.Eigenpairs:
        """The k smallest eigenpairs of ``L phi = lambda M phi``; see ``torchcotan.laplacian_eigs``."""
        v, batched = self._verts(verts)
        if batched:
            raise ValueError(
                f"laplacian_eigs takes verts of shape (V, m), got {tuple(verts.shape)}"
            )
        return spectral.laplacian_eigs(self, v[0], k, kind, degenerate_gap)

    # ----------------------------------------------------------------------------- topology
    @functools.cached_property
    def boundary_faces(self) -> Tensor:
        """(F, n) sorted vertex indices of the (n-1)-faces that belong to exactly one simplex."""
        k = self.n + 1
        faces = torch.cat(
            [self.simplices[:, [j for j in range(k) if j != i]] for i in range(k)], dim=0
        )
        faces = faces.sort(dim=1).values
        uniq, counts = torch.unique(faces, dim=0, return_counts=True)
        return uniq[counts == 1]

    @functools.cached_property
    def boundary_vertices(self) -> Tensor:
        """(V,) bool mask of the vertices on the boundary."""
        mask = torch.zeros(self.num_verts, dtype=torch.bool, device=self.device)
        mask[self.boundary_faces.reshape(-1)] = True
        return mask

    # ----------------------------------------------------------------------------- sparse
    def _batched_indices(self, B: int) -> Tensor:
        if B == 1:
            return torch.cat([self._indices.new_zeros((1, self.nnz)), self._indices])
        b = torch.arange(B, device=self.device).repeat_interleave(self.nnz)
        return torch.cat([b[None], self._indices.repeat(1, B)])

    def _sparse(self, values: Tensor, batched: bool) -> Tensor:
        V = self.num_verts
        if not batched:
            return torch.sparse_coo_tensor(
                self._indices, values[0], (V, V), is_coalesced=True, check_invariants=False
            )
        B = values.shape[0]
        return torch.sparse_coo_tensor(
            self._batched_indices(B),
            values.reshape(-1),
            (B, V, V),
            is_coalesced=True,
            check_invariants=False,
        )

    def _sparse_diagonal(self, diag: Tensor, idx: Tensor, batched: bool) -> Tensor:
        V = self.num_verts
        if not batched:
            return torch.sparse_coo_tensor(
                torch.stack([idx, idx]), diag[0], (V, V), is_coalesced=True, check_invariants=False
            )
        B = diag.shape[0]
        b = torch.arange(B, device=self.device).repeat_interleave(V)
        ind = torch.stack([b, idx.repeat(B), idx.repeat(B)])
        return torch.sparse_coo_tensor(
            ind, diag.reshape(-1), (B, V, V), is_coalesced=True, check_invariants=False
        )
