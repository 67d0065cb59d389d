"""Laplacian regularizers for shape optimisation, with PyTorch3D's semantics on triangle meshes."""

from __future__ import annotations

import torch
from torch import Tensor

from .._checks import check_int, widest_float
from ..simplex_mesh import SimplexMesh
from ._mesh import as_mesh

_METHODS = ("uniform", "cot", "cotcurv")


def laplacian_smoothing_loss(
    verts: Tensor,
    simplices: Tensor | SimplexMesh,
    method: str = "uniform",
    grad_through_laplacian: bool = False,
    vert_to_mesh: Tensor | None = None,
    num_meshes: int | None = None,
) -> Tensor:
    """Mean over vertices of the norm of a Laplacian of the positions (PyTorch3D's
    ``mesh_laplacian_smoothing``), for any simplex dimension.

    Per vertex i, with w the cotan weights and L the (positive semidefinite) cotan Laplacian:
    ``"uniform"``: ``|mean_{j ~ i} x_j - x_i|``; ``"cot"``: ``|(L x)_i / L_ii|`` (the cotan-weighted
    neighbour average minus x_i); ``"cotcurv"``: ``|(L x)_i| / (2 sum_{s ∋ i} vol(s))``, the
    curvature form. A vertex without neighbours counts ``|x_i|`` in "uniform" and "cot" and 0 in
    "cotcurv", as in PyTorch3D. On triangle meshes these are exactly PyTorch3D's methods (whose
    ``cot_laplacian`` holds ``cot a + cot b = 2 w``).

    Args:
        verts: (V, m) positions; simplices: (S, n + 1), any n (or a ``SimplexMesh``).
        method: "uniform", "cot" or "cotcurv".
        grad_through_laplacian: False (PyTorch3D's choice, the default) treats the operator as a
            constant built from the current positions, so the gradient only pulls each vertex
            towards its weighted neighbourhood and cannot lower the loss by degrading the
            triangles; True also differentiates the cotan weights and areas (the full gradient of
            this loss, e.g. for analysis or when the operator should adapt).
        vert_to_mesh: (V,) mesh index per vertex for packed meshes (``PackedMeshes.vert_to_mesh``):
            the mean is taken per mesh, then over meshes (PyTorch3D's batch reduction), an empty
            mesh counting 0.
        num_meshes: the number of packed meshes, default ``vert_to_mesh.max() + 1``; give it when
            trailing meshes are empty (they have no vertex to say so).

    Returns:
        A scalar loss; 0 for a mesh (or batch) without vertices. Sums are accumulated in float64.
    """
    if method not in _METHODS:
        raise ValueError(f"method must be one of {_METHODS}, got {method!r}")
    mesh = as_mesh(verts, simplices)
    if verts.ndim != 2:
        raise ValueError(f"verts must have shape (V, m), got {tuple(verts.shape)}")
    geometry = verts if grad_through_laplacian else verts.detach()
    per_vertex = _residual(mesh, verts, geometry, method).norm(dim=1)
    return _mean_per_mesh(per_vertex, vert_to_mesh, num_meshes)


def _residual(mesh: SimplexMesh, verts: Tensor, geometry: Tensor, method: str) -> Tensor:
    """(V, m) residual of the positions ``verts`` with the operator built from ``geometry``."""
    lo, hi = mesh.edges[:, 0], mesh.edges[:, 1]
    V = mesh.num_verts
    if method == "uniform":
        ones = torch.ones(lo.shape[0], dtype=verts.dtype, device=verts.device)
        degree = verts.new_zeros(V).index_add(0, lo, ones).index_add(0, hi, ones)
        total = torch.zeros_like(verts).index_add(0, lo, verts[hi]).index_add(0, hi, verts[lo])
        safe = degree > 0
        mean = total / torch.where(safe, degree, 1.0)[:, None]
        return torch.where(safe[:, None], mean - verts, -verts)  # PyTorch3D: isolated -> -x
    Lx = mesh.apply_laplacian(geometry, verts)
    if method == "cot":
        w = mesh.cotan_weights(geometry)
        diag = verts.new_zeros(V).index_add(0, lo, w).index_add(0, hi, w)
        safe = diag > 0
        # PyTorch3D: (W x) / sum(W) - x, and -x where the row of W sums to 0
        return torch.where(safe[:, None], -Lx / torch.where(safe, diag, 1.0)[:, None], -verts)
    vol = mesh.simplex_volumes(geometry)
    around = verts.new_zeros(V).index_add(
        0, mesh.simplices.reshape(-1), vol.repeat_interleave(mesh.n + 1)
    )
    scale = torch.where(around > 0, 1.0 / (2.0 * torch.where(around > 0, around, 1.0)), 0.0)
    return -Lx * scale[:, None]


def _mean_per_mesh(
    per_vertex: Tensor, vert_to_mesh: Tensor | None, num_meshes: int | None
) -> Tensor:
    acc = per_vertex.to(widest_float(per_vertex.device))
    if num_meshes is not None:
        num_meshes = check_int(num_meshes, "num_meshes")
        if vert_to_mesh is None:
            raise ValueError("num_meshes needs vert_to_mesh (the mesh of every vertex)")
    if vert_to_mesh is None:
        if acc.numel() == 0:
            return per_vertex.sum()  # 0, and differentiable
        return acc.mean().to(per_vertex.dtype)
    if not isinstance(vert_to_mesh, Tensor):
        raise TypeError(
            f"vert_to_mesh must be an integer tensor (V,), got {type(vert_to_mesh).__name__}"
        )
    if vert_to_mesh.shape != per_vertex.shape:
        raise ValueError(
            f"vert_to_mesh must have shape ({per_vertex.shape[0]},), got {tuple(vert_to_mesh.shape)}"
        )
    if vert_to_mesh.is_floating_point() or vert_to_mesh.dtype == torch.bool:
        raise TypeError(f"vert_to_mesh must hold integer mesh indices, got {vert_to_mesh.dtype}")
    if vert_to_mesh.numel() and int(vert_to_mesh.min()) < 0:
        raise ValueError(f"vert_to_mesh must be >= 0, got {int(vert_to_mesh.min())}")
    present = int(vert_to_mesh.max()) + 1 if vert_to_mesh.numel() else 0
    count = present if num_meshes is None else num_meshes
    if count < present:
        raise ValueError(
            f"num_meshes is {num_meshes} but vert_to_mesh refers to mesh {present - 1}"
        )
    if count == 0:
        return per_vertex.sum()
    sizes = torch.bincount(vert_to_mesh, minlength=count).to(acc.dtype)
    sums = acc.new_zeros(count).index_add(0, vert_to_mesh, acc)
    means = torch.where(sizes > 0, sums / sizes.clamp_min(1), 0.0)
    return means.mean().to(per_vertex.dtype)
