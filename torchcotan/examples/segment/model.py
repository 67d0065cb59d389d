"""``PartSegmenter``: one ``torchcotan.nn.DiffusionNet`` with a head of parts for every category."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import Tensor, nn

import torchcotan as tc


class PartSegmenter(nn.Module):
    """Per-face part logits: a DiffusionNet trunk shared by all categories, ``outputs_at="faces"``,
    whose output channels are the parts of every category in turn; a mesh's logits are the slice
    of its category (its category is known, as in the usual per-category benchmark).

    Args:
        in_features: input channels per vertex.
        parts: ``{category: number of parts}``, in a fixed order.
        width, blocks, dropout, gradient_features: the DiffusionNet's.
    """

    def __init__(
        self,
        in_features: int,
        parts: dict[str, int],
        width: int,
        blocks: int,
        dropout: float,
        gradient_features: bool = True,
    ) -> None:
        super().__init__()
        self.categories = list(parts)
        sizes = [parts[c] for c in self.categories]
        starts = torch.tensor([0, *sizes]).cumsum(0).tolist()
        self.slices = {c: (starts[i], starts[i + 1]) for i, c in enumerate(self.categories)}
        self.net = tc.nn.DiffusionNet(
            in_features,
            sum(sizes),
            C_width=width,
            N_block=blocks,
            outputs_at="faces",
            dropout=dropout,
            with_gradient_features=gradient_features,
        )

    def forward(
        self, x: Tensor, ops: Sequence[tc.Operators], categories: Sequence[str]
    ) -> list[Tensor]:
        """x packed (sum V_i, F) -> one (S_i, parts of category i) logit tensor per mesh."""
        out = self.net(x, list(ops))
        sizes = [o.simplices.shape[0] for o in ops]  # type: ignore[union-attr]
        logits = []
        for part, c in zip(torch.split(out, sizes), categories, strict=True):
            lo, hi = self.slices[c]
            logits.append(part[:, lo:hi])
        return logits
