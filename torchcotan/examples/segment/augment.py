"""``random_stretch``: the training meshes' augmentation, a stretch along random orthogonal axes.

The inputs of the segmentation are intrinsic or rigid-motion invariant, so rotating or moving a
mesh teaches the network nothing. A stretch does: it changes the shape (an elongated or a
squat version of the same animal, bust or cup), and so the HKS, WKS, curvature and local shape
features, while the part labels stay those of the faces. Each training mesh is prepared once as
given and ``augment`` times stretched; every epoch takes one of its versions at random.
"""

from __future__ import annotations

import torch
from torch import Tensor


def random_stretch(m: int, strength: float, generator: torch.Generator) -> Tensor:
    """A random (m, m) stretch ``Q diag(d) Q^T``, float64, symmetric positive definite.

    Q's columns, the axes, are a uniformly (Haar) distributed orthonormal basis (QR of a
    Gaussian matrix with R's diagonal made positive) and ``log d_i`` is uniform in
    ``[-strength, strength]``: the mesh (row vectors times the matrix) is scaled by ``d_i``
    along the i-th axis. The mesh is scaled to unit area (or volume) afterwards, so only the
    ratios of the d_i matter.

    Args:
        m: the dimension of the vertex positions.
        strength: the largest |log d_i|, >= 0 (0: the identity).
        generator: the source of randomness (a seeded ``torch.Generator``: the same seed gives
            the same stretches).

    Returns:
        (m, m) float64 tensor.
    """
    if isinstance(m, bool) or not (isinstance(m, int) and m >= 1):
        raise ValueError(f"m must be an int >= 1, got {m!r}")
    if not strength >= 0.0:  # also refuses NaN
        raise ValueError(f"strength must be >= 0, got {strength!r}")
    gauss = torch.randn(m, m, generator=generator, dtype=torch.float64)
    q, r = torch.linalg.qr(gauss)
    q = q * torch.sign(torch.diagonal(r))[None, :]  # Haar (QR's own signs are not uniform)
    log_d = (2.0 * torch.rand(m, generator=generator, dtype=torch.float64) - 1.0) * strength
    return (q * log_d.exp()[None, :]) @ q.T
