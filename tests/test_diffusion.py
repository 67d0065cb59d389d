"""Operators, their cache, and learned diffusion (spectral and implicit), on surfaces and tets."""

from __future__ import annotations

import gc
import pickle
import warnings
from pathlib import Path

import numpy as np
import pytest
import scipy.linalg
import torch
from conftest import dense, kuhn_mesh, load

import torchcotan as tc
from torchcotan.functional import diffusion as diffusion_module
from torchcotan.functional.diffusion import implicit_diffusion, spectral_diffusion


def _ops(
    name: str = "octopus-low.mesh", k: int = 30
) -> tuple[torch.Tensor, torch.Tensor, tc.Operators]:
    verts, simplices = load(name)
    return verts, simplices, tc.compute_operators(verts, simplices, k=k)


def test_operators_content() -> None:
    verts, tets, ops = _ops()
    np.testing.assert_array_equal(dense(ops.L), dense(tc.cotan_laplacian(verts, tets)))
    torch.testing.assert_close(ops.mass, tc.mass_matrix(verts, tets).values())
    evals, _evecs = tc.laplacian_eigs(verts, tets, k=30)
    torch.testing.assert_close(ops.evals, evals)
    assert ops.num_verts == verts.shape[0] and ops.evecs.shape == (verts.shape[0], 30)
    assert not ops.evecs.requires_grad


def test_cache_roundtrip_and_key(tmp_path: Path) -> None:
    verts, tets = load("octopus-low.mesh")
    a = tc.compute_operators(verts, tets, k=10, cache_dir=tmp_path)
    files = list(tmp_path.glob("*.pt"))
    assert len(files) == 1 and not list(tmp_path.glob(".tmp-*"))
    b = tc.compute_operators(verts, tets, k=10, cache_dir=tmp_path)  # read back
    for name in ("mass", "L_values", "evals", "evecs"):
        assert torch.equal(getattr(a, name), getattr(b, name))
    assert torch.equal(a.pattern.indices, b.pattern.indices)
    tc.compute_operators(verts, tets, k=11, cache_dir=tmp_path)  # another parameter, another key
    moved = verts.clone()
    moved[0, 0] += 1e-6
    tc.compute_operators(moved, tets, k=10, cache_dir=tmp_path)  # other content, another key
    assert len(list(tmp_path.glob("*.pt"))) == 3


def test_damaged_cache_is_recomputed_with_a_warning(tmp_path: Path) -> None:
    verts, tets = load("octopus-low.mesh")
    good = tc.compute_operators(verts, tets, k=5, cache_dir=tmp_path)
    (path,) = tmp_path.glob("*.pt")
    rng = np.random.default_rng(0)
    damaged = [b"not a tensor file"] + [rng.bytes(int(rng.integers(1, 2000))) for _ in range(20)]
    for content in damaged:  # random bytes: torch.load raised IndexError on some
        path.write_bytes(content)
        with pytest.warns(RuntimeWarning, match=r"cannot use the operator cache file .*damaged"):
            again = tc.compute_operators(verts, tets, k=5, cache_dir=tmp_path)
        torch.testing.assert_close(again.evals, good.evals)
        assert torch.equal(again.mass, good.mass)
        # the file was rewritten: the next call reads it without a warning
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            read = tc.compute_operators(verts, tets, k=5, cache_dir=tmp_path)
        assert torch.equal(read.evecs, again.evecs)
    assert [p.name for p in tmp_path.iterdir()] == [path.name]  # no temporary files left


