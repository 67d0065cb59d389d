"""``compute_operators``: a mesh's ``Operators`` (mass, L, eigenbasis, gradient operator), with
an optional content-hash disk cache."""

from __future__ import annotations

import contextlib
import hashlib
import os
import tempfile
import warnings
from collections.abc import Iterator
from pathlib import Path

import torch
from torch import Tensor

from .._checks import check_bool, check_int, check_mass_kind, check_simplices
from ..linalg.pattern import SparsityPattern
from ..operators import Operators
from ..simplex_mesh import SimplexMesh
from .gradients import _frames, vertex_gradient_values
from .robust import intrinsic_mollification, robust_laplacian
from .spectral import pattern_eigs

_CACHE_VERSION = "torchcotan-operators-7"
SMALL_MESH = 50_000  # simplices below which compute_operators runs torch on one thread


@contextlib.contextmanager
def _one_thread_below(work: int) -> Iterator[None]:
    """torch on one thread while ``work < SMALL_MESH``, restored after.

    The torch work of a small mesh is many ops on tensors of a few thousand rows: big enough
    for torch to split over its threads, too small to gain from it. On a machine running other
    work, a split whose second thread waits for a core cost 5-10x the one-thread time (the
    gradient operator of a 1500-vertex mesh: 110 ms against 12 ms with two threads on two busy
    cores). Large meshes keep the caller's setting.
    """
    before = torch.get_num_threads()
    if work >= SMALL_MESH or before == 1:
        yield
        return
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(before)


def _cache_key(
    verts: Tensor, simplices: Tensor, k: int, kind: str, gradients: bool, robust: bool
) -> str:
    h = hashlib.sha256()
    for part in (
        _CACHE_VERSION,
        str(k),
        kind,
        str(gradients),
        str(robust),
        str(verts.dtype),
        str(tuple(verts.shape)),
        str(tuple(simplices.shape)),
    ):
        h.update(part.encode())
        h.update(b"\0")
    # the raw bytes (a uint8 view: numpy has no bfloat16; the same bytes for other dtypes)
    h.update(verts.detach().cpu().contiguous().view(torch.uint8).numpy().tobytes())
    h.update(simplices.detach().cpu().to(torch.int64).contiguous().numpy().tobytes())
    return h.hexdigest()


