"""Shared fixtures: dtypes, meshes (synthetic and real), and independent reference implementations."""

from __future__ import annotations

import itertools
import math
from pathlib import Path

import numpy as np
import pytest
import torch

import torchcotan as tc
from torchcotan.io import load_mesh
from torchcotan.meshes import kuhn_grid

DATA = Path(__file__).parent / "data"

SURFACES = ["spot.obj", "bunny.off", "camelhead.off", "3holes.off"]
TETS = ["octopus-low.mesh", "bunny.mesh"]


@pytest.fixture(params=[torch.float64, torch.float32], ids=["f64", "f32"])
def dtype(request: pytest.FixtureRequest) -> torch.dtype:
    return request.param


DEVICES = ["cpu"] + (["cuda"] if torch.cuda.is_available() else [])


@pytest.fixture(params=DEVICES)
def device(request: pytest.FixtureRequest) -> torch.device:
    """Every available device: the CPU always, CUDA when present (the torch kernels run there)."""
    return torch.device(request.param)


@pytest.fixture(params=["numba", "torch"])
def backend(request: pytest.FixtureRequest):  # type: ignore[no-untyped-def]
    with tc.use_backend(request.param):
        yield request.param


def load(name: str, dtype: torch.dtype = torch.float64) -> tuple[torch.Tensor, torch.Tensor]:
    return load_mesh(DATA / name, dtype=dtype)


def kuhn_mesh(
    n: int, k: int = 2, jitter: float = 0.0, seed: int = 0, dtype: torch.dtype = torch.float64
) -> tuple[torch.Tensor, torch.Tensor]:
    """[0, 1]^n cut into k^n cubes, each into the n! Kuhn simplices; interior vertices jittered."""
    return kuhn_grid(n, k, jitter, seed, dtype)


def random_simplices(
    n: int, m: int, num: int = 6, seed: int = 0, dtype: torch.dtype = torch.float64
) -> tuple[torch.Tensor, torch.Tensor]:
    """A small mesh of ``num`` n-simplices in R^m sharing vertices (well shaped: jittered regular)."""
    rng = np.random.default_rng(seed)
    V = n + 1 + num
    verts = rng.normal(size=(V, m))
    simplices = np.stack([rng.choice(V, size=n + 1, replace=False) for _ in range(num)])
    return torch.tensor(verts, dtype=dtype), torch.from_numpy(simplices)


def embed(verts: torch.Tensor, m: int, seed: int = 0) -> torch.Tensor:
    """Place (V, n) points in R^m by a random isometry (orthonormal frame plus translation)."""
    rng = np.random.default_rng(seed)
    q, _ = np.linalg.qr(rng.normal(size=(m, m)))
    frame = torch.tensor(q[:, : verts.shape[1]].T, dtype=verts.dtype)
    return verts @ frame + torch.tensor(rng.normal(size=m), dtype=verts.dtype)


# ----------------------------------------------------------------------------- references
def _volume(points: np.ndarray) -> float:
    r = points.shape[0] - 1
    if r == 0:
        return 1.0  # the note's convention for 0-simplices
    d = points[1:] - points[0]
    return math.sqrt(max(np.linalg.det(d @ d.T), 0.0)) / math.factorial(r)


def _inward_normal(points: np.ndarray, a: int) -> np.ndarray:
    """Unit normal of the facet opposite vertex a, inside the simplex's affine hull, towards a."""
    facet = np.delete(points, a, axis=0)
    x = points[a] - facet[0]
    d = (facet[1:] - facet[0]).T  # m x (n-1)
    if d.shape[1]:
        x = x - d @ np.linalg.lstsq(d, x, rcond=None)[0]
    return x / np.linalg.norm(x)


def naive_dihedral_weights(
    verts: torch.Tensor, simplices: torch.Tensor
) -> dict[tuple[int, int], float]:
    """The note's formula, simplex by simplex: w_ij = 1/(n(n-1)) sum vol(s_ij) cot(theta_ij)."""
    P = verts.detach().double().numpy()
    weights: dict[tuple[int, int], float] = {}
    for simplex in simplices.tolist():
        pts = P[simplex]
        n = len(simplex) - 1
        for a, b in itertools.combinations(range(n + 1), 2):
            key = (min(simplex[a], simplex[b]), max(simplex[a], simplex[b]))
            if n == 1:
                w = 1.0 / np.linalg.norm(pts[1] - pts[0])
            else:
                cos = -float(_inward_normal(pts, a) @ _inward_normal(pts, b))
                sin = math.sqrt(max(1.0 - cos * cos, 0.0))
                rest = [c for c in range(n + 1) if c not in (a, b)]
                w = _volume(pts[rest]) * cos / sin / (n * (n - 1))
            weights[key] = weights.get(key, 0.0) + w
    return weights


def naive_laplacian(
    verts: torch.Tensor, simplices: torch.Tensor, num_verts: int | None = None
) -> np.ndarray:
    V = verts.shape[0] if num_verts is None else num_verts
    L = np.zeros((V, V))
    for (i, j), w in naive_dihedral_weights(verts, simplices).items():
        L[i, j] -= w
        L[j, i] -= w
        L[i, i] += w
        L[j, j] += w
    return L


def autograd_volumes(verts: torch.Tensor, simplices: torch.Tensor) -> torch.Tensor:
    """Plain torch reference: sqrt(det G) / n!, differentiated by torch.autograd."""
    p = verts[..., simplices, :]
    E = p[..., 1:, :] - p[..., :1, :]
    G = E @ E.transpose(-1, -2)
    return torch.linalg.det(G).sqrt() / math.factorial(simplices.shape[1] - 1)


def autograd_edge_weights(
    verts: torch.Tensor, simplices: torch.Tensor, mesh: tc.SimplexMesh
) -> torch.Tensor:
    """Plain torch reference: the FEM form K = V G^{-1}, autograd through inverse and determinant."""
    n = simplices.shape[1] - 1
    p = verts[..., simplices, :]
    E = p[..., 1:, :] - p[..., :1, :]
    G = E @ E.transpose(-1, -2)
    vol = torch.linalg.det(G).sqrt() / math.factorial(n)
    K = vol[..., None, None] * torch.linalg.inv(G)
    D = torch.cat([-torch.ones(n, 1, dtype=verts.dtype), torch.eye(n, dtype=verts.dtype)], 1)
    Kfull = D.T @ K @ D
    order = tc.simplex_edge_order(n)
    local = -Kfull[..., order[:, 0], order[:, 1]]
    out = local.new_zeros((*local.shape[:-2], mesh.num_edges + 1))
    return out.index_add(-1, mesh.pair_edges.reshape(-1), local.reshape((*local.shape[:-2], -1)))[
        ..., : mesh.num_edges
    ]


def dense(x: torch.Tensor) -> np.ndarray:
    return x.detach().to_dense().double().numpy()
