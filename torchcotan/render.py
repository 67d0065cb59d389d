"""Pictures with matplotlib: a per-vertex field on a surface (tets: boundary or cut) and spectra.

``surface(verts, simplices, cut=None)`` gives the triangles to draw, ``plot_field(ax, ...)`` and
``plot_spectrum(ax, evals, ...)`` draw into matplotlib axes (for notebooks),
``field_values(spec, ...)`` evaluates a field named like ``"hks:4"``, ``render_figure(...)`` makes
the picture ``torchcotan render`` writes and ``render(out, ...)`` writes it. Only
``matplotlib.figure.Figure`` is used, so no display or pyplot backend is needed.

The model is always wholly in view (the camera zoom is fitted to the projected vertices, with
equal scale on all axes); ``mean-curvature`` is coloured between its 2nd and 98th percentiles,
so that a few spikes do not make it one flat colour; the spectrum is drawn beside Weyl's law with
its boundary term for meshes with a boundary (``weyl_eigenvalues``).
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor

from ._checks import as_int, check_int, check_real, check_simplices
from .topology import boundary_facets, simplex_facets

FIELDS = ("hks:I", "wks:I", "evec:I", "mean-curvature", "mass", "x", "y", "z")
# fields coloured between percentiles of their values rather than their extremes
ROBUST_PERCENTILES = {"mean-curvature": (2.0, 98.0)}
_ZOOM = 1.25  # the largest camera zoom: compact models fill the picture at this
_FILL = 0.95  # the share of the axes' width and height the model may take at most


def _np(t: Tensor | np.ndarray) -> np.ndarray:
    return t.detach().cpu().double().numpy() if isinstance(t, Tensor) else np.asarray(t)


def _oriented_boundary(simp: np.ndarray, verts: np.ndarray) -> np.ndarray:
    """Boundary triangles of a tet mesh, oriented with normals pointing out of their tet."""
    k = simp.shape[1]
    facets = simplex_facets(torch.from_numpy(simp))
    once = (facets.counts == 1)[facets.of_simplex].numpy()  # (S, k): facet opposite a is boundary
    s_idx, a_idx = np.nonzero(once)
    others = np.array([[j for j in range(k) if j != a] for a in range(k)])
    faces = simp[s_idx[:, None], others[a_idx]]
    opposite = simp[s_idx, a_idx]
    a, b, c = (verts[faces[:, i]] for i in range(3))
    normal = np.cross(b - a, c - a)
    inward = np.einsum("ij,ij->i", normal, verts[opposite] - a) > 0
    faces[inward] = faces[inward][:, [0, 2, 1]]
    return faces


def surface(
    verts: Tensor | np.ndarray, simplices: Tensor | np.ndarray, cut: str | None = None
) -> np.ndarray:
    """(F, 3) triangles to draw: the faces of a surface, or the boundary of a tet mesh.

    Args:
        cut: tets only, ``"x"``, ``"y"`` or ``"z"`` with an optional ``":fraction"`` (default
            0.5): keep the tets whose centroid lies below that fraction of the bounding box along
            the axis, and draw the boundary of what is kept (the interior shows on the cut).
    """
    v = _np(verts)
    if v.ndim != 2 or v.shape[1] not in (2, 3):
        raise ValueError(f"pictures need vertices in R^2 or R^3, got shape {v.shape}")
    given = simplices if isinstance(simplices, Tensor) else torch.as_tensor(np.asarray(simplices))
    s = check_simplices(given, v.shape[0]).cpu().numpy()  # integers in [0, V), (S, n + 1)
    n = s.shape[1] - 1
    if n > v.shape[1]:
        raise ValueError(
            f"{n}-simplices need vertices in R^{n} or more, got verts of shape {v.shape}"
        )
    if cut is not None and not isinstance(cut, str):
        raise TypeError(f"cut must be a string like 'z:0.5', got {type(cut).__name__}")
    if n == 2:
        if cut is not None:
            raise ValueError("cut applies to tetrahedral meshes; this is a triangle surface")
        return s
    if n != 3:
        raise ValueError(f"pictures are drawn for triangles or tetrahedra, got n = {n} simplices")
    if cut is not None:
        axis_name, _, frac = cut.partition(":")
        if axis_name not in ("x", "y", "z"):
            raise ValueError(
                f"cut must be 'x', 'y' or 'z' with an optional ':fraction', got {cut!r}"
            )
        try:
            fraction = float(frac) if frac else 0.5
        except ValueError:
            fraction = math.nan
        if not 0.0 <= fraction <= 1.0:  # NaN included
            raise ValueError(
                f"cut must be 'x', 'y' or 'z' with an optional ':fraction' in [0, 1], got {cut!r}"
            )
        axis = "xyz".index(axis_name)
        lo, hi = v[:, axis].min(), v[:, axis].max()
        keep = v[s, axis].mean(1) <= lo + fraction * (hi - lo)
        if not keep.any():
            raise ValueError(f"the cut {cut!r} keeps no tetrahedra")
        s = s[keep]
    return _oriented_boundary(s, v)


def field_values(
    spec: str,
    verts: Tensor,
    simplices: Tensor,
    evals: Tensor | None = None,
    evecs: Tensor | None = None,
    mass: Tensor | None = None,
) -> np.ndarray:
    """(V,) values of a named field: ``hks:I`` / ``wks:I`` (I-th of 16 default times/energies,
    scale invariant), ``evec:I`` (I-th eigenfunction), ``mean-curvature`` (``|L x| / (2 M)``),
    ``mass``, ``x``, ``y``, ``z``. The spectral ones need evals, evecs and mass."""
    from .functional.signatures import heat_kernel_signature, wave_kernel_signature
    from .simplex_mesh import SimplexMesh

    if not isinstance(spec, str):
        raise TypeError(f"field must be a string, one of {FIELDS}, got {type(spec).__name__}")
    name, _, index = spec.partition(":")
    if name in ("x", "y", "z", "mass", "mean-curvature") and index:
        raise ValueError(f"field {name!r} takes no index, got {spec!r}")
    if name in ("x", "y", "z"):
        axis = "xyz".index(name)
        if axis >= verts.shape[1]:
            raise ValueError(f"field {spec!r} needs vertices in R^{axis + 1}")
        return _np(verts[:, axis])
    if name in ("mass", "mean-curvature"):
        mesh = SimplexMesh(simplices, verts.shape[0])
        m = mesh.mass_matrix(verts).values()
        if name == "mass":
            return _np(m)
        Lx = mesh.apply_laplacian(verts, verts)
        return _np(Lx.norm(dim=1) / (2 * m.clamp_min(1e-300)))
    if name not in ("hks", "wks", "evec"):
        raise ValueError(f"field must be one of {FIELDS} (I an index), got {spec!r}")
    if evals is None or evecs is None:
        raise ValueError(f"field {spec!r} needs the eigenpairs (evals and evecs)")
    try:
        i = int(index)
    except ValueError:
        raise ValueError(f"field {spec!r} needs an integer index, like {name}:4") from None
    count = evecs.shape[1] if name == "evec" else 16
    if not 0 <= i < count:
        raise ValueError(f"field {spec!r}: the index must be in 0..{count - 1}, got {i}")
    if name == "evec":
        return _np(evecs[:, i])
    f = heat_kernel_signature if name == "hks" else wave_kernel_signature
    return _np(f(evals, evecs, 16, mass=mass)[:, i])


def colour_limits(
    values: np.ndarray,
    percentiles: tuple[float, float] | None = None,
    symmetric: bool = False,
) -> tuple[float, float]:
    """The colour range of ``values``: their finite minimum and maximum, or with ``percentiles``
    ``(low, high)`` those percentiles (robust to a few outliers); ``symmetric`` widens the range
    to ``(-a, a)`` around zero. (0, 1) when no value is finite."""
    if percentiles is not None:
        try:
            low, high = (float(p) for p in percentiles)
        except (TypeError, ValueError):
            raise TypeError(
                f"percentiles must be a pair (low, high) of numbers, got {percentiles!r}"
            ) from None
        if not 0 <= low < high <= 100:
            raise ValueError(
                f"percentiles must be (low, high) with 0 <= low < high <= 100, got {percentiles}"
            )
    vals = np.asarray(values, dtype=np.float64)
    finite = vals[np.isfinite(vals)]
    if not finite.size:
        return 0.0, 1.0
    if percentiles is None:
        lo, hi = float(finite.min()), float(finite.max())
    else:
        lo, hi = (float(x) for x in np.percentile(finite, percentiles))
    if symmetric:
        lo, hi = -max(abs(lo), abs(hi)), max(abs(lo), abs(hi))
    return lo, hi


def plot_field(
    ax: Any,
    verts: Tensor | np.ndarray,
    faces: np.ndarray,
    values: np.ndarray | None = None,
    cmap: str = "viridis",
    elev: float = 20.0,
    azim: float = -60.0,
    up: str = "y",
    shade: bool = True,
    symmetric: bool = False,
    limits: tuple[float, float] | None = None,
) -> Any:
    """Draw triangles on a 3D axes, coloured by per-vertex ``values`` (face means), with
    Lambertian shading from a light at the camera. ``up`` names the coordinate axis drawn
    vertically ("y" suits most graphics meshes, such as spot and the bunny); ``symmetric``
    centres the colour range on zero (eigenfunctions); ``limits`` gives the colour range
    (default: ``colour_limits(values, symmetric=symmetric)``; values beyond it take the end
    colours). The axes have equal scale and the camera zoom is fitted so that every drawn vertex
    is inside the axes, however elongated the model. Returns the ScalarMappable for a colourbar."""
    from matplotlib import cm, colors
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    v = _np(verts)
    if v.shape[1] == 2:
        v = np.concatenate([v, np.zeros((len(v), 1))], axis=1)
    if up not in ("x", "y", "z"):
        raise ValueError(f"up must be 'x', 'y' or 'z', got {up!r}")
    a_up = "xyz".index(up)
    v = v[:, [(a_up + 1) % 3, (a_up + 2) % 3, a_up]]  # a cyclic permutation keeps orientation
    tri = v[faces]
    if values is None:
        values = np.zeros(len(v))
    vals = np.asarray(values, dtype=np.float64)
    lo, hi = limits if limits is not None else colour_limits(vals, symmetric=symmetric)
    norm = colors.Normalize(lo, hi if hi > lo else lo + 1.0)
    mappable = cm.ScalarMappable(norm=norm, cmap=cmap)
    rgba = mappable.to_rgba(vals[faces].mean(1))
    if shade:
        e, a = math.radians(elev), math.radians(azim)
        light = np.array([math.cos(e) * math.cos(a), math.cos(e) * math.sin(a), math.sin(e)])
        normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        normal /= np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-300)
        intensity = 0.35 + 0.65 * np.abs(normal @ light)
        rgba[:, :3] *= intensity[:, None]
    ax.add_collection3d(Poly3DCollection(tri, facecolors=rgba, edgecolors="none"))
    drawn = v[np.unique(faces)] if len(faces) else v
    lo3, hi3 = drawn.min(0), drawn.max(0)
    span = np.maximum(hi3 - lo3, 1e-3 * max(float((hi3 - lo3).max()), 1e-300))
    ax.set_xlim(lo3[0], lo3[0] + span[0])
    ax.set_ylim(lo3[1], lo3[1] + span[1])
    ax.set_zlim(lo3[2], lo3[2] + span[2])
    ax.view_init(elev=elev, azim=azim)
    _fit_zoom(ax, drawn, span)
    ax.set_axis_off()
    return mappable


def _fit_zoom(ax: Any, points: np.ndarray, span: np.ndarray) -> None:
    """Box aspect ``span`` (equal scale on all axes) with the largest zoom up to ``_ZOOM`` at
    which every point projects inside ``_FILL`` of the axes.

    matplotlib scales the box so that its diagonal, not its longest side, is constant: seen along
    its length an elongated box would leave the axes at a fixed zoom. The projection grows about
    linearly with the zoom (exactly so without perspective), so a few corrections converge.
    """
    from mpl_toolkits.mplot3d import proj3d

    zoom = _ZOOM
    for _ in range(6):
        ax.set_box_aspect(tuple(span), zoom=zoom)
        xs, ys, _ = proj3d.proj_transform(points[:, 0], points[:, 1], points[:, 2], ax.get_proj())
        frac = ax.transLimits.transform(np.column_stack([xs, ys]))  # axes fractions, 0..1
        reach = 2 * float(np.abs(frac - 0.5).max())  # 1: touching an edge of the axes
        if reach <= _FILL and (zoom >= _ZOOM or reach > 0.98 * _FILL):
            return
        zoom = min(_ZOOM, zoom * _FILL / max(reach, 1e-12) * 0.995)
    ax.set_box_aspect(tuple(span), zoom=zoom)


def _unit_ball(n: int) -> float:
    return math.pi ** (n / 2) / math.gamma(n / 2 + 1)


def weyl_eigenvalues(count: int, volume: float, n: int, boundary: float = 0.0) -> np.ndarray:
    """Weyl's law for the Neumann problem: ``lambda_k`` for k = 0 .. count - 1 from ``N(lambda_k) = k``,

        N(lambda) = omega_n vol lambda^(n/2) / (2 pi)^n
                    + omega_(n-1) |boundary| lambda^((n-1)/2) / (4 (2 pi)^(n-1)),

    omega_n the volume of the unit n-ball, vol the n-volume, |boundary| the (n-1)-volume of the
    boundary (0: the first term alone, ``lambda_k = 4 pi^2 (k / (omega_n vol))^(2/n)``). N is
    increasing, so the root is found by bisection between 0 and the one-term value.
    """
    count, n = check_int(count, "count"), check_int(n, "n")
    volume, boundary = check_real(volume, "volume"), check_real(boundary, "boundary")
    if count < 0 or n < 1:
        raise ValueError(f"need count >= 0 and n >= 1, got count={count}, n={n}")
    if not (volume > 0 and math.isfinite(volume)):
        raise ValueError(f"volume must be a positive number, got {volume}")
    if boundary < 0 or not math.isfinite(boundary):
        raise ValueError(f"boundary must be a number >= 0, got {boundary}")
    k = np.arange(count, dtype=np.float64)
    a = _unit_ball(n) * volume / (2 * math.pi) ** n
    one_term = (k / a) ** (2 / n)
    if boundary == 0:
        return one_term
    b = _unit_ball(n - 1) * boundary / (4 * (2 * math.pi) ** (n - 1))
    lo, hi = np.zeros_like(k), one_term  # N(one_term) >= k: the root lies below it
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        below = a * mid ** (n / 2) + b * mid ** ((n - 1) / 2) < k
        lo, hi = np.where(below, mid, lo), np.where(below, hi, mid)
    return 0.5 * (lo + hi)


def boundary_measure(verts: Tensor, simplices: Tensor) -> float:
    """The (n-1)-volume of the boundary: the sum over the facets that belong to one simplex
    (their number for curves, n = 1; 0 for a closed mesh)."""
    from .functional.laplacian import simplex_volumes

    facets = boundary_facets(torch.as_tensor(simplices))
    if facets.shape[0] == 0:
        return 0.0
    if facets.shape[1] == 1:
        return float(facets.shape[0])
    return float(simplex_volumes(torch.as_tensor(verts).double(), facets).sum())


def plot_spectrum(
    ax: Any,
    evals: Tensor | np.ndarray,
    total_volume: float | None = None,
    n: int = 2,
    boundary_measure: float | None = None,
) -> None:
    """Eigenvalue against index; with the total n-volume, Weyl's law beside it
    (``weyl_eigenvalues``): the volume term, and with a ``boundary_measure`` > 0 the boundary
    term too. The legend says which terms are drawn."""
    ev = _np(evals)
    idx = np.arange(len(ev))
    ax.plot(idx, ev, ".", ms=3, label="eigenvalues")
    if total_volume is not None and total_volume > 0:
        boundary = float(boundary_measure or 0.0)
        terms = "volume + boundary terms" if boundary > 0 else "volume term"
        ax.plot(
            idx,
            weyl_eigenvalues(len(ev), float(total_volume), n, boundary),
            "-",
            lw=1,
            label=f"Weyl's law ({terms})",
        )
        ax.legend(loc="upper left", fontsize=8)
    ax.set_xlabel("index k")
    ax.set_ylabel("eigenvalue")
    ax.set_title("spectrum of L phi = lambda M phi", fontsize=9)


RENDER_K = 64  # the default number of eigenpairs of a picture


def render_figure(
    verts: Tensor,
    simplices: Tensor,
    field: str = "hks:4",
    k: int | None = None,
    spectrum: bool = True,
    cut: str | None = None,
    cmap: str | None = None,
    elev: float = 20.0,
    azim: float = -60.0,
    up: str = "y",
    title: str | None = None,
) -> Any:
    """The picture of ``field`` on the mesh (and its spectrum beside it) as a matplotlib Figure.

    ``field`` as for ``field_values``; eigenfunctions get a diverging colour map centred on zero
    unless ``cmap`` is given (default otherwise: viridis); the fields of ``ROBUST_PERCENTILES``
    (mean-curvature) are coloured between those percentiles. See ``plot_field`` for the camera.
    ``k`` eigenpairs are computed for the spectral fields and the spectrum: by default
    ``RENDER_K`` (64), or as many as the simplices use vertices on a smaller mesh; a ``k`` above
    that number is a ValueError."""
    from matplotlib.figure import Figure

    from .features import mesh_operators
    from .simplex_mesh import SimplexMesh

    if not isinstance(field, str):
        raise TypeError(f"field must be a string, one of {FIELDS}, got {type(field).__name__}")
    # numpy arrays as surface takes them; the operators need tensors
    verts = torch.as_tensor(verts) if isinstance(verts, np.ndarray) else verts
    simplices = torch.as_tensor(simplices) if isinstance(simplices, np.ndarray) else simplices
    if not isinstance(verts, Tensor) or not verts.is_floating_point():
        got = verts.dtype if isinstance(verts, Tensor) else type(verts).__name__
        raise TypeError(f"verts must be a floating point tensor or array (V, m), got {got}")
    elev, azim = check_real(elev, "elev"), check_real(azim, "azim")
    for name_, angle in (("elev", elev), ("azim", azim)):
        if not math.isfinite(angle):
            raise ValueError(f"{name_} must be a finite angle in degrees, got {angle}")
    if k is None:
        k = min(RENDER_K, int(torch.as_tensor(simplices).unique().numel()))
    faces = surface(verts, simplices, cut)
    name = field.split(":")[0]
    needs_spectrum = spectrum or name in ("hks", "wks", "evec")
    evals = evecs = mass = None
    if needs_spectrum:
        ops = mesh_operators(verts, simplices, k)
        evals, evecs, mass = ops.evals, ops.evecs, ops.mass
    values = field_values(field, verts.double(), simplices, evals, evecs, mass)
    fig = Figure(figsize=(9.0, 4.2) if spectrum else (5.0, 4.2))
    ax = fig.add_subplot(1, 2 if spectrum else 1, 1, projection="3d")
    signed = name == "evec"
    limits = None
    if name in ROBUST_PERCENTILES:
        limits = colour_limits(values, ROBUST_PERCENTILES[name], symmetric=signed)
    mappable = plot_field(
        ax,
        verts,
        faces,
        values,
        cmap=cmap or ("coolwarm" if signed else "viridis"),
        elev=elev,
        azim=azim,
        up=up,
        symmetric=signed,
        limits=limits,
    )
    fig.colorbar(mappable, ax=ax, shrink=0.6, label=field)
    ax.set_title(title or field, fontsize=9)
    if spectrum and evals is not None:
        mesh = SimplexMesh(simplices, verts.shape[0])
        vol = float(mesh.simplex_volumes(verts.double()).sum())
        plot_spectrum(
            fig.add_subplot(1, 2, 2), evals, vol, mesh.n, boundary_measure(verts, simplices)
        )
    fig.tight_layout()
    return fig


def render(
    out: str | os.PathLike[str],
    verts: Tensor,
    simplices: Tensor,
    *,
    dpi: int = 150,
    **options: Any,
) -> None:
    """Write ``render_figure(verts, simplices, **options)`` to ``out`` at ``dpi`` (its folder must
    exist; the CLI creates it). The suffix picks the format (.png, .pdf, .svg, ...)."""
    path = check_picture_path(out)
    dots = as_int(dpi)
    if dots is None or dots < 1:
        raise ValueError(f"dpi must be a positive int, got {dpi!r}")
    render_figure(verts, simplices, **options).savefig(path, dpi=dots)


def check_picture_path(out: str | os.PathLike[str], name: str = "out") -> Path:
    """A path matplotlib writes as given: a picture format's suffix (it would append ".png"
    to another and write a file of another name), not a folder, not under a file."""
    from matplotlib.backend_bases import FigureCanvasBase

    path = Path(out)
    formats = FigureCanvasBase.get_supported_filetypes()
    if path.is_dir():
        raise ValueError(f"{name} must be a picture file, got the folder {str(path)!r}")
    if path.suffix.lower().lstrip(".") not in formats:
        raise ValueError(
            f"{name} must end in a picture format's suffix "
            f"({', '.join(sorted('.' + f for f in formats))}), got {str(path)!r}"
        )
    parent = path.parent
    while not parent.exists() and parent != parent.parent:
        parent = parent.parent
    if not parent.is_dir():
        raise ValueError(f"cannot write {str(path)!r}: {str(parent)!r} is a file, not a folder")
    return path