def compute_operators(
    verts: Tensor,
    simplices: Tensor | SimplexMesh,
    k: int = 128,
    kind: str = "lumped",
    cache_dir: str | os.PathLike[str] | None = None,
    gradients: bool = True,
    robust: bool = False,
) -> Operators:
    """Mass, L, the first k eigenpairs and the vertex gradient operator of a mesh, optionally
    cached on disk.

    Args:
        verts: (V, m) positions; simplices: (S, n + 1), any simplex dimension (or a
            ``SimplexMesh``, whose simplices are used).
        k: number of eigenpairs (1 <= k <= V).
        kind: mass matrix of the eigenproblem: "lumped" (the default, DiffusionNet's),
            "voronoi" (triangle meshes; ``mass`` is then its diagonal) or "full" (the consistent
            P1 mass; ``mass`` stays lumped, for pooling and features, and ``mass_values`` holds
            the full matrix, with which spectral diffusion projects onto the eigenbasis).
        cache_dir: if given, results are stored there under a content hash of the inputs and
            parameters, written atomically (a temporary file renamed into place), so concurrent
            writers (DataLoader workers) are safe. A cache file that cannot be read, or that
            holds operators of another mesh, is recomputed and overwritten with a
            ``RuntimeWarning`` naming it (never silently; a folder that cannot be written raises).
        gradients: also build the per-vertex gradient operator and its frames
            (``functional.gradients``; DiffusionNet's spatial gradient features need them).
        robust: use the robust operators, which any mesh can be given (needles, zero-area and
            duplicate faces, non-manifold edges and vertices): for triangles
            ``robust_laplacian`` (mollification, tufted cover, intrinsic Delaunay) and its mass;
            for other n the cotan L and lumped mass of the mollified lengths
            (``intrinsic_mollification``). L then lives on the union of the mesh's edges and
            the flipped ones (zeros where an edge was flipped away), so that the gradient
            operator shares its pattern. ``kind`` must be "lumped".

    Returns:
        ``Operators`` on the device and with the dtype of verts (their ``simplices`` are the
        input's, as int64).
    """
    num_verts = None
    if isinstance(simplices, SimplexMesh):  # its connectivity (the operators are rebuilt)
        num_verts = simplices.num_verts
        simplices = simplices.simplices
    simplices = check_simplices(simplices)
    if not isinstance(verts, Tensor):
        raise TypeError(f"verts must be a torch.Tensor, got {type(verts).__name__}")
    if verts.ndim != 2:
        raise ValueError(
            f"verts must have shape (V, m) (one mesh), got {tuple(verts.shape)}: compute the "
            "operators of each mesh of a batch on its own"
        )
    if num_verts is not None and verts.shape[0] != num_verts:
        raise ValueError(
            f"verts must have {num_verts} vertices (the SimplexMesh's num_verts), got shape "
            f"{tuple(verts.shape)}"
        )
    k = check_int(k, "k")
    gradients, robust = check_bool(gradients, "gradients"), check_bool(robust, "robust")
    if simplices.shape[0] == 0:
        raise ValueError(
            f"simplices must hold at least one simplex, got shape {tuple(simplices.shape)}: a "
            "mesh without simplices has no operators"
        )
    check_mass_kind(kind)
    if robust and kind != "lumped":
        raise ValueError(f'robust=True uses lumped masses: kind must be "lumped", got {kind!r}')
    path = None
    if cache_dir is not None:
        if not isinstance(cache_dir, str | os.PathLike):
            raise TypeError(
                f"cache_dir must be a folder's path (str or os.PathLike) or None, got "
                f"{type(cache_dir).__name__}"
            )
        if not os.fspath(cache_dir):
            raise ValueError(
                "cache_dir must name a folder, got an empty path (None caches nothing; '.' is "
                "the current folder)"
            )
        if Path(cache_dir).exists() and not Path(cache_dir).is_dir():
            raise ValueError(f"cache_dir must be a folder, got the file {str(cache_dir)!r}")
        key = _cache_key(verts, simplices, k, kind, gradients, robust)
        path = Path(cache_dir) / f"{key}.pt"
        if path.is_file():
            ops = _read_cached(path, key)
            if ops is not None:
                return ops.to(device=verts.device)
    mass_values = None
    with torch.no_grad(), _one_thread_below(int(simplices.shape[0])):
        mesh = SimplexMesh(simplices.to(verts.device), verts.shape[0])
        mesh.check_verts(verts)
        if k > mesh.num_verts:
            raise ValueError(
                f"k must be at most the number of vertices ({mesh.num_verts}), got {k}"
            )
        # every operator is built in float64 whatever the input, then rounded to verts' dtype:
        # the solve needs it (see laplacian_eigs), and one assembly serves the solve and the
        # stored operators
        work = verts if verts.dtype == torch.float64 else verts.to(torch.float64)
        if robust:
            pattern, L_values, mass = _robust_operators(work, mesh)
        else:
            pattern = mesh.pattern
            L_values, mass = mesh.operator_values(work, kind)
            # voronoi: its diagonal is the one to project with; full: the matrix, and as mass
            # its row sums (the lumped masses)
            if kind == "full":
                mass_values = mass
                mass = pattern.matvec(mass, mass.new_ones(mesh.num_verts))
        M = mass_values if mass_values is not None else pattern.diagonal_values(mass)
        evals, evecs = pattern_eigs(pattern, L_values, M, k)[:2]
        if verts.dtype != torch.float64:
            _check_representable(verts, L_values, mass, evals, evecs, mass_values)
        L_values, mass = L_values.to(verts.dtype), mass.to(verts.dtype)
        evals, evecs = evals.to(verts.dtype), evecs.to(verts.dtype)
        if mass_values is not None:
            mass_values = mass_values.to(verts.dtype)
        grad = frames = None
        if gradients:
            frames = _frames(work, mesh)
            grad = vertex_gradient_values(work, mesh, frames=frames).to(verts.dtype)
            if pattern is not mesh.pattern:
                grad = torch.stack([mesh.pattern.transfer(g, pattern) for g in grad])
            frames = frames.to(verts.dtype)
    ops = Operators(
        mass, L_values, pattern, evals, evecs, grad, frames, mesh.simplices, mass_values
    )
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=".tmp-", suffix=".pt")
        os.close(fd)
        try:
            torch.save({**ops.to(device="cpu").state(), "cache_key": key}, tmp)
            os.replace(tmp, path)
        finally:
            if os.path.exists(tmp):
                os.unlink(tmp)
    return ops


