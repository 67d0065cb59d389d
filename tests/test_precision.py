"""float32 follows float64 on the shared meshes (the local metric is computed stably)."""

from __future__ import annotations

import pytest
import torch
from conftest import SURFACES, TETS, load

import torchcotan as tc


@pytest.mark.parametrize("name", SURFACES + TETS)
def test_float32_agrees_with_float64(name: str, backend: str) -> None:
    verts, simplices = load(name)
    mesh = tc.SimplexMesh(simplices)
    w64 = mesh.cotan_weights(verts)
    w32 = mesh.cotan_weights(verts.float())
    assert w32.dtype == torch.float32
    err = (w32.double() - w64).abs().max() / w64.abs().max()
    assert float(err) <= 1e-4
    m64 = mesh.mass_matrix(verts).values()
    m32 = mesh.mass_matrix(verts.float()).values()
    assert float((m32.double() - m64).abs().max() / m64.abs().max()) <= 1e-5


def test_naive_float32_gram_inverse_would_fail() -> None:
    # the reason for the stable local metric: on bunny.mesh's slivers a float32 Gram inverse is far off
    verts, tets = load("bunny.mesh")
    p = verts.float()[tets]
    E = p[:, 1:] - p[:, :1]
    G = E @ E.transpose(1, 2)
    vol = torch.linalg.det(G).clamp_min(0).sqrt() / 6
    K32 = vol[:, None, None] * torch.linalg.inv(G)
    p64 = verts[tets]
    E64 = p64[:, 1:] - p64[:, :1]
    G64 = E64 @ E64.transpose(1, 2)
    K64 = torch.linalg.det(G64).sqrt()[:, None, None] / 6 * torch.linalg.inv(G64)
    naive_err = float((K32.double() - K64).abs().max() / K64.abs().max())
    assert naive_err > 1e-4
