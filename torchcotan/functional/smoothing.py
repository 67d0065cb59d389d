"""Laplacian smoothing (explicit, implicit, Taubin) and shifted solves ``(M + t L) X = B``."""

from __future__ import annotations

from typing import TYPE_CHECKING

import torch
from torch import Tensor

from .._checks import check_field, check_mass_kind
from .solve import spd_solve

if TYPE_CHECKING:
    from ..simplex_mesh import SimplexMesh

_METHODS = ("explicit", "implicit", "taubin")


def shifted_values(
    mesh: SimplexMesh, verts: Tensor, t: float | Tensor, kind: str = "lumped"
) -> Tensor:
    """Values (nnz,) of ``M + t L`` on the mesh's pattern (differentiable w.r.t. verts and t)."""
    check_mass_kind(kind)
    L = mesh.cotan_laplacian(verts)
    values = t * L.values()
    if kind == "full":
        return values + mesh.mass_matrix(verts, "full").values()
    diag = mesh.mass_matrix(verts, "lumped").values()
    return values.index_add(0, mesh.pattern.diag_pos, diag)


def solve_shifted(
    mesh: SimplexMesh, verts: Tensor, B: Tensor, t: float | Tensor, kind: str = "lumped"
) -> Tensor:
    """Solve ``(M + t L) X = B`` (t > 0), differentiable w.r.t. verts, t and B.

    The sparse Cholesky factorisation is cached on ``mesh`` and reused while verts and t are
    unchanged (many right-hand sides, the backward pass, repeated calls).

    Shapes: verts (V, m), B (V,) or (V, C) -> like B.
    """
    if isinstance(t, Tensor) and t.numel() != 1:
        raise ValueError(f"t must be a scalar, got shape {tuple(t.shape)}")
    value = float(t.detach()) if isinstance(t, Tensor) else float(t)
    if value <= 0:
        raise ValueError(f"t must be positive (M + t L is then positive definite), got {value}")
    return spd_solve(mesh, shifted_values(mesh, verts, t, kind), B, slot=f"shifted-{kind}")


def _pinned_mask(
    mesh: SimplexMesh, pinned: Tensor | str | None, device: torch.device
) -> Tensor | None:
    if pinned is None:
        return None
    if isinstance(pinned, str):
        if pinned != "boundary":
            raise ValueError(
                f'pinned must be None, "boundary", a bool mask or indices, got {pinned!r}'
            )
        return mesh.boundary_vertices.to(device)
    if not isinstance(pinned, Tensor):
        raise TypeError(f"pinned must be a tensor, got {type(pinned).__name__}")
    if pinned.dtype == torch.bool:
        if pinned.shape != (mesh.num_verts,):
            raise ValueError(
                f"a pinned mask must have shape ({mesh.num_verts},), got {tuple(pinned.shape)}"
            )
        return pinned.to(device)
    mask = torch.zeros(mesh.num_verts, dtype=torch.bool, device=device)
    mask[pinned.to(device).long()] = True
    return mask


def default_step(mesh: SimplexMesh, verts: Tensor, method: str) -> Tensor:
    """The scale-aware default step size of ``laplacian_smoothing``.

    explicit: ``0.5 / max_i (L_ii / M_ii)``, half the stability bound of forward Euler (units of
    time, so it follows the mesh's scale); implicit: the mean squared edge length, one edge's worth
    of diffusion per step; taubin: ``0.5`` (dimensionless, on the normalised operator).
    """
    with torch.no_grad():
        if method == "taubin":
            return torch.tensor(0.5, dtype=verts.dtype, device=verts.device)
        if method == "implicit":
            e = mesh.edges
            return (verts[e[:, 0]] - verts[e[:, 1]]).pow(2).sum(-1).mean()
        L = mesh.cotan_laplacian(verts).values()[mesh.pattern.diag_pos]
        M = mesh.mass_matrix(verts).values()
        ratio = torch.where(M > 0, L / M.clamp_min(torch.finfo(M.dtype).tiny), 0.0)
        return 0.5 / ratio.max().clamp_min(torch.finfo(M.dtype).tiny)


