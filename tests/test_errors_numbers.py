"""Non-finite and out-of-type numbers in fields, times, widths and settings give a clear error,
never a NaN, an Inf or an exception from deep inside (the cases a review found)."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
import torch
from conftest import kuhn_mesh

import torchcotan as tc
from torchcotan.quality import dihedral_angles

NAN, INF = float("nan"), float("inf")


@pytest.fixture(scope="module")
def tris() -> tuple[torch.Tensor, torch.Tensor]:
    return kuhn_mesh(2, k=3)


@pytest.fixture(scope="module")
def ops_with_unused_vertex(tris: tuple[torch.Tensor, torch.Tensor]) -> tc.Operators:
    verts, faces = tris
    verts = torch.cat([verts, torch.tensor([[5.0, 5.0]], dtype=verts.dtype)])
    return tc.compute_operators(verts, faces, k=6).to(dtype=torch.float32)


def test_network_and_diffusion_reject_non_finite_features(
    ops_with_unused_vertex: tc.Operators,
) -> None:
    ops = ops_with_unused_vertex
    hks = tc.heat_kernel_signature(ops.evals, ops.evecs, 4, mass=ops.mass)
    assert float(hks[-1].abs().max()) == 0.0  # the unused vertex: its log is -inf
    net = tc.nn.DiffusionNet(4, 3, C_width=8, N_block=1)
    with pytest.raises(ValueError, match=r"x must be finite, got 4 NaN or Inf .*clamp_min"):
        net(hks.log(), ops)
    out = net(hks.clamp_min(1e-12).log(), ops)  # the README's recipe
    assert bool(torch.isfinite(out).all())
    diffusion = tc.nn.LearnedDiffusion(4)
    x = torch.ones(ops.num_verts, 4)
    x[0, 1] = NAN
    with pytest.raises(ValueError, match="x must be finite, got 1 NaN"):
        diffusion(x, ops)


@pytest.mark.parametrize("method", ["spectral", "implicit"])
@pytest.mark.parametrize("value", [NAN, INF, -1.0])
def test_diffusion_times_must_be_finite_and_non_negative(
    ops_with_unused_vertex: tc.Operators, method: str, value: float
) -> None:
    ops = ops_with_unused_vertex
    t = torch.tensor([0.1, value])
    with pytest.raises(ValueError, match="diffusion times t must be finite and >= 0"):
        tc.functional.diffuse(torch.ones(ops.num_verts, 2), t, ops, method)


def test_operators_convert_to_floating_dtypes_only(ops_with_unused_vertex: tc.Operators) -> None:
    for bad in (torch.int32, torch.bool, "float32"):
        with pytest.raises(TypeError, match=r"dtype must be a floating point torch\.dtype"):
            ops_with_unused_vertex.to(dtype=bad)  # type: ignore[arg-type]
    packed = tc.pack_operators([ops_with_unused_vertex])
    with pytest.raises(TypeError, match="dtype must be a floating point"):
        packed.to(dtype=torch.int64)
    assert tc.pack_operators(o for o in [ops_with_unused_vertex] * 2).num_meshes == 2
    # the dtype alone, positionally, as for tensors
    assert ops_with_unused_vertex.to(torch.float64).mass.dtype == torch.float64
    assert packed.to(torch.float64).evecs.dtype == torch.float64
    with pytest.raises(TypeError, match="sequence of Operators, got int"):
        tc.pack_operators(3)  # type: ignore[arg-type]
    # a device this build cannot allocate on, or no device at all: said, before any copy
    for bad_device in ("nowhere", 3.5):
        with pytest.raises(ValueError, match=r"device must be a torch\.device or a string"):
            ops_with_unused_vertex.to(bad_device)  # type: ignore[arg-type]
    if not torch.cuda.is_available():
        with pytest.raises(ValueError, match="device 'cuda' is not available here"):
            ops_with_unused_vertex.to("cuda")
        with pytest.raises(ValueError, match="device 'cuda' is not available here"):
            packed.to(device="cuda")
    assert ops_with_unused_vertex.to("cpu").mass.device.type == "cpu"
    with pytest.raises(ValueError, match="device 'meta' holds no values"):
        ops_with_unused_vertex.to("meta")  # torch's NotImplementedError from a copy before
    with pytest.raises(ValueError, match="verts are on the 'meta' device"):
        tc.cotan_laplacian(torch.empty(4, 3, device="meta"), torch.tensor([[0, 1, 2, 3]]))


def test_wave_kernel_bands_of_extreme_widths_have_their_limits(
    tris: tuple[torch.Tensor, torch.Tensor],
) -> None:
    """sigma = 1e-200 gave NaN (0 / 0 in the band), 1e200 an OverflowError (width ** 2): the
    limits are the nearest eigenvalue's phi^2 and the mean of phi^2 over the eigenvalues."""
    verts, faces = tris
    evals, evecs = tc.laplacian_eigs(verts, faces, 6)
    pos = evals > 0
    energies = torch.tensor([-1.0, 1.5, 2.2, 9.0], dtype=evals.dtype)
    nearest = (energies[None, :] - evals[pos].log()[:, None]).abs().argmin(0)
    phi2 = evecs[:, pos] ** 2
    for sigma in (1e-200, 1e-30):
        got = tc.wave_kernel_signature(evals, evecs, energies, sigma=sigma)
        torch.testing.assert_close(got, phi2[:, nearest])
    for sigma in (1e200, 1e30):
        got = tc.wave_kernel_signature(evals, evecs, energies, sigma=sigma)
        torch.testing.assert_close(got, phi2.mean(1, keepdim=True).expand(-1, 4))
    far = torch.tensor([1e200, -1e200], dtype=evals.dtype)  # default width 7e200
    got = tc.wave_kernel_signature(evals, evecs, far)
    torch.testing.assert_close(got, phi2.mean(1, keepdim=True).expand(-1, 2))
    narrow = tc.wave_kernel_signature(evals.float(), evecs.float(), energies, sigma=1e-200)
    torch.testing.assert_close(narrow, phi2[:, nearest].float())  # 1e-200 is 0 in float32