def test_cache_file_of_another_mesh_is_recomputed(tmp_path: Path) -> None:
    verts, tets = load("octopus-low.mesh")
    mine, theirs = tmp_path / "mine", tmp_path / "theirs"
    want = tc.compute_operators(verts, tets, k=5, cache_dir=mine)
    tc.compute_operators(verts * 2.0, tets, k=5, cache_dir=theirs)  # same connectivity
    ((path,), (other,)) = (list(mine.glob("*.pt")), list(theirs.glob("*.pt")))
    path.write_bytes(other.read_bytes())  # a file copied in under this mesh's name
    with pytest.warns(RuntimeWarning, match=r"holds the operators of another mesh"):
        ops = tc.compute_operators(verts, tets, k=5, cache_dir=mine)
    assert torch.equal(ops.mass, want.mass)
    state = torch.load(path, weights_only=True)
    del state["cache_key"]  # a bare Operators.state() saved there
    torch.save(state, path)
    with pytest.warns(RuntimeWarning, match=r"holds the operators of another mesh"):
        tc.compute_operators(verts, tets, k=5, cache_dir=mine)


def test_operators_pickle_and_move() -> None:
    _, _, ops = _ops()
    again = pickle.loads(pickle.dumps(ops))
    assert torch.equal(again.evecs, ops.evecs) and torch.equal(
        again.pattern.indices, ops.pattern.indices
    )
    f32 = ops.to(dtype=torch.float32)
    assert f32.evecs.dtype == torch.float32 and f32.pattern.indices.dtype == torch.int64


def test_spectral_diffusion_with_full_basis_is_the_heat_flow() -> None:
    verts, faces = kuhn_mesh(2, k=4, jitter=0.2)
    V = verts.shape[0]
    ops = tc.compute_operators(verts, faces, k=V)
    x = torch.randn(V, 3, dtype=torch.float64, generator=torch.Generator().manual_seed(0))
    t = torch.tensor([0.001, 0.01, 0.1], dtype=torch.float64)
    y = spectral_diffusion(x, t, ops)
    L, M = dense(ops.L), np.diag(ops.mass.numpy())
    for c in range(3):
        ref = scipy.linalg.expm(-t[c].item() * np.linalg.solve(M, L)) @ x[:, c].numpy()
        np.testing.assert_allclose(y[:, c].numpy(), ref, rtol=1e-8, atol=1e-10)


