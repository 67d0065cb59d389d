"""Gradients of piecewise-linear (P1) fields: per simplex, and per vertex in tangent frames.

A per-vertex field X is extended linearly over every simplex; its gradient in simplex s is
``grad_s X = sum_a X_a g_a(s)``, with ``g_a`` the gradients of the barycentric coordinates (in
ambient coordinates, tangent to the simplex: for n < m it lies in the simplex's affine hull).
The per-vertex gradient operator averages the gradients of the simplices around a vertex,
weighted by their volume (the lumped-mass average ``(1/M_i) sum_{s ∋ i} vol(s)/(n+1) grad_s``),
and expresses it in a per-vertex frame (``vertex_frames``). It is linear in X and lives on the
sparsity pattern of L: one (nnz,) row of values per frame direction. See docs/MATH.md.
"""

from __future__ import annotations

import torch
from torch import Tensor

from .._backend import select
from .._checks import check_field
from ..kernels import torch_ops
from ..kernels.edges import degeneracy_tol
from ..linalg.pattern import SparsityPattern
from ..simplex_mesh import SimplexMesh
from ..topology import orient, repeats_a_vertex
from ._mesh import as_mesh

_WORK = torch.float64


def _edge_rows(v: Tensor, simplices: Tensor) -> Tensor:
    """(B, S, n, m) rows e_a = p_a - p_0 in float64."""
    p = v[:, simplices].to(_WORK)
    return p[..., 1:, :] - p[..., :1, :]


def _barycentric(v: Tensor, mesh: SimplexMesh) -> Tensor:
    """(B, S, n + 1, m) barycentric gradients in float64; zero on degenerate simplices.

    Modified Gram-Schmidt ``E = R^T Q`` (Q orthonormal rows), so that the gradients of vertices
    1..n are the rows of ``R^{-1} Q`` and vertex 0's is minus their sum. Degenerate simplices
    (the kernels' rule: zero volume) get safe stand-in rows before any division, so that neither
    forward nor backward produces NaN there.
    """
    n = mesh.n
    E = _edge_rows(v, mesh.simplices)
    with torch.no_grad():
        valid = mesh._volumes(v) > 0  # (B, S)
    eye = torch.eye(n, E.shape[-1], dtype=_WORK, device=E.device)
    E = torch.where(valid[..., None, None], E, eye)
    qs: list[Tensor] = []
    zero = E.new_zeros(E.shape[:-2])
    R = [[zero] * n for _ in range(n)]  # R[i][j], i <= j: e_j = sum_i R[i][j] q_i
    for j in range(n):
        x = E[..., j, :]
        for i, q in enumerate(qs):
            R[i][j] = (q * x).sum(-1)
            x = x - R[i][j][..., None] * q
        R[j][j] = x.norm(dim=-1)
        qs.append(x / R[j][j][..., None])
    Rm = torch.stack([torch.stack(row, -1) for row in R], -2)  # (B, S, n, n) upper triangular
    Q = torch.stack(qs, -2)  # (B, S, n, m)
    eye_n = torch.eye(n, dtype=_WORK, device=E.device).expand(Rm.shape)
    Rinv = torch.linalg.solve_triangular(Rm, eye_n, upper=True)
    G = Rinv @ Q  # rows: gradients of vertices 1..n
    G = torch.cat([-G.sum(-2, keepdim=True), G], -2)
    return torch.where(valid[..., None, None], G, 0.0)


def barycentric_gradients(verts: Tensor, simplices: Tensor | SimplexMesh) -> Tensor:
    """Gradients of the barycentric coordinates of every simplex, in ambient coordinates.

    ``g_a`` is normal to the facet opposite vertex a, points into the simplex, has length
    ``1 / h_a`` (h_a the height over that facet) and lies in the simplex's affine hull; the
    ``n + 1`` of them sum to zero. Degenerate simplices give zeros (never NaN).

    Shape: verts (V, m) or (B, V, m), simplices (S, n + 1) -> (S, n + 1, m) or (B, S, n + 1, m),
    the dtype of verts; differentiable w.r.t. verts.
    """
    mesh = as_mesh(verts, simplices)
    v, batched = mesh.check_verts(verts)
    g = _barycentric(v, mesh).to(verts.dtype)
    return g if batched else g[0]


