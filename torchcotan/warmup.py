"""Compile the numba kernels ahead of time into numba's on-disk cache (``torchcotan compile``).

A kernel is compiled the first time a process calls it with a new signature and then cached on
disk by numba (``__pycache__`` beside the sources, or ``NUMBA_CACHE_DIR``), so every later
process loads it in milliseconds. In a fresh environment the first ``compute_operators`` would
otherwise spend 5-8 s compiling (one core here; 4 s on a faster one), and the first training
step of a network 1-6 s more. ``compile_kernels`` makes every library call that reaches a numba
kernel once, on tiny meshes, for each signature the library uses (float32 and float64 fields,
every simplex kind with an unrolled kernel, the robust and intrinsic paths, the network's fused
layers, and their parallel twins where numba runs several threads): run it once after
installing, as the README's set-up commands do, or in a container image's build step. Numba
keys its cache on the source files and the CPU: a changed source or another CPU model compiles
again (nothing is ever loaded stale).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager

import numba
import torch

from . import nn as tcnn
from ._backend import use_backend
from .functional import (
    compute_operators,
    cotan_laplacian,
    cotan_laplacian_intrinsic,
    laplacian_smoothing,
    robust_laplacian,
    simplex_gradients,
    simplex_volumes,
    squared_edge_lengths,
)
from .kernels import numba_cpu
from .linalg.block_eigs import sparse_times_dense


def _surface() -> tuple[torch.Tensor, torch.Tensor]:
    """An icosahedron subdivided once and stretched: 42 vertices, 80 triangles in R^3."""
    import trimesh

    mesh = trimesh.creation.icosphere(subdivisions=1)
    verts = torch.tensor(mesh.vertices, dtype=torch.float64) * torch.tensor([1.0, 0.8, 1.2])
    return verts, torch.tensor(mesh.faces, dtype=torch.int64)


def _tets() -> tuple[torch.Tensor, torch.Tensor]:
    """Two cubes, each split into 6 tetrahedra around its diagonal (12 vertices)."""
    grid = torch.tensor(
        [[x, y, z] for z in (0.0, 1.0) for y in (0.0, 1.0) for x in (0.0, 1.0, 2.0)],
        dtype=torch.float64,
    )
    cube = [[0, 1, 3, 7], [0, 1, 5, 7], [0, 2, 3, 7], [0, 2, 6, 7], [0, 4, 5, 7], [0, 4, 6, 7]]
    corners = [[0, 1, 3, 4, 6, 7, 9, 10], [1, 2, 4, 5, 7, 8, 10, 11]]  # (x, y, z) bit order
    tets = [[c[i] for i in t] for c in corners for t in cube]
    jitter = torch.linspace(0.0, 0.05, grid.numel(), dtype=torch.float64).reshape(grid.shape)
    return grid + jitter, torch.tensor(tets, dtype=torch.int64)


def _curve() -> tuple[torch.Tensor, torch.Tensor]:
    """A closed polygon of 12 edges in R^3."""
    t = torch.linspace(0, 6.0, 13, dtype=torch.float64)[:-1]
    verts = torch.stack([t.cos(), t.sin(), 0.1 * t], 1)
    edges = torch.stack([torch.arange(12), (torch.arange(12) + 1) % 12], 1)
    return verts, edges


def _operators() -> None:
    for verts, simplices in (_surface(), _tets(), _curve()):
        compute_operators(verts, simplices, k=4)
        compute_operators(verts, simplices, k=4, kind="full")
    verts, faces = _surface()
    compute_operators(verts, faces, k=4, robust=True)
    # a quad split along its long diagonal: the intrinsic Delaunay flips have work to do
    quad = torch.tensor([[0.0, 0, 0], [1, -0.1, 0], [2, 0, 0], [1, 0.1, 0.05]], dtype=torch.float64)
    compute_operators(quad, torch.tensor([[0, 1, 2], [0, 2, 3]]), k=2, robust=True)
    compute_operators(verts[:, :2], faces[:8], k=3)  # flat triangles in R^2
    # the eigensolvers' sparse-dense product (meshes above the dense solver's size)
    ops = compute_operators(verts, faces, k=2, gradients=False)
    sparse_times_dense(ops.pattern.scipy(ops.L_values), verts.numpy())


def _differentiable() -> None:
    """Laplacians, volumes and gradients with their hand-written backward passes."""
    for dtype in (torch.float32, torch.float64):
        for verts, simplices in (_surface(), _tets(), _curve()):
            v = verts.to(dtype).requires_grad_()
            L = cotan_laplacian(v, simplices)
            loss = (
                torch.sparse.mm(L, v.detach()).square().sum() + simplex_volumes(v, simplices).sum()
            )
            loss = loss + simplex_gradients(v, simplices, v.detach()).square().sum()
            loss.backward()
            sq = squared_edge_lengths(verts.to(dtype), simplices).requires_grad_()
            torch.sparse.mm(cotan_laplacian_intrinsic(sq, simplices), v.detach()).sum().backward()
        verts, faces = _surface()
        v = verts.to(dtype).requires_grad_()
        L, M = robust_laplacian(v, faces)
        (torch.sparse.mm(L, v.detach()).sum() + M.coalesce().values().sum()).backward()
        for method in ("explicit", "implicit", "taubin"):
            laplacian_smoothing(verts.to(dtype), faces, method, step=1e-3)


def _networks() -> None:
    """A training step of DiffusionNet (fused layers, dropout 0.5) per dtype, simplex kind and
    diffusion method."""
    for verts, simplices in (_surface(), _tets(), _curve()):
        ops64 = compute_operators(verts, simplices, k=4)
        for dtype in (torch.float32, torch.float64):
            ops = ops64.to(dtype)
            for method in ("spectral", "implicit"):
                net = tcnn.DiffusionNet(
                    3, 2, C_width=8, N_block=1, diffusion_method=method, outputs_at="faces"
                ).to(dtype)
                net(verts.to(dtype), ops).square().sum().backward()
            packed = tcnn.DiffusionNet(3, 2, C_width=8, N_block=1, outputs_at="global_mean")
            packed = packed.to(dtype)
            packed(torch.cat([verts, verts]).to(dtype), [ops, ops]).sum().backward()


@contextmanager
def _parallel_kernels(threads: int) -> Iterator[None]:
    """numba's parallel kernels for any input size, on ``threads`` torch threads (both restored
    after)."""
    before_threads, before_work = torch.get_num_threads(), numba_cpu.PARALLEL_WORK
    torch.set_num_threads(threads)
    numba_cpu.PARALLEL_WORK = 0
    try:
        yield
    finally:
        numba_cpu.PARALLEL_WORK = before_work
        torch.set_num_threads(before_threads)


def _parallel_networks() -> None:
    """The network steps with the parallel twins of their kernels, which training on a mesh of a
    dataset's size (a 1,500 x 64 field is above ``PARALLEL_WORK``) runs on several threads."""
    with _parallel_kernels(2):
        _networks()


