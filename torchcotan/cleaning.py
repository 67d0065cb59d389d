"""Mesh cleaning for simplicial meshes of any dimension n: what decimation and scanning leave behind.

Each function does one step and returns what a caller needs to map data through it:

- ``remove_small_simplices``: needles and degenerate simplices (volume below a fraction of the
  mean), whose cotan weights can reach 1e14 and break a Cholesky factorisation.
- ``remove_small_pieces``: pieces, simplices linked across manifold facets, below a fraction of
  the total volume (a fin of a few triangles hanging on a non-manifold edge, a loose tet).
- ``remove_unreferenced_vertices``: vertices that no simplex uses, with the index map.
- ``remove_duplicate_simplices``: the second and later copies of a simplex (any vertex order).
- ``normalize_volume``: centre on the mass-weighted centroid, scale to unit total volume.
- ``clean_mesh``: the removals in order, with the maps from the result back to the input.

Volumes are n-volumes (``simplex_volumes``: length, area, volume, ...); the functions take verts
(V, m) and simplices (S, n + 1) with 1 <= n <= m and never modify their inputs.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import torch
from torch import Tensor

from ._checks import as_real, check_simplices, check_verts
from .functional import mass_matrix, simplex_volumes
from .topology import simplex_components


def _check_mesh(verts: Tensor, simplices: Tensor) -> Tensor:
    """Check verts (V, m) and simplices (S, n + 1); return the simplices as int64."""
    if not isinstance(verts, Tensor):
        raise TypeError(f"verts must be a torch.Tensor, got {type(verts).__name__}")
    if verts.ndim != 2:
        raise ValueError(f"verts must have shape (V, m), got {tuple(verts.shape)}")
    simplices = check_simplices(simplices, verts.shape[0])
    check_verts(verts, verts.shape[0], simplices.shape[1] - 1)
    return simplices


def _check_fraction(rel_volume: float, name: str = "rel_volume") -> float:
    value = as_real(rel_volume)
    if value is None:
        raise TypeError(f"{name} must be a float, got {type(rel_volume).__name__}")
    rel_volume = value
    if not (math.isfinite(rel_volume) and rel_volume >= 0):
        raise ValueError(f"{name} must be finite and >= 0, got {rel_volume}")
    return float(rel_volume)


def remove_small_simplices(
    verts: Tensor, simplices: Tensor, rel_volume: float
) -> tuple[Tensor, Tensor]:
    """Keep the simplices whose volume exceeds ``rel_volume`` times the mean simplex volume.

    ``rel_volume = 0`` removes exactly the degenerate (zero-volume) simplices. Vertices are not
    touched (see ``remove_unreferenced_vertices``).

    Args:
        verts: (V, m) vertex positions, floating point.
        simplices: (S, n + 1) vertex indices, 1 <= n <= m.
        rel_volume: the threshold as a fraction of the mean volume, >= 0.

    Returns:
        (kept simplices (S', n + 1) int64 in their original order, keep (S,) bool mask).
    """
    simplices = _check_mesh(verts, simplices)
    rel_volume = _check_fraction(rel_volume)
    volume = simplex_volumes(verts.detach(), simplices)
    keep = volume > rel_volume * volume.mean()
    return simplices[keep], keep


def remove_small_pieces(
    verts: Tensor, simplices: Tensor, rel_volume: float
) -> tuple[Tensor, Tensor]:
    """Keep the pieces whose volume is at least ``rel_volume`` times the total volume.

    A piece is a component of simplices linked across manifold facets (facets of exactly two
    simplices, ``topology.simplex_components``): two triangles that share only a vertex, or a fin
    on an edge of three triangles, are pieces of their own.

    Args:
        verts: (V, m) vertex positions, floating point.
        simplices: (S, n + 1) vertex indices, 1 <= n <= m.
        rel_volume: the threshold as a fraction of the total volume, >= 0.

    Returns:
        (kept simplices (S', n + 1) int64 in their original order, keep (S,) bool mask).
    """
    simplices = _check_mesh(verts, simplices)
    rel_volume = _check_fraction(rel_volume)
    if simplices.shape[0] == 0:
        return simplices, torch.zeros(0, dtype=torch.bool, device=simplices.device)
    volume = simplex_volumes(verts.detach(), simplices)
    count, labels = simplex_components(simplices)
    labels = labels.to(volume.device)
    piece = volume.new_zeros(count).index_add(0, labels, volume)
    keep = piece[labels] >= rel_volume * volume.sum()
    return simplices[keep], keep


def remove_unreferenced_vertices(verts: Tensor, simplices: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """Drop the vertices that no simplex uses; the others keep their order.

    Args:
        verts: (V, m) vertex positions (or any (V, ...) per-vertex tensor with ``simplices``
            indexing its rows).
        simplices: (S, n + 1) vertex indices.

    Returns:
        (verts (V', m), simplices (S, n + 1) int64 renumbered, kept_index (V',) int64): the old
        index of every kept vertex, so ``new_verts == verts[kept_index]`` and any other
        per-vertex data maps the same way.
    """
    if not isinstance(verts, Tensor) or verts.ndim < 1:
        raise TypeError(
            f"verts must be a tensor with one row per vertex, got {type(verts).__name__}"
        )
    simplices = check_simplices(simplices, verts.shape[0])
    used = torch.zeros(verts.shape[0], dtype=torch.bool, device=simplices.device)
    used[simplices.reshape(-1)] = True
    kept_index = used.nonzero().reshape(-1)
    remap = torch.cumsum(used.long(), 0) - 1
    return verts[kept_index.to(verts.device)], remap[simplices], kept_index


def normalize_volume(verts: Tensor, simplices: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """Centre on the mass-weighted centroid and scale to unit total volume.

    ``new = (verts - centre) / scale`` with ``centre = sum_i M_ii x_i / sum_i M_ii`` (lumped mass,
    ``mass_matrix``) and ``scale = vol^(1/n)``, vol the total n-volume, so the result has total
    volume 1 (for triangles, unit area: scale is the square root of the area). Differentiable.

    Args:
        verts: (V, m) vertex positions, floating point.
        simplices: (S, n + 1) vertex indices, 1 <= n <= m.

    Returns:
        (verts (V, m), centre (m,), scale () tensor), with the dtype and device of verts.

    Raises:
        ValueError: the total volume is zero or not finite.
    """
    simplices = _check_mesh(verts, simplices)
    n = simplices.shape[1] - 1
    total = simplex_volumes(verts, simplices).sum()
    value = float(total.detach())
    if not (math.isfinite(value) and value > 0):
        what = {1: "length", 2: "area"}.get(n, "volume")
        raise ValueError(f"the mesh has no {what} to normalise (total {what} {value})")
    M = mass_matrix(verts, simplices).coalesce()
    mass = verts.new_zeros(verts.shape[0]).index_add(0, M.indices()[0], M.values())
    centre = (mass[:, None] * verts).sum(0) / mass.sum()
    scale = total.pow(1.0 / n)
    return (verts - centre) / scale, centre, scale


def remove_duplicate_simplices(simplices: Tensor) -> tuple[Tensor, Tensor]:
    """Keep the first copy of every simplex; later ones with the same vertices (in any order)
    are dropped (a face listed twice counts its area twice and makes its edges non-manifold).

    Returns:
        (kept simplices (S', n + 1) int64 in their original order, keep (S,) bool mask).
    """
    simplices = check_simplices(simplices)
    if simplices.shape[0] == 0:
        return simplices, torch.zeros(0, dtype=torch.bool, device=simplices.device)
    _, inverse = torch.unique(simplices.sort(dim=1).values, dim=0, return_inverse=True)
    S = simplices.shape[0]
    first = torch.full((int(inverse.max()) + 1,), S, dtype=torch.int64, device=simplices.device)
    first = first.scatter_reduce(0, inverse, torch.arange(S, device=simplices.device), "amin")
    keep = first[inverse] == torch.arange(S, device=simplices.device)
    return simplices[keep], keep


class CleanMesh(NamedTuple):
    """What ``clean_mesh`` kept, and how it maps to the input.

    Attributes:
        verts: (V', m) the kept vertices; simplices: (S', n + 1) renumbered.
        kept_simplices: (S,) bool mask over the input simplices (``simplices ==
            renumbered input[kept_simplices]``).
        kept_verts: (V',) int64, the input index of every kept vertex.
    """

    verts: Tensor
    simplices: Tensor
    kept_simplices: Tensor
    kept_verts: Tensor


def clean_mesh(
    verts: Tensor,
    simplices: Tensor,
    small_simplices: float = 1e-8,
    small_pieces: float = 2e-3,
    duplicates: bool = True,
) -> CleanMesh:
    """Repeated simplices (``duplicates``), then simplices below ``small_simplices`` of the mean
    volume, then pieces below ``small_pieces`` of the total volume, then unreferenced vertices.

    Raises:
        ValueError: nothing of positive volume is left.
    """
    simplices = _check_mesh(verts, simplices)
    small_simplices = _check_fraction(small_simplices, "small_simplices")
    small_pieces = _check_fraction(small_pieces, "small_pieces")
    if not isinstance(duplicates, bool):
        raise TypeError(f"duplicates must be a bool, got {duplicates!r}")
    keep = torch.ones(simplices.shape[0], dtype=torch.bool, device=simplices.device)
    kept = simplices
    steps = []
    if duplicates:
        steps.append(lambda s: remove_duplicate_simplices(s))
    steps.append(lambda s: remove_small_simplices(verts, s, small_simplices))
    steps.append(lambda s: remove_small_pieces(verts, s, small_pieces))
    for step in steps:
        kept, mask = step(kept)
        keep[keep.clone()] = mask
        if kept.shape[0] == 0:
            n = simplices.shape[1] - 1
            what = {1: "segments of positive length", 2: "faces of positive area"}
            raise ValueError(
                f"the mesh has no {what.get(n, 'simplices of positive volume')} left after cleaning"
            )
    new_verts, new_simplices, kept_verts = remove_unreferenced_vertices(verts, kept)
    return CleanMesh(new_verts, new_simplices, keep, kept_verts)
