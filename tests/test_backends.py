"""The numba kernels, the unrolled triangle/tet kernels and the torch kernels agree."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from conftest import kuhn_mesh, load, random_simplices

import torchcotan as tc
from torchcotan.functional.gradients import (
    apply_vertex_gradient,
    vertex_frames,
    vertex_gradient_values,
)
from torchcotan.kernels import _numba_simplex as nbk
from torchcotan.kernels import numba_cpu
from torchcotan.kernels.edges import degeneracy_tol


def _frames_once(verts: torch.Tensor, mesh: tc.SimplexMesh) -> torch.Tensor:
    with tc.use_backend("torch"):
        return vertex_frames(verts, mesh)


def _everything(verts: torch.Tensor, simplices: torch.Tensor) -> list[torch.Tensor]:
    mesh = tc.SimplexMesh(simplices, verts.shape[0])
    v = verts.clone().requires_grad_(True)
    X = torch.linspace(-1, 1, verts.shape[0], dtype=verts.dtype)[:, None].repeat(1, 2)
    out = [
        mesh.cotan_weights(v),
        mesh.simplex_volumes(v),
        mesh.cotan_laplacian(v).values(),
        mesh.mass_matrix(v, "full").values(),
        mesh.apply_laplacian(v, X),
        # no gradient asked: the backend's kernel; the frames fixed (principal directions of
        # isolated simplices are only defined up to rounding)
        vertex_gradient_values(verts, mesh, frames=_frames_once(verts, mesh)),
    ]
    # the gradient operator applied to a field, differentiable in both (all three CSR kernels)
    values = vertex_gradient_values(v, mesh, frames=_frames_once(verts, mesh))
    Xr = (X * X[:, :1] + 0.5).requires_grad_(True)
    out.append(apply_vertex_gradient(mesh.pattern, values, Xr))
    loss = sum((o * o).sum() for o in out) + mesh.dirichlet_energy(v, X)
    grad, gX = torch.autograd.grad(loss, (v, Xr))
    return [o.detach() for o in out] + [grad, gX]


@pytest.mark.parametrize(
    ("n", "m"), [(1, 2), (2, 2), (2, 3), (3, 3), (3, 5), (4, 4), (5, 6), (6, 6)]
)
@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_numba_and_torch_agree(n: int, m: int, dtype: torch.dtype) -> None:
    if n == m:
        verts, simplices = kuhn_mesh(n, k=2 if n <= 4 else 1, jitter=0.2, seed=1, dtype=dtype)
    else:
        verts, simplices = random_simplices(n, m, num=10, seed=2, dtype=dtype)
    with tc.use_backend("numba"):
        a = _everything(verts, simplices)
    with tc.use_backend("torch"):
        b = _everything(verts, simplices)
    tol = 1e-12 if dtype == torch.float64 else 1e-5
    for x, y in zip(a, b, strict=True):
        torch.testing.assert_close(x, y, rtol=tol, atol=tol * float(y.abs().max()))


@pytest.mark.parametrize(
    ("name", "kernel"),
    [
        ("spot.obj", nbk.edge_weights_forward_tri3),
        ("octopus-low.mesh", nbk.edge_weights_forward_tet3),
    ],
)
def test_unrolled_kernels_match_generic(name: str, kernel: object) -> None:
    verts, simplices = load(name)
    mesh = tc.SimplexMesh(simplices)
    v, s, pe = verts[None].numpy(), simplices.numpy(), mesh.pair_edges.numpy()
    pa, pb = numba_cpu._pairs(mesh.n)
    tol = degeneracy_tol(torch.float64)
    fast = np.zeros((1, 1, mesh.num_edges + 1))
    generic = np.zeros((1, 1, mesh.num_edges + 1))
    kernel(v, s, pe, pa, pb, tol, fast)  # type: ignore[operator]
    nbk.edge_weights_forward(v, s, pe, pa, pb, tol, generic)
    np.testing.assert_allclose(fast, generic, rtol=1e-12, atol=1e-12 * np.abs(generic).max())
    vol_fast = np.empty((1, s.shape[0]))
    vol_generic = np.empty((1, s.shape[0]))
    {2: nbk.volumes_forward_tri3, 3: nbk.volumes_forward_tet3}[mesh.n](v, s, tol, vol_fast)
    nbk.volumes_forward(v, s, tol, vol_generic)
    np.testing.assert_allclose(vol_fast, vol_generic, rtol=1e-13)


@pytest.mark.parametrize("d", [2, 3])
def test_unrolled_vertex_gradient_matches_generic(d: int) -> None:
    verts, faces = load("spot.obj")
    V = verts.shape[0]
    # a needle-flat face, one with a repeated vertex and an unused vertex beside the real ones
    verts = torch.cat([verts, verts[:2].mean(0, keepdim=True), verts[5:6] + 1.0])
    extra = torch.tensor([[0, 1, V], [3, 3, 7]])
    faces = torch.cat([faces, extra])
    mesh = tc.SimplexMesh(faces, verts.shape[0])
    rng = np.random.default_rng(0)
    frames = rng.standard_normal((verts.shape[0], d, 3))
    scale = rng.uniform(0.5, 1.5, faces.shape)
    scale[7] = 0.0
    lay = mesh.pattern.layout
    pidx = np.asarray(numba_cpu.pair_index_table(2), dtype=np.int64)
    args = (verts.numpy(), faces.numpy(), mesh.pair_edges.numpy(), pidx)
    args += (lay.upper_pos.numpy(), lay.lower_pos.numpy(), lay.diag_pos.numpy(), frames, scale)
    tol = degeneracy_tol(torch.float64)
    fast = np.zeros((1, d, mesh.pattern.nnz))
    generic = np.zeros((1, d, mesh.pattern.nnz))
    nbk.vertex_gradient_tri3(*args, tol, fast)
    nbk.vertex_gradient(*args, tol, generic)
    assert np.abs(generic).max() > 1.0
    np.testing.assert_allclose(fast, generic, rtol=1e-12, atol=1e-12 * np.abs(generic).max())


def test_backend_switch_is_scoped_and_checked() -> None:
    assert tc.get_backend() == "auto"
    with tc.use_backend("torch"):
        assert tc.get_backend() == "torch"
    assert tc.get_backend() == "auto"
    with (
        pytest.raises(ValueError, match=r"backend must be one of .*got 'cuda'"),
        tc.use_backend("cuda"),
    ):
        pass
    with pytest.raises(ValueError, match=r"backend must be one of .*got 'cuda'"):
        tc.use_backend("cuda")  # refused when called, not only when entered
    tc.use_backend("torch")  # not entered: nothing is set
    assert tc.get_backend() == "auto"
    verts, faces = kuhn_mesh(2)
    with (
        tc.use_backend("numba"),
        pytest.raises(ValueError, match=r"numba backend takes CPU float32/float64"),
    ):
        tc.cotan_laplacian(verts.to(torch.bfloat16), faces)
    # the torch backend takes what numba cannot
    with tc.use_backend("auto"):
        L = tc.cotan_laplacian(verts.to(torch.bfloat16), faces)
    assert L.dtype == torch.bfloat16


@pytest.mark.parametrize(
    ("name", "n", "m"), [("spot.obj", 2, 3), ("octopus-low.mesh", 3, 3), ("", 2, 4)]
)
def test_parallel_kernels_and_serial_twins_agree_exactly(
    name: str, n: int, m: int, monkeypatch: pytest.MonkeyPatch
) -> None:
    # small inputs run the serial twins; forcing the parallel kernels (2 threads) must give the
    # same bits: both walk the same partition into slabs, summed in the same order
    if name:
        verts, simplices = load(name)
    else:
        verts, simplices = random_simplices(n, m, num=40, seed=3, dtype=torch.float64)

    def run() -> list[torch.Tensor]:
        out = _everything(verts, simplices)
        sq = tc.squared_edge_lengths(verts, simplices).requires_grad_(True)
        _, w = tc.cotan_weights_intrinsic(sq, simplices)
        (g,) = torch.autograd.grad((w * w).sum(), sq)
        return [*out, w.detach(), g]

    before = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        with tc.use_backend("numba"):
            serial = run()
            monkeypatch.setattr(numba_cpu, "PARALLEL_WORK", 0)
            parallel = run()
    finally:
        torch.set_num_threads(before)
    for a, b in zip(serial, parallel, strict=True):
        assert torch.equal(a, b)
    assert numba_cpu.serial_twin(nbk.volumes_forward) is numba_cpu.serial_twin(nbk.volumes_forward)


def test_surface_frames_and_winding_check_agree_across_backends() -> None:
    from torchcotan.functional.gradients import _consistently_oriented

    verts, faces = load("spot.obj")
    gen = torch.Generator().manual_seed(0)
    flipped = faces.clone()
    pick = torch.rand(faces.shape[0], generator=gen) < 0.3
    flipped[pick] = flipped[pick].flip(1)  # inconsistent winding: the frames orient first
    V = verts.shape[0]
    a, b = faces[0, :2].tolist()
    # a fin on face 0's first edge, a face a-b-b, a vertex in a face V+1-b-b only (its normal
    # is 0, computed: rounding where the cross product fuses), and an unused vertex
    extra = torch.tensor([[a, b, V], [a, b, b], [V + 1, b, b]])
    lift = torch.tensor([[0.0, 0.0, 0.3]])
    more = torch.cat([verts, verts[:1] + lift, verts[1:2] - lift, verts[:1]])
    cases = [
        (verts, faces, True),
        (verts, flipped, False),
        (more, torch.cat([faces, extra]), False),
    ]
    for v, f, wound in cases:
        mesh = tc.SimplexMesh(f, v.shape[0])
        frames = []
        for backend in ("numba", "torch"):
            with tc.use_backend(backend):
                assert _consistently_oriented(mesh) is wound
                frames.append(vertex_frames(v, mesh))
        torch.testing.assert_close(frames[0], frames[1], rtol=1e-12, atol=1e-12)
        F = frames[0]
        gram = F @ F.transpose(1, 2)
        torch.testing.assert_close(gram, torch.eye(2, dtype=F.dtype).expand_as(gram))
    assert torch.equal(F[-1], torch.eye(2, 3, dtype=F.dtype))  # the unused vertex


def test_frames_where_normals_cancel_to_rounding_take_a_fixed_sign() -> None:
    # 40 separate triangles, each listed twice with opposite winding from another first vertex:
    # (a, b, c) and (b, a, c), whose computed normals differ in rounding, so that their sum is
    # rounding of either sign. Its sign must not decide N: the axis (the face's normal, up to
    # sign) gets its largest component positive, on both backends
    gen = torch.Generator().manual_seed(3)
    verts = torch.rand(120, 3, dtype=torch.float64, generator=gen)
    tri = torch.arange(120).reshape(40, 3)
    faces = torch.cat([tri, tri[:, [1, 0, 2]]])
    mesh = tc.SimplexMesh(faces, 120)
    e = verts[tri[:, 1:]] - verts[tri[:, :1]]
    true = torch.linalg.cross(e[:, 0], e[:, 1])
    true = true / true.norm(dim=1, keepdim=True)
    for backend in ("numba", "torch"):
        with tc.use_backend(backend):
            F = vertex_frames(verts, mesh)
        N = torch.linalg.cross(F[:, 0], F[:, 1])  # (V, 3), e_1 x e_2
        expect = true.repeat_interleave(3, 0)
        expect = expect * expect.gather(1, expect.abs().argmax(1, keepdim=True)).sign()
        torch.testing.assert_close(N, expect, rtol=0, atol=1e-12)