def test_eigen_gap_and_signature_numbers(tris: tuple[torch.Tensor, torch.Tensor]) -> None:
    verts, faces = tris
    for gap in (-1.0, NAN, INF):
        with pytest.raises(ValueError, match="degenerate_gap must be a finite number >= 0"):
            tc.laplacian_eigs(verts, faces, 4, degenerate_gap=gap)
    evals, evecs = tc.laplacian_eigs(verts, faces, 5)
    with pytest.raises(ValueError, match="sigma must be finite"):
        tc.wave_kernel_signature(evals, evecs, 4, sigma=NAN)
    with pytest.raises(TypeError, match="sigma must be a number, got str"):
        tc.wave_kernel_signature(evals, evecs, 4, sigma="1")  # type: ignore[arg-type]
    # numbers of every kind: numpy's, one-element tensors
    a = tc.wave_kernel_signature(evals, evecs, 4, sigma=0.5)
    for sigma in (np.float32(0.5), torch.tensor(0.5), torch.tensor([0.5])):
        torch.testing.assert_close(tc.wave_kernel_signature(evals, evecs, 4, sigma=sigma), a)  # type: ignore[arg-type]
    gap = tc.laplacian_eigs(verts, faces, 4, degenerate_gap=torch.tensor(1e-9)).evals
    torch.testing.assert_close(gap, tc.laplacian_eigs(verts, faces, 4).evals)
    energies = torch.tensor([NAN, 1.0], dtype=evals.dtype)
    with pytest.raises(ValueError, match="wave kernel energies must be finite"):
        tc.wave_kernel_signature(evals, evecs, energies)
    empty = torch.zeros(0, dtype=evals.dtype)
    assert tc.wave_kernel_signature(evals, evecs, empty).shape == (verts.shape[0], 0)
    assert tc.heat_kernel_signature(evals, evecs, empty).shape == (verts.shape[0], 0)
    bad = evals.clone()
    bad[2] = NAN
    for signature in (tc.heat_kernel_signature, tc.wave_kernel_signature):
        with pytest.raises(ValueError, match="evals must be finite, got 1 NaN"):
            signature(bad, evecs, 3)
    a = tc.heat_kernel_signature(evals, evecs, np.int64(3))
    torch.testing.assert_close(a, tc.heat_kernel_signature(evals, evecs, 3))


