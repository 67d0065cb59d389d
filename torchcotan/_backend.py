"""Which implementation runs the per-simplex kernels: numba on the CPU, torch ops elsewhere."""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator

import torch

_BACKENDS = ("auto", "numba", "torch")
_state = {"name": "auto"}
_parallel_pid: list[int | None] = [None]  # the process whose numba thread pool we started


def get_backend() -> str:
    """The current kernel backend: "auto" (numba for CPU float32/float64, else torch)."""
    return _state["name"]


@contextlib.contextmanager
def use_backend(name: str) -> Iterator[None]:
    """Run the enclosed code with the per-simplex kernels of one backend.

    ``"auto"`` (the default) uses the fused numba kernels for CPU tensors of dtype float32 or
    float64 and batched torch ops for everything else; ``"torch"`` forces the torch ops (any
    device); ``"numba"`` forces numba and fails for tensors it cannot take. Both compute the same
    quantities with the same algorithm and are tested against each other.
    """
    if name not in _BACKENDS:
        raise ValueError(f"backend must be one of {_BACKENDS}, got {name!r}")
    previous = _state["name"]
    _state["name"] = name
    try:
        yield
    finally:
        _state["name"] = previous


def numba_parallel_ok() -> bool:
    """Whether this process may launch numba's parallel kernels.

    A process forked after its parent started numba's thread pool (a DataLoader worker, say)
    must not: GNU OpenMP is not fork safe and numba terminates such a child. There torchcotan
    runs the torch kernels instead, which give the same results.
    """
    pid = os.getpid()
    if _parallel_pid[0] is None:
        _parallel_pid[0] = pid
    return _parallel_pid[0] == pid


def uses_numba(t: torch.Tensor) -> bool:
    name = _state["name"]
    if name == "torch":
        return False
    ok = t.device.type == "cpu" and t.dtype in (torch.float32, torch.float64)
    if name == "numba" and not ok:
        raise ValueError(
            f"the numba backend takes CPU float32/float64 tensors, got {t.dtype} on {t.device}"
        )
    if ok and not numba_parallel_ok():
        if name == "numba":
            raise ValueError(
                "the numba backend cannot run in a process forked after its parent used it "
                "(GNU OpenMP is not fork safe); use the 'auto' or 'torch' backend here"
            )
        return False
    return ok
