"""From a mesh file to a ``Sample``: cleaning, operators (cached) and the input features per vertex."""

from __future__ import annotations

import math
import tempfile
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import torch
from scipy.spatial import cKDTree
from torch import Tensor

import torchcotan as tc
from torchcotan.cleaning import clean_mesh, normalize_volume, remove_unreferenced_vertices
from torchcotan.features import default_cache_dir
from torchcotan.io import MeshFileWarning, load_mesh
from torchcotan.topology import boundary_facets

from .config import Config
from .data import Entry
from .runtime import progress_bar

SLIVER_AREA = 1e-8  # faces below this fraction of the mean face area are dropped
PIECE_AREA = 2e-3  # edge-connected pieces below this fraction of the total area are dropped


@dataclass
class Sample:
    """A prepared mesh: (V, F) input features and the mesh's ``Operators``, both float32."""

    file: str
    category: str
    features: Tensor
    ops: tc.Operators


def normalize_mesh(verts: Tensor, faces: Tensor, clean: bool = True) -> tuple[Tensor, Tensor]:
    """Clean (``clean``), centre on the mass-weighted centroid and scale to unit total area (unit
    total n-volume for other simplex dimensions: unit volume for tetrahedra). Without ``clean``
    only the vertices that no simplex uses are dropped (they have no mass and no features): the
    robust operators take the rest as it is.

    Cleaning (``torchcotan.cleaning``) removes what decimation left behind and what would
    dominate the spectral features: faces with less than ``SLIVER_AREA`` times the mean face area
    (degenerate faces and needles, which on the simplified SHREC 2007 meshes carry cotan weights
    up to 1e14 and make the eigensolver's Cholesky factorisation fail); then edge-connected
    pieces with less than ``PIECE_AREA`` of the total area (fins of a few faces on a non-manifold
    edge or vertex, which about a third of those meshes have; their tiny area gives them extreme
    heat kernel signatures); then the vertices that no remaining face uses. On a tet mesh the
    same thresholds apply to tet volumes and to pieces of tets linked across shared triangles.

    Shape: verts (V, m), faces (F, n + 1) -> verts (V', m), faces (F', n + 1), F' <= F, V' <= V.
    """
    if not clean:
        verts, faces, _ = remove_unreferenced_vertices(verts, faces)
        verts, _, _ = normalize_volume(verts, faces)
        return verts, faces
    cleaned = clean_mesh(verts, faces, SLIVER_AREA, PIECE_AREA, duplicates=False)
    verts, _, _ = normalize_volume(cleaned.verts, cleaned.simplices)
    return verts, cleaned.simplices


def hks_times(config: Config, dtype: torch.dtype = torch.float64) -> Tensor:
    """The fixed HKS times, (config.hks,) log-spaced in [hks_t_min, hks_t_max]."""
    return torch.logspace(
        math.log10(config.hks_t_min), math.log10(config.hks_t_max), config.hks, dtype=dtype
    )


def extrinsic_features(verts: Tensor, simplices: Tensor, ops: tc.Operators) -> Tensor:
    """(V, 2) features invariant to rigid motions (and, on a normalised mesh, to scale).

    The first is the log distance to the centroid. The second depends on whether the mesh is
    a manifold in a larger space (n < m: curves, surfaces) or fills its space (n = m: tets in
    R^3, triangles in the plane):

    - n < m: the log length of the mean curvature normal ``|L x| / m`` (for surfaces, twice the
      mean curvature), with the operators' L and masses (the robust ones where those are used).
    - n = m: ``L x`` is zero at interior vertices (linear precision), and at boundary vertices
      it is the area-weighted normal of the boundary, whose length over the mass measures the
      local mesh size rather than the shape. So the second feature is ``log(d + h)`` instead: d
      the distance to the nearest boundary vertex (0 on the boundary), h the mean length of the
      simplices' edges (so that the boundary is finite and close to the first interior layer).

    Shape: verts (V, m), simplices (S, n + 1) -> (V, 2), the dtype of verts.
    """
    r = verts.norm(dim=1, keepdim=True)
    n, m = simplices.shape[1] - 1, verts.shape[1]
    if n < m:
        L_x = ops.pattern.matvec(ops.L_values.to(verts.dtype), verts)
        second = L_x.norm(dim=1, keepdim=True) / ops.mass[:, None]
        return torch.cat([r.clamp_min(1e-6).log(), second.clamp_min(1e-6).log()], 1)
    boundary = boundary_facets(simplices).reshape(-1).unique()
    points = verts.detach().cpu().double().numpy()
    depth, _ = cKDTree(points[boundary.cpu().numpy()]).query(points)
    d = torch.from_numpy(depth).to(verts)[:, None]
    ij = simplices[:, torch.combinations(torch.arange(n + 1), 2)]  # (S, edges per simplex, 2)
    h = (verts[ij[..., 0]] - verts[ij[..., 1]]).norm(dim=-1).mean()
    return torch.cat([r.clamp_min(1e-6).log(), (d + h).log()], 1)


