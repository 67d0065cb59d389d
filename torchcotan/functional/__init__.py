"""The public functions: per-simplex operators, spectra, signatures, smoothing, diffusion, losses.

Every function that takes ``(verts, simplices)`` also takes a ``SimplexMesh`` in place of
``simplices``, which reuses its connectivity.
"""

from .diffusion import diffuse, implicit_diffusion, spectral_diffusion
from .gradients import simplex_gradients
from .laplacian import (
    apply_laplacian,
    cotan_laplacian,
    cotan_laplacian_intrinsic,
    cotan_weights,
    cotan_weights_intrinsic,
    dirichlet_energy,
    mass_matrix,
    simplex_volumes,
    solve_shifted,
    squared_edge_lengths,
    uniform_laplacian,
)
from .precompute import compute_operators
from .regularizers import laplacian_smoothing_loss
from .robust import intrinsic_delaunay, intrinsic_mollification, robust_laplacian, tufted_cover
from .signatures import (
    default_energies,
    default_times,
    heat_kernel_signature,
    wave_kernel_signature,
)
from .smoothing import laplacian_smoothing
from .spectral import Eigenpairs, laplacian_eigs

__all__ = [
    "Eigenpairs",
    "apply_laplacian",
    "compute_operators",
    "cotan_laplacian",
    "cotan_laplacian_intrinsic",
    "cotan_weights",
    "cotan_weights_intrinsic",
    "default_energies",
    "default_times",
    "diffuse",
    "dirichlet_energy",
    "heat_kernel_signature",
    "implicit_diffusion",
    "intrinsic_delaunay",
    "intrinsic_mollification",
    "laplacian_eigs",
    "laplacian_smoothing",
    "laplacian_smoothing_loss",
    "mass_matrix",
    "robust_laplacian",
    "simplex_gradients",
    "simplex_volumes",
    "solve_shifted",
    "spectral_diffusion",
    "squared_edge_lengths",
    "tufted_cover",
    "uniform_laplacian",
    "wave_kernel_signature",
]
