"""Laplacian smoothing of positions or fields: explicit, implicit (mean-curvature flow), Taubin."""

from __future__ import annotations

import math
from typing import Any

import torch
from torch import Tensor

from .._checks import as_int, check_field, check_real
from ..linalg.cholesky import spd_solve
from ..simplex_mesh import OperatorValues, SimplexMesh
from ._mesh import as_mesh

_METHODS = SMOOTHING_METHODS = ("explicit", "implicit", "taubin")


def default_step(
    mesh: SimplexMesh, verts: Tensor, method: str, values: OperatorValues | None = None
) -> Tensor:
    """The scale-aware default step of ``laplacian_smoothing``, differentiable w.r.t. verts.

    ``values``: ``mesh.operator_values(verts)`` when the caller has them already.

    - ``"explicit"``: ``0.5 / max_i (L_ii / M_ii)``. Forward Euler is stable for steps below
      ``2 / lambda_max(M^{-1} L)``, and Gershgorin bounds ``lambda_max <= 2 max_i L_ii / M_ii``,
      so this is half the largest step that is stable on every mesh. It has units of time (the
      mesh's length squared) but is set by the worst-shaped, smallest simplex: on a mesh with one
      needle an explicit step barely moves the rest (use "implicit" for large steps).
    - ``"implicit"``: the mean squared edge length, one edge's worth of diffusion per step
      (backward Euler is stable for every step).
    - ``"taubin"``: ``0.5``, dimensionless, on the normalised operator ``D^{-1} L``.
    """
    if method == "taubin":
        return torch.tensor(0.5, dtype=verts.dtype, device=verts.device)
    if method == "implicit":
        e = mesh.edges
        return (verts[e[:, 0]] - verts[e[:, 1]]).pow(2).sum(-1).mean()
    L, M = mesh.operator_values(verts) if values is None else values
    ratio = torch.where(M > 0, mesh.pattern.diagonal(L) / M.clamp_min(torch.finfo(M.dtype).tiny), 0)
    return 0.5 / ratio.max().clamp_min(torch.finfo(M.dtype).tiny)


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
    if pinned.is_floating_point() or pinned.is_complex() or pinned.ndim != 1:
        raise ValueError(
            f"pinned indices must be a 1-D integer tensor, got {pinned.dtype} of shape "
            f"{tuple(pinned.shape)}"
        )
    if pinned.numel() and not (int(pinned.min()) >= 0 and int(pinned.max()) < mesh.num_verts):
        raise ValueError(
            f"pinned indices must be in [0, {mesh.num_verts}), got {int(pinned.min())}.."
            f"{int(pinned.max())}"
        )
    mask = torch.zeros(mesh.num_verts, dtype=torch.bool, device=device)
    mask[pinned.to(device).long()] = True
    return mask


