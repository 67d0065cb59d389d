"""Combinatorics of simplicial meshes: facets, boundary, connected components (one source each).

Pure functions of the index arrays (no positions): used by ``SimplexMesh``, the eigensolver's
null space, mesh statistics, cleaning and pictures.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
import scipy.sparse as sp
import torch
from scipy.sparse.csgraph import breadth_first_order, minimum_spanning_tree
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
    rows = local.sort(dim=1).values.to(torch.int64)
    base = int(simplices.max()) + 1 if S else 1
    if (k - 1) * math.log2(max(base, 2)) < 62:
        # one int64 key per row, in the rows' lexicographic order: a 1-D unique (a sort) is
        # ~20x faster than torch.unique(dim=0)
        key = rows[:, 0].clone()
        for p in range(1, k - 1):
            key = key * base + rows[:, p]
        keys, inverse, counts = torch.unique(key, return_inverse=True, return_counts=True)
        first = torch.empty_like(keys).scatter_(
            0, inverse, torch.arange(inverse.numel(), device=key.device)
        )
        faces = rows[first]
    else:  # keys would overflow int64 (tets above ~1.6M vertices, 4-simplices above ~46k)
        faces, inverse, counts = torch.unique(rows, dim=0, return_inverse=True, return_counts=True)
    return Facets(faces, counts, inverse.reshape(k, S).T.contiguous())


def repeats_a_vertex(simplices: Tensor) -> Tensor:
    """(S,) bool: the simplices that list a vertex twice (no orientation, no proper facets)."""
    s = simplices.sort(dim=1).values
    return (s[:, 1:] == s[:, :-1]).any(dim=1)


def boundary_facets(simplices: Tensor) -> Tensor:
    """(F, n) sorted vertex indices of the facets that belong to exactly one simplex; simplices
    that repeat a vertex are left out (their facets are their own edges twice and a loop)."""
    f = simplex_facets(simplices[~repeats_a_vertex(simplices)])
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
    pairs, _, _ = _manifold_pairs(simplex_facets(simplices), S)
    count, labels = connected_components(pairs, S)
    return count, torch.from_numpy(labels.astype(np.int64))


def _manifold_pairs(f: Facets, S: int) -> tuple[Tensor, Tensor, Tensor]:
    """The two simplices of every manifold facet (P, 2), their local vertices opposite it
    (P, 2) and the facets' indices (P,), on the CPU."""
    k = f.of_simplex.shape[1]
    owner = torch.arange(S).repeat(k)  # a-major, as f.of_simplex.T
    local = torch.arange(k).repeat_interleave(S)
    facet = f.of_simplex.T.reshape(-1).cpu()
    manifold = f.counts.cpu()[facet] == 2
    order = torch.argsort(facet[manifold], stable=True)
    pairs = owner[manifold][order].reshape(-1, 2)
    opposite = local[manifold][order].reshape(-1, 2)
    return pairs, opposite, facet[manifold][order][::2]


def induced_signs(simplices: Tensor) -> Tensor:
    """(S, n + 1) int64 in {-1, +1}: the orientation each simplex induces on its facets.

    The boundary of the oriented simplex ``[v_0 .. v_n]`` is ``sum_a (-1)^a [v_0 .. v_n without
    v_a]``; entry (s, a) is that sign times the parity of the permutation that sorts the facet
    opposite v_a (facets are stored sorted, ``simplex_facets``). Two simplices sharing a facet are
    oriented consistently when they induce opposite signs on it.
    """
    S, k = simplices.shape
    out = torch.empty((S, k), dtype=torch.int64)
    s = simplices.detach().cpu()
    for a in range(k):
        rest = s[:, [j for j in range(k) if j != a]]
        inversions = torch.zeros(S, dtype=torch.int64)
        for p in range(k - 1):
            for q in range(p + 1, k - 1):
                inversions += rest[:, p] > rest[:, q]
        out[:, a] = (1 - 2 * (inversions % 2)) * (-1) ** a
    return out


class Orientation(NamedTuple):
    """A consistent orientation of a mesh's simplices, where one exists (``orient``).

    Attributes:
        flips: (S,) bool, the simplices to reverse (swap two vertices).
        orientable: (S,) bool, whether the simplex's component (across manifold facets) is
            orientable; non-orientable components are oriented along a spanning tree.
        component: (S,) int64 component label (across manifold facets).
        conflicts: (F,) bool over ``facets.faces``: facets where the oriented simplices still
            disagree (the seam of a non-orientable component) or that are not manifold (more than
            two simplices); boundary facets are not conflicts.
        facets: the mesh's ``Facets``.
    """

    flips: Tensor
    orientable: Tensor
    component: Tensor
    conflicts: Tensor
    facets: Facets


