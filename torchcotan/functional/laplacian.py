"""The public per-simplex API: cotan weights, L, mass matrices, volumes, products, energies.

Each function builds a ``SimplexMesh`` (the connectivity) and evaluates it once; pass a
``SimplexMesh`` in place of ``simplices`` to reuse the connectivity across calls (or call its
methods). Shapes: ``verts`` (V, m) or (B, V, m) floating point; ``simplices`` (S, n + 1) integer,
1 <= n <= m. Outputs follow the dtype and device of ``verts``. Sign convention (``docs/MATH.md``):
L is positive semidefinite, ``L_ij = -w_ij`` (i != j), ``L_ii = sum_j w_ij``; libigl's
``cotmatrix`` is ``-L``.
"""

from __future__ import annotations

import torch
from torch import Tensor

from .._checks import check_mass_kind
from ..simplex_mesh import SimplexMesh
from ._mesh import as_mesh, given_mesh

Simplices = Tensor | SimplexMesh


def simplex_volumes(verts: Tensor, simplices: Simplices) -> Tensor:
    """n-volume of each simplex, ``sqrt(det G) / n!`` with ``G = E^T E``, E the edge vectors from
    vertex 0.

    The backward pass is the note's eq. (1), ``grad_{p_i} vol = sum_j w_ij (p_i - p_j)`` (a custom
    autograd Function, not autograd through a determinant); degenerate simplices give 0 and a zero
    gradient.

    Shape: verts (V, m) or (B, V, m), simplices (S, n + 1) -> (S,) or (B, S).
    """
    return as_mesh(verts, simplices).simplex_volumes(verts)


def squared_edge_lengths(verts: Tensor, simplices: Simplices) -> Tensor:
    """Squared length of every local edge of every simplex, in ``simplex_edge_order(n)``.

    Shape: verts (V, m) or (B, V, m), simplices (S, n + 1) -> (S, n(n+1)/2) or (B, S, n(n+1)/2).
    """
    return as_mesh(verts, simplices).squared_edge_lengths(verts)


def cotan_weights(verts: Tensor, simplices: Simplices) -> tuple[Tensor, Tensor]:
    """The cotan weight of every edge.

    ``w_ij = 1/(n(n-1)) sum_{s ∋ ij} vol(s_ij) cot(theta_ij)`` for n >= 2 (for triangles
    ``1/2 (cot alpha_ij + cot beta_ij)``; for tets ``1/6 sum l_kl cot theta_kl``) and
    ``w_ij = 1 / l_ij`` for n = 1. Computed in the P1 finite-element form
    ``w_ab = -vol * grad(lambda_a) . grad(lambda_b)`` summed over simplices (``docs/MATH.md``).

    Returns:
        edges: (E, 2) int64, unique, ``edges[:, 0] < edges[:, 1]``, sorted lexicographically.
        weights: (E,) or (B, E), the dtype and device of verts, differentiable w.r.t. verts.
    """
    mesh = as_mesh(verts, simplices)
    return mesh.edges, mesh.cotan_weights(verts)


def cotan_laplacian(verts: Tensor, simplices: Simplices, num_verts: int | None = None) -> Tensor:
    """Cotan stiffness matrix L of an n-simplicial mesh (positive semidefinite).

    ``L_ij = -w_ij`` on each edge ij, ``L_ii = sum_j w_ij`` (see ``cotan_weights``); the full L
    is the zero-Neumann Laplacian, and removing boundary rows and columns gives zero-Dirichlet.
    libigl's ``cotmatrix`` is ``-L``; scikit-fem's P1 Laplace stiffness equals L.

    Args:
        verts: (V, m) or (B, V, m) vertex positions, floating point.
        simplices: (S, n + 1) vertex indices, integer, 1 <= n <= m (or a ``SimplexMesh``).
        num_verts: V when it differs from ``verts.shape[-2]`` (must then match it).

    Returns:
        Coalesced sparse COO tensor (V, V) or (B, V, V) with the dtype and device of verts,
        differentiable w.r.t. verts. Use ``apply_laplacian`` for products: ``torch.sparse.mm``
        builds a dense V x V gradient for L's values.
    """
    return as_mesh(verts, simplices, num_verts).cotan_laplacian(verts)