def laplacian_smoothing(
    mesh: SimplexMesh,
    verts: Tensor,
    method: str = "implicit",
    *,
    step: float | Tensor | None = None,
    iterations: int = 1,
    taubin_mu: float | Tensor = -0.53,
    rebuild: bool = False,
    pinned: Tensor | str | None = None,
    X: Tensor | None = None,
) -> Tensor:
    """Smooth ``X`` (default: the positions themselves) with the mesh's cotan Laplacian.

    - ``"explicit"``: ``x <- x - step M^{-1} L x`` (lumped M), ``iterations`` times.
    - ``"implicit"``: ``(M + step L) x_new = M x`` (mean-curvature flow when X are the positions).
    - ``"taubin"``: alternating ``x <- x - step D^{-1} L x`` and ``x <- x - mu D^{-1} L x``
      (D = diag L: the weighted neighbour average), shrink-free for ``mu < -step``.

    Args:
        mesh: connectivity (any simplex dimension: curves, surfaces, tets).
        verts: (V, m) positions defining L and M; differentiable.
        method: "explicit", "implicit" or "taubin".
        step: step size; default ``default_step(...)`` (scale-aware). A tensor is differentiable.
        iterations: number of steps (Taubin: lambda/mu pairs).
        taubin_mu: Taubin's negative second factor.
        rebuild: recompute L and M from the current positions at every step (only when X is the
            positions); default False keeps the operators of the input.
        pinned: vertices that keep their values: a (V,) bool mask, indices, or "boundary".
        X: (V, C) field to smooth; default ``verts``.

    Returns:
        (V, C) smoothed field, differentiable w.r.t. verts, X and step.
    """
    if method not in _METHODS:
        raise ValueError(f"method must be one of {_METHODS}, got {method!r}")
    if isinstance(iterations, bool) or not isinstance(iterations, int) or iterations < 0:
        raise ValueError(f"iterations must be a non-negative int, got {iterations!r}")
    if verts.ndim != 2:
        raise ValueError(f"verts must have shape (V, m), got {tuple(verts.shape)}")
    field = verts if X is None else check_field(X, mesh.num_verts, None)[0][0]
    if rebuild and X is not None:
        raise ValueError("rebuild=True smooths the positions themselves: pass X=None")
    t = default_step(mesh, verts, method) if step is None else step
    mask = _pinned_mask(mesh, pinned, verts.device)
    x, geometry = field, verts
    Lv, M = _geometry_operators(mesh, geometry)
    for _ in range(iterations):
        if method == "implicit":
            new = _implicit_step(mesh, Lv, M, x, t, mask)
        elif method == "explicit":
            new = x - t * _divide(mesh.pattern.matvec(Lv, x), M)
        else:
            D = Lv[mesh.pattern.diag_pos]
            half = x - t * _divide(mesh.pattern.matvec(Lv, x), D)
            half = half if mask is None else torch.where(mask[:, None], field, half)
            new = half - taubin_mu * _divide(mesh.pattern.matvec(Lv, half), D)
        x = new if mask is None else torch.where(mask[:, None], field, new)
        if rebuild:
            geometry = x
            Lv, M = _geometry_operators(mesh, geometry)
    return x


def _geometry_operators(mesh: SimplexMesh, verts: Tensor) -> tuple[Tensor, Tensor]:
    """L's values (nnz,) on the pattern and the lumped masses (V,): once per geometry."""
    return mesh.cotan_laplacian(verts).values(), mesh.mass_matrix(verts).values()


def _divide(y: Tensor, d: Tensor) -> Tensor:
    """y / d row-wise, 0 where d vanishes (zero-mass vertices, empty rows)."""
    safe = d.abs() > torch.finfo(d.dtype).tiny
    return torch.where(safe[:, None], y / torch.where(safe, d, 1.0)[:, None], 0.0)


def _implicit_step(
    mesh: SimplexMesh, Lv: Tensor, M: Tensor, x: Tensor, t: float | Tensor, mask: Tensor | None
) -> Tensor:
    values = (t * Lv).index_add(0, mesh.pattern.diag_pos, M)
    rhs = M[:, None] * x
    if mask is None:
        return spd_solve(mesh, values, rhs, slot="smoothing")
    # Dirichlet: pinned rows and columns become identity, their known values move to the right
    rows, cols = mesh.pattern.indices
    fixed = mask.to(values.dtype)
    rhs = rhs - mesh.pattern.matvec(values * fixed[cols] * (1 - fixed[rows]), x * fixed[:, None])
    keep = (1 - fixed[rows]) * (1 - fixed[cols])
    values = values * keep
    values = values.index_add(0, mesh.pattern.diag_pos, fixed)
    rhs = torch.where(mask[:, None], x, rhs)
    return spd_solve(mesh, values, rhs, slot="smoothing-pinned")