def laplacian_smoothing(
    verts: Tensor,
    simplices: Tensor | SimplexMesh,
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

    Vertices with no simplex (zero mass, no edges) keep their values in every method.

    Args:
        verts: (V, m) positions defining L and M; differentiable.
        simplices: (S, n + 1) connectivity, any simplex dimension (or a ``SimplexMesh``).
        method: "explicit", "implicit" or "taubin".
        step: step size; default ``default_step(mesh, verts, method)`` (scale-aware, see there),
            which is itself differentiated with respect to verts. A tensor is differentiable.
        iterations: number of steps (Taubin: lambda/mu pairs).
        taubin_mu: Taubin's negative second factor.
        rebuild: recompute L and M from the current positions at every step (only when X is the
            positions); default False keeps the operators of the input.
        pinned: vertices that keep their values: a (V,) bool mask, indices, or "boundary".
        X: (V, C) field to smooth, or (B, V, C) fields; default ``verts``.

    Returns:
        the smoothed field(s), shaped like X (default (V, m)), differentiable w.r.t. verts, X
        and step.
    """
    if method not in _METHODS:
        raise ValueError(f"method must be one of {_METHODS}, got {method!r}")
    value = as_int(iterations)
    if value is None or value < 0:
        raise ValueError(f"iterations must be a non-negative int, got {iterations!r}")
    iterations = value
    mesh = as_mesh(verts, simplices)
    if verts.ndim != 2:
        raise ValueError(f"verts must have shape (V, m), got {tuple(verts.shape)}")
    if step is not None:
        check_step(step)
    if method == "taubin":
        _check_mu(taubin_mu)
    if mesh.simplices.shape[0] == 0:
        raise ValueError(
            f"laplacian_smoothing needs at least one simplex, got simplices of shape "
            f"{tuple(mesh.simplices.shape)}"
        )
    if not isinstance(rebuild, bool):
        raise TypeError(f"rebuild must be a bool, got {rebuild!r}")
    if rebuild and X is not None:
        raise ValueError("rebuild=True smooths the positions themselves: pass X=None")
    L, M = operators = mesh.operator_values(verts)  # checks verts once
    if X is None:
        field, shape = verts, None
    else:
        fields, batched = check_field(X, mesh.num_verts, None)  # (B, V, C)
        shape = tuple(fields.shape) if batched else None
        # the steps act on every channel alike: a batch of fields is one (V, B C) field
        field = fields.permute(1, 0, 2).reshape(mesh.num_verts, -1) if batched else fields[0]
    t = default_step(mesh, verts, method, operators) if step is None else step
    mask = _pinned_mask(mesh, pinned, verts.device)
    x = field
    scale = _system_scale(M) if method == "implicit" else 1.0
    for _ in range(iterations):
        if method == "implicit":
            new = _implicit_step(mesh, L, M, x, t, mask, scale)
        elif method == "explicit":
            new = x - t * _divide(mesh.pattern.matvec(L, x), M)
        else:
            D = mesh.pattern.diagonal(L)
            half = x - t * _divide(mesh.pattern.matvec(L, x), D)
            half = half if mask is None else torch.where(mask[:, None], field, half)
            new = half - taubin_mu * _divide(mesh.pattern.matvec(L, half), D)
        x = new if mask is None else torch.where(mask[:, None], field, new)
        if rebuild:
            L, M = mesh.operator_values(x)
            scale = _system_scale(M) if method == "implicit" else 1.0
    if shape is not None:
        B, V, C = shape
        return x.reshape(V, B, C).permute(1, 0, 2)
    return x


def _check_mu(mu: Any) -> None:
    """Taubin's second factor: a finite number (or a one-element real tensor of one)."""
    value = check_real(mu, "taubin_mu")
    if not math.isfinite(value):
        raise ValueError(f"taubin_mu must be finite, got {value}")


def check_step(step: Any, name: str = "step") -> None:
    """A smoothing step: a positive finite number (or a one-element real tensor of one)."""
    value = check_real(step, name)
    if not math.isfinite(value) or value <= 0:
        raise ValueError(f"{name} must be positive and finite, got {value}")


def _divide(y: Tensor, d: Tensor) -> Tensor:
    """y / d row-wise, 0 where d vanishes (zero-mass vertices, empty rows)."""
    safe = d.abs() > torch.finfo(d.dtype).tiny
    return torch.where(safe[:, None], y / torch.where(safe, d, 1.0)[:, None], 0.0)


def _system_scale(M: Tensor) -> float:
    """A power of two near 1 / max M: both sides of ``(M + t L) x_new = M x`` are scaled by it
    (exactly), since M x overflows float32 for a mesh spanning 1e15 (masses of 1e30 times
    coordinates of 1e15) though x_new does not."""
    top = float(M.detach().max()) if M.numel() else 0.0
    return 2.0 ** -math.floor(math.log2(top)) if top > 0 and math.isfinite(top) else 1.0


def _implicit_step(
    mesh: SimplexMesh,
    L: Tensor,
    M: Tensor,
    x: Tensor,
    t: float | Tensor,
    mask: Tensor | None,
    scale: float = 1.0,
) -> Tensor:
    pattern = mesh.pattern
    if scale != 1.0:
        L, M = L * scale, M * scale
    isolated = (M <= 0) & (pattern.diagonal(L) == 0)  # no simplex: the row of M + t L is zero
    # assembled in float64 (see shifted_laplacian: float32 rows of L that do not sum to zero
    # ruin big steps), solved there, returned in x's dtype
    values = pattern.shifted_laplacian(pattern.diagonal_values(M + isolated.to(M.dtype)), t, L)
    dtype, x = x.dtype, x.to(values.dtype)
    rhs = torch.where(isolated[:, None], x, M.to(values.dtype)[:, None] * x)
    if mask is None:
        return spd_solve(pattern, values, rhs, slot="smoothing").to(dtype)
    # Dirichlet: pinned rows and columns become identity, their known values move to the right
    rows, cols = pattern.indices
    fixed = mask.to(values.dtype)
    rhs = rhs - pattern.matvec(values * fixed[cols] * (1 - fixed[rows]), x * fixed[:, None])
    keep = (1 - fixed[rows]) * (1 - fixed[cols])
    values = pattern.add_diagonal(values * keep, fixed)
    rhs = torch.where(mask[:, None], x, rhs)
    return spd_solve(pattern, values, rhs, slot="smoothing-pinned").to(dtype)
