"""The torch backend: every kernel written with batched torch ops, for any device and dtype.

The per-simplex kernels mirror ``_numba_simplex`` step for step (same modified Gram-Schmidt, same
Cholesky, same degeneracy rule) so that the two backends agree to rounding; numba is the fast path
on the CPU, these run everywhere else (CUDA, bfloat16, processes forked after numba's pool
started). Local work is done in float64 and the outputs take the inputs' dtype, which keeps
float32 slivers accurate. Conventions: ``docs/MATH.md`` and the docstring of ``_numba_simplex``.
Shapes: verts (B, V, m), simplices (S, k = n + 1), squared lengths (B, S, P), P = n(n+1)/2.
The interface is documented in ``torchcotan/kernels/__init__.py``.
"""

from __future__ import annotations

import math
import warnings

import torch
from torch import Tensor

from .edges import pair_index_table, simplex_edge_order
from .layout import RowLayout

TAKES = "tensors of any floating dtype on any device"
FORK_SAFE = True


def supports(t: Tensor) -> bool:
    return True


def started() -> bool:
    return False


_WORK = torch.float64


def _pairs(n: int, device: torch.device) -> tuple[Tensor, Tensor]:
    order = simplex_edge_order(n).to(device)
    return order[:, 0], order[:, 1]


def _edge_rows(verts: Tensor, simplices: Tensor) -> Tensor:
    """E with rows e_a = p_{a+1} - p_0, shape (B, S, n, m), in float64."""
    p = verts[:, simplices].to(_WORK)
    return p[..., 1:, :] - p[..., :1, :]


def _qr(E: Tensor, tol: float) -> tuple[Tensor, Tensor, Tensor]:
    """Upper-triangular R with E^T = Q R (modified Gram-Schmidt); sqrt(det G); validity mask."""
    n = E.shape[-2]
    R = E.new_zeros((*E.shape[:-2], n, n))
    qs: list[Tensor] = []
    sqrtdet = E.new_ones(E.shape[:-2])
    scale = E.new_ones(E.shape[:-2])
    for j in range(n):
        v = E[..., j, :]
        scale = scale * v.norm(dim=-1)
        for i in range(j):
            r = (qs[i] * v).sum(-1)
            R[..., i, j] = r
            v = v - r[..., None] * qs[i]
        nv = v.norm(dim=-1)
        R[..., j, j] = nv
        sqrtdet = sqrtdet * nv
        qs.append(torch.where(nv[..., None] > 0, v / nv.clamp_min(1e-300)[..., None], 0.0))
    return R, sqrtdet, sqrtdet > tol * scale


def _inverse_rows(R: Tensor, valid: Tensor) -> Tensor:
    """(B, S, k, n): rows 1..n are the rows of R^{-1}, row 0 is minus their sum."""
    n = R.shape[-1]
    eye = torch.eye(n, dtype=R.dtype, device=R.device)
    safe = torch.where(valid[..., None, None], R, eye)
    U = torch.linalg.solve_triangular(safe, eye.expand_as(safe), upper=True)
    U = torch.where(valid[..., None, None], U, 0.0)
    return torch.cat([-U.sum(-2, keepdim=True), U], dim=-2)


def _pair_weights(T: Tensor, vol: Tensor, pa: Tensor, pb: Tensor) -> Tensor:
    return -vol[..., None] * (T[..., pa, :] * T[..., pb, :]).sum(-1)


def _gram_bar(T: Tensor, vol: Tensor, wbar: Tensor, pa: Tensor, pb: Tensor) -> Tensor:
    """Gbar = V (<Kbar, A>/2 A - A Kbar A) for the upstream gradient of the pair weights."""
    k = T.shape[-2]
    half = -0.5 * wbar
    Kfb = wbar.new_zeros((*wbar.shape[:-1], k, k))
    Kfb[..., pa, pb] = half
    Kfb[..., pb, pa] = half
    Kbar = Kfb[..., 1:, 1:] - Kfb[..., :1, 1:] - Kfb[..., 1:, :1] + Kfb[..., :1, :1]
    U = T[..., 1:, :]
    A = U @ U.transpose(-1, -2)
    cbar = (Kbar * A).sum((-1, -2))
    return vol[..., None, None] * (0.5 * cbar[..., None, None] * A - A @ Kbar @ A)


