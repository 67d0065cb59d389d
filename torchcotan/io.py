"""Mesh files: OBJ and OFF read here, STL/GLB through trimesh, the rest through meshio; ``save_mesh``.

Why OBJ and OFF are parsed here (two line-based formats, a few dozen lines each): per-vertex
outputs must keep the file's vertex indices, and damaged files must be refused with a message.
trimesh (even with ``process=False, maintain_order=True``) triangulates polygons and accepts an
OFF whose face list is cut short without a word, and meshio's readers fail on any non-UTF-8
byte in a comment; both are kept for what they do well (STL, glTF, volume formats, writing).
"""

from __future__ import annotations

import itertools
import logging
import os
import re
import struct
import warnings
from collections.abc import Mapping
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import torch
from torch import Tensor

_log = logging.getLogger(__name__)

_SURFACE_SUFFIXES = {".obj", ".off", ".ply", ".stl", ".glb", ".gltf"}
_TRIMESH_SUFFIXES = {".stl", ".glb", ".gltf"}  # OBJ and OFF are parsed here, PLY by meshio
# meshio cell types that are simplices, by dimension n
_SIMPLEX_CELLS = {1: "line", 2: "triangle", 3: "tetra"}
_SIMPLEX_PLURALS = {1: "lines", 2: "triangles", 3: "tetrahedra"}
# formats whose writers keep per-vertex fields (point data)
_FIELD_SUFFIXES = {".vtu", ".vtk", ".ply", ".xdmf"}
MESH_SUFFIXES = _SURFACE_SUFFIXES | {".mesh", ".msh", ".vtk", ".vtu", ".xdmf", ".inp"}
# "a PLY file", "an OBJ file": the format a suffix promises, for error messages
_FORMAT_NAMES = {
    ".obj": "an OBJ",
    ".off": "an OFF",
    ".ply": "a PLY",
    ".stl": "an STL",
    ".glb": "a GLB",
    ".gltf": "a glTF",
    ".mesh": "a Medit",
    ".msh": "a Gmsh",
    ".vtk": "a VTK",
    ".vtu": "a VTU",
    ".xdmf": "an XDMF",
    ".inp": "an Abaqus",
}


class MeshFileWarning(UserWarning):
    """A mesh file that was read but holds something suspect (the same simplex listed twice, a
    simplex repeating a vertex)."""


def sample_mesh_path() -> Path:
    """The bundled sample surface: Keenan Crane's spot (genus 0, 2930 vertices, 5856 triangles)."""
    return Path(str(resources.files("torchcotan") / "data" / "spot.obj"))


@dataclass(frozen=True)
class MeshFile:
    """What ``read_mesh`` found in a file.

    Attributes:
        verts: (V, m) positions, vertex i being the file's i-th vertex (STL: see merged_corners);
            simplices: (S, n + 1) int64 vertex indices, as listed.
        cells: every cell block in the file as ``{cell type: count}`` (OBJ/OFF/STL: faces).
        used: the cell type that became ``simplices`` ("triangle", "tetra", "line").
        unreferenced_verts: vertices that no simplex uses (kept: they have zero mass).
        duplicate_verts: vertices at exactly the position of an earlier vertex (kept, not merged:
            the mesh is cut there).
        duplicate_simplices: simplices with the same vertices as an earlier one, in any order
            (kept: their area or volume counts twice; reading warns with ``MeshFileWarning``).
        merged_corners: STL only, which stores every triangle's corners apart: the corners in the
            file, merged by position into the V vertices (0: nothing merged).
        repeated_corners: simplices that list one vertex more than once (kept: they have zero
            volume and add nothing to L or M; reading warns with ``MeshFileWarning``).
    """

    verts: Tensor
    simplices: Tensor
    cells: dict[str, int]
    used: str
    unreferenced_verts: int = 0
    duplicate_verts: int = 0
    duplicate_simplices: int = 0
    merged_corners: int = 0
    repeated_corners: int = 0

    @property
    def report(self) -> str:
        """One line: which cells were used and which left out, and what looks wrong."""
        others = {k: v for k, v in self.cells.items() if k != self.used and v}
        text = f"{self.cells.get(self.used, 0)} {self.used} cells used"
        if others:
            text += "; ignored " + ", ".join(f"{v} {k}" for k, v in sorted(others.items()))
        if self.unreferenced_verts:
            text += f"; {self.unreferenced_verts} unreferenced vertices"
        if self.duplicate_verts:
            text += f"; {self.duplicate_verts} duplicate vertices (at an earlier vertex's position)"
        if self.duplicate_simplices:
            text += f"; {self.duplicate_simplices} duplicate simplices"
        if self.repeated_corners:
            text += f"; {self.repeated_corners} simplices repeating a vertex"
        if self.merged_corners:
            text += (
                f"; STL: {self.merged_corners} corners merged into {self.verts.shape[0]} vertices"
            )
        return text


