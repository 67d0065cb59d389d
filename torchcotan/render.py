"""Pictures with matplotlib: a per-vertex field on a surface (tets: boundary or cut) and spectra.

``surface(verts, simplices, cut=None)`` gives the triangles to draw, ``plot_field(ax, ...)`` and
``plot_spectrum(ax, evals, ...)`` draw into matplotlib axes (for notebooks),
``field_values(spec, ...)`` evaluates a field named like ``"hks:4"``, and ``render(...)`` makes
the picture ``torchcotan render`` writes. Only ``matplotlib.figure.Figure`` is used, so no display
or pyplot backend is needed.
"""

from __future__ import annotations

import math
import os
from typing import Any

import numpy as np
import torch
from torch import Tensor

from .topology import simplex_facets

FIELDS = ("hks:I", "wks:I", "evec:I", "mean-curvature", "mass", "x", "y", "z")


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
    v, s = _np(verts), np.asarray(_np(simplices), dtype=np.int64)
    n = s.shape[1] - 1
    if v.ndim != 2 or v.shape[1] not in (2, 3):
        raise ValueError(f"pictures need vertices in R^2 or R^3, got shape {v.shape}")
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
        fraction = float(frac) if frac else 0.5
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

    name, _, index = spec.partition(":")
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
) -> Any:
    """Draw triangles on a 3D axes, coloured by per-vertex ``values`` (face means), with
    Lambertian shading from a light at the camera. ``up`` names the coordinate axis drawn
    vertically ("y" suits most graphics meshes, such as spot and the bunny); ``symmetric``
    centres the colour range on zero (eigenfunctions). Returns the
    ScalarMappable for a colourbar."""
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
    finite = vals[np.isfinite(vals)]
    lo, hi = (float(finite.min()), float(finite.max())) if finite.size else (0.0, 1.0)
    if symmetric:
        lo, hi = -max(abs(lo), abs(hi)), max(abs(lo), abs(hi))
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
    lo3, hi3 = v.min(0), v.max(0)
    span = np.maximum(hi3 - lo3, 1e-3 * (hi3 - lo3).max())
    ax.set_xlim(lo3[0], lo3[0] + span[0])
    ax.set_ylim(lo3[1], lo3[1] + span[1])
    ax.set_zlim(lo3[2], lo3[2] + span[2])
    ax.set_box_aspect(tuple(span), zoom=1.25)
    ax.view_init(elev=elev, azim=azim)
    ax.set_axis_off()
    return mappable


def plot_spectrum(
    ax: Any, evals: Tensor | np.ndarray, total_volume: float | None = None, n: int = 2
) -> None:
    """Eigenvalue against index; with the total n-volume, Weyl's law
    ``lambda_k ~ 4 pi^2 (k / (omega_n vol))^(2/n)`` beside it (omega_n: unit-ball volume)."""
    ev = _np(evals)
    idx = np.arange(len(ev))
    ax.plot(idx, ev, ".", ms=3, label="eigenvalues")
    if total_volume is not None and total_volume > 0:
        omega = math.pi ** (n / 2) / math.gamma(n / 2 + 1)
        ax.plot(
            idx,
            4 * math.pi**2 * (idx / (omega * total_volume)) ** (2 / n),
            "-",
            lw=1,
            label="Weyl's law",
        )
        ax.legend(loc="upper left", fontsize=8)
    ax.set_xlabel("index k")
    ax.set_ylabel("eigenvalue")
    ax.set_title("spectrum of L phi = lambda M phi", fontsize=9)


def render(
    out: str | os.PathLike[str],
    verts: Tensor,
    simplices: Tensor,
    field: str = "hks:4",
    k: int = 64,
    spectrum: bool = True,
    cut: str | None = None,
    cmap: str | None = None,
    elev: float = 20.0,
    azim: float = -60.0,
    up: str = "y",
    title: str | None = None,
    dpi: int = 150,
) -> None:
    """Write a picture of ``field`` on the mesh (and its spectrum beside it) to ``out``.

    ``field`` as for ``field_values``; eigenfunctions get a diverging colour map centred on zero
    unless ``cmap`` is given (default otherwise: viridis). See ``plot_field`` for the camera."""
    from matplotlib.figure import Figure

    from .features import mesh_operators
    from .simplex_mesh import SimplexMesh

    faces = surface(verts, simplices, cut)
    needs_spectrum = spectrum or field.split(":")[0] in ("hks", "wks", "evec")
    evals = evecs = mass = None
    if needs_spectrum:
        ops = mesh_operators(verts, simplices, k)
        evals, evecs, mass = ops.evals, ops.evecs, ops.mass
    values = field_values(field, verts.double(), simplices, evals, evecs, mass)
    fig = Figure(figsize=(9.0, 4.2) if spectrum else (5.0, 4.2))
    ax = fig.add_subplot(1, 2 if spectrum else 1, 1, projection="3d")
    signed = field.startswith("evec")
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
    )
    fig.colorbar(mappable, ax=ax, shrink=0.6, label=field)
    ax.set_title(title or field, fontsize=9)
    if spectrum and evals is not None:
        mesh = SimplexMesh(simplices, verts.shape[0])
        vol = float(mesh.simplex_volumes(verts.double()).sum())
        plot_spectrum(fig.add_subplot(1, 2, 2), evals, vol, mesh.n)
    fig.tight_layout()
    fig.savefig(out, dpi=dpi)
