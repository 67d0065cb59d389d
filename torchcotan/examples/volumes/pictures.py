"""Pictures of volumes cut open: a value per tet (part labels) on ``torchcotan.render.surface``'s
triangles, drawn with ``torchcotan.render.plot_field``; matplotlib's Figure only, no pyplot."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from torch import Tensor

from torchcotan.io import load_mesh
from torchcotan.render import check_picture_path, plot_field, surface

from ..classify.data import read_labels
from ..classify.preprocess import usable_cache_dir
from ..segment.data import read_parts
from ..segment.preprocess import prepare
from ..segment.training import load_model, predict_faces


def tets_of_triangles(
    verts: Tensor | np.ndarray, tets: Tensor | np.ndarray, triangles: np.ndarray
) -> np.ndarray:
    """The tet behind every drawn triangle.

    ``triangles`` are faces of tets oriented with the normal pointing out of the tet they bound,
    as ``render.surface`` gives them (the boundary, or the boundary of what a cut keeps); of the
    one or two tets sharing a triangle, the one behind its normal is returned.

    Shape: verts (V, 3), tets (T, 4), triangles (F, 3) -> (F,) int64 indices into tets.

    Raises:
        ValueError: a triangle is no face of any tet.
    """
    v = np.asarray(verts.detach().cpu().double().numpy() if isinstance(verts, Tensor) else verts)
    t = np.asarray(tets.cpu().numpy() if isinstance(tets, Tensor) else tets, dtype=np.int64)
    tri = np.asarray(triangles, dtype=np.int64)
    base = int(max(v.shape[0], 1))

    def key(faces: np.ndarray) -> np.ndarray:
        s = np.sort(faces, axis=1)
        return (s[:, 0] * base + s[:, 1]) * base + s[:, 2]

    local = np.array([[1, 2, 3], [0, 2, 3], [0, 1, 3], [0, 1, 2]])
    faces = t[:, local].reshape(-1, 3)  # face a of tet i is row 4 i + a, opposite vertex t[i, a]
    keys = key(faces)
    order = np.argsort(keys, kind="stable")
    sorted_keys = keys[order]
    wanted = key(tri)
    lo = np.searchsorted(sorted_keys, wanted, side="left")
    hi = np.searchsorted(sorted_keys, wanted, side="right")
    if np.any(hi == lo):
        raise ValueError(f"{int((hi == lo).sum())} triangles are faces of no tet")
    normal = np.cross(v[tri[:, 1]] - v[tri[:, 0]], v[tri[:, 2]] - v[tri[:, 0]])

    def behind(rows: np.ndarray) -> np.ndarray:
        opposite = t[rows // 4, rows % 4]
        return np.einsum("ij,ij->i", normal, v[opposite] - v[tri[:, 0]]) < 0

    first = order[lo]
    second = order[np.minimum(lo + 1, len(order) - 1)]
    # a triangle is a face of one tet (on the boundary) or of two (inside, on a cut)
    use_second = (hi - lo == 2) & ~behind(first)
    return np.where(use_second, second, first) // 4


def draw_tet_values(
    ax: Any,
    verts: Tensor,
    tets: Tensor,
    values: Tensor | np.ndarray,
    cut: str | None = None,
    **options: Any,
) -> Any:
    """Draw a volume, cut open with ``cut`` (as ``render.surface``), every triangle in the colour
    of its tet's value (no blending across tets: part labels stay crisp).

    ``options`` go to ``render.plot_field`` (cmap, up, elev, azim, limits ...). Returns its
    ScalarMappable.

    Shape: verts (V, 3), tets (T, 4), values (T,).
    """
    triangles = surface(verts, tets, cut)
    owner = tets_of_triangles(verts, tets, triangles)
    vals = np.asarray(
        values.cpu().numpy() if isinstance(values, Tensor) else values, dtype=np.float64
    )
    if vals.shape != (tets.shape[0],):
        raise ValueError(
            f"values must have shape ({tets.shape[0]},), one per tet, got {vals.shape}"
        )
    corners = verts.detach().cpu().double().numpy()[triangles].reshape(-1, 3)
    faces = np.arange(corners.shape[0]).reshape(-1, 3)
    return plot_field(ax, corners, faces, np.repeat(vals[owner], 3), **options)


def part_colours(num_parts: int) -> tuple[str, tuple[float, float]]:
    """A categorical colour map and the limits that give part i the map's i-th colour."""
    cmap = "tab10" if num_parts <= 10 else "tab20"
    size = 10 if num_parts <= 10 else 20
    return cmap, (-0.5, size - 0.5)


