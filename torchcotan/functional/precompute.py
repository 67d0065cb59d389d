"""``compute_operators``: a mesh's ``Operators`` (mass, L, eigenbasis, gradient operator), with
an optional content-hash disk cache."""

from __future__ import annotations

import hashlib
import os
import pickle
import tempfile
from pathlib import Path

import torch
from torch import Tensor

from .._checks import check_mass_kind
from ..operators import Operators
from ..simplex_mesh import SimplexMesh
from .gradients import _frames, vertex_gradient_values
from .spectral import laplacian_eigs

_CACHE_VERSION = "torchcotan-operators-3"


def _cache_key(verts: Tensor, simplices: Tensor, k: int, kind: str, gradients: bool) -> str:
    h = hashlib.sha256()
    for part in (
        _CACHE_VERSION,
        str(k),
        kind,
        str(gradients),
        str(verts.dtype),
        str(tuple(verts.shape)),
        str(tuple(simplices.shape)),
    ):
        h.update(part.encode())
        h.update(b"\0")
    h.update(verts.detach().cpu().contiguous().numpy().tobytes())
    h.update(simplices.detach().cpu().to(torch.int64).contiguous().numpy().tobytes())
    return h.hexdigest()


def compute_operators(
    verts: Tensor,
    simplices: Tensor,
    k: int = 128,
    kind: str = "lumped",
    cache_dir: str | os.PathLike[str] | None = None,
    gradients: bool = True,
) -> Operators:
    """Mass, L, the first k eigenpairs and the vertex gradient operator of a mesh, optionally
    cached on disk.

    Args:
        verts: (V, m) positions; simplices: (S, n + 1), any simplex dimension.
        k: number of eigenpairs (1 <= k <= V).
        kind: mass matrix of the eigenproblem, "lumped" or "full" (``mass`` is always lumped).
        cache_dir: if given, results are stored there under a content hash of the inputs and
            parameters, written atomically (a temporary file renamed into place), so concurrent
            writers (DataLoader workers) are safe. A cache file that cannot be read raises an
            error naming it; nothing is silently recomputed.
        gradients: also build the per-vertex gradient operator and its frames
            (``functional.gradients``; DiffusionNet's spatial gradient features need them).

    Returns:
        ``Operators`` on the device and with the dtype of verts (their ``simplices`` are the
        input's, as int64).
    """
    check_mass_kind(kind)
    path = None
    if cache_dir is not None:
        path = Path(cache_dir) / f"{_cache_key(verts, simplices, k, kind, gradients)}.pt"
        if path.is_file():
            try:
                state = torch.load(path, weights_only=True)
                ops = Operators.from_state(state)
            except (RuntimeError, EOFError, OSError, pickle.UnpicklingError, KeyError):
                raise ValueError(
                    f"cannot read the operator cache file {str(path)!r} (delete it to recompute): "
                    "it is damaged or was written by another version of torchcotan"
                ) from None
            return ops.to(device=verts.device)
    with torch.no_grad():
        mesh = SimplexMesh(simplices.to(verts.device), verts.shape[0])
        L_values, mass = mesh.operator_values(verts)
        evals, evecs = laplacian_eigs(verts, mesh, k, kind=kind)
        grad = frames = None
        if gradients:
            frames = _frames(verts.detach().to(torch.float64), mesh)
            grad = vertex_gradient_values(verts, mesh, frames=frames)
            frames = frames.to(verts.dtype)
    ops = Operators(mass, L_values, mesh.pattern, evals, evecs, grad, frames, mesh.simplices)
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=".tmp-", suffix=".pt")
        os.close(fd)
        try:
            torch.save(ops.to(device="cpu").state(), tmp)
            os.replace(tmp, path)
        finally:
            if os.path.exists(tmp):
                os.unlink(tmp)
    return ops
