"""Half precision and extreme units: pooling and diffusion in float16 / bfloat16 (autocast) on
meshes whose masses leave float16's range, narrowing ``Operators.to``, and the scale-invariant
heat kernel signature where every decay underflows; float32 implicit solves at long times
(assembled in float64)."""

from __future__ import annotations

import pytest
import torch
from conftest import load

import torchcotan as tc


def _spot_ops(scale: float, k: int = 16) -> tc.Operators:
    verts, faces = load("spot.obj")
    return tc.compute_operators(verts * scale, faces, k=k).to(torch.float32)


def test_mean_pooling_in_float16_of_a_mesh_in_millimetres() -> None:
    ops = _spot_ops(200.0)  # total area 2.3e5: beyond float16's largest number
    assert float(ops.mass.sum()) > torch.finfo(torch.float16).max
    V = ops.num_verts
    one = tc.nn.global_pool(torch.ones(V, 3, dtype=torch.float16), ops)
    assert one.dtype == torch.float16
    torch.testing.assert_close(one, torch.ones(3, dtype=torch.float16))
    both = tc.nn.global_pool(torch.ones(2 * V, 3, dtype=torch.float16), [ops, ops], "mean+max")
    torch.testing.assert_close(both, torch.ones(2, 6, dtype=torch.float16))
    g = torch.Generator().manual_seed(0)
    x = torch.randn(V, 4, generator=g)
    net = tc.nn.DiffusionNet(4, 3, C_width=8, N_block=1, outputs_at="global_mean").eval()
    ref = net(x, ops)
    with torch.autocast("cpu", dtype=torch.float16):
        half = net(x, ops)
    assert half.dtype == torch.float16
    ref = ref.detach()
    torch.testing.assert_close(
        half.float().detach(), ref, rtol=0.02, atol=0.02 * float(ref.abs().max())
    )


@pytest.mark.parametrize("dtype", [torch.float16, torch.bfloat16])
def test_diffusion_of_half_precision_features_on_a_small_mesh(dtype: torch.dtype) -> None:
    scale = 0.01  # a 2 cm object in metres: masses and times below float16's normal numbers
    ops = _spot_ops(scale)
    g = torch.Generator().manual_seed(1)
    x = torch.randn(ops.num_verts, 2, generator=g)
    layer = tc.nn.LearnedDiffusion(2, init_time=1e-2 * scale**2)
    ref = layer(x, ops).detach()
    with torch.autocast("cpu", dtype=dtype):
        out = layer(x.to(dtype), ops).detach()
    assert out.dtype == dtype
    # the rounding of x and of the result to the half dtype, nothing more
    tol = 4 * torch.finfo(dtype).eps * float(ref.abs().max())
    torch.testing.assert_close(out.float(), ref, rtol=0, atol=tol)
    with torch.autocast("cpu", dtype=dtype):  # float32 features in an autocast region too
        out32 = layer(x, ops).detach()
    assert out32.dtype == torch.float32
    torch.testing.assert_close(out32, ref, rtol=0, atol=1e-5 * float(ref.abs().max()))
    implicit = tc.nn.LearnedDiffusion(2, init_time=1e-2 * scale**2, method="implicit")
    ref = implicit(x, ops).detach()
    out = implicit(x.to(dtype), ops).detach()
    torch.testing.assert_close(out.float(), ref, rtol=0, atol=tol)


def test_narrowing_operators_that_do_not_fit() -> None:
    verts, faces = load("spot.obj")
    small = tc.compute_operators(verts * 0.01, faces, k=8)
    with pytest.raises(ValueError, match=r"do not fit torch.float16: .* masses down to"):
        small.to(torch.float16)
    with pytest.raises(ValueError, match=r"do not fit torch.float16: values up to"):
        tc.compute_operators(verts * 1e5, faces, k=8).to(dtype=torch.float16)
    with pytest.raises(ValueError, match=r"do not fit torch\.float32"):
        tc.compute_operators(verts * 1e-25, faces, k=8).to(torch.float32)
    packed = tc.pack_operators([small, small])
    with pytest.raises(ValueError, match=r"do not fit torch\.float16"):
        packed.to(torch.float16)
    # a mesh of unit size fits (masses among float16's subnormals keep fewer digits)
    unit = tc.compute_operators(verts, faces, k=8).to(torch.float16)
    assert unit.mass.dtype == torch.float16 and bool((unit.mass > 0).all())
    assert small.to(torch.float32).mass.dtype == torch.float32  # float32 holds it


