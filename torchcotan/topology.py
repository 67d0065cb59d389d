"""Combinatorics of simplicial meshes: facets, boundary, connected components (one source each).

Pure functions of the index arrays (no positions): used by ``SimplexMesh``, the eigensolver's
null space, mesh statistics, cleaning and pictures.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import scipy.sparse as sp
import torch
from scipy.sparse.csgraph import connected_components as _csgraph_components
from torch import Tensor


class Facets(NamedTuple):
    """The (n-1)-faces of a mesh of n-simplices.

    Attributes:
        faces: (F, n) int64 unique facets, vertex indices sorted within each row, rows sorted.
        counts: (F,) int64 how many simplices share each facet (1: boundary, > 2: non-manifold).
        of_simplex: (S, n + 1) int64, the facet opposite local vertex a of each simplex.
    """

    faces: Tensor
    counts: Tensor
    of_simplex: Tensor


def simplex_facets(simplices: Tensor) -> Facets:
    """Every facet of every simplex, deduplicated (see ``Facets``); simplices (S, n + 1), n >= 1."""
    S, k = simplices.shape
    local = torch.cat(
        [simplices[:, [j for j in range(k) if j != a]] for a in range(k)], dim=0
    )  # (k S, n): facet opposite a for every simplex, a-major
    faces, inverse, counts = torch.unique(
        local.sort(dim=1).values, dim=0, return_inverse=True, return_counts=True
    )
    return Facets(faces, counts, inverse.reshape(k, S).T.contiguous())


def boundary_facets(simplices: Tensor) -> Tensor:
    """(F, n) sorted vertex indices of the facets that belong to exactly one simplex."""
    f = simplex_facets(simplices)
    return f.faces[f.counts == 1]


def connected_components(edges: Tensor | np.ndarray, num_nodes: int) -> tuple[int, np.ndarray]:
    """Connected components of the undirected graph with ``edges`` (E, 2) on ``num_nodes`` nodes.

    Returns:
        (count, labels (num_nodes,) int): isolated nodes are components of their own.
    """
    e = edges.detach().cpu().numpy() if isinstance(edges, Tensor) else np.asarray(edges)
    e = e.reshape(-1, 2)
    graph = sp.coo_matrix((np.ones(e.shape[0]), (e[:, 0], e[:, 1])), shape=(num_nodes, num_nodes))
    count, labels = _csgraph_components(graph, directed=False)
    return int(count), labels


def vertex_components(simplices: Tensor, num_verts: int) -> tuple[int, np.ndarray]:
    """Components of the vertices linked by the simplices' edges, and the referenced ones' count.

    Returns:
        (number of components that hold a simplex, labels (num_verts,)); unreferenced vertices
        get labels of their own but are not counted.
    """
    s = simplices.detach().cpu().numpy()
    k = s.shape[1]
    edges = np.concatenate([s[:, [0, a]] for a in range(1, k)]) if k > 1 else np.zeros((0, 2))
    _, labels = connected_components(edges, num_verts)
    referenced = np.zeros(num_verts, dtype=bool)
    referenced[s.reshape(-1)] = True
    return int(np.unique(labels[referenced]).size), labels


def simplex_components(simplices: Tensor) -> tuple[int, Tensor]:
    """Components of the simplices linked across manifold facets (facets of exactly two).

    Simplices that meet only at a lower-dimensional face or at a non-manifold facet (a fin on an
    edge shared by three triangles) are in different components.

    Returns:
        (count, labels (S,) int64).
    """
    S = simplices.shape[0]
    f = simplex_facets(simplices)
    owner = torch.arange(S).repeat(simplices.shape[1])  # a-major, as f.of_simplex.T
    facet = f.of_simplex.T.reshape(-1).cpu()
    manifold = f.counts.cpu()[facet] == 2
    order = torch.argsort(facet[manifold], stable=True)
    pairs = owner[manifold][order].reshape(-1, 2)  # the two simplices of every manifold facet
    count, labels = connected_components(pairs, S)
    return count, torch.from_numpy(labels.astype(np.int64))
