"""The one entry point from ``(verts, simplices)`` arguments to a ``SimplexMesh``."""

from __future__ import annotations

from typing import Any

from torch import Tensor

from .._checks import _describe, check_not_meta
from ..simplex_mesh import SimplexMesh


def as_mesh(
    verts: Any, simplices: Any, num_verts: int | None = None, name: str = "verts"
) -> SimplexMesh:
    """``simplices`` itself if it is a ``SimplexMesh``, else the connectivity built from it.

    verts must be a (V, m) or (B, V, m) tensor; simplices on another device are moved to verts'.
    """
    if not isinstance(verts, Tensor):
        raise TypeError(f"{name} must be a torch.Tensor, got {_describe(verts)}")
    if verts.ndim not in (2, 3):
        raise ValueError(f"{name} must have shape (V, m) or (B, V, m), got {tuple(verts.shape)}")
    check_not_meta(verts, name)
    if isinstance(simplices, SimplexMesh):
        return given_mesh(simplices, num_verts)
    if isinstance(simplices, Tensor) and simplices.device != verts.device:
        simplices = simplices.to(verts.device)
    return SimplexMesh(simplices, verts.shape[-2] if num_verts is None else num_verts)


def given_mesh(mesh: SimplexMesh, num_verts: int | None) -> SimplexMesh:
    """A ``SimplexMesh`` passed as ``simplices``, which a ``num_verts`` beside it must agree with."""
    if num_verts is not None and num_verts != mesh.num_verts:
        raise ValueError(
            f"num_verts is {num_verts} but the SimplexMesh has {mesh.num_verts} vertices"
        )
    return mesh