class _Read(NamedTuple):
    verts: np.ndarray
    simplices: np.ndarray
    cells: dict[str, int]
    used: str
    merged_corners: int = 0
    suspect: tuple[str, ...] = ()  # what to warn about (MeshFileWarning), after the readers


def read_mesh(path: str | os.PathLike[str], dtype: torch.dtype = torch.float64) -> MeshFile:
    """Read a simplicial mesh and report what the file holds (see ``load_mesh``).

    Warns:
        MeshFileWarning: the file lists the same simplex more than once or a simplex that repeats
            a vertex, or (OFF) holds more lines than its header declares.
    """
    return _read_mesh(Path(path), dtype)


def _read_mesh(p: Path, dtype: torch.dtype) -> MeshFile:
    """``read_mesh`` for ``read_mesh`` and ``load_mesh``: warnings point at their caller."""
    if not isinstance(dtype, torch.dtype) or not dtype.is_floating_point:
        raise TypeError(f"dtype must be a floating torch dtype (float32, float64), got {dtype!r}")
    if not p.is_file():
        raise FileNotFoundError(f"mesh file not found: {str(p)!r}")
    suffix = p.suffix.lower()
    if p.stat().st_size == 0 and suffix in MESH_SUFFIXES:  # (others: the supported suffixes)
        raise _cannot_parse(p, "the file is empty (0 bytes)")
    # the readers' own warnings (trimesh casting NaN positions) would only precede our errors
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        if suffix == ".obj":
            found = _read_obj(p)
        elif suffix == ".off":
            found = _read_off(p)
        elif suffix in _TRIMESH_SUFFIXES:
            found = _read_trimesh(p)
        else:
            found = _read_meshio(p)
    verts, simplices = found.verts, found.simplices
    if simplices.shape[0] == 0:
        raise ValueError(f"{str(p)!r} holds an empty mesh (no simplices)")
    if verts.ndim != 2 or not np.isfinite(verts).all():
        raise ValueError(f"{str(p)!r} holds vertex positions that are not finite numbers")
    if simplices.min() < 0 or simplices.max() >= verts.shape[0]:
        raise ValueError(
            f"{str(p)!r} refers to vertices outside 0..{verts.shape[0] - 1} "
            f"(found {int(simplices.min())}..{int(simplices.max())})"
        )
    V, S = verts.shape[0], simplices.shape[0]
    ordered = np.sort(simplices, axis=1)
    duplicate_simplices = S - np.unique(ordered, axis=0).shape[0]
    repeated_corners = int((ordered[:, 1:] == ordered[:, :-1]).any(axis=1).sum())
    positions = torch.from_numpy(verts).to(dtype)
    if not bool(torch.isfinite(positions).all()):
        raise ValueError(
            f"{str(p)!r} holds coordinates beyond the range of {dtype} (largest "
            f"{float(np.abs(verts).max()):.3g}): read it as torch.float64"
        )
    out = MeshFile(
        positions,
        torch.from_numpy(np.ascontiguousarray(simplices)),
        found.cells,
        found.used,
        unreferenced_verts=V - np.unique(simplices).size,
        duplicate_verts=V - np.unique(verts, axis=0).shape[0],
        duplicate_simplices=duplicate_simplices,
        merged_corners=found.merged_corners,
        repeated_corners=repeated_corners,
    )
    for text in found.suspect:
        warnings.warn(text, MeshFileWarning, stacklevel=3)
    if duplicate_simplices:
        warnings.warn(
            f"{str(p)!r} lists {duplicate_simplices} duplicate simplices (the vertices of an "
            "earlier simplex, in any order): their area or volume counts twice",
            MeshFileWarning,
            stacklevel=3,
        )
    if repeated_corners:
        warnings.warn(
            f"{str(p)!r} lists {repeated_corners} simplices that repeat a vertex (such as a "
            "face 7 7 9): they have zero area or volume and add nothing to the operators",
            MeshFileWarning,
            stacklevel=3,
        )
    _log.info("%s: %s", p, out.report)
    return out


