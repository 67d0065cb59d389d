"""P1 gradients: per simplex (exact on linear fields, any n <= m) and the per-vertex operator."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
import trimesh
from conftest import embed, kuhn_mesh, load, random_simplices

import torchcotan as tc
from torchcotan.functional.gradients import (
    apply_vertex_gradient,
    barycentric_gradients,
    simplex_gradients,
    vertex_frames,
    vertex_gradient_values,
)


def _linear(verts: torch.Tensor, C: int = 2, seed: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
    """A (m, C) matrix A and the samples X = verts A of the linear field x -> x A."""
    gen = torch.Generator().manual_seed(seed)
    A = torch.randn(verts.shape[1], C, dtype=verts.dtype, generator=gen)
    return A, verts @ A


def _naive_gradient(points: np.ndarray, values: np.ndarray) -> np.ndarray:
    """Least squares in the simplex's affine hull: the gradient g (m,) with g . (p_a - p_0) =
    x_a - x_0 and g in the span of the edges (an independent route: pseudo-inverse)."""
    E = points[1:] - points[0]
    return np.linalg.pinv(E) @ (values[1:] - values[0])


@pytest.mark.parametrize(("n", "m"), [(1, 1), (1, 3), (2, 2), (2, 3), (3, 3), (2, 4), (4, 4)])
def test_simplex_gradients_exact_on_linear_fields(n: int, m: int) -> None:
    if n == m:
        verts, simplices = kuhn_mesh(n, k=3 if n < 4 else 2, jitter=0.2, seed=1)
    else:
        verts, simplices = random_simplices(n, m, num=12, seed=3)
    A, X = _linear(verts)
    g = simplex_gradients(verts, simplices, X)
    assert g.shape == (simplices.shape[0], m, 2)
    for s in range(simplices.shape[0]):
        p = verts[simplices[s]].numpy()
        ref = _naive_gradient(p, X[simplices[s]].numpy())
        np.testing.assert_allclose(g[s].numpy(), ref, rtol=1e-10, atol=1e-10)
        # the projection of A onto the simplex's tangent space
        E = p[1:] - p[0]
        proj = np.linalg.pinv(E) @ E
        np.testing.assert_allclose(g[s].numpy(), proj @ A.numpy(), rtol=1e-9, atol=1e-10)


def test_barycentric_gradients_properties() -> None:
    verts, tets = load("octopus-low.mesh")
    g = barycentric_gradients(verts, tets)
    torch.testing.assert_close(g.sum(1), torch.zeros_like(g[:, 0]), rtol=0, atol=1e-9)
    # g_a . (p_b - p_0) = delta_ab - delta_a0 (the barycentric coordinates are affine)
    p = verts[tets]
    dots = torch.einsum("sam,sbm->sab", g, p - p[:, :1])
    eye = torch.eye(4, dtype=dots.dtype).expand_as(dots).clone()
    eye[:, :, 0] = 0
    eye[:, 0, 1:] = -1
    torch.testing.assert_close(dots, eye, rtol=0, atol=1e-8)
    # the P1 stiffness from these gradients is torchcotan's L (w_ab = -vol g_a . g_b)
    vol = tc.simplex_volumes(verts, tets)
    K = -vol[:, None, None] * (g @ g.transpose(1, 2))
    mesh = tc.SimplexMesh(tets)
    order = tc.simplex_edge_order(3)
    local = K[:, order[:, 0], order[:, 1]]
    w = torch.zeros(mesh.num_edges + 1, dtype=torch.float64).index_add(
        0, mesh.pair_edges.reshape(-1), local.reshape(-1)
    )[:-1]
    torch.testing.assert_close(w, mesh.cotan_weights(verts), rtol=1e-9, atol=1e-9)


def test_degenerate_simplices_give_zero_and_finite_gradients() -> None:
    verts, tris = kuhn_mesh(2, k=2)
    verts = torch.cat([verts, verts[:2] * 0.5 + verts[1:3] * 0.5], 0)  # collinear points
    V = verts.shape[0]
    bad = torch.tensor([[0, 1, 1], [V - 2, 0, 1]])  # repeated vertex; a flat triangle
    simplices = torch.cat([tris, bad])
    v = verts.clone().requires_grad_(True)
    X = torch.randn(V, 3, dtype=torch.float64, requires_grad=True)
    g = simplex_gradients(v, simplices, X)
    assert torch.equal(g[-2:], torch.zeros_like(g[-2:]))
    g.square().sum().backward()
    assert bool(torch.isfinite(v.grad).all()) and bool(torch.isfinite(X.grad).all())


@pytest.mark.parametrize(("n", "m"), [(1, 2), (2, 3), (3, 3)])
def test_gradcheck(n: int, m: int) -> None:
    if n == m:
        verts, simplices = kuhn_mesh(n, k=2, jitter=0.2)
    else:
        verts, simplices = random_simplices(n, m, num=5, seed=1)
    v = verts.clone().requires_grad_(True)
    X = torch.randn(verts.shape[0], 2, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda a, b: simplex_gradients(a, simplices, b), (v, X))
    mesh = tc.SimplexMesh(simplices, verts.shape[0])
    F = vertex_frames(verts, mesh)
    assert torch.autograd.gradcheck(
        lambda a: vertex_gradient_values(a, mesh, frames=F), (v,), atol=1e-6
    )


def test_batched_equals_looped() -> None:
    verts, tets = kuhn_mesh(3, k=2, jitter=0.2)
    batch = torch.stack([verts, verts * 1.5, embed(verts, 3, seed=2)])
    X = torch.randn(3, verts.shape[0], 2, dtype=torch.float64)
    got = simplex_gradients(batch, tets, X)
    for b in range(3):
        torch.testing.assert_close(got[b], simplex_gradients(batch[b], tets, X[b]))


@pytest.mark.parametrize("n", [1, 2, 3])
def test_vertex_operator_exact_on_linear_fields_of_flat_meshes(n: int) -> None:
    verts, simplices = kuhn_mesh(n, k=4, jitter=0.25, seed=2)
    A, X = _linear(verts, C=3)
    mesh = tc.SimplexMesh(simplices)
    values = vertex_gradient_values(verts, mesh)
    assert values.shape == (n, mesh.nnz)
    G = apply_vertex_gradient(mesh.pattern, values, X)  # (V, n, C), ambient frame
    torch.testing.assert_close(G, A.expand(verts.shape[0], n, 3), rtol=1e-10, atol=1e-10)


def test_surface_frames_and_operator() -> None:
    # a flat patch placed in R^3 by a random isometry: the tangent gradient is exact
    flat, tris = kuhn_mesh(2, k=5, jitter=0.25, seed=4)
    e = flat[tris[:, 1:]] - flat[tris[:, :1]]
    negative = e[:, 0, 0] * e[:, 1, 1] - e[:, 0, 1] * e[:, 1, 0] < 0
    tris = torch.where(negative[:, None], tris[:, [0, 2, 1]], tris)  # Kuhn halves disagree
    verts = embed(flat, 3, seed=5)
    A, X = _linear(flat, C=2)  # a field linear in the patch's own coordinates
    mesh = tc.SimplexMesh(tris)
    F = vertex_frames(verts, mesh)
    assert F.shape == (verts.shape[0], 2, 3)
    torch.testing.assert_close(
        F @ F.transpose(1, 2), torch.eye(2, dtype=F.dtype).expand(F.shape[0], 2, 2)
    )
    normal = torch.linalg.cross(F[:, 0], F[:, 1])
    face_n = torch.linalg.cross(
        verts[tris[0, 1]] - verts[tris[0, 0]], verts[tris[0, 2]] - verts[tris[0, 0]]
    )
    assert bool(((normal @ face_n) > 0).all())  # N on the side the faces' orientation gives
    G = apply_vertex_gradient(mesh.pattern, vertex_gradient_values(verts, mesh), X)  # (V, 2, C)
    # ambient gradient of the field: the patch's 2D gradient A mapped by the embedding's frame
    frame = embed(torch.eye(2, dtype=torch.float64), 3, seed=5) - embed(
        torch.zeros(1, 2, dtype=torch.float64), 3, seed=5
    )
    ambient = frame.T @ A  # (3, C)
    torch.testing.assert_close(G, F @ ambient, rtol=1e-10, atol=1e-10)


def test_sphere_normals_point_out_and_flip_with_orientation() -> None:
    s = trimesh.creation.icosphere(subdivisions=3)
    verts, faces = torch.tensor(s.vertices), torch.from_numpy(s.faces.astype(np.int64))
    F = vertex_frames(verts, faces)
    N = torch.linalg.cross(F[:, 0], F[:, 1])
    assert float((N * verts).sum(1).min()) > 0.99
    Nf = torch.linalg.cross(*vertex_frames(verts, faces[:, [0, 2, 1]]).unbind(1))
    torch.testing.assert_close(Nf, -N)


def test_surface_frames_ignore_a_minority_of_flipped_faces() -> None:
    s = trimesh.creation.icosphere(subdivisions=3)
    verts, faces = torch.tensor(s.vertices), torch.from_numpy(s.faces.astype(np.int64))
    flipped = torch.rand(faces.shape[0], generator=torch.Generator().manual_seed(0)) < 0.2
    messy = torch.where(flipped[:, None], faces[:, [0, 2, 1]], faces)
    torch.testing.assert_close(vertex_frames(verts, messy), vertex_frames(verts, faces))
    ops = tc.compute_operators(verts, faces, k=8)
    messy_ops = tc.compute_operators(verts, messy, k=8)
    torch.testing.assert_close(messy_ops.grad_values, ops.grad_values)


def test_curve_tangents_ignore_segments_listed_backwards() -> None:
    # a helix with 30% of its segments reversed: the directions' sum cancels to a vector across
    # the curve at each flipped joint; orienting the chain first gives the same tangents
    t = torch.linspace(0, 2 * math.pi, 41, dtype=torch.float64)[:-1]
    verts = torch.stack([t.cos(), t.sin(), 0.1 * t], 1)
    segments = torch.stack([torch.arange(40), (torch.arange(40) + 1) % 40], 1)[:-1]
    flipped = torch.rand(39, generator=torch.Generator().manual_seed(0)) < 0.3
    messy = torch.where(flipped[:, None], segments[:, [1, 0]], segments)
    torch.testing.assert_close(vertex_frames(verts, messy), vertex_frames(verts, segments))
    # a junction of three segments takes the principal direction of its segments
    verts = torch.tensor([[0.0, 0, 0], [1, 0, 0], [-1, 0.01, 0], [0, 1, 0]], dtype=torch.float64)
    F = vertex_frames(verts, torch.tensor([[0, 1], [2, 0], [0, 3]]))
    assert float(F[0, 0, 0].abs()) > 0.99


def test_frames_of_a_moebius_strip_are_normal_to_its_faces() -> None:
    from test_topology import _moebius

    verts, faces = _moebius()
    F = vertex_frames(verts, faces)
    N = torch.linalg.cross(F[:, 0], F[:, 1])
    p = verts[faces]
    n = torch.linalg.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    n = n / n.norm(dim=1, keepdim=True)
    agreement = (N[faces] * n[:, None, :]).sum(-1).abs()  # |N_v . n_f| for v in f
    assert float(agreement.min()) > 0.95
    # at the seam the principal axis is turned to the side of the summed normals
    area2 = torch.linalg.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    summed = torch.zeros_like(verts).index_add(0, faces.reshape(-1), area2.repeat_interleave(3, 0))
    assert float((N * summed).sum(1).min()) >= 0
    # a face that repeats a vertex changes nothing
    extra = torch.cat([faces, faces[:1, [0, 0, 1]]])
    torch.testing.assert_close(vertex_frames(verts, extra), F)
    # and the vertex gradient of a linear field is the mean face gradient's (tangential) value
    ops = tc.compute_operators(verts, faces, k=6)
    X = verts @ torch.tensor([[0.3], [-1.0], [0.5]], dtype=torch.float64)
    g = torch.einsum(
        "vdm,vdc->vmc", ops.frames, apply_vertex_gradient(ops.pattern, ops.grad_values, X)
    )
    area = tc.simplex_volumes(verts, faces)
    sg = simplex_gradients(verts, faces, X)[..., 0] * area[:, None]
    flat = faces.reshape(-1)
    mean = torch.zeros(verts.shape[0], 3, dtype=torch.float64).index_add(
        0, flat, sg.repeat_interleave(3, 0)
    )
    mean = (
        mean
        / torch.zeros(verts.shape[0], dtype=torch.float64).index_add(
            0, flat, area.repeat_interleave(3)
        )[:, None]
    )
    err = (g[..., 0] - mean).norm(dim=1) / mean.norm(dim=1)
    assert float(err.max()) < 0.1


def test_frames_of_curves_and_a_non_orientable_vertex() -> None:
    t = torch.linspace(0, 2 * math.pi, 41, dtype=torch.float64)[:-1]
    verts = torch.stack([t.cos(), t.sin(), 0.1 * t], 1)
    segments = torch.stack([torch.arange(40), (torch.arange(40) + 1) % 40], 1)[:-1]
    F = vertex_frames(verts, segments)
    assert F.shape == (40, 1, 3)
    tangent = torch.stack([-t.sin(), t.cos(), 0.1 * torch.ones_like(t)], 1)
    tangent = tangent / tangent.norm(dim=1, keepdim=True)
    assert float((F[1:-1, 0] * tangent[1:-1]).sum(1).min()) > 0.99
    # two segments pointing away from a shared vertex: the sum cancels, the axis remains
    verts = torch.tensor([[0.0, 0, 0], [1.0, 0, 0], [-1.0, 0, 0]], dtype=torch.float64)
    F = vertex_frames(verts, torch.tensor([[0, 1], [0, 2]]))
    torch.testing.assert_close(F[0, 0].abs(), torch.tensor([1.0, 0, 0], dtype=torch.float64))
    # two triangles with opposite orientation around a vertex: a normal still exists
    verts = torch.tensor([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [-1, 0, 0]], dtype=torch.float64)
    F = vertex_frames(verts, torch.tensor([[0, 1, 2], [0, 3, 2]]))
    N = torch.linalg.cross(F[0, 0], F[0, 1])
    torch.testing.assert_close(N.abs(), torch.tensor([0.0, 0, 1], dtype=torch.float64))


def test_errors() -> None:
    verts, tris = kuhn_mesh(2)
    mesh = tc.SimplexMesh(tris)
    with pytest.raises(ValueError, match=r"X must have shape \(9, C\)"):
        simplex_gradients(verts, tris, torch.zeros(8, 1, dtype=torch.float64))
    with pytest.raises(ValueError, match=r"frames must have shape \(9, d, 2\)"):
        vertex_gradient_values(verts, mesh, frames=torch.zeros(9, 2, 3))
    with pytest.raises(ValueError, match=r"values must have shape \(d, "):
        apply_vertex_gradient(mesh.pattern, torch.zeros(2, 3), verts)


@pytest.mark.parametrize("name", ["spot.obj", "octopus-low.mesh"])
def test_vertex_gradient_kernel_matches_the_differentiable_path(name: str) -> None:
    # without autograd the backend's compiled kernel builds the operator; with it, torch ops
    verts, simplices = load(name)
    verts = verts.double()
    mesh = tc.SimplexMesh(simplices, verts.shape[0])
    kernel = vertex_gradient_values(verts, mesh)
    v = verts.clone().requires_grad_(True)
    differentiable = vertex_gradient_values(v, mesh)
    assert differentiable.requires_grad and not kernel.requires_grad
    torch.testing.assert_close(kernel, differentiable.detach(), rtol=1e-10, atol=1e-12)
