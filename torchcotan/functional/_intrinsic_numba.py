"""Compiled combinatorics of intrinsic triangulations: the tufted cover's gluing and edge flips.

Halfedge arrays: ``tail[h]`` the vertex a halfedge starts at, ``nxt[h]`` the next halfedge of its
face, ``twin[h]`` the opposite halfedge, ``eid[h]`` its edge; ``elen[e]`` the edge lengths. Faces
are the ``nxt`` cycles (triangles). Every edge has exactly two halfedges (the meshes given here
are closed: tufted covers, or manifold meshes whose boundary halfedges have ``twin = -1``).
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np


@nb.njit(cache=True)
def glue_cover(front_he, edge_ptr, along, other, twin):  # type: ignore[no-untyped-def]
    """Glue the sheets of the tufted cover around every input edge (Sharp & Crane 2020).

    ``front_he[edge_ptr[e]:edge_ptr[e + 1]]`` are the front halfedges along input edge e in
    their angular order, ``along[h]`` whether halfedge h runs along its edge's canonical
    direction, ``other[h]`` its copy on the other sheet. Consecutive faces are glued, front to
    back as orientation requires, so that every cover edge has two halfedges.
    """
    E = edge_ptr.shape[0] - 1
    for e in range(E):
        lo, hi = edge_ptr[e], edge_ptr[e + 1]
        count = hi - lo
        curr = front_he[lo]
        if not along[curr]:
            curr = other[curr]
        for i in range(count):
            nxt = front_he[lo + (i + 1) % count]
            if along[curr] == along[nxt]:
                nxt = other[nxt]
            twin[curr] = nxt
            twin[nxt] = curr
            curr = other[nxt]


@nb.njit(cache=True, inline="always")
def _area(a, b, c):  # type: ignore[no-untyped-def]
    s = 0.5 * (a + b + c)
    arg = s * (s - a) * (s - b) * (s - c)
    return math.sqrt(arg) if arg > 0.0 else 0.0


@nb.njit(cache=True, inline="always")
def _half_cot(l_ij, l_jk, l_ki):  # type: ignore[no-untyped-def]
    """Half the cotangent of the angle opposite edge ij (Heron's area; inf for zero area)."""
    area = _area(l_ij, l_jk, l_ki)
    num = -l_ij * l_ij + l_jk * l_jk + l_ki * l_ki
    if area == 0.0:
        return math.copysign(math.inf, num) if num != 0.0 else 0.0
    return num / (4.0 * area) / 2.0


@nb.njit(cache=True, inline="always")
def flipped_length(l01, l12, l23, l30, l02):  # type: ignore[no-untyped-def]
    """The length of the other diagonal of the quad 0-1-2-3 laid out in the plane
    (diagonal 0-2 of length l02; triangles 0-1-2 and 0-2-3)."""
    # p3 = (0, 0), p0 = (l30, 0); p2 with |p2 - p0| = l02, |p2 - p3| = l23; p1 with
    # |p1 - p0| = l01, |p1 - p2| = l12, each on the counter-clockwise side
    x2, y2 = _layout(0.0, 0.0, l30, 0.0, l02, l23)
    x1, y1 = _layout(x2, y2, l30, 0.0, l01, l12)
    return math.sqrt(x1 * x1 + y1 * y1)


@nb.njit(cache=True, inline="always")
def _layout(ax, ay, bx, by, l_bc, l_ca):  # type: ignore[no-untyped-def]
    """C with |C - B| = l_bc and |C - A| = l_ca, counter-clockwise of A -> B."""
    dx, dy = bx - ax, by - ay
    l_ab = math.sqrt(dx * dx + dy * dy)
    h = 2.0 * _area(l_ab, l_bc, l_ca) / l_ab
    w = (l_ab * l_ab - l_bc * l_bc + l_ca * l_ca) / (2.0 * l_ab)
    ux, uy = dx / l_ab, dy / l_ab
    return ax + w * ux - h * uy, ay + w * uy + h * ux


@nb.njit(cache=True)
def flip_to_delaunay(tail, nxt, twin, eid, elen, eps, max_flips):  # type: ignore[no-untyped-def]
    """Flip edges until every edge's cotan weight is >= -eps (the intrinsic Delaunay condition).

    A queue of all edges, then of the four edges around every flip (as geometry-central's
    ``flipToDelaunay``); boundary edges (``twin = -1``) and edges at a degree-one vertex are not
    flipped. Modifies tail, nxt and elen in place.

    Returns:
        (flips, records (flips, 6)): for every flip in order, the flipped edge, the four edges
        around it (a1, a2, b1, b2 in ``flipped_length``'s order 01, 12, 23, 30) and 0.
    """
    H = tail.shape[0]
    E = elen.shape[0]
    rep = np.full(E, -1, dtype=np.int64)
    for h in range(H):
        if rep[eid[h]] < 0:
            rep[eid[h]] = h
    queue = np.empty(E + 4 * max_flips + 4, dtype=np.int64)
    in_queue = np.ones(E, dtype=np.bool_)
    head, size = 0, 0
    for e in range(E):
        queue[size] = e
        size += 1
    records = np.empty((max_flips, 6), dtype=np.int64)
    flips = 0
    while head < size and flips < max_flips:
        e = queue[head]
        head += 1
        in_queue[e] = False
        h = rep[e]
        t = twin[h]
        if t < 0:
            continue
        a1 = nxt[h]
        a2 = nxt[a1]
        b1 = nxt[t]
        b2 = nxt[b1]
        w = _half_cot(elen[eid[h]], elen[eid[a1]], elen[eid[a2]]) + _half_cot(
            elen[eid[t]], elen[eid[b1]], elen[eid[b2]]
        )
        if not w < -eps:
            continue
        if a1 == t or b1 == h:  # a degree-one vertex
            continue
        new = flipped_length(elen[eid[a1]], elen[eid[a2]], elen[eid[b1]], elen[eid[b2]], elen[e])
        if not math.isfinite(new):
            continue
        vc = tail[a2]
        vd = tail[b2]
        nxt[h] = b2
        nxt[b2] = a1
        nxt[a1] = h
        nxt[t] = a2
        nxt[a2] = b1
        nxt[b1] = t
        tail[h] = vc
        tail[t] = vd
        records[flips, 0] = e
        records[flips, 1] = eid[a1]
        records[flips, 2] = eid[a2]
        records[flips, 3] = eid[b1]
        records[flips, 4] = eid[b2]
        records[flips, 5] = 0
        elen[e] = new
        flips += 1
        for g in (a1, a2, b1, b2):
            ge = eid[g]
            if not in_queue[ge]:
                queue[size] = ge
                size += 1
                in_queue[ge] = True
    return flips, records[:flips]


@nb.njit(cache=True)
def faces_of(tail, nxt, eid):  # type: ignore[no-untyped-def]
    """The triangles: (F, 3) vertices and (F, 3) edges in simplex_edge_order (01, 02, 12)."""
    H = tail.shape[0]
    seen = np.zeros(H, dtype=np.bool_)
    F = H // 3
    verts = np.empty((F, 3), dtype=np.int64)
    edges = np.empty((F, 3), dtype=np.int64)
    f = 0
    for h in range(H):
        if seen[h]:
            continue
        h1 = nxt[h]
        h2 = nxt[h1]
        seen[h] = seen[h1] = seen[h2] = True
        verts[f, 0] = tail[h]
        verts[f, 1] = tail[h1]
        verts[f, 2] = tail[h2]
        edges[f, 0] = eid[h]  # v0 -> v1
        edges[f, 1] = eid[h2]  # v2 -> v0
        edges[f, 2] = eid[h1]  # v1 -> v2
        f += 1
    return verts[:f], edges[:f]


@nb.njit(cache=True)
def flip_levels(records, num_edges):  # type: ignore[no-untyped-def]
    """The level of every flip, such that replaying the levels in order, each level's flips
    together (all reads first, then all writes), gives the sequential result: a flip comes after
    the flips that wrote the edges it reads, and no earlier than the readers of the value it
    overwrites."""
    written = np.zeros(num_edges, dtype=np.int64)  # level of the last write
    readers = np.zeros(num_edges, dtype=np.int64)  # highest level that read the current value
    levels = np.empty(records.shape[0], dtype=np.int64)
    for i in range(records.shape[0]):
        lev = 0
        for j in range(5):
            lev = max(lev, written[records[i, j]])
        lev = max(lev + 1, readers[records[i, 0]])
        levels[i] = lev
        for j in range(5):
            readers[records[i, j]] = max(readers[records[i, j]], lev)
        written[records[i, 0]] = lev
        readers[records[i, 0]] = 0
    return levels