def mass_matrix(
    verts: Tensor, simplices: Simplices, kind: str = "lumped", num_verts: int | None = None
) -> Tensor:
    """Mass matrix, sparse COO (V, V) or (B, V, V), differentiable w.r.t. verts.

    ``kind="lumped"``: diagonal, ``M_ii = 1/(n+1) sum_{s ∋ i} vol(s)``. ``kind="full"``: the
    consistent P1 mass, ``M_ab = vol(s) (1 + delta_ab) / ((n+1)(n+2))`` summed over simplices.
    ``kind="voronoi"`` (triangle meshes only; n >= 3 raises): diagonal, Meyer et al.'s mixed
    Voronoi areas (libigl's and gpytoolbox's default).
    """
    check_mass_kind(kind)
    return as_mesh(verts, simplices, num_verts).mass_matrix(verts, kind=kind)


def _intrinsic_mesh(simplices: Simplices, num_verts: int | None) -> SimplexMesh:
    if isinstance(simplices, SimplexMesh):
        return given_mesh(simplices, num_verts)
    return SimplexMesh(simplices, num_verts)


def cotan_weights_intrinsic(sq_lengths: Tensor, simplices: Simplices) -> tuple[Tensor, Tensor]:
    """Cotan edge weights from squared edge lengths alone (the intrinsic setting).

    Args:
        sq_lengths: (S, P) or (B, S, P), P = n(n+1)/2, per simplex in ``simplex_edge_order(n)``;
            must satisfy the triangle (Cayley-Menger) inequalities.
        simplices: (S, n + 1) integer (or a ``SimplexMesh``).

    Returns:
        edges (E, 2) and weights (E,) or (B, E), identical to ``cotan_weights`` on an embedding
        with these lengths; differentiable w.r.t. sq_lengths.
    """
    mesh = _intrinsic_mesh(simplices, None)
    return mesh.edges, mesh.cotan_weights_intrinsic(sq_lengths)


def cotan_laplacian_intrinsic(
    sq_lengths: Tensor, simplices: Simplices, num_verts: int | None = None
) -> Tensor:
    """L (positive semidefinite) from squared edge lengths (S, P) or (B, S, P) alone."""
    return _intrinsic_mesh(simplices, num_verts).cotan_laplacian_intrinsic(sq_lengths)


def apply_laplacian(verts: Tensor, simplices: Simplices, X: Tensor) -> Tensor:
    """``L @ X`` for a per-vertex field X (V, C) or (B, V, C), differentiable w.r.t. verts and X.

    Never forms a dense V x V tensor, forward or backward (memory O(E C)).
    """
    return as_mesh(verts, simplices).apply_laplacian(verts, X)


def dirichlet_energy(verts: Tensor, simplices: Simplices, X: Tensor) -> Tensor:
    """``1/2 tr(X^T L X) = 1/2 sum_ij w_ij |x_i - x_j|^2``: a scalar, or (B,) for batches.

    Differentiable w.r.t. verts and X, with no dense V x V tensor.
    """
    return as_mesh(verts, simplices).dirichlet_energy(verts, X)


def solve_shifted(
    verts: Tensor, simplices: Simplices, B: Tensor, t: float | Tensor, kind: str = "lumped"
) -> Tensor:
    """Solve ``(M + t L) X = B`` by sparse Cholesky, differentiable w.r.t. verts, t and B.

    ``kind`` picks the mass matrix ("lumped" or "full"). For repeated solves pass a
    ``SimplexMesh``: its factorisation is cached and reused while verts and t are unchanged.
    Shapes: verts (V, m), B (V,) or (V, C) -> like B.
    """
    return as_mesh(verts, simplices).solve_shifted(verts, B, t, kind)


def uniform_laplacian(simplices: Simplices, num_verts: int | None = None) -> Tensor:
    """The graph (umbrella) Laplacian of the mesh's edges: ``L_ij = -1`` on every edge,
    ``L_ii`` the vertex degree (positive semidefinite, like the cotan L; float64).

    Args:
        simplices: (S, n + 1) (or a ``SimplexMesh``); num_verts: V (default max index + 1).

    Returns:
        Coalesced sparse COO (V, V).
    """
    mesh = _intrinsic_mesh(simplices, num_verts)
    ones = torch.ones((1, mesh.num_edges), dtype=torch.float64, device=mesh.device)
    return mesh.pattern.sparse(mesh.pattern.laplacian_values(ones)[0])
