"""Pictures: the whole model in view, robust colour limits, Weyl's law with its boundary term."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
import trimesh
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from mpl_toolkits.mplot3d import proj3d

from torchcotan.meshes import kuhn_grid
from torchcotan.render import (
    boundary_measure,
    colour_limits,
    field_values,
    plot_field,
    plot_spectrum,
    render_figure,
    weyl_eigenvalues,
)


def _sphere(
    scale: tuple[float, float, float] = (1.0, 1.0, 1.0), subdivisions: int = 3
) -> tuple[torch.Tensor, torch.Tensor]:
    s = trimesh.creation.icosphere(subdivisions=subdivisions)
    verts = torch.tensor(s.vertices * np.array(scale), dtype=torch.float64)
    return verts, torch.tensor(s.faces, dtype=torch.int64)


def _projected_outside(fig: Figure, verts: np.ndarray, up: str) -> np.ndarray:
    """Which vertices fall outside the 3D axes' box in the drawn picture."""
    FigureCanvasAgg(fig).draw()
    ax = fig.axes[0]
    a = "xyz".index(up)  # the drawing puts coordinate `up` on matplotlib's vertical (z) axis
    w = verts[:, [(a + 1) % 3, (a + 2) % 3, a]]
    xs, ys, _ = proj3d.proj_transform(w[:, 0], w[:, 1], w[:, 2], ax.get_proj())
    d = ax.transData.transform(np.column_stack([xs, ys]))
    bb = ax.bbox
    return (d[:, 0] < bb.x0) | (d[:, 0] > bb.x1) | (d[:, 1] < bb.y0) | (d[:, 1] > bb.y1)


@pytest.mark.parametrize(
    "scale", [(5.0, 1.0, 1.0), (1.0, 5.0, 1.0), (1.0, 1.0, 5.0), (1.0, 8.0, 1.0), (1.0, 1.0, 1.0)]
)
@pytest.mark.parametrize("azim", [-60.0, 0.0, 45.0])
@pytest.mark.parametrize("up", ["y", "z"])
def test_elongated_models_are_not_cropped(
    scale: tuple[float, float, float], azim: float, up: str
) -> None:
    verts, faces = _sphere(scale)
    fig = render_figure(verts, faces, field="x", spectrum=False, azim=azim, up=up)
    assert not _projected_outside(fig, verts.numpy(), up).any()
    # equal scale on all axes: the box's sides are in proportion to the limits it shows
    ax = fig.axes[0]
    ranges = np.array([np.ptp(ax.get_xlim()), np.ptp(ax.get_ylim()), np.ptp(ax.get_zlim())])
    box = np.asarray(ax.get_box_aspect())
    np.testing.assert_allclose(box / box.max(), ranges / ranges.max(), rtol=1e-9)


def test_compact_models_still_fill_the_picture() -> None:
    verts, faces = _sphere()
    fig = render_figure(verts, faces, field="x", spectrum=False)
    FigureCanvasAgg(fig).draw()
    ax = fig.axes[0]
    xs, ys, _ = proj3d.proj_transform(*verts.numpy()[:, [2, 0, 1]].T, ax.get_proj())
    d = ax.transData.transform(np.column_stack([xs, ys]))
    assert np.ptp(d[:, 0]) > 0.6 * ax.bbox.width  # not shrunk into a corner


def test_colour_limits_ignore_outliers() -> None:
    rng = np.random.default_rng(0)
    values = np.concatenate([rng.uniform(0, 1, 1000), [1e6, 5e5, -3e4]])
    lo, hi = colour_limits(values, percentiles=(2, 98))
    assert 0 <= lo < 0.1 and 0.9 < hi <= 1
    assert colour_limits(values) == (values.min(), values.max())
    assert colour_limits(np.array([-1.0, 3.0]), symmetric=True) == (-3.0, 3.0)
    with pytest.raises(
        ValueError, match=r"percentiles must be \(low, high\) with 0 <= low < high <= 100"
    ):
        colour_limits(values, percentiles=(98, 2))