def load_mesh(
    path: str | os.PathLike[str], dtype: torch.dtype = torch.float64
) -> tuple[Tensor, Tensor]:
    """Read a simplicial mesh as ``(verts (V, m) of dtype, simplices (S, n + 1) int64)``.

    The file's vertices are kept as they are, for every format but STL: vertex i is the file's
    i-th vertex (an OBJ's i-th ``v`` line), unreferenced vertices stay (with zero mass), and
    vertices at the same position are not merged (``read_mesh(path).report`` counts both). So
    per-vertex data keeps the file's vertex indices. An OBJ whose UV seams repeat only texture
    coordinates (``f 1/1 ...``, ``f 1/7 ...``, as in spot) stays closed; one that repeats ``v``
    lines along a seam is cut there. STL stores every triangle's three corners apart: they are merged by position
    (trimesh's ``merge_vertices``), and the report says so.

    OBJ and OFF are parsed here (any text encoding; comments, texture coordinates, normals and
    colours ignored); STL and GLB/glTF go through trimesh; PLY, Medit ``.mesh``, Gmsh ``.msh``,
    ``.vtk``/``.vtu`` and the rest through meshio. When a file holds cells of several dimensions
    (a Medit file's tetrahedra and boundary triangles) the highest-dimensional simplices are used
    and the others ignored; the choice is logged at INFO level on the ``torchcotan.io`` logger,
    and ``read_mesh(path).report`` returns it.

    Raises:
        FileNotFoundError: no such file.
        ValueError: a file that cannot be parsed as its suffix's format (named), an OFF file
            with fewer vertices or faces than its header declares, faces with more than three
            corners or non-simplex cells (hexahedra, wedges, pyramids) of the mesh's dimension
            (split them into simplices first), no simplex cells, an empty mesh, positions that are
            not finite, indices out of range.

    Warns:
        MeshFileWarning: the same simplex listed twice (in any vertex order), a simplex that
            repeats a vertex, more lines than an OFF header declares.
    """
    m = _read_mesh(Path(path), dtype)
    return m.verts, m.simplices


def _cannot_parse(p: Path, why: str) -> ValueError:
    name = _FORMAT_NAMES.get(p.suffix.lower(), "a mesh")
    return ValueError(f"{str(p)!r} could not be parsed as {name} file: {why}")


def _polygons(p: Path, count: int) -> ValueError:
    return ValueError(
        f"{str(p)!r} holds {count} faces with more than three corners (quads or polygons); "
        "torchcotan reads simplices only: triangulate them first (for example with trimesh, "
        "or by saving triangles from the modelling tool)"
    )


def _text(p: Path) -> str:
    """The file as text: UTF-16 after its byte order mark, UTF-8 (a byte order mark skipped), else
    Latin-1 (every byte is a character; the numbers are ASCII)."""
    data = p.read_bytes()
    if data[:2] in (b"\xff\xfe", b"\xfe\xff"):  # UTF-16 with its byte order mark
        try:
            return data.decode("utf-16")
        except UnicodeDecodeError:
            raise _cannot_parse(p, "it starts like UTF-16 text but is not") from None
    if b"\x00" in data:
        raise _cannot_parse(p, "it holds binary data, not text")
    try:
        return data.decode("utf-8-sig")  # a byte order mark is not part of the first line
    except UnicodeDecodeError:
        return data.decode("latin-1")