def test_scale_invariant_hks_where_every_decay_underflows() -> None:
    verts, faces = load("spot.obj")
    ops = tc.compute_operators(verts, faces, k=12)
    evals, evecs, mass = ops.evals[1:], ops.evecs[:, 1:], ops.mass  # the constant mode left out
    assert float(evals[1] - evals[0]) > 1e-3 * float(evals[0])  # a simple first eigenvalue
    # at long times the normalised HKS tends to total mass * phi_1^2, even where every
    # exp(-lambda t) is below the dtype's range
    long = torch.tensor([1e5], dtype=evals.dtype)
    hks = tc.heat_kernel_signature(evals, evecs, long, mass=mass)
    torch.testing.assert_close(hks[:, 0], mass.sum() * evecs[:, 0] ** 2)
    f32 = ops.to(torch.float32)
    hks32 = tc.heat_kernel_signature(f32.evals[1:], f32.evecs[:, 1:], long.float(), mass=f32.mass)
    assert bool(torch.isfinite(hks32).all())
    # the normalised signature does not change when every eigenvalue moves by one constant
    times = torch.tensor([1e-3, 1e-2, 0.1], dtype=evals.dtype)
    a = tc.heat_kernel_signature(evals, evecs, times, mass=mass)
    b = tc.heat_kernel_signature(evals + 5.0, evecs, times, mass=mass)
    torch.testing.assert_close(a, b)


def test_hks_refuses_negative_eigenvalues_and_bad_masses() -> None:
    ops = _spot_ops(1.0, k=6)
    with pytest.raises(ValueError, match="evals must be >= 0"):
        tc.heat_kernel_signature(-ops.evals, ops.evecs, torch.tensor([100.0]))
    with pytest.raises(ValueError, match="mass must be finite with a positive total"):
        tc.heat_kernel_signature(ops.evals, ops.evecs, 4, mass=ops.mass * float("nan"))
    with pytest.raises(TypeError, match=r"mass must be a torch\.Tensor of shape"):
        tc.heat_kernel_signature(ops.evals, ops.evecs, 4, mass=ops.mass.numpy())
    # the null eigenvalue a solver returns a hair below zero is taken
    evals = ops.evals.clone()
    evals[0] = -1e-9
    assert bool(torch.isfinite(tc.heat_kernel_signature(evals, ops.evecs, 4, mass=ops.mass)).all())


def _sphere(subdivisions: int) -> tuple[torch.Tensor, torch.Tensor]:
    import trimesh

    m = trimesh.creation.icosphere(subdivisions)
    return torch.tensor(m.vertices), torch.tensor(m.faces)


@pytest.mark.parametrize("t", [1e2, 1e4])
def test_float32_implicit_diffusion_at_long_times_matches_float64(t: float) -> None:
    # float32 values of L leave row sums of eps |L_ii|; t L lifts them past M unless the
    # system is assembled in float64 with rows that sum to zero (relative errors of 7 before)
    verts, faces = _sphere(4)
    ops = tc.compute_operators(verts, faces, k=8, gradients=False)
    x = torch.randn(
        verts.shape[0], 3, dtype=torch.float64, generator=torch.Generator().manual_seed(0)
    )
    times = torch.full((3,), t)
    ref = tc.functional.implicit_diffusion(x, times.double(), ops)
    low = tc.functional.implicit_diffusion(x.float(), times, ops.to(torch.float32))
    assert low.dtype == torch.float32
    assert float((low.double() - ref).abs().max() / ref.abs().max()) < 1e-6