def simplex_gradients(verts: Tensor, simplices: Tensor | SimplexMesh, X: Tensor) -> Tensor:
    """The exact gradient of the P1 extension of a per-vertex field in every simplex.

    ``grad_s X = sum_a X_{s_a} g_a(s)`` (see ``barycentric_gradients``), in ambient
    coordinates; for n < m it lies in the simplex's tangent space (the projection of the
    ambient gradient of any linear field that X samples). Exact on linear fields; zero on
    degenerate simplices.

    Args:
        verts: (V, m) or (B, V, m) positions; simplices: (S, n + 1) (or a ``SimplexMesh``).
        X: (V, C) or (B, V, C) per-vertex field.

    Returns:
        (S, m, C) or (B, S, m, C), differentiable w.r.t. verts and X (batched small dense
        products, no V x V matrix).
    """
    mesh = as_mesh(verts, simplices)
    v, batched = mesh.check_verts(verts)
    Xb, x_batched = check_field(X, mesh.num_verts, v.shape[0])
    g = _barycentric(v, mesh)  # (B, S, k, m)
    x = Xb[:, mesh.simplices].to(_WORK)  # (B', S, k, C)
    out = (g.transpose(-1, -2) @ x).to(torch.promote_types(verts.dtype, X.dtype))
    return out if (batched or x_batched) else out[0]


# ----------------------------------------------------------------------------- per vertex
def vertex_frames(verts: Tensor, simplices: Tensor | SimplexMesh) -> Tensor:
    """Per-vertex orthonormal frames ``(V, d, m)`` in which vertex gradients are expressed.

    - n = m (triangles in R^2, tets in R^3): the ambient axes (d = m).
    - n = 1 (curves): d = 1, the unit tangent, the volume-weighted sum of the incident segments'
      directions (p_b - p_a for a segment (a, b)), after reversing the segments that run
      against their neighbours (``topology.orient``: each chain keeps the direction most of
      its length has); at junctions of three or more segments and where the sum cancels, the
      principal direction of the incident segments.
    - n = 2, m = 3 (surfaces): d = 2, rows (e_1, e_2) with ``e_1 x e_2 = N``. N is the
      area-weighted sum of the face normals (``(p_1 - p_0) x (p_2 - p_0)``, so the faces'
      winding sets its side). Faces whose winding disagrees with their neighbours' are first
      reversed (``topology.orient``: every orientable component, across manifold edges, gets
      the consistent orientation that most of its area already has), so a few flipped faces
      change nothing (faces that repeat a vertex take no part). Where the sum still cancels
      (below 1e-3 of the total: a cone-like vertex) and along the seam of a non-orientable
      component (a Moebius strip, oriented along a spanning tree), N is the principal axis of
      the face normals instead, turned to the side of the sum (where the sum is rounding, as at
      a face doubled with the opposite winding, it has no side: the axis's largest component
      is made positive). A mesh given with every face
      reversed gets N reversed (its frames are mirrored: the complex gradient features see a
      reflection). e_1 is the x axis projected onto the tangent plane (the y axis when N is
      within 25 degrees of x), as in DiffusionNet.
    - other n < m: d = n, the n principal directions of the incident simplices' tangent spaces
      (their signs are arbitrary: use such frames with sign-invariant features).

    Vertices without simplices get the first d ambient axes. The frames are constants (no
    gradient): the features built on them are invariant to the frame choice.
    """
    mesh = as_mesh(verts, simplices)
    v, batched = mesh.check_verts(verts)
    if batched:
        raise ValueError(f"vertex_frames takes verts of shape (V, m), got {tuple(verts.shape)}")
    with torch.no_grad():
        return _frames(v[0].to(_WORK), mesh).to(verts.dtype)


def _frames(x: Tensor, mesh: SimplexMesh) -> Tensor:
    V, m = x.shape
    n, dev = mesh.n, x.device
    if n == m:
        return torch.eye(m, dtype=x.dtype, device=dev).expand(V, m, m).clone()
    if n == 2 and m == 3:
        return _surface_frames(x, mesh)
    s = mesh.simplices
    flat = s.reshape(-1)
    k = n + 1
    E = x[s[:, 1:]] - x[s[:, :1]]  # (S, n, m)
    vol = mesh._volumes(x[None])[0].to(x.dtype)
    default = torch.eye(n, m, dtype=x.dtype, device=dev).expand(V, n, m)
    if n == 1:
        t = E[:, 0]
        junction = torch.zeros(V, dtype=torch.bool, device=dev)
        if not _consistent_curve(s, V):  # orient first: segments then follow each other
            o = orient(s, weights=vol)
            t = torch.where(o.flips[:, None], -t, t)
            junction[o.facets.faces[o.conflicts].reshape(-1)] = True
        summed = x.new_zeros((V, m)).index_add(0, flat, t.repeat_interleave(k, 0))
        length = vol.new_zeros(V).index_add(0, flat, vol.repeat_interleave(k))
        ok = (summed.norm(dim=1) > 1e-3 * length) & ~junction
        frame = summed / summed.norm(dim=1, keepdim=True).clamp_min(1e-300)
        frame = _principal_where(~ok, frame, E, vol, s, 1, summed)[:, None, :]
    else:
        frame = _principal(E, vol, flat, V, n, orthonormalise=True)
    used = torch.zeros(V, dtype=torch.bool, device=dev)
    used[flat] = True
    return torch.where(used[:, None, None], frame, default)


