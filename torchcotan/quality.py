"""Mesh statistics for ``torchcotan info``: counts, boundary, components, volume and quality."""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import Tensor

from ._checks import check_simplices, check_verts
from .functional.gradients import _barycentric
from .functional.robust import robust_triangulation, unmargined_simplices
from .simplex_mesh import SimplexMesh
from .topology import repeats_a_vertex, simplex_facets, vertex_components

SLIVER_DEGREES = 5.0  # simplices whose smallest dihedral angle is below this count as slivers


@dataclass(frozen=True)
class MeshReport:
    """What ``mesh_report`` measured. Angles in degrees; volumes in the mesh's units^n.

    ``min_dihedral`` / ``max_dihedral`` are the extreme angles between two facets of a simplex
    (for triangles: the corner angles; undefined, NaN, for curves), over non-degenerate simplices.
    ``nonmanifold_faces`` counts (n-1)-faces shared by more than two simplices.
    ``degenerate`` counts simplices at rounding-level relative volume (zero weight and mass in
    torchcotan); ``slivers`` those with a dihedral angle below ``SLIVER_DEGREES``.
    What the robust operators repair: ``unmargined`` simplices lack the margin of
    ``intrinsic_mollification`` (factor 1e-5) and are mollified; ``robust_flips`` edges of the
    tufted cover are flipped to make it intrinsically Delaunay (triangles; 0 for other n).
    """

    n: int
    ambient_dim: int
    num_verts: int
    num_edges: int
    num_simplices: int
    boundary_faces: int
    nonmanifold_faces: int
    boundary_verts: int
    components: int
    unreferenced_verts: int
    total_volume: float
    min_volume: float
    degenerate: int
    slivers: int
    min_dihedral: float
    max_dihedral: float
    negative_weights: int
    min_weight: float
    max_weight: float
    unmargined: int = 0
    robust_flips: int = 0


def dihedral_angles(verts: Tensor, simplices: Tensor) -> Tensor:
    """(S, n(n+1)/2) angles in radians between each pair of facets of each simplex (n >= 2).

    With ``P_ab = grad(lambda_a) . grad(lambda_b)`` (barycentric gradients), the interior
    dihedral angle at the face opposite vertices a and b is ``arccos(-P_ab / sqrt(P_aa P_bb))``
    (pairs in ``torch.triu_indices`` order: (0, 1), (0, 2), ..). Degenerate simplices (the
    kernels' rule: zero volume, a repeated vertex included) get angles 0, the worst value;
    ``mesh_report`` leaves them out.
    """
    if not isinstance(verts, Tensor):
        raise TypeError(f"verts must be a torch.Tensor, got {type(verts).__name__}")
    if verts.ndim != 2:
        raise ValueError(f"verts must have shape (V, m), got {tuple(verts.shape)}")
    simplices = check_simplices(simplices, verts.shape[0])
    n = simplices.shape[1] - 1
    if n < 2:
        raise ValueError(f"dihedral angles need simplices of dimension n >= 2, got n = {n}")
    v, _ = check_verts(verts, verts.shape[0], n)
    # the kernels' barycentric gradients (modified Gram-Schmidt: accurate on thin simplices,
    # where an inverse of the Gram matrix loses its small eigenvalue), zero on degenerate ones
    mesh = SimplexMesh(simplices, verts.shape[0])
    g = _barycentric(v.double(), mesh)[0]  # (S, n + 1, m)
    norm = g.norm(dim=2, keepdim=True)
    u = g / norm.clamp_min(1e-300)
    a, b = torch.triu_indices(n + 1, n + 1, 1)
    cos = -(u[:, a] * u[:, b]).sum(-1)
    angles = torch.arccos(cos.clamp(-1.0, 1.0))
    degenerate = (norm[:, :, 0] == 0).any(1)
    return torch.where(degenerate[:, None], 0.0, angles)


def mesh_report(verts: Tensor, simplices: Tensor, mesh: SimplexMesh | None = None) -> MeshReport:
    """Counts, boundary, connected components, volume and quality of a simplicial mesh.

    Shape: verts (V, m) (one mesh), simplices (S, n + 1); ``mesh``, if given, is
    ``SimplexMesh(simplices, V)`` built beforehand (its simplices must be these)."""
    if not isinstance(verts, Tensor):
        raise TypeError(f"verts must be a torch.Tensor (V, m), got {type(verts).__name__}")
    if verts.ndim != 2:
        raise ValueError(f"verts must be one mesh's positions (V, m), got {tuple(verts.shape)}")
    if mesh is not None and not isinstance(mesh, SimplexMesh):
        raise TypeError(f"mesh must be a SimplexMesh or None, got {type(mesh).__name__}")
    if mesh is None:
        mesh = SimplexMesh(simplices, verts.shape[0])
    elif not isinstance(simplices, Tensor) or not torch.equal(
        simplices.to(device=mesh.simplices.device, dtype=torch.int64), mesh.simplices
    ):
        raise ValueError(
            "mesh must be SimplexMesh(simplices, V) of the simplices given: got a mesh of "
            f"{mesh.num_simplices} simplices for simplices of shape "
            f"{tuple(simplices.shape) if isinstance(simplices, Tensor) else type(simplices).__name__}"
        )
    with torch.no_grad():
        vol = mesh.simplex_volumes(verts).double()
        w = mesh.cotan_weights(verts).double()
    V = mesh.num_verts
    components, _ = vertex_components(mesh.simplices, V)
    referenced = torch.zeros(V, dtype=torch.bool)
    referenced[mesh.simplices.reshape(-1).cpu()] = True
    proper = mesh.simplices[~repeats_a_vertex(mesh.simplices)]  # a repeated vertex: no facets
    shared = simplex_facets(proper).counts
    good = vol > 0
    lo = hi = math.nan
    slivers = 0
    if mesh.n >= 2 and bool(good.any()):
        angles = torch.rad2deg(dihedral_angles(verts.cpu(), mesh.simplices.cpu()[good.cpu()]))
        lo, hi = float(angles.min()), float(angles.max())
        slivers = int((angles.min(1).values < SLIVER_DEGREES).sum())
    return MeshReport(
        n=mesh.n,
        ambient_dim=int(verts.shape[1]),
        num_verts=V,
        num_edges=mesh.num_edges,
        num_simplices=mesh.num_simplices,
        boundary_faces=int(mesh.boundary_faces.shape[0]),
        nonmanifold_faces=int((shared > 2).sum()),
        boundary_verts=int(mesh.boundary_vertices.sum()),
        components=components,
        unreferenced_verts=int((~referenced).sum()),
        total_volume=float(vol.sum()),
        min_volume=float(vol.min()) if vol.numel() else math.nan,
        degenerate=int((~good).sum()),
        slivers=slivers,
        min_dihedral=lo,
        max_dihedral=hi,
        negative_weights=int((w < 0).sum()),
        unmargined=int(unmargined_simplices(mesh.squared_edge_lengths(verts), mesh).sum()),
        robust_flips=robust_triangulation(verts, mesh.simplices).flips if mesh.n == 2 else 0,
        min_weight=float(w.min()) if w.numel() else math.nan,
        max_weight=float(w.max()) if w.numel() else math.nan,
    )
