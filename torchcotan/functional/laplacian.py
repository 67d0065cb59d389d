"""The public functional API: cotan weights, L, mass matrices, volumes, energies.

Each function builds a ``SimplexMesh`` (the connectivity) and evaluates it once; for repeated
evaluation with fixed connectivity build the ``SimplexMesh`` yourself and call its methods.
Shapes: ``verts`` (V, m) or (B, V, m) floating point; ``simplices`` (S, n + 1) integer, 1 <= n <= m.
Outputs follow the dtype and device of ``verts``. Sign convention: L is positive semidefinite,
``L_ij = -w_ij`` (i != j), ``L_ii = sum_j w_ij``; libigl's ``cotmatrix`` is ``-L``.
"""

from __future__ import annotations

from typing import Any

from torch import Tensor

from .._checks import _describe, check_mass_kind
from ..simplex_mesh import SimplexMesh
from . import regularizers
from .spectral import Eigenpairs


def _mesh(verts: Any, simplices: Any, num_verts: int | None, name: str = "verts") -> SimplexMesh:
    if not isinstance(verts, Tensor):
        raise TypeError(f"{name} must be a torch.Tensor, got {_describe(verts)}")
    if verts.ndim not in (2, 3):
        raise ValueError(f"{name} must have shape (V, m) or (B, V, m), got {tuple(verts.shape)}")
    if isinstance(simplices, Tensor) and simplices.device != verts.device:
        simplices = simplices.to(verts.device)
    return SimplexMesh(simplices, verts.shape[-2] if num_verts is None else num_verts)


def simplex_volumes(verts: Tensor, simplices: Tensor) -> Tensor:
    """n-volume of each simplex, ``sqrt(det G) / n!`` with ``G = E^T E``, E the edge vectors from
    vertex 0.

    The backward pass is the note's eq. (1), ``grad_{p_i} vol = sum_j w_ij (p_i - p_j)`` (a custom
    autograd Function, not autograd through a determinant); degenerate simplices give 0 and a zero
    gradient.

    Shape: verts (V, m) or (B, V, m), simplices (S, n + 1) -> (S,) or (B, S).
    """
    return _mesh(verts, simplices, None).simplex_volumes(verts)


def squared_edge_lengths(verts: Tensor, simplices: Tensor) -> Tensor:
    """Squared length of every local edge of every simplex, in ``simplex_edge_order(n)``.

    Shape: verts (V, m) or (B, V, m), simplices (S, n + 1) -> (S, n(n+1)/2) or (B, S, n(n+1)/2).
    """
    return _mesh(verts, simplices, None).squared_edge_lengths(verts)


def cotan_weights(verts: Tensor, simplices: Tensor) -> tuple[Tensor, Tensor]:
    """The cotan weight of every edge.

    ``w_ij = 1/(n(n-1)) sum_{s ∋ ij} vol(s_ij) cot(theta_ij)`` for n >= 2 (for triangles
    ``1/2 (cot alpha_ij + cot beta_ij)``; for tets ``1/6 sum l_kl cot theta_kl``) and
    ``w_ij = 1 / l_ij`` for n = 1. Computed in the P1 finite-element form
    ``w_ab = -vol * grad(lambda_a) . grad(lambda_b)`` summed over simplices (MATH.md).

    Returns:
        edges: (E, 2) int64, unique, ``edges[:, 0] < edges[:, 1]``, sorted lexicographically.
        weights: (E,) or (B, E), the dtype and device of verts, differentiable w.r.t. verts.
    """
    mesh = _mesh(verts, simplices, None)
    return mesh.edges, mesh.cotan_weights(verts)


def cotan_laplacian(verts: Tensor, simplices: Tensor, num_verts: int | None = None) -> Tensor:
    """Cotan stiffness matrix L of an n-simplicial mesh (positive semidefinite).

    ``L_ij = -w_ij`` on each edge ij, ``L_ii = sum_j w_ij`` (see ``cotan_weights``); the full L
    is the zero-Neumann Laplacian, and removing boundary rows and columns gives zero-Dirichlet.
    libigl's ``cotmatrix`` is ``-L``; scikit-fem's P1 Laplace stiffness equals L.

    Args:
        verts: (V, m) or (B, V, m) vertex positions, floating point.
        simplices: (S, n + 1) vertex indices, integer, 1 <= n <= m.
        num_verts: V when it differs from ``verts.shape[-2]`` (must then match it).

    Returns:
        Coalesced sparse COO tensor (V, V) or (B, V, V) with the dtype and device of verts,
        differentiable w.r.t. verts. Use ``apply_laplacian`` for products: ``torch.sparse.mm``
        builds a dense V x V gradient for L's values.
    """
    return _mesh(verts, simplices, num_verts).cotan_laplacian(verts)


def mass_matrix(
    verts: Tensor, simplices: Tensor, kind: str = "lumped", num_verts: int | None = None
) -> Tensor:
    """Mass matrix, sparse COO (V, V) or (B, V, V), differentiable w.r.t. verts.

    ``kind="lumped"``: diagonal, ``M_ii = 1/(n+1) sum_{s ∋ i} vol(s)``. ``kind="full"``: the
    consistent P1 mass, ``M_ab = vol(s) (1 + delta_ab) / ((n+1)(n+2))`` summed over simplices.
    """
    check_mass_kind(kind)
    return _mesh(verts, simplices, num_verts).mass_matrix(verts, kind=kind)