def test_float32_shifted_solve_and_implicit_smoothing_with_big_steps() -> None:
    verts, faces = _sphere(4)
    mesh = tc.SimplexMesh(faces, verts.shape[0])
    ref = mesh.solve_shifted(verts, verts, 1e4)
    low = mesh.solve_shifted(verts.float(), verts.float(), 1e4)
    assert low.dtype == torch.float32
    assert mesh.shifted_values(verts.float(), 1e4).dtype == torch.float64  # the system's
    assert float((low.double() - ref).abs().max() / ref.abs().max()) < 1e-6
    ref = tc.laplacian_smoothing(verts, faces, "implicit", step=1e3)
    low = tc.laplacian_smoothing(verts.float(), faces, "implicit", step=1e3)
    assert low.dtype == torch.float32
    assert float((low.double() - ref).abs().max() / ref.abs().max()) < 1e-6


def test_float32_gradients_of_long_implicit_times_match_float64() -> None:
    # the time's gradient multiplies by L Y, which for a smooth Y is all cancellation: from
    # float32 values of L (or of Y) it was off by 48% at t = 100, 5e-4 at t = 1e4
    verts, faces = _sphere(3)
    ops = tc.compute_operators(verts, faces, k=8, gradients=False)
    gen = torch.Generator().manual_seed(1)
    x = torch.randn(verts.shape[0], 3, dtype=torch.float64, generator=gen)
    weight = torch.randn(verts.shape[0], 3, dtype=torch.float64, generator=gen)  # not (y^2)
    B = torch.randn(verts.shape[0], 2, dtype=torch.float64, generator=gen)
    for t in (1e2, 1e4):
        grads = {}
        for dtype in (torch.float64, torch.float32):
            layer = tc.nn.LearnedDiffusion(3, method="implicit", init_time=t).to(dtype)
            xx = x.clone().to(dtype).requires_grad_()
            (layer(xx, ops.to(dtype)) * weight.to(dtype)).sum().backward()
            grads[dtype] = [p.grad.double() for p in layer.parameters()] + [xx.grad.double()]
            step = torch.tensor(t, dtype=dtype, requires_grad=True)
            out = tc.laplacian_smoothing(verts.to(dtype), faces, "implicit", step=step)
            (out * verts.to(dtype)).sum().backward()
            shift = torch.tensor(t, dtype=dtype, requires_grad=True)
            (
                tc.solve_shifted(verts.to(dtype), faces, B.to(dtype), shift) * B.to(dtype)
            ).sum().backward()
            grads[dtype] += [step.grad.double(), shift.grad.double()]
        for want, got in zip(grads[torch.float64], grads[torch.float32], strict=True):
            assert float((got - want).abs().max()) <= 3e-6 * float(want.abs().max()), t


def test_rows_that_do_not_sum_to_zero_are_kept_in_implicit_systems() -> None:
    """Only row sums at L's rounding level are set to zero: the robust Laplacian gives a vertex
    without edges L_ii = 1 (and a tiny mass), so that implicit diffusion, as spectral, lets its
    value decay instead of keeping it."""
    verts, faces = _sphere(2)
    verts = torch.cat([verts, torch.tensor([[5.0, 5.0, 5.0]], dtype=verts.dtype)])  # isolated
    ops = tc.compute_operators(verts, faces, k=8, gradients=False, robust=True)
    x = torch.ones(verts.shape[0], 1, dtype=torch.float64)
    for dtype in (torch.float64, torch.float32):
        y = tc.functional.implicit_diffusion(
            x.to(dtype), torch.tensor([1.0], dtype=dtype), ops.to(dtype)
        )
        assert float(y[-1, 0]) < 1e-3  # (M_ii + t) y = M_ii x with M_ii ~ 1e-6
        torch.testing.assert_close(y[:-1], torch.ones_like(y[:-1]))  # constants stay
    pattern = ops.pattern
    wide = pattern.wide_laplacian(ops.L_values.float())
    assert float(pattern.diagonal(wide)[-1]) == 1.0
    rows = torch.zeros(verts.shape[0], dtype=torch.float64).index_add(0, pattern.indices[0], wide)
    assert float(rows[:-1].abs().max()) <= 1e-14 * float(wide.abs().max())  # rounding: zeros
