"""Which implementation runs the per-simplex kernels: numba on the CPU, torch ops elsewhere."""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

import torch

_BACKENDS = ("auto", "numba", "torch")
_state = {"name": "auto"}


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


def uses_numba(t: torch.Tensor) -> bool:
    name = _state["name"]
    if name == "torch":
        return False
    ok = t.device.type == "cpu" and t.dtype in (torch.float32, torch.float64)
    if name == "numba" and not ok:
        raise ValueError(
            f"the numba backend takes CPU float32/float64 tensors, got {t.dtype} on {t.device}"
        )
    return ok
