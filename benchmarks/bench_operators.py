"""compute_operators beside DiffusionNet's scipy precompute pipeline, in one process.

    python benchmarks/bench_operators.py             # all SHREC07 meshes; 5k, 20k, 100k surfaces and tets
    python benchmarks/bench_operators.py --quick     # 6 SHREC07 meshes, a 5k surface and tet mesh, k = 16
    python benchmarks/bench_operators.py --threads   # also: 2 threads against 1
    python benchmarks/bench_operators.py --first-call --features   # fresh-cache start; the CLI
    python benchmarks/bench_operators.py --sizes 5000 20000       # other sizes than 5k, 20k, 100k

The baseline is DiffusionNet's spectral precompute: potpourri3d's ``cotan_laplacian`` and
``vertex_areas`` (for tets, scikit-fem's P1 stiffness and row-summed mass, as no DiffusionNet
tool builds them), then ``scipy.sparse.linalg.eigsh(L + 1e-8 I, k, M, sigma=1e-8)``. torchcotan's
side is ``compute_operators(verts, simplices, k)`` with everything the network needs: mass, L,
eigenpairs and the per-vertex gradient operator. Both run on one thread (torch, numba and BLAS),
interleaved mesh by mesh, so that a machine's load hits both alike; both sides' eigenvalues are
compared (the run fails where they disagree). Targets (issue 11): torchcotan <= 0.25x at every
size and k, its slowest mesh within 3x of its median, 2 threads never slower than 1, the
``features`` CLI at >= 8 meshes/s on SHREC07 with 2 workers, the first call in a fresh
environment waiting <= 5 s for compilation.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
import warnings
from collections import Counter
from pathlib import Path

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as sla
import torch
from threadpoolctl import threadpool_limits

import torchcotan as tc
from torchcotan.cleaning import clean_mesh, normalize_volume
from torchcotan.io import load_mesh

SHARED = Path(__file__).resolve().parent.parent.parent / "shared" / "data"
EPS = 1e-8
Mesh = tuple[str, np.ndarray, np.ndarray]


# ----------------------------------------------------------------------------- the baseline
def baseline_matrices(verts: np.ndarray, simplices: np.ndarray) -> tuple[sp.csr_matrix, np.ndarray]:
    """The baseline's L (positive semidefinite) and lumped masses."""
    if simplices.shape[1] == 3:
        import potpourri3d as pp3d

        return pp3d.cotan_laplacian(verts, simplices, denom_eps=1e-10), pp3d.vertex_areas(
            verts, simplices
        )
    import skfem
    from skfem.models import laplace, mass

    mesh = skfem.MeshTet(verts.T.copy(), simplices.T.copy())
    basis = skfem.Basis(mesh, skfem.ElementTetP1())
    L = laplace.assemble(basis).tocsr()
    return L, np.asarray(mass.assemble(basis).sum(axis=1)).ravel()


def baseline_operators(
    verts: np.ndarray, simplices: np.ndarray, k: int
) -> tuple[np.ndarray, np.ndarray]:
    """DiffusionNet's spectral precompute; returns the eigenvalues and how far its regularisation
    (``+ 1e-8`` on L's diagonal and ``1e-8`` of the mean on the masses, absolute amounts meant
    for meshes of unit area) may move each of them."""
    L, m = baseline_matrices(verts, simplices)
    m = m + EPS * np.mean(m)
    evals, _ = sla.eigsh((L + EPS * sp.identity(L.shape[0])).tocsc(), k=k, M=sp.diags(m), sigma=EPS)
    evals = np.sort(evals)
    moved = EPS * (1.0 + np.abs(evals) * np.mean(m)) / np.min(m)
    return evals, moved


