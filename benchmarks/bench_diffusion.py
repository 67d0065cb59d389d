"""LearnedDiffusion forward + backward, spectral and implicit, on an icosphere.

    python benchmarks/bench_diffusion.py                  # V = 164k, C = 128, k = 128
    python benchmarks/bench_diffusion.py --quick          # V = 10k, C = 16, k = 32

The operators (eigenbasis) are computed once beforehand, as in training; times are per call.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch
import trimesh

import torchcotan as tc


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--channels", type=int, default=None)
    parser.add_argument("--methods", default="spectral,implicit")
    parser.add_argument(
        "--times", default="both", choices=["equal", "distinct", "both"], help="implicit runs"
    )
    args = parser.parse_args()
    sphere = trimesh.creation.icosphere(subdivisions=5 if args.quick else 7)
    k = 32 if args.quick else 128
    C = args.channels or (16 if args.quick else 128)
    verts = torch.tensor(sphere.vertices)
    faces = torch.from_numpy(sphere.faces.astype(np.int64))
    t0 = time.perf_counter()
    ops = tc.compute_operators(verts, faces, k=k)
    print(f"icosphere: {verts.shape[0]} vertices, C = {C}, k = {k}")
    print(f"  compute_operators (once)            {time.perf_counter() - t0:8.2f} s")
    x = torch.randn(verts.shape[0], C, dtype=torch.float64)
    runs = [
        (m, False) for m in args.methods.split(",") if m == "spectral" or args.times != "distinct"
    ]
    if "implicit" in args.methods and args.times != "equal":
        runs.append(("implicit", True))
    for method, distinct in runs:
        layer = tc.nn.LearnedDiffusion(C, method=method, init_time=1e-3).double()
        if distinct:  # as after training: every channel its own time, one factorisation each
            with torch.no_grad():
                layer.log_time += torch.linspace(-1.0, 1.0, C, dtype=torch.float64)
        xi = x.clone().requires_grad_(True)
        t0 = time.perf_counter()
        out = layer(xi, ops)
        t_fwd = time.perf_counter() - t0
        t0 = time.perf_counter()
        out.square().sum().backward()
        t_bwd = time.perf_counter() - t0
        label = (
            method
            if method == "spectral"
            else f"implicit, {'distinct' if distinct else 'equal'} times"
        )
        print(
            f"  {label:<26} forward {t_fwd:8.3f} s   backward {t_bwd:8.3f} s   total {t_fwd + t_bwd:8.3f} s"
        )


if __name__ == "__main__":
    main()
