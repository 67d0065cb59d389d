"""torchcotan: the n-dimensional cotangent Laplacian for PyTorch.

L is positive semidefinite (``L_ij = -w_ij``, ``L_ii = sum_j w_ij``); libigl's ``cotmatrix`` is -L.
Conventions and formulas: ``docs/MATH.md``.
"""

from . import nn
from ._backend import get_backend, use_backend
from .functional import (
    Eigenpairs,
    apply_laplacian,
    compute_operators,
    cotan_laplacian,
    cotan_laplacian_intrinsic,
    cotan_weights,
    cotan_weights_intrinsic,
    dirichlet_energy,
    heat_kernel_signature,
    intrinsic_delaunay,
    intrinsic_mollification,
    laplacian_eigs,
    laplacian_smoothing,
    laplacian_smoothing_loss,
    mass_matrix,
    robust_laplacian,
    simplex_gradients,
    simplex_volumes,
    solve_shifted,
    squared_edge_lengths,
    tufted_cover,
    uniform_laplacian,
    wave_kernel_signature,
)
from .kernels.edges import simplex_edge_order
from .operators import Operators, PackedOperators, pack_operators
from .packing import PackedMeshes, pack
from .simplex_mesh import SimplexMesh

__version__ = "0.2.0"

__all__ = [
    "Eigenpairs",
    "Operators",
    "PackedMeshes",
    "PackedOperators",
    "SimplexMesh",
    "__version__",
    "apply_laplacian",
    "compute_operators",
    "cotan_laplacian",
    "cotan_laplacian_intrinsic",
    "cotan_weights",
    "cotan_weights_intrinsic",
    "dirichlet_energy",
    "get_backend",
    "heat_kernel_signature",
    "intrinsic_delaunay",
    "intrinsic_mollification",
    "laplacian_eigs",
    "laplacian_smoothing",
    "laplacian_smoothing_loss",
    "mass_matrix",
    "nn",
    "pack",
    "pack_operators",
    "robust_laplacian",
    "simplex_edge_order",
    "simplex_gradients",
    "simplex_volumes",
    "solve_shifted",
    "squared_edge_lengths",
    "tufted_cover",
    "uniform_laplacian",
    "use_backend",
    "wave_kernel_signature",
]