def test_smoothing_and_solves_check_fields_and_factors(
    tris: tuple[torch.Tensor, torch.Tensor],
) -> None:
    verts, faces = tris
    with pytest.raises(ValueError, match="taubin_mu must be finite"):
        tc.laplacian_smoothing(verts, faces, "taubin", taubin_mu=NAN)
    with pytest.raises(TypeError, match="taubin_mu must be a number, got str"):
        tc.laplacian_smoothing(verts, faces, "taubin", taubin_mu="a")  # type: ignore[arg-type]
    taubin = tc.laplacian_smoothing(verts, faces, "taubin", taubin_mu=-1)
    for mu in (np.int64(-1), torch.tensor(-1), torch.tensor(-1.0)):
        torch.testing.assert_close(
            tc.laplacian_smoothing(verts, faces, "taubin", taubin_mu=mu),  # type: ignore[arg-type]
            taubin,
        )
    step = tc.laplacian_smoothing(verts, faces, "explicit", step=np.float32(0.01))
    torch.testing.assert_close(step, tc.laplacian_smoothing(verts, faces, "explicit", step=0.01))
    X = torch.ones(verts.shape[0], 2, dtype=verts.dtype)
    X[3, 1] = INF
    with pytest.raises(ValueError, match="X must be finite, got 1 NaN or Inf"):
        tc.laplacian_smoothing(verts, faces, "explicit", X=X)
    with pytest.raises(ValueError, match="X must be finite"):
        tc.apply_laplacian(verts, faces, X)
    with pytest.raises(ValueError, match="B must be finite"):
        tc.solve_shifted(verts, faces, X, 0.1)
    with pytest.raises(TypeError, match="t must be a number, got str"):
        tc.solve_shifted(verts, faces, X, "a")  # type: ignore[arg-type]
    Y = tc.solve_shifted(verts, faces, torch.ones_like(X), np.float32(0.1))  # numpy numbers
    assert bool(torch.isfinite(Y).all())
    # a NaN time makes the matrix NaN: said so, not an IndexError from the pivot report
    mesh = tc.SimplexMesh(faces, verts.shape[0])
    values = mesh.shifted_values(verts, torch.tensor(1.0, dtype=verts.dtype), "lumped")
    with pytest.raises(ValueError, match="matrix's values must be finite"):
        tc.linalg.cholesky.CholeskyFactor.on_pattern(mesh.pattern, values * NAN)


def test_empty_meshes_are_said_or_solved() -> None:
    verts = torch.zeros(0, 3, dtype=torch.float64)
    faces = torch.zeros(0, 3, dtype=torch.int64)
    for method in ("explicit", "implicit", "taubin"):
        with pytest.raises(ValueError, match="needs at least one simplex"):
            tc.laplacian_smoothing(verts, faces, method)
    assert tc.solve_shifted(verts, faces, torch.zeros(0, 2, dtype=torch.float64), 1.0).shape == (
        0,
        2,
    )


def test_num_verts_takes_integers_of_every_kind() -> None:
    faces = torch.tensor([[0, 1, 2]])
    for count in (np.int64(4), torch.tensor(4), 4):
        assert tc.SimplexMesh(faces, num_verts=count).num_verts == 4  # type: ignore[arg-type]
    for bad in (4.0, "4", True, torch.tensor([4])):
        with pytest.raises(ValueError, match="num_verts must be a non-negative int"):
            tc.SimplexMesh(faces, num_verts=bad)  # type: ignore[arg-type]


def test_float32_operators_that_overflow_are_said(tris: tuple[torch.Tensor, torch.Tensor]) -> None:
    verts, faces = tris
    big = torch.cat([verts, torch.zeros(verts.shape[0], 1, dtype=verts.dtype)], 1) * 1e20
    with pytest.raises(ValueError, match=r"operators of this mesh overflow torch\.float32"):
        tc.compute_operators(big.float(), faces, k=4)
    tiny = big * 1e-40
    with pytest.raises(ValueError, match=r"overflow torch\.float32 .*rescale the mesh"):
        tc.compute_operators(tiny.float(), faces, k=4)
    tets, cells = kuhn_mesh(3, k=2)
    with pytest.raises(ValueError, match=r"operators of this mesh underflow torch\.float32"):
        tc.compute_operators((tets * 1e-15).float(), cells, k=4)  # masses of 1e-46
    ops = tc.compute_operators(big, faces, k=4)  # float64 holds them
    assert bool(torch.isfinite(ops.mass).all()) and bool(torch.isfinite(ops.evals).all())


def test_half_precision_laplacian_products(tris: tuple[torch.Tensor, torch.Tensor]) -> None:
    verts, faces = tris
    X = torch.linspace(0, 1, verts.shape[0], dtype=torch.float64)[:, None]
    want = tc.apply_laplacian(verts, faces, X)
    for dtype in (torch.float16, torch.bfloat16):
        got = tc.apply_laplacian(verts.to(dtype), faces, X.to(dtype))
        assert got.dtype == dtype
        torch.testing.assert_close(
            got.double(), want, rtol=0.05, atol=0.05 * float(want.abs().max())
        )


