"""torchcotan beside libigl, gpytoolbox, scikit-fem, PyTorch Geometric and plain torch, in one process.

Meshes: an icosphere with 1.3M triangles, a Kuhn cube grid with 1M tetrahedra, and Delaunay meshes
of random points in 4D and 5D with about 100k simplices. Times are the best of ``--repeat`` runs,
in float64, and every ratio is to libigl's ``cotmatrix`` on the same mesh in this run.

    python benchmarks/bench_laplacian.py            # the full set (a few minutes on 2 cores)
    python benchmarks/bench_laplacian.py --quick    # smaller meshes, a smoke test

Targets (issue 2): full assembly <= 0.5x libigl; values-only recompute with SimplexMesh <= 0.1x;
Dirichlet energy forward + backward w.r.t. verts on the tets <= 0.5x with <= 1 GB peak extra
memory; 4D and 5D >= 1M simplices per second values-only.
"""

from __future__ import annotations

import argparse
import json
import math
import multiprocessing as mp
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch

import torchcotan as tc
from torchcotan import meshes


def best_time(fn: Callable[[], Any], repeat: int) -> float:
    fn()  # warm-up: numba compilation, allocator
    best = math.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def icosphere(subdivisions: int) -> tuple[np.ndarray, np.ndarray]:
    import trimesh

    s = trimesh.creation.icosphere(subdivisions=subdivisions)
    return np.asarray(s.vertices, dtype=np.float64), np.asarray(s.faces, dtype=np.int64)


def kuhn_grid(k: int, n: int = 3) -> tuple[np.ndarray, np.ndarray]:
    verts, simplices = meshes.kuhn_grid(n, k, jitter=0.2)
    return verts.numpy(), simplices.numpy()


def delaunay(n: int, target: int) -> tuple[np.ndarray, np.ndarray]:
    from scipy.spatial import Delaunay

    rng = np.random.default_rng(n)
    points = max(n + 2, 200)
    while True:
        pts = rng.uniform(size=(points, n))
        simplices = Delaunay(pts).simplices
        if simplices.shape[0] >= target:
            return pts, simplices.astype(np.int64)
        points = int(points * 1.3 * target / simplices.shape[0]) + 1


def plain_torch_laplacian(verts: torch.Tensor, simplices: torch.Tensor) -> torch.Tensor:
    """The textbook vectorised build: K = V G^{-1} by batched inverse, then sparse coalesce."""
    n = simplices.shape[1] - 1
    p = verts[simplices]
    E = p[:, 1:] - p[:, :1]
    G = E @ E.transpose(1, 2)
    vol = torch.linalg.det(G).clamp_min(0).sqrt() / math.factorial(n)
    K = vol[:, None, None] * torch.linalg.inv(G)
    D = torch.cat([-torch.ones(n, 1, dtype=verts.dtype), torch.eye(n, dtype=verts.dtype)], 1)
    Kfull = D.T @ K @ D
    k = n + 1
    rows = simplices[:, :, None].expand(-1, k, k).reshape(-1)
    cols = simplices[:, None, :].expand(-1, k, k).reshape(-1)
    V = verts.shape[0]
    return torch.sparse_coo_tensor(
        torch.stack([rows, cols]), Kfull.reshape(-1), (V, V), check_invariants=False
    ).coalesce()


def _peers(name: str, V: np.ndarray, S: np.ndarray) -> dict[str, Callable[[], Any]]:
    peers: dict[str, Callable[[], Any]] = {}
    n = S.shape[1] - 1
    import igl

    if n in (2, 3):
        peers["libigl cotmatrix"] = lambda: igl.cotmatrix(V, S)
    if n == 2:
        try:
            import gpytoolbox

            peers["gpytoolbox cotangent_laplacian"] = lambda: gpytoolbox.cotangent_laplacian(V, S)
        except ImportError:
            pass
        try:
            from torch_geometric.utils import get_mesh_laplacian

            pos, face = torch.from_numpy(V), torch.from_numpy(S.T.copy())
            peers["torch-geometric get_mesh_laplacian"] = lambda: get_mesh_laplacian(pos, face)
        except ImportError:
            pass
    if n == 3 or (n == 2 and V.shape[1] == 2):
        try:
            import skfem
            from skfem.models.poisson import laplace

            mesh = skfem.MeshTet(V.T.copy(), S.T.copy())
            basis = skfem.Basis(mesh, skfem.ElementTetP1())
            peers["scikit-fem P1 laplace"] = lambda: laplace.assemble(basis)
        except ImportError:
            pass
    Vt, St = torch.from_numpy(V), torch.from_numpy(S)
    peers["plain torch (batched inv + coalesce)"] = lambda: plain_torch_laplacian(Vt, St)
    return peers


