"""``Operators``: everything a diffusion network needs from a mesh, computed once, cacheable.

Built by ``compute_operators`` from vertex positions and simplices (of any dimension), held as
plain dense tensors (no sparse tensors, which break multi-worker ``DataLoader``s), movable between
devices with ``.to``. The operators are constants: they carry no gradient to the positions (use
``SimplexMesh`` and ``laplacian_eigs`` directly for that).
"""

from __future__ import annotations

import hashlib
import os
import pickle
import tempfile
from dataclasses import dataclass
from pathlib import Path

import torch
from torch import Tensor

from ._checks import check_mass_kind
from .functional.spectral import laplacian_eigs
from .linalg.pattern import SparsityPattern
from .simplex_mesh import SimplexMesh

_CACHE_VERSION = "torchcotan-operators-2"


@dataclass(frozen=True, eq=False, repr=False)
class Operators:
    """Precomputed operators of one mesh.

    Attributes:
        mass: (V,) lumped vertex masses (the diagonal of M).
        L_values: (nnz,) values of the cotan Laplacian L (positive semidefinite) on ``pattern``.
        pattern: the ``SparsityPattern`` of L.
        evals: (k,) the smallest eigenvalues of ``L phi = lambda M phi``, ascending.
        evecs: (V, k) their M-orthonormal eigenvectors.
    """

    mass: Tensor
    L_values: Tensor
    pattern: SparsityPattern
    evals: Tensor
    evecs: Tensor

    @property
    def num_verts(self) -> int:
        return int(self.mass.shape[0])

    @property
    def k(self) -> int:
        """The number of eigenpairs."""
        return int(self.evals.shape[0])

    def __repr__(self) -> str:
        return (
            f"Operators(num_verts={self.num_verts}, nnz={self.pattern.nnz}, k={self.k}, "
            f"dtype={self.mass.dtype}, device={self.mass.device})"
        )

    @property
    def L(self) -> Tensor:
        """L as a coalesced sparse COO tensor (V, V)."""
        return self.pattern.sparse(self.L_values)

    def to(
        self, device: torch.device | str | None = None, dtype: torch.dtype | None = None
    ) -> Operators:
        """A copy on ``device`` and/or with floating tensors of ``dtype``."""
        moved = {
            name: getattr(self, name).to(device=device, dtype=dtype)
            for name in ("mass", "L_values", "evals", "evecs")
        }
        pattern = self.pattern.to(device) if device is not None else self.pattern
        return Operators(pattern=pattern, **moved)

    def state(self) -> dict[str, Tensor | int]:
        """Plain tensors, for ``torch.save`` (``Operators.from_state`` inverts it)."""
        return {
            "mass": self.mass,
            "L_values": self.L_values,
            "evals": self.evals,
            "evecs": self.evecs,
            "edges": self.pattern.edges,
            "num_verts": self.pattern.num_verts,
        }

    @staticmethod
    def from_state(state: dict[str, Tensor | int]) -> Operators:
        tensors = {k: v for k, v in state.items() if isinstance(v, Tensor)}
        pattern = SparsityPattern.from_edges(tensors["edges"], int(state["num_verts"]))
        return Operators(
            tensors["mass"], tensors["L_values"], pattern, tensors["evals"], tensors["evecs"]
        )


def _cache_key(verts: Tensor, simplices: Tensor, k: int, kind: str) -> str:
    h = hashlib.sha256()
    for part in (
        _CACHE_VERSION,
        str(k),
        kind,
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
) -> Operators:
    """Mass, L and the first k eigenpairs of a mesh, optionally cached on disk.

    Args:
        verts: (V, m) positions; simplices: (S, n + 1), any simplex dimension.
        k: number of eigenpairs (1 <= k <= V).
        kind: mass matrix of the eigenproblem, "lumped" or "full" (``mass`` is always lumped).
        cache_dir: if given, results are stored there under a content hash of the inputs and
            parameters, written atomically (a temporary file renamed into place), so concurrent
            writers (DataLoader workers) are safe. A cache file that cannot be read raises an
            error naming it; nothing is silently recomputed.

    Returns:
        ``Operators`` on the device and with the dtype of verts.
    """
    check_mass_kind(kind)
    path = None
    if cache_dir is not None:
        path = Path(cache_dir) / f"{_cache_key(verts, simplices, k, kind)}.pt"
        if path.is_file():
            try:
                state = torch.load(path, weights_only=True)
            except (RuntimeError, EOFError, OSError, pickle.UnpicklingError, KeyError):
                raise ValueError(
                    f"cannot read the operator cache file {str(path)!r} (delete it to recompute): "
                    "it is damaged or was written by another version of torchcotan"
                ) from None
            return Operators.from_state(state).to(device=verts.device)
    with torch.no_grad():
        mesh = SimplexMesh(simplices.to(verts.device), verts.shape[0])
        L_values, mass = mesh.operator_values(verts)
        evals, evecs = laplacian_eigs(verts, mesh, k, kind=kind)
    ops = Operators(mass, L_values, mesh.pattern, evals, evecs)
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