def test_dihedral_angles_check_verts_and_zero_degenerate_simplices() -> None:
    verts = torch.tensor([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [2, 0, 0]], dtype=torch.float64)
    faces = torch.tensor([[0, 1, 2], [0, 0, 1], [0, 1, 3]])  # proper, repeated vertex, collinear
    angles = dihedral_angles(verts, faces)
    assert bool(torch.isfinite(angles).all())
    # pairs (0, 1), (0, 2), (1, 2): the angles at vertices 2, 1 and 0
    want = torch.tensor([math.pi / 4, math.pi / 4, math.pi / 2], dtype=torch.float64)
    torch.testing.assert_close(angles[0], want)
    assert float(angles[1:].abs().max()) == 0.0
    # a thin triangle is not degenerate (relative volume 1e-11 >> 8 eps): its angles are
    # accurate (an inverse of its Gram matrix lost them: 0, 0, pi), pi at vertex 2
    thin = torch.tensor([[0.0, 0, 0], [1, 0, 0], [0.5, 1e-11, 0]], dtype=torch.float64)
    torch.testing.assert_close(
        dihedral_angles(thin, torch.tensor([[0, 1, 2]])),
        torch.tensor([[math.pi, 0.0, 0.0]], dtype=torch.float64),
        atol=1e-9,
        rtol=0,
    )
    with pytest.raises(ValueError, match="index out of range"):
        dihedral_angles(verts[:2], faces)
    with pytest.raises(TypeError, match=r"verts must be a torch\.Tensor, got ndarray"):
        dihedral_angles(verts.numpy(), faces)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="verts must be finite"):
        dihedral_angles(verts * NAN, faces)


def test_robust_laplacian_takes_a_face_of_one_vertex_without_warnings() -> None:
    verts, faces = kuhn_mesh(2, k=3)
    verts = torch.cat([verts, torch.zeros(verts.shape[0], 1, dtype=verts.dtype)], 1)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # numpy's 0 / 0 warning included
        L, M = tc.robust_laplacian(verts, torch.cat([faces, torch.tensor([[2, 2, 2]])]))
    assert bool(torch.isfinite(L.to_dense()).all()) and bool(torch.isfinite(M.to_dense()).all())


def test_finiteness_check_is_exact_where_the_sum_overflows_or_cancels() -> None:
    from torchcotan._checks import check_finite

    big = torch.full((10,), 3e38)  # finite, but its float32 sum overflows
    assert check_finite(big, "x") is big
    assert check_finite(torch.full((4,), 6e4, dtype=torch.float16), "x").shape == (4,)
    both = torch.tensor([1.0, INF, -INF])  # the sum is NaN, not Inf: still caught
    with pytest.raises(ValueError, match="x must be finite, got 2 NaN or Inf entries"):
        check_finite(both, "x")


def test_operators_that_disagree_in_shape_are_refused(
    tris: tuple[torch.Tensor, torch.Tensor],
) -> None:
    verts, faces = tris
    ops = tc.compute_operators(verts, faces, k=6)
    state = ops.state()
    cut = dict(state, evecs=state["evecs"][:, :3])
    with pytest.raises(ValueError, match=r"Operators\.evecs must have shape \(16, 6\)"):
        tc.Operators.from_state(cut)
    short = dict(state, mass=state["mass"][:-1])
    with pytest.raises(ValueError, match=r"Operators\.mass must have shape \(16,\)"):
        tc.Operators.from_state(short)
    with pytest.raises(ValueError, match=r"state lacks \['edges'\]"):
        tc.Operators.from_state({k: v for k, v in state.items() if k != "edges"})
    mixed = dict(state, evals=state["evals"].float())
    with pytest.raises(ValueError, match="share one dtype and device"):
        tc.Operators.from_state(mixed)
    grads = dict(state, grad_values=state["grad_values"][:, :-1])
    with pytest.raises(ValueError, match=r"Operators\.grad_values must have shape \(2, "):
        tc.Operators.from_state(grads)
    with pytest.raises(TypeError, match=r"Operators\.mass must be a floating point tensor"):
        tc.Operators(state["mass"].long(), ops.L_values, ops.pattern, ops.evals, ops.evecs)
    again = tc.Operators.from_state(state)  # the untouched state still round-trips
    assert torch.equal(again.evecs, ops.evecs)


