"""nn.DiffusionNet beside a DiffusionNet-style pipeline written out here, in one process.

    python benchmarks/bench_network.py                 # the SHREC07 meshes of ../shared/data
    python benchmarks/bench_network.py --quick         # 16 meshes, one epoch
    python benchmarks/bench_network.py --meshes DIR    # another folder of meshes

Both sides run DiffusionNet's SHREC11 recipe (HKS input, C_width 64, 4 blocks, k = 128, Adam 1e-3,
one mesh a step) on one torch thread. The baseline follows DiffusionNet's published pipeline:
operators from potpourri3d's cotan L and vertex areas, scipy ``eigsh(L + 1e-8 I, k, M,
sigma=1e-8)`` and a gradient operator fitted per vertex in Python (least squares over the
outgoing edges in the tangent plane); the network with dense eigenbases, ``torch.sparse`` gradient
matrices and per-mesh steps. Targets (issue 9): an epoch <= 0.3x the baseline's, operators <= 0.25x
and <= 1 s at 20k vertices, a packed batch of 8 faster per mesh than one at a time. The
``fused=False`` row is the same network on torch's autograd graph (the fused Functions' gain).
"""

from __future__ import annotations

import argparse
import resource
import sys
import time
import warnings
from pathlib import Path

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as sla
import torch
import trimesh
from torch import nn

import torchcotan as tc
from torchcotan.cleaning import clean_mesh, normalize_volume
from torchcotan.io import MeshFileWarning, load_mesh

DATA = Path(__file__).resolve().parent.parent.parent / "shared" / "data" / "shrec07"
K = 128


# ----------------------------------------------------------------------------- the baseline
def baseline_operators(verts: np.ndarray, faces: np.ndarray, k: int = K) -> dict:
    """DiffusionNet's operator pipeline, as its paper and repository describe it."""
    import potpourri3d as pp3d

    eps = 1e-8
    L = pp3d.cotan_laplacian(verts, faces, denom_eps=1e-10)
    mass = pp3d.vertex_areas(verts, faces)
    mass += eps * np.mean(mass)
    evals, evecs = sla.eigsh(
        (L + eps * sp.identity(L.shape[0])).tocsc(), k=k, M=sp.diags(mass), sigma=eps
    )
    normals = trimesh.Trimesh(verts, faces, process=False).vertex_normals
    frames = _tangent_frames(normals)
    grad = _grad_per_vertex(verts, L.tocoo(), frames)
    return {
        "mass": mass,
        "evals": np.clip(evals, 0, None),
        "evecs": evecs,
        "gradX": np.real(grad).tocoo(),
        "gradY": np.imag(grad).tocoo(),
    }


def _tangent_frames(normals: np.ndarray) -> np.ndarray:
    x = np.where((np.abs(normals[:, :1]) < 0.9), [[1.0, 0, 0]], [[0, 1.0, 0]])
    x = x - (x * normals).sum(1, keepdims=True) * normals
    x /= np.linalg.norm(x, axis=1, keepdims=True)
    return np.stack([x, np.cross(normals, x), normals], 1)


def _grad_per_vertex(verts: np.ndarray, L: sp.coo_matrix, frames: np.ndarray) -> sp.csr_matrix:
    """Per vertex, the least-squares gradient from the edges to its neighbours in its tangent
    plane (a complex matrix: x + i y), one small solve per vertex in a Python loop."""
    V = verts.shape[0]
    neighbours: list[list[int]] = [[] for _ in range(V)]
    for i, j in zip(L.row, L.col, strict=True):
        if i != j:
            neighbours[i].append(j)
    rows, cols, vals = [], [], []
    for i in range(V):
        nb = neighbours[i]
        e = verts[nb] - verts[i]
        A = np.stack([e @ frames[i, 0], e @ frames[i, 1]], 1)  # (deg, 2)
        R = np.zeros((len(nb), len(nb) + 1))
        R[:, 0] = -1.0
        R[np.arange(len(nb)), np.arange(len(nb)) + 1] = 1.0
        sol = np.linalg.inv(A.T @ A + 1e-5 * np.eye(2)) @ A.T @ R
        coefs = sol[0] + 1j * sol[1]
        rows += [i] * (len(nb) + 1)
        cols += [i, *nb]
        vals += list(coefs)
    return sp.coo_matrix((vals, (rows, cols)), shape=(V, V)).tocsr()