STEPS: dict[str, Callable[[], None]] = {
    "operators (surfaces, tets, curves; robust, full mass)": _operators,
    "Laplacians, volumes and gradients with their backward passes": _differentiable,
    "DiffusionNet training steps (float32, float64)": _networks,
}


def compile_kernels(progress: bool = True) -> dict[str, float]:
    """Compile (or load) every numba kernel the library's calls use, for the signatures they
    use, so that numba caches them on disk; returns the seconds each step took (about 43 s in
    all on two cores here, well under a second once cached).

    These are the serial kernels, which every call on one torch thread runs, and every call on
    inputs below ``kernels.numba_cpu.PARALLEL_WORK`` items on any number of threads; and, where
    numba may run more than one thread, the parallel twins of the network's kernels, which a
    training step on a dataset's meshes reaches with torch's default threads (about 9 s more).
    Other parallel twins (large meshes on several threads: topology, assembly, the Laplacian's
    backward) compile on their first use, 1.5-6 s each, and are cached the same way.
    """
    from tqdm.auto import tqdm

    steps = dict(STEPS)
    if numba.config.NUMBA_NUM_THREADS > 1:  # type: ignore[attr-defined]
        steps["DiffusionNet training steps, parallel kernels"] = _parallel_networks
    seconds: dict[str, float] = {}
    bar = tqdm(steps.items(), desc="compiling kernels", unit="step", disable=not progress)
    for name, step in bar:
        bar.set_postfix_str(name, refresh=True)
        t0 = time.perf_counter()
        with use_backend("numba"):  # whatever backend the caller's context chose
            step()
        seconds[name] = time.perf_counter() - t0
    return seconds
