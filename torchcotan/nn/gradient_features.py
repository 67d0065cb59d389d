"""``SpatialGradientFeatures``: per-vertex features from gradients, invariant to the frame choice
and to rigid motions (DiffusionNet's spatial gradient features, for any simplex dimension)."""

from __future__ import annotations

from typing import Any

import torch
from torch import Tensor, nn
from torch.autograd.function import FunctionCtx

from .. import _backend
from .._autograd import differentiable_once
from .._checks import as_int, check_bool, check_floating, check_like_params
from .._checks import check_finite as _check_finite


class SpatialGradientFeatures(nn.Module):
    """``tanh`` of learned inner products between the gradients of C feature channels.

    Input: per-vertex gradients (V, d, C) (``torchcotan.functional.gradients``), d components
    in per-vertex frames; output (V, C). ``layer(grads, complex_form, check_finite=True)``:
    grads must be finite (one host synchronisation; callers whose inputs were checked, as the
    DiffusionNet blocks, pass False).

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
        fused: run either form as one hand-written autograd Function (fewer passes over
            memory; differentiable once, no ``torch.func`` transforms); False, or an enabled
            autocast, takes the autograd graph of the same expression.
    """

    def __init__(self, channels: int, with_rotations: bool = True, fused: bool = True) -> None:
        super().__init__()
        value = as_int(channels)
        if value is None or value < 1:
            raise ValueError(f"channels must be a positive int, got {channels!r}")
        channels = value
        with_rotations, fused = (
            check_bool(with_rotations, "with_rotations"),
            check_bool(fused, "fused"),
        )
        self.channels, self.with_rotations, self.fused = channels, with_rotations, fused
        self.A_re = nn.Linear(channels, channels, bias=False)
        self.A_im = nn.Linear(channels, channels, bias=False) if with_rotations else None

    def forward(self, grads: Tensor, complex_form: bool, check_finite: bool = True) -> Tensor:
        check_floating(grads, "grads")
        if grads.ndim != 3 or grads.shape[-1] != self.channels:
            raise ValueError(
                f"grads must have shape (V, d, {self.channels}), got {tuple(grads.shape)}"
            )
        check_like_params(grads, self.A_re.weight, "grads", "SpatialGradientFeatures", "layer")
        if check_finite:  # the blocks' grads come from checked features: they pass False
            _check_finite(grads, "grads")
        V, d, C = grads.shape
        if complex_form:
            if d != 2:
                raise ValueError(
                    f"the complex form takes tangent gradients (V, 2, C), got {tuple(grads.shape)}"
                )
            A_im = None if self.A_im is None else self.A_im.weight
            g2 = grads.reshape(V, 2 * C)
            fused = getattr(self, "fused", True)  # modules pickled before the option
            if fused and not torch.is_autocast_enabled(grads.device.type):
                out: Tensor = _ComplexFeatures.apply(g2, self.A_re.weight, A_im)
                return out
            b = g2 @ _complex_weight(self.A_re.weight, A_im)
            return torch.tanh((g2 * b).view(V, 2, C).sum(1))
        if getattr(self, "fused", True) and not torch.is_autocast_enabled(grads.device.type):
            A_im = None if self.A_im is None else self.A_im.weight
            real: Tensor = _RealFeatures.apply(grads.contiguous(), self.A_re.weight, A_im)
            return real
        g = grads.reshape(V * d, C)
        if self.A_im is None:
            a, b = g @ self.A_re.weight.T, g
        else:  # both maps in one (V d, C) x (C, 2C) product
            ab = g @ torch.cat([self.A_re.weight, self.A_im.weight], 0).T
            a, b = ab[:, :C], ab[:, C:]
        return torch.tanh((a * b).view(V, d, C).sum(1))

    def extra_repr(self) -> str:
        fused = getattr(self, "fused", True)
        return f"channels={self.channels}, with_rotations={self.with_rotations}, fused={fused}"


def _complex_weight(A_re: Tensor, A_im: Tensor | None) -> Tensor:
    """W (2C, 2C) with ``[b_x | b_y] = [g_x | g_y] W`` for ``b = A g``, A = A_re + i A_im acting
    on u = g_x + i g_y: ``W = [[A_re^T, A_im^T], [-A_im^T, A_re^T]]``."""
    Wr = A_re.T
    Wi = torch.zeros_like(Wr) if A_im is None else A_im.T
    return torch.cat([torch.cat([Wr, Wi], 1), torch.cat([-Wi, Wr], 1)], 0)