# ----------------------------------------------------------------------------- the meshes
def shrec_meshes(count: int | None) -> list[Mesh]:
    folder = SHARED / "shrec07"
    files = sorted(folder.glob("*.off"))[:count]
    if not files:
        sys.exit(f"no SHREC07 meshes at {folder} (../shared/data/shrec07 beside the checkout)")
    out = []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for f in files:
            v, s = load_mesh(f)
            c = clean_mesh(v, s)  # both sides get the same cleaned, unit-area mesh
            v, _, _ = normalize_volume(c.verts, c.simplices)
            out.append((f.stem, v.numpy(), c.simplices.numpy()))
    return out


def _source_surface() -> tuple[np.ndarray, np.ndarray]:
    path = SHARED / "surfaces" / "bunny.off"
    if not path.exists():
        sys.exit(f"no surface at {path} (../shared/data/surfaces beside the checkout)")
    v, s = load_mesh(path)
    return v.numpy().astype(np.float64), s.numpy()


def surface_of_size(target: int) -> Mesh:
    """The bunny, subdivided past ``target`` vertices and simplified back to about it."""
    import fast_simplification
    import trimesh

    v, f = _source_surface()
    while v.shape[0] < 1.3 * target:
        v, f = trimesh.remesh.subdivide(v, f)
    ratio = 1.0 - target / v.shape[0]
    v, f = fast_simplification.simplify(v, f, target_reduction=ratio)
    c = clean_mesh(torch.from_numpy(v), torch.from_numpy(f.astype(np.int64)))
    v, _, _ = normalize_volume(c.verts, c.simplices)
    return f"surface {v.shape[0]}", v.numpy(), c.simplices.numpy()


def tets_of_size(target: int) -> Mesh:
    """A quality tetrahedralisation (TetGen) of the bunny's volume with about ``target`` vertices
    (its surface first simplified or refined to about ``2 target^(2/3)`` vertices, the share of
    the boundary in a quality mesh)."""
    import tetgen

    boundary = int(2.0 * target ** (2.0 / 3.0))
    v, f = _source_surface()
    if boundary < 0.7 * v.shape[0]:
        _, v, f = surface_of_size(boundary)
    volume = abs(float(np.einsum("ij,ij->i", v[f[:, 0]], np.cross(v[f[:, 1]], v[f[:, 2]])).sum()))
    per_tet = volume / 6.0 / (2.0 * target)
    for _ in range(6):  # rescaling the size bound brings the count within 10%
        tv, tt, *_ = tetgen.TetGen(v, f).tetrahedralize(
            minratio=1.5, maxvolume=per_tet, fixedvolume=True
        )
        if abs(tv.shape[0] - target) < 0.1 * target:
            break
        per_tet *= (tv.shape[0] / target) ** 1.4
    return f"tets {tv.shape[0]}", tv.astype(np.float64), tt.astype(np.int64)


# ----------------------------------------------------------------------------- measuring
def _set_threads(n: int) -> None:
    torch.set_num_threads(n)
    try:
        import numba

        numba.set_num_threads(min(n, numba.config.NUMBA_NUM_THREADS))
    except ImportError:  # pragma: no cover
        pass


def _ours(verts: np.ndarray, simplices: np.ndarray, k: int) -> np.ndarray:
    """compute_operators (mass, L, eigenpairs, gradient operator); returns the eigenvalues."""
    ops = tc.compute_operators(torch.from_numpy(verts), torch.from_numpy(simplices), k=k)
    return ops.evals.numpy()


def _method(verts: np.ndarray, simplices: np.ndarray, k: int) -> str:
    """The solver generalized_eigsh tries first for this problem (its checks and fallbacks
    aside): from the size, k, L's entries per row and the connected components."""
    from torchcotan.linalg.eigsh import choose_method
    from torchcotan.topology import connected_components

    V = verts.shape[0]
    mesh = tc.SimplexMesh(torch.from_numpy(simplices), V)
    count, _ = connected_components(mesh.edges, V)
    return choose_method(V, k, mesh.pattern.nnz / V, count)


