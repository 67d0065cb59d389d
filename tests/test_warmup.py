"""``compile_kernels`` (``torchcotan compile``) covers the kernels that everyday calls reach: in a
fresh process, after it, a workload of public calls on other meshes, dtypes and options (one
torch thread: the serial kernels) loads or compiles no numba signature that it had not."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numba
import pytest

from torchcotan.cli import main

DATA = Path(__file__).parent / "data"

SCRIPT = """
import json, sys, warnings
import torch
import numba
import torchcotan as tc
from torchcotan import warmup
from torchcotan.io import load_mesh
from torchcotan.kernels import numba_cpu

def signatures():
    # every numba dispatcher of the loaded torchcotan modules (serial twins included) and the
    # signatures it holds in this process
    found = {}
    for module_name, module in list(sys.modules.items()):
        if not module_name.startswith("torchcotan") or module is None:
            continue
        for name, obj in vars(module).items():
            if isinstance(obj, numba.core.registry.CPUDispatcher):
                found[module_name + "." + name] = {str(s) for s in obj.signatures}
    for kernel, twin in numba_cpu._TWINS.items():
        found[kernel.py_func.__module__ + "." + kernel.py_func.__name__ + "_serial"] = {
            str(s) for s in twin.signatures
        }
    return found

warmup.compile_kernels(progress=False)
before = signatures()
torch.set_num_threads(1)  # the serial kernels (parallel twins run large inputs on more threads)

data = sys.argv[1]
surface = load_mesh(data + "/spot.obj", dtype=torch.float32)
tets = load_mesh(data + "/octopus-low.mesh", dtype=torch.float64)
with warnings.catch_warnings():
    warnings.simplefilter("ignore")
    holes = load_mesh(data + "/3holes.off", dtype=torch.float32)
for (verts, simplices), kind in ((surface, "voronoi"), (tets, "full"), (holes, "lumped")):
    ops = tc.compute_operators(verts, simplices, k=12, kind=kind)
    v = verts.clone().requires_grad_()
    L = tc.cotan_laplacian(v, simplices)
    energy = tc.dirichlet_energy(v, simplices, v) + tc.simplex_volumes(v, simplices).sum()
    (energy + torch.sparse.mm(L, v.detach()).sum()).backward()
    tc.laplacian_smoothing(verts, simplices, "taubin", iterations=2)
    net = tc.nn.DiffusionNet(3, 4, C_width=16, N_block=2, outputs_at="vertices").to(verts.dtype)
    opt = torch.optim.Adam(net.parameters())
    for _ in range(2):
        net(verts, ops.to(verts.dtype)).logsumexp(1).mean().backward()
        opt.step()
tc.compute_operators(*holes, k=12, robust=True)
L, M = tc.robust_laplacian(surface[0].double().requires_grad_(), surface[1])
sq = tc.squared_edge_lengths(*tets).requires_grad_()
tc.cotan_weights_intrinsic(sq, tets[1])[1].sum().backward()

after = signatures()
new = {k: sorted(v - before.get(k, set())) for k, v in after.items() if v - before.get(k, set())}
print(json.dumps(new))
"""


def _new_signatures(script: str) -> dict[str, object]:
    """Run a script in a fresh process; what it printed last, as JSON: the kernels it reached
    after ``compile_kernels`` that ``compile_kernels`` had not."""
    out = subprocess.run(
        [sys.executable, "-c", script, str(DATA)], capture_output=True, text=True, timeout=900
    )
    assert out.returncode == 0, out.stderr[-3000:]
    found: dict[str, object] = json.loads(out.stdout.strip().splitlines()[-1])
    return found


def test_compile_kernels_covers_everyday_calls() -> None:
    new = _new_signatures(SCRIPT)
    assert new == {}, f"kernels that compile_kernels does not compile: {new}"


PARALLEL = """
import json, sys
import numba
import torch
import torchcotan as tc
from torchcotan import warmup
from torchcotan.io import load_mesh

warmup.compile_kernels(progress=False)
kernels = [k for module in (tc.kernels.numba_cpu.nbd, tc.kernels.numba_cpu.nbs)
           for k in vars(module).values() if isinstance(k, numba.core.registry.CPUDispatcher)]
before = {k.py_func.__name__: len(k.signatures) for k in kernels}
torch.set_num_threads(2)  # torch's default on two cores: the parallel kernels of the network
verts, faces = load_mesh(sys.argv[1] + "/spot.obj", dtype=torch.float32)
ops = tc.compute_operators(verts, faces, k=16).to(torch.float32)
net = tc.nn.DiffusionNet(3, 4, C_width=32, N_block=1)
net(verts, ops).sum().backward()
after = {k.py_func.__name__: len(k.signatures) for k in kernels}
print(json.dumps({k: after[k] - before[k] for k in after if after[k] != before[k]}))
"""


@pytest.mark.skipif(numba.config.NUMBA_NUM_THREADS < 2, reason="numba runs one thread here")  # type: ignore[attr-defined]
def test_compile_kernels_covers_parallel_training_steps() -> None:
    new = _new_signatures(PARALLEL)
    assert new == {}, f"parallel network kernels that compile_kernels does not compile: {new}"


def test_compile_command(capsys) -> None:  # type: ignore[no-untyped-def]
    assert main(["compile"]) == 0
    printed = capsys.readouterr().out
    assert "numba kernels compiled or loaded" in printed
    for step in ("operators", "backward passes", "DiffusionNet"):
        assert step in printed
    assert main(["compile", "--quiet"]) == 0  # the total only, no progress bar
    out, err = capsys.readouterr()
    assert len(out.splitlines()) == 1 and "numba kernels compiled or loaded" in out
    assert err == ""
