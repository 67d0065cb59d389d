"""From a mesh file and its labels to a ``SegSample``: cleaning with the simplex map, operators
(cached, with the gradient operator), input features per vertex. Surfaces (a label per face) and
tetrahedral volumes (a label per tet) alike: "face" is a simplex of the mesh and "area" its
n-volume."""

from __future__ import annotations

import math
import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import torch
from scipy.spatial import cKDTree
from torch import Tensor

import torchcotan as tc
from torchcotan.cleaning import clean_mesh, normalize_volume, remove_unreferenced_vertices
from torchcotan.io import MeshFileWarning, load_mesh

from ..classify.data import Entry
from ..classify.preprocess import extrinsic_features
from ..classify.runtime import progress_bar
from .augment import random_stretch
from .config import SegConfig
from .data import read_face_labels, seg_path
from .shape import local_shape_features

SLIVER_AREA = 1e-8  # faces below this fraction of the mean face area are left to their neighbours
PIECE_AREA = 2e-3  # so are pieces below this fraction of the total area


@dataclass
class SegSample:
    """A prepared mesh. Per vertex of the cleaned mesh: ``features`` (V', F) float32 and the
    float32 ``ops``; per simplex of the file (face of a surface, tet of a volume): ``labels``
    (S,), ``area`` (S,), its n-volume (area, or volume for tets), and ``source`` (S,), the
    simplex of ``ops.simplices`` whose prediction it takes (itself if it was kept, else the
    nearest kept one: needles and fins dropped by the cleaning)."""

    file: str
    category: str
    features: Tensor
    ops: tc.Operators
    labels: Tensor
    area: Tensor
    source: Tensor
    kept: Tensor


def vertex_features(verts: Tensor, faces: Tensor, ops: tc.Operators, config: SegConfig) -> Tensor:
    """(V, F) float32: log HKS at fixed times on the unit-area (unit-volume) mesh, log WKS (scale
    invariant), the two rigid-motion invariant extrinsic features (``config``; see
    ``classify.preprocess.extrinsic_features``) and the local shape features
    (``shape.local_shape_features``)."""
    times = torch.logspace(
        math.log10(config.hks_t_min), math.log10(config.hks_t_max), config.hks, dtype=verts.dtype
    )
    parts = [tc.heat_kernel_signature(ops.evals, ops.evecs, times).clamp_min(1e-12).log()]
    if config.wks:
        wks = tc.wave_kernel_signature(ops.evals, ops.evecs, config.wks, mass=ops.mass)
        parts.append(wks.clamp_min(1e-12).log())
    if config.extrinsic:
        parts.append(extrinsic_features(verts, faces, ops))
    if config.shape:
        parts.append(local_shape_features(verts, ops.mass).to(verts.dtype))
    features = torch.cat(parts, 1)
    if not bool(torch.isfinite(features).all()):
        raise ValueError("non-finite features")
    return features.float()


def prepare_mesh(
    path: Path,
    labels_path: Path,
    category: str,
    num_parts: int,
    config: SegConfig,
    cache_dir: Path | None,
    stretch: torch.Generator | None = None,
) -> SegSample:
    """One mesh: read it and its labels (one per simplex), clean (or, with ``config.robust``,
    keep every simplex and use the robust operators), normalise to unit area (unit volume for
    tets), operators, features. With ``stretch`` (a generator), the mesh is first stretched by
    ``augment.random_stretch(m, config.stretch, stretch)``: a training copy (its faces' areas,
    which weight the loss, are the stretched ones)."""
    verts, faces = load_mesh(path)
    if stretch is not None:
        verts = verts @ random_stretch(verts.shape[1], config.stretch, stretch).to(verts.dtype)
    labels = read_face_labels(labels_path, faces.shape[0], num_parts)
    area = tc.simplex_volumes(verts, faces)
    if config.robust:  # every face as given: the robust operators take needles and fins
        v, simplices, _ = remove_unreferenced_vertices(verts, faces)
        v, _, _ = normalize_volume(v, simplices)
        if v.shape[0] < config.k:
            raise ValueError(f"the mesh has {v.shape[0]} vertices, fewer than k = {config.k}")
        ops = tc.compute_operators(v, simplices, k=config.k, cache_dir=cache_dir, robust=True)
        every = torch.arange(faces.shape[0])
        features = vertex_features(v, simplices, ops, config)
        kept = torch.ones(faces.shape[0], dtype=torch.bool)
        return SegSample(
            path.name, category, features, ops.to(dtype=torch.float32), labels, area, every, kept
        )
    cleaned = clean_mesh(verts, faces, SLIVER_AREA, PIECE_AREA)
    v, _, _ = normalize_volume(cleaned.verts, cleaned.simplices)
    if v.shape[0] < config.k:
        raise ValueError(f"the mesh has {v.shape[0]} vertices, fewer than k = {config.k}")
    ops = tc.compute_operators(v, cleaned.simplices, k=config.k, cache_dir=cache_dir)
    features = vertex_features(v, cleaned.simplices, ops, config)
    kept_index = cleaned.kept_simplices.nonzero()[:, 0]
    centroids = verts[faces].mean(1).numpy()
    _, nearest = cKDTree(centroids[kept_index.numpy()]).query(centroids)
    source = torch.from_numpy(nearest).to(torch.int64)
    source[kept_index] = torch.arange(kept_index.numel())
    return SegSample(
        path.name,
        category,
        features,
        ops.to(dtype=torch.float32),
        labels,
        area,
        source,
        cleaned.kept_simplices,
    )


def prepare(
    entries: Sequence[Entry],
    data_dir: str | Path,
    seg_dir: str | Path,
    parts: dict[str, list[str]],
    config: SegConfig,
    cache_dir: Path | None = None,
    progress: bool = True,
    stretch_seed: int | None = None,
) -> tuple[list[SegSample], dict[str, str]]:
    """Every mesh of ``entries``; a mesh or label file that cannot be used is collected with the
    reason (``{file: reason}``) and skipped, never silently; repeated faces are kept (they are
    removed by the cleaning) with one summary warning. With ``stretch_seed``, every mesh is
    stretched at random first (see ``prepare_mesh``), the stretches drawn in turn from a
    generator with that seed."""
    stretch = None if stretch_seed is None else torch.Generator().manual_seed(stretch_seed)
    samples: list[SegSample] = []
    failures: dict[str, str] = {}
    suspect = 0
    for e in progress_bar(entries, len(entries), "operators", progress):
        if e.category not in parts:
            failures[e.file] = f"ValueError: category {e.category!r} has no parts in the parts file"
            continue
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", MeshFileWarning)
            try:
                sample = prepare_mesh(
                    Path(data_dir) / e.file,
                    seg_path(seg_dir, e.file),
                    e.category,
                    len(parts[e.category]),
                    config,
                    cache_dir,
                    stretch,
                )
            except Exception as err:  # a bad mesh or label file is reported by name and skipped
                failures[e.file] = f"{type(err).__name__}: {err}"
                continue
        suspect += any(issubclass(w.category, MeshFileWarning) for w in caught)
        sample.file = e.file  # the labels file's path (relative to data_dir), not a basename
        samples.append(sample)
    if suspect:
        warnings.warn(
            f"{suspect} of {len(entries)} meshes list a face twice or a face that repeats a "
            "vertex (" + ("kept as given)" if config.robust else "the cleaning drops them)"),
            MeshFileWarning,
            stacklevel=2,
        )
    return samples, failures
