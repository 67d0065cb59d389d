"""Reading meshes: surfaces through trimesh, volume and n-D meshes through meshio."""

from __future__ import annotations

import os
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor

_SURFACE_SUFFIXES = {".obj", ".off", ".ply", ".stl", ".glb", ".gltf"}
# meshio cell types that are simplices, by dimension n
_SIMPLEX_CELLS = {1: ("line",), 2: ("triangle",), 3: ("tetra",)}


def sample_mesh_path() -> Path:
    """The bundled sample surface: Keenan Crane's spot (genus 0, 2930 vertices once merged)."""
    return Path(str(resources.files("torchcotan") / "data" / "spot.obj"))


def load_mesh(
    path: str | os.PathLike[str], dtype: torch.dtype = torch.float64
) -> tuple[Tensor, Tensor]:
    """Read a simplicial mesh as ``(verts (V, m), simplices (S, n + 1) int64)``.

    OBJ/OFF/PLY/STL/GLB go through trimesh (vertex order kept; OBJ seams merged so that a closed
    surface stays closed); other formats (Medit ``.mesh``, Gmsh ``.msh``, ``.vtk``/``.vtu``, ...)
    go through meshio, taking the highest-dimensional simplices present.
    """
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"mesh file not found: {str(p)!r}")
    if p.suffix.lower() in _SURFACE_SUFFIXES:
        import trimesh

        # skip_materials and no force="mesh": textures are not needed, and copying them would
        # need Pillow; a multi-object scene is concatenated by hand for the same reason
        loaded: Any = trimesh.load(p, process=False, skip_materials=True)
        parts = list(loaded.geometry.values()) if isinstance(loaded, trimesh.Scene) else [loaded]
        if not parts:
            raise ValueError(f"{str(p)!r} holds an empty mesh (no geometry)")
        if p.suffix.lower() == ".obj":
            for part in parts:
                part.merge_vertices(merge_tex=True, merge_norm=True)
        offsets = np.cumsum([0] + [len(part.vertices) for part in parts])
        verts = np.concatenate([np.asarray(part.vertices, dtype=np.float64) for part in parts])
        simplices = np.concatenate(
            [
                np.asarray(part.faces, dtype=np.int64) + off
                for part, off in zip(parts, offsets, strict=False)
            ]
        )
    else:
        import meshio

        try:
            m = meshio.read(p)
        except meshio.ReadError as err:
            raise ValueError(f"cannot read {str(p)!r} as a mesh: {err}") from err
        found: np.ndarray | None = None
        for n in (3, 2, 1):
            blocks = [c.data for c in m.cells if c.type in _SIMPLEX_CELLS[n]]
            if blocks:
                found = np.concatenate(blocks).astype(np.int64)
                break
        if found is None:
            kinds = sorted({c.type for c in m.cells})
            raise ValueError(f"{str(p)!r} holds no simplex cells (found {kinds})")
        verts = np.asarray(m.points, dtype=np.float64)
        simplices = found
    if simplices.shape[0] == 0:
        raise ValueError(f"{str(p)!r} holds an empty mesh (no simplices)")
    return torch.from_numpy(verts).to(dtype), torch.from_numpy(np.ascontiguousarray(simplices))