def _pair_weights_and_volumes(
    verts: Tensor, simplices: Tensor, tol: float
) -> tuple[Tensor, Tensor]:
    n = simplices.shape[1] - 1
    pa, pb = _pairs(n, verts.device)
    E = _edge_rows(verts, simplices)
    R, sqrtdet, valid = _qr(E, tol)
    vol = torch.where(valid, sqrtdet / math.factorial(n), 0.0)
    w = _pair_weights(_inverse_rows(R, valid), vol, pa, pb)
    return w.to(verts.dtype), vol.to(verts.dtype)


def volumes(verts: Tensor, simplices: Tensor, tol: float) -> Tensor:
    n = simplices.shape[1] - 1
    _, sqrtdet, valid = _qr(_edge_rows(verts, simplices), tol)
    return torch.where(valid, sqrtdet / math.factorial(n), 0.0).to(verts.dtype)


def _local_weights_backward(verts: Tensor, simplices: Tensor, tol: float, wbar: Tensor) -> Tensor:
    """Per-simplex vertex gradients (B, S, k, m)."""
    n = simplices.shape[1] - 1
    pa, pb = _pairs(n, verts.device)
    E = _edge_rows(verts, simplices)
    R, sqrtdet, valid = _qr(E, tol)
    vol = torch.where(valid, sqrtdet / math.factorial(n), 0.0)
    T = _inverse_rows(R, valid)
    Gbar = _gram_bar(T, vol, wbar.to(_WORK), pa, pb)
    Ebar = 2.0 * Gbar @ E
    pbar = torch.cat([-Ebar.sum(-2, keepdim=True), Ebar], dim=-2)
    return torch.where(valid[..., None, None], pbar, 0.0).to(verts.dtype)


def _local_volumes_backward(verts: Tensor, simplices: Tensor, tol: float, volbar: Tensor) -> Tensor:
    """The note's eq. (1): grad_{p_a} V = sum_b w_ab (p_a - p_b), times volbar; (B, S, k, m)."""
    n = simplices.shape[1] - 1
    pa, pb = _pairs(n, verts.device)
    E = _edge_rows(verts, simplices)
    R, sqrtdet, valid = _qr(E, tol)
    vol = torch.where(valid, sqrtdet / math.factorial(n), 0.0)
    w = _pair_weights(_inverse_rows(R, valid), vol, pa, pb)
    rel = torch.cat([torch.zeros_like(E[..., :1, :]), E], dim=-2)  # p_a - p_0
    contrib = (
        (volbar.to(_WORK) * 1.0)[..., None, None]
        * w[..., None]
        * (rel[..., pa, :] - rel[..., pb, :])
    )
    pbar = torch.zeros_like(rel)
    pbar.index_add_(-2, pa, contrib)
    pbar.index_add_(-2, pb, -contrib)
    return pbar.to(verts.dtype)


_EPS64 = torch.finfo(torch.float64).eps


def _pivot_noise(
    sq: Tensor, pidx: tuple[tuple[int, ...], ...], R: Tensor, j: int, gjj: Tensor, tol: float
) -> Tensor:
    """The numba kernel's ``_pivot_noise`` for every simplex: ``4 tol eta_c + 32 eps64 eta_u``
    (the squared lengths' rounding along the height's affine combination, and the float64
    arithmetic's along the Gram entries), y solving ``R[:j, :j] y = R[:j, j]``."""
    base = (4.0 * tol + 32.0 * _EPS64) * gjj
    if j == 0:
        return base
    usable = (gjj > 0) & (torch.diagonal(R[..., :j, :j], dim1=-2, dim2=-1) > 0).all(-1)
    y: list[Tensor] = [gjj.new_zeros(())] * j  # signed: the back substitution needs the signs
    for a in range(j - 1, -1, -1):
        acc = R[..., a, j]
        for b in range(a + 1, j):
            acc = acc - R[..., a, b] * y[b]
        y[a] = torch.where(usable, acc / R[..., a, a].clamp_min(1e-300), 0.0)
    ya = [t.abs() for t in y]
    lengths = [sq[..., pidx[0][a + 1]] for a in range(j)]
    eta_u = gjj
    for a in range(j):
        eta_u = eta_u + 2.0 * ya[a] * torch.maximum(lengths[a], gjj)
        for b in range(j):
            eta_u = eta_u + ya[a] * ya[b] * torch.maximum(lengths[a], lengths[b])
    c0 = (sum(y, gjj.new_zeros(())) - 1.0).abs()
    eta_c = c0 * sq[..., pidx[0][j + 1]]
    for a in range(j):
        eta_c = eta_c + c0 * ya[a] * lengths[a] + ya[a] * sq[..., pidx[a + 1][j + 1]]
        for b in range(a + 1, j):
            eta_c = eta_c + ya[a] * ya[b] * sq[..., pidx[a + 1][b + 1]]
    return torch.where(usable, 4.0 * tol * eta_c + 32.0 * _EPS64 * eta_u, base)