def _read_obj(p: Path) -> _Read:
    """OBJ: ``v`` lines in order (x y z; w or colours ignored), ``f`` lines' vertex indices
    (1-based, or negative: relative to the vertices read so far; ``/vt/vn`` parts ignored);
    without faces, ``l`` polylines as segments (a curve), else lines are ignored."""
    text = re.sub(r"\\\r?\n", " ", _text(p))  # a trailing backslash continues the line
    verts: list[list[str]] = []
    faces: list[list[int]] = []
    segments: list[list[int]] = []
    polygons = 0
    for number, line in enumerate(text.splitlines(), 1):
        tokens = line.split("#", 1)[0].split()
        if not tokens:
            continue
        if tokens[0] == "v":
            if len(tokens) < 4:
                raise _cannot_parse(p, f"line {number}: a vertex needs three coordinates")
            verts.append(tokens[1:4])
        elif tokens[0] == "f":
            if len(tokens) < 4:
                raise _cannot_parse(p, f"line {number}: a face needs three corners")
            if len(tokens) > 4:
                polygons += 1
                continue
            try:
                corners = [int(t.split("/", 1)[0]) for t in tokens[1:]]
            except ValueError:
                raise _cannot_parse(p, f"line {number}: face corners must be integers") from None
            if 0 in corners:
                raise _cannot_parse(p, f"line {number}: vertex index 0 (OBJ counts from 1)")
            faces.append([c - 1 if c > 0 else len(verts) + c for c in corners])
        elif tokens[0] == "l":  # a polyline: its consecutive vertices make segments
            try:
                points = [int(t.split("/", 1)[0]) for t in tokens[1:]]
            except ValueError:
                raise _cannot_parse(p, f"line {number}: line vertices must be integers") from None
            if len(points) < 2 or 0 in points:
                raise _cannot_parse(p, f"line {number}: a line needs two vertices (from 1)")
            points = [c - 1 if c > 0 else len(verts) + c for c in points]
            segments.extend([a, b] for a, b in itertools.pairwise(points))
    if not verts:
        raise _cannot_parse(p, "it holds no vertex ('v') lines")
    if polygons:
        raise _polygons(p, polygons)
    try:
        positions = np.array(verts, dtype=np.float64)
    except ValueError:
        raise _cannot_parse(p, "vertex coordinates must be numbers") from None
    cells = {name: len(c) for name, c in (("triangle", faces), ("line", segments)) if c}
    used, rows, width = ("line", segments, 2) if segments and not faces else ("triangle", faces, 3)
    try:
        simplices = np.array(rows, dtype=np.int64).reshape(-1, width)
    except OverflowError:
        raise _cannot_parse(p, "a face index does not fit in 64 bits") from None
    return _Read(positions, simplices, cells or {"triangle": 0}, used)


_OFF_KEYWORD = re.compile(r"(ST)?C?N?OFF")


def _lines(p: Path) -> list[tuple[int, str]]:
    """(line number, text) of the lines that hold something once ``#`` comments are cut."""
    text = _text(p)
    lines = text.splitlines()
    if "#" in text:
        lines = [line.split("#", 1)[0] for line in lines]
    return [(i, line) for i, line in enumerate(lines, 1) if line and not line.isspace()]


