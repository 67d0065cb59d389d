"""torchcotan.robust_laplacian beside robust-laplacian (Sharp & Crane's C++), in one process.

    python benchmarks/bench_robust.py            # shared surfaces, corrupted copies, 100k+ faces
    python benchmarks/bench_robust.py --quick    # small meshes only

Both build the robust L and M (mollification 1e-5, tufted cover, intrinsic Delaunay flips) of the
same meshes, interleaved, best of 3, on one thread; the ratio is torchcotan's time over the
reference's (target: <= 1x on 100k+ faces), and the largest difference of the matrices relative
to their largest entry is printed beside it.
"""

from __future__ import annotations

import argparse
import time
import warnings
from pathlib import Path

import numpy as np
import torch
import trimesh

import torchcotan as tc
from torchcotan.io import MeshFileWarning, load_mesh

DATA = Path(__file__).resolve().parent.parent / "tests" / "data"


def _best(f, reps: int = 3) -> tuple[float, object]:  # type: ignore[no-untyped-def]
    best, out = float("inf"), None
    for _ in range(reps):
        t0 = time.perf_counter()
        out = f()
        best = min(best, time.perf_counter() - t0)
    return best, out


def _meshes(quick: bool) -> list[tuple[str, torch.Tensor, torch.Tensor]]:
    out = []
    for name in ("spot.obj", "bunny.off", "camelhead.off"):
        v, f = load_mesh(DATA / name)
        out.append((name, v, f))
    v, f = out[1][1], out[1][2]
    rng = np.random.default_rng(0)
    needles = v.clone()
    pick = f[torch.from_numpy(rng.choice(f.shape[0], 100, replace=False))]
    needles[pick[:, 0]] = needles[pick[:, 1]] + 1e-9 * (needles[pick[:, 0]] - needles[pick[:, 1]])
    out.append(("bunny, 100 needles", needles, f))
    fins = torch.cat([f, torch.stack([f[:200, 0], f[:200, 1], f[200:400, 2]], 1)])
    out.append(("bunny, 200 fins", v, fins))
    if not quick:
        camel = trimesh.Trimesh(out[2][1].numpy(), out[2][2].numpy(), process=False)
        for level in (1, 2):
            camel = camel.subdivide()
            verts = np.asarray(camel.vertices) + rng.normal(scale=1e-4, size=camel.vertices.shape)
            out.append(
                (
                    f"camelhead subdivided x{level}",
                    torch.tensor(verts),
                    torch.from_numpy(np.asarray(camel.faces, dtype=np.int64)),
                )
            )
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    args = parser.parse_args()
    import robust_laplacian

    torch.set_num_threads(1)
    warnings.simplefilter("ignore", MeshFileWarning)
    print(
        f"{'mesh':<28} {'faces':>8} {'robust-laplacian':>17} {'torchcotan':>11} {'ratio':>6}  max diff"
    )
    for name, v, f in _meshes(args.quick):
        vn, fn = v.numpy(), f.numpy()
        tc.robust_laplacian(v, f)  # compile the kernels outside the timing
        t_ref, (R, _) = _best(lambda vn=vn, fn=fn: robust_laplacian.mesh_laplacian(vn, fn))  # type: ignore[misc]
        t_ours, (L, _) = _best(lambda v=v, f=f: tc.robust_laplacian(v, f))  # type: ignore[misc]
        Lc = L.coalesce()
        rows, cols = Lc.indices().numpy()
        R = R.tocsr()
        diff = np.abs(np.asarray(R[rows, cols]).ravel() - Lc.values().numpy()).max()
        diff = max(diff, abs(abs(R).sum() - np.abs(Lc.values().numpy()).sum()))
        rel = diff / abs(R).max()
        print(
            f"{name:<28} {f.shape[0]:>8} {t_ref * 1e3:>14.1f} ms {t_ours * 1e3:>8.1f} ms "
            f"{t_ours / t_ref:>6.2f}  {rel:.1e}"
        )


if __name__ == "__main__":
    main()