def _read_cached(path: Path, key: str) -> Operators | None:
    """The operators stored at path, or None (with a warning) when the file is damaged or does
    not hold this key's operators (the key is saved beside them); the caller then recomputes
    them and overwrites the file."""
    try:
        state = torch.load(path, weights_only=True)
        stored_key = state.get("cache_key") if isinstance(state, dict) else None
        ops = Operators.from_state(state)
    except Exception as err:  # torch.load raises many kinds on a damaged file
        why = f"it is damaged ({type(err).__name__}: {str(err)[:200]})"
    else:
        if stored_key == key:
            return ops
        why = "it holds the operators of another mesh or other parameters"
    warnings.warn(
        f"cannot use the operator cache file {str(path)!r}: {why}; recomputing and overwriting it",
        RuntimeWarning,
        stacklevel=3,
    )
    return None


def _check_representable(verts: Tensor, L: Tensor, mass: Tensor, *others: Tensor | None) -> None:
    """The operators, computed in float64, must fit verts' dtype: a float32 mesh of huge or tiny
    coordinates has masses, eigenvalues or eigenvectors beyond its range, or masses below its
    smallest normal number (a tetrahedral mesh of size 1e-15: masses of 1e-45)."""
    info = torch.finfo(verts.dtype)
    tensors = [t for t in (L, mass, *others) if t is not None]
    big = any(bool((t.abs() > info.max).any()) for t in tensors)
    small = bool(((mass > 0) & (mass < info.tiny)).any())
    if not (big or small):
        return
    extent = float(verts.detach().abs().max())
    what = "overflow" if big else "underflow"
    raise ValueError(
        f"the operators of this mesh {what} {verts.dtype} (coordinates up to {extent:.3g}: "
        f"masses and eigenvalues scale with powers of the size): rescale the mesh (e.g. "
        "torchcotan.cleaning.normalize_volume) or pass float64 verts"
    )


def _robust_operators(verts: Tensor, mesh: SimplexMesh) -> tuple[SparsityPattern, Tensor, Tensor]:
    """(pattern, L values on it, lumped masses) of the robust operators (see
    ``compute_operators``); the pattern holds the mesh's edges and the robust L's."""
    if mesh.n == 2:
        L, M = robust_laplacian(verts, mesh.simplices)
        L = L.coalesce()
        idx, vals = L.indices(), L.values()
        upper = idx[0] < idx[1]
        pattern = mesh.pattern.union(idx[:, upper].T)
        up, lo = pattern.edge_positions(idx[:, upper].T)
        values = vals.new_zeros(pattern.nnz).index_copy(0, up, vals[upper])
        values = values.index_copy(0, lo, vals[upper])
        diag = idx[0] == idx[1]
        values = values.index_copy(0, pattern.diag_pos[idx[0][diag]], vals[diag])
        return pattern, values, M.coalesce().values()
    sq = intrinsic_mollification(mesh.squared_edge_lengths(verts), mesh)
    L_values = mesh.pattern.laplacian_values(mesh.cotan_weights_intrinsic(sq)[None])[0]
    vol = mesh.simplex_volumes_intrinsic(sq)
    k = mesh.n + 1
    mass = vol.new_zeros(mesh.num_verts).index_add(
        0, mesh.simplices.reshape(-1), (vol / k).repeat_interleave(k)
    )
    return mesh.pattern, L_values, mass
