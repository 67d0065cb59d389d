"""Heat diffusion of per-vertex features: spectral (an eigenbasis) and implicit (sparse Cholesky)."""

from __future__ import annotations

import atexit
import weakref
from collections import OrderedDict
from collections.abc import Callable
from typing import Any

import torch
from torch import Tensor

from .._checks import LOG_HINT, all_true, check_finite
from ..linalg.cholesky import CholeskyFactor, spd_solve
from ..linalg.pattern import SparsityPattern
from ..operators import Operators, PackedOperators
from .signatures import heat_decay

_METHODS = ("spectral", "implicit")
AnyOperators = Operators | PackedOperators


def _check(x: Tensor, t: Tensor, ops: AnyOperators) -> None:
    if not isinstance(ops, (Operators, PackedOperators)):
        raise TypeError(f"ops must be Operators or PackedOperators, got {type(ops).__name__}")
    if isinstance(ops, PackedOperators):
        if x.ndim != 2 or x.shape[0] != ops.num_verts:
            raise ValueError(
                f"packed x must have shape ({ops.num_verts}, C) for meshes of {list(ops.sizes)} "
                f"vertices, got {tuple(x.shape)}"
            )
    elif x.ndim not in (2, 3) or x.shape[-2] != ops.num_verts:
        raise ValueError(
            f"x must have shape ({ops.num_verts}, C) or (B, {ops.num_verts}, C), got {tuple(x.shape)}"
        )
    if t.ndim != 1 or t.shape[0] != x.shape[-1]:
        raise ValueError(
            f"t must have shape ({x.shape[-1]},), one time per channel, got {tuple(t.shape)}"
        )
    check_finite(x, "x", LOG_HINT)
    if t.numel() and not all_true(torch.isfinite(t) & (t >= 0)):
        raise ValueError(
            f"diffusion times t must be finite and >= 0, got {t.detach().tolist()} (learned "
            "times turn NaN or Inf after a diverged optimiser step: lower the learning rate)"
        )


PACKED_PER_MESH_VERTS = 256
"""Mean vertices per mesh from which spectral diffusion of a packed batch runs per-mesh products
(measured, forward and backward of a batch, C = 64, one thread: 64 meshes of 42 vertices 7.5 ms
per-mesh against 2.3 ms batched; 32 of 162 about equal; 8 of 2,562 13.5 against 17.6 ms)."""


def spectral_diffusion(x: Tensor, t: Tensor, ops: AnyOperators) -> Tensor:
    """``Phi exp(-Lambda t_c) Phi^T M x_c`` per channel c: heat flow for time t_c, truncated to
    the k eigenpairs of ``ops`` (decays below eps^2 are dropped, see ``heat_decay``); M is the
    eigenproblem's (``ops.mass_values`` where it is full, else ``diag(ops.mass)``).

    Shapes: x (V, C) or (B, V, C) for meshes sharing ``ops``, or (sum V_i, C) for
    ``PackedOperators``; t (C,) -> like x.

    A packed batch of meshes of ``PACKED_PER_MESH_VERTS`` vertices or more (on average) takes
    two products per mesh on its rows of x and the first V_i rows of its padded eigenbasis
    (contiguous views): no copies, none of the padded rows' flops; smaller meshes take two
    batched products over the padded (B, V_max, k) layout, copied in and out (per-mesh calls
    would cost more than the products).
    """
    _check(x, t, ops)
    if isinstance(ops, PackedOperators):
        evecs = ops.evecs.to(x.dtype)
        decay = heat_decay(ops.evals.to(x.dtype), t)  # (B, k_max, C); 1 at padded k: phi is 0
        xm = _mass_times(x, ops)
        if ops.num_verts >= PACKED_PER_MESH_VERTS * ops.num_meshes:
            parts = []
            for i, rows in enumerate(xm.split(list(ops.sizes))):
                phi = evecs[i, : rows.shape[0]]  # (V_i, k_max), a contiguous view
                parts.append(phi @ (decay[i] * (phi.T @ rows)))
            return torch.cat(parts)
        B, Vmax, _ = ops.evecs.shape
        padded = xm.new_zeros((B * Vmax, x.shape[1])).index_copy(0, ops.pad_index, xm)
        coefs = evecs.transpose(1, 2) @ padded.view(B, Vmax, -1)  # (B, k, C)
        out = evecs @ (decay * coefs)  # (B, Vmax, C)
        return out.reshape(B * Vmax, -1).index_select(0, ops.pad_index)
    evecs = ops.evecs.to(x.dtype)
    coefs = evecs.T @ _mass_times(x, ops)  # (..., k, C)
    return evecs @ (heat_decay(ops.evals.to(x.dtype), t) * coefs)


