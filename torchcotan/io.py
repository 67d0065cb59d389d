"""Mesh files: surfaces through trimesh, volume and n-D meshes through meshio; ``save_mesh``."""

from __future__ import annotations

import logging
import os
from collections.abc import Mapping
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor

_log = logging.getLogger(__name__)

_SURFACE_SUFFIXES = {".obj", ".off", ".ply", ".stl", ".glb", ".gltf"}
# meshio cell types that are simplices, by dimension n
_SIMPLEX_CELLS = {1: "line", 2: "triangle", 3: "tetra"}
# formats whose writers keep per-vertex fields (point data)
_FIELD_SUFFIXES = {".vtu", ".vtk", ".ply", ".xdmf"}
MESH_SUFFIXES = _SURFACE_SUFFIXES | {".mesh", ".msh", ".vtk", ".vtu", ".xdmf", ".inp"}


def sample_mesh_path() -> Path:
    """The bundled sample surface: Keenan Crane's spot (genus 0, 2930 vertices once merged)."""
    return Path(str(resources.files("torchcotan") / "data" / "spot.obj"))


@dataclass(frozen=True)
class MeshFile:
    """What ``read_mesh`` found in a file.

    Attributes:
        verts: (V, m) positions; simplices: (S, n + 1) int64 vertex indices.
        cells: every cell block in the file as ``{cell type: count}`` (trimesh files: faces).
        used: the cell type that became ``simplices`` ("triangle", "tetra", "line").
    """

    verts: Tensor
    simplices: Tensor
    cells: dict[str, int]
    used: str

    @property
    def report(self) -> str:
        """One line: which cells were used and which were left out."""
        others = {k: v for k, v in self.cells.items() if k != self.used and v}
        text = f"{self.cells.get(self.used, 0)} {self.used} cells used"
        if others:
            text += "; ignored " + ", ".join(f"{v} {k}" for k, v in sorted(others.items()))
        return text


def read_mesh(path: str | os.PathLike[str], dtype: torch.dtype = torch.float64) -> MeshFile:
    """Read a simplicial mesh and report its cells (see ``load_mesh``)."""
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"mesh file not found: {str(p)!r}")
    if p.suffix.lower() in _SURFACE_SUFFIXES:
        verts, simplices = _read_surface(p)
        cells, used = {"triangle": int(simplices.shape[0])}, "triangle"
    else:
        verts, simplices, cells, used = _read_meshio(p)
    if simplices.shape[0] == 0:
        raise ValueError(f"{str(p)!r} holds an empty mesh (no simplices)")
    if verts.ndim != 2 or not np.isfinite(verts).all():
        raise ValueError(f"{str(p)!r} holds vertex positions that are not finite numbers")
    if simplices.min() < 0 or simplices.max() >= verts.shape[0]:
        raise ValueError(
            f"{str(p)!r} refers to vertices outside 0..{verts.shape[0] - 1} "
            f"(found {int(simplices.min())}..{int(simplices.max())})"
        )
    out = MeshFile(
        torch.from_numpy(verts).to(dtype),
        torch.from_numpy(np.ascontiguousarray(simplices)),
        cells,
        used,
    )
    _log.info("%s: %s", p, out.report)
    return out


def load_mesh(
    path: str | os.PathLike[str], dtype: torch.dtype = torch.float64
) -> tuple[Tensor, Tensor]:
    """Read a simplicial mesh as ``(verts (V, m) of dtype, simplices (S, n + 1) int64)``.

    OBJ/OFF/PLY/STL/GLB go through trimesh (vertex order kept; OBJ seams merged so that a closed
    surface stays closed, STL's separate corners merged; polygons with more than three corners are split into triangles by
    trimesh); other formats (Medit ``.mesh``, Gmsh ``.msh``, ``.vtk``/``.vtu``, ...) go through
    meshio. When a file holds several cell types (a Medit file's tetrahedra and boundary
    triangles) the highest-dimensional simplices are used; the choice is logged at INFO level on
    the ``torchcotan.io`` logger, and ``read_mesh(path).report`` returns it.

    Raises:
        FileNotFoundError: no such file.
        ValueError: an unreadable or unsupported file, no simplex cells (quads or hexahedra
            only: split them into simplices first), an empty mesh, indices out of range.
    """
    m = read_mesh(path, dtype)
    return m.verts, m.simplices