def segmentation_figure(
    verts: Tensor,
    tets: Tensor,
    panels: Sequence[tuple[str, Tensor]],
    part_names: Sequence[str],
    cut: str = "z:0.5",
    up: str = "y",
    elev: float = 20.0,
    azim: float = -30.0,
    title: str | None = None,
) -> Any:
    """A matplotlib Figure: one panel per ``(caption, labels per tet)``, each the volume cut
    open (``cut`` as for ``render.surface``; the camera's ``up``, ``elev`` and ``azim`` as for
    ``render.plot_field``: with ``up="y"`` the default azimuth shows a z cut's face), with a
    legend of the parts. Shape: verts (V, 3), tets (T, 4), labels (T,)."""
    from matplotlib import colormaps
    from matplotlib.figure import Figure
    from matplotlib.patches import Patch

    cmap, limits = part_colours(len(part_names))
    fig = Figure(figsize=(4.2 * len(panels), 4.4))
    for i, (caption, labels) in enumerate(panels):
        ax = fig.add_subplot(1, len(panels), i + 1, projection="3d")
        draw_tet_values(
            ax, verts, tets, labels, cut, cmap=cmap, limits=limits, up=up, elev=elev, azim=azim
        )
        ax.set_title(caption, fontsize=9)
    colours = colormaps[cmap]
    handles = [Patch(color=colours(i), label=name) for i, name in enumerate(part_names)]
    fig.legend(
        handles=handles, loc="lower center", ncol=min(len(handles), 6), fontsize=8, frameon=False
    )
    if title:
        fig.suptitle(title, fontsize=10)
    fig.subplots_adjust(left=0.0, right=1.0, bottom=0.12, top=0.9, wspace=0.0)
    return fig


def picture_of_model(
    model: str | Path,
    mesh_dir: str | Path,
    seg_dir: str | Path,
    out: str | Path,
    file: str | None = None,
    labels: str | Path = "labels.csv",
    cut: str = "z:0.5",
    up: str = "y",
    cache: str | Path | None = None,
    elev: float = 20.0,
    azim: float = -30.0,
) -> Path:
    """Write the PNG of ``segmentation_figure`` for one volume: its part labels (carried from the
    surface) beside those a segment model predicts, both cut open.

    ``file`` names the volume in the labels file; default: the first held-out mesh of the
    model's split. ``cut``, ``up``, ``elev``, ``azim`` as for ``segmentation_figure``. Returns
    the path written.

    Raises:
        ValueError: the file is not in the labels file or cannot be prepared.
    """
    out_path = check_picture_path(out)
    net, ckpt, config = load_model(model)
    name = file or (ckpt["split"]["test"] or [None])[0]
    if name is None:
        raise ValueError("the model holds no held-out meshes; name one with --file")
    entries = [e for e in read_labels(mesh_dir, labels) if e.file == name]
    if not entries:
        raise ValueError(f"{name!r} is not in the labels file")
    parts = read_parts(seg_dir)
    samples, failures = prepare(
        entries, mesh_dir, seg_dir, parts, config, usable_cache_dir(cache), False
    )
    if failures:
        raise ValueError(f"cannot prepare {name!r}: {failures[name]}")
    sample = samples[0]
    predicted = predict_faces(net, sample, ckpt["feature_mean"], ckpt["feature_std"])
    verts, tets = load_mesh(Path(mesh_dir) / name)
    if tets.shape[1] != 4:
        raise ValueError(f"{name!r} is not a tet mesh (simplices with {tets.shape[1]} vertices)")
    correct = float(
        (sample.area.double() * (predicted == sample.labels)).sum() / sample.area.double().sum()
    )
    held = "held out" if name in ckpt["split"]["test"] else "a training mesh"
    fig = segmentation_figure(
        verts,
        tets,
        [
            ("parts carried from the surface", sample.labels),
            (f"predicted ({100 * correct:.1f}% of the volume right)", predicted),
        ],
        parts[sample.category],
        cut=cut,
        up=up,
        elev=elev,
        azim=azim,
        title=f"{name} ({sample.category}, {held}), cut {cut}",
    )
    out_path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out_path, dpi=150)
    return out_path
