"""``local_shape_features``: rigid-motion invariant descriptors of the shape around each vertex, from
the principal axes of the surface (or volume) within a few radii."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import Tensor

RADII = (0.05, 0.1, 0.2, 0.4)  # on the unit-area (unit-volume) mesh
MAX_POINTS = 4096  # the neighbourhoods are measured on at most this many vertices
_ROWS = 1024  # vertices per chunk of the distance matrix
_LONE = 1e-6  # l_1 / r^2 given to a vertex with no other within r (its ratios are all 0)


def moments_of(x: Tensor, w: Tensor) -> Tensor:
    """(P, 1 + m + m^2): each point's weight, weighted position and weighted second moments."""
    m = x.shape[1]
    outer = (x[:, :, None] * x[:, None, :]).reshape(-1, m * m)
    return torch.cat([w[:, None], w[:, None] * x, w[:, None] * outer], 1)


def local_shape_features(
    verts: Tensor,
    mass: Tensor,
    radii: Sequence[float] = RADII,
    max_points: int = MAX_POINTS,
) -> Tensor:
    """Principal-axis descriptors of the mass within distance r of every vertex, for each radius.

    For vertex i and radius r, C is the covariance of the vertices within Euclidean distance r
    of i, each weighted by its mass (the part of the mesh's area, or volume, it stands for), and
    ``l_1 >= ... >= l_m`` its eigenvalues. The features are the m shape ratios
    ``(l_1 - l_2) / l_1, ..., (l_{m-1} - l_m) / l_1, l_m / l_1`` (for m = 3: how linear, planar
    and spread the neighbourhood is; they sum to 1) and ``log(l_1 / r^2)``, its extent along the
    main axis. A vertex with no other within r has ratios 0 and extent ``log(1e-6)``.
    Distances and covariance eigenvalues do not change under rotations, reflections
    and translations, so neither do the features; on a mesh scaled to unit area (volume) they
    do not depend on its size either. This is the local PCA of Kalogerakis et al. 2010
    ("Learning 3D mesh segmentation and labeling"), at radii relative to the mesh's size.

    The vertex itself always counts. The other vertices of a neighbourhood are taken among at
    most ``max_points`` of them (all of them on smaller meshes), drawn with a fixed seed from the
    vertex indices alone, each standing for the mass of the vertices it was drawn among: time
    O(V max_points), memory O(max_points) per row.

    Args:
        verts: (V, m) positions; mass: (V,) lumped vertex masses, positive.
        radii: the neighbourhood radii.
        max_points: the most vertices the neighbourhoods are measured on.

    Returns:
        (V, len(radii) (m + 1)), float64, radius by radius.
    """
    p = verts.detach().to(torch.float64)
    w = mass.detach().to(device=p.device, dtype=torch.float64)
    nv, m = p.shape
    if w.shape != (nv,):
        raise ValueError(f"mass must have shape ({nv},), got {tuple(w.shape)}")
    p = p - (w[:, None] * p).sum(0) / w.sum()  # centred: the moments below lose no digits
    if nv > max_points:
        gen = torch.Generator().manual_seed(0)
        pick = torch.randperm(nv, generator=gen)[:max_points].to(p.device)
        q, wq = p[pick], w[pick] * (w.sum() / w[pick].sum())
    else:
        pick = torch.arange(nv, device=p.device)
        q, wq = p, w
    column = torch.full((nv,), -1, dtype=torch.int64, device=p.device)  # a vertex's place in q
    column[pick] = torch.arange(pick.numel(), device=p.device)
    moments = moments_of(q, wq)
    r2 = torch.tensor([float(r) ** 2 for r in radii], dtype=p.dtype, device=p.device)
    out = []
    for start in range(0, nv, _ROWS):
        x = p[start : start + _ROWS]
        d2 = torch.cdist(x, q).square()
        rows = torch.arange(x.shape[0], device=p.device)
        cols = column[start : start + x.shape[0]]
        inq = cols >= 0
        d2[rows[inq], cols[inq]] = torch.inf  # the vertex itself is counted once, below
        own = moments_of(x, w[start : start + _ROWS])
        chunk = []
        for rr in r2:
            near = (d2 <= rr).to(p.dtype)
            S = near @ moments + own  # (rows, 1 + m + m^2)
            lone = near.sum(1) == 0  # the vertex alone: no axes
            total = S[:, :1].clamp_min(torch.finfo(p.dtype).tiny)
            mu = S[:, 1 : 1 + m] / total
            C = (S[:, 1 + m :] / total).reshape(-1, m, m) - mu[:, :, None] * mu[:, None, :]
            ev = torch.linalg.eigvalsh(0.5 * (C + C.transpose(1, 2))).flip(1).clamp_min(0.0)
            top = ev[:, :1].clamp_min(_LONE * rr)
            ratios = torch.cat([ev[:, :-1] - ev[:, 1:], ev[:, -1:]], 1) / top
            ratios[lone] = 0.0
            top[lone] = _LONE * rr
            chunk.append(torch.cat([ratios, (top / rr).log()], 1))
        out.append(torch.cat(chunk, 1))
    return torch.cat(out, 0)