def _mass_times(x: Tensor, ops: AnyOperators) -> Tensor:
    """M x with the eigenproblem's M: ``diag(mass)``, or the full matrix ``mass_values``."""
    if ops.mass_values is None:
        return ops.mass.to(x.dtype)[:, None] * x
    values = ops.mass_values.to(x.dtype)
    if x.ndim == 2:
        return ops.pattern.matvec(values, x)
    B, V, C = x.shape
    flat = ops.pattern.matvec(values, x.permute(1, 0, 2).reshape(V, B * C))
    return flat.reshape(V, B, C).permute(1, 0, 2)


FACTOR_CACHE_SIZE = 16
"""How many factorisations of ``M + t L`` implicit diffusion keeps between calls (all meshes
together, least recently used dropped first)."""


class _FactorCache:
    """The most recently used factorisations, keyed by (pattern, time, dtype, device); a pattern
    is held weakly, and its entries go when it dies (so its id cannot alias another's)."""

    def __init__(self) -> None:
        self.entries: OrderedDict[tuple[int, float, torch.dtype, torch.device], Any] = OrderedDict()
        self.dead: list[tuple[int, Any]] = []  # (id, weakref) of patterns that died

    def get(self, pattern: SparsityPattern, values: Tensor, time: float) -> CholeskyFactor:
        self._purge()
        key = (id(pattern), time, values.dtype, values.device)
        hit = self.entries.get(key)
        if hit is not None and hit[0]() is pattern and hit[1].matches(values):
            self.entries.move_to_end(key)
            factor: CholeskyFactor = hit[1]
            return factor
        factor = CholeskyFactor.on_pattern(pattern, values)
        self.entries[key] = (weakref.ref(pattern, self._forget(id(pattern))), factor)
        self.entries.move_to_end(key)
        while len(self.entries) > max(FACTOR_CACHE_SIZE, 0):
            self.entries.popitem(last=False)
        return factor

    def _forget(self, pid: int) -> Callable[[Any], None]:
        """The weakref callback of a pattern: it only notes the death (a callback can run
        inside any allocation, even one of ``entries``); the next ``get`` drops the entries,
        so a packed batch's factorisations, whose pattern dies after its step, are not
        pinned."""

        def note(ref: Any) -> None:
            self.dead.append((pid, ref))

        return note

    def _purge(self) -> None:
        while self.dead:
            pid, ref = self.dead.pop()
            for key in [k for k, v in self.entries.items() if k[0] == pid and v[0] is ref]:
                del self.entries[key]

    def clear(self) -> None:
        self.entries.clear()
        self.dead.clear()


_FACTORS = _FactorCache()
atexit.register(_FACTORS.clear)  # solver handles freed before the interpreter tears down


