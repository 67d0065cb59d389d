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


# ----------------------------------------------------------------------------- PyTorch3D's tests
# Ported from PyTorch3D's tests/test_mesh_laplacian_smoothing.py: random triangle soups (10 meshes
# of 100 vertices in [-1, 1]^3 and 300 faces of three distinct random vertices), packed, against a
# naive per-face loop of its definitions. Such soups leave a few vertices unreferenced, where
# PyTorch3D's "uniform" and "cot" count |x_i| and "cotcurv" counts 0.


def _naive_pytorch3d(verts: torch.Tensor, faces: torch.Tensor, method: str) -> torch.Tensor:
    """PyTorch3D's loss of one mesh, face by face in float64: (V,) per-vertex norms."""
    V = verts.shape[0]
    x = verts.double()
    W = torch.zeros(V, V, dtype=torch.float64)
    adj = torch.zeros(V, V, dtype=torch.float64)
    areas = torch.zeros(V, dtype=torch.float64)
    for f in faces.tolist():
        p = x[f]
        a, b, c = (p[1] - p[2]).norm(), (p[0] - p[2]).norm(), (p[0] - p[1]).norm()
        s = 0.5 * (a + b + c)
        area = (s * (s - a) * (s - b) * (s - c)).clamp_min(1e-300).sqrt()
        for i in f:
            areas[i] += area
        for (i, j), opposite, u, v in (
            ((f[1], f[2]), a, b, c),
            ((f[2], f[0]), b, a, c),
            ((f[0], f[1]), c, a, b),
        ):
            cot = (u * u + v * v - opposite * opposite) / area / 4.0
            W[i, j] += cot
            W[j, i] += cot
            adj[i, j] = adj[j, i] = 1.0
    if method == "uniform":
        deg = adj.sum(1, keepdim=True)
        loss = adj @ x / torch.where(deg > 0, deg, 1.0) - x
    elif method == "cot":
        norm = W.sum(1, keepdim=True)
        loss = W @ x * torch.where(norm > 0, 1 / torch.where(norm > 0, norm, 1.0), 0.0) - x
    else:
        inv = torch.where(areas > 0, 1 / torch.where(areas > 0, areas, 1.0), 0.0)[:, None]
        loss = (W @ x - W.sum(1, keepdim=True) * x) * 0.25 * inv
    return loss.norm(dim=1)


def _soups(
    seed: int, count: int = 10, V: int = 100, F: int = 300
) -> list[tuple[torch.Tensor, torch.Tensor]]:
    gen = torch.Generator().manual_seed(seed)
    meshes = []
    for _ in range(count):
        verts = torch.rand((V, 3), generator=gen) * 2.0 - 1.0
        faces = torch.stack([torch.randperm(V, generator=gen)[:3] for _ in range(F)])
        meshes.append((verts, faces))
    return meshes


@pytest.mark.parametrize("method", ["uniform", "cot", "cotcurv"])
@pytest.mark.parametrize("seed", range(6))
def test_pytorch3d_random_soups(method: str, seed: int) -> None:
    meshes = _soups(seed)
    # an unreferenced vertex in every mesh for certain (PyTorch3D's soups have them by chance)
    meshes = [(torch.cat([v, torch.rand((1, 3)) * 2 - 1]), f) for v, f in meshes]
    packed = tc.pack(meshes)
    out = tc.laplacian_smoothing_loss(
        packed.verts, packed.simplices, method, vert_to_mesh=packed.vert_to_mesh
    )
    naive = torch.stack([_naive_pytorch3d(v, f, method).mean() for v, f in meshes]).mean()
    assert out.dtype == torch.float32
    # PyTorch3D's own test: torch.allclose (rtol 1e-5, atol 1e-8)
    assert torch.allclose(out.double(), naive, rtol=1e-5, atol=1e-8), (float(out), float(naive))


def test_packed_batches_count_empty_meshes() -> None:
    a, b = kuhn_mesh(2, k=3, jitter=0.2, seed=1), load("bunny.off")
    a = (torch.cat([a[0], 0.1 * a[0][:, :1]], 1), a[1])  # in R^3 like the bunny
    empty = (torch.zeros(0, 3, dtype=torch.float64), torch.zeros(0, 3, dtype=torch.int64))
    each = [tc.laplacian_smoothing_loss(v, s, "cot") for v, s in (a, b)]
    for order, expected in (
        ([a, b, empty], (each[0] + each[1]) / 3),  # a trailing empty mesh
        ([a, empty, b], (each[0] + each[1]) / 3),
        ([empty, a], each[0] / 2),
    ):
        packed = tc.pack(order)
        got = tc.laplacian_smoothing_loss(
            packed.verts,
            packed.simplices,
            "cot",
            vert_to_mesh=packed.vert_to_mesh,
            num_meshes=len(order),
        )
        torch.testing.assert_close(got, expected)
    with pytest.raises(ValueError, match=r"num_meshes is 1 but vert_to_mesh refers to mesh 1"):
        packed = tc.pack([a, b])
        tc.laplacian_smoothing_loss(
            packed.verts, packed.simplices, vert_to_mesh=packed.vert_to_mesh, num_meshes=1
        )


@pytest.mark.parametrize("method", ["uniform", "cot", "cotcurv"])
def test_an_empty_mesh_gives_zero(method: str) -> None:
    verts = torch.zeros(0, 3, dtype=torch.float64, requires_grad=True)
    loss = tc.laplacian_smoothing_loss(verts, torch.zeros(0, 3, dtype=torch.int64), method)
    assert (
        float(loss.detach()) == 0.0
    )  # PyTorch3D documents 0 for empty meshes; a mean would be NaN
    loss.backward()
    assert verts.grad is not None and verts.grad.shape == (0, 3)


def test_float32_packed_sums_are_accurate() -> None:
    import trimesh

    sphere = trimesh.creation.icosphere(subdivisions=6)  # 40,962 vertices
    verts = torch.tensor(sphere.vertices)
    faces = torch.from_numpy(sphere.faces.astype("int64"))
    packed = tc.pack([(verts, faces), (verts * 2.0, faces)])
    for method in ("uniform", "cot", "cotcurv"):
        ref = tc.laplacian_smoothing_loss(
            packed.verts, packed.simplices, method, vert_to_mesh=packed.vert_to_mesh
        )
        got = tc.laplacian_smoothing_loss(
            packed.verts.float(), packed.simplices, method, vert_to_mesh=packed.vert_to_mesh
        )
        assert abs(float(got) - float(ref)) <= 1e-4 * abs(float(ref))


def test_packed_loss_checks_its_mesh_indices() -> None:
    verts, faces = load("spot.obj")
    V = verts.shape[0]
    with pytest.raises(TypeError, match="vert_to_mesh must hold integer mesh indices"):
        tc.laplacian_smoothing_loss(verts, faces, vert_to_mesh=torch.zeros(V))
    with pytest.raises(ValueError, match="vert_to_mesh must be >= 0"):
        tc.laplacian_smoothing_loss(verts, faces, vert_to_mesh=torch.full((V,), -1))
    with pytest.raises(ValueError, match="num_meshes needs vert_to_mesh"):
        tc.laplacian_smoothing_loss(verts, faces, num_meshes=2)  # was ignored
