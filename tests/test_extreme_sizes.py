"""Meshes too small or too large for their dtype are refused with a message, never answered with
zero masses, zero weights or Inf volumes; meshes inside the range scale exactly."""

from __future__ import annotations

from collections.abc import Callable

import pytest
import torch
from conftest import kuhn_mesh

import torchcotan as tc

Call = Callable[[torch.Tensor, torch.Tensor], object]

CALLS: dict[str, Call] = {
    "simplex_volumes": tc.simplex_volumes,
    "mass_matrix": tc.mass_matrix,
    "cotan_weights": tc.cotan_weights,
    "cotan_laplacian": tc.cotan_laplacian,
    "compute_operators": lambda v, s: tc.compute_operators(v, s, k=3, gradients=False),
}


VOLUMES = ("simplex_volumes", "mass_matrix", "compute_operators")


@pytest.mark.parametrize(
    ("n", "dtype", "scale"),
    [
        (2, torch.float32, 1e-20),  # areas of 1e-41 and less: float32 subnormals
        (2, torch.float32, 1e-25),  # areas of 1e-51: zero in float32
        (3, torch.float32, 1e-14),  # volumes of 1e-43
        (2, torch.float16, 1e-3),  # float16 areas of 1e-7, below its smallest normal 6e-5
    ],
)
def test_volumes_too_small_for_their_dtype_are_refused_weights_are_not(
    n: int, dtype: torch.dtype, scale: float
) -> None:
    """Masses and volumes that all underflow were zeros; the weights, computed in float64 and
    scaling as s^(n - 2), are kept (a float32 surface spanning 1e-30 has exact weights)."""
    verts, simplices = kuhn_mesh(n, k=3, jitter=0.1)
    small = (verts * scale).to(dtype)
    # compute_operators computes in float64 and says so when it rounds to the dtype
    refused = r"largest simplex volume .* smallest normal number|operators of this mesh \w+flow"
    for name in VOLUMES:
        with pytest.raises(ValueError, match=refused):
            CALLS[name](small, simplices)
    _, want = tc.cotan_weights(verts, simplices)
    _, got = tc.cotan_weights(small, simplices)
    rtol = 1e-2 if dtype == torch.float16 else 1e-5
    torch.testing.assert_close(
        got.double() / scale ** (n - 2), want, rtol=rtol, atol=rtol * float(want.abs().max())
    )
    assert tc.cotan_laplacian(small, simplices).dtype == dtype


def test_a_batch_element_too_small_for_its_dtype_is_refused_by_its_index() -> None:
    """The check took the largest volume of the whole batch: a mesh of 1e-41 areas passed
    beside a normal one (its masses subnormal)."""
    verts, faces = kuhn_mesh(2, k=3, jitter=0.1)
    batch = torch.stack([verts, verts * 1e-20]).float()
    for name in ("simplex_volumes", "mass_matrix"):
        with pytest.raises(ValueError, match=r"batch element 1\) is .* smallest normal number"):
            CALLS[name](batch, faces)
    ok = torch.stack([verts, verts * 2]).float()
    torch.testing.assert_close(
        tc.simplex_volumes(ok, faces)[1], 4 * tc.simplex_volumes(verts.float(), faces)
    )


@pytest.mark.parametrize("name", list(CALLS))
@pytest.mark.parametrize(("n", "scale"), [(2, 1e-160), (3, 1e-110), (1, 1e-160)])
def test_meshes_too_small_for_float64_are_refused(name: str, n: int, scale: float) -> None:
    """float64 areas of 1e-320 (subnormal) gave NaN weights; curves' lengths of 1e-160 fit but
    their squares do not."""
    verts, simplices = kuhn_mesh(n, k=3, jitter=0.1)
    with pytest.raises(ValueError, match=r"verts span .* underflow the float64 .* scale the"):
        CALLS[name](verts * scale, simplices)


def test_degenerate_meshes_of_any_size_are_not_refused() -> None:
    verts, faces = kuhn_mesh(2, k=3)
    flat = torch.cat([verts[:, :1], torch.zeros_like(verts)], 1).float() * 1e-3  # collinear
    assert float(tc.simplex_volumes(flat, faces).abs().max()) == 0.0
    assert float(tc.mass_matrix(flat, faces).values().abs().max()) == 0.0


@pytest.mark.parametrize("name", ["simplex_volumes", "mass_matrix", "cotan_laplacian"])
def test_meshes_too_large_for_float64_are_refused(name: str) -> None:
    verts, tets = kuhn_mesh(3, k=2, jitter=0.1)  # volumes of 1e330: they were zero (degenerate)
    with pytest.raises(ValueError, match=r"verts span .* overflow the float64"):
        CALLS[name](verts * 1e110, tets)


def test_volumes_that_pass_float32s_range_are_refused() -> None:
    verts, faces = kuhn_mesh(2, k=3, jitter=0.1)
    big = (verts * 1e20).float()  # areas of 5e38: Inf in float32, finite in float64
    for name in ("simplex_volumes", "mass_matrix"):
        with pytest.raises(ValueError, match=r"volumes past torch.float32's largest number"):
            CALLS[name](big, faces)
    with pytest.raises(ValueError, match=r"operators of this mesh overflow torch.float32"):
        CALLS["compute_operators"](big, faces)  # computed in float64, refused when rounded
    assert bool(torch.isfinite(tc.simplex_volumes(big.double(), faces)).all())