def compare(meshes: list[Mesh], k: int, label: str) -> dict:
    """Times both sides, interleaved; checks their eigenvalues agree."""
    t_ours, t_base, worst = [], [], 0.0
    methods: Counter[str] = Counter()
    for _name, v, s in meshes:
        t0 = time.perf_counter()
        ev_ours = _ours(v, s, k)
        t_ours.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        ev_base, moved = baseline_operators(v, s, k)
        t_base.append(time.perf_counter() - t0)
        methods[_method(v, s, k)] += 1
        # relative to the largest, beyond what the baseline's regularisation accounts for
        beyond = np.maximum(np.abs(ev_ours - ev_base) - moved, 0.0)
        worst = max(worst, float(beyond.max()) / max(float(ev_base[-1]), 1e-300))
    ours, base = np.array(t_ours), np.array(t_base)
    row = {
        "label": label,
        "meshes": len(meshes),
        "verts": int(np.mean([v.shape[0] for _, v, _ in meshes])),
        "k": k,
        "base": float(base.sum()),
        "ours": float(ours.sum()),
        "median": float(np.median(ours)),
        "slowest": float(ours.max()),
        "methods": ",".join(f"{m}:{c}" for m, c in sorted(methods.items())),
        "eval_diff": worst,
    }
    print(
        f"{label:<16} {row['meshes']:>4} {row['verts']:>7} {k:>4}  {row['base']:9.3f} "
        f"{row['ours']:9.3f}  {row['ours'] / row['base']:6.2f}x  {row['median']:8.4f} "
        f"{row['slowest'] / row['median']:6.1f}x  {worst:8.1e}  {row['methods']}",
        flush=True,
    )
    return row


def threads_check(meshes: list[Mesh], k: int) -> None:
    """compute_operators on 1 and on 2 threads, interleaved."""
    times = {1: 0.0, 2: 0.0}
    for _name, v, s in meshes:
        for n in (1, 2):
            _set_threads(n)
            with threadpool_limits(limits=n):
                t0 = time.perf_counter()
                _ours(v, s, k)
                times[n] += time.perf_counter() - t0
    _set_threads(1)
    print(
        f"threads: {len(meshes)} meshes, k = {k}: 1 thread {times[1]:.3f} s, 2 threads "
        f"{times[2]:.3f} s ({times[2] / times[1]:.2f}x)"
    )


FIRST_CALL = """
import time, torch
t0 = time.perf_counter()
import torchcotan as tc
from torchcotan.functional import gradients  # noqa: F401
t1 = time.perf_counter()
v = torch.rand(60, 3, dtype=torch.float64)
import scipy.spatial
s = torch.from_numpy(scipy.spatial.ConvexHull(v.numpy()).simplices.astype("int64"))
tc.compute_operators(v, s, k=8)
t2 = time.perf_counter()
print(f"{t1 - t0:.2f} {t2 - t1:.2f}")
"""


def first_call() -> None:
    """Import and a first compute_operators in a fresh process, with an empty and then a filled
    numba cache (a fresh environment, then every later process)."""
    with tempfile.TemporaryDirectory() as cache:
        env = dict(os.environ, NUMBA_CACHE_DIR=cache)
        for what in ("empty numba cache (fresh environment)", "cache filled by the run above"):
            out = subprocess.run(
                [sys.executable, "-c", FIRST_CALL], env=env, capture_output=True, text=True
            )
            if out.returncode:
                sys.exit(out.stderr)
            imp, call = out.stdout.split()
            print(f"first call, {what}: import {imp} s, first compute_operators {call} s")
    with tempfile.TemporaryDirectory() as cache:  # the README's set-up: `torchcotan compile`
        env = dict(os.environ, NUMBA_CACHE_DIR=cache)
        t0 = time.perf_counter()
        command = [sys.executable, "-m", "torchcotan", "compile", "--quiet"]
        done = subprocess.run(command, env=env, capture_output=True, text=True)
        if done.returncode:
            sys.exit(done.stderr)
        spent = time.perf_counter() - t0
        out = subprocess.run(
            [sys.executable, "-c", FIRST_CALL], env=env, capture_output=True, text=True
        )
        if out.returncode:
            sys.exit(out.stderr)
        imp, call = out.stdout.split()
        print(
            f"first call after `torchcotan compile` ({spent:.1f} s, once at set-up): "
            f"import {imp} s, first compute_operators {call} s"
        )


