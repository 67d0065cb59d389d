"""Pure functions on tensors: cotan weights, Laplacians, mass matrices, volumes, energies."""

from .edges import simplex_edge_order
from .laplacian import (
    apply_laplacian,
    cotan_laplacian,
    cotan_laplacian_intrinsic,
    cotan_weights,
    cotan_weights_intrinsic,
    dirichlet_energy,
    laplacian_eigs,
    laplacian_smoothing,
    laplacian_smoothing_loss,
    mass_matrix,
    simplex_volumes,
    solve_shifted,
    squared_edge_lengths,
)
from .spectral import Eigenpairs, heat_kernel_signature, wave_kernel_signature

__all__ = [
    "Eigenpairs",
    "apply_laplacian",
    "cotan_laplacian",
    "cotan_laplacian_intrinsic",
    "cotan_weights",
    "cotan_weights_intrinsic",
    "dirichlet_energy",
    "heat_kernel_signature",
    "laplacian_eigs",
    "laplacian_smoothing",
    "laplacian_smoothing_loss",
    "mass_matrix",
    "simplex_edge_order",
    "simplex_volumes",
    "solve_shifted",
    "squared_edge_lengths",
    "wave_kernel_signature",
]
