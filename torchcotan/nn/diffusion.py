"""``LearnedDiffusion``: per-channel heat diffusion with a learned time (DiffusionNet-style)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TYPE_CHECKING

import torch
from torch import Tensor, nn

from ..functional.diffusion import _METHODS, diffuse

if TYPE_CHECKING:
    from ..operators import Operators


class LearnedDiffusion(nn.Module):
    """Diffuse each of C channels for a learned time t_c > 0: ``layer(x, ops)``.

    The times are ``exp(log_time)``, a reparameterisation that keeps them positive without
    clamping anything in forward. Works for any simplex dimension (the operators decide).

    Args:
        channels: C.
        method: "spectral" (truncated eigenbasis, the default) or "implicit" (sparse Cholesky
            backward Euler, exact in space; one factorisation per channel and time).
        init_time: initial t_c, in the squared length units of the mesh (DiffusionNet normalises
            meshes to unit area, where 1e-3 is a few edge lengths of diffusion at most).

    Input: x (V, C) with ``ops`` an ``Operators``; (B, V, C) for B meshes sharing ``ops``; or a
    packed (sum V_i, C) with ``ops`` a sequence of ``Operators``, one per mesh, in order.
    """

    def __init__(self, channels: int, method: str = "spectral", init_time: float = 1e-3) -> None:
        super().__init__()
        if method not in _METHODS:
            raise ValueError(f"method must be one of {_METHODS}, got {method!r}")
        if channels < 1 or init_time <= 0:
            raise ValueError(
                f"channels must be >= 1 and init_time > 0, got {channels}, {init_time}"
            )
        self.channels, self.method = channels, method
        self.log_time = nn.Parameter(torch.full((channels,), math.log(init_time)))

    @property
    def time(self) -> Tensor:
        """(C,) the diffusion times, exp(log_time)."""
        return self.log_time.exp()

    def forward(self, x: Tensor, ops: Operators | Sequence[Operators]) -> Tensor:
        if x.shape[-1] != self.channels:
            raise ValueError(
                f"x must have {self.channels} channels (last dim), got {tuple(x.shape)}"
            )
        t = self.time.to(x.dtype)
        if isinstance(ops, Sequence):
            sizes = [o.num_verts for o in ops]
            if x.ndim != 2 or x.shape[0] != sum(sizes):
                raise ValueError(
                    f"packed x must have shape ({sum(sizes)}, C) for meshes of {sizes} vertices, got {tuple(x.shape)}"
                )
            parts = torch.split(x, sizes, dim=0)
            return torch.cat(
                [diffuse(p, t, o, self.method) for p, o in zip(parts, ops, strict=True)]
            )
        return diffuse(x, t, ops, self.method)

    def extra_repr(self) -> str:
        return f"channels={self.channels}, method={self.method!r}"