@pytest.mark.parametrize(
    ("n", "dtype", "scale"),
    [
        (2, torch.float32, 1e-15),
        (2, torch.float32, 1e15),
        (3, torch.float32, 1e-10),
        (2, torch.float64, 1e-145),
        (2, torch.float64, 1e145),
        (3, torch.float64, 1e-95),
        (3, torch.float64, 1e95),
        (1, torch.float64, 1e-145),
    ],
)
def test_meshes_inside_the_range_scale_exactly(n: int, dtype: torch.dtype, scale: float) -> None:
    verts, simplices = kuhn_mesh(n, k=3, jitter=0.1)
    if n == 1:
        verts = torch.cat([verts, verts.square()], 1)  # a curve in the plane
    rtol = 1e-5 if dtype == torch.float32 else 1e-12
    vol = tc.simplex_volumes(verts, simplices)
    mass = tc.mass_matrix(verts, simplices).values()
    _, w = tc.cotan_weights(verts, simplices)
    got_vol = tc.simplex_volumes((verts * scale).to(dtype), simplices).double()
    got_mass = tc.mass_matrix((verts * scale).to(dtype), simplices).values().double()
    _, got_w = tc.cotan_weights((verts * scale).to(dtype), simplices)
    # volumes scale as s^n and cotan weights as s^(n - 2) (the dtype's rounding of verts aside)
    torch.testing.assert_close(got_vol / scale**n, vol, rtol=rtol, atol=0)
    torch.testing.assert_close(got_mass / scale**n, mass, rtol=rtol, atol=0)
    # some weights of the Kuhn cubes are zero up to rounding: compared at the largest's scale
    scaled_w = got_w.double() / scale ** (n - 2)
    torch.testing.assert_close(scaled_w, w, rtol=rtol, atol=rtol * float(w.abs().max()))


def test_squared_lengths_out_of_range_are_refused() -> None:
    verts, tets = kuhn_mesh(3, k=2, jitter=0.1)
    mesh = tc.SimplexMesh(tets)
    sq = mesh.squared_edge_lengths(verts)
    for bad, what in ((sq * 1e-210, "underflow the float64"), (sq * 1e210, "overflow the float64")):
        with pytest.raises(ValueError, match=rf"longest edge of sq_lengths .* {what}"):
            mesh.simplex_volumes_intrinsic(bad)
        with pytest.raises(ValueError, match=rf"longest edge of sq_lengths .* {what}"):
            tc.cotan_laplacian_intrinsic(bad, tets)
    vol = mesh.simplex_volumes_intrinsic(sq * 1e-180)  # inside: volumes of 1e-270
    torch.testing.assert_close(vol / 1e-270, mesh.simplex_volumes(verts), rtol=1e-12, atol=0)
    with pytest.raises(ValueError, match=r"non-negative .* got values down to -2"):
        mesh.simplex_volumes_intrinsic(sq - 3.0)


@pytest.mark.parametrize(("n", "scale"), [(2, 1e15), (3, 1e12), (2, 1e-12)])
def test_implicit_smoothing_of_float32_meshes_far_from_unit_size(n: int, scale: float) -> None:
    """(M + t L) x_new = M x: M x overflowed float32 at 1e15 (masses 1e30 times coordinates
    1e15: "B must be finite") though x_new is representable."""
    verts, simplices = kuhn_mesh(n, k=3, jitter=0.1)
    want = tc.laplacian_smoothing(verts, simplices, method="implicit", iterations=2)
    got = tc.laplacian_smoothing(
        (verts * scale).float(), simplices, method="implicit", iterations=2
    )
    torch.testing.assert_close(got.double() / scale, want, rtol=0, atol=1e-5)


def test_an_empty_batch_gives_empty_results(backend: str) -> None:
    """(0, V, m) positions: every batched call returns its empty result (two raised from deep
    inside: the Voronoi mass's reshape and the Laplacian product's stack)."""
    verts, tris = kuhn_mesh(2, k=2)
    V = verts.shape[0]
    none = verts[None][:0].clone().requires_grad_(True)
    for kind in ("lumped", "full", "voronoi"):
        assert tc.mass_matrix(none, tris, kind).shape == (0, V, V)
    assert tc.cotan_laplacian(none, tris).shape == (0, V, V)
    assert tc.simplex_volumes(none, tris).shape == (0, tris.shape[0])
    for X in (torch.ones(V, 2, dtype=verts.dtype), torch.ones(0, V, 2, dtype=verts.dtype)):
        X.requires_grad_(True)
        Y = tc.apply_laplacian(none, tris, X)
        assert Y.shape == (0, V, 2) and Y.dtype == verts.dtype
        Y.sum().backward()
        assert X.grad is not None and X.grad.shape == X.shape and not bool(X.grad.any())
    sq = tc.squared_edge_lengths(none, tris)
    assert tc.cotan_weights_intrinsic(sq, tris)[1].shape == (0, 16)
    assert tc.cotan_laplacian_intrinsic(sq, tris).shape == (0, V, V)
    with pytest.raises(ValueError, match="batch size 0 but verts has batch size 2"):
        tc.apply_laplacian(verts.expand(2, V, 2), tris, torch.ones(0, V, 2, dtype=verts.dtype))
