"""Spectra against mathematics nobody here wrote, signatures against their definitions."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
import scipy.linalg
import scipy.sparse
import scipy.sparse.linalg
import torch
import trimesh
from conftest import dense, kuhn_mesh, load

import torchcotan as tc
from torchcotan.linalg import eigsh
from torchcotan.linalg.block_eigs import NotConvergedError, block_eigsh


def _sphere(subdivisions: int) -> tuple[torch.Tensor, torch.Tensor]:
    s = trimesh.creation.icosphere(subdivisions=subdivisions)
    return torch.tensor(s.vertices), torch.from_numpy(s.faces.astype(np.int64))


def test_sphere_spectrum_converges_to_l_l_plus_1() -> None:
    exact = np.concatenate([[d * (d + 1)] * (2 * d + 1) for d in range(5)])  # 25 eigenvalues
    errors = []
    for sub in (2, 3, 4):
        verts, faces = _sphere(sub)
        evals, _ = tc.laplacian_eigs(verts, faces, k=25)
        errors.append(float(np.abs(evals.numpy() - exact).max() / exact.max()))
        assert abs(float(evals[0])) < 1e-8
    assert errors[-1] < 0.01
    assert errors[1] < errors[0] / 3 and errors[2] < errors[1] / 3  # O(h^2): about 4x per level


def _cube_exact(count: int) -> np.ndarray:
    vals = sorted(
        math.pi**2 * (a * a + b * b + c * c) for a in range(4) for b in range(4) for c in range(4)
    )
    return np.array(vals[:count])


def test_cube_neumann_spectrum_converges() -> None:
    errors = []
    for k in (4, 8):
        verts, tets = kuhn_mesh(3, k=k)
        evals, _ = tc.laplacian_eigs(verts, tets, k=10)
        errors.append(float(np.abs(evals.numpy() - _cube_exact(10)).max() / _cube_exact(10).max()))
    assert errors[1] < 0.06 and errors[1] < errors[0] / 3  # O(h^2)


@pytest.mark.parametrize("kind", ["lumped", "full"])
def test_sparse_path_matches_dense_and_is_m_orthonormal(kind: str) -> None:
    verts, faces = load("spot.obj")  # 2930 vertices: the shift-invert Lanczos path
    evals, evecs = tc.laplacian_eigs(verts, faces, k=12, kind=kind)
    L = dense(tc.cotan_laplacian(verts, faces))
    M = dense(tc.mass_matrix(verts, faces, kind=kind))
    ref = scipy.linalg.eigh(L, M, eigvals_only=True, subset_by_index=(0, 11))
    np.testing.assert_allclose(evals.numpy(), ref, rtol=1e-8, atol=1e-9)
    np.testing.assert_allclose(evecs.numpy().T @ M @ evecs.numpy(), np.eye(12), atol=1e-8)
    np.testing.assert_allclose(L @ evecs.numpy(), M @ evecs.numpy() * evals.numpy(), atol=1e-7)


def test_disconnected_and_unreferenced_vertices() -> None:
    a, b = _sphere(1), _sphere(2)
    packed = tc.pack([a, (b[0] + 3.0, b[1])])
    evals, _ = tc.laplacian_eigs(packed.verts, packed.simplices, k=4)
    assert (evals[:2].abs() < 1e-8).all() and float(evals[2]) > 0.5  # one zero per component
    verts, faces = _sphere(1)
    extra = torch.cat([verts, torch.zeros(2, 3, dtype=verts.dtype)])
    e1, v1 = tc.laplacian_eigs(extra, faces, k=6)
    e0, _ = tc.laplacian_eigs(verts, faces, k=6)
    torch.testing.assert_close(e1, e0)
    assert (v1[-2:] == 0).all()


def test_k_bounds() -> None:
    verts, faces = _sphere(1)
    V = verts.shape[0]
    evals, evecs = tc.laplacian_eigs(verts, faces, k=V)
    assert evals.shape == (V,) and evecs.shape == (V, V)
    with pytest.raises(
        ValueError, match=rf"k must be at most the number of vertices \({V}\), got {V + 1}"
    ):
        tc.laplacian_eigs(verts, faces, k=V + 1)
    with pytest.raises(ValueError, match=r"k must be a positive int, got 0"):
        tc.laplacian_eigs(verts, faces, k=0)


def _generic_mesh() -> tuple[torch.Tensor, torch.Tensor]:
    verts, faces = kuhn_mesh(2, k=2, jitter=0.25, seed=4)
    lift = 0.2 * torch.rand(
        verts.shape[0], 1, dtype=verts.dtype, generator=torch.Generator().manual_seed(2)
    )
    return torch.cat([verts, lift], 1), faces


def test_eigenvalue_gradients_are_exact() -> None:
    verts, faces = _generic_mesh()
    mesh = tc.SimplexMesh(faces)
    v = verts.clone().requires_grad_(True)
    assert torch.autograd.gradcheck(lambda x: tc.laplacian_eigs(x, mesh, 4).evals, (v,))
    assert torch.autograd.gradcheck(
        lambda x: tc.laplacian_eigs(x, mesh, 4, kind="full").evals, (v,)
    )


def test_eigenvector_gradients_with_the_full_basis() -> None:
    # with k = V the perturbation formula has no truncation: gradcheck a sign-invariant function
    verts, faces = _generic_mesh()
    mesh = tc.SimplexMesh(faces)
    V = verts.shape[0]
    v = verts.clone().requires_grad_(True)
    w = torch.linspace(0.5, 1.5, V, dtype=torch.float64)[:, None]
    f = lambda x: (w * tc.laplacian_eigs(x, mesh, V).evecs[:, 1:5] ** 2).sum(0)  # noqa: E731
    assert torch.autograd.gradcheck(f, (v,))


def test_hks_is_the_heat_kernel_diagonal() -> None:
    verts, faces = _sphere(1)
    V = verts.shape[0]
    evals, evecs = tc.laplacian_eigs(verts, faces, k=V)
    L, M = dense(tc.cotan_laplacian(verts, faces)), dense(tc.mass_matrix(verts, faces))
    times = torch.tensor([0.01, 0.1, 1.0], dtype=torch.float64)
    hks = tc.heat_kernel_signature(evals, evecs, times)
    for j, t in enumerate(times.tolist()):
        kernel = scipy.linalg.expm(-t * np.linalg.solve(M, L)) @ np.linalg.inv(M)
        np.testing.assert_allclose(hks[:, j].numpy(), np.diag(kernel), rtol=1e-8)


def test_default_times_and_scale_invariance() -> None:
    verts, faces = load("spot.obj")
    e1, v1 = tc.laplacian_eigs(verts, faces, k=20)
    e2, v2 = tc.laplacian_eigs(2.5 * verts, faces, k=20)
    times = tc.functional.default_times(e1, 5)
    assert math.isclose(float(times[0]), 4 * math.log(10) / float(e1[-1]), rel_tol=1e-12)
    assert math.isclose(float(times[-1]), 4 * math.log(10) / float(e1[1]), rel_tol=1e-12)
    m1, m2 = tc.mass_matrix(verts, faces).values(), tc.mass_matrix(2.5 * verts, faces).values()
    h1 = tc.heat_kernel_signature(e1, v1, 8, mass=m1)
    h2 = tc.heat_kernel_signature(e2, v2, 8, mass=m2)
    torch.testing.assert_close(h1, h2, rtol=1e-6, atol=1e-9)
    raw1, raw2 = tc.heat_kernel_signature(e1, v1, 8), tc.heat_kernel_signature(e2, v2, 8)
    torch.testing.assert_close(raw2, raw1 / 2.5**2, rtol=1e-6, atol=1e-9)  # without mass: 1/area
    w1 = tc.wave_kernel_signature(e1, v1, 8, mass=m1)
    w2 = tc.wave_kernel_signature(e2, v2, 8, mass=m2)
    torch.testing.assert_close(w1, w2, rtol=1e-6, atol=1e-9)


def test_wks_is_a_partition_of_unity_in_the_mass_inner_product() -> None:
    verts, faces = load("bunny.off")
    evals, evecs = tc.laplacian_eigs(verts, faces, k=30)
    M = tc.mass_matrix(verts, faces).values()
    wks = tc.wave_kernel_signature(evals, evecs, 10)
    torch.testing.assert_close(M @ wks, torch.ones(10, dtype=torch.float64))
    sharp = tc.wave_kernel_signature(evals, evecs, 10, sigma=0.01)
    assert not torch.allclose(sharp, wks)
    with pytest.raises(ValueError, match=r"sigma must be positive"):
        tc.wave_kernel_signature(evals, evecs, 10, sigma=0.0)


def test_wks_gradient_with_respect_to_given_energies() -> None:
    """With sigma None the band width follows the given energies (7 (e_max - e_min) / E): it
    was a float, so a learned energy's gradient missed its share (gradcheck failed), with
    torch's warning about converting a tensor that requires grad to a scalar."""
    gen = torch.Generator().manual_seed(0)
    evals = torch.rand(10, generator=gen, dtype=torch.float64) + 0.1
    evecs = torch.randn(30, 10, generator=gen, dtype=torch.float64)
    energies = torch.linspace(-1.5, 0.0, 5, dtype=torch.float64).requires_grad_(True)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert torch.autograd.gradcheck(
            lambda e: tc.wave_kernel_signature(evals, evecs, e), (energies,)
        )
        assert torch.autograd.gradcheck(
            lambda e: tc.wave_kernel_signature(evals, evecs, e, sigma=0.3), (energies,)
        )


