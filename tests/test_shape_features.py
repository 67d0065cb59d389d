"""The segmentation example's local shape features: invariance, their definition on shapes whose
principal axes are known, the subsampled path, errors, and models saved without them."""

from __future__ import annotations

import pytest
import torch
from conftest import load

import torchcotan as tc
from torchcotan.cleaning import normalize_volume
from torchcotan.examples.segment import SegConfig, load_model
from torchcotan.examples.segment.model import PartSegmenter
from torchcotan.examples.segment.shape import local_shape_features
from torchcotan.examples.segment.training import FORMAT


def _spot() -> tuple[torch.Tensor, torch.Tensor]:
    verts, faces = load("spot.obj")
    verts, _, _ = normalize_volume(verts, faces)
    return verts, tc.compute_operators(verts, faces, k=4, gradients=False).mass


@pytest.mark.parametrize("max_points", [4096, 700])
def test_invariant_to_rigid_motions_and_reflections(max_points: int) -> None:
    verts, mass = _spot()
    x = local_shape_features(verts, mass, max_points=max_points)
    assert x.shape == (verts.shape[0], 16) and bool(torch.isfinite(x).all())
    g = torch.Generator().manual_seed(1)
    Q, _ = torch.linalg.qr(torch.randn(3, 3, dtype=torch.float64, generator=g))
    Q[:, 0] *= -1.0 if torch.det(Q) > 0 else 1.0  # a reflection too
    moved = verts @ Q.T + torch.tensor([3.0, -2.0, 5.0], dtype=torch.float64)
    torch.testing.assert_close(local_shape_features(moved, mass, max_points=max_points), x)
    torch.testing.assert_close(local_shape_features(verts, mass, max_points=max_points), x)
    # the ratios are a partition of one, radius by radius, but for vertices alone within r
    ratios = x.reshape(-1, 4, 4)[:, :, :3]
    alone = x.reshape(-1, 4, 4)[:, :, 3] == torch.log(torch.tensor(1e-6, dtype=x.dtype))
    assert int(alone.sum()) < x.shape[0] // 50
    assert bool((ratios[alone] == 0).all())
    total = ratios.sum(-1)[~alone]
    torch.testing.assert_close(total, torch.ones_like(total))
    assert bool((ratios >= -1e-12).all())


def test_a_plane_and_a_line_have_the_known_principal_axes() -> None:
    side = torch.linspace(0.0, 1.0, 71, dtype=torch.float64)
    grid = torch.stack(torch.meshgrid(side, side, indexing="ij"), -1).reshape(-1, 2)
    plane = torch.cat([grid, torch.zeros(grid.shape[0], 1, dtype=grid.dtype)], 1)
    mass = torch.full((plane.shape[0],), 1.0 / plane.shape[0], dtype=torch.float64)
    # a radius at no lattice distance: the discrete discs keep the square's symmetry
    x = local_shape_features(plane, mass, radii=(0.101,), max_points=plane.shape[0])
    inner = ((grid - 0.5).abs() < 0.35).all(1)  # whole discs: isotropic in the plane
    linear, planar, spread, extent = x[inner].T
    assert float(linear.abs().max()) < 1e-9 and float(spread.abs().max()) < 1e-12
    assert float(planar.min()) > 1 - 1e-9
    # a uniform disc of radius r has l_1 = r^2 / 4 (a lattice disc slightly less)
    torch.testing.assert_close(
        extent, torch.full_like(extent, torch.log(torch.tensor(0.25)).item()), atol=0.1, rtol=0
    )
    t = torch.linspace(0.0, 1.0, 201, dtype=torch.float64)
    line = torch.stack([t, 2.0 * t, -t], 1) / 6**0.5  # unit length, off the axes
    mass = torch.full((t.shape[0],), 1.0 / t.shape[0], dtype=torch.float64)
    y = local_shape_features(line, mass, radii=(0.1,))
    torch.testing.assert_close(y[:, 0], torch.ones_like(y[:, 0]), atol=1e-9, rtol=0)


def test_errors_and_the_vertex_itself() -> None:
    verts, mass = _spot()
    with pytest.raises(ValueError, match=r"mass must have shape \(\d+,\), got \(3,\)"):
        local_shape_features(verts, mass[:3])
    # a lone vertex (nothing within the radius) still gets finite features
    far = torch.cat([verts, torch.tensor([[50.0, 0.0, 0.0]], dtype=verts.dtype)])
    x = local_shape_features(far, torch.cat([mass, mass[:1]]))
    assert bool(torch.isfinite(x).all())


def test_models_saved_before_the_option_load_without_shape_features() -> None:
    parts = {"capsule": 2}
    net = PartSegmenter(6, parts, width=4, blocks=1, dropout=0.0)
    config = {"k": 8, "hks": 4, "wks": 0, "width": 4, "blocks": 1, "dropout": 0.0}  # no "shape"
    ckpt = {
        "format": FORMAT,
        "config": config,
        "parts": {"capsule": ["cap", "body"]},
        "in_features": 6,
        "state_dict": net.state_dict(),
        "feature_mean": torch.zeros(6),
        "feature_std": torch.ones(6),
        "train_digests": {},
    }
    _, _, loaded = load_model(ckpt)
    assert loaded.shape is False and loaded.robust is False
    assert SegConfig().shape is True