class _BaselineBlock(nn.Module):
    def __init__(self, C: int) -> None:
        super().__init__()
        self.time = nn.Parameter(torch.zeros(C))
        self.A_re = nn.Linear(C, C, bias=False)
        self.A_im = nn.Linear(C, C, bias=False)
        self.mlp = nn.Sequential(
            nn.Linear(3 * C, C),
            nn.ReLU(),
            nn.Dropout(0.5),
            nn.Linear(C, C),
            nn.ReLU(),
            nn.Dropout(0.5),
            nn.Linear(C, C),
        )

    def forward(self, x: torch.Tensor, o: dict) -> torch.Tensor:
        coefs = o["evecs"].T @ (o["mass"][:, None] * x)
        t = self.time.clamp_min(1e-8)
        diffused = o["evecs"] @ (torch.exp(-o["evals"][:, None] * t[None, :]) * coefs)
        gx = torch.sparse.mm(o["gradX"], diffused)
        gy = torch.sparse.mm(o["gradY"], diffused)
        bx = self.A_re(gx) - self.A_im(gy)
        by = self.A_re(gy) + self.A_im(gx)
        features = torch.tanh(gx * bx + gy * by)
        return x + self.mlp(torch.cat([x, diffused, features], 1))


class BaselineNet(nn.Module):
    """DiffusionNet's architecture with dense eigenbases and torch.sparse gradient matrices."""

    def __init__(self, C_in: int, C_out: int, C: int = 64, blocks: int = 4) -> None:
        super().__init__()
        self.first = nn.Linear(C_in, C)
        self.blocks = nn.ModuleList(_BaselineBlock(C) for _ in range(blocks))
        self.last = nn.Linear(C, C_out)

    def forward(self, x: torch.Tensor, o: dict) -> torch.Tensor:
        h = self.first(x)
        for block in self.blocks:
            h = block(h, o)
        h = self.last(h)
        return (o["mass"][:, None] * h).sum(0) / o["mass"].sum()


def _torch_ops(o: dict) -> dict:
    def sparse(m: sp.coo_matrix) -> torch.Tensor:
        idx = torch.from_numpy(np.stack([m.row, m.col]).astype(np.int64))
        values = torch.from_numpy(m.data).float()
        return torch.sparse_coo_tensor(idx, values, m.shape, check_invariants=True).coalesce()

    return {
        "mass": torch.from_numpy(o["mass"]).float(),
        "evals": torch.from_numpy(o["evals"]).float(),
        "evecs": torch.from_numpy(o["evecs"]).float(),
        "gradX": sparse(o["gradX"]),
        "gradY": sparse(o["gradY"]),
    }


# ----------------------------------------------------------------------------- measuring
def _meshes(folder: Path, count: int | None) -> list[tuple[np.ndarray, np.ndarray]]:
    files = sorted(folder.glob("*.off"))[:count]
    out = []
    for f in files:
        with warnings.catch_warnings():  # repeated faces: the cleaning drops them
            warnings.simplefilter("ignore", MeshFileWarning)
            v, s = load_mesh(f)
        c = clean_mesh(v, s)  # both sides get the same cleaned, unit-area mesh
        v, _, _ = normalize_volume(c.verts, c.simplices)
        out.append((v.numpy(), c.simplices.numpy()))
    return out


def _hks(evals: torch.Tensor, evecs: torch.Tensor) -> torch.Tensor:
    t = torch.logspace(-2, 0, 16, dtype=evals.dtype)
    return tc.heat_kernel_signature(evals, evecs, t).clamp_min(1e-12).log()