def implicit_diffusion(
    x: Tensor, t: Tensor, ops: AnyOperators, keep_factors: bool | None = None
) -> Tensor:
    """``(M + t_c L)^{-1} M x_c`` per channel c: one backward-Euler step of heat flow for time t_c,
    by sparse Cholesky; M is the eigenproblem's, as in ``spectral_diffusion`` (the full matrix
    ``ops.mass_values`` where ``compute_operators(kind="full")`` stored it).

    Channels with equal times share one factorisation and one multi-right-hand-side solve (at
    initialisation all times are equal); each distinct time costs one factorisation.
    ``keep_factors``: keep them for backward and for later calls with the same values (the
    process keeps the ``FACTOR_CACHE_SIZE`` most recently used (mesh, time) factorisations,
    whatever the number of meshes; backward holds its own) or free each after its solve and
    factor again in backward (half the speed, one factorisation in memory at a time). Default:
    keep when there are at most 8 distinct times; a factorisation of a 164k-vertex surface
    takes about 120 MB.

    Vertices without simplices (zero mass) hold 0, as in spectral diffusion. ``M + t L`` is
    assembled and factored in float64 whatever x's precision, and so is ``L Y`` for the
    gradient of t (``SparsityPattern.wide_laplacian``: float32 values of L, whose rows then do
    not sum to zero, ruin long times and their gradients); the result is returned in x's dtype,
    and float16 and bfloat16 inputs (CPU autocast) go through float32 on the way.

    Shapes: x (V, C) or (B, V, C) for meshes sharing ``ops``, or (sum V_i, C) for
    ``PackedOperators`` (one factorisation of the block-diagonal matrix); t (C,) -> like x.
    """
    _check(x, t, ops)
    if x.dtype in (torch.float16, torch.bfloat16):  # the sparse solver takes float32 / float64
        return implicit_diffusion(x.float(), t.float(), ops, keep_factors).to(x.dtype)
    wide = ops.pattern.wide_laplacian(ops.L_values)  # float64, rows summing to zero
    mass = ops.mass.to(wide.dtype)
    # a vertex without simplices (zero mass, an empty row of L) gets an identity row: its
    # right-hand side is 0, so it holds 0, as in spectral diffusion
    isolated = (mass <= 0) & (ops.pattern.diagonal(wide.detach()) == 0)
    if ops.mass_values is None:
        m_on_pattern = ops.pattern.diagonal_values(mass + isolated.to(mass.dtype))
    else:  # the eigenproblem's full M, as spectral diffusion uses it
        m_on_pattern = ops.pattern.add_diagonal(
            ops.mass_values.to(wide.dtype), isolated.to(mass.dtype)
        )
    rhs = _mass_times(x, ops)
    flat = rhs if x.ndim == 2 else rhs.permute(1, 0, 2)  # (V, [B,] C)
    times, group = torch.unique(t.detach(), return_inverse=True)
    keep = times.shape[0] <= 8 if keep_factors is None else keep_factors
    out = torch.zeros_like(flat)
    for g in range(times.shape[0]):
        channels = (group == g).nonzero()[:, 0]
        values = m_on_pattern + times[g].to(wide.dtype) * wide
        factor = (
            _FACTORS.get(ops.pattern, values, float(times[g]))
            if keep
            else CholeskyFactor.on_pattern(ops.pattern, values)
        )
        block = flat[..., channels]
        shape = block.shape
        # solved in the values' float64 and rounded to x's dtype after the time's gradient,
        # whose L Y cancels along L's rows for a smooth Y
        rhs_wide = block.reshape(shape[0], -1).to(wide.dtype)
        exact = spd_solve(ops.pattern, values, rhs_wide, factor=factor, keep=keep)
        solved = exact.reshape(shape).to(x.dtype)
        if t.requires_grad:
            # dY_c / dt_c = -(M + t_c L)^{-1} L Y_c, each channel to its own time (same factor)
            LY = ops.pattern.matvec(wide, exact.detach())
            dY = -factor.solve(LY).to(x.dtype).reshape(shape)
            solved = solved + (t[channels] - t[channels].detach()) * dY
        out = out.index_copy(-1, channels, solved)
    return out if x.ndim == 2 else out.permute(1, 0, 2)


_HALF = (torch.float16, torch.bfloat16)


def diffuse(x: Tensor, t: Tensor, ops: AnyOperators, method: str = "spectral") -> Tensor:
    """Diffuse each channel of x for its own time t_c; ``method`` is "spectral" or "implicit".

    A float16 or bfloat16 x, or any x in an autocast region, is diffused in float32 with
    autocast off, and the result rounded back to x's dtype: a mesh's masses, times and decays
    fall below float16's normal numbers at ordinary sizes (a 2 cm object in metres)."""
    if method not in _METHODS:
        raise ValueError(f"method must be one of {_METHODS}, got {method!r}")
    if x.dtype in _HALF or torch.is_autocast_enabled(x.device.type):
        # masses and decays leave float16's range on meshes in common units: float32, and
        # autocast (which would cast the products back to half) off
        with torch.autocast(x.device.type, enabled=False):
            return diffuse(x.float(), t.float(), ops, method).to(x.dtype)
    return spectral_diffusion(x, t, ops) if method == "spectral" else implicit_diffusion(x, t, ops)
