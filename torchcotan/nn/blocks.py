"""DiffusionNet building blocks: the residual diffusion block and pooling over the meshes of a batch.

Sharp, Attaiki, Crane, Ovsjanikov, "DiffusionNet: Discretization Agnostic Learning on Surfaces",
ACM TOG 2022. Both work for any simplex dimension (the ``Operators`` decide).
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import Tensor, nn

from .._checks import (
    as_int,
    as_positive_ints,
    as_real,
    check_bool,
    check_finite,
    check_floating,
    check_like_params,
)
from ..functional.gradients import apply_vertex_gradient
from ..operators import Operators, PackedOperators, pack_operators
from ._mlp import dropout_keep, mini_mlp
from .diffusion import LearnedDiffusion
from .gradient_features import SpatialGradientFeatures

POOL_MODES = ("mean", "max", "mean+max")


class Dropout(nn.Dropout):
    """``torch.nn.Dropout`` with the mask of ``dropout_keep``: the same computation (in training,
    zero each entry with probability p and scale the rest by 1 / (1 - p)), with a mask drawn
    many times faster on the CPU than by the Bernoulli sampler ``torch.nn.functional.dropout``
    uses (1.2 ms for a (1500, 64) float32 tensor here; ``torch.rand_like`` 0.27 ms, random bits
    for p = 0.5 0.04 ms), which made dropout a fifth of a DiffusionNet training step on meshes
    of that size."""

    def forward(self, x: Tensor) -> Tensor:
        if not self.training or self.p == 0.0:
            return x
        if self.p == 1.0:
            return torch.zeros_like(x)
        return x * dropout_keep(x, self.p, 1.0 / (1.0 - self.p))


class DiffusionNetBlock(nn.Module):
    """One DiffusionNet block: ``out = x + MLP([x, diffuse(x), gradient features])``.

    ``diffuse`` is ``LearnedDiffusion`` (heat diffusion of every channel c for a learned time
    t_c > 0). The gradient features (``with_gradient_features``) are
    ``SpatialGradientFeatures`` of the per-vertex gradients of the diffused channels
    (``ops.grad_values``): DiffusionNet's complex-linear form on surfaces in R^3 (tangent
    frames), real inner products of ambient gradients otherwise (tetrahedra, flat meshes,
    curves). The MLP acts on every vertex alone, on the concatenation (2C or 3C channels), and
    maps back to C channels, added to x as a residual. It is DiffusionNet's ``MiniMLP``:
    ``Linear(., h_1), ReLU, Dropout, Linear(h_1, h_2), ..., ReLU, Dropout, Linear(h_last, C)``
    (dropout before every linear layer but the first, no activation after the last).

    Args:
        C_width: C, the channels in and out.
        mlp_hidden_dims: the widths of the MLP's hidden layers; None: ``(C, C)``, DiffusionNet's
            default; ``()``: a single linear layer.
        dropout: the probability of the MLP's dropout layers; True: 0.5 (DiffusionNet's), False:
            0. The dropout layers exist even at 0, so the state-dict keys do not depend on it.
        diffusion_method: "spectral" (truncated eigenbasis) or "implicit" (backward Euler), see
            ``LearnedDiffusion``.
        init_time: the initial diffusion times, in squared length units of the mesh: one positive
            float for every channel, or C of them (a sequence or a (C,) tensor; for instance
            ``torch.logspace(-3, -1, C)`` to start at several scales on unit-area meshes).
        with_gradient_features: add the spatial gradient features (needs ``ops.grad_values``,
            built by ``compute_operators`` by default).
        with_gradient_rotations: their complex (rotating) form, see ``SpatialGradientFeatures``.
        fused: run the MLP (and the gradient features) as hand-written autograd
            Functions (``nn._mlp.mini_mlp``): the same computation with fewer passes over
            memory, differentiable once and not under ``torch.func`` transforms. False runs
            the autograd graph of the same layers (double backward; ``vmap`` with spectral
            diffusion and without gradient features: the vertex gradient's sparse product and
            the sparse solves are differentiable once and take no ``torch.func`` transform);
            an enabled autocast does too.

    Shape:
        x (V, C) with ``ops`` an ``Operators``; (B, V, C) for B fields on one mesh; or packed
        (sum V_i, C) with ``ops`` a ``PackedOperators`` or a sequence of ``Operators``, one per
        mesh, in order. The output has the shape of x.
    """

    def __init__(
        self,
        C_width: int,
        mlp_hidden_dims: Sequence[int] | None = None,
        dropout: bool | float = True,
        diffusion_method: str = "spectral",
        init_time: float | Sequence[float] | Tensor = 1e-3,
        with_gradient_features: bool = False,
        with_gradient_rotations: bool = True,
        fused: bool = True,
    ) -> None:
        super().__init__()
        width = as_int(C_width)
        if width is None or width < 1:
            raise ValueError(f"C_width must be an int >= 1, got {C_width!r}")
        C_width = width
        dims = as_positive_ints((C_width, C_width) if mlp_hidden_dims is None else mlp_hidden_dims)
        if dims is None:
            raise ValueError(f"mlp_hidden_dims must be ints >= 1, got {mlp_hidden_dims!r}")
        hidden = dims
        rate = (0.5 if dropout else 0.0) if isinstance(dropout, bool) else as_real(dropout)
        if rate is None:
            raise TypeError(f"dropout must be a bool or a float in [0, 1), got {dropout!r}")
        p = rate
        if not 0.0 <= p < 1.0:
            raise ValueError(f"dropout must be a bool or a probability in [0, 1), got {dropout!r}")
        self.C_width, self.mlp_hidden_dims, self.dropout = C_width, hidden, p
        fused = check_bool(fused, "fused")
        with_gradient_features = check_bool(with_gradient_features, "with_gradient_features")
        with_gradient_rotations = check_bool(with_gradient_rotations, "with_gradient_rotations")
        self.fused = fused
        self.diffusion = LearnedDiffusion(C_width, method=diffusion_method, init_time=init_time)
        self.gradient_features = (
            SpatialGradientFeatures(C_width, with_gradient_rotations, fused=fused)
            if with_gradient_features
            else None
        )
        sizes = ((3 if with_gradient_features else 2) * C_width, *hidden, C_width)
        layers: list[nn.Module] = []
        for i in range(len(sizes) - 1):
            if i > 0:
                layers += [nn.ReLU(), Dropout(p)]
            layers.append(nn.Linear(sizes[i], sizes[i + 1]))
        self.mlp = nn.Sequential(*layers)

    def forward(self, x: Tensor, ops: Operators | PackedOperators | Sequence[Operators]) -> Tensor:
        check_floating(x, "x")
        first = self.mlp[0]
        assert isinstance(first, nn.Linear)
        check_like_params(x, first.weight, "x", "DiffusionNetBlock", "block")
        if x.ndim not in (2, 3) or x.shape[-1] != self.C_width:
            raise ValueError(
                f"x must have shape (V, {self.C_width}), (B, V, {self.C_width}) or packed "
                f"(sum V_i, {self.C_width}), got {tuple(x.shape)}"
            )
        if isinstance(ops, Sequence):
            ops = pack_operators(ops)
        diffused = self.diffusion(x, ops)
        parts = [x, diffused]
        if self.gradient_features is not None:
            parts.append(self._gradient_features(diffused, ops))
        return x + self._mlp(parts)

    def _mlp(self, parts: list[Tensor]) -> Tensor:
        """``self.mlp(torch.cat(parts, -1))``, run as one fused autograd Function
        (``nn._mlp.mini_mlp``: the same layers and dropout, about half the memory and the
        elementwise kernels of the autograd graph, and no concatenated copy); with
        ``fused=False`` or under autocast, the Sequential itself."""
        # getattr: modules pickled whole before the option have no attribute (fused then)
        if not getattr(self, "fused", True) or torch.is_autocast_enabled(parts[0].device.type):
            return self.mlp(torch.cat(parts, dim=-1))
        linears = [m for m in self.mlp if isinstance(m, nn.Linear)]
        rates = [m.p if m.training else 0.0 for m in self.mlp if isinstance(m, nn.Dropout)]
        weights = [lin.weight for lin in linears]
        return mini_mlp(parts, weights, [lin.bias for lin in linears], rates)

    def _gradient_features(self, h: Tensor, ops: Operators | PackedOperators) -> Tensor:
        assert self.gradient_features is not None
        if ops.grad_values is None:
            raise ValueError(
                "with_gradient_features needs the gradient operator in ops: "
                "compute_operators(..., gradients=True), the default (a packed batch holds it "
                "when all its meshes have one with the same number of components and frames of "
                "one shape: surfaces in R^3 and flat meshes in R^2 cannot share a batch)"
            )
        complex_form = ops.frames is not None and tuple(ops.frames.shape[1:]) == (2, 3)
        values = ops.grad_values.to(h.dtype)
        if h.ndim == 2:
            grads = apply_vertex_gradient(ops.pattern, values, h)  # (V, d, C)
            return self.gradient_features(grads, complex_form, check_finite=False)
        B, V, C = h.shape  # B fields on one mesh: one product for all of them
        grads = apply_vertex_gradient(ops.pattern, values, h.permute(1, 0, 2).reshape(V, B * C))
        grads = grads.reshape(V, -1, B, C).permute(2, 0, 1, 3).reshape(B * V, -1, C)
        return self.gradient_features(grads, complex_form, check_finite=False).reshape(B, V, C)

    def extra_repr(self) -> str:
        return (
            f"C_width={self.C_width}, mlp_hidden_dims={self.mlp_hidden_dims}, "
            f"dropout={self.dropout}, gradient_features={self.gradient_features is not None}, "
            f"fused={getattr(self, 'fused', True)}"
        )


def global_pool(
    x: Tensor,
    ops: Operators | PackedOperators | Sequence[Operators],
    mode: str = "mean",
    *,
    check_x: bool = True,
) -> Tensor:
    """Pool per-vertex features into one vector per mesh.

    "mean" is the mass-weighted mean ``sum_v m_v x_v / sum_v m_v`` (m the lumped vertex masses
    of ``ops``: the integral of x over the mesh divided by its volume, so it does not depend on
    how densely the mesh is sampled); "max" the per-channel maximum over the mesh's vertices;
    "mean+max" both, concatenated ``[mean, max]``. Differentiable with respect to x (at ties, the
    gradient of the max is shared equally, as ``torch.amax``).

    Args:
        x: per-vertex features, floating point.
        check_x: check that x is finite (one host synchronisation); layers whose inputs were
            checked pass False.
        ops: one ``Operators``; or, for a packed x, a ``PackedOperators`` or a sequence of B
            ``Operators``, one per mesh, in order.
        mode: "mean", "max" or "mean+max".

    Shape:
        x (V, C) with one ``Operators`` -> (C,), or (2C,) for "mean+max"; packed x (sum V_i, C)
        with B meshes -> (B, C), or (B, 2C).
    """
    if mode not in POOL_MODES:
        raise ValueError(f"mode must be one of {POOL_MODES}, got {mode!r}")
    if not isinstance(x, Tensor):
        raise TypeError(f"x must be a torch.Tensor (V, C), got {type(x).__name__}")
    if not x.is_floating_point():
        raise TypeError(f"x must be a floating point tensor (V, C), got {x.dtype}")
    if x.ndim != 2:
        raise ValueError(f"x must have shape (V, C), got {tuple(x.shape)}")
    if check_x:
        check_finite(x, "x")
    if isinstance(ops, PackedOperators):
        sizes, mass, vert_to_mesh = list(ops.sizes), ops.mass, ops.vert_to_mesh
    elif isinstance(ops, (Operators, Sequence)):
        meshes = [ops] if isinstance(ops, Operators) else list(ops)
        if not meshes:
            raise ValueError("ops must hold at least one Operators, got an empty sequence")
        bad = sorted({type(o).__name__ for o in meshes if not isinstance(o, Operators)})
        if bad:
            raise TypeError(f"ops must be a sequence of Operators, got elements of type {bad}")
        sizes = [o.num_verts for o in meshes]
        mass = torch.cat([o.mass for o in meshes])
        vert_to_mesh = torch.repeat_interleave(torch.arange(len(sizes)), torch.tensor(sizes))
    else:
        raise TypeError(
            f"ops must be Operators, PackedOperators or a sequence of Operators, got {type(ops).__name__}"
        )
    if x.shape[0] != sum(sizes):
        raise ValueError(
            f"x must have {sum(sizes)} rows for meshes of {sizes} vertices, got {tuple(x.shape)}"
        )
    if min(sizes) < 1:
        raise ValueError(f"every mesh needs at least one vertex to pool over, got {sizes}")
    B = len(sizes)
    # means are summed in float32 at least: a float16 total mass overflows beyond 65504 (a mesh
    # in millimetres), and autocast is off while they are
    acc = torch.promote_types(x.dtype, torch.float32)
    if B == 1 and mode == "mean":  # one mesh: one product, no scatter
        mass = mass.to(device=x.device, dtype=acc)
        with torch.autocast(x.device.type, enabled=False):
            mean = ((mass / mass.sum()) @ x.to(acc)).to(x.dtype)
        return mean if isinstance(ops, Operators) else mean[None]
    vert_to_mesh = vert_to_mesh.to(x.device)
    pooled = []
    if mode in ("mean", "mean+max"):
        mass = mass.to(device=x.device, dtype=acc)
        total = mass.new_zeros(B).index_add(0, vert_to_mesh, mass)
        weight = mass / total[vert_to_mesh]
        mean = mass.new_zeros(B, x.shape[1]).index_add(0, vert_to_mesh, weight[:, None] * x.to(acc))
        pooled.append(mean.to(x.dtype))
    if mode in ("max", "mean+max"):
        index = vert_to_mesh[:, None].expand_as(x)
        init = x.new_full((B, x.shape[1]), float("-inf"))
        pooled.append(init.scatter_reduce(0, index, x, "amax", include_self=False))
    out = torch.cat(pooled, dim=1)
    return out[0] if isinstance(ops, Operators) else out
