"""``LearnedDiffusion``: per-channel heat diffusion with a learned time (DiffusionNet-style)."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import Tensor, nn

from .._checks import as_int, check_floating
from ..functional.diffusion import _METHODS, diffuse
from ..operators import Operators, PackedOperators, pack_operators


class LearnedDiffusion(nn.Module):
    """Diffuse each of C channels for a learned time t_c > 0: ``layer(x, ops)``.

    The times are ``exp(log_time)``, a reparameterisation that keeps them positive without
    clamping anything in forward. Works for any simplex dimension (the operators decide).

    Args:
        channels: C.
        method: "spectral" (truncated eigenbasis, the default) or "implicit" (sparse Cholesky
            backward Euler, exact in space; one factorisation per channel and time).
        init_time: initial t_c, in the squared length units of the mesh (DiffusionNet normalises
            meshes to unit area, where 1e-3 is a few edge lengths of diffusion at most): one
            positive float, or C of them (a sequence or a (C,) tensor).

    Input: x (V, C) with ``ops`` an ``Operators``; (B, V, C) for B meshes sharing ``ops``; or a
    packed (sum V_i, C) with ``ops`` a ``PackedOperators`` (``torchcotan.pack_operators``, e.g.
    in a DataLoader's collate_fn) or a sequence of ``Operators``, one per mesh, in order (packed
    on every call). Packed batches run without a Python loop over meshes.
    """

    def __init__(
        self,
        channels: int,
        method: str = "spectral",
        init_time: float | Sequence[float] | Tensor = 1e-3,
    ) -> None:
        super().__init__()
        if method not in _METHODS:
            raise ValueError(f"method must be one of {_METHODS}, got {method!r}")
        value = as_int(channels)
        if value is None or value < 1:
            raise ValueError(f"channels must be an int >= 1, got {channels!r}")
        channels = value
        try:
            given = torch.as_tensor(init_time, dtype=torch.float64).detach()
        except (TypeError, ValueError, RuntimeError):
            raise TypeError(
                f"init_time must be a positive float or {channels} positive times, got "
                f"{init_time!r}"
            ) from None
        times = given.expand(channels) if given.ndim == 0 else given
        if times.shape != (channels,):
            raise ValueError(
                f"init_time must be a positive float or {channels} positive times, got shape "
                f"{tuple(given.shape)}"
            )
        if not bool((times > 0).all() & times.isfinite().all()):
            raise ValueError(f"init_time must be positive and finite, got {given.tolist()}")
        self.channels, self.method = channels, method
        log_time = times.log().to(torch.get_default_dtype())
        info = torch.finfo(log_time.dtype)
        if not bool(((log_time.exp() >= info.tiny) & (log_time.exp() <= info.max)).all()):
            dtype = torch.get_default_dtype()
            raise ValueError(
                f"init_time must lie within the range of the parameters' dtype {dtype} "
                f"({torch.finfo(dtype).tiny:.3g} to {torch.finfo(dtype).max:.3g}), got "
                f"{given.tolist() if given.ndim else float(given)}"
            )
        self.log_time = nn.Parameter(log_time.clone())

    @property
    def time(self) -> Tensor:
        """(C,) the diffusion times, exp(log_time)."""
        return self.log_time.exp()

    def forward(self, x: Tensor, ops: Operators | PackedOperators | Sequence[Operators]) -> Tensor:
        check_floating(x, "x")
        if x.shape[-1] != self.channels:
            raise ValueError(
                f"x must have {self.channels} channels (last dim), got {tuple(x.shape)}"
            )
        # half-precision x is diffused in float32 (functional.diffuse): so are the times
        t = self.time.to(torch.promote_types(x.dtype, torch.float32))
        if isinstance(ops, Sequence):
            ops = pack_operators(ops)  # refuses anything but Operators (a str is a Sequence too)
            sizes = list(ops.sizes)
            if x.ndim != 2 or x.shape[0] != sum(sizes):
                raise ValueError(
                    f"packed x must have shape ({sum(sizes)}, C) for meshes of {sizes} vertices, got {tuple(x.shape)}"
                )
        return diffuse(x, t, ops, self.method)

    def extra_repr(self) -> str:
        return f"channels={self.channels}, method={self.method!r}"