def test_mean_curvature_is_coloured_by_its_bulk() -> None:
    verts, faces = _sphere(subdivisions=4)
    spikes = [0, 100, 200]
    verts[spikes] *= 5.0  # three spikes on the unit sphere: huge curvature at and around them
    H = field_values("mean-curvature", verts, faces)
    assert H.max() > 10  # the outliers are there
    fig = render_figure(verts, faces, field="mean-curvature", spectrum=False)
    lo, hi = sorted(fig.axes[1].get_ylim())  # the colour bar shows the colour range
    # the mean curvature of the unit sphere is 1: the range sits around the bulk, not the spikes
    assert 0.9 < lo <= 1 <= hi < 1.1


def test_plot_field_uses_given_limits() -> None:
    verts, faces = _sphere()
    ax = Figure().add_subplot(projection="3d")
    mappable = plot_field(ax, verts, faces.numpy(), verts[:, 0].numpy(), limits=(-0.25, 0.5))
    assert (mappable.norm.vmin, mappable.norm.vmax) == (-0.25, 0.5)


def test_weyl_two_terms_on_the_unit_cube() -> None:
    # the exact Neumann eigenvalues of the unit cube: pi^2 (a^2 + b^2 + c^2), a, b, c >= 0
    r = np.arange(12)
    a, b, c = np.meshgrid(r, r, r, indexing="ij")
    exact = np.sort((math.pi**2 * (a**2 + b**2 + c**2)).ravel())[:100]
    one = weyl_eigenvalues(100, volume=1.0, n=3)
    two = weyl_eigenvalues(100, volume=1.0, n=3, boundary=6.0)
    err_one = np.mean(np.abs(one[1:] - exact[1:]) / exact[1:])
    err_two = np.mean(np.abs(two[1:] - exact[1:]) / exact[1:])
    assert err_two < 0.25 * err_one and err_two < 0.15
    # the one-term law inverted in closed form: lambda_k = 4 pi^2 (k / (omega_3 vol))^(2/3)
    np.testing.assert_allclose(
        one, 4 * math.pi**2 * (np.arange(100) / (4 * math.pi / 3)) ** (2 / 3)
    )
    # the counting function at the returned eigenvalues is the index
    k = np.arange(100)
    lam = two
    count = lam**1.5 / (6 * math.pi**2) + 3 * lam / (8 * math.pi)  # by hand for the unit cube
    np.testing.assert_allclose(count, k, atol=1e-8)
    with pytest.raises(ValueError, match="volume must be a positive number, got 0"):
        weyl_eigenvalues(10, volume=0.0, n=3)
    with pytest.raises(ValueError, match="boundary must be a number >= 0, got -1"):
        weyl_eigenvalues(10, volume=1.0, n=3, boundary=-1.0)


def test_boundary_measure_from_boundary_facets() -> None:
    cube_v, cube_t = kuhn_grid(3, 3, 0.0, 0, torch.float64)
    assert math.isclose(boundary_measure(cube_v, cube_t), 6.0, rel_tol=1e-12)
    square_v, square_t = kuhn_grid(2, 4, 0.0, 0, torch.float64)
    assert math.isclose(boundary_measure(square_v, square_t), 4.0, rel_tol=1e-12)
    sphere_v, sphere_t = _sphere()
    assert boundary_measure(sphere_v, sphere_t) == 0.0  # closed: no boundary term


@pytest.mark.parametrize(
    ("boundary", "label"), [(6.0, "volume + boundary terms"), (0.0, "volume term")]
)
def test_spectrum_legend_names_the_terms(boundary: float, label: str) -> None:
    ax = Figure().add_subplot()
    plot_spectrum(ax, np.linspace(0, 100, 20), total_volume=1.0, n=3, boundary_measure=boundary)
    texts = [t.get_text() for t in ax.get_legend().get_texts()]
    assert any(label in t for t in texts)
    assert not (boundary == 0 and any("boundary" in t for t in texts))
