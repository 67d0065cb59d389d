"""Laplacian regularizers for shape optimisation, with PyTorch3D's semantics on triangle meshes."""

from __future__ import annotations

from typing import TYPE_CHECKING

import torch
from torch import Tensor

if TYPE_CHECKING:
    from ..simplex_mesh import SimplexMesh

_METHODS = ("uniform", "cot", "cotcurv")


def laplacian_smoothing_loss(
    mesh: SimplexMesh,
    verts: Tensor,
    method: str = "uniform",
    grad_through_laplacian: bool = False,
    vert_to_mesh: Tensor | None = None,
) -> Tensor:
    """Mean over vertices of the norm of a Laplacian of the positions.

    Per vertex i, with w the cotan weights and L the (positive semidefinite) cotan Laplacian:
    ``"uniform"``: ``|mean_{j ~ i} x_j - x_i|``; ``"cot"``: ``|(L x)_i / L_ii|`` (the cotan-weighted
    neighbour average minus x_i); ``"cotcurv"``: ``|(L x)_i| / (2 sum_{s ∋ i} vol(s))``, the
    curvature form. On triangle meshes these are exactly PyTorch3D's
    ``mesh_laplacian_smoothing`` methods (whose ``cot_laplacian`` holds ``cot a + cot b = 2 w``).

    Args:
        mesh, verts: the connectivity and (V, m) positions, any simplex dimension.
        method: "uniform", "cot" or "cotcurv".
        grad_through_laplacian: False (PyTorch3D's choice, the default) treats the operator as a
            constant built from the current positions, so the gradient only pulls each vertex
            towards its weighted neighbourhood and cannot lower the loss by degrading the
            triangles; True also differentiates the cotan weights and areas (the full gradient of
            this loss, e.g. for analysis or when the operator should adapt).
        vert_to_mesh: (V,) mesh index per vertex for packed meshes: the mean is taken per mesh,
            then over meshes (PyTorch3D's batch reduction).

    Returns:
        A scalar loss.
    """
    if method not in _METHODS:
        raise ValueError(f"method must be one of {_METHODS}, got {method!r}")
    geometry = verts if grad_through_laplacian else verts.detach()
    return _loss(mesh, verts, geometry, method, vert_to_mesh)


def _loss(
    mesh: SimplexMesh, verts: Tensor, geometry: Tensor, method: str, vert_to_mesh: Tensor | None
) -> Tensor:
    """The loss of the positions ``verts`` with the operator built from ``geometry``."""
    lo, hi = mesh.edges[:, 0], mesh.edges[:, 1]
    V = mesh.num_verts
    if method == "uniform":
        ones = torch.ones(lo.shape[0], dtype=verts.dtype, device=verts.device)
        degree = verts.new_zeros(V).index_add(0, lo, ones).index_add(0, hi, ones)
        total = torch.zeros_like(verts).index_add(0, lo, verts[hi]).index_add(0, hi, verts[lo])
        safe = degree > 0
        mean = total / torch.where(safe, degree, 1.0)[:, None]
        residual = torch.where(safe[:, None], mean - verts, -verts)  # PyTorch3D: isolated -> -x
    else:
        Lx = mesh.apply_laplacian(geometry, verts)
        if method == "cot":
            w = mesh.cotan_weights(geometry)
            diag = verts.new_zeros(V).index_add(0, lo, w).index_add(0, hi, w)
            residual = -Lx / torch.where(diag > 0, diag, 1.0)[:, None]
        else:
            vol = mesh.simplex_volumes(geometry)
            around = verts.new_zeros(V).index_add(
                0, mesh.simplices.reshape(-1), vol.repeat_interleave(mesh.n + 1)
            )
            scale = torch.where(around > 0, 1.0 / (2.0 * torch.where(around > 0, around, 1.0)), 0.0)
            residual = -Lx * scale[:, None]
    per_vertex = residual.norm(dim=1)
    if vert_to_mesh is None:
        return per_vertex.mean()
    counts = torch.bincount(vert_to_mesh)
    per_mesh = torch.zeros(counts.shape[0], dtype=verts.dtype, device=verts.device).index_add(
        0, vert_to_mesh, per_vertex
    )
    return (per_mesh / counts.clamp_min(1)).mean()
