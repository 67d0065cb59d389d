"""``SegConfig``: the hyperparameters of features, network and training, stored in the model file."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from ..classify.config import LR_MAX, check_finite_fields

STRETCH_MAX = 3.0  # stretches by up to e^3 = 20 along an axis: beyond, no longer the same shape


def _opt(default: Any, help: str) -> Any:
    return field(default=default, metadata={"help": help})


@dataclass
class SegConfig:
    """Hyperparameters of the part segmentation, all stored in the model file; every field is
    also a ``train`` option (``--hks-t-min`` for ``hks_t_min``, ``--no-gradient-features``)."""

    k: int = _opt(128, "eigenpairs per mesh, for the HKS/WKS and the spectral diffusion")
    hks: int = _opt(16, "heat kernel signature times, log-spaced in [hks_t_min, hks_t_max]")
    hks_t_min: float = _opt(1e-3, "smallest HKS time (on the unit-area or unit-volume mesh)")
    hks_t_max: float = _opt(1.0, "largest HKS time (on the unit-area or unit-volume mesh)")
    wks: int = _opt(16, "wave kernel signature energies (0: none)")
    extrinsic: bool = _opt(
        True,
        "add two rigid-motion invariant features: log distance to the centroid and log |mean curvature normal| (volumes: log distance to the boundary)",
    )
    shape: bool = _opt(
        True,
        "add local shape features: the principal axes of the mesh within 4 radii of every vertex "
        "(rigid-motion invariant; see segment.shape); models saved before the option had none",
    )
    robust: bool = _opt(
        True,
        "robust operators (mollification, tufted cover, intrinsic Delaunay) on every face as given; "
        "--no-robust cleans needles and fins away first (models saved before the option did)",
    )
    augment: int = _opt(
        4,
        "stretched copies of every training mesh (0: none): each epoch takes one version of each "
        "mesh at random (see segment.augment); the operators of the training meshes take "
        "augment + 1 times the time (once: they are cached, augment more files per mesh) and memory",
    )
    stretch: float = _opt(
        0.4, "the stretches' largest |log factor| along each of their random orthogonal axes"
    )
    width: int = _opt(64, "channels of the per-vertex features in the network")
    blocks: int = _opt(4, "DiffusionNet blocks")
    gradient_features: bool = _opt(True, "DiffusionNet's spatial gradient features")
    dropout: float = _opt(0.2, "dropout in the blocks' MLPs")
    label_smoothing: float = _opt(0.1, "label smoothing of the cross entropy")
    epochs: int = _opt(80, "training epochs (cosine learning-rate decay over them)")
    batch_size: int = _opt(4, "meshes per optimiser step (one packed batch)")
    lr: float = _opt(2e-3, "Adam learning rate")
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
        if isinstance(self.augment, bool) or not isinstance(self.augment, int):
            raise TypeError(f"augment must be an int, got {self.augment!r}")
        for name in ("wks", "augment"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        if not 0 <= self.stretch <= STRETCH_MAX:
            raise ValueError(
                f"stretch must be in [0, {STRETCH_MAX}] (factors up to e^{STRETCH_MAX} along an "
                f"axis), got {self.stretch}"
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
        if not 0 < self.lr < LR_MAX:
            raise ValueError(f"lr must be > 0 and below {LR_MAX:.3g}, got {self.lr}")
