"""Which implementation runs the kernels: one table of backends, chosen per context, fork-aware.

A backend is a module of ``torchcotan.kernels`` implementing the interface documented in
``torchcotan/kernels/__init__.py``: the per-simplex quantities and their backward passes, the
unique-edge topology, and assembly and products on a sparsity pattern. A new backend (a CUDA
kernel, ``torch.compile``) is one module there and one row of ``_TABLE``.

The choice is held in a ``contextvars.ContextVar``: ``use_backend`` affects the current thread or
asyncio task only, and a new thread starts from ``"auto"``. A backend whose state does not survive
``fork`` (numba's OpenMP thread pool) declares ``FORK_SAFE = False``; in a child forked after that
state was started, ``os.register_at_fork`` marks it unusable and ``"auto"`` moves on to the next
backend of the table (DataLoader workers forked from a parent that used numba run the torch ops).
"""

from __future__ import annotations

import contextlib
import contextvars
import importlib
import os
from collections.abc import Iterator
from types import ModuleType

import torch

# name -> module, in the order "auto" tries them: the first that supports the tensors runs.
_TABLE: dict[str, str] = {
    "numba": "torchcotan.kernels.numba_cpu",  # fused CPU kernels, float32 / float64
    "torch": "torchcotan.kernels.torch_ops",  # batched torch ops: any device, any float dtype
}
_NAMES = ("auto", *_TABLE)

_choice: contextvars.ContextVar[str] = contextvars.ContextVar("torchcotan_backend", default="auto")
_loaded: dict[str, ModuleType] = {}
_broken: set[str] = set()  # backends whose pool the parent started before this process forked


def _after_fork_in_child() -> None:
    for name, module in _loaded.items():
        if not module.FORK_SAFE and module.started():
            _broken.add(name)


if hasattr(os, "register_at_fork"):  # not on Windows, which cannot fork
    os.register_at_fork(after_in_child=_after_fork_in_child)


def get_backend() -> str:
    """The backend of the current context: ``"auto"`` (the default), ``"numba"`` or ``"torch"``."""
    return _choice.get()


def use_backend(name: str) -> contextlib.AbstractContextManager[None]:
    """A context manager (``with tc.use_backend("torch"): ...``) that runs the enclosed code
    with the kernels of one backend (this thread or task only); it sets nothing until entered.

    ``"auto"`` (the default) uses the fused numba kernels for CPU tensors of dtype float32 or
    float64 and batched torch ops for everything else; ``"torch"`` forces the torch ops (any
    device); ``"numba"`` forces numba and fails for tensors it cannot take. Both compute the same
    quantities with the same algorithm and are tested against each other. An unknown name is
    refused when called, before the ``with``.
    """
    if name not in _NAMES:
        raise ValueError(f"backend must be one of {_NAMES}, got {name!r}")
    return _using(name)


@contextlib.contextmanager
def _using(name: str) -> Iterator[None]:
    token = _choice.set(name)
    try:
        yield
    finally:
        _choice.reset(token)


def _module(name: str) -> ModuleType:
    module = _loaded.get(name)
    if module is None:
        module = _loaded[name] = importlib.import_module(_TABLE[name])
    return module


def select(t: torch.Tensor) -> ModuleType:
    """The kernel module that runs on ``t`` (a float tensor of values or the int64 indices)."""
    name = _choice.get()
    if name == "auto":
        for candidate in _TABLE:
            module = _module(candidate)
            if candidate not in _broken and module.supports(t):
                return module
        raise RuntimeError(f"no kernel backend supports a {t.dtype} tensor on {t.device}")
    module = _module(name)
    if name in _broken:
        raise ValueError(
            f"the {name} backend cannot run in a process forked after its parent used it "
            "(GNU OpenMP is not fork safe); use the 'auto' or 'torch' backend here"
        )
    if not module.supports(t):
        raise ValueError(f"the {name} backend takes {module.TAKES}, got {t.dtype} on {t.device}")
    return module


def select_or_torch(t: torch.Tensor) -> ModuleType:
    """``select(t)``, or the torch backend where a backend forced by ``use_backend`` cannot take
    t (for optional fused kernels whose torch ops compute the same thing)."""
    try:
        return select(t)
    except ValueError:
        return _module("torch")