def test_implicit_diffusion_is_backward_euler() -> None:
    verts, _tets, ops = _ops()
    x = torch.randn(
        verts.shape[0], 2, dtype=torch.float64, generator=torch.Generator().manual_seed(1)
    )
    t = torch.tensor([1e-3, 1e-2], dtype=torch.float64)
    y = implicit_diffusion(x, t, ops)
    L, M = dense(ops.L), np.diag(ops.mass.numpy())
    for c in range(2):
        ref = np.linalg.solve(M + t[c].item() * L, M @ x[:, c].numpy())
        np.testing.assert_allclose(y[:, c].numpy(), ref, rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("kind", ["lumped", "full", "voronoi"])
def test_spectral_diffusion_projects_with_the_eigenproblems_mass(kind: str) -> None:
    # diffusing an eigenvector for time t multiplies it by exp(-lambda t): the projection must
    # use the M the eigenvectors are orthonormal in
    verts, tris = kuhn_mesh(2, k=4, jitter=0.2)
    ops = tc.compute_operators(verts, tris, k=8, kind=kind)
    assert (ops.mass_values is not None) == (kind == "full")
    phi = ops.evecs[:, 1:4]
    t = torch.tensor([0.01, 0.1, 1.0], dtype=torch.float64)
    expected = phi * torch.exp(-ops.evals[1:4] * t)
    torch.testing.assert_close(spectral_diffusion(phi, t, ops), expected)
    # batched fields, a packed batch with a lumped mesh, a round trip through the state
    torch.testing.assert_close(
        spectral_diffusion(torch.stack([phi, 2 * phi]), t, ops),
        torch.stack([expected, 2 * expected]),
    )
    other = tc.compute_operators(*kuhn_mesh(2, k=3, jitter=0.1), k=6)
    packed = tc.pack_operators([ops, other])
    x_other = other.evecs[:, :3]
    out = spectral_diffusion(torch.cat([phi, x_other]), t, packed)
    torch.testing.assert_close(out[: ops.num_verts], expected)
    torch.testing.assert_close(out[ops.num_verts :], spectral_diffusion(x_other, t, other))
    again = tc.Operators.from_state(ops.state())
    torch.testing.assert_close(spectral_diffusion(phi, t, again), expected)


def test_implicit_diffusion_with_the_full_mass_is_its_backward_euler_step() -> None:
    verts, tris = kuhn_mesh(2, k=4, jitter=0.2)
    ops = tc.compute_operators(verts, tris, k=8, kind="full")
    x = torch.randn(
        verts.shape[0], 2, dtype=torch.float64, generator=torch.Generator().manual_seed(3)
    )
    t = torch.tensor([1e-2, 1e-1], dtype=torch.float64)
    L, M = dense(ops.L), dense(tc.mass_matrix(verts, tris, kind="full"))
    y = implicit_diffusion(x, t, ops)
    for c in range(2):
        ref = np.linalg.solve(M + t[c].item() * L, M @ x[:, c].numpy())
        np.testing.assert_allclose(y[:, c].numpy(), ref, rtol=1e-9, atol=1e-12)
    # and a batch of fields is the fields one by one
    both = implicit_diffusion(torch.stack([x, 2 * x]), t, ops)
    torch.testing.assert_close(both, torch.stack([y, 2 * y]))


def test_diffusion_on_a_mesh_with_an_unreferenced_vertex() -> None:
    # load_mesh keeps unreferenced vertices; both methods give them 0 and the rest as without
    verts, tris = kuhn_mesh(2, k=4, jitter=0.2)
    extra = torch.cat([verts, torch.tensor([[3.0, 3.0]], dtype=torch.float64)])
    ops, ops_extra = tc.compute_operators(verts, tris, k=6), tc.compute_operators(extra, tris, k=6)
    x = torch.randn(
        extra.shape[0], 2, dtype=torch.float64, generator=torch.Generator().manual_seed(0)
    )
    t = torch.tensor([1e-3, 1e-1], dtype=torch.float64, requires_grad=True)
    for diffuse in (implicit_diffusion, spectral_diffusion):
        y = diffuse(x, t, ops_extra)
        assert bool(torch.isfinite(y).all()) and bool((y[-1] == 0).all())
        torch.testing.assert_close(y[:-1], diffuse(x[:-1], t, ops))
        (grad,) = torch.autograd.grad(y.sum(), t)
        assert bool(torch.isfinite(grad).all())


@pytest.mark.parametrize("name", ["spot.obj", "octopus-low.mesh"])
def test_spectral_and_implicit_agree_on_resolved_fields(name: str) -> None:
    _verts, _simplices, ops = _ops(name, k=40)
    x = ops.evecs[:, :6] @ torch.randn(
        6, 4, dtype=torch.float64, generator=torch.Generator().manual_seed(2)
    )
    t = 1e-3 / float(ops.evals[5]) * torch.ones(4, dtype=torch.float64)  # t lambda <= 1e-3
    spectral = spectral_diffusion(x, t, ops)
    implicit = implicit_diffusion(x, t, ops)
    # exp(-t lambda) and 1 / (1 + t lambda) differ by O((t lambda)^2) on these modes
    assert float((spectral - implicit).abs().max()) <= 1e-5 * float(x.abs().max())
    assert float((spectral - x).abs().max()) > 1e-5 * float(x.abs().max())  # and something happened


@pytest.mark.parametrize("method", ["spectral", "implicit"])
def test_learned_diffusion_gradients(method: str) -> None:
    verts, faces = kuhn_mesh(2, k=3, jitter=0.2)
    ops = tc.compute_operators(verts, faces, k=8)
    layer = tc.nn.LearnedDiffusion(3, method=method, init_time=0.01).double()
    x = torch.randn(verts.shape[0], 3, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(
        lambda a, lt: _with_time(layer, lt)(a, ops),
        (x, layer.log_time.detach().clone().requires_grad_(True)),
    )
    # distinct times: one factorisation per channel
    spread = (
        layer.log_time.detach() + torch.tensor([0.0, 0.7, -0.4], dtype=torch.float64)
    ).requires_grad_(True)
    assert torch.autograd.gradcheck(lambda a, lt: _with_time(layer, lt)(a, ops), (x, spread))
    batch = torch.stack([x.detach(), 2 * x.detach()])
    torch.testing.assert_close(layer(batch, ops)[1], layer(2 * x.detach(), ops))


def _with_time(layer: tc.nn.LearnedDiffusion, log_time: torch.Tensor):  # type: ignore[no-untyped-def]
    def run(x: torch.Tensor, ops: tc.Operators) -> torch.Tensor:
        from torchcotan.functional.diffusion import diffuse

        return diffuse(x, log_time.exp(), ops, layer.method)

    return run


def test_learned_diffusion_packed_batches_and_times() -> None:
    a = _ops("octopus-low.mesh", k=10)
    b = _ops("spot.obj", k=10)
    layer = tc.nn.LearnedDiffusion(2, init_time=1e-3).double()
    xa = torch.randn(a[0].shape[0], 2, dtype=torch.float64)
    xb = torch.randn(b[0].shape[0], 2, dtype=torch.float64)
    packed = layer(torch.cat([xa, xb]), [a[2], b[2]])
    torch.testing.assert_close(packed, torch.cat([layer(xa, a[2]), layer(xb, b[2])]))
    torch.testing.assert_close(layer.time, torch.full((2,), 1e-3, dtype=torch.float64))
    with pytest.raises(ValueError, match=r"packed x must have shape"):
        layer(xa, [a[2], b[2]])
    with pytest.raises(ValueError, match=r"x must have 2 channels"):
        layer(torch.randn(5, 3), a[2])
    with pytest.raises(ValueError, match=r"method must be one of"):
        tc.nn.LearnedDiffusion(2, method="dense")


def test_implicit_diffusion_without_kept_factorisations() -> None:
    verts, faces = kuhn_mesh(2, k=3, jitter=0.2)
    ops = tc.compute_operators(verts, faces, k=8)
    x = torch.randn(verts.shape[0], 3, dtype=torch.float64, requires_grad=True)
    t = torch.tensor([0.01, 0.02, 0.05], dtype=torch.float64, requires_grad=True)
    kept = implicit_diffusion(x, t, ops, keep_factors=True)
    diffusion_module._FACTORS.clear()
    freed = implicit_diffusion(x, t, ops, keep_factors=False)
    assert not diffusion_module._FACTORS.entries and not ops.pattern.factors  # nothing held
    torch.testing.assert_close(kept, freed)
    assert torch.autograd.gradcheck(
        lambda a, s: implicit_diffusion(a, s, ops, keep_factors=False), (x, t)
    )


def test_kept_factorisations_are_bounded_and_reused(monkeypatch: pytest.MonkeyPatch) -> None:
    made = []
    original = diffusion_module.CholeskyFactor.on_pattern

    def counting(pattern, values):  # type: ignore[no-untyped-def]
        made.append(id(pattern))  # not the pattern: it must be free to die
        return original(pattern, values)

    monkeypatch.setattr(diffusion_module.CholeskyFactor, "on_pattern", staticmethod(counting))
    monkeypatch.setattr(diffusion_module, "FACTOR_CACHE_SIZE", 6)
    diffusion_module._FACTORS.clear()
    meshes = [tc.compute_operators(*kuhn_mesh(2, k=3 + i, jitter=0.2), k=6) for i in range(4)]
    t = torch.tensor([0.01, 0.02, 0.05], dtype=torch.float64)  # three factorisations a mesh
    for ops in meshes:
        implicit_diffusion(torch.ones(ops.num_verts, 3, dtype=torch.float64), t, ops)
    assert len(made) == 12 and len(diffusion_module._FACTORS.entries) == 6
    assert all(not ops.pattern.factors for ops in meshes)
    # the two most recent meshes are still factored: calling them again factors nothing
    for ops in meshes[2:]:
        implicit_diffusion(torch.ones(ops.num_verts, 3, dtype=torch.float64), t, ops)
    assert len(made) == 12
    # another time is another factorisation; a dropped mesh's entries never alias a new one
    implicit_diffusion(torch.ones(meshes[3].num_verts, 3, dtype=torch.float64), 3 * t, meshes[3])
    assert len(made) == 15
    # a dropped mesh's (or packed batch's) entries go at the next call: none stay pinned
    del meshes, ops
    gc.collect()
    other = tc.compute_operators(*kuhn_mesh(2, k=3, jitter=0.1), k=6)
    implicit_diffusion(torch.ones(other.num_verts, 3, dtype=torch.float64), t, other)
    assert len(diffusion_module._FACTORS.entries) == 3
    diffusion_module._FACTORS.clear()


def _denormals(x: torch.Tensor) -> int:
    tiny = torch.finfo(x.dtype).tiny
    return int(((x != 0) & (x.abs() < tiny)).sum())


def test_float32_spectral_diffusion_makes_no_denormals() -> None:
    # exp(-lambda t) is a float32 denormal for lambda t in about (87, 103): times that reach it
    # for the upper part of the spectrum must not leave denormals in the products
    verts, _, ops = _ops(k=60)
    ops32 = ops.to(dtype=torch.float32)
    lam_max = float(ops.evals.max())
    t = torch.tensor([90.0 / lam_max, 95.0 / lam_max, 100.0 / lam_max, 1e-6], dtype=torch.float32)
    raw = torch.exp(-ops32.evals[:, None] * t[None, :])
    assert _denormals(raw) > 0  # the case this guards against does occur
    x = torch.randn(verts.shape[0], 4, generator=torch.Generator().manual_seed(0))
    y = spectral_diffusion(x, t, ops32)
    assert _denormals(tc.functional.signatures.heat_decay(ops32.evals, t)) == 0
    assert _denormals(y) == 0
    ref = spectral_diffusion(x.double(), t.double(), ops)
    torch.testing.assert_close(y.double(), ref, rtol=1e-4, atol=1e-5 * float(ref.abs().max()))
    hks = tc.heat_kernel_signature(ops32.evals, ops32.evecs, t)
    assert _denormals(hks) == 0


def test_no_leak_report_when_a_solve_graph_is_alive_at_exit() -> None:
    # factorisations held by live autograd graphs at exit: their cholespy solvers are released
    # before nanobind's leak check (it printed "nanobind: leaked 3 instances!" here)
    import subprocess
    import sys

    script = """
import torch, trimesh, numpy as np
import torchcotan as tc
s = trimesh.creation.icosphere(2)
v = torch.tensor(s.vertices, requires_grad=True)
f = torch.from_numpy(s.faces.astype(np.int64))
ops = tc.compute_operators(v.detach(), f, k=8)
x = torch.randn(v.shape[0], 4, dtype=torch.float64, requires_grad=True)
t = torch.full((4,), 1e-2, dtype=torch.float64, requires_grad=True)
y = tc.functional.diffusion.implicit_diffusion(x, t, ops)
z = tc.solve_shifted(v, f, torch.randn(v.shape[0], 2, dtype=torch.float64), 0.1)
print("alive")
"""
    out = subprocess.run(
        [sys.executable, "-c", script], capture_output=True, text=True, timeout=300
    )
    assert out.returncode == 0, out.stderr
    assert "alive" in out.stdout
    assert "leaked" not in out.stderr and "leaked" not in out.stdout
