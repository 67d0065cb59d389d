"""Operators through multi-worker DataLoaders, and training across processes with DDP (gloo)."""

from __future__ import annotations

import os
from pathlib import Path

import torch
import torch.distributed as dist
import torch.multiprocessing as mp
from conftest import kuhn_mesh
from torch.utils.data import DataLoader, Dataset

import torchcotan as tc


class _Meshes(Dataset):  # type: ignore[type-arg]
    """Jittered grids (triangles and tets); operators computed in the worker, through the cache."""

    def __init__(self, cache: Path) -> None:
        self.cache = cache

    def __len__(self) -> int:
        return 6

    def __getitem__(self, i: int) -> tuple[int, tc.Operators]:
        verts, simplices = kuhn_mesh(2 + i % 2, k=3, jitter=0.2, seed=i)
        return i, tc.compute_operators(verts, simplices, k=8, cache_dir=self.cache)


def test_operators_through_multiworker_dataloader(tmp_path: Path) -> None:
    loader = DataLoader(_Meshes(tmp_path), batch_size=2, num_workers=2, collate_fn=list)
    seen = {}
    for batch in loader:
        for i, ops in batch:
            seen[i] = ops
    assert sorted(seen) == list(range(6))
    for i, ops in seen.items():
        verts, simplices = kuhn_mesh(2 + i % 2, k=3, jitter=0.2, seed=i)
        ref = tc.compute_operators(verts, simplices, k=8)
        torch.testing.assert_close(ops.evals, ref.evals)
        torch.testing.assert_close(ops.L_values, ref.L_values)
    assert len(list(tmp_path.glob("*.pt"))) == 6


class _Net(torch.nn.Module):
    def __init__(self) -> None:
        super().__init__()
        self.lift = torch.nn.Linear(3, 8)
        self.diffusion = tc.nn.LearnedDiffusion(8, init_time=1e-2)
        self.out = torch.nn.Linear(8, 1)

    def forward(self, x: torch.Tensor, ops: tc.Operators) -> torch.Tensor:
        return self.out(torch.relu(self.diffusion(self.lift(x), ops)))


def _worker(rank: int, world: int, store: str, results: str) -> None:
    dist.init_process_group("gloo", init_method=f"file://{store}", rank=rank, world_size=world)
    torch.manual_seed(0)
    model = torch.nn.parallel.DistributedDataParallel(_Net().double())
    verts, faces = kuhn_mesh(2, k=5, jitter=0.2, seed=rank)
    verts3 = torch.cat([verts, torch.zeros(verts.shape[0], 1, dtype=verts.dtype)], 1)
    ops = tc.compute_operators(verts3, faces, k=12)
    target = torch.sin(3 * verts[:, :1]) * torch.cos(2 * verts[:, 1:2])
    opt = torch.optim.Adam(model.parameters(), lr=1e-2)
    losses = []
    for _ in range(40):
        opt.zero_grad()
        loss = (model(verts3, ops) - target).pow(2).mean()
        loss.backward()
        opt.step()
        losses.append(float(loss))
    grads = torch.cat([p.grad.flatten() for p in model.parameters()])
    gathered = [torch.zeros_like(grads) for _ in range(world)]
    dist.all_gather(gathered, grads)
    torch.save({"losses": losses, "grads": gathered}, os.path.join(results, f"{rank}.pt"))
    # both ranks done before either tears down: a rank that destroyed the group and exited
    # while the other's gloo thread still talked to it aborted that process (SIGABRT,
    # "terminate called without an active exception", once in a full test run)
    dist.barrier()
    dist.destroy_process_group()


def test_distributed_data_parallel_training(tmp_path: Path) -> None:
    mp.spawn(_worker, args=(2, str(tmp_path / "store"), str(tmp_path)), nprocs=2, join=True)
    out = [torch.load(tmp_path / f"{r}.pt") for r in range(2)]
    for r in range(2):
        g0, g1 = out[r]["grads"]
        torch.testing.assert_close(g0, g1)  # DDP averaged the gradients of the two ranks
        losses = out[r]["losses"]
        assert losses[-1] < 0.5 * losses[0]
