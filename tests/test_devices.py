"""The torch kernels on every available device (CPU always, CUDA when present) against the CPU."""

from __future__ import annotations

import pytest
import torch
from conftest import kuhn_mesh, load

import torchcotan as tc


def _values(verts: torch.Tensor, simplices: torch.Tensor) -> list[torch.Tensor]:
    mesh = tc.SimplexMesh(simplices, verts.shape[0])
    v = verts.clone().requires_grad_(True)
    X = torch.linspace(-1, 1, verts.shape[0], dtype=verts.dtype, device=verts.device)[:, None]
    out = [
        mesh.cotan_weights(v),
        mesh.simplex_volumes(v),
        mesh.cotan_laplacian(v).values(),
        mesh.mass_matrix(v, "full").values(),
        mesh.apply_laplacian(v, X.repeat(1, 2)),
        mesh.cotan_weights_intrinsic(mesh.squared_edge_lengths(v)),
    ]
    loss = sum((o * o).sum() for o in out) + mesh.dirichlet_energy(v, X)
    (grad,) = torch.autograd.grad(loss, v)
    return [o.detach() for o in out] + [grad]


@pytest.mark.parametrize("name", ["spot.obj", "octopus-low.mesh"])
def test_torch_kernels_on_device_match_the_cpu(device: torch.device, name: str) -> None:
    verts, simplices = load(name)
    ref = _values(verts, simplices)
    with tc.use_backend("torch"):
        got = _values(verts.to(device), simplices.to(device))
    for a, b in zip(got, ref, strict=True):
        assert a.device.type == device.type
        torch.testing.assert_close(a.cpu(), b, rtol=1e-10, atol=1e-12 * float(b.abs().max()))


def test_layers_on_device(device: torch.device) -> None:
    verts, tets = kuhn_mesh(3, k=4, jitter=0.2)
    ops = tc.compute_operators(verts, tets, k=12)
    x = torch.randn(
        verts.shape[0], 3, dtype=torch.float64, generator=torch.Generator().manual_seed(0)
    )
    layer = tc.nn.LearnedDiffusion(3)
    layer.double()
    ref = layer(x, ops)
    for method in ("spectral", "implicit"):
        layer.method = method
        ref = layer(x, ops)
        got = layer.to(device)(x.to(device), ops.to(device))
        layer.cpu()
        assert got.device.type == device.type
        torch.testing.assert_close(got.cpu(), ref)
    # solves and spectra take device tensors (the factorisations run on the CPU)
    v = verts.to(device)
    B = torch.ones(verts.shape[0], dtype=torch.float64, device=device)
    X = tc.solve_shifted(v, tets.to(device), B, 0.1)
    assert X.device.type == device.type
    torch.testing.assert_close(X.cpu(), tc.solve_shifted(verts, tets, B.cpu(), 0.1))
    evals, evecs = tc.laplacian_eigs(v, tets.to(device), k=6)
    assert evecs.device.type == device.type
    torch.testing.assert_close(evals.cpu(), tc.laplacian_eigs(verts, tets, k=6).evals)
