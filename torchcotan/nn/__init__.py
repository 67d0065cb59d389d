"""Thin ``torch.nn.Module`` wrappers: they hold options and parameters and call functional code."""

from .diffusion import LearnedDiffusion
from .smoothing import LaplacianSmoothing
from .spectral import SpectralFeatures

__all__ = ["LaplacianSmoothing", "LearnedDiffusion", "SpectralFeatures"]
