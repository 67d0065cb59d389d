"""Robust operators for real meshes: intrinsic mollification (any n), intrinsic Delaunay
triangulations, the tufted cover, and ``robust_laplacian`` (Sharp & Crane 2020, differentiable).

The combinatorics (the cover's gluing, which edges flip) are decided in the forward pass from the
current lengths and held fixed; every length is then a differentiable function of the input
(positions or squared lengths), so gradients flow through the mollification and through every
flip. See docs/MATH.md.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
import torch
from torch import Tensor

from .._checks import as_real, check_simplices, check_sq_lengths
from ..kernels.edges import squared_edge_lengths_unchecked
from ..simplex_mesh import SimplexMesh
from ..topology import orient
from . import _intrinsic_numba as nbi

DELAUNAY_EPS = 1e-6  # an edge is flipped when its cotan weight is below -DELAUNAY_EPS


# ----------------------------------------------------------------------------- mollification
def intrinsic_mollification(
    sq_lengths: Tensor, simplices: Tensor | SimplexMesh, factor: float = 1e-5
) -> Tensor:
    """The smallest uniform change of the edge lengths that gives every simplex a margin.

    Triangles (n = 2), Sharp & Crane's rule: with ``delta = factor * mean edge length`` (over
    the unique edges), ``eps = max(0, max over the corners of l_c - l_a - l_b + delta)`` is added
    to every edge length, so that every triangle inequality holds with a margin of at least
    delta.

    Other n, the rule of this library: adding ``eps`` to every *squared* length adds
    ``eps / 2 (I + 1 1^T)`` to the Gram matrix ``G_ab = (l_0a^2 + l_0b^2 - l_ab^2) / 2`` of every
    simplex (for any choice of its base vertex 0), and ``I + 1 1^T`` has smallest eigenvalue
    ``c = 1`` (``c = 2`` for n = 1). By Weyl's inequality the smallest eigenvalue of every Gram
    matrix then grows by at least ``c eps / 2``, so
    ``eps = max(0, 2 / c * max over simplices (delta^2 - lambda_min(G)))`` (G with base the
    simplex's first vertex) is the smallest uniform change with which every simplex has
    ``lambda_min(G) >= delta^2``; then ``det G >= delta^(2n) > 0``: no simplex is degenerate, by
    a margin relative to the mesh's scale. One eps serves the whole mesh, and a mesh that already
    has the margin is returned unchanged. For triangles this differs from Sharp & Crane's rule
    (used there for the reference's sake).

    Args:
        sq_lengths: (S, P) or (B, S, P) squared lengths per simplex in ``simplex_edge_order(n)``.
        simplices: (S, n + 1) (or a ``SimplexMesh``), for the unique edges.
        factor: delta relative to the mean edge length, >= 0.

    Returns:
        Squared lengths of the same shape, differentiable w.r.t. sq_lengths.
    """
    mesh = simplices if isinstance(simplices, SimplexMesh) else SimplexMesh(simplices)
    value = as_real(factor)
    if value is None or not (value >= 0 and math.isfinite(value)):
        raise ValueError(f"factor must be a finite float >= 0, got {factor!r}")
    factor = value
    sq, batched = check_sq_lengths(sq_lengths, mesh.num_simplices, mesh.n)
    if sq.shape[1] == 0 or factor == 0:
        return sq_lengths
    deficit, lengths = _deficits(sq, mesh, factor)  # (B, S): > 0 where the margin is missing
    eps = deficit.amax(-1).clamp_min(0.0)  # (B,)
    if mesh.n == 2:
        # exactly the input where no change is needed (squaring a square root rounds)
        out = torch.where(eps[:, None, None] > 0, (lengths + eps[:, None, None]) ** 2, sq)
    else:
        out = sq + eps[:, None, None]
    return out if batched else out[0]


def _deficits(sq: Tensor, mesh: SimplexMesh, factor: float) -> tuple[Tensor, Tensor]:
    """(B, S) the change each simplex needs (its part of the mollification's eps; <= 0 where
    the margin is there), and the lengths (B, S, P)."""
    lengths = _safe_sqrt(sq)
    delta = factor * _mean_edge(lengths, mesh)  # (B,)
    if mesh.n == 2:
        l01, l12, l02 = lengths[..., 0], lengths[..., 2], lengths[..., 1]
        worst = torch.stack([l01 - l12 - l02, l12 - l01 - l02, l02 - l01 - l12], -1).amax(-1)
        return worst + delta[:, None], lengths
    c = 2.0 if mesh.n == 1 else 1.0
    return 2.0 / c * (delta[:, None] ** 2 - _smallest_gram_eigenvalues(sq, mesh.n)), lengths


def unmargined_simplices(
    sq_lengths: Tensor, simplices: Tensor | SimplexMesh, factor: float = 1e-5
) -> Tensor:
    """(S,) bool: the simplices without the margin ``intrinsic_mollification`` gives (those
    that make its eps positive)."""
    mesh = simplices if isinstance(simplices, SimplexMesh) else SimplexMesh(simplices)
    sq, _ = check_sq_lengths(sq_lengths, mesh.num_simplices, mesh.n)
    if sq.shape[1] == 0:
        return torch.zeros(0, dtype=torch.bool, device=sq.device)
    return (_deficits(sq, mesh, factor)[0] > 0)[0]


def _safe_sqrt(x: Tensor) -> Tensor:
    return torch.sqrt(x.clamp_min(torch.finfo(x.dtype).tiny))


def _mean_edge(lengths: Tensor, mesh: SimplexMesh) -> Tensor:
    """(B,) the mean length over the unique edges (each counted once)."""
    E = mesh.num_edges
    flat = mesh.pair_edges.reshape(-1)
    first = torch.full((E + 1,), flat.numel(), dtype=torch.int64, device=flat.device)
    first = first.scatter_reduce(0, flat, torch.arange(flat.numel(), device=flat.device), "amin")
    pick = first[:E]
    return lengths.reshape(lengths.shape[0], -1)[:, pick].mean(-1)


def _smallest_gram_eigenvalues(sq: Tensor, n: int) -> Tensor:
    """(B, S): the smallest eigenvalue of every simplex's Gram matrix (base vertex 0).

    Positive exactly for non-degenerate simplices, whatever the base; the base is fixed (not the
    minimum over bases) so that the value is a smooth function of the lengths: on a nearly flat
    simplex every base gives a nearly zero value, and a minimum over them would not be.
    """
    pidx = [[0] * (n + 1) for _ in range(n + 1)]
    p = 0
    for a in range(n + 1):
        for b in range(a + 1, n + 1):
            pidx[a][b] = pidx[b][a] = p
            p += 1
    rows = []
    for i in range(1, n + 1):
        row = []
        for j in range(1, n + 1):
            lab = sq[..., pidx[i][j]] if i != j else torch.zeros_like(sq[..., 0])
            row.append(0.5 * (sq[..., pidx[0][i]] + sq[..., pidx[0][j]] - lab))
        rows.append(torch.stack(row, -1))
    G = torch.stack(rows, -2)
    return torch.linalg.eigvalsh(G.double())[..., 0].to(sq.dtype)


# ----------------------------------------------------------------------------- triangulations
class IntrinsicTriangulation(NamedTuple):
    """A triangulation given by edge lengths: what ``intrinsic_delaunay`` returns.

    Attributes:
        faces: (F, 3) int64 vertex indices (of the input's vertices; a face may repeat a vertex
            and two faces may share two vertices without sharing an edge: intrinsic
            triangulations allow both).
        sq_lengths: (F, 3) or (B, F, 3) squared lengths in ``simplex_edge_order(2)``,
            differentiable w.r.t. the input.
        num_verts: V.
        flips: how many edges were flipped.
        cover: whether ``faces`` are a tufted cover (two sheets: operators are halved).
    """

    faces: Tensor
    sq_lengths: Tensor
    num_verts: int
    flips: int
    cover: bool


def _lengths_of(
    x: Tensor, faces: Tensor, lengths: bool | None = None
) -> tuple[Tensor, Tensor | None, bool]:
    """(squared lengths (B, F, 3), positions (B, V, m) or None, batched) from either input.

    Per-face squared lengths are (F, 3) or (B, F, 3); positions (V, m) or (B, V, m) with V above
    every index. When a tensor fits both (V = F, m = 3), ``lengths`` must say which it is.
    """
    if not isinstance(x, Tensor) or not x.is_floating_point():
        raise TypeError(
            "expected a floating tensor of positions (V, m) or squared lengths (F, 3), got "
            f"{type(x).__name__ if not isinstance(x, Tensor) else x.dtype}"
        )
    F = faces.shape[0]
    needed = int(faces.max()) + 1 if faces.numel() else 0
    fits_sq = x.ndim in (2, 3) and tuple(x.shape[-2:]) == (F, 3)
    fits_pos = x.ndim in (2, 3) and x.shape[-2] >= needed and x.shape[-1] >= 2
    if lengths is None:
        if fits_sq and fits_pos:
            raise ValueError(
                f"a tensor of shape {tuple(x.shape)} could be positions or squared lengths of "
                f"these {F} faces: pass lengths=True or lengths=False"
            )
        lengths = fits_sq
    if lengths:
        sq, batched = check_sq_lengths(x, F, 2)
        return sq, None, batched
    if x.ndim in (2, 3) and x.shape[-2] >= needed and x.shape[-1] < 2:
        raise ValueError(
            f"positions of triangles need m >= 2 coordinates, got shape {tuple(x.shape)} "
            f"(m = {x.shape[-1]})"
        )
    if not fits_pos:
        raise ValueError(
            f"expected positions (V, m) with V > {needed - 1} (the faces' largest index) or "
            f"squared lengths ({F}, 3), got {tuple(x.shape)}"
        )
    batched = x.ndim == 3
    v = x if batched else x[None]
    if not bool(torch.isfinite(v).all()):
        raise ValueError("positions must be finite, got NaN or Inf")
    return squared_edge_lengths_unchecked(v, faces), v, batched


def _edge_table(faces: Tensor, V: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Unique undirected edges of the faces' halfedges: (edge of halfedge (3F,), along (3F,),
    lo (E,), hi (E,)); halfedge 3 f + j runs from corner j to corner j + 1."""
    f = faces.cpu().numpy()
    tails = f.reshape(-1)
    tips = f[:, [1, 2, 0]].reshape(-1)
    lo, hi = np.minimum(tails, tips), np.maximum(tails, tips)
    keys = lo * V + hi
    uniq, inv = np.unique(keys, return_inverse=True)
    return inv.astype(np.int64), tails == uniq[inv] // V, uniq // V, uniq % V


def _halfedge_lengths(sq: Tensor) -> Tensor:
    """(B, 3F) squared lengths of the halfedges 3 f + j (corner j -> j + 1)."""
    # sq in simplex_edge_order(2): (0,1), (0,2), (1,2); halfedges 0->1, 1->2, 2->0
    return sq[..., [0, 2, 1]].reshape(sq.shape[0], -1)


def _check_given_lengths(sq: Tensor, elen: Tensor, first: np.ndarray, second: np.ndarray) -> None:
    """Squared lengths given per face must describe one triangle mesh: the two faces of an
    edge give it the same length and every face satisfies the triangle inequality, both to the
    dtype's rounding (needles and collinear faces are kept)."""
    d = sq.detach()
    eps = torch.finfo(d.dtype).eps
    a, b = elen.detach()[:, first], elen.detach()[:, second]
    differ = (a - b).abs() > max(1e-6, 64 * eps) * torch.maximum(a, b)
    if bool(differ.any()):
        flat = int(differ.reshape(-1).nonzero()[0, 0])
        i, batch = flat % len(first), flat // len(first)
        where = f" of batch {batch}" if d.shape[0] > 1 else ""
        raise ValueError(
            f"the squared lengths disagree on {int(differ.sum())} edges shared by two faces (e.g. "
            f"{float(a.reshape(-1)[flat]):.6g} in face {int(first[i]) // 3} and "
            f"{float(b.reshape(-1)[flat]):.6g} in face {int(second[i]) // 3}{where}): an edge "
            "has one length"
        )
    length = d.clamp_min(0).sqrt()
    longest = length.max(-1).values
    slack = length.sum(-1) - 2 * longest  # < 0: no triangle has these sides
    broken = slack < -16 * eps * longest
    if bool(broken.any()):
        flat = int(broken.reshape(-1).nonzero()[0, 0])
        where = f" of batch {flat // d.shape[-2]}" if d.shape[0] > 1 else ""
        raise ValueError(
            f"{int(broken.sum())} faces have squared lengths that no triangle has (the triangle "
            f"inequality fails, e.g. face {flat % d.shape[-2]}{where}: "
            f"{[round(float(x), 6) for x in d.reshape(-1, 3)[flat]]})"
        )


def intrinsic_delaunay(
    sq_lengths_or_verts: Tensor,
    faces: Tensor,
    *,
    eps: float = DELAUNAY_EPS,
    lengths: bool | None = None,
) -> IntrinsicTriangulation:
    """Flip the edges of a triangle mesh until it is intrinsically Delaunay.

    An edge is flipped while its cotan weight ``(cot a + cot b) / 2`` is below ``-eps``; the
    new edge's length is that of the other diagonal of the two triangles laid out in the plane
    (a function of the five old lengths, so gradients flow through every flip; which edges flip is
    decided in the forward pass). Boundary edges are never flipped. Every off-diagonal entry of the
    result's L is then <= ``eps`` in magnitude of the wrong sign (``cotan_laplacian_intrinsic`` of
    the result, or ``robust_laplacian``).

    Args:
        sq_lengths_or_verts: positions (V, m) or squared lengths (F, 3) / (B, F, 3) per face in
            ``simplex_edge_order(2)`` (one length per edge: the faces sharing an edge agree).
        faces: (F, 3) with every edge in at most two faces (``tufted_cover`` for others), of
            an orientable surface: inconsistently wound faces are reversed first (in each
            component, those against the winding most of its faces have), so the result's
            faces are consistently wound.
        eps: the flip tolerance on the cotan weight.
        lengths: whether the first argument holds squared lengths (only needed when its shape
            fits both readings).

    Returns:
        ``IntrinsicTriangulation`` with the flipped faces and lengths.
    """
    faces = check_simplices(faces)
    if faces.shape[1] != 3:
        raise ValueError(f"faces must have shape (F, 3), got {tuple(faces.shape)}")
    eps = _check_flip_eps(eps)
    sq, pos, batched = _lengths_of(sq_lengths_or_verts, faces, lengths)
    V = pos.shape[1] if pos is not None else (int(faces.max()) + 1 if faces.numel() else 0)
    edge_of, along, _, _ = _edge_table(faces, V)
    counts = np.bincount(edge_of)
    if (counts > 2).any():
        raise ValueError(
            f"faces have {int((counts > 2).sum())} edges in more than two faces (non-manifold): "
            "use tufted_cover (or robust_laplacian) for such meshes"
        )
    # an edge's two halfedges run the same way where the winding disagrees: orient first
    same_way = np.bincount(edge_of, weights=along.astype(np.float64)) != 1.0
    if bool((same_way & (counts == 2)).any()):
        faces, sq = _consistently_wound(faces, sq)  # the halfedges of reversed faces turn
        edge_of, _, _, _ = _edge_table(faces, V)
    H = 3 * faces.shape[0]
    order = np.argsort(edge_of, kind="stable")
    twin = np.full(H, -1, dtype=np.int64)
    first = order[:-1][edge_of[order[:-1]] == edge_of[order[1:]]]
    second = order[1:][edge_of[order[:-1]] == edge_of[order[1:]]]
    twin[first], twin[second] = second, first
    elen0 = _halfedge_lengths(sq)  # (B, H), per halfedge; edge e's length from its first one
    if pos is None:
        _check_given_lengths(sq, elen0, first, second)
    pick = np.zeros(int(edge_of.max()) + 1 if H else 0, dtype=np.int64)
    pick[edge_of[::-1]] = np.arange(H)[::-1]
    tail = faces.cpu().numpy().reshape(-1).copy()
    nxt = (np.arange(H) // 3) * 3 + (np.arange(H) % 3 + 1) % 3
    return _flip(tail, nxt, twin, edge_of, elen0[:, torch.from_numpy(pick)], V, eps, batched, False)


def tufted_cover(
    sq_lengths_or_verts: Tensor, faces: Tensor, *, lengths: bool | None = None
) -> tuple[Tensor, Tensor, np.ndarray, np.ndarray]:
    """The intrinsic tufted cover of a triangle mesh (Sharp & Crane 2020).

    Every face is doubled into a front and a back copy (opposite orientations); around every
    edge the copies are glued in the angular order of the faces about the edge (by positions when
    they are given; the faces' order otherwise), front to back as orientation requires, so that
    every edge of the cover belongs to exactly two triangles: an oriented, edge-manifold, closed
    surface with the input's edge lengths, whatever the input (non-manifold edges and vertices,
    boundaries, inconsistent orientation). A manifold, oriented input with no boundary gives two
    disjoint copies of itself.

    Returns:
        (faces (2F, 3) int64, squared lengths of the cover's edges (B, E'), and the cover's
        halfedge arrays (twin (6F,), edge of halfedge (6F,)) for ``intrinsic_delaunay``-style
        flipping). The cover's faces 0..F-1 are the input's, F..2F-1 their reversed copies.
    """
    faces = check_simplices(faces)
    if faces.shape[1] != 3:
        raise ValueError(f"faces must have shape (F, 3), got {tuple(faces.shape)}")
    sq, pos, _ = _lengths_of(sq_lengths_or_verts, faces, lengths)
    cover_faces, elen, twin, eid, _ = _cover(faces, sq, pos)
    return cover_faces, elen, twin, eid


def _edge_normal_plane(axis: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Orthonormal (b1, b2) (E, m) orthogonal to the unit ``axis`` (E, m), m >= 3, in which the
    faces around a non-manifold edge are ordered by angle: in R^3 the plane orthogonal to the
    edge (b2 = axis x b1); beyond, the plane that the first two suitable coordinate axes span
    after removing the edge direction (one fixed choice per edge, so every face around it
    is ordered in the same plane)."""
    E, m = axis.shape
    eye = np.eye(m)
    ref = np.where(np.abs(axis[:, :1]) < 0.9, eye[0], eye[1])
    b1 = ref - (ref * axis).sum(1, keepdims=True) * axis
    b1 /= np.linalg.norm(b1, axis=1, keepdims=True)
    if m == 3:
        return b1, np.cross(axis, b1)
    # the coordinate axis least along axis and b1, made orthogonal to both
    rest = np.abs(axis) + np.abs(b1)
    rest[np.arange(E), np.argmax(np.abs(ref), axis=1)] = np.inf
    ref2 = eye[np.argmin(rest, axis=1)]
    b2 = ref2 - (ref2 * axis).sum(1, keepdims=True) * axis
    b2 -= (b2 * b1).sum(1, keepdims=True) * b1
    b2 /= np.linalg.norm(b2, axis=1, keepdims=True)
    return b1, b2


def _cover(
    faces: Tensor, sq: Tensor, pos: Tensor | None
) -> tuple[Tensor, Tensor, np.ndarray, np.ndarray, np.ndarray]:
    F = faces.shape[0]
    V = int(faces.max()) + 1 if F else 0
    edge_of, along, lo, hi = _edge_table(faces, V)
    E = lo.shape[0]
    f = faces.cpu().numpy()
    # the front halfedges of every input edge, in angular order around it
    key = np.zeros(3 * F)
    counts = np.bincount(edge_of, minlength=E)
    multi = counts[edge_of] > 2
    if pos is not None and multi.any():
        p = pos[0].detach().to(torch.float64).cpu().numpy()
        if p.shape[1] == 2:  # the plane in R^3: the faces around an edge lie on its two sides
            p = np.concatenate([p, np.zeros((p.shape[0], 1))], 1)
        hs = np.flatnonzero(multi)
        e = edge_of[hs]
        tail, tip = p[lo[e]], p[hi[e]]
        axis = tip - tail
        # a loop edge (a face a, a, a) has no axis: its faces get key 0, not a 0 / 0 warning
        axis /= np.maximum(np.linalg.norm(axis, axis=1, keepdims=True), 1e-300)
        b1, b2 = _edge_normal_plane(axis)
        opposite = f.reshape(-1)[(hs // 3) * 3 + (hs % 3 + 2) % 3]
        out = p[opposite] - tail
        out /= np.maximum(np.linalg.norm(out, axis=1, keepdims=True), 1e-300)
        key[hs] = -np.arctan2((b2 * out).sum(1), (b1 * out).sum(1))  # descending angle
    order = np.lexsort((key, edge_of))
    edge_ptr = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
    # halfedges: front 3 f + j (corner j -> j + 1); back copy of face f is face F + f with
    # corners (v0, v2, v1), whose halfedges 0, 1, 2 reverse front halfedges 2, 1, 0
    H = 6 * F
    back = np.array([2, 1, 0])
    other = np.empty(H, dtype=np.int64)
    front_ids = np.arange(3 * F)
    back_ids = 3 * (F + front_ids // 3) + back[front_ids % 3]
    other[front_ids], other[back_ids] = back_ids, front_ids
    along_all = np.empty(H, dtype=np.bool_)
    along_all[front_ids], along_all[back_ids] = along, ~along
    twin = np.full(H, -1, dtype=np.int64)
    nbi.glue_cover(order.astype(np.int64), edge_ptr, along_all, other, twin)
    # cover edges: one per twin pair; its length is the input edge's
    rep = np.minimum(np.arange(H), twin)
    uniq_rep, eid = np.unique(rep, return_inverse=True)
    source_edge = np.empty(H, dtype=np.int64)  # the input edge of every cover halfedge
    source_edge[front_ids] = edge_of
    source_edge[back_ids] = edge_of[front_ids]
    hl = _halfedge_lengths(sq)  # (B, 3F) squared lengths of the front halfedges
    first_front = np.zeros(E, dtype=np.int64)
    first_front[edge_of[::-1]] = np.arange(3 * F)[::-1]
    edge_sq = hl[:, torch.from_numpy(first_front)]  # (B, E) input edges
    cover_sq = edge_sq[:, torch.from_numpy(source_edge[uniq_rep])]  # (B, E')
    cover_faces = torch.from_numpy(np.concatenate([f, f[:, [0, 2, 1]]]))
    return cover_faces, cover_sq, twin, eid.astype(np.int64), source_edge


def _flip(
    tail: np.ndarray,
    nxt: np.ndarray,
    twin: np.ndarray,
    eid: np.ndarray,
    edge_sq: Tensor,
    V: int,
    eps: float,
    batched: bool,
    cover: bool,
) -> IntrinsicTriangulation:
    """Flip to Delaunay on the first batch element's lengths; replay the flips differentiably."""
    lengths = _safe_sqrt(edge_sq)  # (B, E)
    elen = lengths[0].detach().to(torch.float64).cpu().numpy().copy()
    H = tail.shape[0]
    flips, records = nbi.flip_to_delaunay(tail, nxt, twin, eid, elen, eps, 50 * H + 1000)
    if flips:
        lengths = _replay(lengths, records, nbi.flip_levels(records, elen.shape[0]))
    faces_v, faces_e = nbi.faces_of(tail, nxt, eid)
    sq = lengths[:, torch.from_numpy(faces_e)] ** 2
    return IntrinsicTriangulation(
        torch.from_numpy(faces_v), sq if batched else sq[0], V, int(flips), cover
    )


def _replay(lengths: Tensor, records: np.ndarray, levels: np.ndarray) -> Tensor:
    """The flipped lengths as differentiable functions of the input, one level at a time."""
    order = np.argsort(levels, kind="stable")
    bounds = np.flatnonzero(np.diff(levels[order])) + 1
    for group in np.split(order, bounds):
        r = torch.from_numpy(records[group])
        l01, l12, l23, l30, l02 = (lengths[:, r[:, j]] for j in (1, 2, 3, 4, 0))
        new = _flipped_length(l01, l12, l23, l30, l02)
        lengths = lengths.index_copy(1, r[:, 0].to(lengths.device), new)
    return lengths


def _heron(a: Tensor, b: Tensor, c: Tensor) -> Tensor:
    s = 0.5 * (a + b + c)
    return _safe_sqrt(s * (s - a) * (s - b) * (s - c))


def _flipped_length(l01: Tensor, l12: Tensor, l23: Tensor, l30: Tensor, l02: Tensor) -> Tensor:
    """``_intrinsic_numba.flipped_length`` with torch ops (the same layout, differentiable)."""
    # p3 = 0, p0 = (l30, 0); p2: |p2 - p0| = l02, |p2 - p3| = l23
    h2 = 2.0 * _heron(l30, l02, l23) / l30
    w2 = (l30 * l30 - l02 * l02 + l23 * l23) / (2.0 * l30)
    x2, y2 = w2, h2
    # p1 from A = p2, B = p0: |p1 - p0| = l01, |p1 - p2| = l12
    dx, dy = l30 - x2, -y2
    l_ab = _safe_sqrt(dx * dx + dy * dy)
    h1 = 2.0 * _heron(l_ab, l01, l12) / l_ab
    w1 = (l_ab * l_ab - l01 * l01 + l12 * l12) / (2.0 * l_ab)
    ux, uy = dx / l_ab, dy / l_ab
    x1 = x2 + w1 * ux - h1 * uy
    y1 = y2 + w1 * uy + h1 * ux
    return _safe_sqrt(x1 * x1 + y1 * y1)


def _check_flip_eps(eps: object) -> float:
    value = as_real(eps)
    if value is None:
        raise TypeError(f"eps (the flip tolerance on cotan weights) must be a float, got {eps!r}")
    if not (value >= 0 and math.isfinite(value)):
        raise ValueError(
            f"eps (the flip tolerance on cotan weights) must be a finite float >= 0, got {eps!r}"
        )
    return float(value)


def _consistently_wound(faces: Tensor, sq: Tensor) -> tuple[Tensor, Tensor]:
    """Faces (F, 3) reversed where their component's orientation needs it (``topology.orient``,
    keeping the winding most of each component has) and their squared lengths (B, F, 3)
    permuted to match: the flips walk halfedges, whose twins must run the other way. A
    non-orientable component (a Moebius strip) has no such winding: refused."""
    orientation = orient(faces)
    if bool(orientation.conflicts.any()):
        raise ValueError(
            f"faces form a non-orientable surface ({int(orientation.conflicts.sum())} edges where "
            "no winding agrees, as on a Moebius strip): intrinsic_delaunay needs an orientable "
            "one; robust_laplacian (its tufted cover) takes any"
        )
    flips = orientation.flips.to(faces.device)
    if not bool(flips.any()):
        return faces, sq
    # [a, b, c] -> [a, c, b]: edges (01, 02, 12) become (02, 01, 12)
    faces = torch.where(flips[:, None], faces[:, [0, 2, 1]], faces)
    sq = torch.where(flips.to(sq.device)[:, None], sq[..., [1, 0, 2]], sq)
    return faces, sq


def robust_triangulation(
    verts: Tensor, faces: Tensor, mollify_factor: float = 1e-5, eps: float = DELAUNAY_EPS
) -> IntrinsicTriangulation:
    """Mollification, tufted cover and intrinsic Delaunay flips: the triangulation whose
    cotan operators ``robust_laplacian`` returns (halved, for the cover's two sheets)."""
    faces = check_simplices(faces, verts.shape[-2])
    if faces.shape[1] != 3:
        raise ValueError(
            f"robust operators are for triangle meshes, got faces {tuple(faces.shape)}"
        )
    eps = _check_flip_eps(eps)
    sq, pos, batched = _lengths_of(verts, faces, lengths=False)
    mesh = SimplexMesh(faces, verts.shape[-2])
    sq = intrinsic_mollification(sq, mesh, mollify_factor)
    if not batched:
        sq = sq[None] if sq.ndim == 2 else sq
    cover_faces, edge_sq, twin, eid, _ = _cover(faces, sq, pos)
    H = twin.shape[0]
    tail = cover_faces.numpy().reshape(-1).copy()
    nxt = (np.arange(H) // 3) * 3 + (np.arange(H) % 3 + 1) % 3
    return _flip(tail, nxt, twin, eid, edge_sq, verts.shape[-2], eps, batched, True)


def operators_of(tri: IntrinsicTriangulation) -> tuple[Tensor, Tensor, SimplexMesh]:
    """(edge weights (B, E), lumped masses (B, V), the mesh of the vertex pairs) of an intrinsic
    triangulation: cotan weights and a third of every face's area per corner, halved for a
    tufted cover. Faces that repeat a vertex keep their area (their self-loop edges carry no
    weight in L).

    The weights are ``(l_jk^2 + l_ki^2 - l_ij^2) / (8 A)`` per corner with Heron's area A, the
    formula of the flip test (and of geometry-central's, which the reference uses): on needles,
    where formulas differ at rounding level by much more than their inputs, the two agree.
    Faces of zero area (no mollification, exactly degenerate input) get zero weight and mass.
    """
    sq = tri.sq_lengths if tri.sq_lengths.ndim == 3 else tri.sq_lengths[None]
    side = _safe_sqrt(sq)  # (B, F, 3) in simplex_edge_order(2): 01, 02, 12
    a, b, c = side.unbind(-1)
    half = 0.5 * (a + b + c)
    heron = half * (half - a) * (half - b) * (half - c)  # area^2; <= 0 where degenerate
    ok = heron > 0  # (the clamped square root of _heron is never 0: it cannot tell)
    safe = torch.sqrt(torch.where(ok, heron, 1.0))
    area = safe
    # the weight of pair (a, b) is the cotan at the third corner: opposite sides 01, 02, 12
    local = torch.stack(
        [
            sq[..., 1] + sq[..., 2] - sq[..., 0],
            sq[..., 0] + sq[..., 2] - sq[..., 1],
            sq[..., 0] + sq[..., 1] - sq[..., 2],
        ],
        -1,
    ) / (8.0 * safe[..., None])
    local = torch.where(ok[..., None], local, 0.0)
    area = torch.where(ok, area, 0.0)
    mesh = SimplexMesh(tri.faces, tri.num_verts)
    B = local.shape[0]
    w = local.new_zeros((B, mesh.num_edges + 1))
    w = w.index_add(1, mesh.pair_edges.reshape(-1), local.reshape(B, -1))[:, : mesh.num_edges]
    mass = area.new_zeros((B, tri.num_verts)).index_add(
        1, tri.faces.reshape(-1), (area / 3.0).repeat_interleave(3, dim=1)
    )
    scale = 0.5 if tri.cover else 1.0
    return scale * w, scale * mass, mesh


def robust_laplacian(
    verts: Tensor, faces: Tensor, mollify_factor: float = 1e-5
) -> tuple[Tensor, Tensor]:
    """Sharp & Crane's robust Laplacian of a triangle mesh: ``(L, M)``, differentiable.

    Intrinsic mollification (``intrinsic_mollification``), the tufted cover (``tufted_cover``:
    every edge manifold), intrinsic Delaunay flips (``intrinsic_delaunay``), then the cotan L and
    the lumped (barycentric) mass of that triangulation, halved for the cover's two sheets. L is
    positive semidefinite with every off-diagonal entry <= 0 (up to the flip tolerance); both are
    equal to ``robust_laplacian.mesh_laplacian`` (the C++ reference) on meshes whose faces around
    a non-manifold edge are in a well-defined angular order. Works on non-manifold meshes, meshes
    with needles, zero-area faces, duplicated vertices and faces, inconsistent orientation.

    Args:
        verts: (V, 3) positions (or (V, m), m >= 2); faces: (F, 3).
        mollify_factor: delta of the mollification relative to the mean edge length (0: none).

    Returns:
        L, M: coalesced sparse COO (V, V); M diagonal. Differentiable w.r.t. verts (the
        combinatorics are fixed at the forward pass). A vertex in no face gets ``L_ii = 1`` and
        ``M_ii`` a thousandth of the smallest mass, as in the reference: both stay positive
        definite there, and its eigenvalue lies far above the low spectrum.
    """
    if isinstance(verts, Tensor) and verts.ndim != 2:
        raise ValueError(
            f"robust_laplacian takes verts of shape (V, m), got {tuple(verts.shape)}: the flips "
            "of each mesh of a batch differ (call it per mesh, or use robust_triangulation)"
        )
    tri = robust_triangulation(verts, faces, mollify_factor)
    w, mass, mesh = operators_of(tri)
    values = mesh.pattern.laplacian_values(w)[0]
    m = mass[0]
    isolated = m <= 0
    if bool(isolated.any()):  # as the reference: L_ii = 1, M_ii = 1e-3 of the smallest mass
        smallest = m[~isolated].min() if bool((~isolated).any()) else m.new_ones(())
        values = mesh.pattern.add_diagonal(values, isolated.to(values.dtype))
        m = torch.where(isolated, 1e-3 * smallest.detach(), m)
    return mesh.pattern.sparse(values), mesh.pattern.sparse_diagonal(m)


__all__ = [
    "IntrinsicTriangulation",
    "intrinsic_delaunay",
    "intrinsic_mollification",
    "robust_laplacian",
    "robust_triangulation",
    "tufted_cover",
]