def test_null_eigenvalues_are_exact_zeros_and_signatures_refuse_a_null_basis() -> None:
    # two components: their eigenvalues were rounding noise of either sign (1e-14), and the
    # heat kernel signature took them for tiny positive eigenvalues (times of 1e15)
    verts, faces = kuhn_mesh(2, k=3, jitter=0.2)
    both_v = torch.cat([verts, verts + 5.0])
    both_f = torch.cat([faces, faces + verts.shape[0]])
    for k in (2, 4):
        ops = tc.compute_operators(both_v, both_f, k=k)
        assert ops.evals[:2].tolist() == [0.0, 0.0]
    ops = tc.compute_operators(both_v, both_f, k=2)
    with pytest.raises(ValueError, match="needs at least one non-zero eigenvalue"):
        tc.heat_kernel_signature(ops.evals, ops.evecs, 3)
    with pytest.raises(ValueError, match="needs at least one non-zero eigenvalue"):
        tc.wave_kernel_signature(ops.evals, ops.evecs, 3)
    bad_mass = torch.ones(ops.evecs.shape[0], dtype=torch.float64)
    bad_mass[0] = -0.5  # the total stays positive
    with pytest.raises(ValueError, match="mass must hold vertex masses >= 0, got 1 negative"):
        tc.heat_kernel_signature(
            torch.tensor([0.0, 2.0], dtype=torch.float64), ops.evecs, 3, mass=bad_mass
        )
    for signature in (tc.heat_kernel_signature, tc.wave_kernel_signature):  # -L's eigenvalues
        with pytest.raises(ValueError, match=r"down to -1\.5.*a Laplacian's are >= 0"):
            signature(-1.5 * torch.ones(2, dtype=torch.float64), ops.evecs, 3)


