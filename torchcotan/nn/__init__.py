"""``torch.nn.Module`` layers: they hold options and parameters and call functional code; the
DiffusionNet network is built from them."""

from .blocks import DiffusionNetBlock, global_pool
from .diffusion import LearnedDiffusion
from .diffusion_net import DiffusionNet
from .gradient_features import SpatialGradientFeatures
from .smoothing import LaplacianSmoothing
from .spectral import SpectralFeatures

__all__ = [
    "DiffusionNet",
    "DiffusionNetBlock",
    "LaplacianSmoothing",
    "LearnedDiffusion",
    "SpatialGradientFeatures",
    "SpectralFeatures",
    "global_pool",
]
