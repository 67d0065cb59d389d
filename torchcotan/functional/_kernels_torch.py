"""Per-simplex kernels written with batched torch ops: any device, any floating dtype.

These mirror ``_kernels_numba`` step for step (same modified Gram-Schmidt, same Cholesky, same
degeneracy rule) so that the two agree to rounding; the numba kernels are the fast path on the CPU,
these are the path everywhere else. Local work is done in float64 (the inputs' precision is kept
for the outputs), which is what keeps float32 slivers accurate. Conventions: see the docstring of
``_kernels_numba``. Shapes: verts (B, V, m), simplices (S, k = n + 1), squared lengths (B, S, P).
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

from .edges import pair_index_table, simplex_edge_order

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


def weights_forward(verts: Tensor, simplices: Tensor, tol: float) -> tuple[Tensor, Tensor]:
    n = simplices.shape[1] - 1
    pa, pb = _pairs(n, verts.device)
    E = _edge_rows(verts, simplices)
    R, sqrtdet, valid = _qr(E, tol)
    vol = torch.where(valid, sqrtdet / math.factorial(n), 0.0)
    w = _pair_weights(_inverse_rows(R, valid), vol, pa, pb)
    return w.to(verts.dtype), vol.to(verts.dtype)


def volumes_forward(verts: Tensor, simplices: Tensor, tol: float) -> Tensor:
    n = simplices.shape[1] - 1
    _, sqrtdet, valid = _qr(_edge_rows(verts, simplices), tol)
    return torch.where(valid, sqrtdet / math.factorial(n), 0.0).to(verts.dtype)


def weights_backward(verts: Tensor, simplices: Tensor, tol: float, wbar: Tensor) -> Tensor:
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


def volumes_backward(verts: Tensor, simplices: Tensor, tol: float, volbar: Tensor) -> Tensor:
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
                bad = acc < -neg_tol * gjj
                flat = (acc <= 16.0 * tol * gjj) | (gjj <= 0)
                status = torch.where(bad, 2, torch.where(flat & (status == 0), 1, status)).to(
                    torch.int8
                )
                R[..., j, j] = torch.where(flat | bad, 0.0, acc.clamp_min(0).sqrt())
                sqrtdet = sqrtdet * R[..., j, j]
    return R, sqrtdet, status


def intrinsic_forward(sq: Tensor, n: int, tol: float) -> tuple[Tensor, Tensor, Tensor]:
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