def _read_off(p: Path) -> _Read:
    """OFF (also COFF, NOFF, STOFF): a header with the vertex and face counts, the vertices
    (x y z, anything after ignored), the faces (corner count, indices, an optional colour)."""
    rows = _lines(p)
    head = rows[0][1].split() if rows else []
    if not head or not _OFF_KEYWORD.fullmatch(head[0]):
        first = head[0][:20] if head else ""
        raise _cannot_parse(p, f"it starts with {first!r}, not OFF (or COFF, NOFF, STOFF)")
    counts, body = head[1:], rows[1:]
    if not counts:  # the counts are on the next line
        if not body:
            raise _cannot_parse(p, "the counts of vertices and faces are missing")
        counts, body = body[0][1].split(), body[1:]
    if counts[0].upper() == "BINARY":
        raise _cannot_parse(p, "binary OFF is not read here: convert it to text OFF")
    try:
        V, F = int(counts[0]), int(counts[1])
    except (ValueError, IndexError):
        raise _cannot_parse(
            p, f"expected the counts 'vertices faces edges', got {counts}"
        ) from None
    if V < 0 or F < 0:
        raise _cannot_parse(p, f"negative counts {V} vertices, {F} faces")
    if len(body) < V:
        raise ValueError(f"{str(p)!r} declares {V} vertices but holds {len(body)}")
    if len(body) < V + F:
        raise ValueError(f"{str(p)!r} declares {F} faces but holds {len(body) - V}")
    suspect: tuple[str, ...] = ()
    if len(body) > V + F:  # what a wrong face count in the header leaves out
        suspect = (
            f"{str(p)!r} holds {len(body) - V - F} more lines after the {F} faces its header "
            "declares: they are ignored (is the header's face count right?)",
        )
    verts = _off_vertices(p, body[:V])
    faces = _off_faces(p, body[V : V + F])
    return _Read(verts, faces, {"triangle": F}, "triangle", suspect=suspect)


def _off_vertices(p: Path, rows: list[tuple[int, str]]) -> np.ndarray:
    split = [line.split() for _, line in rows]
    if all(len(values) == 3 for values in split):  # the common layout: one conversion
        try:
            return np.array(split, dtype=np.float64).reshape(-1, 3)
        except ValueError:
            pass  # the loop below names the line
    verts = np.zeros((len(rows), 3))
    for j, ((number, _), values) in enumerate(zip(rows, split, strict=True)):
        if len(values) < 3:
            raise _cannot_parse(p, f"line {number}: a vertex needs three coordinates")
        try:
            verts[j] = [float(x) for x in values[:3]]
        except ValueError:
            raise _cannot_parse(p, f"line {number}: vertex coordinates must be numbers") from None
    return verts


def _off_faces(p: Path, rows: list[tuple[int, str]]) -> np.ndarray:
    split = [line.split() for _, line in rows]
    if all(len(values) == 4 for values in split):  # the common layout, "3 i j k": one conversion
        try:
            table = np.array(split, dtype=np.int64).reshape(-1, 4)
        except (ValueError, OverflowError):  # the row by row reading below says which line
            table = np.zeros((0, 4), dtype=np.int64)
        if len(table) == len(rows) and (table[:, 0] == 3).all():
            return table[:, 1:]
    faces = np.zeros((len(rows), 3), dtype=np.int64)
    polygons = 0
    for j, ((number, _), values) in enumerate(zip(rows, split, strict=True)):
        try:
            corners = int(values[0])
            listed = [int(t) for t in values[1 : corners + 1]] if corners > 0 else []
        except ValueError:
            raise _cannot_parse(p, f"line {number}: face indices must be integers") from None
        if len(listed) < corners:
            raise ValueError(
                f"{str(p)!r}: face {j + 1} declares {corners} corners but lists {len(listed)} "
                f"(line {number})"
            )
        if corners < 3:
            raise _cannot_parse(p, f"line {number}: face {j + 1} has {corners} corners")
        if corners > 3:
            polygons += 1
        else:
            try:
                faces[j] = listed
            except OverflowError:
                raise _cannot_parse(
                    p, f"line {number}: a face index does not fit in 64 bits"
                ) from None
    if polygons:
        raise _polygons(p, polygons)
    return faces