def _surface_frames(x: Tensor, mesh: SimplexMesh) -> Tensor:
    """(V, 2, 3) tangent frames of a triangle surface in R^3 (see ``vertex_frames``): the
    normal sums and the frames by the backend's kernels, the orientation and the fallback of
    vertices whose normals cancel in torch."""
    s, V, dev = mesh.simplices, x.shape[0], x.device
    kernels = select(x)
    sign = torch.ones(s.shape[0], dtype=x.dtype, device=dev)
    seam = torch.zeros(V, dtype=torch.bool, device=dev)
    normal: Tensor | None = None  # the faces' normals, where the torch code below needs them
    if not _consistently_oriented(mesh):  # orient first: the sum then cancels only at seams
        normal = _face_normals(x, s)
        o = orient(s, weights=normal.norm(dim=1))
        sign = torch.where(o.flips, -1.0, 1.0).to(x.dtype)
        seam[o.facets.faces[o.conflicts & (o.facets.counts == 2)].reshape(-1)] = True
    summed, total = kernels.surface_normal_sums(x, s, sign)  # |normal| = 2 area
    length = summed.norm(dim=1, keepdim=True)
    bad = ~(length[:, 0] > 1e-3 * total) | seam
    N = summed / length.clamp_min(1e-300)
    if bool(bad.any()):  # the principal axis of the faces around them
        oriented = sign[:, None] * (_face_normals(x, s) if normal is None else normal)
        unit = oriented / oriented.norm(dim=1, keepdim=True).clamp_min(1e-300)
        vol = mesh._volumes(x[None])[0].to(x.dtype)
        # a sum at the rounding level of its terms has no side (its sign differs between
        # kernels that round differently): the axis's own sign there
        side = torch.where(length > 1e-12 * total[:, None], summed, 0.0)
        N = _principal_where(bad, N, unit[:, None, :], vol, s, 1, side)
    used = torch.zeros(V, dtype=torch.bool, device=dev)
    used[s.reshape(-1)] = True
    return kernels.tangent_frames(N.contiguous(), used)


def _face_normals(x: Tensor, faces: Tensor) -> Tensor:
    """(S, 3) ``(p_1 - p_0) x (p_2 - p_0)`` of every triangle (twice its area)."""
    E = x[faces[:, 1:]] - x[faces[:, :1]]
    return torch.linalg.cross(E[:, 0], E[:, 1])


def _principal_where(
    bad: Tensor,
    axes: Tensor,
    E: Tensor,
    vol: Tensor,
    simplices: Tensor,
    d: int,
    side: Tensor | None = None,
) -> Tensor:
    """``axes`` (V, m) with the rows where ``bad`` replaced by the principal axis (d = 1) of the
    simplices around those vertices only (the fallback is rare: most meshes have no such
    vertex, and a batched eigh over all of them cost more than the rest of the frames). With
    ``side`` (V, m), each axis is turned to the side of its row where that is not orthogonal
    (else, or without ``side``, its largest component is positive: not the eigensolver's sign,
    which rounding in the matrix can flip)."""
    if not bool(bad.any()):
        return axes
    V = axes.shape[0]
    hit = bad[simplices].any(dim=1)  # the simplices touching a vertex that needs the fallback
    if not bool(hit.any()):  # only unreferenced vertices (they get the default frame)
        return axes
    sub = simplices[hit]
    flat = sub.reshape(-1)
    axis = _principal(E[hit], vol[hit], flat, V, d)[:, 0]
    # a sign of its own, not the eigensolver's (which rounding in the matrix can flip): the
    # largest component positive; then turned to the side where one is given
    big = axis.gather(1, axis.abs().argmax(1, keepdim=True))
    axis = torch.where(big < 0, -axis, axis)
    if side is not None:
        axis = torch.where((axis * side).sum(1, keepdim=True) < 0, -axis, axis)
    return torch.where(bad[:, None], axis, axes)


def _consistent_curve(segments: Tensor, V: int) -> bool:
    """Whether every vertex of the curve has at most two segments, one in and one out where it
    has two."""
    proper = segments[~repeats_a_vertex(segments)]  # a segment a -> a has no direction
    out = torch.bincount(proper[:, 0], minlength=V)
    into = torch.bincount(proper[:, 1], minlength=V)
    both = out + into
    return not bool(((both > 2) | ((both == 2) & (out != 1))).any())