def features_check(count: int | None) -> None:
    """``torchcotan features`` on the SHREC07 folder with 2 workers (k = 128, HKS + WKS)."""
    folder = SHARED / "shrec07"
    with tempfile.TemporaryDirectory() as tmp:
        src = folder
        if count is not None:  # a folder of the first ``count`` meshes
            src = Path(tmp) / "in"
            src.mkdir()
            for f in sorted(folder.glob("*.off"))[:count]:
                (src / f.name).symlink_to(f)
        n = len(list(src.glob("*.off")))
        t0 = time.perf_counter()
        cmd = [sys.executable, "-m", "torchcotan", "features", str(src), "--k", "128"]
        cmd += ["--hks", "16", "--wks", "16", "--workers", "2", "--no-cache", "--quiet"]
        cmd += ["--out", str(Path(tmp) / "out")]
        out = subprocess.run(cmd, capture_output=True, text=True)
        dt = time.perf_counter() - t0
        if out.returncode:
            sys.exit(out.stderr)
        print(f"features --workers 2: {n} meshes in {dt:.1f} s = {n / dt:.1f} meshes/s")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="a few small meshes, k = 16")
    parser.add_argument("--ks", type=int, nargs="+", help="eigenpair counts (default 16 64 128)")
    parser.add_argument("--threads", action="store_true", help="also compare 2 threads with 1")
    parser.add_argument("--first-call", action="store_true", help="also time a fresh start")
    parser.add_argument("--features", action="store_true", help="also time the features CLI")
    parser.add_argument("--no-large", action="store_true", help="SHREC07 meshes only")
    parser.add_argument(
        "--sizes",
        type=int,
        nargs="+",
        help="vertex counts of the other meshes (default 5k 20k 100k)",
    )
    args = parser.parse_args()
    ks = args.ks or ([16] if args.quick else [16, 64, 128])
    _set_threads(1)
    shrec = shrec_meshes(6 if args.quick else None)
    sizes = args.sizes or ([5000] if args.quick else [5000, 20000, 100000])
    sizes = [] if args.no_large else sizes
    groups = [("SHREC07", shrec)]
    for n in sizes:
        for make in (surface_of_size, tets_of_size):
            mesh = make(n)
            groups.append((mesh[0], [mesh]))
    # load the compiled kernels of every path the timings take (dense, ARPACK, block solver)
    # and warm up outside them: the first call in a process pays for that once (--first-call)
    for k in (8, *ks):
        _ours(*groups[0][1][0][1:], k)
    baseline_operators(*groups[0][1][0][1:], 8)
    print(
        f"{'meshes':<16} {'n':>4} {'verts':>7} {'k':>4}  {'scipy s':>9} {'ours s':>9}  "
        f"{'ratio':>7}  {'median s':>8} {'max/med':>7}  {'eval diff':>8}  solver"
    )
    rows = []
    with threadpool_limits(limits=1):
        for k in ks:
            for label, meshes in groups:
                rows.append(compare(meshes, k, label))
    worst = max(r["eval_diff"] for r in rows)
    print(
        f"worst ratio {max(r['ours'] / r['base'] for r in rows):.2f}x; eigenvalues agree to {worst:.1e}"
    )
    if args.threads:
        threads_check(shrec[:40], 128 if not args.quick else ks[0])
    if args.first_call:
        first_call()
    if args.features:
        features_check(40 if args.quick else None)
    if worst > 1e-6:
        sys.exit(f"eigenvalues disagree with the baseline's by {worst:.1e} (relative)")


if __name__ == "__main__":
    main()