def orient(simplices: Tensor, weights: Tensor | None = None) -> Orientation:
    """Orient every orientable component consistently, keeping the orientation that most of it
    already has.

    A non-orientable component (a Moebius strip) is oriented along a spanning tree of its
    adjacency that crosses as few of the input's disagreements as it can (``conflicts`` then
    marks one seam; a consistently wound strip keeps its winding). Simplices that repeat a
    vertex have no orientation: they are left as given (not flipped,
    ``orientable`` False, a component of their own each) and the others are oriented without
    them. Components are those of ``simplex_components`` (across manifold facets). Each orientable
    component has two consistent orientations; the one whose simplices kept as given weigh more
    is chosen (``weights`` (S,), e.g. areas; default 1 each; a tie goes to the orientation of
    the component's first simplex in the double cover's labelling, deterministic), so a
    consistently oriented input is returned unchanged. Method: the components of the
    orientation double cover (a node per simplex and orientation, linked across every manifold
    facet to the neighbour's node that agrees), one sparse graph search.
    """
    S = simplices.shape[0]
    repeated = repeats_a_vertex(simplices).cpu()
    if bool(repeated.any()):  # such a simplex lists its own facets twice: leave it out
        keep = (~repeated).nonzero()[:, 0]
        sub = orient(
            simplices[keep.to(simplices.device)], None if weights is None else weights[keep]
        )
        return _with_repeated(sub, keep, S, simplices.device)
    f = simplex_facets(simplices)
    pairs, opposite, facet = _manifold_pairs(f, S)
    signs = induced_signs(simplices)
    si = signs[pairs[:, 0], opposite[:, 0]]
    sj = signs[pairs[:, 1], opposite[:, 1]]
    agree = si != sj  # consistent as given
    i, j = pairs[:, 0], pairs[:, 1]
    # node s: simplex s as given, node S + s: reversed
    edges = torch.cat(
        [
            torch.stack([i, torch.where(agree, j, j + S)], 1),
            torch.stack([i + S, torch.where(agree, j + S, j)], 1),
        ]
    )
    _, cover = connected_components(edges, 2 * S)
    given, reversed_ = cover[:S], cover[S:]
    orientable = given != reversed_
    w = np.ones(S) if weights is None else weights.detach().cpu().double().numpy()
    weight = np.bincount(given, weights=w, minlength=2 * S)
    keep = (weight[given] > weight[reversed_]) | (
        (weight[given] == weight[reversed_]) & (given < reversed_)
    )
    flip = orientable & ~keep
    component = torch.from_numpy(np.minimum(given, reversed_).astype(np.int64))
    _, component = torch.unique(component, return_inverse=True)
    if not orientable.all():
        flip[~orientable] = _tree_orientation(
            i.numpy(), j.numpy(), agree.numpy(), ~orientable, component.numpy(), w
        )[~orientable]
    flips = torch.from_numpy(flip)
    oriented = torch.where(flips[:, None], -signs, signs)
    still = oriented[i, opposite[:, 0]] == oriented[j, opposite[:, 1]]
    conflicts = f.counts.cpu() > 2
    conflicts[facet[still]] = True
    dev = simplices.device
    return Orientation(
        flips.to(dev),
        torch.from_numpy(orientable).to(dev),
        component.to(dev),
        conflicts.to(dev),
        f,
    )


def _tree_orientation(
    i: np.ndarray,
    j: np.ndarray,
    agree: np.ndarray,
    mask: np.ndarray,
    component: np.ndarray,
    weights: np.ndarray,
) -> np.ndarray:
    """(S,) flips that make the simplices of ``mask`` (non-orientable components) agree across
    every edge of a spanning tree of their manifold adjacency (pairs i, j, consistent as given
    where ``agree``), so that disagreements are left on a seam rather than wherever the input's
    orientation changes; per component the choice that flips the smaller weight. Parities to
    the root by pointer jumping (log of the tree depth passes)."""
    S = mask.shape[0]
    both = mask[i] & mask[j] & (i != j)
    i, j, odd = i[both], j[both], (~agree[both]).astype(np.int64)
    lo, hi = np.minimum(i, j), np.maximum(i, j)  # one entry per pair (two simplices may share
    _, first = np.unique(lo * (S + 1) + hi, return_index=True)  # two facets): the first's parity
    i, j, odd = lo[first], hi[first], odd[first]
    root = S  # a virtual node linked to the first simplex of every component
    firsts = np.unique(component[mask], return_index=True)[1]
    starts = np.flatnonzero(mask)[firsts]
    rows = np.concatenate([i, np.full(starts.size, root)])
    cols = np.concatenate([j, starts])
    # a minimum spanning tree that crosses as few of the input's disagreements as it can (cost
    # 2 against 1): where the input is consistent but for a seam, nothing is flipped
    cost = np.concatenate([1 + odd, np.ones(starts.size, dtype=np.int64)])
    tree = minimum_spanning_tree(sp.csr_matrix((cost, (rows, cols)), shape=(S + 1, S + 1)))
    graph = tree + tree.T
    order, pred = breadth_first_order(graph, root, directed=True, return_predecessors=True)
    anc = np.where(pred >= 0, pred, root)
    anc[root] = root
    acc = np.zeros(S + 1, dtype=np.int64)
    reached = order[1:]
    acc[reached] = np.asarray(graph[anc[reached], reached]).ravel().astype(np.int64) - 1
    while (anc != root).any():
        acc = acc ^ acc[anc]
        anc = anc[anc]
    flip = acc[:S].astype(bool) & mask
    for c in np.unique(component[mask]):
        members = mask & (component == c)
        if weights[members & flip].sum() > weights[members & ~flip].sum():
            flip[members] = ~flip[members]
    return flip


def _with_repeated(sub: Orientation, keep: Tensor, S: int, device: torch.device) -> Orientation:
    """``orient``'s result for all S simplices from the one of the simplices ``keep`` (those
    without a repeated vertex); the facets are those of the kept simplices."""
    flips = torch.zeros(S, dtype=torch.bool)
    orientable = torch.zeros(S, dtype=torch.bool)
    count = int(sub.component.max()) + 1 if sub.component.numel() else 0
    component = torch.arange(count, count + S, dtype=torch.int64)
    flips[keep] = sub.flips.cpu()
    orientable[keep] = sub.orientable.cpu()
    component[keep] = sub.component.cpu()
    _, component = torch.unique(component, return_inverse=True)
    return Orientation(
        flips.to(device), orientable.to(device), component.to(device), sub.conflicts, sub.facets
    )