def _status_kb(field: str) -> int:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith(field + ":"):
            return int(line.split()[1])
    raise RuntimeError(f"{field} not in /proc/self/status")


def _dirichlet_memory(args: tuple[np.ndarray, np.ndarray]) -> tuple[float, float]:
    """Peak extra resident memory (GB) of one forward + backward, in a fresh process; its time.

    The kernels are compiled on a small mesh first; then, with the inputs and the SimplexMesh in
    memory, the kernel's peak-RSS counter is reset (Linux: /proc/self/clear_refs) so that the peak
    read afterwards (VmHWM) minus the resident size before (VmRSS) is what the evaluation adds.
    """
    V, S = args
    small_v, small_s = kuhn_grid(2)
    warm = torch.from_numpy(small_v).requires_grad_(True)
    tc.SimplexMesh(torch.from_numpy(small_s)).dirichlet_energy(warm, warm.detach()).backward()
    verts = torch.from_numpy(V).requires_grad_(True)
    mesh = tc.SimplexMesh(torch.from_numpy(S))
    X = torch.from_numpy(V).clone()
    Path("/proc/self/clear_refs").write_text("5")
    base = _status_kb("VmRSS")
    t0 = time.perf_counter()
    mesh.dirichlet_energy(verts, X).backward()
    elapsed = time.perf_counter() - t0
    return (_status_kb("VmHWM") - base) / 1024**2, elapsed


def run(quick: bool, repeat: int, only: str | None = None) -> dict[str, Any]:
    makers: dict[str, Callable[[], tuple[np.ndarray, np.ndarray]]] = {
        "icosphere (triangles)": lambda: icosphere(6 if quick else 8),
        "Kuhn grid (tets)": lambda: kuhn_grid(20 if quick else 55),
        "Delaunay 4D": lambda: delaunay(4, 10_000 if quick else 100_000),
        "Delaunay 5D": lambda: delaunay(5, 10_000 if quick else 100_000),
    }
    meshes = {
        name: make()
        for name, make in makers.items()
        if only is None or only.lower() in name.lower()
    }
    return {name: bench_mesh(name, V, S, repeat) for name, (V, S) in meshes.items()}


def bench_mesh(name: str, V: np.ndarray, S: np.ndarray, repeat: int) -> dict[str, Any]:
    Vt, St = torch.from_numpy(V), torch.from_numpy(S)
    row: dict[str, Any] = {"verts": V.shape[0], "simplices": S.shape[0], "n": S.shape[1] - 1}
    print(f"\n{name}: {V.shape[0]} vertices, {S.shape[0]} simplices (n = {S.shape[1] - 1})")
    times = {peer: best_time(fn, repeat) for peer, fn in _peers(name, V, S).items()}
    mesh = tc.SimplexMesh(St)
    Vg = Vt.clone().requires_grad_(True)

    def energy_fwd_bwd() -> None:
        Vg.grad = None
        mesh.dirichlet_energy(Vg, Vt).backward()

    times["torchcotan cotan_laplacian (from scratch)"] = best_time(
        lambda: tc.cotan_laplacian(Vt, St), repeat
    )
    times["torchcotan SimplexMesh(...) topology only"] = best_time(
        lambda: tc.SimplexMesh(St), repeat
    )
    times["torchcotan SimplexMesh.cotan_laplacian (values only)"] = best_time(
        lambda: mesh.cotan_laplacian(Vt), repeat
    )
    times["torchcotan dirichlet_energy forward + backward"] = best_time(energy_fwd_bwd, repeat)
    ref = times.get("libigl cotmatrix")
    width = max(len(k) for k in times)
    for label, t in times.items():
        ratio = f"{t / ref:6.3f}x libigl" if ref else ""
        print(f"  {label:<{width}}  {t * 1e3:9.1f} ms  {ratio}")
    rate = S.shape[0] / times["torchcotan SimplexMesh.cotan_laplacian (values only)"]
    print(f"  values-only throughput: {rate / 1e6:.2f} M simplices/s")
    row["times_s"] = times
    row["values_only_simplices_per_s"] = rate
    if S.shape[1] == 4:
        with mp.get_context("spawn").Pool(1) as pool:
            extra_gb, _ = pool.apply(_dirichlet_memory, ((V, S),))
        print(f"  dirichlet_energy forward + backward: peak extra memory {extra_gb:.3f} GB")
        row["dirichlet_peak_extra_gb"] = extra_gb
    return row


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="small meshes (a smoke test)")
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--json", type=Path, help="also write the results here")
    parser.add_argument("--only", help="run the meshes whose name contains this (e.g. tets)")
    args = parser.parse_args()
    print(
        f"torch {torch.__version__}, {torch.get_num_threads()} threads, python {sys.version.split()[0]}"
    )
    results = run(args.quick, args.repeat, args.only)
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(results, indent=2))


if __name__ == "__main__":
    main()