def _read_trimesh(p: Path) -> _Read:
    import trimesh

    stl = p.suffix.lower() == ".stl"
    if stl:
        _check_stl(p)
    # skip_materials and no force="mesh": textures are not needed, and copying them would
    # need Pillow; a multi-object scene is concatenated by hand for the same reason
    try:
        loaded: Any = trimesh.load(p, process=False, skip_materials=True)
    except Exception as err:  # trimesh raises many kinds; say which file and why
        raise _cannot_parse(p, f"{type(err).__name__}: {err}") from err
    parts: list[tuple[Any, Any]]
    if isinstance(loaded, trimesh.Scene):  # every node that places a geometry, transformed
        placed = [loaded.graph[node] for node in loaded.graph.nodes_geometry]
        parts = [(loaded.geometry[name], transform) for transform, name in placed]
    else:
        parts = [(loaded, None)]
    parts = [(part, tf) for part, tf in parts if hasattr(part, "faces")]
    if not parts:
        raise ValueError(f"{str(p)!r} holds an empty mesh (no faces)")
    corners = sum(len(part.vertices) for part, _ in parts)
    if stl:  # a triangle soup: every corner stored apart
        for part, _ in parts:
            part.merge_vertices(merge_tex=True, merge_norm=True)
    offsets = np.cumsum([0] + [len(part.vertices) for part, _ in parts])
    verts = np.concatenate(
        [
            np.asarray(
                part.vertices
                if tf is None
                else trimesh.transformations.transform_points(part.vertices, tf),
                dtype=np.float64,
            )
            for part, tf in parts
        ]
    )

    def winding(part: Any, tf: Any) -> np.ndarray:  # a mirroring node reverses the winding
        f = np.asarray(part.faces, dtype=np.int64).reshape(-1, 3)
        return f[:, [0, 2, 1]] if tf is not None and np.linalg.det(tf[:3, :3]) < 0 else f

    faces = np.concatenate(
        [winding(part, tf) + off for (part, tf), off in zip(parts, offsets, strict=False)]
    )
    return _Read(
        verts.reshape(-1, 3), faces, {"triangle": len(faces)}, "triangle", corners if stl else 0
    )


def _check_stl(p: Path) -> None:
    """Binary STL (80-byte header, triangle count, 50 bytes per triangle) or ASCII ``solid``."""
    with open(p, "rb") as fh:
        head = fh.read(84)
    size = p.stat().st_size
    if len(head) == 84 and size == 84 + 50 * struct.unpack("<I", head[80:84])[0]:
        return
    if head.lstrip()[:5].lower() == b"solid":
        text = p.read_bytes().lower()
        facets, ends = len(re.findall(rb"\bfacet\s+normal\b", text)), text.count(b"endfacet")
        corners = len(re.findall(rb"\bvertex\b", text))
        if facets != ends or corners != 3 * facets:  # trimesh keeps the whole facets only
            raise _cannot_parse(
                p,
                f"an ASCII STL cut short or malformed: {facets} facets, {ends} 'endfacet', "
                f"{corners} vertices (3 per facet)",
            )
        return
    raise _cannot_parse(
        p,
        "it is neither binary STL (an 80-byte header, the triangle count, 50 bytes per "
        "triangle) nor ASCII STL (starting with 'solid')",
    )


def _read_meshio(p: Path) -> _Read:
    import meshio

    if p.suffix.lower() == ".xdmf":
        _need_h5py("reading")
    try:
        m = _meshio_read(p)
    except (Exception, SystemExit) as err:  # ReadError, ValueError, KeyError on bad files
        if isinstance(err, meshio.ReadError):
            why = str(err)
        else:
            why = f"{type(err).__name__}: {err}" if str(err) else type(err).__name__
        if p.suffix.lower() in _FORMAT_NAMES:
            raise _cannot_parse(p, f"meshio: {why}") from err
        raise ValueError(
            f"cannot read {str(p)!r} as a mesh (supported: {sorted(MESH_SUFFIXES)}): {why}"
        ) from err
    cells: dict[str, int] = {}
    dims: dict[str, int] = {}
    for c in m.cells:
        if len(c.data):
            cells[c.type] = cells.get(c.type, 0) + len(c.data)
            dims[c.type] = int(c.dim)
    kinds = sorted(cells)
    simplex_types = set(_SIMPLEX_CELLS.values())
    if not any(t in simplex_types for t in kinds):
        raise ValueError(
            f"{str(p)!r} holds no simplex cells (found {kinds}); torchcotan needs lines, "
            "triangles or tetrahedra: split quads and hexahedra into simplices first"
        )
    n = max(dims.values())
    used = _SIMPLEX_CELLS.get(n, "")
    others = {t: cells[t] for t in kinds if dims[t] == n and t != used}
    if others:
        raise _non_simplex(p, n, used, cells.get(used, 0), others)
    simplices = np.concatenate([c.data for c in m.cells if c.type == used and len(c.data)])
    verts = np.asarray(m.points, dtype=np.float64)
    return _Read(verts, simplices.astype(np.int64), cells, used)