def cotan_weights_intrinsic(sq_lengths: Tensor, simplices: Tensor) -> tuple[Tensor, Tensor]:
    """Cotan edge weights from squared edge lengths alone (the intrinsic setting).

    Args:
        sq_lengths: (S, P) or (B, S, P), P = n(n+1)/2, per simplex in ``simplex_edge_order(n)``;
            must satisfy the triangle (Cayley-Menger) inequalities.
        simplices: (S, n + 1) integer.

    Returns:
        edges (E, 2) and weights (E,) or (B, E), identical to ``cotan_weights`` on an embedding
        with these lengths; differentiable w.r.t. sq_lengths.
    """
    mesh = SimplexMesh(simplices)
    return mesh.edges, mesh.cotan_weights_intrinsic(sq_lengths)


def cotan_laplacian_intrinsic(
    sq_lengths: Tensor, simplices: Tensor, num_verts: int | None = None
) -> Tensor:
    """L (positive semidefinite) from squared edge lengths (S, P) or (B, S, P) alone."""
    return SimplexMesh(simplices, num_verts).cotan_laplacian_intrinsic(sq_lengths)


def apply_laplacian(verts: Tensor, simplices: Tensor, X: Tensor) -> Tensor:
    """``L @ X`` for a per-vertex field X (V, C) or (B, V, C), differentiable w.r.t. verts and X.

    Never forms a dense V x V tensor, forward or backward (memory O(E C)).
    """
    return _mesh(verts, simplices, None).apply_laplacian(verts, X)


def dirichlet_energy(verts: Tensor, simplices: Tensor, X: Tensor) -> Tensor:
    """``1/2 tr(X^T L X) = 1/2 sum_ij w_ij |x_i - x_j|^2``: a scalar, or (B,) for batches.

    Differentiable w.r.t. verts and X, with no dense V x V tensor.
    """
    return _mesh(verts, simplices, None).dirichlet_energy(verts, X)


def solve_shifted(
    verts: Tensor, simplices: Tensor, B: Tensor, t: float | Tensor, kind: str = "lumped"
) -> Tensor:
    """Solve ``(M + t L) X = B`` by sparse Cholesky, differentiable w.r.t. verts, t and B.

    ``kind`` picks the mass matrix ("lumped" or "full"). For repeated solves build a
    ``SimplexMesh`` once: its factorisation is cached and reused while verts and t are unchanged.
    Shapes: verts (V, m), B (V,) or (V, C) -> like B.
    """
    return _mesh(verts, simplices, None).solve_shifted(verts, B, t, kind)


def laplacian_smoothing(
    verts: Tensor, simplices: Tensor, method: str = "implicit", **options: Any
) -> Tensor:
    """Laplacian smoothing of the positions (or of a field ``X=...``) on any simplicial mesh.

    ``method``: "explicit" (``x <- x - step M^{-1} L x``), "implicit" (``(M + step L) x' = M x``,
    mean-curvature flow) or "taubin" (lambda/mu steps on ``D^{-1} L``). Options: ``step``
    (scale-aware default), ``iterations``, ``taubin_mu``, ``rebuild``, ``pinned`` (mask, indices
    or "boundary"), ``X``. Differentiable w.r.t. verts, X and a tensor step.
    Shapes: verts (V, m) -> (V, m) (or X's shape).
    """
    return _mesh(verts, simplices, None).laplacian_smoothing(verts, method, **options)


def laplacian_eigs(
    verts: Tensor, simplices: Tensor, k: int, kind: str = "lumped", degenerate_gap: float = 1e-9
) -> Eigenpairs:
    """The k smallest eigenpairs of the generalized problem ``L phi = lambda M phi``.

    Shift-invert around a small negative shift with one sparse Cholesky factorisation: a block
    Krylov-Schur solver (8 right-hand sides per solve, BLAS-3 orthogonalisation, the components'
    indicators given as the null space), ARPACK as its fallback; a dense solver for small meshes
    or k close to V. Disconnected
    meshes give one zero eigenvalue per component; vertices with zero mass (unreferenced) are
    left out and get zero in every eigenvector.

    Gradients w.r.t. verts: exact for the eigenvalues (``dlambda = phi^T (dL - lambda dM) phi``);
    for the eigenvectors, first-order perturbation theory inside the computed subspace (the
    components along eigenvectors beyond k are neglected, HodgeNet-style; pairs closer than
    ``degenerate_gap`` times the largest diagonal entry of L are treated as degenerate and skipped).

    Args:
        verts: (V, m); simplices: (S, n + 1); k: number of eigenpairs, 1 <= k <= V.
        kind: mass matrix, "lumped" (default) or "full".

    Returns:
        ``Eigenpairs(evals (k,) ascending, evecs (V, k))`` with ``evecs.T @ M @ evecs = I``.
    """
    return _mesh(verts, simplices, None).laplacian_eigs(verts, k, kind, degenerate_gap)


def laplacian_smoothing_loss(
    verts: Tensor,
    simplices: Tensor,
    method: str = "uniform",
    grad_through_laplacian: bool = False,
    vert_to_mesh: Tensor | None = None,
) -> Tensor:
    """PyTorch3D-style Laplacian smoothing loss ("uniform", "cot", "cotcurv") for any n.

    See ``torchcotan.functional.regularizers.laplacian_smoothing_loss`` for the definitions;
    ``grad_through_laplacian=False`` (default, as PyTorch3D) keeps the operator constant.
    """
    mesh = _mesh(verts, simplices, None)
    return regularizers.laplacian_smoothing_loss(
        mesh, verts, method, grad_through_laplacian, vert_to_mesh
    )
