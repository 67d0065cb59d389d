"""Synthetic meshes for tests, examples and benchmarks."""

from __future__ import annotations

import itertools

import numpy as np
import torch
from torch import Tensor


def kuhn_grid(
    n: int, k: int, jitter: float = 0.0, seed: int = 0, dtype: torch.dtype = torch.float64
) -> tuple[Tensor, Tensor]:
    """The unit cube [0, 1]^n cut into k^n cubes, each into its n! Kuhn simplices.

    A conforming, flat n-simplicial mesh of any dimension ((k+1)^n vertices, n! k^n simplices).
    ``jitter`` moves the interior vertices uniformly by up to ``jitter / k`` per coordinate
    (seeded), which keeps the boundary a cube and the simplices positively oriented for
    ``jitter < 0.5``.

    Returns:
        verts (V, n) of ``dtype`` and simplices (S, n + 1) int64.
    """
    if n < 1 or k < 1:
        raise ValueError(f"kuhn_grid needs n >= 1 and k >= 1, got n={n}, k={k}")
    grid = np.stack(np.meshgrid(*[np.arange(k + 1)] * n, indexing="ij"), -1).reshape(-1, n)
    index = np.arange((k + 1) ** n).reshape((k + 1,) * n)
    cubes = np.stack(np.meshgrid(*[np.arange(k)] * n, indexing="ij"), -1).reshape(-1, n)
    blocks = []
    for perm in itertools.permutations(range(n)):
        cur = cubes.copy()
        chain = [index[tuple(cur.T)]]
        for axis in perm:
            cur = cur.copy()
            cur[:, axis] += 1
            chain.append(index[tuple(cur.T)])
        blocks.append(np.stack(chain, 1))
    verts = grid.astype(np.float64) / k
    if jitter:
        rng = np.random.default_rng(seed)
        interior = np.all((grid > 0) & (grid < k), axis=1)
        verts[interior] += rng.uniform(-jitter, jitter, size=(int(interior.sum()), n)) / k
    return torch.tensor(verts, dtype=dtype), torch.from_numpy(
        np.concatenate(blocks).astype(np.int64)
    )
