"""``MeshClassifier``: lift, DiffusionNet blocks, mass-weighted mean and max pooling, linear head."""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from torch import Tensor, nn

import torchcotan as tc
from torchcotan.nn import DiffusionNetBlock, global_pool


class MeshClassifier(nn.Module):
    """Per-vertex features -> diffusion blocks -> mean and max pooling -> class logits.

    ``Linear(in_features, width)``, then ``blocks`` of ``torchcotan.nn.DiffusionNetBlock``
    (spectral diffusion, one hidden layer of ``width`` in the MLP), then
    ``global_pool(..., "mean+max")`` over each mesh's vertices, dropout and
    ``Linear(2 width, num_classes)``.

    Args:
        in_features: input channels per vertex; num_classes: outputs.
        width, blocks, dropout: as in ``Config``.
        init_times: (t_min, t_max): the diffusion times of every block start log-spaced over the
            channels in this range (on unit-area meshes the default spans a few edge lengths to
            a tenth of the shape), so that the first steps already see several scales.

    Shape:
        x packed (sum V_i, in_features) for the B meshes of ``ops``, in order -> (B, num_classes).
    """

    def __init__(
        self,
        in_features: int,
        num_classes: int,
        width: int,
        blocks: int,
        dropout: float,
        init_times: tuple[float, float] = (1e-3, 1e-1),
    ) -> None:
        super().__init__()
        t_min, t_max = init_times
        if not 0 < t_min <= t_max:
            raise ValueError(f"init_times must satisfy 0 < t_min <= t_max, got {init_times}")
        times = torch.linspace(math.log(t_min), math.log(t_max), width, dtype=torch.float64).exp()
        self.lift = nn.Linear(in_features, width)
        self.blocks = nn.ModuleList(
            DiffusionNetBlock(width, mlp_hidden_dims=(width,), dropout=dropout, init_time=times)
            for _ in range(blocks)
        )
        self.drop = nn.Dropout(dropout)
        self.head = nn.Linear(2 * width, num_classes)

    def forward(self, x: Tensor, ops: Sequence[tc.Operators]) -> Tensor:
        h = self.lift(x)
        for block in self.blocks:
            h = block(h, ops)
        return self.head(self.drop(global_pool(h, ops, "mean+max")))