def _cholesky_from_sq_lengths(sq: Tensor, n: int, tol: float) -> tuple[Tensor, Tensor, Tensor]:
    """R (upper) with G = R^T R; sqrt(det G); status (0 valid, 1 degenerate, 2 not realisable)."""
    pidx = pair_index_table(n)
    R = sq.new_zeros((*sq.shape[:-1], n, n))
    status = torch.zeros(sq.shape[:-1], dtype=torch.int8, device=sq.device)
    sqrtdet = sq.new_ones(sq.shape[:-1])
    neg_tol = math.sqrt(tol)
    for j in range(n):
        gjj = sq[..., pidx[0][j + 1]]
        for i in range(j + 1):
            if i == j:
                gij = gjj
            else:
                gij = 0.5 * (sq[..., pidx[0][i + 1]] + gjj - sq[..., pidx[i + 1][j + 1]])
            acc = gij
            for k in range(i):
                acc = acc - R[..., k, i] * R[..., k, j]
            if i < j:
                rii = R[..., i, i]
                R[..., i, j] = torch.where(rii > 0, acc / rii.clamp_min(1e-300), 0.0)
            else:
                noise = _pivot_noise(sq, pidx, R, j, gjj, tol)
                bad = acc < -torch.maximum(neg_tol * gjj, noise)
                flat = (acc <= noise) | (gjj <= 0)
                status = torch.where(bad, 2, torch.where(flat & (status == 0), 1, status)).to(
                    torch.int8
                )
                R[..., j, j] = torch.where(flat | bad, 0.0, acc.clamp_min(0).sqrt())
                sqrtdet = sqrtdet * R[..., j, j]
    return R, sqrtdet, status


def intrinsic(sq: Tensor, n: int, tol: float) -> tuple[Tensor, Tensor, Tensor]:
    pa, pb = _pairs(n, sq.device)
    R, sqrtdet, status = _cholesky_from_sq_lengths(sq.to(_WORK), n, tol)
    valid = status == 0
    vol = torch.where(valid, sqrtdet / math.factorial(n), 0.0)
    w = _pair_weights(_inverse_rows(R, valid), vol, pa, pb)
    return w.to(sq.dtype), vol.to(sq.dtype), status


def intrinsic_backward(sq: Tensor, n: int, tol: float, wbar: Tensor) -> Tensor:
    pa, pb = _pairs(n, sq.device)
    pidx = pair_index_table(n)
    R, sqrtdet, status = _cholesky_from_sq_lengths(sq.to(_WORK), n, tol)
    valid = status == 0
    vol = torch.where(valid, sqrtdet / math.factorial(n), 0.0)
    Gbar = _gram_bar(_inverse_rows(R, valid), vol, wbar.to(_WORK), pa, pb)
    out = torch.zeros(sq.shape, dtype=_WORK, device=sq.device)
    row_sums = Gbar.sum(-1)
    for i in range(n):
        out[..., pidx[0][i + 1]] = row_sums[..., i]
        for j in range(i + 1, n):
            out[..., pidx[i + 1][j + 1]] = -0.5 * (Gbar[..., i, j] + Gbar[..., j, i])
    return torch.where(valid[..., None], out, 0.0).to(sq.dtype)


# ----------------------------------------------------------------------------- the interface
def _scatter_to_verts(local: Tensor, simplices: Tensor, num_verts: int) -> Tensor:
    """Sum per-simplex vertex gradients (B, S, k, m) into (B, V, m)."""
    B, S, k, m = local.shape
    out = local.new_zeros((B, num_verts, m))
    return out.index_add_(1, simplices.reshape(-1), local.reshape(B, S * k, m))


