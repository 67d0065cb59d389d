"""``SpatialGradientFeatures``: per-vertex features from gradients, invariant to the frame choice
and to rigid motions (DiffusionNet's spatial gradient features, for any simplex dimension)."""

from __future__ import annotations

import torch
from torch import Tensor, nn


class SpatialGradientFeatures(nn.Module):
    """``tanh`` of learned inner products between the gradients of C feature channels.

    Input: per-vertex gradients (V, d, C) (``torchcotan.functional.gradients``), d components
    in per-vertex frames; output (V, C).

    - ``complex_form=True`` (surfaces, d = 2, tangent frames ``(e_1, e_2)`` with
      ``e_1 x e_2 = N``): DiffusionNet's complex-linear form. With ``u_c = g_c1 + i g_c2`` and a
      complex matrix ``A = A_re + i A_im`` (``A_re`` alone without rotations), the features are
      ``tanh(Re(conj(u_c) (A u)_c))``. A rotation of the tangent frames multiplies every u by
      the same unit complex number, which cancels: the features do not depend on how e_1 was
      chosen, and with ``A_im`` the layer can also compare directions rotated in the plane.
    - ``complex_form=False`` (ambient gradients of full-dimensional meshes, curve tangents,
      principal frames): real channel mixing of inner products,
      ``tanh(<(A_re g)_c, (A_im g)_c>)`` (``tanh(<g_c, (A_re g)_c>)`` without rotations),
      invariant to any rotation or reflection of the frames.

    Args:
        channels: C.
        with_rotations: learn ``A_im`` too (DiffusionNet's default).
    """

    def __init__(self, channels: int, with_rotations: bool = True) -> None:
        super().__init__()
        if isinstance(channels, bool) or not isinstance(channels, int) or channels < 1:
            raise ValueError(f"channels must be a positive int, got {channels!r}")
        self.channels, self.with_rotations = channels, with_rotations
        self.A_re = nn.Linear(channels, channels, bias=False)
        self.A_im = nn.Linear(channels, channels, bias=False) if with_rotations else None

    def forward(self, grads: Tensor, complex_form: bool) -> Tensor:
        if grads.ndim != 3 or grads.shape[-1] != self.channels:
            raise ValueError(
                f"grads must have shape (V, d, {self.channels}), got {tuple(grads.shape)}"
            )
        if complex_form:
            if grads.shape[1] != 2:
                raise ValueError(
                    f"the complex form takes tangent gradients (V, 2, C), got {tuple(grads.shape)}"
                )
            gx, gy = grads[:, 0], grads[:, 1]
            if self.A_im is None:
                bx, by = self.A_re(gx), self.A_re(gy)
            else:
                bx = self.A_re(gx) - self.A_im(gy)
                by = self.A_re(gy) + self.A_im(gx)
            return torch.tanh(gx * bx + gy * by)
        a = self.A_re(grads)
        b = grads if self.A_im is None else self.A_im(grads)
        return torch.tanh((a * b).sum(1))

    def extra_repr(self) -> str:
        return f"channels={self.channels}, with_rotations={self.with_rotations}"