def test_wks_bands_far_from_every_eigenvalue_stay_finite() -> None:
    # many narrow bands over few eigenvalues: every band's weights underflowed (0 / 0 = NaN)
    verts, faces = load("spot.obj")
    evals, evecs = tc.laplacian_eigs(verts, faces, k=4)
    for dtype in (torch.float32, torch.float64):
        wks = tc.wave_kernel_signature(evals.to(dtype), evecs.to(dtype), 300)
        assert bool(torch.isfinite(wks).all())
    narrow = tc.wave_kernel_signature(evals, evecs, torch.linspace(0, 4, 4), sigma=0.01)
    assert bool(torch.isfinite(narrow).all())
    # a band's weights are relative: the nearest eigenvalue's dominates a far band
    logs = evals[1:].log()
    far = tc.wave_kernel_signature(evals, evecs, (logs[-1] + 5.0).reshape(1), sigma=0.05)
    torch.testing.assert_close(far[:, 0], evecs[:, -1] ** 2)
    with pytest.raises(ValueError, match="from a single energy: give sigma"):
        tc.wave_kernel_signature(evals, evecs, logs[:1])


def test_spectral_features_module() -> None:
    verts, faces = load("spot.obj")
    evals, evecs = tc.laplacian_eigs(verts, faces, k=16)
    layer = tc.nn.SpectralFeatures(hks=6, wks=4)
    mass = tc.mass_matrix(verts, faces).values()
    out = layer(evals, evecs, mass)
    assert out.shape == (verts.shape[0], 10)
    torch.testing.assert_close(out[:, :6], tc.heat_kernel_signature(evals, evecs, 6, mass=mass))
    torch.testing.assert_close(out[:, 6:], tc.wave_kernel_signature(evals, evecs, 4, mass=mass))
    with pytest.raises(ValueError, match=r"mass must have shape \(2930,\)"):
        layer(evals, evecs, mass[:5])
    with pytest.raises(ValueError, match=r"not both 0"):
        tc.nn.SpectralFeatures(hks=0, wks=0)


# ----------------------------------------------------------------------------- the block solver
def _scipy_pencil(
    verts: torch.Tensor, faces: torch.Tensor, kind: str = "lumped"
) -> tuple[scipy.sparse.csr_matrix, scipy.sparse.csr_matrix]:
    def csr(x: torch.Tensor) -> scipy.sparse.csr_matrix:
        x = x.coalesce()
        rows, cols = x.indices().numpy()
        return scipy.sparse.csr_matrix((x.values().numpy(), (rows, cols)), shape=x.shape)

    return csr(tc.cotan_laplacian(verts, faces)), csr(tc.mass_matrix(verts, faces, kind=kind))


def _block_solve(
    L: scipy.sparse.csr_matrix, M: scipy.sparse.csr_matrix, k: int, **options: object
) -> tuple[np.ndarray, np.ndarray]:
    """block_eigsh with a sparse LU of L - sigma M (any factorisation will do)."""
    sigma = -1e-8 * float(np.median(L.diagonal() / M.diagonal()))
    lu = scipy.sparse.linalg.splu((L - sigma * M).tocsc())
    return block_eigsh(L, M, k, sigma, lu.solve, **options)  # type: ignore[arg-type]


def _packed_spheres(count: int, subdivisions: int) -> tuple[torch.Tensor, torch.Tensor]:
    parts = [_sphere(subdivisions) for _ in range(count)]
    packed = tc.pack([(v + 3.0 * i, f) for i, (v, f) in enumerate(parts)])
    return packed.verts, packed.simplices


_BLOCK_CASES = {
    # k = 30 cuts the l = 5 cluster (eigenvalues 25..35 are l = 5, multiplicity 11)
    "clustered-sphere": (lambda: _sphere(3), 30, "lumped"),
    "three-components": (lambda: _packed_spheres(3, 2), 20, "lumped"),
    # 14 zero eigenvalues and 16 of a 42-fold one, both above the block size
    "more-components-than-the-block": (lambda: _packed_spheres(14, 1), 30, "lumped"),
    "jittered-square-full-mass": (lambda: kuhn_mesh(2, k=24, jitter=0.25, seed=1), 24, "full"),
}


@pytest.mark.parametrize("null", [True, False], ids=["null-space-given", "found"])
@pytest.mark.parametrize("case", list(_BLOCK_CASES))
def test_block_solver_matches_dense(case: str, null: bool) -> None:
    make, k, kind = _BLOCK_CASES[case]
    verts, faces = make()
    L, M = _scipy_pencil(verts, faces, kind)
    given = eigsh.component_indicators(L, k) if null else None
    evals, evecs = _block_solve(L, M, k, nullspace=given)
    Ld, Md = L.toarray(), M.toarray()
    ref = scipy.linalg.eigh(Ld, Md, eigvals_only=True, subset_by_index=(0, k - 1))
    assert evals.shape == (k,) and evecs.shape == (L.shape[0], k)
    assert (np.diff(evals) >= 0).all()
    np.testing.assert_allclose(evals, ref, rtol=1e-10, atol=1e-10 * ref[-1])
    np.testing.assert_allclose(evecs.T @ Md @ evecs, np.eye(k), atol=1e-12)
    # backward errors, residual over (||L|| + |lambda| ||M||) ||phi||: as small as dense eigh's
    # with the null space given; without, limited to about eps lambda_k / |sigma| (as ARPACK's)
    res = np.linalg.norm(Ld @ evecs - Md @ evecs * evals, axis=0)
    size = np.abs(Ld).sum(0).max() + np.abs(evals) * np.abs(Md).sum(0).max()
    assert (res / (size * np.linalg.norm(evecs, axis=0))).max() < (1e-13 if null else 1e-8)
    zeros = {"three-components": 3, "more-components-than-the-block": 14}.get(case, 1)
    assert (np.abs(evals) < 1e-8).sum() == zeros


