"""Differentiable sparse solves and Laplacian smoothing."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp
import scipy.sparse.linalg as sla
import torch
import trimesh
from conftest import embed, kuhn_mesh, load

import torchcotan as tc
from torchcotan.linalg.cholesky import cached_factor


def _scipy(mesh: tc.SimplexMesh, values: torch.Tensor) -> sp.csr_matrix:
    rows, cols = mesh.pattern.indices
    V = mesh.num_verts
    return sp.csr_matrix((values.detach().numpy(), (rows.numpy(), cols.numpy())), shape=(V, V))


def _sphere(subdivisions: int = 3) -> tuple[torch.Tensor, torch.Tensor]:
    s = trimesh.creation.icosphere(subdivisions=subdivisions)
    return torch.tensor(s.vertices), torch.from_numpy(s.faces.astype(np.int64))


@pytest.mark.parametrize("kind", ["lumped", "full"])
def test_solve_shifted_matches_scipy(kind: str) -> None:
    verts, faces = load("spot.obj")
    mesh = tc.SimplexMesh(faces)
    B = torch.randn(
        mesh.num_verts, 5, dtype=torch.float64, generator=torch.Generator().manual_seed(0)
    )
    X = mesh.solve_shifted(verts, B, 1e-3, kind)
    L = tc.cotan_laplacian(verts, faces).to_dense().numpy()
    M = tc.mass_matrix(verts, faces, kind).to_dense().numpy()
    ref = sla.spsolve(sp.csc_matrix(M + 1e-3 * L), B.numpy())
    np.testing.assert_allclose(X.numpy(), ref, rtol=1e-9, atol=1e-12)
    assert torch.equal(tc.solve_shifted(verts, faces, B, 1e-3, kind), X)
    X32 = mesh.solve_shifted(verts.float(), B.float(), 1e-3, kind)
    assert X32.dtype == torch.float32
    np.testing.assert_allclose(X32.numpy(), ref, rtol=1e-3, atol=1e-4 * np.abs(ref).max())


@pytest.mark.parametrize(("n", "m"), [(1, 2), (2, 3), (3, 3), (4, 4)])
def test_gradcheck_solve(n: int, m: int) -> None:
    verts, simplices = kuhn_mesh(n, k=2 if n < 4 else 1, jitter=0.2)
    verts = embed(verts, m) if m > n else verts
    mesh = tc.SimplexMesh(simplices)
    v = verts.clone().requires_grad_(True)
    B = torch.randn(verts.shape[0], 2, dtype=torch.float64, requires_grad=True)
    t = torch.tensor(0.05, dtype=torch.float64, requires_grad=True)
    for kind in ("lumped", "full"):
        assert torch.autograd.gradcheck(
            lambda x, b, s, k=kind: mesh.solve_shifted(x, b, s, k), (v, B, t)
        )


def test_factor_is_cached_while_values_are_unchanged() -> None:
    verts, faces = load("bunny.off")
    mesh = tc.SimplexMesh(faces)
    values = (
        mesh.cotan_laplacian(verts)
        .values()
        .index_add(0, mesh.pattern.diag_pos, mesh.mass_matrix(verts).values())
    )
    f1 = cached_factor(mesh.pattern, values)
    assert cached_factor(mesh.pattern, values.clone()) is f1
    changed = values.clone()
    changed[0] += 1e-9
    f2 = cached_factor(mesh.pattern, changed)
    assert f2 is not f1 and cached_factor(mesh.pattern, changed) is f2
    X = mesh.solve(values, torch.ones(mesh.num_verts, dtype=torch.float64))
    np.testing.assert_allclose(_scipy(mesh, values) @ X.numpy(), 1.0, atol=1e-10)


def test_solve_rejects_singular_and_bad_shapes() -> None:
    verts, tets = kuhn_mesh(3, k=1)
    extra = torch.cat([verts, torch.zeros(1, 3, dtype=verts.dtype)])
    with pytest.raises(ValueError, match=r"positive definite.*vertex 8.*unreferenced"):
        tc.solve_shifted(extra, tets, torch.ones(9, dtype=torch.float64), 0.1)
    with pytest.raises(ValueError, match=r"t must be positive"):
        tc.solve_shifted(verts, tets, torch.ones(8, dtype=torch.float64), 0.0)
    with pytest.raises(ValueError, match=r"B must have shape \(8,\) or \(8, C\), got \(7,\)"):
        tc.solve_shifted(verts, tets, torch.ones(7, dtype=torch.float64), 0.1)


def test_implicit_smoothing_shrinks_a_sphere_at_the_mean_curvature_rate() -> None:
    verts, faces = _sphere(4)
    for t in (0.005, 0.02):
        out = tc.laplacian_smoothing(verts, faces, "implicit", step=t)
        radius = out.norm(dim=1)
        # smooth flow: (1 + t * 2 / r^2) r' = r on the unit sphere
        np.testing.assert_allclose(radius.numpy(), 1 / (1 + 2 * t), rtol=2e-3)


def test_explicit_smoothing_on_a_sphere() -> None:
    verts, faces = _sphere(3)
    out = tc.laplacian_smoothing(verts, faces, "explicit", iterations=4)
    mesh = tc.SimplexMesh(faces)
    from torchcotan.functional.smoothing import default_step

    t = float(default_step(mesh, verts, "explicit"))
    np.testing.assert_allclose(out.norm(dim=1).numpy(), (1 - 2 * t) ** 4, rtol=5e-3)


def test_taubin_removes_noise_without_shrinking() -> None:
    verts, faces = _sphere(4)
    noisy = verts * (
        1
        + 0.02
        * torch.randn(
            verts.shape[0], 1, dtype=verts.dtype, generator=torch.Generator().manual_seed(1)
        )
    )
    mesh = tc.SimplexMesh(faces)
    taubin = tc.laplacian_smoothing(noisy, mesh, "taubin", iterations=10)
    laplace = tc.laplacian_smoothing(
        noisy, mesh, "taubin", iterations=10, taubin_mu=0.0
    )  # plain lambda steps
    rough = lambda x: float(mesh.dirichlet_energy(verts, x.norm(dim=1, keepdim=True)))  # noqa: E731
    assert rough(taubin) < 0.2 * rough(noisy)
    assert abs(float(taubin.norm(dim=1).mean()) - float(noisy.norm(dim=1).mean())) < 0.01
    assert float(laplace.norm(dim=1).mean()) < float(taubin.norm(dim=1).mean()) - 0.01  # it shrinks


@pytest.mark.parametrize("method", ["explicit", "implicit", "taubin"])
def test_pinned_boundary_stays_put(method: str) -> None:
    verts, faces = load("camelhead.off")
    mesh = tc.SimplexMesh(faces)
    out = tc.laplacian_smoothing(verts, mesh, method, iterations=2, pinned="boundary")
    b = mesh.boundary_vertices
    assert torch.equal(out[b], verts[b])
    assert float((out[~b] - verts[~b]).abs().max()) > 0
    idx = b.nonzero()[:, 0]
    assert torch.equal(tc.laplacian_smoothing(verts, mesh, method, iterations=2, pinned=idx), out)


def test_smoothing_on_tets() -> None:
    verts, tets = kuhn_mesh(3, k=6, jitter=0.3, seed=2)
    mesh = tc.SimplexMesh(tets)
    interior = ~mesh.boundary_vertices
    g = torch.Generator().manual_seed(3)
    linear = verts @ torch.tensor([[1.0], [2.0], [-1.0]], dtype=verts.dtype)
    noisy = linear + 0.1 * torch.randn(linear.shape, dtype=linear.dtype, generator=g)
    for method in ("explicit", "implicit", "taubin"):
        # the noise on a field is smoothed away ...
        out = tc.laplacian_smoothing(verts, mesh, method, iterations=5, X=noisy, pinned="boundary")
        before = float(mesh.dirichlet_energy(verts, noisy - linear))
        assert float(mesh.dirichlet_energy(verts, out - linear)) < 0.5 * before
        # ... while, with the boundary held, linear fields (linear precision) and so a flat
        # mesh's own positions stay put
        kept = tc.laplacian_smoothing(
            verts, mesh, method, iterations=3, X=linear, pinned="boundary"
        )
        torch.testing.assert_close(kept[interior], linear[interior], atol=1e-12, rtol=0)
        moved = tc.laplacian_smoothing(verts, mesh, method, iterations=3, pinned="boundary")
        torch.testing.assert_close(moved[interior], verts[interior], atol=1e-12, rtol=0)


def test_smoothing_curves_removes_noise() -> None:
    # a closed polyline around the unit circle with radial noise; on a straight line the 1D
    # Laplacian (weights 1/l) is exactly zero, so a curved, noisy one is the real test
    k = 200
    angle = torch.linspace(0, 2 * torch.pi, k + 1, dtype=torch.float64)[:-1]
    radius = 1 + 0.05 * torch.randn(
        k, dtype=torch.float64, generator=torch.Generator().manual_seed(0)
    )
    verts = torch.stack([radius * angle.cos(), radius * angle.sin()], 1)
    segments = torch.stack([torch.arange(k), (torch.arange(k) + 1) % k], 1)
    mesh = tc.SimplexMesh(segments)
    for method in ("explicit", "implicit", "taubin"):
        out = tc.laplacian_smoothing(verts, mesh, method, iterations=20)
        assert float(out.norm(dim=1).std()) < 0.6 * float(radius.std()), method


@pytest.mark.parametrize("method", ["explicit", "implicit", "taubin"])
def test_smoothing_is_differentiable_in_positions_and_step(method: str) -> None:
    verts, faces = kuhn_mesh(2, k=2, jitter=0.2)
    verts = torch.cat([verts, 0.1 * torch.rand(verts.shape[0], 1, dtype=verts.dtype)], 1)
    mesh = tc.SimplexMesh(faces)
    v = verts.clone().requires_grad_(True)
    step = torch.tensor(0.05, dtype=torch.float64, requires_grad=True)
    f = lambda x, s: tc.laplacian_smoothing(x, mesh, method, step=s, iterations=2)  # noqa: E731
    assert torch.autograd.gradcheck(f, (v, step))
    g = lambda x, s: tc.laplacian_smoothing(x, mesh, method, step=s, iterations=2, rebuild=True)  # noqa: E731
    assert torch.autograd.gradcheck(g, (v, step))
    h = lambda x, s: tc.laplacian_smoothing(x, mesh, method, step=s, pinned="boundary")  # noqa: E731
    assert torch.autograd.gradcheck(h, (v, step))


def test_module_matches_function_and_learns_its_step() -> None:
    verts, faces = load("spot.obj")
    mesh = tc.SimplexMesh(faces)
    layer = tc.nn.LaplacianSmoothing("implicit", step=1e-3, iterations=2)
    torch.testing.assert_close(
        layer(verts, mesh), tc.laplacian_smoothing(verts, faces, step=1e-3, iterations=2)
    )
    learn = tc.nn.LaplacianSmoothing("implicit", step=1e-3, learn_step=True)
    target = tc.laplacian_smoothing(verts, faces, step=4e-3)
    opt = torch.optim.Adam(learn.parameters(), lr=0.2)
    for _ in range(30):
        opt.zero_grad()
        loss = (learn(verts, mesh) - target).pow(2).sum()
        loss.backward()
        opt.step()
    assert abs(float(learn.current_step().detach()) - 4e-3) < 4e-4  # type: ignore[union-attr]
    with pytest.raises(ValueError, match=r"learn_step=True needs a positive initial step"):
        tc.nn.LaplacianSmoothing(learn_step=True)


def test_smoothing_bad_options() -> None:
    verts, faces = kuhn_mesh(2)
    with pytest.raises(ValueError, match=r"method must be one of .*got 'gauss'"):
        tc.laplacian_smoothing(verts, faces, "gauss")
    with pytest.raises(ValueError, match=r"iterations must be a non-negative int, got -1"):
        tc.laplacian_smoothing(verts, faces, iterations=-1)
    with pytest.raises(ValueError, match=r'pinned must be None, "boundary"'):
        tc.laplacian_smoothing(verts, faces, pinned="edges")
    with pytest.raises(ValueError, match=r"rebuild=True smooths the positions"):
        tc.laplacian_smoothing(verts, faces, rebuild=True, X=verts.clone())


def _decimated_surface() -> tuple[torch.Tensor, torch.Tensor]:
    """A small irregular closed surface: a jittered, anisotropic icosphere (no ties between the
    vertices' L_ii / M_ii, so the explicit default step is a smooth function of the positions)."""
    verts, faces = _sphere(1)
    gen = torch.Generator().manual_seed(3)
    verts = verts * torch.tensor([1.0, 0.8, 1.3], dtype=verts.dtype)
    return verts + 0.05 * torch.randn(verts.shape, dtype=verts.dtype, generator=gen), faces


@pytest.mark.parametrize("method", ["explicit", "implicit", "taubin"])
def test_default_step_is_differentiated_too(method: str) -> None:
    # the gradient is that of the function computed, default step included (gradcheck compares
    # with central differences of the whole function)
    verts, faces = _decimated_surface()
    v = verts.clone().requires_grad_(True)
    assert torch.autograd.gradcheck(
        lambda x: tc.laplacian_smoothing(x, faces, method, iterations=2), (v,)
    )
    # smoothing a field: the step still depends on the geometry
    field = torch.linspace(-1, 1, verts.shape[0], dtype=torch.float64)[:, None].requires_grad_(True)
    assert torch.autograd.gradcheck(
        lambda x, f: tc.laplacian_smoothing(x, faces, method, X=f), (v, field)
    )


@pytest.mark.parametrize("method", ["explicit", "implicit", "taubin"])
def test_smoothing_with_unreferenced_vertices(method: str) -> None:
    # a submesh that keeps the full vertex array: the unused vertices stay where they are
    verts, faces = _sphere(2)
    keep = faces[:, 0] % 3 != 0  # drop a third of the faces, freeing some vertices
    used = torch.zeros(verts.shape[0], dtype=torch.bool)
    used[faces[keep].reshape(-1)] = True
    assert not bool(used.all())
    out = tc.laplacian_smoothing(verts, faces[keep], method, iterations=2)
    assert bool(torch.isfinite(out).all())
    assert torch.equal(out[~used], verts[~used])
    # the used vertices move as on the compacted mesh
    remap = torch.cumsum(used.long(), 0) - 1
    ref = tc.laplacian_smoothing(verts[used], remap[faces[keep]], method, iterations=2)
    torch.testing.assert_close(out[used], ref, rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize("method", ["explicit", "implicit", "taubin"])
def test_a_batch_of_fields_is_smoothed_field_by_field(method: str) -> None:
    # (B, V, C) fields: every one was dropped but the first
    verts, faces = load("spot.obj")
    gen = torch.Generator().manual_seed(0)
    X = torch.randn(3, verts.shape[0], 2, dtype=torch.float64, generator=gen)
    out = tc.laplacian_smoothing(verts, faces, method, iterations=2, pinned="boundary", X=X)
    assert out.shape == X.shape
    for b in range(3):
        one = tc.laplacian_smoothing(verts, faces, method, iterations=2, pinned="boundary", X=X[b])
        torch.testing.assert_close(out[b], one)


def test_smoothing_steps_are_checked_up_front() -> None:
    verts, faces = load("spot.obj")
    for bad in (-1.0, 0.0, float("nan"), float("inf"), torch.tensor([0.1, 0.2])):
        with pytest.raises(ValueError, match="step must be"):  # misleading errors inside before
            tc.laplacian_smoothing(verts, faces, "implicit", step=bad)
    with pytest.raises(TypeError, match="step must be a number"):
        tc.laplacian_smoothing(verts, faces, "implicit", step="a")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="step must be positive"):
        tc.nn.LaplacianSmoothing(step=-1.0)