def test_states_whose_pattern_or_values_are_damaged_are_refused(
    tris: tuple[torch.Tensor, torch.Tensor],
) -> None:
    """Before, a wrong num_verts wrote out of bounds in the numba layout (a segfault), reversed
    or repeated edges gave an unsymmetric L, NaN masses and out-of-range simplices were kept."""
    verts, faces = tris
    state = tc.compute_operators(verts, faces, k=4).state()
    edges = state["edges"]
    assert isinstance(edges, torch.Tensor)
    cases = [
        ({"num_verts": 10}, ValueError, r"pairs 0 <= lo < hi < num_verts = 10"),
        ({"num_verts": -1}, ValueError, r"num_verts'\] must be a non-negative int"),
        ({"num_verts": 16.0}, ValueError, r"num_verts'\] must be a non-negative int"),
        ({"edges": edges.flip(1)}, ValueError, r"lo >= hi"),
        ({"edges": edges - edges.max()}, ValueError, r"values in \[-"),
        ({"edges": torch.cat([edges, edges[:1]])}, ValueError, r"sorted and unique"),
        ({"edges": edges.flip(0)}, ValueError, r"sorted and unique"),
        ({"edges": edges[:, 0]}, ValueError, r"shape \(E, 2\)"),
        ({"edges": edges.double()}, TypeError, r"integer tensor \(E, 2\), got torch.float64"),
        (
            {"mass": torch.full_like(state["mass"], float("nan"))},
            ValueError,
            r"mass'\] must be finite",
        ),  # type: ignore[arg-type]
        ({"mass": -state["mass"]}, ValueError, r"mass'\] must be non-negative"),  # type: ignore[operator]
        ({"simplices": faces + 100}, ValueError, r"simplices must index the 16 vertices"),
    ]
    for change, kind, message in cases:
        with pytest.raises(kind, match=message):
            tc.Operators.from_state({**state, **change})


def test_layers_refuse_a_string_for_ops(tris: tuple[torch.Tensor, torch.Tensor]) -> None:
    with pytest.raises(TypeError, match="takes Operators, got str"):
        tc.nn.LearnedDiffusion(3)(torch.zeros(16, 3), "ops")  # type: ignore[arg-type]


def test_numpy_integers_and_reals_are_taken(tris: tuple[torch.Tensor, torch.Tensor]) -> None:
    verts, faces = tris
    net = tc.nn.DiffusionNet(np.int64(4), 3, C_width=np.int32(8), N_block=np.int64(1))
    assert type(net.C_in) is int and net.first_lin.out_features == 8
    assert tc.nn.LearnedDiffusion(np.int64(3)).channels == 3
    assert tc.nn.SpatialGradientFeatures(np.int64(3)).channels == 3
    ops = tc.compute_operators(verts, faces, k=6)
    assert tc.functional.default_times(ops.evals, np.int64(3)).shape == (3,)
    from torchcotan.cleaning import remove_small_simplices
    from torchcotan.features import mesh_features

    a = mesh_features(verts, faces, k=np.int64(4), hks=np.int32(2), wks=2)
    b = mesh_features(verts, faces, k=4, hks=2, wks=2)
    assert a.keys() == b.keys() and all(np.array_equal(a[key], b[key]) for key in a)
    from torchcotan.features import mesh_operators

    assert mesh_operators(verts, faces, torch.tensor(4)).k == 4  # an integer 0-d tensor
    kept = remove_small_simplices(verts, faces, np.float32(0.1))
    same = remove_small_simplices(verts, faces, 0.1)
    assert all(torch.equal(x, y) for x, y in zip(kept, same, strict=True))


@pytest.mark.parametrize(
    ("kwargs", "error", "message"),
    [
        ({"mlp_hidden_dims": 8}, ValueError, "mlp_hidden_dims must be a sequence of positive ints"),
        ({"mlp_hidden_dims": [8, 0]}, ValueError, "got \\[8, 0\\]"),
        ({"last_activation": 3}, TypeError, "last_activation must be None or a callable"),
    ],
)
def test_diffusion_net_settings_are_checked_when_built(
    kwargs: dict, error: type[Exception], message: str
) -> None:
    with pytest.raises(error, match=message):
        tc.nn.DiffusionNet(4, 3, **kwargs)