def _peak_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--meshes", type=Path, default=DATA)
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--epochs", type=int, default=1)
    args = parser.parse_args()
    if not args.meshes.is_dir():
        sys.exit(f"no meshes at {args.meshes}: pass --meshes DIR (a folder of .off files)")
    torch.set_num_threads(1)
    meshes = _meshes(args.meshes, 16 if args.quick else None)
    V = np.mean([v.shape[0] for v, _ in meshes])
    print(f"{len(meshes)} meshes from {args.meshes}, mean {V:.0f} vertices, k = {K}, 1 thread")

    ours, theirs, t_ours, t_theirs = [], [], 0.0, 0.0
    for v, f in meshes:  # interleaved, so that load changes hit both sides alike
        t0 = time.perf_counter()
        ops = tc.compute_operators(torch.from_numpy(v), torch.from_numpy(f), k=K)
        t_ours += time.perf_counter() - t0
        t0 = time.perf_counter()
        base = baseline_operators(v, f)
        t_theirs += time.perf_counter() - t0
        ours.append(ops.to(dtype=torch.float32))
        theirs.append(_torch_ops(base))
    n = len(meshes)
    print("operators (L, M, k = 128 eigenpairs, gradient operator), per mesh:")
    print(
        f"  baseline (potpourri3d + scipy eigsh + per-vertex gradient fit)  {t_theirs / n:7.3f} s"
    )
    print(
        f"  torchcotan compute_operators                                   {t_ours / n:7.3f} s"
        f"   ({t_ours / t_theirs:.2f}x)"
    )

    sphere = trimesh.creation.uv_sphere(count=[100, 100])
    big_v = torch.tensor(sphere.vertices) * torch.tensor([1.0, 0.7, 1.3], dtype=torch.float64)
    big_f = torch.from_numpy(sphere.faces.astype(np.int64))
    calls = []
    for _ in range(2):  # the first call also pays for memory the process never had before
        t0 = time.perf_counter()
        tc.compute_operators(big_v, big_f, k=K)
        calls.append(time.perf_counter() - t0)
    print(
        f"  torchcotan at {big_v.shape[0]} vertices                                  "
        f"{calls[0]:7.3f} s   (again: {calls[1]:.3f} s)"
    )

    torch.manual_seed(0)
    labels = torch.arange(n) % 19
    xs_ours = [_hks(o.evals, o.evecs).float() for o in ours]
    xs_theirs = [_hks(o["evals"], o["evecs"]).float() for o in theirs]
    net = tc.nn.DiffusionNet(16, 19, C_width=64, N_block=4, outputs_at="global_mean")
    plain = tc.nn.DiffusionNet(16, 19, C_width=64, N_block=4, outputs_at="global_mean", fused=False)
    plain.load_state_dict(net.state_dict())
    base_net = BaselineNet(16, 19)
    t0 = time.perf_counter()
    packed = [tc.pack_operators(ours[j : j + 8]) for j in range(0, n, 8)]
    xs_packed = [torch.cat(xs_ours[j : j + 8]) for j in range(0, n, 8)]
    t_pack = time.perf_counter() - t0
    runs = {
        "baseline, one mesh a step": (base_net, xs_theirs, theirs, 1),
        "nn.DiffusionNet(fused=False), one mesh a step": (plain, xs_ours, ours, 1),
        "nn.DiffusionNet, one mesh a step": (net, xs_ours, ours, 1),
        "nn.DiffusionNet, packed batches of 8": (net, xs_packed, packed, 8),
    }
    times = {}
    print(f"one epoch, forward + backward + Adam step over {n} meshes (mean of {args.epochs}):")
    for name, (model, xs, ops_list, batch) in runs.items():
        opt = torch.optim.Adam(model.parameters(), lr=1e-3)
        model.train()
        t0 = time.perf_counter()
        for _ in range(args.epochs):
            for j, (x, o) in enumerate(zip(xs, ops_list, strict=True)):
                out = model(x, o)
                target = labels[j * batch : (j + 1) * batch]
                loss = torch.nn.functional.cross_entropy(out.reshape(-1, 19), target)
                opt.zero_grad()
                loss.backward()
                opt.step()
        times[name] = (time.perf_counter() - t0) / args.epochs
        ratio = times[name] / times["baseline, one mesh a step"]
        print(
            f"  {name:<46} {times[name]:7.2f} s   ({ratio:.2f}x)   "
            f"{times[name] / n * 1e3:6.1f} ms per mesh"
        )
    print(
        f"  (packing the batches once, as a DataLoader's collate_fn would: {t_pack / n * 1e3:.1f} ms per mesh)"
    )
    print(f"peak memory (max RSS) {_peak_mb():.0f} MB")


if __name__ == "__main__":
    main()
