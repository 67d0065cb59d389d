"""``SpectralFeatures``: heat and wave kernel signatures as a layer."""

from __future__ import annotations

import math

import torch
from torch import Tensor, nn

from .._checks import as_int, check_real
from ..functional.signatures import heat_kernel_signature, wave_kernel_signature


class SpectralFeatures(nn.Module):
    """Per-vertex spectral descriptors ``[HKS | WKS]`` from an eigenbasis: (V, hks + wks).

    Args:
        hks: number of heat kernel signature times (0 for none), log-spaced by default.
        wks: number of wave kernel signature energies (0 for none).
        wks_sigma: WKS band width; default ``7 (e_max - e_min) / wks``.

    ``layer(evals, evecs, mass=None)``: with the (V,) lumped masses the features are scale
    invariant (see ``heat_kernel_signature`` and ``wave_kernel_signature``).
    """

    def __init__(self, hks: int = 16, wks: int = 16, wks_sigma: float | None = None) -> None:
        super().__init__()
        h, w = as_int(hks), as_int(wks)
        if h is None or w is None:
            raise TypeError(f"hks and wks must be ints (counts), got hks={hks!r}, wks={wks!r}")
        hks, wks = h, w
        if hks < 0 or wks < 0 or hks + wks == 0:
            raise ValueError(f"hks and wks must be >= 0 and not both 0, got hks={hks}, wks={wks}")
        if wks_sigma is not None:
            sigma = check_real(wks_sigma, "wks_sigma")
            if not (sigma > 0 and math.isfinite(sigma)):
                raise ValueError(f"wks_sigma must be positive and finite, got {sigma}")
            wks_sigma = sigma
        self.hks, self.wks, self.wks_sigma = hks, wks, wks_sigma

    def forward(self, evals: Tensor, evecs: Tensor, mass: Tensor | None = None) -> Tensor:
        parts = []
        if self.hks:
            parts.append(heat_kernel_signature(evals, evecs, self.hks, mass=mass))
        if self.wks:
            parts.append(wave_kernel_signature(evals, evecs, self.wks, self.wks_sigma, mass=mass))
        return torch.cat(parts, dim=-1)

    def extra_repr(self) -> str:
        return f"hks={self.hks}, wks={self.wks}"
