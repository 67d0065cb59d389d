"""Sparse linear algebra on a pattern and values, never on a mesh: the ``SparsityPattern`` and
its products, one sparse Cholesky wrapper with differentiable solves, and the eigensolvers."""

from .block_eigs import NotConvergedError
from .cholesky import CholeskyFactor, NotPositiveDefiniteError, cached_factor, spd_solve
from .eigsh import generalized_eigsh
from .pattern import SparsityPattern

__all__ = [
    "CholeskyFactor",
    "NotConvergedError",
    "NotPositiveDefiniteError",
    "SparsityPattern",
    "cached_factor",
    "generalized_eigsh",
    "spd_solve",
]
