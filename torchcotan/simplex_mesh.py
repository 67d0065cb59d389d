"""``SimplexMesh``: the connectivity of an n-simplicial mesh, computed once; values recomputed fast.

This layer holds topology and values only (weights, volumes, L, mass matrices, products, solves on
L's pattern); the algorithms built on it (smoothing, spectra, diffusion, regularizers) live in
``torchcotan.functional`` and take a ``SimplexMesh`` wherever they take simplices.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import torch
from torch import Tensor

from . import _backend
from ._checks import (
    check_field,
    check_finite,
    check_floating,
    check_mass_kind,
    check_num_verts,
    check_real,
    check_simplices,
    check_sq_lengths,
    check_verts,
    check_volume_range,
)
from .kernels import autograd as ka
from .kernels.edges import degeneracy_tol, squared_edge_lengths_unchecked
from .linalg.cholesky import spd_solve
from .linalg.pattern import SparsityPattern
from .topology import boundary_facets


class OperatorValues(NamedTuple):
    """L and M of one geometry on a mesh's pattern (see ``SimplexMesh.operator_values``).

    Attributes:
        L: (nnz,) values of the cotan Laplacian L (positive semidefinite) on ``pattern``.
        mass: (V,) lumped masses, or (nnz,) values of the full mass matrix on ``pattern``.
    """

    L: Tensor
    mass: Tensor


class SimplexMesh:
    """Connectivity of a mesh of n-simplices, computed once for many evaluations.

    Building a ``SimplexMesh`` finds the unique edges, the map from each simplex's local edges to
    them, and the layout of the coalesced sparse matrices; its methods then only compute values
    from vertex positions (or squared edge lengths). This is the fast path for training loops and
    optimisation with fixed connectivity; the functional API (``torchcotan.cotan_laplacian`` ...)
    builds one internally and accepts one in place of ``simplices``.

    Conventions (``docs/MATH.md``): the stiffness matrix L is positive semidefinite,
    ``L_ij = -w_ij`` on each edge and ``L_ii = sum_j w_ij``, with
    ``w_ij = 1/(n(n-1)) sum_{s ∋ ij} vol(s_ij) cot(theta_ij)`` (n >= 2; ``1/2 (cot alpha +
    cot beta)`` for triangles) and ``w_ij = 1 / l_ij`` for n = 1. libigl's ``cotmatrix`` is ``-L``.
    Simplices whose relative volume is at rounding level (degenerate: zero volume, repeated
    vertex) contribute zero weight, zero mass, zero gradient.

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
        num_verts = None if num_verts is None else check_num_verts(num_verts)
        simp = check_simplices(simplices, num_verts)
        cpu = simp.cpu()
        S, k = cpu.shape
        self.n: int = k - 1
        self.num_verts: int = (
            num_verts if num_verts is not None else (int(cpu.max()) + 1 if S else 0)
        )
        self.num_simplices: int = S
        edges, pair_edge, edge_ptr = _backend.select(cpu).unique_edges(cpu, self.num_verts)
        dev = simp.device
        self.simplices: Tensor = simp
        self.pattern = SparsityPattern.from_edges(edges, self.num_verts, edge_ptr, device=dev)
        self.edges: Tensor = self.pattern.edges
        self.pair_edges: Tensor = pair_edge.to(dev)
        self.num_edges: int = int(edges.shape[0])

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
    def check_verts(self, verts: Tensor) -> tuple[Tensor, bool]:
        """Validate positions for this mesh: (B, V, m) contiguous and whether a batch was given.

        The one check of every method (shape, dtype, finiteness: one host synchronisation)."""
        v, batched = check_verts(verts, self.num_verts, self.n)
        if v.device != self.device:
            raise ValueError(f"verts are on {v.device} but the mesh is on {self.device}")
        return v.contiguous(), batched

    def _weights(self, v: Tensor) -> Tensor:
        return ka.EdgeWeights.apply(
            v, self.simplices, self.pair_edges, self.num_edges, degeneracy_tol(v.dtype)
        )

    def _volumes(self, v: Tensor) -> Tensor:
        vol = ka.SimplexVolumes.apply(v, self.simplices, degeneracy_tol(v.dtype))
        return check_volume_range(vol, self.n, v, "verts")

    def simplex_volumes(self, verts: Tensor) -> Tensor:
        """n-volume of each simplex, (S,) or (B, S); differentiable, backward the note's eq. (1)."""
        v, batched = self.check_verts(verts)
        vol = self._volumes(v)
        return vol if batched else vol[0]

    def squared_edge_lengths(self, verts: Tensor) -> Tensor:
        """Squared length of each local edge, (S, P) or (B, S, P), in ``simplex_edge_order(n)``."""
        v, batched = self.check_verts(verts)
        sq = squared_edge_lengths_unchecked(v, self.simplices)
        return sq if batched else sq[0]

    def cotan_weights(self, verts: Tensor) -> Tensor:
        """Cotan weight of each edge in ``self.edges``, (E,) or (B, E); differentiable."""
        v, batched = self.check_verts(verts)
        w = self._weights(v)
        return w if batched else w[0]

    def cotan_weights_intrinsic(self, sq_lengths: Tensor) -> Tensor:
        """Cotan edge weights (E,) or (B, E) from squared edge lengths (S, P) or (B, S, P) alone."""
        sq, batched = check_sq_lengths(sq_lengths, self.num_simplices, self.n)
        sq = sq.contiguous()
        local = ka.IntrinsicPairWeights.apply(sq, self.n, degeneracy_tol(sq.dtype))
        B = local.shape[0]
        w = local.new_zeros((B, self.num_edges + 1))
        w = w.index_add(1, self.pair_edges.reshape(-1), local.flatten(1))[:, : self.num_edges]
        return w if batched else w[0]

    def simplex_volumes_intrinsic(self, sq_lengths: Tensor) -> Tensor:
        """n-volumes (S,) or (B, S) from squared edge lengths; differentiable."""
        sq, batched = check_sq_lengths(sq_lengths, self.num_simplices, self.n)
        vol = ka.IntrinsicVolumes.apply(sq.contiguous(), self.n, degeneracy_tol(sq.dtype))
        vol = check_volume_range(vol, self.n, sq, "sq_lengths")
        return vol if batched else vol[0]

    def cotan_laplacian(self, verts: Tensor) -> Tensor:
        """Cotan stiffness matrix L (positive semidefinite), sparse COO (V, V) or (B, V, V)."""
        return self.laplacian_from_weights(self.cotan_weights(verts))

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
        check_floating(weights, "weights")
        check_finite(weights, "weights")
        batched = weights.ndim == 2
        w = weights if batched else weights.unsqueeze(0)
        if weights.ndim not in (1, 2) or w.shape[-1] != self.num_edges:
            raise ValueError(
                f"weights must have shape ({self.num_edges},) or (B, {self.num_edges}), "
                f"got {tuple(weights.shape)}"
            )
        values = self.pattern.laplacian_values(w)
        return self.pattern.sparse(values if batched else values[0])

    def _lumped(self, vol: Tensor) -> Tensor:
        k = self.n + 1
        per_vertex = vol.repeat_interleave(k, dim=1) / k
        out = vol.new_zeros((vol.shape[0], self.num_verts))
        return out.index_add(1, self.simplices.reshape(-1), per_vertex)

    def _full_mass_values(self, vol: Tensor) -> Tensor:
        B, k = vol.shape[0], self.n + 1
        scale = 1.0 / (k * (k + 1))
        diag = vol.new_zeros((B, self.num_verts)).index_add(
            1, self.simplices.reshape(-1), vol.repeat_interleave(k, dim=1) * (2 * scale)
        )
        P = self.pair_edges.shape[1]
        off = vol.new_zeros((B, self.num_edges + 1)).index_add(
            1, self.pair_edges.reshape(-1), (vol * scale).repeat_interleave(P, dim=1)
        )[:, : self.num_edges]
        return self.pattern.assemble(off, diag, sign=1.0)

    def _voronoi(self, v: Tensor) -> Tensor:
        """(B, V) Meyer et al.'s mixed Voronoi areas of a triangle mesh (libigl's VORONOI mass):
        per triangle, the Voronoi area ``(l_ij^2 cot k + l_ik^2 cot j) / 8`` at each corner i
        when no angle is obtuse, else half the area to the obtuse corner and a quarter to the
        others. Degenerate triangles give zero."""
        sq = squared_edge_lengths_unchecked(v, self.simplices)  # (B, S, 3): 01, 02, 12
        w = ka.IntrinsicPairWeights.apply(sq.contiguous(), 2, degeneracy_tol(v.dtype))  # cot/2
        area = self._volumes(v)  # (B, S)
        # corner 0 touches edges 01, 02; corner 1: 01, 12; corner 2: 02, 12
        l2w = sq * w  # (l^2 cot(opposite)) / 2 per edge
        vor = (
            torch.stack(
                [l2w[..., 0] + l2w[..., 1], l2w[..., 0] + l2w[..., 2], l2w[..., 1] + l2w[..., 2]],
                -1,
            )
            / 4.0
        )
        # the angle at corner c is obtuse when the weight of the opposite edge is negative
        obtuse = torch.stack([w[..., 2] < 0, w[..., 1] < 0, w[..., 0] < 0], -1)
        any_obtuse = obtuse.any(-1, keepdim=True)
        mixed = torch.where(obtuse, area[..., None] / 2, area[..., None] / 4)
        local = torch.where(any_obtuse, mixed, vor)
        out = local.new_zeros((local.shape[0], self.num_verts))
        return out.index_add(1, self.simplices.reshape(-1), local.flatten(1))  # B = 0 too

    def _diagonal_mass(self, v: Tensor, vol: Tensor, kind: str) -> Tensor:
        return self._voronoi(v) if kind == "voronoi" else self._lumped(vol)

    def mass_matrix(self, verts: Tensor, kind: str = "lumped") -> Tensor:
        """Mass matrix M, sparse COO (V, V) or (B, V, V); differentiable with respect to verts.

        ``kind="lumped"``: diagonal, ``M_ii = 1/(n+1) sum_{s ∋ i} vol(s)`` (barycentric).
        ``kind="full"``: the consistent P1 mass, ``M_ab = vol(s) (1 + delta_ab) / ((n+1)(n+2))``
        summed over simplices, with the sparsity pattern of L.
        ``kind="voronoi"`` (triangles only): diagonal, Meyer et al.'s mixed Voronoi areas, the
        default of libigl and gpytoolbox.
        """
        kind = check_mass_kind(kind, self.n)
        v, batched = self.check_verts(verts)
        vol = self._volumes(v)
        if kind != "full":
            diag = self._diagonal_mass(v, vol, kind)
            return self.pattern.sparse_diagonal(diag if batched else diag[0])
        values = self._full_mass_values(vol)
        return self.pattern.sparse(values if batched else values[0])

    def operator_values(self, verts: Tensor, kind: str = "lumped") -> OperatorValues:
        """L's values (nnz,) on ``pattern`` and the mass, from one check of verts (V, m).

        ``kind="lumped"`` or ``"voronoi"`` gives the masses (V,), ``"full"`` the full mass
        matrix's values (nnz,). This is what the algorithms of ``torchcotan.functional`` build on;
        differentiable.
        """
        kind = check_mass_kind(kind, self.n)
        v, batched = self.check_verts(verts)
        if batched:
            raise ValueError(f"verts must have shape (V, m) here, got {tuple(verts.shape)}")
        L = self.pattern.laplacian_values(self._weights(v))[0]
        vol = self._volumes(v)
        mass = (
            self._full_mass_values(vol) if kind == "full" else self._diagonal_mass(v, vol, kind)
        )[0]
        return OperatorValues(L, mass)

    def apply_laplacian(self, verts: Tensor, X: Tensor) -> Tensor:
        """L @ X for X (V, C) or (B, V, C), without forming L's gradient as a dense V x V matrix.

        Differentiable with respect to verts and X; memory O(E C) forward and backward.
        """
        v, batched = self.check_verts(verts)
        w = self._weights(v)
        Xb, x_batched = check_field(X, self.num_verts, w.shape[0])
        if Xb.device != w.device:
            raise ValueError(f"X is on {Xb.device} but verts are on {w.device}")
        if w.shape[0] == 1 and Xb.shape[0] > 1:  # one mesh, B fields: one (V, B C) field
            B, V, C = Xb.shape
            Y = self.pattern.laplacian_matmul(w, Xb.permute(1, 0, 2).reshape(1, V, B * C))
            return Y[0].reshape(V, B, C).permute(1, 0, 2)
        Y = self.pattern.laplacian_matmul(w, Xb)
        return Y if (batched or x_batched) else Y[0]

    def dirichlet_energy(self, verts: Tensor, X: Tensor) -> Tensor:
        """1/2 tr(X^T L X) = 1/2 sum_edges w_ij |x_i - x_j|^2; a scalar, or (B,) for batches."""
        v, batched = self.check_verts(verts)
        w = self._weights(v)
        Xb, x_batched = check_field(X, self.num_verts, w.shape[0])
        d = Xb.index_select(1, self.edges[:, 0]) - Xb.index_select(1, self.edges[:, 1])
        energy = 0.5 * (w * (d * d).sum(-1)).sum(-1)
        return energy if (batched or x_batched) else energy[0]

    # ----------------------------------------------------------------------------- solves
    def solve(self, values: Tensor, B: Tensor) -> Tensor:
        """Solve ``A X = B`` for the SPD matrix A with ``values`` on this mesh's pattern of L.

        Sparse Cholesky (cholespy / CHOLMOD), the factorisation cached on ``self.pattern`` and
        reused while the values are unchanged (checked exactly); differentiable with respect to
        values and B (gradients on the pattern only, no dense matrix).

        Args:
            values: (nnz,) entries of A in the order of ``mesh.pattern.indices`` (the order of
                ``mesh.cotan_laplacian(verts).values()``), e.g. ``M + t L`` (``shifted_values``);
                float32 or float64, whatever B's dtype.
            B: (V,) or (V, C) right-hand sides.

        Returns:
            X, with the shape, dtype and device of B.

        Raises:
            ValueError: values that are not (nnz,) floating point, finite and symmetric (the
                entries (i, j) and (j, i) equal to 1e-10 of the largest, or 100 rounding units
                in float32), or A not positive
                definite (a zero diagonal entry names the vertex).
        """
        check_floating(values, "values")
        if values.shape != (self.pattern.nnz,):
            raise ValueError(
                f"values must have shape ({self.pattern.nnz},) (the pattern's entries), got "
                f"{tuple(values.shape)}"
            )
        check_finite(values, "values")
        if self.num_edges:
            a, b = values[self.pattern.upper_pos].detach(), values[self.pattern.lower_pos].detach()
            gap = float((a - b).abs().max())
            tol = max(1e-10, 100 * torch.finfo(values.dtype).eps)
            if gap > tol * float(values.detach().abs().max()):
                raise ValueError(
                    f"values must be those of a symmetric matrix: entries (i, j) and (j, i) differ "
                    f"by up to {gap:.3g}"
                )
        return spd_solve(self.pattern, values, B)

    def shifted_values(self, verts: Tensor, t: float | Tensor, kind: str = "lumped") -> Tensor:
        """Values (nnz,) of ``M + t L`` on the pattern (differentiable w.r.t. verts and t), in
        float64 (float32 on MPS) whatever verts' precision, with L's rows summing to zero there
        (``SparsityPattern.shifted_laplacian``: in float32 they do not, and ``t L`` lifts the
        rounding past M for big t); ``solve`` takes them for right-hand sides of any float
        dtype."""
        L, mass = self.operator_values(verts, kind)
        base = mass if kind == "full" else self.pattern.diagonal_values(mass)
        return self.pattern.shifted_laplacian(base, t, L)

    def solve_shifted(
        self, verts: Tensor, B: Tensor, t: float | Tensor, kind: str = "lumped"
    ) -> Tensor:
        """Solve ``(M + t L) X = B`` (t > 0), differentiable w.r.t. verts, t and B.

        The sparse Cholesky factorisation is cached and reused while verts and t are unchanged
        (many right-hand sides, the backward pass, repeated calls).

        Shapes: verts (V, m), B (V,) or (V, C) -> like B.
        """
        if isinstance(t, Tensor) and t.numel() != 1:
            raise ValueError(f"t must be a scalar, got shape {tuple(t.shape)}")
        value = check_real(t, "t")
        if not value > 0 or value == float("inf"):  # NaN fails the first test
            raise ValueError(
                f"t must be positive and finite (M + t L is then positive definite), got {value}"
            )
        values = self.shifted_values(verts, t, kind)  # float64; the solution in B's dtype
        return spd_solve(self.pattern, values, B, slot=f"shifted-{kind}")

    # ----------------------------------------------------------------------------- topology
    @functools.cached_property
    def boundary_faces(self) -> Tensor:
        """(F, n) sorted vertex indices of the (n-1)-faces that belong to exactly one simplex."""
        return boundary_facets(self.simplices)

    @functools.cached_property
    def boundary_vertices(self) -> Tensor:
        """(V,) bool mask of the vertices on the boundary."""
        mask = torch.zeros(self.num_verts, dtype=torch.bool, device=self.device)
        mask[self.boundary_faces.reshape(-1)] = True
        return mask
