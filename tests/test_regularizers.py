"""laplacian_smoothing_loss against PyTorch3D's definitions, written out independently here."""

from __future__ import annotations

import pytest
import torch
from conftest import kuhn_mesh, load

import torchcotan as tc
from torchcotan.functional import regularizers


def _pytorch3d_style(verts: torch.Tensor, faces: torch.Tensor, method: str) -> torch.Tensor:
    """PyTorch3D's mesh_laplacian_smoothing for one mesh: its cot_laplacian (cot a + cot b from
    side lengths, no 1/2, no diagonal), inverse summed face areas, uniform laplacian_packed."""
    V = verts.shape[0]
    v0, v1, v2 = (verts[faces[:, i]] for i in range(3))
    A, B, C = (v1 - v2).norm(dim=1), (v0 - v2).norm(dim=1), (v0 - v1).norm(dim=1)
    s = 0.5 * (A + B + C)
    # PyTorch3D clamps the squared area at 1e-12 (a float32 guard that changes tiny triangles of
    # small meshes such as the bunny); the definition itself is the exact area
    area = (s * (s - A) * (s - B) * (s - C)).clamp_min(1e-300).sqrt()
    cota = (B * B + C * C - A * A) / area / 4
    cotb = (A * A + C * C - B * B) / area / 4
    cotc = (A * A + B * B - C * C) / area / 4
    ii = faces[:, [1, 2, 0]].reshape(-1)
    jj = faces[:, [2, 0, 1]].reshape(-1)
    W = torch.zeros(V, V, dtype=verts.dtype)
    W.index_put_((ii, jj), torch.stack([cota, cotb, cotc], 1).reshape(-1), accumulate=True)
    W = W + W.T
    inv_areas = torch.zeros(V, dtype=verts.dtype).index_add(
        0, faces.reshape(-1), area.repeat_interleave(3)
    )
    inv_areas = torch.where(inv_areas > 0, 1 / inv_areas, inv_areas)[:, None]
    if method == "uniform":
        adj = (W != 0).to(verts.dtype)
        deg = adj.sum(1, keepdim=True)
        loss = adj @ verts / torch.where(deg > 0, deg, 1.0) - verts
    elif method == "cot":
        norm_w = W.sum(1, keepdim=True)
        norm_w = torch.where(norm_w > 0, 1 / norm_w, norm_w)
        loss = W @ verts * norm_w - verts
    else:
        loss = (W @ verts - W.sum(1, keepdim=True) * verts) * 0.25 * inv_areas
    return loss.norm(dim=1).mean()


@pytest.mark.parametrize("method", ["uniform", "cot", "cotcurv"])
def test_matches_pytorch3d_definitions(method: str) -> None:
    verts, faces = load("bunny.off")
    ours = tc.laplacian_smoothing_loss(verts, faces, method)
    torch.testing.assert_close(ours, _pytorch3d_style(verts, faces, method), rtol=1e-9, atol=0)


@pytest.mark.parametrize("method", ["uniform", "cot", "cotcurv"])
def test_gradient_modes(method: str) -> None:
    verts, faces = kuhn_mesh(2, k=3, jitter=0.2)
    # a clearly curved surface: on a flat one the residuals vanish and |.| is not smooth there
    lift = torch.rand(
        verts.shape[0], 1, dtype=verts.dtype, generator=torch.Generator().manual_seed(0)
    )
    verts = torch.cat([verts, 0.3 * lift], 1)
    mesh = tc.SimplexMesh(faces)
    v = verts.clone().requires_grad_(True)
    full = tc.laplacian_smoothing_loss

    def frozen(x: torch.Tensor) -> torch.Tensor:  # the loss of x with the operator of verts
        return regularizers._residual(mesh, x, verts, method).norm(dim=1).mean()

    assert torch.autograd.gradcheck(lambda x: full(x, mesh, method, True), (v,))
    # the default's gradient is that of the loss with the operator frozen at the current positions
    assert torch.autograd.gradcheck(frozen, (v,))
    g0 = torch.autograd.grad(full(v, mesh, method), v)[0]
    torch.testing.assert_close(g0, torch.autograd.grad(frozen(v), v)[0])
    # the two modes differ for the cotan variants: one also differentiates the weights
    g1 = torch.autograd.grad(full(v, mesh, method, True), v)[0]
    assert torch.allclose(g0, g1) == (method == "uniform")


def test_tets_and_packed_meshes() -> None:
    a = load("octopus-low.mesh")
    b = kuhn_mesh(3, k=3, jitter=0.2)
    packed = tc.pack([a, b])
    each = [tc.laplacian_smoothing_loss(v, s, "cot") for v, s in (a, b)]
    joint = tc.laplacian_smoothing_loss(
        packed.verts, packed.simplices, "cot", vert_to_mesh=packed.vert_to_mesh
    )
    torch.testing.assert_close(joint, (each[0] + each[1]) / 2)
    with pytest.raises(ValueError, match=r"method must be one of"):
        tc.laplacian_smoothing_loss(*a, method="cotan")
