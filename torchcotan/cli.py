"""The command line: ``torchcotan info [MESH]`` (the bundled sample mesh when MESH is omitted)."""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Sequence

import torch

from .io import load_mesh, sample_mesh_path
from .simplex_mesh import SimplexMesh


def _info(path: str | None) -> int:
    source = path or str(sample_mesh_path())
    verts, simplices = load_mesh(source)
    t0 = time.perf_counter()
    mesh = SimplexMesh(simplices, verts.shape[0])
    t_topology = time.perf_counter() - t0
    t0 = time.perf_counter()
    L = mesh.cotan_laplacian(verts)
    t_values = time.perf_counter() - t0
    w = mesh.cotan_weights(verts)
    vol = mesh.simplex_volumes(verts)
    n, m = mesh.n, verts.shape[1]
    v = verts.clone().requires_grad_(True)
    (grad,) = torch.autograd.grad(mesh.simplex_volumes(v).sum(), v)
    LV = mesh.apply_laplacian(verts, verts)
    identity_err = float((grad - LV).abs().max() / LV.abs().max().clamp_min(1e-300))
    print(f"mesh            {source}{'  (bundled sample)' if path is None else ''}")
    print(f"dimension       n = {n} simplices in R^{m}")
    print(
        f"counts          {mesh.num_verts} vertices, {mesh.num_edges} edges, {mesh.num_simplices} simplices"
    )
    print(
        f"boundary        {mesh.boundary_faces.shape[0]} faces, {int(mesh.boundary_vertices.sum())} vertices"
    )
    print(
        f"total volume    {float(vol.sum()):.6g}   (degenerate simplices: {int((vol == 0).sum())})"
    )
    print(
        f"cotan weights   min {float(w.min()):.4g}, max {float(w.max()):.4g}, negative: {int((w < 0).sum())}"
    )
    print(
        f"L               {L.shape[0]} x {L.shape[1]}, {L._nnz()} stored entries, positive semidefinite"
    )
    print(f"eq. (1)         |grad vol - L verts| / |L verts| = {identity_err:.2e}")
    print(f"timing          topology {t_topology * 1e3:.1f} ms, values {t_values * 1e3:.1f} ms")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="torchcotan", description="The n-dimensional cotan Laplacian."
    )
    sub = parser.add_subparsers(dest="command")
    info = sub.add_parser("info", help="dimension, counts, boundary, volume, weights of a mesh")
    info.add_argument("mesh", nargs="?", help="a mesh file (default: the bundled sample, spot)")
    args = parser.parse_args(argv)
    if args.command in (None, "info"):
        try:
            return _info(getattr(args, "mesh", None))
        except (FileNotFoundError, ValueError) as err:
            print(f"torchcotan: {err}", file=sys.stderr)
            return 2
    parser.error(f"unknown command {args.command!r}")
    return 2