def _read_surface(p: Path) -> tuple[np.ndarray, np.ndarray]:
    import trimesh

    # skip_materials and no force="mesh": textures are not needed, and copying them would
    # need Pillow; a multi-object scene is concatenated by hand for the same reason
    try:
        loaded: Any = trimesh.load(p, process=False, skip_materials=True)
    except Exception as err:  # trimesh raises many kinds; say which file and why
        raise ValueError(f"cannot read {str(p)!r} as a surface mesh: {err}") from err
    parts = list(loaded.geometry.values()) if isinstance(loaded, trimesh.Scene) else [loaded]
    parts = [part for part in parts if hasattr(part, "faces")]
    if not parts:
        raise ValueError(f"{str(p)!r} holds an empty mesh (no faces)")
    if p.suffix.lower() in (".obj", ".stl"):  # seams, and STL's triangle soup
        for part in parts:
            part.merge_vertices(merge_tex=True, merge_norm=True)
    offsets = np.cumsum([0] + [len(part.vertices) for part in parts])
    verts = np.concatenate([np.asarray(part.vertices, dtype=np.float64) for part in parts])
    faces = [
        np.asarray(part.faces, dtype=np.int64).reshape(-1, 3) + off
        for part, off in zip(parts, offsets, strict=False)
    ]
    return verts.reshape(-1, 3), np.concatenate(faces)


def _read_meshio(p: Path) -> tuple[np.ndarray, np.ndarray, dict[str, int], str]:
    import meshio

    try:
        m = meshio.read(p)
    except Exception as err:  # meshio raises ReadError, but also ValueError/KeyError on bad files
        raise ValueError(
            f"cannot read {str(p)!r} as a mesh (supported: {sorted(MESH_SUFFIXES)}): {err}"
        ) from err
    cells: dict[str, int] = {}
    for c in m.cells:
        cells[c.type] = cells.get(c.type, 0) + len(c.data)
    for n in (3, 2, 1):
        blocks = [c.data for c in m.cells if c.type == _SIMPLEX_CELLS[n] and len(c.data)]
        if blocks:
            simplices = np.concatenate(blocks).astype(np.int64)
            return np.asarray(m.points, dtype=np.float64), simplices, cells, _SIMPLEX_CELLS[n]
    kinds = sorted(k for k, v in cells.items() if v)
    raise ValueError(
        f"{str(p)!r} holds no simplex cells (found {kinds}); torchcotan needs lines, triangles "
        "or tetrahedra: split quads and hexahedra into simplices first"
    )


def save_mesh(
    path: str | os.PathLike[str],
    verts: Tensor,
    simplices: Tensor,
    fields: Mapping[str, Tensor | np.ndarray] | None = None,
) -> None:
    """Write a mesh (through meshio), optionally with per-vertex fields.

    Args:
        path: the file; its suffix picks the format. Fields need a format that stores point
            data: ``.vtu``, ``.vtk``, ``.ply`` or ``.xdmf`` (``.ply`` stores scalars,
            so a (V, C) field becomes C columns ``name_0 .. name_{C-1}``).
        verts: (V, m) positions; simplices: (S, n + 1) with n = 1, 2 or 3.
        fields: ``{name: (V,) or (V, C) array}``.

    Raises:
        ValueError: a simplex dimension the formats have no cell type for, fields of the wrong
            length, or fields for a format that cannot hold them.
    """
    import meshio

    p = Path(path)
    v = np.asarray(verts.detach().cpu().double().numpy() if isinstance(verts, Tensor) else verts)
    s = np.asarray(simplices.detach().cpu().numpy() if isinstance(simplices, Tensor) else simplices)
    if v.ndim != 2 or s.ndim != 2:
        raise ValueError(
            f"verts must be (V, m) and simplices (S, n + 1), got {v.shape} and {s.shape}"
        )
    n = s.shape[1] - 1
    if n not in _SIMPLEX_CELLS:
        raise ValueError(f"mesh files hold lines, triangles or tetrahedra; got n = {n} simplices")
    point_data: dict[str, np.ndarray] = {}
    for name, value in (fields or {}).items():
        a = np.asarray(value.detach().cpu().numpy() if isinstance(value, Tensor) else value)
        if a.ndim not in (1, 2) or a.shape[0] != v.shape[0]:
            raise ValueError(
                f"field {name!r} must have shape ({v.shape[0]},) or ({v.shape[0]}, C), got {a.shape}"
            )
        if p.suffix.lower() == ".ply" and a.ndim == 2:
            point_data.update({f"{name}_{i}": a[:, i] for i in range(a.shape[1])})
        else:
            point_data[name] = a
    if point_data and p.suffix.lower() not in _FIELD_SUFFIXES:
        raise ValueError(
            f"{p.suffix or 'this'} files cannot hold per-vertex fields; use one of "
            f"{sorted(_FIELD_SUFFIXES)}"
        )
    if v.shape[1] < 3 and p.suffix.lower() in {".ply", ".obj", ".off", ".stl"}:
        v = np.concatenate([v, np.zeros((v.shape[0], 3 - v.shape[1]))], axis=1)
    index_type = np.int32 if p.suffix.lower() == ".ply" else np.int64  # PLY has no int64
    mesh = meshio.Mesh(v, [(_SIMPLEX_CELLS[n], s.astype(index_type))], point_data=point_data)
    try:
        meshio.write(p, mesh)
    except (meshio.WriteError, KeyError, ValueError) as err:
        raise ValueError(f"cannot write {str(p)!r}: {err}") from err
