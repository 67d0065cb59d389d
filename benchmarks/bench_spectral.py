"""Eigenpairs and shifted solves: torchcotan beside scipy, in one process.

    python benchmarks/bench_spectral.py            # icosphere with 164k vertices, k = 128
    python benchmarks/bench_spectral.py --quick    # 10k vertices, k = 32
    python benchmarks/bench_spectral.py --arpack   # also: ARPACK with the same Cholesky factor

Targets (issue 3): 128 eigenpairs in <= 0.5x the time of scipy ``eigsh(L, k, M, sigma=-1e-8)``;
also reported: factorisation + 128 right-hand sides of ``(M + t L) X = B`` against scipy ``splu``.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as sla
import torch
import trimesh

import torchcotan as tc


def _arpack_with_cholespy(L: sp.csr_matrix, M: sp.csr_matrix, k: int) -> np.ndarray:
    """laplacian_eigs' fallback (its method before the block solver): ARPACK, one RHS a solve."""
    from torchcotan.linalg.eigsh import arpack_eigsh, shift_invert_solver

    sigma, solve = shift_invert_solver(L, M)
    return arpack_eigsh(L, M, k, sigma, solve)[0]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    parser.add_argument(
        "--arpack",
        action="store_true",
        help="also time ARPACK shift-invert with torchcotan's Cholesky factor (the fallback)",
    )
    args = parser.parse_args()
    sphere = trimesh.creation.icosphere(subdivisions=5 if args.quick else 7)
    k = 32 if args.quick else 128
    verts = torch.tensor(sphere.vertices)
    faces = torch.from_numpy(sphere.faces.astype(np.int64))
    mesh = tc.SimplexMesh(faces)
    Lt, Mt = mesh.cotan_laplacian(verts), mesh.mass_matrix(verts)
    rows, cols = Lt.indices().numpy()
    L = sp.csr_matrix((Lt.values().numpy(), (rows, cols)), shape=Lt.shape)
    M = sp.diags(Mt.values().numpy()).tocsr()
    print(f"icosphere: {verts.shape[0]} vertices, k = {k}")

    t0 = time.perf_counter()
    ref, _ = sla.eigsh(L, k=k, M=M, sigma=-1e-8)
    t_scipy = time.perf_counter() - t0
    t0 = time.perf_counter()
    evals, _ = tc.laplacian_eigs(verts, faces, k=k)
    t_tc = time.perf_counter() - t0
    err = np.abs(np.sort(ref) - evals.numpy()).max()
    print(f"  scipy eigsh(L, k, M, sigma=-1e-8)   {t_scipy:8.2f} s")
    print(f"  torchcotan laplacian_eigs           {t_tc:8.2f} s   {t_tc / t_scipy:.2f}x scipy")
    print(
        f"  max |eigenvalue difference|         {err:.2e}   {err / np.abs(ref).max():.1e} relative"
    )
    if args.arpack:
        t0 = time.perf_counter()
        evals_arpack = _arpack_with_cholespy(L, M, k)
        t_arpack = time.perf_counter() - t0
        err = np.abs(np.sort(ref) - evals_arpack).max()
        print(
            f"  ARPACK, Cholesky factor (fallback)  {t_arpack:8.2f} s   {t_arpack / t_scipy:.2f}x scipy"
        )
        print(f"  max |eigenvalue difference|         {err:.2e}")

    t = 1e-3
    B = np.random.default_rng(0).normal(size=(verts.shape[0], 128))
    A = (M + t * L).tocsc()
    t0 = time.perf_counter()
    X_ref = sla.splu(A).solve(B)
    t_splu = time.perf_counter() - t0
    t0 = time.perf_counter()
    X = mesh.solve_shifted(verts, torch.from_numpy(B), t)
    t_chol = time.perf_counter() - t0
    t0 = time.perf_counter()
    mesh.solve_shifted(verts, torch.from_numpy(B), t)
    t_again = time.perf_counter() - t0
    print(f"  scipy splu factor + 128 solves      {t_splu:8.2f} s")
    print(f"  torchcotan solve_shifted, same      {t_chol:8.2f} s   {t_chol / t_splu:.2f}x scipy")
    print(f"  ... again (cached factorisation)    {t_again:8.2f} s   {t_again / t_splu:.2f}x scipy")
    print(f"  max |X difference|                  {np.abs(X.numpy() - X_ref).max():.2e}")


if __name__ == "__main__":
    main()