class _ComplexFeatures(torch.autograd.Function):
    """f = tanh(g_x * b_x + g_y * b_y) with [b_x | b_y] = [g_x | g_y] W: one (V, 2C) x (2C, 2C)
    product forward and two backward, with one elementwise pass forward and two backward (the
    backend's ``dot_tanh`` kernels: numba's on the CPU, whose float32 tanh is 3-10x faster than
    torch's on AVX2), where the autograd graph of the same expression runs four
    (V, C) x (C, C) products forward (eight backward) and about six times the passes."""

    @staticmethod
    def forward(ctx: FunctionCtx, g: Tensor, A_re: Tensor, A_im: Tensor | None) -> Tensor:
        V, C = g.shape[0], A_re.shape[0]
        W = _complex_weight(A_re, A_im)
        b = g @ W
        kernels = _backend.select_or_torch(g)
        f = kernels.dot_tanh(g.view(V, 2, C), b.view(V, 2, C))
        ctx.save_for_backward(g, b, f, W)
        ctx.kernels = kernels  # type: ignore[attr-defined]
        return f

    @staticmethod
    @differentiable_once
    def backward(ctx: Any, df: Tensor) -> tuple[Tensor | None, Tensor | None, Tensor | None]:
        g, b, f, W = ctx.saved_tensors
        V, C = f.shape
        kernels = ctx.kernels
        df = df.contiguous()
        # d(features)/d(b), per component
        q = kernels.dot_tanh_grad(df, f, g.view(V, 2, C)).view(V, 2 * C)
        dg = None
        if ctx.needs_input_grad[0]:
            dg = q @ W.T
            kernels.dot_tanh_grad_add_(dg.view(V, 2, C), df, f, b.view(V, 2, C))
        dA_re = dA_im = None
        if ctx.needs_input_grad[1] or ctx.needs_input_grad[2]:
            dW = g.T @ q
            dA_re = (dW[:C, :C] + dW[C:, C:]).T
            dA_im = (dW[:C, C:] - dW[C:, :C]).T if ctx.needs_input_grad[2] else None
        return dg, dA_re if ctx.needs_input_grad[1] else None, dA_im


class _RealFeatures(torch.autograd.Function):
    """f = tanh(sum_k a_k * b_k) over the d components of g (V, d, C), with a = g A_re^T and
    b = g A_im^T (b = g without A_im): one pass of the backend's ``dot_tanh`` forward and two
    or three backward, the products as in the autograd graph, which runs about three times the
    elementwise passes (products, the sum over d, tanh and their backward)."""

    @staticmethod
    def forward(ctx: FunctionCtx, g: Tensor, A_re: Tensor, A_im: Tensor | None) -> Tensor:
        V, d, C = g.shape
        g2 = g.view(V * d, C)
        a = (g2 @ A_re.T).view(V, d, C)
        b = g if A_im is None else (g2 @ A_im.T).view(V, d, C)
        kernels = _backend.select_or_torch(g)
        f = kernels.dot_tanh(a, b)
        ctx.save_for_backward(g, a, b, f, A_re, *(() if A_im is None else (A_im,)))
        ctx.kernels = kernels  # type: ignore[attr-defined]
        return f

    @staticmethod
    @differentiable_once
    def backward(ctx: Any, df: Tensor) -> tuple[Tensor | None, Tensor | None, Tensor | None]:
        g, a, b, f, A_re, *rest = ctx.saved_tensors
        A_im = rest[0] if rest else None
        V, d, C = g.shape
        kernels = ctx.kernels
        df = df.contiguous()
        g2 = g.view(V * d, C)
        da = kernels.dot_tanh_grad(df, f, b).view(V * d, C)  # d(features)/d(a)
        db = None if A_im is None else kernels.dot_tanh_grad(df, f, a).view(V * d, C)
        dg = None
        if ctx.needs_input_grad[0]:
            dg = da @ A_re
            if db is None:  # b = g: the direct term too, a t
                kernels.dot_tanh_grad_add_(dg.view(V, d, C), df, f, a)
            else:
                dg.addmm_(db, A_im)
            dg = dg.view(V, d, C)
        dA_re = da.T @ g2 if ctx.needs_input_grad[1] else None
        dA_im = db.T @ g2 if db is not None and ctx.needs_input_grad[2] else None
        return dg, dA_re, dA_im