def mesh_features(
    path: str | Path, config: Config, cache_dir: str | Path | None = None
) -> tuple[Tensor, tc.Operators]:
    """Load and normalise a mesh; its operators (computed, or read from the cache) and features.

    Any simplex dimension: a surface is scaled to unit area, a tet volume (``.mesh``, ``.vtu``)
    to unit volume, and so on.

    Returns:
        features (V, hks + 2) float32, or (V, hks) without ``config.extrinsic``: log HKS at
        ``hks_times(config)``, then ``extrinsic_features`` (log distance to the centroid and, on
        surfaces, log ``|L x| / m``, the length of the mean curvature normal; on volumes the log
        distance to the boundary), on the normalised mesh; and its ``Operators`` in float32.

    Raises:
        FileNotFoundError, ValueError (and whatever reading or the eigensolver raise) for a mesh
        that cannot be used; ``prepare`` reports and skips those.
    """
    verts, faces = load_mesh(path)
    verts, faces = normalize_mesh(verts, faces, clean=not config.robust)
    if verts.shape[0] < config.k:
        raise ValueError(f"the mesh has {verts.shape[0]} vertices, fewer than k = {config.k}")
    ops = tc.compute_operators(
        verts, faces, k=config.k, cache_dir=cache_dir, gradients=False, robust=config.robust
    )
    mass = ops.mass if config.hks_normalize else None
    hks = tc.heat_kernel_signature(ops.evals, ops.evecs, hks_times(config), mass=mass)
    features = torch.log(hks.clamp_min(1e-12))
    if config.extrinsic:
        features = torch.cat([features, extrinsic_features(verts, faces, ops)], 1)
    if not (bool(torch.isfinite(features).all()) and bool(torch.isfinite(ops.evecs).all())):
        raise ValueError("non-finite eigenvectors or features")
    return features.float(), ops.to(dtype=torch.float32)


def prepare(
    entries: Sequence[Entry],
    data_dir: str | Path,
    config: Config,
    cache_dir: str | Path | None = None,
    progress: bool = True,
) -> tuple[list[Sample], dict[str, str]]:
    """Features and operators of every mesh; failures are collected, not raised.

    Returns:
        (samples in the order of ``entries`` minus the failures, {file: reason} of the failures).
    """
    samples: list[Sample] = []
    failures: dict[str, str] = {}
    suspect: list[str] = []
    for e in progress_bar(entries, len(entries), "operators", progress):
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", MeshFileWarning)
            try:
                features, ops = mesh_features(Path(data_dir) / e.file, config, cache_dir)
            except Exception as err:  # a bad mesh is reported by name and skipped
                failures[e.file] = f"{type(err).__name__}: {err}"
                continue
        if any(issubclass(w.category, MeshFileWarning) for w in caught):
            suspect.append(e.file)
        samples.append(Sample(e.file, e.category, features, ops))
    if suspect:  # one summary instead of a warning per mesh (74 SHREC 2007 files repeat faces)
        shown = ", ".join(suspect[:5]) + (" ..." if len(suspect) > 5 else "")
        warnings.warn(
            f"{len(suspect)} of {len(entries)} meshes list the same simplex twice or a simplex "
            f"that repeats a vertex (kept as given): {shown}",
            MeshFileWarning,
            stacklevel=2,
        )
    return samples, failures


def usable_cache_dir(
    cache: str | Path | None, enabled: bool = True, say: Callable[[str], object] = print
) -> Path | None:
    """The operator cache folder, or None when disabled or not writable (``say`` tells why).

    ``cache`` None is torchcotan's user cache, ``torchcotan.features.default_cache_dir()``
    (``$XDG_CACHE_HOME/torchcotan/operators``, as the ``torchcotan`` command line): never a
    folder next to the data, which may be read-only or shared.
    """
    if not enabled:
        return None
    path = Path(cache) if cache is not None else default_cache_dir()
    try:
        path.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=path, prefix=".probe-"):
            pass
    except OSError as err:
        say(f"operator cache {str(path)!r} is not writable ({err}); running without a cache")
        return None
    return path
