"""``Config``: the hyperparameters of features, network and training, stored in the model file."""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from typing import Any

# Adam converts learning rates to the parameters' dtype: float32's largest number is the bound
LR_MAX = 3.4e38


def check_finite_fields(config: Any) -> None:
    """Every float field of a config dataclass is finite (an --lr of nan or inf trained a model
    of NaN parameters, saved without a word)."""
    bad = {
        f.name: getattr(config, f.name)
        for f in fields(config)
        if isinstance(getattr(config, f.name), float) and not math.isfinite(getattr(config, f.name))
    }
    if bad:
        raise ValueError(
            f"{', '.join(bad)} must be finite, got {', '.join(str(v) for v in bad.values())}"
        )


def _opt(default: Any, help: str) -> Any:
    return field(default=default, metadata={"help": help})


@dataclass
class Config:
    """Hyperparameters of features, network and training, all stored in the model file.

    The defaults are the ones measured on SHREC 2007 (see the notebook); every field is also a
    ``train`` option (``--hks-t-min`` for ``hks_t_min``, ``--no-extrinsic`` for a bool).
    """

    k: int = _opt(64, "eigenpairs per mesh, for the HKS and the spectral diffusion")
    hks: int = _opt(16, "heat kernel signature times, log-spaced in [hks_t_min, hks_t_max]")
    hks_t_min: float = _opt(1e-3, "smallest HKS time (on the unit-area or unit-volume mesh)")
    hks_t_max: float = _opt(1.0, "largest HKS time (on the unit-area or unit-volume mesh)")
    hks_normalize: bool = _opt(
        False, "divide the HKS by the heat trace (torchcotan's scale-invariant form)"
    )
    robust: bool = _opt(
        True,
        "robust operators (intrinsic mollification, tufted cover, intrinsic Delaunay) on the mesh as "
        "given; --no-robust cleans it first (needles, fins) and uses the plain cotan operators",
    )
    extrinsic: bool = _opt(
        True,
        "add two rigid-motion invariant features: log distance to the centroid and log |mean curvature normal| (volumes: log distance to the boundary)",
    )
    width: int = _opt(32, "channels of the per-vertex features in the network")
    blocks: int = _opt(4, "diffusion blocks")
    dropout: float = _opt(0.1, "dropout in the per-vertex MLPs and before the head")
    label_smoothing: float = _opt(0.1, "label smoothing of the cross entropy")
    epochs: int = _opt(40, "training epochs (cosine learning-rate decay over them)")
    batch_size: int = _opt(4, "meshes per optimiser step")
    lr: float = _opt(5e-3, "Adam learning rate of the weights")
    time_lr: float = _opt(1e-2, "Adam learning rate of the log diffusion times")
    weight_decay: float = _opt(0.0, "L2 weight decay of the weights")
    test_fraction: float = _opt(
        1 / 3,
        "fraction of every category held out (rounded; at least one mesh each side); 0 trains on "
        "every mesh, to evaluate on another folder or labels file",
    )
    seed: int = _opt(0, "seeds the split, the initialisation, dropout and the batch order")

    def __post_init__(self) -> None:
        check_finite_fields(self)
        positive = ("k", "hks", "width", "blocks", "epochs", "batch_size")
        bad = [name for name in positive if getattr(self, name) < 1]
        if bad:
            raise ValueError(
                f"{', '.join(bad)} must be >= 1, got {[getattr(self, n) for n in bad]}"
            )
        if not 0 < self.hks_t_min <= self.hks_t_max:
            raise ValueError(
                f"need 0 < hks_t_min <= hks_t_max, got {self.hks_t_min}, {self.hks_t_max}"
            )
        if not (0 <= self.dropout < 1 and 0 <= self.label_smoothing < 1):
            raise ValueError(
                f"dropout and label_smoothing must be in [0, 1), got {self.dropout}, {self.label_smoothing}"
            )
        if not 0 <= self.test_fraction < 1:
            raise ValueError(f"test_fraction must be in [0, 1), got {self.test_fraction}")
        if not (0 < self.lr < LR_MAX and 0 < self.time_lr < LR_MAX and self.weight_decay >= 0):
            raise ValueError(
                f"need 0 < lr, time_lr < {LR_MAX:.3g} and weight_decay >= 0, got {self.lr}, "
                f"{self.time_lr}, {self.weight_decay}"
            )