def edge_weights(
    verts: Tensor, simplices: Tensor, pair_edge: Tensor, num_edges: int, tol: float
) -> Tensor:
    w, _ = _pair_weights_and_volumes(verts, simplices, tol)
    B = verts.shape[0]
    out = w.new_zeros((B, num_edges + 1))
    out.index_add_(1, pair_edge.reshape(-1), w.flatten(1))  # B = 0 too
    return out[:, :num_edges]


def edge_weights_backward(
    verts: Tensor, simplices: Tensor, pair_edge: Tensor, tol: float, wbar: Tensor
) -> Tensor:
    wbar = torch.cat([wbar, wbar.new_zeros((wbar.shape[0], 1))], dim=1)  # the dropped-pair slot
    local = _local_weights_backward(verts, simplices, tol, wbar[:, pair_edge])
    return _scatter_to_verts(local, simplices, verts.shape[1])


def volumes_backward(verts: Tensor, simplices: Tensor, tol: float, volbar: Tensor) -> Tensor:
    local = _local_volumes_backward(verts, simplices, tol, volbar)
    return _scatter_to_verts(local, simplices, verts.shape[1])


def unique_edges(simplices: Tensor, num_verts: int) -> tuple[Tensor, Tensor, Tensor]:
    """The unique edges by sorting (``torch.unique``): the same edges, order and pair map as
    the numba backend's bucket pass."""
    order = simplex_edge_order(simplices.shape[1] - 1).to(simplices.device)
    a, b = simplices[:, order[:, 0]], simplices[:, order[:, 1]]
    V = num_verts
    lo, hi = torch.minimum(a, b), torch.maximum(a, b)
    key = torch.where(lo == hi, V * V, lo * V + hi)  # a repeated vertex sorts last and is dropped
    uniq, inverse = torch.unique(key.reshape(-1), sorted=True, return_inverse=True)
    uniq = uniq[uniq < V * V]
    edges = torch.stack([uniq // V, uniq % V], dim=1) if V else uniq.new_zeros((0, 2))
    counts = torch.bincount(edges[:, 0], minlength=V)
    edge_ptr = torch.cat([counts.new_zeros(1), counts.cumsum(0)])
    return edges, inverse.reshape(a.shape).contiguous(), edge_ptr


def row_layout(edges: Tensor, edge_ptr: Tensor, num_verts: int) -> RowLayout:
    V, E = num_verts, edges.shape[0]
    lo, hi = edges[:, 0], edges[:, 1]
    lower_count = torch.bincount(hi, minlength=V)
    lower_ptr = torch.cat([lower_count.new_zeros(1), lower_count.cumsum(0)])
    lower_edge = torch.sort(hi, stable=True).indices  # edges come sorted by lo: rows by column
    arange_v = torch.arange(V + 1, dtype=torch.int64)
    row_ptr = lower_ptr + edge_ptr + arange_v
    diag_pos = row_ptr[:-1] + lower_count
    e = torch.arange(E, dtype=torch.int64)
    upper_pos = diag_pos[lo] + 1 + (e - edge_ptr[lo])
    lower_pos = torch.empty(E, dtype=torch.int64)
    rows = torch.repeat_interleave(arange_v[:-1], lower_count)
    lower_pos[lower_edge] = row_ptr[rows] + (e - lower_ptr[rows])
    cols = torch.empty(2 * E + V, dtype=torch.int64)
    cols[upper_pos], cols[lower_pos], cols[diag_pos] = hi, lo, arange_v[:-1]
    return RowLayout(edge_ptr, lower_ptr, lower_edge, row_ptr, cols, upper_pos, lower_pos, diag_pos)


def assemble(
    layout: RowLayout, edges: Tensor, off: Tensor, diag: Tensor | None, sign: float
) -> Tensor:
    upper, lower, diag_pos = (
        t.to(off.device) for t in (layout.upper_pos, layout.lower_pos, layout.diag_pos)
    )
    if diag is None:
        V = diag_pos.shape[0]
        diag = off.new_zeros((off.shape[0], V))
        diag = diag.index_add(1, edges[:, 0], off).index_add(1, edges[:, 1], off)
    vals = off.new_zeros((off.shape[0], 2 * off.shape[1] + diag_pos.shape[0]))
    vals = vals.index_copy(1, upper, sign * off).index_copy(1, lower, sign * off)
    return vals.index_copy(1, diag_pos, diag)


def csr_matmul(layout: RowLayout, values: Tensor, X: Tensor) -> Tensor:
    if values.dtype in (torch.float16, torch.bfloat16):  # torch's sparse products take neither
        return csr_matmul(layout, values.float(), X.float()).to(values.dtype)
    V = layout.diag_pos.shape[0]
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="Sparse CSR tensor support is in beta")
        A = torch.sparse_csr_tensor(
            layout.row_ptr.to(values.device),
            layout.cols.to(values.device),
            values,
            (V, V),
            check_invariants=False,
        )
    return A @ X.to(values.dtype)


def csr_matmul_multi(layout: RowLayout, values: Tensor, X: Tensor) -> Tensor:
    return torch.stack([csr_matmul(layout, v, X) for v in values], 1)


def csr_matmul_multi_t(layout: RowLayout, tpos: Tensor, values: Tensor, G: Tensor) -> Tensor:
    transposed = values[:, tpos.to(values.device)]
    out = csr_matmul(layout, transposed[0], G[:, 0].contiguous())
    for k in range(1, values.shape[0]):
        out = out + csr_matmul(layout, transposed[k], G[:, k].contiguous())
    return out


def csr_sampled_dots(layout: RowLayout, G: Tensor, X: Tensor) -> Tensor:
    cols = layout.cols.to(G.device)
    rows = torch.repeat_interleave(
        torch.arange(G.shape[0], device=G.device), layout.row_ptr.to(G.device).diff()
    )
    return (
        (G.index_select(0, rows) * X.to(G.dtype).index_select(0, cols)[:, None])
        .sum(-1)
        .T.contiguous()
    )


def assemble_vertex_gradient(
    g: Tensor, simplices: Tensor, frames: Tensor, scale: Tensor, positions: Tensor, nnz: int
) -> Tensor:
    """(d, nnz): entry ``positions[s, a, b]`` (-1: skipped) sums ``scale[s, a] frames[s_a] .
    g[s, b]`` over the simplices; g (S, k, m) barycentric gradients. Plain torch ops, so also
    differentiable (``functional.gradients`` differentiates through it)."""
    local = torch.einsum("sadm,sbm->sabd", frames[simplices], g)  # (S, k, k, d)
    local = local * scale[:, :, None, None]
    ok = positions >= 0
    out = local.new_zeros((frames.shape[1], nnz))
    return out.index_add(1, positions[ok], local[ok].T)


def local_positions(simplices: Tensor, pair_edge: Tensor, layout: RowLayout) -> Tensor:
    """(S, k, k) position among the pattern's nnz of entry (s_a, s_b), -1 for a repeated vertex
    (layout on the device of simplices)."""
    k = simplices.shape[1]
    table = torch.tensor(pair_index_table(k - 1), device=simplices.device)  # (k, k)
    edge = pair_edge[:, table]  # (S, k, k), E for a repeated vertex
    E = layout.upper_pos.shape[0]
    safe = edge.clamp_max(max(E - 1, 0))
    upper = simplices[:, :, None] < simplices[:, None, :]
    if E:
        pos = torch.where(upper, layout.upper_pos[safe], layout.lower_pos[safe])
    else:
        pos = torch.zeros_like(edge)
    pos = torch.where(edge == E, -1, pos)
    diag = torch.eye(k, dtype=torch.bool, device=simplices.device).expand_as(pos)
    return torch.where(diag, layout.diag_pos[simplices][:, :, None].expand_as(pos), pos)


def vertex_gradient(
    verts: Tensor,
    simplices: Tensor,
    pair_edge: Tensor,
    frames: Tensor,
    scale: Tensor,
    layout: RowLayout,
    tol: float,
) -> Tensor:
    E = _edge_rows(verts[None], simplices)[0]  # (S, n, m)
    R, _, valid = _qr(E, tol)
    T = _inverse_rows(R, valid)  # (S, k, n), zero on degenerate simplices
    g = T @ (T[:, 1:].transpose(-1, -2) @ E)  # q_j = rows of R^{-T} E
    pos = local_positions(simplices, pair_edge, layout)
    out = assemble_vertex_gradient(
        g, simplices, frames.to(_WORK), scale.to(_WORK), pos, layout.cols.shape[0]
    )
    return out.to(verts.dtype)


WORD_INTS = {8: torch.int64, 4: torch.int32, 2: torch.int16}  # element size -> its int type
_SHIFTS: dict[tuple[torch.device, torch.dtype], Tensor] = {}


def word_bits(words: Tensor, like: Tensor) -> Tensor:
    """The bits of the int64 ``words`` (little-endian: entry i is bit i % 64 of word i // 64),
    one per entry of ``like`` (n,), as 0 / 1 in the integer type of like's element width."""
    ints, n = WORD_INTS[like.element_size()], like.numel()
    key = (like.device, ints)
    shifts = _SHIFTS.get(key)
    if shifts is None:  # made once per device and width
        shifts = _SHIFTS.setdefault(
            key, torch.arange(8 * like.element_size(), dtype=ints, device=like.device)
        )
    return (words.view(ints)[:, None] >> shifts).bitwise_and_(1).view(-1)[:n]


def relu_dropout_bits_(h: Tensor, words: Tensor) -> Tensor:
    return h.clamp_min_(0.0).mul_(word_bits(words, h).view(h.shape).to(h.dtype))


def dot_tanh(a: Tensor, b: Tensor) -> Tensor:
    return (a * b).sum(1).tanh_()


def dot_tanh_grad(df: Tensor, f: Tensor, b: Tensor) -> Tensor:
    return b * torch.ops.aten.tanh_backward(df, f)[:, None]


def dot_tanh_grad_add_(dg: Tensor, df: Tensor, f: Tensor, b: Tensor) -> Tensor:
    return dg.addcmul_(b, torch.ops.aten.tanh_backward(df, f)[:, None])


def _repeats_a_vertex(faces: Tensor) -> Tensor:
    """(S,) whether each triangle lists a vertex twice (per-column ops: no gathers)."""
    f0, f1, f2 = faces.unbind(1)
    return (f0 == f1) | (f1 == f2) | (f0 == f2)


def surface_normal_sums(verts: Tensor, faces: Tensor, sign: Tensor) -> tuple[Tensor, Tensor]:
    flat = faces.reshape(-1)
    E = verts[faces[:, 1:]] - verts[faces[:, :1]]
    normal = torch.linalg.cross(E[:, 0], E[:, 1])
    # a face that repeats a vertex adds nothing (u x u is rounding where the product fuses)
    normal = torch.where(_repeats_a_vertex(faces)[:, None], 0.0, normal)
    V = verts.shape[0]
    summed = verts.new_zeros((V, 3)).index_add(
        0, flat, (sign[:, None] * normal).repeat_interleave(3, 0)
    )
    total = verts.new_zeros(V).index_add(0, flat, normal.norm(dim=1).repeat_interleave(3))
    return summed, total


def tangent_frames(normals: Tensor, used: Tensor) -> Tensor:
    V = normals.shape[0]
    axes = torch.eye(3, dtype=normals.dtype, device=normals.device)
    ref = torch.where(normals[:, :1].abs() < 0.9, axes[0], axes[1])
    e1 = ref - (ref * normals).sum(1, keepdim=True) * normals
    e1 = e1 / e1.norm(dim=1, keepdim=True)
    frame = torch.stack([e1, torch.linalg.cross(normals, e1)], 1)
    return torch.where(used[:, None, None], frame, axes[:2].expand(V, 2, 3))


def consistently_wound(faces: Tensor, pair_edge: Tensor, num_edges: int) -> bool:
    table = pair_index_table(2)
    f0, f1, f2 = faces.unbind(1)
    # the direction each face traverses its edges 0 -> 1, 1 -> 2, 2 -> 0, in pair_edge's
    # column order (no gathers: per-column ops, 5x faster here than fancy indexing)
    forward = {(0, 1): f0 < f1, (1, 2): f1 < f2, (2, 0): f2 < f0}
    order = sorted(forward, key=lambda ab: table[ab[0]][ab[1]])
    turn = torch.where(torch.stack([forward[ab] for ab in order], 1), 1, -1).reshape(-1)
    # the extra slot E takes the pairs of faces that repeat a vertex (no orientation)
    edge = torch.where(_repeats_a_vertex(faces)[:, None], num_edges, pair_edge).reshape(-1)
    uses = torch.bincount(edge, minlength=num_edges + 1)[:num_edges]
    turns = torch.zeros(num_edges + 1, dtype=torch.int64, device=faces.device)
    turns = turns.index_add_(0, edge, turn)[:num_edges]
    return not bool(((uses > 2) | ((uses == 2) & (turns != 0))).any())
