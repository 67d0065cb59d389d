"""``LaplacianSmoothing``: the module form of ``torchcotan.laplacian_smoothing``."""

from __future__ import annotations

import math

import torch
from torch import Tensor, nn

from ..functional.smoothing import SMOOTHING_METHODS, check_step, laplacian_smoothing
from ..simplex_mesh import SimplexMesh


class LaplacianSmoothing(nn.Module):
    """Laplacian smoothing as a layer: ``layer(verts, mesh)`` -> smoothed positions (or field X).

    Args:
        method: "explicit", "implicit" or "taubin" (see ``torchcotan.laplacian_smoothing``).
        step: fixed step size; None for the scale-aware default.
        iterations, taubin_mu, rebuild, pinned: as in ``laplacian_smoothing``.
        learn_step: make the step a parameter, kept positive as ``exp(log_step)`` (initialised
            to ``step``, which must then be given).
    """

    def __init__(
        self,
        method: str = "implicit",
        step: float | None = None,
        iterations: int = 1,
        taubin_mu: float = -0.53,
        rebuild: bool = False,
        pinned: Tensor | str | None = None,
        learn_step: bool = False,
    ) -> None:
        super().__init__()
        if method not in SMOOTHING_METHODS:
            raise ValueError(f"method must be one of {SMOOTHING_METHODS}, got {method!r}")
        self.method, self.iterations, self.taubin_mu = method, iterations, taubin_mu
        self.rebuild, self.pinned = rebuild, pinned
        if step is not None:
            check_step(step)
        if learn_step:
            if step is None or step <= 0:
                raise ValueError(f"learn_step=True needs a positive initial step, got {step!r}")
            self.log_step: nn.Parameter | None = nn.Parameter(torch.tensor(math.log(step)))
        else:
            self.log_step = None
        self.step = step

    def current_step(self) -> Tensor | float | None:
        return self.log_step.exp() if self.log_step is not None else self.step

    def forward(self, verts: Tensor, mesh: SimplexMesh, X: Tensor | None = None) -> Tensor:
        step = self.current_step()
        if isinstance(step, Tensor):
            step = step.to(verts.dtype)
        return laplacian_smoothing(
            verts,
            mesh,
            self.method,
            step=step,
            iterations=self.iterations,
            taubin_mu=self.taubin_mu,
            rebuild=self.rebuild,
            pinned=self.pinned,
            X=X,
        )

    def extra_repr(self) -> str:
        return f"method={self.method!r}, iterations={self.iterations}, learn_step={self.log_step is not None}"
