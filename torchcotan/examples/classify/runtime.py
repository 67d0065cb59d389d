"""How a run uses the machine: torch's thread count for the run, and optional progress bars."""

from __future__ import annotations

import os
import sys
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any, TypeVar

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


def check_output_path(out: str | os.PathLike[str] | None) -> None:
    """Refuse, before any work, a model path that cannot be written: a folder, a path under a
    file, or a folder without write permission (training would end in the error and lose the
    model)."""
    if out is None:
        return
    path = Path(out)
    if path.is_dir():
        raise ValueError(f"--out must be a file path, got the folder {str(path)!r}")
    parent = path.parent
    while not parent.exists() and parent != parent.parent:
        parent = parent.parent
    if not parent.is_dir():
        raise ValueError(f"cannot write {str(path)!r}: {str(parent)!r} is a file, not a folder")
    if not os.access(parent, os.W_OK):
        raise ValueError(f"cannot write {str(path)!r}: the folder {str(parent)!r} is not writable")


def read_model_file(path: str | os.PathLike[str], fmt: str, what: str) -> dict[str, Any]:
    """A checkpoint saved with format tag ``fmt``; a missing file raises FileNotFoundError, an
    unreadable one or another format a ValueError that names the file."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"model file not found: {str(path)!r}")
    try:
        ckpt = torch.load(path, weights_only=True)
    except Exception as err:  # torch.load raises many kinds on a damaged or foreign file
        # not torch's own text: for a foreign file it advises weights_only=False (unsafe)
        raise ValueError(
            f"{str(path)!r} is not a {what} (not a torch file of tensors and plain values, as "
            f"`train` saves them; {type(err).__name__})"
        ) from None
    if not isinstance(ckpt, dict) or ckpt.get("format") != fmt:
        got = ckpt.get("format") if isinstance(ckpt, dict) else type(ckpt).__name__
        raise ValueError(f"{str(path)!r} is not a {what} (expected format {fmt!r}, got {got!r})")
    return ckpt
