"""Packing meshes of different sizes into one block-diagonal mesh."""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import torch
from torch import Tensor

from ._checks import check_simplices
from .simplex_mesh import SimplexMesh


@dataclass(frozen=True, repr=False)
class PackedMeshes:
    """Several meshes as one: their operators are block diagonal in the packed vertex order.

    Attributes:
        verts: (sum V_i, m) all vertices, mesh after mesh.
        simplices: (sum S_i, n + 1) with each mesh's indices offset by its first vertex.
        vert_to_mesh: (sum V_i,) int64, the mesh of each vertex (a PyG-style ``batch`` vector).
        num_verts, num_simplices: per-mesh counts.
    """

    verts: Tensor
    simplices: Tensor
    vert_to_mesh: Tensor
    num_verts: tuple[int, ...]
    num_simplices: tuple[int, ...]

    def __repr__(self) -> str:
        return (
            f"PackedMeshes(meshes={len(self.num_verts)}, num_verts={sum(self.num_verts)}, "
            f"num_simplices={sum(self.num_simplices)}, n={self.simplices.shape[1] - 1}, "
            f"m={self.verts.shape[1]}, dtype={self.verts.dtype}, device={self.verts.device})"
        )

    @property
    def vert_offsets(self) -> Tensor:
        """(len + 1,) start of each mesh's vertices in the packed order."""
        counts = torch.tensor((0, *self.num_verts), device=self.verts.device)
        return counts.cumsum(0)

    def split(self, X: Tensor) -> list[Tensor]:
        """Split a packed per-vertex field (sum V_i, ...) back into one tensor per mesh."""
        if not isinstance(X, Tensor):
            raise TypeError(f"X must be a torch.Tensor, got {type(X).__name__}")
        if X.ndim == 0 or X.shape[0] != self.verts.shape[0]:
            raise ValueError(
                f"X must have {self.verts.shape[0]} rows (one per packed vertex), got {tuple(X.shape)}"
            )
        return list(torch.split(X, list(self.num_verts), dim=0))

    def mesh(self) -> SimplexMesh:
        """The connectivity of the packed mesh (block diagonal operators)."""
        return SimplexMesh(self.simplices, self.verts.shape[0])


def pack(meshes: Sequence[tuple[Tensor, Tensor]] | Iterable[tuple[Tensor, Tensor]]) -> PackedMeshes:
    """Pack ``[(verts_i (V_i, m), simplices_i (S_i, n + 1)), ...]`` into one mesh.

    All meshes must share the simplex dimension n, the ambient dimension m, dtype and device.
    ``cotan_laplacian(p.verts, p.simplices)`` is then the block-diagonal Laplacian of all meshes.
    """
    if not isinstance(meshes, Sequence):
        meshes = list(meshes)  # a generator or another iterable of pairs
    if len(meshes) == 0:
        raise ValueError("pack needs at least one (verts, simplices) pair, got an empty sequence")
    verts_list: list[Tensor] = []
    simp_list: list[Tensor] = []
    offset = 0
    for i, item in enumerate(meshes):
        if not (isinstance(item, (tuple, list)) and len(item) == 2):
            raise TypeError(
                f"meshes[{i}] must be a (verts, simplices) pair, got {type(item).__name__}"
            )
        v, s = item
        if not isinstance(v, Tensor) or not v.is_floating_point() or v.ndim != 2:
            raise ValueError(f"meshes[{i}] verts must be a floating (V, m) tensor")
        try:
            s = check_simplices(s, v.shape[0])
        except (TypeError, ValueError) as err:  # which mesh of the batch: said first
            raise type(err)(f"meshes[{i}]: {err}") from None
        if verts_list and (
            v.shape[1] != verts_list[0].shape[1] or s.shape[1] != simp_list[0].shape[1]
        ):
            raise ValueError(
                f"meshes[{i}] has m = {v.shape[1]}, n = {s.shape[1] - 1} but meshes[0] has "
                f"m = {verts_list[0].shape[1]}, n = {simp_list[0].shape[1] - 1}: all must match"
            )
        if verts_list and (v.dtype != verts_list[0].dtype or v.device != verts_list[0].device):
            raise ValueError(
                f"meshes[{i}] verts are {v.dtype} on {v.device} but meshes[0]'s are "
                f"{verts_list[0].dtype} on {verts_list[0].device}: all must match (convert "
                "them first, e.g. v.to(torch.float32))"
            )
        verts_list.append(v)
        simp_list.append(s.to(v.device) + offset)
        offset += v.shape[0]
    verts = torch.cat(verts_list)
    nv = tuple(v.shape[0] for v in verts_list)
    vert_to_mesh = torch.repeat_interleave(
        torch.arange(len(nv), device=verts.device), torch.tensor(nv, device=verts.device)
    )
    return PackedMeshes(
        verts, torch.cat(simp_list), vert_to_mesh, nv, tuple(s.shape[0] for s in simp_list)
    )