def _consistently_oriented(mesh: SimplexMesh) -> bool:
    """Whether every edge of the triangle mesh has at most two faces and two faces that share
    one traverse it in opposite directions (one pass over the mesh's face-edge table, no
    sort); faces that repeat a vertex do not count."""
    s = mesh.simplices
    return select(s).consistently_wound(s, mesh.pair_edges, mesh.num_edges)


def _principal(
    E: Tensor, vol: Tensor, flat: Tensor, V: int, d: int, orthonormalise: bool = False
) -> Tensor:
    """(V, d, m): the top-d eigenvectors of ``sum_{s ∋ i} vol(s) P_s`` with P_s the projector on
    the span of the rows of E[s] (orthonormalised first when asked)."""
    if orthonormalise:
        E = torch.linalg.qr(E.transpose(1, 2)).Q.transpose(1, 2)  # (S, n, m) orthonormal rows
    else:
        E = E / E.norm(dim=-1, keepdim=True).clamp_min(1e-300)
    P = vol[:, None, None] * (E.transpose(1, 2) @ E)  # (S, m, m)
    k = flat.shape[0] // E.shape[0]
    m = E.shape[-1]
    A = P.new_zeros((V, m, m)).index_add(0, flat, P.repeat_interleave(k, 0))
    A = A + 1e-300 * torch.eye(m, dtype=A.dtype, device=A.device)
    _, vecs = torch.linalg.eigh(A)
    return vecs[..., -d:].flip(-1).transpose(1, 2)


def vertex_gradient_values(
    verts: Tensor, simplices: Tensor | SimplexMesh, frames: Tensor | None = None
) -> Tensor:
    """The per-vertex gradient operator as values ``(d, nnz)`` on the mesh's pattern of L.

    Row i of component c: ``(grad X)_i . f_c(i) = (1/M_i) sum_{s ∋ i} vol(s)/(n+1)
    (grad_s X) . f_c(i)``, f the frames (default ``vertex_frames``), M the lumped masses.
    ``pattern.matvec(values[c], X)`` applies component c; ``apply_vertex_gradient`` all of them.
    Exact on linear fields of flat meshes (n = m, or a flat patch of a surface); on curved
    surfaces it is the tangential part of the averaged simplex gradients.

    Returns:
        (d, nnz) tensor with the dtype of verts, d = frames.shape[1]; differentiable w.r.t.
        verts (the frames are constants).
    """
    mesh = as_mesh(verts, simplices)
    v, batched = mesh.check_verts(verts)
    if batched:
        raise ValueError(f"verts must have shape (V, m), got {tuple(verts.shape)}")
    F = _frames(v[0].detach().to(_WORK), mesh) if frames is None else frames.to(_WORK)
    V, n = mesh.num_verts, mesh.n
    if F.ndim != 3 or F.shape[0] != V or F.shape[2] != verts.shape[1]:
        raise ValueError(f"frames must have shape ({V}, d, {verts.shape[1]}), got {tuple(F.shape)}")
    k = n + 1
    s = mesh.simplices
    vol = mesh._volumes(v)[0].to(_WORK)
    mass = v.new_zeros(V, dtype=_WORK).index_add(0, s.reshape(-1), (vol / k).repeat_interleave(k))
    weight = torch.where(mass > 0, 1.0 / mass.clamp_min(torch.finfo(_WORK).tiny), 0.0)
    # entry (row s_a, column s_b) += vol(s)/k / M_{s_a} * f(s_a) . g_b(s)
    scale = (vol / k)[:, None] * weight[s]  # (S, k)
    layout = mesh.pattern.layout_on(v.device)
    if torch.is_grad_enabled() and v.requires_grad:  # differentiable torch ops
        g = _barycentric(v, mesh)[0]  # (S, k, m)
        # (S, k, k) entry positions of the pairs, -1 where a pair is a repeated vertex
        pos = torch_ops.local_positions(s, mesh.pair_edges, layout)
        out = torch_ops.assemble_vertex_gradient(g, s, F, scale, pos, mesh.pattern.nnz)
    else:  # the backend's kernel (compiled on the CPU)
        kernels = select(v)
        out = kernels.vertex_gradient(
            v[0], s, mesh.pair_edges, F, scale, layout, degeneracy_tol(v.dtype)
        )
    return out.to(verts.dtype)


def apply_vertex_gradient(pattern: SparsityPattern, values: Tensor, X: Tensor) -> Tensor:
    """``(V, d, C)`` per-vertex gradients of X (V, C) from the operator's values (d, nnz).

    One pass over the pattern for all d components (``SparsityPattern.gradient_matmul``), the
    output contiguous; differentiable w.r.t. values and X.
    """
    return pattern.gradient_matmul(values.to(X.dtype), X)