def test_block_solver_when_the_krylov_space_is_exhausted() -> None:
    # 30 copies of a 3-vertex path: A has 3 distinct eigenvalues, so every block after the
    # second is dependent and must be refilled; 0 and 1 have multiplicity 30, far above b = 8
    n, k = 90, 36
    path = scipy.sparse.csr_matrix(
        np.array([[1.0, -1.0, 0.0], [-1.0, 2.0, -1.0], [0.0, -1.0, 1.0]])
    )
    L = scipy.sparse.block_diag([path] * 30).tocsr()
    masses = np.full(n, 0.5)
    expected = np.r_[np.zeros(30), np.ones(6)] / 0.5
    indicators = np.kron(np.eye(30), np.ones((3, 1)))
    for null in (None, indicators):
        # a block of 8 given (the default, 4, solves again to certify the 30 copies it found,
        # and without the null space there is no room for a block of more than 30)
        evals, evecs = _block_solve(
            L, scipy.sparse.diags(masses).tocsr(), k, max_basis=n - 8, nullspace=null, block_size=8
        )
        np.testing.assert_allclose(evals, expected, atol=1e-10)
        np.testing.assert_allclose(evecs.T @ (masses[:, None] * evecs), np.eye(k), atol=1e-12)
        res = np.abs(L @ evecs - masses[:, None] * evecs * evals).max()
        # found, the null space's theta = -1 / sigma = 1e8 limits the others' residuals
        assert res < (1e-13 if null is not None else 1e-6)
    # the default block: with the null space given, the 6 copies of 1 are solved again with a
    # block of 12; without it, the 30 zeros cannot be certified, which is said, not hidden
    evals, _ = _block_solve(
        L, scipy.sparse.diags(masses).tocsr(), k, max_basis=n - 8, nullspace=indicators
    )
    np.testing.assert_allclose(evals, expected, atol=1e-10)
    with pytest.raises(NotConvergedError, match="found 30 times with block size 4"):
        _block_solve(L, scipy.sparse.diags(masses).tocsr(), k, max_basis=n - 8)
    # M given as the vector of its diagonal: the same problem
    sigma = -1e-8 * float(np.median(L.diagonal() / masses))
    lu = scipy.sparse.linalg.splu((L - sigma * scipy.sparse.diags(masses)).tocsc())
    e2, _ = block_eigsh(
        L, masses, k, sigma, lu.solve, max_basis=n - 8, nullspace=indicators, block_size=8
    )
    np.testing.assert_allclose(e2, expected, atol=1e-12)


def test_block_solver_checks_the_null_space() -> None:
    verts, faces = _sphere(3)
    L, M = _scipy_pencil(verts, faces)
    with pytest.raises(ValueError, match=r"L @ nullspace is not zero"):
        _block_solve(L, M, 10, nullspace=np.linspace(0.0, 1.0, L.shape[0]))
    # as many null vectors as pairs wanted: no iteration at all
    evals, evecs = _block_solve(L, M, 1, nullspace=np.ones(L.shape[0]), max_solves=0)
    assert abs(float(evals[0])) < 1e-12
    np.testing.assert_allclose(np.abs(evecs[:, 0]) * np.sqrt(M.diagonal().sum()), 1.0, rtol=1e-12)


def test_block_solver_is_deterministic() -> None:
    verts, faces = _sphere(4)
    L, M = _scipy_pencil(verts, faces)
    e1, v1 = _block_solve(L, M, 20)
    e2, v2 = _block_solve(L, M, 20)
    assert np.array_equal(e1, e2) and np.array_equal(v1, v2)
    a1, b1 = tc.laplacian_eigs(verts, faces, k=20)
    a2, b2 = tc.laplacian_eigs(verts, faces, k=20)
    assert torch.equal(a1, a2) and torch.equal(b1, b2)


def test_block_solver_gives_up_within_its_budget_and_without_room() -> None:
    verts, faces = _sphere(4)
    L, M = _scipy_pencil(verts, faces)
    with pytest.raises(NotConvergedError, match=r"of 30 converged"):
        _block_solve(L, M, 30, max_solves=16)
    with pytest.raises(NotConvergedError, match=r"no room"):
        _block_solve(L, M, 2540)


