"""The command line: ``torchcotan info | features | render`` (the bundled sample mesh by default).

    torchcotan info [MESH]
    torchcotan features [MESH_OR_FOLDER] --k 128 --hks 16 --wks 16 --out DIR [--workers N]
    torchcotan render [MESH] --field hks:4 --out picture.png [--cut z:0.5] [--no-spectrum]

Exit codes: 0 success; 1 some meshes of a folder failed (the rest were written); 2 bad input
(bad arguments, an unreadable mesh, ``--k`` above a single mesh's vertex count).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from collections.abc import Sequence
from pathlib import Path

import torch

from . import __version__
from .io import read_mesh, sample_mesh_path
from .render import RENDER_K


def _source(path: str | None) -> tuple[str, str]:
    if path is None:
        return str(sample_mesh_path()), "  (bundled sample)"
    return path, ""


def _one_file(command: str, path: str | None) -> tuple[str, str]:
    """The mesh of ``info`` and ``render``: one file (a folder is for ``features``)."""
    source, note = _source(path)
    if Path(source).is_dir():
        raise ValueError(
            f"{command} takes one mesh file, got a folder: {source!r} "
            "(torchcotan features takes folders)"
        )
    return source, note


def _check_args(args: argparse.Namespace) -> None:
    """Refuse bad numbers before any work (exit code 2)."""
    minimum = {"k": 2, "hks": 0, "wks": 0, "workers": 1}
    for name, low in minimum.items():
        value = getattr(args, name, None)
        if value is not None and value < low:
            raise ValueError(f"--{name} must be an integer >= {low}, got {value}")
    cache = getattr(args, "cache", None)
    if cache is not None and os.path.exists(cache) and not os.path.isdir(cache):
        raise ValueError(f"--cache must be a folder, got the file {cache!r}")
    out = getattr(args, "out", None)
    if args.command in ("features", "render") and out is not None:
        # features: the folder, render: the picture's folder; it, or the nearest of its parents
        # that exists, must be a folder
        folder = Path(out) if args.command == "features" else Path(out).parent
        existing = next((p for p in (folder, *folder.parents) if p.exists()), None)
        if existing is not None and not existing.is_dir():
            what = "a folder" if args.command == "features" else "a file in a folder"
            raise ValueError(f"--out must be {what}, got {out!r} ({str(existing)!r} is a file)")


def _info(path: str | None) -> int:
    from .quality import SLIVER_DEGREES, mesh_report
    from .simplex_mesh import SimplexMesh

    source, note = _one_file("info", path)
    loaded = read_mesh(source)
    verts, simplices = loaded.verts, loaded.simplices
    mesh = SimplexMesh(simplices, verts.shape[0])  # the first call may compile the kernels
    L = mesh.cotan_laplacian(verts)
    t0 = time.perf_counter()
    SimplexMesh(simplices, verts.shape[0])
    t_topology = time.perf_counter() - t0
    t0 = time.perf_counter()
    mesh.cotan_laplacian(verts)
    t_values = time.perf_counter() - t0
    r = mesh_report(verts, simplices, mesh)
    v = verts.clone().requires_grad_(True)
    (grad,) = torch.autograd.grad(mesh.simplex_volumes(v).sum(), v)
    LV = mesh.apply_laplacian(verts, verts)
    identity_err = float((grad - LV).abs().max() / LV.abs().max().clamp_min(1e-300))
    angle = "corner angles" if r.n == 2 else "dihedral angles"
    lines = [
        f"mesh            {source}{note}",
        f"cells           {loaded.report}",
        f"file vertices   {loaded.unreferenced_verts} unreferenced vertices, "
        f"{loaded.duplicate_verts} duplicate vertices (at an earlier vertex's position), "
        f"{loaded.duplicate_simplices} duplicate simplices",
        f"dimension       n = {r.n} simplices in R^{r.ambient_dim}",
        f"counts          {r.num_verts} vertices, {r.num_edges} edges, {r.num_simplices} simplices",
        f"boundary        {r.boundary_faces} faces, {r.boundary_verts} vertices; "
        f"{r.nonmanifold_faces} faces in more than two simplices",
        f"components      {r.components} (unreferenced vertices: {r.unreferenced_verts})",
        f"total volume    {r.total_volume:.6g}   (smallest simplex {r.min_volume:.3g})",
        f"degenerate      {r.degenerate} simplices (zero weight and mass)",
    ]
    if r.n >= 2 and r.degenerate == r.num_simplices:
        lines.append(f"{angle:<15} none: every simplex is degenerate")
    elif r.n >= 2:
        lines.append(
            f"{angle:<15} min {r.min_dihedral:.2f} deg, max {r.max_dihedral:.2f} deg; "
            f"{r.slivers} simplices below {SLIVER_DEGREES:g} deg"
        )
    lines += [
        (
            f"cotan weights   min {r.min_weight:.4g}, max {r.max_weight:.4g}, negative: {r.negative_weights} of {r.num_edges}"
            if r.num_edges
            else "cotan weights   none: the mesh has no edges"
        ),
        f"robust repairs  {r.nonmanifold_faces} non-manifold {'edges' if r.n == 2 else 'facets'}, "
        f"{r.unmargined} simplices mollified"
        + (f", {r.robust_flips} cover edges flipped to intrinsic Delaunay" if r.n == 2 else ""),
        f"L               {L.shape[0]} x {L.shape[1]}, {L._nnz()} stored entries, positive semidefinite",
        f"eq. (1)         |grad vol - L verts| / |L verts| = {identity_err:.2e}",
        f"timing          topology {t_topology * 1e3:.1f} ms, values {t_values * 1e3:.1f} ms",
    ]
    print("\n".join(lines))
    return 0


def _features(args: argparse.Namespace) -> int:
    from tqdm.auto import tqdm

    from .features import FeatureResult, default_cache_dir, features_to_files, mesh_files

    def report(result: FeatureResult) -> None:  # each failure once, as it comes, under the bar
        if result.error is not None:
            tqdm.write(f"torchcotan: failed on {result.path}: {result.error}", file=sys.stderr)

    source, note = _source(args.mesh)
    paths = mesh_files(source)
    cache = None if args.no_cache else (args.cache or default_cache_dir())
    workers = args.workers or min(len(paths), os.cpu_count() or 1)
    print(f"{len(paths)} mesh file(s) from {source}{note} -> {args.out} ({workers} worker(s))")
    results = features_to_files(
        paths,
        args.out,
        k=args.k,
        hks=args.hks,
        wks=args.wks,
        scale_invariant=not args.no_scale_invariant,
        cache_dir=cache,
        workers=workers,
        progress=not args.quiet,
        on_result=report,
        robust=args.robust,
    )
    failed = [r for r in results if r.error is not None]
    print(f"wrote {len(results) - len(failed)} of {len(results)} to {args.out} (summary.csv)")
    if len(results) == 1 and failed and failed[0].bad_input:
        return 2  # the one mesh cannot be done as asked: bad input (summary.csv says why)
    return 1 if failed else 0


def _render(args: argparse.Namespace) -> int:
    from .render import render

    source, note = _one_file("render", args.mesh)
    loaded = read_mesh(source)
    verts, simplices = loaded.verts, loaded.simplices
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    render(
        args.out,
        verts,
        simplices,
        field=args.field,
        k=args.k,
        spectrum=not args.no_spectrum,
        cut=args.cut,
        cmap=args.cmap,
        elev=args.elev,
        azim=args.azim,
        up=args.up,
        title=f"{Path(source).name}: {args.field}",
    )
    print(f"wrote {args.out} ({args.field} on {source}{note})")
    return 0


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="torchcotan",
        description="The n-dimensional cotan Laplacian: mesh statistics, spectral features, pictures.",
    )
    parser.add_argument("--version", action="version", version=f"torchcotan {__version__}")
    sub = parser.add_subparsers(dest="command")
    default = "a mesh file (default: the bundled sample, spot)"
    info = sub.add_parser("info", help="counts, boundary, components, volume and quality")
    info.add_argument("mesh", nargs="?", help=default)

    feats = sub.add_parser("features", help="eigenbasis, HKS and WKS per mesh into .npz files")
    feats.add_argument("mesh", nargs="?", help="a mesh file or a folder of them (default: spot)")
    feats.add_argument(
        "--out", default="features", help="output folder, created if missing (default: ./features)"
    )
    feats.add_argument("--k", type=int, default=128, help="eigenpairs (default 128)")
    feats.add_argument("--hks", type=int, default=16, help="HKS times (default 16, 0: none)")
    feats.add_argument("--wks", type=int, default=16, help="WKS energies (default 16, 0: none)")
    feats.add_argument(
        "--no-scale-invariant", action="store_true", help="raw HKS/WKS, not mass-normalised"
    )
    feats.add_argument(
        "--cache",
        help="operator cache folder (default $XDG_CACHE_HOME/torchcotan/operators, i.e. "
        "~/.cache/torchcotan/operators)",
    )
    feats.add_argument("--no-cache", action="store_true", help="do not read or write the cache")
    feats.add_argument(
        "--robust",
        action="store_true",
        help="robust operators (mollified, intrinsic Delaunay on the tufted cover): any mesh",
    )
    feats.add_argument("--workers", type=int, help="processes (default: one per core)")
    feats.add_argument("--quiet", action="store_true", help="no progress bar")

    rend = sub.add_parser("render", help="a picture of a per-vertex field and the spectrum")
    rend.add_argument("mesh", nargs="?", help=default)
    rend.add_argument(
        "--field",
        default="hks:4",
        help="hks:I, wks:I, evec:I, mean-curvature, mass, x, y, z (default hks:4)",
    )
    rend.add_argument(
        "--out",
        default="torchcotan.png",
        help="picture file; missing folders are created (default ./torchcotan.png)",
    )
    rend.add_argument(
        "--k",
        type=int,
        help=f"eigenpairs for spectral fields (default {RENDER_K}, or as many as a smaller mesh has "
        "vertices)",
    )
    rend.add_argument("--cut", help="tets: x, y or z[:fraction], draw the mesh cut there")
    rend.add_argument("--no-spectrum", action="store_true", help="leave out the spectrum plot")
    rend.add_argument("--cmap", help="matplotlib colour map (default viridis; evec: coolwarm)")
    rend.add_argument("--elev", type=float, default=20.0, help="camera elevation, degrees")
    rend.add_argument("--azim", type=float, default=-60.0, help="camera azimuth, degrees")
    rend.add_argument(
        "--up", default="y", choices=["x", "y", "z"], help="vertical axis (default y)"
    )
    comp = sub.add_parser(
        "compile",
        help="compile the numba kernels into their on-disk cache (once, after installing)",
        description="Compile every numba kernel that the library's calls use, for the "
        "signatures they use, into numba's on-disk cache, so that later processes load them "
        "(about 0.4 s for a first compute_operators) instead of compiling on first use (5-8 s "
        "on one core).",
    )
    comp.add_argument(
        "--quiet", action="store_true", help="no progress bar, no per-kernel times: the total only"
    )
    return parser


def _compile(args: argparse.Namespace) -> int:
    from .warmup import compile_kernels

    seconds = compile_kernels(progress=not args.quiet)
    if not args.quiet:
        for name, s in seconds.items():
            print(f"{s:7.1f} s  {name}")
    print(f"numba kernels compiled or loaded in {sum(seconds.values()):.1f} s (cached on disk)")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    command = args.command or "info"
    try:
        _check_args(args)
        if command == "info":
            return _info(getattr(args, "mesh", None))
        if command == "features":
            return _features(args)
        if command == "compile":
            return _compile(args)
        return _render(args)
    except (OSError, ValueError) as err:  # OSError: a missing file, an --out that cannot be made
        print(f"torchcotan: {err}", file=sys.stderr)
        return 2
