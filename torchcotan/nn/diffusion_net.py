"""``DiffusionNet``: the network of Sharp et al. (2022) for any simplex dimension, on one mesh or
a packed batch, with outputs per vertex, per simplex or per mesh."""

from __future__ import annotations

from collections.abc import Callable, Sequence

from torch import Tensor, nn

from .._checks import (
    LOG_HINT,
    as_int,
    as_positive_ints,
    check_finite,
    check_floating,
    check_like_params,
)
from ..operators import Operators, PackedOperators, pack_operators
from .blocks import DiffusionNetBlock, global_pool

OUTPUTS = ("vertices", "faces", "global_mean")


class DiffusionNet(nn.Module):
    """A linear lift, ``N_block`` DiffusionNet blocks, a linear map to the outputs.

    Each block diffuses its features for learned per-channel times, takes the rotation-invariant
    spatial gradient features of the diffused features (``SpatialGradientFeatures``: tangent
    gradients on surfaces, ambient gradients on full-dimensional meshes such as tetrahedra),
    and adds an MLP of ``[x, diffused x, gradient features]`` to x. Nothing depends on the
    discretisation but through the operators, so one network runs on surfaces and volumes.

    Args:
        C_in, C_out: input and output channels per vertex.
        C_width: channels inside the network.
        N_block: number of blocks.
        outputs_at: "vertices" (V, C_out); "faces" (S, C_out), the mean over each simplex's
            vertices (``ops.simplices``); "global_mean" the mass-weighted mean over each mesh,
            (C_out,) for one mesh and (num_meshes, C_out) for a packed batch.
        last_activation: applied to the output (e.g. ``torch.nn.functional.log_softmax``).
        dropout: the MLPs' dropout, True for 0.5 (DiffusionNet's), False for none, or a float.
        diffusion_method: "spectral" (eigenbasis, the default) or "implicit" (sparse Cholesky).
        with_gradient_features: use the spatial gradient features (needs ``ops.grad_values``,
            which ``compute_operators`` builds by default).
        with_gradient_rotations: the complex (rotating) form of the gradient features.
        mlp_hidden_dims: the blocks' MLP widths (default ``(C_width, C_width)``).
        init_time: the blocks' initial diffusion times (see ``DiffusionNetBlock``).
        fused: the blocks' hand-written Functions (default; differentiable once); False for the
            autograd graph of the same layers (double backward, ``torch.func`` transforms).
            The vertex gradient operator's product is differentiable once either way.

    Call ``net(x, ops)``: x (V, C_in) with one ``Operators``, or the meshes' x concatenated
    (sum V_i, C_in) with a ``PackedOperators`` or a sequence of ``Operators`` (packed on the
    call; pack once with ``torchcotan.pack_operators`` to reuse). Packed batches run every
    sparse product and dense product as one call for all meshes.
    """

    def __init__(
        self,
        C_in: int,
        C_out: int,
        C_width: int = 128,
        N_block: int = 4,
        outputs_at: str = "vertices",
        last_activation: Callable[[Tensor], Tensor] | None = None,
        dropout: bool | float = True,
        diffusion_method: str = "spectral",
        with_gradient_features: bool = True,
        with_gradient_rotations: bool = True,
        mlp_hidden_dims: Sequence[int] | None = None,
        init_time: float | Sequence[float] | Tensor = 1e-3,
        fused: bool = True,
    ) -> None:
        super().__init__()
        sizes = []
        for name, given in (
            ("C_in", C_in),
            ("C_out", C_out),
            ("C_width", C_width),
            ("N_block", N_block),
        ):
            value = as_int(given)
            if value is None or value < 1:
                raise ValueError(f"{name} must be a positive int, got {given!r}")
            sizes.append(value)
        C_in, C_out, C_width, N_block = sizes
        if mlp_hidden_dims is not None:
            dims = as_positive_ints(mlp_hidden_dims)  # a list, a generator, a numpy array
            if dims is None:
                raise ValueError(
                    f"mlp_hidden_dims must be a sequence of positive ints, got {mlp_hidden_dims!r}"
                )
            mlp_hidden_dims = dims
        if last_activation is not None and not callable(last_activation):
            raise TypeError(
                "last_activation must be None or a callable (e.g. torch.nn.LogSoftmax(dim=-1)), "
                f"got {type(last_activation).__name__}"
            )
        if outputs_at not in OUTPUTS:
            raise ValueError(f"outputs_at must be one of {OUTPUTS}, got {outputs_at!r}")
        self.C_in, self.C_out, self.outputs_at = C_in, C_out, outputs_at
        self.last_activation = last_activation
        self.first_lin = nn.Linear(C_in, C_width)
        self.blocks = nn.ModuleList(
            DiffusionNetBlock(
                C_width,
                mlp_hidden_dims=mlp_hidden_dims,
                dropout=dropout,
                diffusion_method=diffusion_method,
                init_time=init_time,
                with_gradient_features=with_gradient_features,
                with_gradient_rotations=with_gradient_rotations,
                fused=fused,
            )
            for _ in range(N_block)
        )
        self.last_lin = nn.Linear(C_width, C_out)

    def forward(self, x: Tensor, ops: Operators | PackedOperators | Sequence[Operators]) -> Tensor:
        if isinstance(ops, (list, tuple)):
            ops = pack_operators(ops)
        if not isinstance(ops, (Operators, PackedOperators)):
            raise TypeError(
                f"ops must be Operators, PackedOperators or a sequence of Operators, got {type(ops).__name__}"
            )
        check_floating(x, "x")
        check_like_params(x, self.first_lin.weight, "x", "DiffusionNet", "net")
        if x.ndim != 2 or x.shape != (ops.num_verts, self.C_in):
            got = tuple(x.shape)
            raise ValueError(
                f"x must have shape ({ops.num_verts}, {self.C_in}) (vertices of ops, C_in), got {got}"
            )
        check_finite(x, "x", LOG_HINT)
        h = self.first_lin(x)
        for block in self.blocks:
            h = block(h, ops)
        h = self.last_lin(h)
        if self.outputs_at == "faces":
            if ops.simplices is None:
                if isinstance(ops, PackedOperators):
                    raise ValueError(
                        'outputs_at="faces" needs the simplices of every mesh of the batch: '
                        "pack_operators leaves them out where a mesh has none or where the "
                        "meshes' simplex dimensions differ (surfaces and tets in one batch: "
                        "batch them apart)"
                    )
                raise ValueError(
                    'outputs_at="faces" needs ops.simplices (compute_operators keeps them)'
                )
            h = h[ops.simplices].mean(1)
        elif self.outputs_at == "global_mean":
            h = global_pool(h, ops, "mean", check_x=False)  # x was checked
        return h if self.last_activation is None else self.last_activation(h)

    def extra_repr(self) -> str:
        return f"C_in={self.C_in}, C_out={self.C_out}, outputs_at={self.outputs_at!r}"
