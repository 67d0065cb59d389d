"""How a run uses the machine: torch's thread count for the run, and optional progress bars."""

from __future__ import annotations

import sys
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from typing import TypeVar

import torch

_T = TypeVar("_T")


@contextmanager
def torch_threads(threads: int | None) -> Iterator[None]:
    """Run the block with ``torch.set_num_threads(threads)`` (None: leave it), restoring it after.

    One thread is usually fastest for meshes of a few thousand faces, and on a machine shared with
    other jobs more threads can be many times slower (spinning workers). torchcotan's numba
    kernels follow torch's thread count and leave it unchanged.
    """
    if threads is not None and threads < 1:
        raise ValueError(f"threads must be >= 1, got {threads}")
    before = torch.get_num_threads()
    if threads is not None:
        torch.set_num_threads(threads)
    try:
        yield
    finally:
        torch.set_num_threads(before)


def progress_bar(items: Iterable[_T], total: int, desc: str, enabled: bool) -> Iterator[_T]:
    """``items`` through a tqdm bar on stderr when tqdm is installed and ``enabled``; else plain."""
    if enabled:
        try:
            from tqdm import tqdm
        except ImportError:
            enabled = False
    if not enabled:
        yield from items
        return
    bar = tqdm(items, total=total, desc=desc, file=sys.stderr, mininterval=1.0)
    try:
        yield from bar
    finally:
        bar.close()