def _meshio_read(p: Path) -> Any:
    """``meshio.read(p)`` without its console output: meshio.read prints why each reader
    failed and calls ``sys.exit(1)`` (a .ply or .vtu that is not one); here each format the
    suffix may hold is tried with its own reader (``meshio.ply.read``, ...) and the readers'
    reasons make one ``meshio.ReadError``."""
    import meshio

    formats = meshio.extension_to_filetypes.get(p.suffix.lower(), [])
    readers = [getattr(meshio, f, None) for f in formats]
    if not formats or any(not callable(getattr(r, "read", None)) for r in readers):
        return meshio.read(p)  # a format without a reader module of its name: meshio decides
    reasons = []
    for fmt, reader in zip(formats, readers, strict=True):
        try:
            return reader.read(str(p))  # type: ignore[union-attr]
        except meshio.ReadError as err:
            reasons.append(f"as {fmt}: {err}" if str(err) else f"its {fmt} reader failed")
    raise meshio.ReadError("; ".join(reasons))


def _non_simplex(p: Path, n: int, used: str, count: int, others: dict[str, int]) -> ValueError:
    """Cells of the mesh's own dimension that are not simplices: an error, not left out."""
    if n == 2 and all(t == "quad" or t.startswith("polygon") for t in others):
        return _polygons(p, sum(others.values()))
    found = ", ".join(f"{v} {t}" for t, v in sorted(others.items()))
    plural = _SIMPLEX_PLURALS.get(n, "simplices")
    beside = f"beside its {count} {used} cells" if count else f"and no {used or 'simplex'} cells"
    return ValueError(
        f"{str(p)!r} holds {found} cells {beside}; torchcotan reads simplices only: split them "
        f"into {plural} first"
    )


def _need_h5py(doing: str) -> None:
    try:
        import h5py  # noqa: F401
    except ImportError:
        raise ValueError(f"{doing} .xdmf needs the h5py package: pip install h5py") from None