def test_sparse_path_uses_the_block_solver_and_falls_back_to_arpack(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    verts, faces = load("spot.obj")
    L = dense(tc.cotan_laplacian(verts, faces))
    M = dense(tc.mass_matrix(verts, faces))
    ref = scipy.linalg.eigh(L, M, eigvals_only=True, subset_by_index=(0, 11))
    calls: list[str] = []
    real_block, real_arpack = eigsh.block_eigsh, eigsh.arpack_eigsh

    def block(*args: object, **kwargs: object) -> tuple[np.ndarray, np.ndarray]:
        calls.append("block")
        return real_block(*args, **kwargs)  # type: ignore[arg-type]

    def arpack(*args: object) -> tuple[np.ndarray, np.ndarray]:
        calls.append("arpack")
        return real_arpack(*args)  # type: ignore[arg-type]

    monkeypatch.setattr(eigsh, "block_eigsh", block)
    monkeypatch.setattr(eigsh, "arpack_eigsh", arpack)
    k = max(eigsh.ARPACK_MAX_K, eigsh.ARPACK_MAX_KN // verts.shape[0]) + 6  # above ARPACK's
    ref = scipy.linalg.eigh(L, M, eigvals_only=True, subset_by_index=(0, k - 1))
    evals, _ = tc.laplacian_eigs(verts, faces, k=k)
    assert calls == ["block"]
    np.testing.assert_allclose(evals.numpy(), ref, rtol=1e-10, atol=1e-10)
    # a budget too small to converge: ARPACK takes over, silently and as accurately
    monkeypatch.setattr(eigsh, "BLOCK_MAX_SOLVES", 12)
    calls.clear()
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        evals, evecs = tc.laplacian_eigs(verts, faces, k=k)
    assert calls == ["block", "arpack"]
    np.testing.assert_allclose(evals.numpy(), ref, rtol=1e-8, atol=1e-9)
    np.testing.assert_allclose(evecs.numpy().T @ M @ evecs.numpy(), np.eye(k), atol=1e-8)


def _arpack_missing_a_pair(monkeypatch: pytest.MonkeyPatch) -> None:
    """ARPACK that drops its 6th pair, as it misses copies of multiple eigenvalues."""
    real = eigsh.arpack_eigsh

    def missing_one(*args: object) -> tuple[np.ndarray, np.ndarray]:
        evals, evecs = real(*args)  # type: ignore[arg-type]
        keep = np.arange(evals.size) != 5
        return evals[keep], evecs[:, keep]

    monkeypatch.setattr(eigsh, "arpack_eigsh", missing_one)


def test_small_k_runs_arpack_checked_by_inertia(monkeypatch: pytest.MonkeyPatch) -> None:
    verts, faces = load("spot.obj")
    L = dense(tc.cotan_laplacian(verts, faces))
    M = dense(tc.mass_matrix(verts, faces))
    ref = scipy.linalg.eigh(L, M, eigvals_only=True, subset_by_index=(0, 11))
    pairs = tc.laplacian_eigs(verts, faces, k=12)
    assert pairs.info.method == "arpack" and pairs.info.notes == ()
    np.testing.assert_allclose(pairs.evals.numpy(), ref, rtol=1e-10, atol=1e-10)
    # an ARPACK that missed a copy of an eigenvalue (as it does on symmetric meshes): the
    # inertia count exceeds the pairs found, and the block solver gives the right ones
    _arpack_missing_a_pair(monkeypatch)
    pairs = tc.laplacian_eigs(verts, faces, k=12)
    assert pairs.info.method == "block"
    assert any("inertia check" in note for note in pairs.info.notes)
    np.testing.assert_allclose(pairs.evals.numpy(), ref, rtol=1e-10, atol=1e-10)


def test_lumped_mass_stored_on_the_pattern_is_taken_as_diagonal() -> None:
    # laplacian_eigs hands the solvers a lumped mass stored on L's pattern (explicit zeros off
    # the diagonal); both solvers must fold it into the operator rather than multiply by it
    from torchcotan.linalg.block_eigs import mass_diagonal

    d = np.array([1.0, 2.0, 3.0])
    stored = scipy.sparse.csr_matrix(
        (np.array([1.0, 0.0, 2.0, 0.0, 3.0]), [0, 1, 1, 0, 2], [0, 2, 4, 5])
    )
    np.testing.assert_array_equal(mass_diagonal(stored), d)
    np.testing.assert_array_equal(mass_diagonal(d), d)
    assert mass_diagonal(scipy.sparse.csr_matrix(np.array([[2.0, 1.0], [1.0, 2.0]]))) is None
    with pytest.raises(TypeError, match="M must be"):
        mass_diagonal([1.0, 2.0])
    verts, faces = load("spot.obj")
    L = scipy.sparse.csr_matrix(dense(tc.cotan_laplacian(verts, faces)))
    m = dense(tc.mass_matrix(verts, faces)).sum(axis=1)
    M_on_pattern = L.copy()  # L's pattern holds the diagonal (a Laplacian's rows sum to zero)
    rows = np.repeat(np.arange(L.shape[0]), np.diff(L.indptr))
    M_on_pattern.data = np.where(rows == L.indices, m[rows], 0.0)
    assert M_on_pattern.nnz == L.nnz  # the zeros are stored

    class Counted(scipy.sparse.csr_matrix):
        products = 0

        def __matmul__(self, other: object) -> object:
            Counted.products += 1
            return super().__matmul__(other)

    sigma, solve = eigsh.shift_invert_solver(L, M_on_pattern)
    evals, evecs = eigsh.arpack_eigsh(L, Counted(M_on_pattern), 8, sigma, solve)
    assert Counted.products == 0
    ref = scipy.linalg.eigh(L.toarray(), np.diag(m), eigvals_only=True, subset_by_index=(0, 7))
    np.testing.assert_allclose(evals, ref, rtol=1e-9, atol=1e-10)
    np.testing.assert_allclose(evecs.T @ (m[:, None] * evecs), np.eye(8), atol=1e-8)


@pytest.mark.parametrize("name", ["spot.obj", "ico", "octopus-low.mesh"])
def test_inertia_counts_the_eigenvalues_below_tau(name: str) -> None:
    verts, simplices = _sphere(3) if name == "ico" else load(name)
    L = dense(tc.cotan_laplacian(verts, simplices))
    M = dense(tc.mass_matrix(verts, simplices))
    w = scipy.linalg.eigh(L, M, eigvals_only=True)
    Ls, Ms = scipy.sparse.csr_matrix(L), scipy.sparse.csr_matrix(M)
    checked = 0
    for i in (1, 4, 9, 15, 24, 40):  # tau between eigenvalues, and just above one (the check's)
        for tau in (0.5 * (w[i] + w[i + 1]), w[i] * (1 + eigsh.INERTIA_MARGIN)):
            if np.abs(w - tau).min() < 1e-6 * tau:  # on a (multiple) eigenvalue: no sharp count
                continue
            assert eigsh.count_below(Ls, Ms, tau) == int(np.count_nonzero(w < tau))
            checked += 1
    assert checked >= 8


def test_tets_and_several_components_keep_the_block_solver() -> None:
    verts, tets = load("bunny.mesh")
    L = tc.cotan_laplacian(verts, tets)
    assert eigsh.choose_method(verts.shape[0], 16, L._nnz() / verts.shape[0]) == "block"
    assert eigsh.choose_method(3000, 16, 7.0, components=2) == "block"
    assert eigsh.choose_method(3000, 16, 7.0) == "arpack"
    assert eigsh.choose_method(20_000, eigsh.ARPACK_MAX_K + 1, 7.0) == "block"
    assert eigsh.choose_method(1500, 64, 7.0) == "arpack"  # small: k n <= ARPACK_MAX_KN
    assert eigsh.choose_method(1500, 80, 7.0) == "block"
    assert eigsh.choose_method(eigsh.ARPACK_MAX_N + 1, 16, 7.0) == "block"
    assert eigsh.choose_method(400, 16, 7.0) == "dense"
    pairs = tc.laplacian_eigs(verts, tets, k=16)
    assert pairs.info.method == "block"


def test_sparse_path_finds_every_copy_of_a_multiple_eigenvalue() -> None:
    # the icosphere's symmetry keeps exact multiplicities (up to 5) within the l-clusters;
    # single-vector ARPACK, the previous method, returned 19.8765 here for the fourth of the
    # four 19.86646s (and, with k = 10 on 41k vertices, 11.997 for the fifth 5.9995)
    verts, faces = _sphere(4)
    evals, _ = tc.laplacian_eigs(verts, faces, k=20)
    L = dense(tc.cotan_laplacian(verts, faces))
    M = dense(tc.mass_matrix(verts, faces))
    ref = scipy.linalg.eigh(L, M, eigvals_only=True, subset_by_index=(0, 19))
    np.testing.assert_allclose(evals.numpy(), ref, rtol=1e-10, atol=1e-10)


def test_float32_input_is_solved_in_float64() -> None:
    # rounded to float32, L's rows do not sum to zero: the null space given to the block solver
    # must still be exact (this raised "L @ nullspace is not zero" on spot)
    verts, faces = load("spot.obj")
    evals32, evecs32 = tc.laplacian_eigs(verts.float(), faces, k=24)
    evals, _ = tc.laplacian_eigs(verts, faces, k=24)
    assert evals32.dtype == evecs32.dtype == torch.float32
    torch.testing.assert_close(evals32.double(), evals, rtol=1e-5, atol=1e-6)
    ops = tc.compute_operators(verts.float(), faces, k=24)
    assert ops.evecs.dtype == torch.float32 and bool(torch.isfinite(ops.evecs).all())
    v = verts.float().requires_grad_(True)
    tc.laplacian_eigs(v, faces, k=4).evals.sum().backward()
    assert v.grad is not None and v.grad.dtype == torch.float32


def _copies(count: int) -> tuple[torch.Tensor, torch.Tensor]:
    """``count`` disjoint, translated copies of one irregular (perturbed) icosphere: every
    nonzero eigenvalue of one copy is an eigenvalue of the whole with multiplicity ``count``."""
    verts, faces = _sphere(2)
    gen = torch.Generator().manual_seed(0)
    verts = verts + 0.02 * torch.randn(verts.shape, generator=gen, dtype=verts.dtype)
    shift = torch.tensor([4.0, 0.0, 0.0], dtype=verts.dtype)
    V = verts.shape[0]
    return (
        torch.cat([verts + i * shift for i in range(count)]),
        torch.cat([faces + i * V for i in range(count)]),
    )


def test_block_solver_finds_every_copy_of_a_many_fold_eigenvalue() -> None:
    # 9 identical components: each eigenvalue 9 times, more than a block of 8 (the previous
    # default) or 4 finds; those returned the wrong spectrum (relative error 9e-3) without a word
    count, k = 9, 30
    verts, faces = _copies(count)
    one = verts.shape[0] // count
    L1 = dense(tc.cotan_laplacian(verts[:one], faces[: faces.shape[0] // count]))
    M1 = dense(tc.mass_matrix(verts[:one], faces[: faces.shape[0] // count]))
    ref = np.sort(np.tile(scipy.linalg.eigh(L1, M1, eigvals_only=True), count))[:k]
    pairs = tc.laplacian_eigs(verts, faces, k=k)
    assert pairs.info.method.startswith("block")
    assert any("solved again with block size" in note for note in pairs.info.notes)
    np.testing.assert_allclose(pairs.evals.numpy(), ref, rtol=1e-9, atol=1e-9 * ref[-1])


def test_largest_multiplicity() -> None:
    from torchcotan.linalg.block_eigs import largest_multiplicity

    assert largest_multiplicity(np.array([])) == 0
    assert largest_multiplicity(np.array([3.0])) == 1
    assert largest_multiplicity(np.array([0.0, 1e-17, 2.0, 2.0 + 1e-12, 2.0 + 2e-12, 5.0])) == 3
    assert largest_multiplicity(np.array([1.0, 1.0 + 1e-6, 1.0 + 2e-6])) == 1  # near, distinct
    # zeros: an absolute floor (their noise, of either sign, is about 1e-15 of the largest)
    assert largest_multiplicity(np.array([-2e-15, 1e-16, 3e-15, 1.0])) == 3


def test_block_solver_multiplicity_confirmed_by_inertia() -> None:
    # the icosphere's 5-fold eigenvalues fill a block of 4: an inertia count confirms that no
    # copy is missing (no second solve), and the spectrum is the dense one
    verts, faces = _sphere(4)
    pairs = tc.laplacian_eigs(verts, faces, k=60)
    assert pairs.info.method == "block"
    assert any("checked" in note for note in pairs.info.notes)
    L = dense(tc.cotan_laplacian(verts, faces))
    M = dense(tc.mass_matrix(verts, faces))
    ref = scipy.linalg.eigh(L, M, eigvals_only=True, subset_by_index=(0, 59))
    np.testing.assert_allclose(pairs.evals.numpy(), ref, rtol=1e-10, atol=1e-10 * ref[-1])


def test_sparse_times_dense_is_scipys_product() -> None:
    from torchcotan.linalg.block_eigs import sparse_times_dense

    rng = np.random.default_rng(0)
    A = scipy.sparse.random(40, 30, density=0.2, random_state=1, format="csr")
    X = rng.standard_normal((30, 7))
    ref = A @ X
    for B, Y in ((A, X), (A, np.asfortranarray(X)), (A.tocsc(), X), (A.astype(np.float32), X)):
        out = sparse_times_dense(B, Y)
        assert out.shape == (40, 7) and out.flags.c_contiguous
        tol = 1e-6 if B.dtype == np.float32 else 1e-14  # A rounded to float32
        np.testing.assert_allclose(out, ref, rtol=tol, atol=tol)


def test_ldl_factor_solves_and_counts_the_negative_eigenvalues() -> None:
    from torchcotan.linalg.cholesky import NotPositiveDefiniteError
    from torchcotan.linalg.ldl import LDLFactor, ZeroPivotError

    verts, faces = _sphere(2)
    L = scipy.sparse.csr_matrix(dense(tc.cotan_laplacian(verts, faces)))
    M = scipy.sparse.csr_matrix(dense(tc.mass_matrix(verts, faces)))
    w = scipy.linalg.eigh(L.toarray(), M.toarray(), eigvals_only=True)
    rng = np.random.default_rng(0)
    A = L + 1e-3 * M  # positive definite
    B = rng.standard_normal((A.shape[0], 3))
    F = LDLFactor(A, positive_definite=True)
    np.testing.assert_allclose(A @ F.solve_numpy(B), B, atol=1e-9)
    np.testing.assert_allclose(A @ F.solve_numpy(B[:, 0]), B[:, 0], atol=1e-9)
    assert F.negative_pivots() == 0
    i = 1 + int(np.argmax(np.diff(w[1:31]) / w[2:31]))  # the widest gap among the first 30
    tau = 0.5 * (w[i] + w[i + 1])
    assert LDLFactor(L - tau * M).negative_pivots() == int(np.count_nonzero(w < tau)) == i + 1
    # QDLDL is given the upper triangle (from A's lower one, A symmetric), in any format
    from torchcotan.linalg.ldl import _upper

    for form in (A.tocsr(), A.tocsc(), A.tocoo()):
        U = _upper(form)
        assert U.format == "csc" and U.has_sorted_indices
        np.testing.assert_array_equal(U.toarray(), np.triu(A.toarray()))
    # duplicate entries are summed (QDLDL keeps the last); the caller's arrays are not touched
    twice = scipy.sparse.csr_matrix(([1.0, 1.0, 3.0], [0, 0, 1], [0, 2, 3]), shape=(2, 2))
    np.testing.assert_allclose(LDLFactor(twice).solve_numpy(np.array([2.0, 3.0])), [1.0, 1.0])
    unsorted = scipy.sparse.csr_matrix(([3.0, 1.0, 2.0], [1, 0, 0], [0, 2, 3]), shape=(2, 2))
    before_data = unsorted.data.copy()
    _upper(unsorted)
    np.testing.assert_array_equal(unsorted.data, before_data)
    # the count by a refactorisation in F's analysis (same pattern), then F's solves again
    before = F.solve_numpy(B)
    assert F.inertia_of(L - tau * M) == i + 1
    np.testing.assert_array_equal(F.solve_numpy(B), before)
    assert eigsh.count_below(L, M, tau, F) == i + 1
    np.testing.assert_array_equal(F.solve_numpy(B), before)
    # M diagonal: the same count from F's matrix with its diagonal replaced, for every shift
    m = M.diagonal()
    gaps = np.flatnonzero(np.diff(w[:40]) > 1e-3 * w[39])  # tau between distinct eigenvalues
    assert gaps.size >= 4
    for j in gaps[:4]:
        between = 0.5 * (w[j] + w[j + 1])
        assert F.inertia_with_diagonal(L.diagonal() - between * m) == j + 1
        assert eigsh.count_below(L, M, between, F) == j + 1
    np.testing.assert_array_equal(F.solve_numpy(B), before)
    with pytest.raises(ZeroPivotError):
        F.inertia_with_diagonal(L.diagonal())  # L itself: singular
    assert F.inertia_with_diagonal(m[:-1]) is None  # not a diagonal of A
    # another pattern (one more entry): a factor of its own, F untouched
    extra = scipy.sparse.csr_matrix(([1e-9, 1e-9], ([0, 5], [5, 0])), shape=A.shape)
    assert 5 not in L.getrow(0).indices  # not in L's pattern
    assert F.inertia_of(L - tau * M + extra) == i + 1
    with pytest.raises(ZeroPivotError):
        F.inertia_of(L)  # singular: as the constructor
    np.testing.assert_array_equal(F.solve_numpy(B), before)
    with pytest.raises(NotPositiveDefiniteError, match="not numerically positive definite"):
        LDLFactor(L - tau * M, positive_definite=True)
    # a pivot at the rounding level: singular (L's null space at tau = 0), no inertia to read
    with pytest.raises(ZeroPivotError):
        LDLFactor(L)
    swap = scipy.sparse.csc_matrix(np.array([[0.0, 1.0], [1.0, 0.0]]))  # a zero first pivot
    with pytest.raises(ZeroPivotError):
        LDLFactor(swap)
    # at an eigenvalue (L's null space, tau = 0) SuperLU's last pivot is rounding of either
    # sign: no count (it gave one, 0 or 1 by chance)
    assert eigsh.count_below(L, M, 0.0) is None
    assert eigsh.count_below(L, M, tau) == i + 1
    # count_below falls back to SuperLU, which cannot count this one either: no count, not a
    # wrong one
    assert eigsh.count_below(swap, scipy.sparse.identity(2, format="csr"), 0.0) in (None, 1)


def test_block_failure_on_a_symmetric_mesh_falls_back_to_checked_arpack_or_dense(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    # the block solver out of budget on the icosphere (5-fold eigenvalues): ARPACK's result is
    # checked by inertia there too, and a dense solve replaces it where copies are missing
    monkeypatch.setattr(eigsh, "BLOCK_MAX_SOLVES", 12)
    verts, faces = _sphere(4)
    k = eigsh.ARPACK_MAX_KN // verts.shape[0] + 1  # the block solver's first
    assert eigsh.choose_method(verts.shape[0], k) == "block"
    pairs = tc.laplacian_eigs(verts, faces, k=k)
    assert pairs.info.method in ("arpack", "dense")
    assert any(note.startswith("block solver:") for note in pairs.info.notes)
    L = dense(tc.cotan_laplacian(verts, faces))
    M = dense(tc.mass_matrix(verts, faces))
    ref = scipy.linalg.eigh(L, M, eigvals_only=True, subset_by_index=(0, k - 1))
    np.testing.assert_allclose(pairs.evals.numpy(), ref, rtol=1e-9, atol=1e-9 * ref[-1])


def test_no_certain_spectrum_above_the_dense_limit_raises(monkeypatch: pytest.MonkeyPatch) -> None:
    # as above with the dense fallback out of reach: ARPACK's result, which the inertia check
    # refused (copies missing), was returned with a note; now the solve says it failed
    monkeypatch.setattr(eigsh, "BLOCK_MAX_SOLVES", 12)
    monkeypatch.setattr(eigsh, "DENSE_FALLBACK_LIMIT", 0)
    verts, faces = _sphere(4)
    k = eigsh.ARPACK_MAX_KN // verts.shape[0] + 1
    _arpack_missing_a_pair(monkeypatch)
    with pytest.raises(tc.linalg.NotConvergedError, match=r"too large for the dense fallback"):
        tc.laplacian_eigs(verts, faces, k=k)

    # an ARPACK that does not converge there: the same error, not scipy's ArpackNoConvergence
    def no_convergence(*args: object) -> tuple[np.ndarray, np.ndarray]:
        raise scipy.sparse.linalg.ArpackNoConvergence("no convergence", np.ones(0), np.ones(0))

    monkeypatch.setattr(eigsh, "arpack_eigsh", no_convergence)
    with pytest.raises(tc.linalg.NotConvergedError, match="arpack failed"):
        tc.laplacian_eigs(verts, faces, k=k)
    # and with the dense fallback in reach, the dense solve
    monkeypatch.setattr(eigsh, "DENSE_FALLBACK_LIMIT", 8000)
    pairs = tc.laplacian_eigs(verts, faces, k=k)
    assert pairs.info.method == "dense" and any("arpack failed" in n for n in pairs.info.notes)


def test_a_vertex_without_edges_but_with_a_diagonal_is_not_null() -> None:
    # the robust Laplacian gives an isolated vertex L_ii = 1: a component of L's graph whose
    # indicator L does not map to zero (it raised "nullspace: L @ nullspace is not zero")
    verts, faces = _sphere(3)
    L = scipy.sparse.csr_matrix(dense(tc.cotan_laplacian(verts, faces)))
    m = dense(tc.mass_matrix(verts, faces)).sum(1)
    L2 = scipy.sparse.block_diag([L, scipy.sparse.csr_matrix([[1.0]])], format="csr")
    M2 = scipy.sparse.diags(np.r_[m, m.mean()]).tocsr()
    ref = scipy.linalg.eigh(L2.toarray(), M2.toarray(), eigvals_only=True)
    for k in (8, 40):
        evals, _, _ = eigsh.generalized_eigsh(L2, M2, k)
        np.testing.assert_allclose(evals, ref[:k], rtol=1e-9, atol=1e-9 * ref[k - 1])
        assert evals[0] == 0.0 and evals[1] > 1.0


def test_block_solver_refuses_a_dependent_null_space() -> None:
    n = 60  # a path graph: one component, given three times
    main = np.r_[1.0, 2.0 * np.ones(n - 2), 1.0]
    L = scipy.sparse.diags([-np.ones(n - 1), main, -np.ones(n - 1)], [-1, 0, 1]).tocsr()
    M = scipy.sparse.identity(n, format="csr")
    with pytest.raises(ValueError, match="columns are linearly dependent"):
        _block_solve(L, M, 6, nullspace=np.ones((n, 3)))
