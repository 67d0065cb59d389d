"""``differentiable_once``: the decorator of every hand-written backward in torchcotan."""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any

import torch
from torch.autograd.function import once_differentiable


def differentiable_once(backward: Callable[..., Any]) -> Callable[..., Any]:
    """``torch.autograd.function.once_differentiable``, and a clear error where the graph of
    this backward is asked for (``create_graph=True``: a gradient penalty, a Hessian).

    torch's decorator raises on a second differentiation only where the incoming gradients
    require grad; otherwise it returns gradients whose dependence on the saved tensors (a
    layer's weights, the positions) is silently dropped: ``autograd.grad`` of a gradient
    penalty with respect to the parameters came out wrong (-110.6 against -111.7 by finite
    differences) without a word. A backward runs with grad mode on exactly when
    ``create_graph=True``, and is refused then, eagerly: also where the second derivative would
    not pass through it (a penalty on another layer's gradient alone), the price of never
    returning a dropped term (a lazy error node would have to see every tensor the backward
    depends on, saved or not)."""
    inner = once_differentiable(backward)

    @functools.wraps(backward)
    def wrapper(ctx: Any, *grads: Any) -> Any:
        if torch.is_grad_enabled():
            raise RuntimeError(
                f"{backward.__qualname__.split('.')[0]} has a hand-written backward, "
                "differentiable once: create_graph=True (a gradient penalty, a Hessian, "
                "gradgradcheck, MAML; torch.autograd.functional's jvp, hvp and hessian set it "
                "themselves) cannot differentiate it; the layers take fused=False for torch's "
                "autograd graph (double backward without gradient features, implicit diffusion "
                "or sparse solves)"
            )
        return inner(ctx, *grads)

    return wrapper