_TRIANGLE_ONLY = {".off", ".stl", ".ply", ".obj"}  # surface formats: no lines or tets
# formats whose points have 3 coordinates: fewer are written with zeros after them
_THREE_D_POINTS = {".ply", ".obj", ".off", ".stl", ".vtu", ".vtk"}
_TWO_OR_THREE_D = {".vtk", ".msh"}  # m = 1 or m > 3: files meshio cannot read back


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
        verts: (V, m) positions; simplices: (S, n + 1) with n = 1, 2 or 3. With m < 3 every
            format but ``.mesh``, ``.inp`` and ``.xdmf`` (which store m) writes the missing
            coordinates as zeros: such a file reads back as (V, 3) positions.
        fields: ``{name: (V,) or (V, C) array}``.

    Raises:
        TypeError: simplices that are not integer indices.
        ValueError: indices outside [0, V), non-finite positions or fields, a folder or a
            missing folder as the path, a simplex dimension the formats have no cell type for (or lines and
            tetrahedra for the triangle formats .off, .ply, .stl, .obj), fields of the wrong
            length, fields for a format that cannot hold them, a suffix meshio cannot write.
            ``.msh`` is written in Gmsh's format. (An OBJ's polylines are read, not written:
            meshio's OBJ writer takes faces only.)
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
    if not np.issubdtype(s.dtype, np.integer):
        raise TypeError(f"simplices must hold integer vertex indices, got {s.dtype}")
    if s.shape[0] == 0:  # the file would be one that load_mesh refuses
        raise ValueError(
            "simplices must hold at least one simplex: a mesh file without any is empty"
        )
    if s.size and (int(s.min()) < 0 or int(s.max()) >= v.shape[0]):
        bad = int(s.min()) if int(s.min()) < 0 else int(s.max())
        raise ValueError(
            f"simplices must hold vertex indices in [0, {v.shape[0]}), got {bad}: the file would "
            "name vertices it does not have"
        )
    if not np.isfinite(v).all():
        raise ValueError(
            f"verts must be finite, got {int((~np.isfinite(v)).any(1).sum())} vertices with NaN "
            "or Inf"
        )
    if p.is_dir():
        raise ValueError(f"cannot write {str(p)!r}: it is a folder")
    if not p.parent.is_dir():
        raise ValueError(f"cannot write {str(p)!r}: the folder {str(p.parent)!r} does not exist")
    point_data: dict[str, np.ndarray] = {}
    if fields is not None and not isinstance(fields, Mapping):
        raise TypeError(
            f"fields must be a mapping {{name: (V,) or (V, C) array}}, got {type(fields).__name__}"
        )
    for name, value in (fields or {}).items():
        a = np.asarray(value.detach().cpu().numpy() if isinstance(value, Tensor) else value)
        if not (np.issubdtype(a.dtype, np.integer) or a.dtype in (np.float32, np.float64)):
            raise TypeError(
                f"field {name!r} must hold integers, float32 or float64 (what the formats "
                f"store), got {a.dtype}"
            )
        if a.ndim not in (1, 2) or a.shape[0] != v.shape[0]:
            raise ValueError(
                f"field {name!r} must have shape ({v.shape[0]},) or ({v.shape[0]}, C), got {a.shape}"
            )
        if np.issubdtype(a.dtype, np.inexact) and not np.isfinite(a).all():
            raise ValueError(f"field {name!r} must be finite, got NaN or Inf")
        if p.suffix.lower() == ".ply" and (not isinstance(name, str) or not name.isidentifier()):
            # a PLY header line is "property <type> <name>": a space splits it, and the file
            # cannot be read back
            raise ValueError(
                f"field names in .ply files must be identifiers (letters, digits, _), got {name!r}"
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
    suffix = p.suffix.lower()
    if suffix in _TRIANGLE_ONLY and n != 2:
        raise ValueError(
            f"{suffix} files hold triangles, got {_SIMPLEX_CELLS[n]} cells: write them to one of "
            ".vtu, .vtk, .msh or .mesh"
        )
    if v.shape[1] > 3 and suffix in _TRIANGLE_ONLY:
        raise ValueError(
            f"{suffix} files hold at most 3 coordinates per vertex, got verts of shape "
            f"{v.shape} (m = {v.shape[1]}): write them to one of .vtu, .mesh or .inp"
        )
    if v.shape[1] not in (2, 3) and suffix in _TWO_OR_THREE_D:  # meshio writes unreadable ones
        raise ValueError(
            f"{suffix} files hold 2 or 3 coordinates per vertex, got verts of shape {v.shape} "
            f"(m = {v.shape[1]}): write them to one of .vtu, .mesh or .inp"
        )
    if v.shape[1] < 3 and suffix in _THREE_D_POINTS:  # (meshio printed a warning for .vtu)
        v = np.concatenate([v, np.zeros((v.shape[0], 3 - v.shape[1]))], axis=1)
    index_type = np.int32 if p.suffix.lower() == ".ply" else np.int64  # PLY has no int64
    mesh = meshio.Mesh(v, [(_SIMPLEX_CELLS[n], s.astype(index_type))], point_data=point_data)
    if p.suffix.lower() == ".xdmf":
        _need_h5py("writing")
    try:  # .msh: Gmsh's format (meshio would pick ANSYS Fluent's for the suffix)
        meshio.write(p, mesh, file_format="gmsh" if suffix == ".msh" else None)
    except (meshio.WriteError, meshio.ReadError, KeyError, ValueError) as err:
        # ReadError: meshio's name for a suffix it has no writer for
        raise ValueError(f"cannot write {str(p)!r}: {err}") from err
