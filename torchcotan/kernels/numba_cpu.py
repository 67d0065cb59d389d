"""The numba backend: fused CPU kernels for float32 / float64 tensors (the default on the CPU).

Wraps the compiled loops of ``_numba_simplex`` (per-simplex quantities, unrolled for triangles
and tetrahedra in R^3) and ``_numba_sparse`` (topology, assembly, CSR products) in the interface
of ``torchcotan/kernels/__init__.py``. Parallel scatters are deterministic: each thread sums its
contiguous range of simplices into its own slab, and the slabs are added in a fixed order.

Threads: numba's OpenMP pool shares libgomp with torch, and a parallel launch sets the OpenMP
thread count of the launching thread. Every launch therefore runs with as many numba threads as
``torch.get_num_threads()`` (at most ``NUMBA_NUM_THREADS``) and leaves torch's setting as it was:
``torch.set_num_threads`` is the one knob for both.

Serial twins: every parallel kernel also exists compiled without ``parallel`` (``serial_twin``,
from the same source), which small inputs (below ``PARALLEL_WORK`` items) and one-thread settings
run instead. On the meshes of real datasets the parallel launch costs more than it saves, and a
parallel kernel takes 1.5-6 s to compile against well under a second for its twin: a fresh
environment's first call on a small mesh compiles only the twins (all are cached on disk by
numba after that), and a parallel kernel is compiled the first time a large input needs it.
"""

from __future__ import annotations

import contextlib
import types
from collections.abc import Iterator
from typing import Any

import numba
import numpy as np
import torch
from torch import Tensor

from . import _numba_dense as nbd
from . import _numba_frames as nbf
from . import _numba_simplex as nbk
from . import _numba_sparse as nbs
from . import torch_ops
from .edges import pair_index_table, simplex_edge_order
from .layout import RowLayout

TAKES = "CPU float32/float64 tensors"
FORK_SAFE = False  # GNU OpenMP's pool does not survive fork
_FLOATS = (torch.float32, torch.float64)
_state = {"started": False}

# (n, m) -> unrolled kernel; other shapes take the generic loops.
_EDGE_WEIGHTS = {(2, 3): nbk.edge_weights_forward_tri3, (3, 3): nbk.edge_weights_forward_tet3}
_VOLUMES = {(2, 3): nbk.volumes_forward_tri3, (3, 3): nbk.volumes_forward_tet3}


PARALLEL_WORK = 1 << 16  # items (simplices, rows) from which a parallel kernel is launched
_TWINS: dict[Any, Any] = {}


def serial_twin(kernel: Any) -> Any:
    """The kernel (a numba dispatcher) compiled from the same source without ``parallel``
    (``prange`` is then ``range``), made once and cached on disk under its own name."""
    twin = _TWINS.get(kernel)
    if twin is None:
        f = kernel.py_func
        g = types.FunctionType(
            f.__code__, f.__globals__, f.__name__ + "_serial", f.__defaults__, f.__closure__
        )
        g.__qualname__ = f.__qualname__ + "_serial"  # numba's cache files are named after it
        g.__module__ = f.__module__
        g.__doc__ = f.__doc__
        drop = ("parallel", "nopython")  # njit sets nopython itself (and warns when given it)
        options = {k: v for k, v in kernel.targetoptions.items() if k not in drop}
        twin = _TWINS[kernel] = numba.njit(cache=True, **options)(g)
    return twin


def _pick(kernel: Any, work: int) -> Any:
    """The parallel kernel for large work on more than one thread, else its serial twin (call
    inside ``_threads``)."""
    if work >= PARALLEL_WORK and numba.get_num_threads() > 1:
        return kernel
    return serial_twin(kernel)


def supports(t: Tensor) -> bool:
    return t.device.type == "cpu" and (t.dtype in _FLOATS or t.dtype == torch.int64)


def started() -> bool:
    """Whether this process has launched a parallel kernel (numba's thread pool is up)."""
    return _state["started"]


@contextlib.contextmanager
def _threads() -> Iterator[None]:
    """numba's thread count follows torch's for one launch; torch's is restored after."""
    before = torch.get_num_threads()
    numba.set_num_threads(max(1, min(before, numba.config.NUMBA_NUM_THREADS)))  # type: ignore[attr-defined]
    _state["started"] = True
    try:
        yield
    finally:
        if torch.get_num_threads() != before:
            torch.set_num_threads(before)


def _np(t: Tensor) -> np.ndarray:
    return t.detach().contiguous().numpy()


def _pairs(n: int) -> tuple[np.ndarray, np.ndarray]:
    order = simplex_edge_order(n).numpy()
    return np.ascontiguousarray(order[:, 0]), np.ascontiguousarray(order[:, 1])


def _num_parts(S: int) -> int:
    """Slabs for the deterministic parallel scatter: one per thread, none idle on small meshes."""
    return max(1, min(numba.get_num_threads(), S // 4096))


def _sum_slabs(partial: np.ndarray) -> np.ndarray:
    return partial[0] if partial.shape[0] == 1 else partial.sum(0)


def edge_weights(
    verts: Tensor, simplices: Tensor, pair_edge: Tensor, num_edges: int, tol: float
) -> Tensor:
    v, s = _np(verts), _np(simplices)
    pa, pb = _pairs(s.shape[1] - 1)
    kernel = _EDGE_WEIGHTS.get((s.shape[1] - 1, v.shape[2]), nbk.edge_weights_forward)
    with _threads():
        partial = np.zeros((_num_parts(s.shape[0]), v.shape[0], num_edges + 1), dtype=v.dtype)
        _pick(kernel, v.shape[0] * s.shape[0])(v, s, _np(pair_edge), pa, pb, tol, partial)
    return torch.from_numpy(_sum_slabs(partial)[:, :num_edges])


def edge_weights_backward(
    verts: Tensor, simplices: Tensor, pair_edge: Tensor, tol: float, wbar: Tensor
) -> Tensor:
    B, V, m = verts.shape
    v, s = _np(verts), _np(simplices)
    pa, pb = _pairs(s.shape[1] - 1)
    wb = np.zeros((B, wbar.shape[1] + 1), dtype=v.dtype)  # + the dropped-pair slot
    wb[:, :-1] = _np(wbar)
    with _threads():
        partial = np.zeros((_num_parts(s.shape[0]), B, V, m), dtype=v.dtype)
        kernel = _pick(nbk.edge_weights_backward, B * s.shape[0])
        kernel(v, s, _np(pair_edge), pa, pb, tol, wb, partial)
    return torch.from_numpy(_sum_slabs(partial))


def volumes(verts: Tensor, simplices: Tensor, tol: float) -> Tensor:
    v, s = _np(verts), _np(simplices)
    vol = np.empty((v.shape[0], s.shape[0]), dtype=v.dtype)
    kernel = _VOLUMES.get((s.shape[1] - 1, v.shape[2]), nbk.volumes_forward)
    with _threads():
        _pick(kernel, v.shape[0] * s.shape[0])(v, s, tol, vol)
    return torch.from_numpy(vol)


def volumes_backward(verts: Tensor, simplices: Tensor, tol: float, volbar: Tensor) -> Tensor:
    B, V, m = verts.shape
    v, s = _np(verts), _np(simplices)
    pa, pb = _pairs(s.shape[1] - 1)
    with _threads():
        partial = np.zeros((_num_parts(s.shape[0]), B, V, m), dtype=v.dtype)
        kernel = _pick(nbk.volumes_backward, B * s.shape[0])
        kernel(v, s, pa, pb, tol, _np(volbar.to(verts.dtype)), partial)
    return torch.from_numpy(_sum_slabs(partial))


def intrinsic(sq: Tensor, n: int, tol: float) -> tuple[Tensor, Tensor, Tensor]:
    s = _np(sq)
    pa, pb = _pairs(n)
    pidx = np.asarray(pair_index_table(n), dtype=np.int64)
    w = np.empty(s.shape, dtype=s.dtype)
    vol = np.empty(s.shape[:2], dtype=s.dtype)
    status = np.empty(s.shape[:2], dtype=np.int8)
    with _threads():
        kernel = _pick(nbk.intrinsic_forward, s.shape[0] * s.shape[1])
        kernel(s, pa, pb, pidx, tol, w, vol, status)
    return torch.from_numpy(w), torch.from_numpy(vol), torch.from_numpy(status)


def intrinsic_backward(sq: Tensor, n: int, tol: float, wbar: Tensor) -> Tensor:
    s = _np(sq)
    pa, pb = _pairs(n)
    pidx = np.asarray(pair_index_table(n), dtype=np.int64)
    out = np.empty(s.shape, dtype=s.dtype)
    with _threads():
        kernel = _pick(nbk.intrinsic_backward, s.shape[0] * s.shape[1])
        kernel(s, pa, pb, pidx, tol, _np(wbar.to(sq.dtype)), out)
    return torch.from_numpy(out)


def unique_edges(simplices: Tensor, num_verts: int) -> tuple[Tensor, Tensor, Tensor]:
    pa, pb = _pairs(simplices.shape[1] - 1)
    with _threads():
        kernel = _pick(nbs.build_edges, num_verts)
        edges, pair_edge, edge_ptr = kernel(
            _np(simplices), pa, pb, num_verts, numba.get_num_threads()
        )
    S, P = simplices.shape[0], pa.shape[0]
    pair_edge = torch.from_numpy(pair_edge).view(S, P)
    return torch.from_numpy(edges), pair_edge, torch.from_numpy(edge_ptr)


def row_layout(edges: Tensor, edge_ptr: Tensor, num_verts: int) -> RowLayout:
    e, ptr = _np(edges), _np(edge_ptr)
    lower_ptr, lower_edge, row_ptr, cols, upper_pos, lower_pos, diag_pos = nbs.build_rows(
        e, ptr, num_verts
    )
    return RowLayout(
        *(torch.from_numpy(a) for a in (ptr, lower_ptr, lower_edge, row_ptr, cols)),
        *(torch.from_numpy(a) for a in (upper_pos, lower_pos, diag_pos)),
    )


def assemble(
    layout: RowLayout, edges: Tensor, off: Tensor, diag: Tensor | None, sign: float
) -> Tensor:
    B = off.shape[0]
    out = np.empty((B, layout.cols.shape[0]), dtype=_np(off).dtype)
    d = _np(diag) if diag is not None else np.zeros((1, 1), dtype=out.dtype)
    with _threads():
        _pick(nbs.assemble_rows, B * (layout.row_ptr.shape[0] - 1))(
            _np(off),
            d,
            sign,
            diag is None,
            _np(layout.edge_ptr),
            _np(layout.lower_ptr),
            _np(layout.lower_edge),
            _np(layout.row_ptr),
            out,
        )
    return torch.from_numpy(out)


def csr_matmul(layout: RowLayout, values: Tensor, X: Tensor) -> Tensor:
    vals = _np(values)
    x = _np(X.to(values.dtype))
    y = np.empty(x.shape, dtype=vals.dtype)
    with _threads():
        kernel = _pick(nbs.csr_matmul, vals.shape[0] * max(1, x.shape[1]) // 16)
        kernel(_np(layout.row_ptr), _np(layout.cols), vals, x, y)
    return torch.from_numpy(y)


def csr_matmul_multi(layout: RowLayout, values: Tensor, X: Tensor) -> Tensor:
    vals = _np(values)
    x = _np(X.to(values.dtype))
    y = np.empty((x.shape[0], vals.shape[0], x.shape[1]), dtype=vals.dtype)
    with _threads():
        kernel = _pick(nbs.csr_matmul_multi, vals.size * max(1, x.shape[1]) // 16)
        kernel(_np(layout.row_ptr), _np(layout.cols), vals, x, y)
    return torch.from_numpy(y)


def csr_matmul_multi_t(layout: RowLayout, tpos: Tensor, values: Tensor, G: Tensor) -> Tensor:
    vals = _np(values)
    g = _np(G.to(values.dtype))
    y = np.empty((g.shape[0], g.shape[2]), dtype=vals.dtype)
    with _threads():
        kernel = _pick(nbs.csr_matmul_multi_t, vals.size * max(1, g.shape[2]) // 16)
        kernel(_np(layout.row_ptr), _np(layout.cols), _np(tpos), vals, g, y)
    return torch.from_numpy(y)


def csr_sampled_dots(layout: RowLayout, G: Tensor, X: Tensor) -> Tensor:
    g = _np(G)
    x = _np(X.to(G.dtype))
    y = np.empty((g.shape[1], layout.cols.shape[0]), dtype=g.dtype)
    with _threads():
        kernel = _pick(nbs.csr_sampled_dots, y.size * max(1, x.shape[1]) // 16)
        kernel(_np(layout.row_ptr), _np(layout.cols), g, x, y)
    return torch.from_numpy(y)


def vertex_gradient(
    verts: Tensor,
    simplices: Tensor,
    pair_edge: Tensor,
    frames: Tensor,
    scale: Tensor,
    layout: RowLayout,
    tol: float,
) -> Tensor:
    v = _np(verts.to(torch.float64))
    S, k = simplices.shape
    pidx = np.asarray(pair_index_table(k - 1), dtype=np.int64)
    with _threads():
        partial = np.zeros((_num_parts(S), frames.shape[1], layout.cols.shape[0]))
        kernel = nbk.vertex_gradient_tri3 if (k, v.shape[1]) == (3, 3) else nbk.vertex_gradient
        _pick(kernel, S * k)(
            v,
            _np(simplices),
            _np(pair_edge),
            pidx,
            _np(layout.upper_pos),
            _np(layout.lower_pos),
            _np(layout.diag_pos),
            _np(frames.to(torch.float64)),
            _np(scale.to(torch.float64)),
            tol,
            partial,
        )
    return torch.from_numpy(_sum_slabs(partial)).to(verts.dtype)


def _dense(kernel: Any, work: int, *arrays: np.ndarray) -> None:
    """Run an elementwise kernel of ``_numba_dense``: its serial twin on one torch thread or
    small work (no thread pool touched), else in parallel on torch's thread count."""
    if work < PARALLEL_WORK or torch.get_num_threads() == 1:
        serial_twin(kernel)(*arrays)
        return
    with _threads():
        kernel(*arrays)


def relu_dropout_bits_(h: Tensor, words: Tensor) -> Tensor:
    flat = h.view(-1).numpy()  # h is contiguous (checked by the caller): in place
    _dense(nbd.relu_dropout_bits, flat.size, flat, _np(words))
    return h


def surface_normal_sums(verts: Tensor, faces: Tensor, sign: Tensor) -> tuple[Tensor, Tensor]:
    V = verts.shape[0]
    summed, total = np.zeros((V, 3)), np.zeros(V)
    nbf.surface_normal_sums(
        _np(verts.to(torch.float64)), _np(faces), _np(sign.to(torch.float64)), summed, total
    )
    return torch.from_numpy(summed).to(verts.dtype), torch.from_numpy(total).to(verts.dtype)


def consistently_wound(faces: Tensor, pair_edge: Tensor, num_edges: int) -> bool:
    # the torch ops: 0.1 ms on a 3,000-face mesh, and no compilation in a fresh environment
    return torch_ops.consistently_wound(faces, pair_edge, num_edges)


def tangent_frames(normals: Tensor, used: Tensor) -> Tensor:
    frames = np.empty((normals.shape[0], 2, 3))
    nbf.tangent_frames(_np(normals.to(torch.float64)), _np(used), frames)
    return torch.from_numpy(frames).to(normals.dtype)


def dot_tanh(a: Tensor, b: Tensor) -> Tensor:
    if a.dtype != torch.float32:  # the kernel's tanh is float32's: float64 takes torch's
        return torch_ops.dot_tanh(a, b)
    f = torch.empty((a.shape[0], a.shape[2]), dtype=a.dtype)
    _dense(nbd.dot_tanh_f32, a.numel(), _np(a), _np(b), f.numpy())
    return f


def dot_tanh_grad(df: Tensor, f: Tensor, b: Tensor) -> Tensor:
    q = torch.empty(b.shape, dtype=b.dtype)
    _dense(nbd.dot_tanh_grad, b.numel(), _np(df), _np(f), _np(b), q.numpy())
    return q


def dot_tanh_grad_add_(dg: Tensor, df: Tensor, f: Tensor, b: Tensor) -> Tensor:
    out = dg.numpy()  # in place (a strided view writes through too)
    _dense(nbd.dot_tanh_grad_add, b.numel(), out, _np(df), _np(f), _np(b))
    return dg


def csr_dense_product(
    indptr: np.ndarray, indices: np.ndarray, data: np.ndarray, X: np.ndarray
) -> np.ndarray:
    """``A @ X`` (n, r), C-ordered, for the float64 CSR matrix (indptr, indices, data) and a
    float64 X (n', r): the serial CSR kernel (several times faster than scipy's ``csr_matvecs``
    for tens of columns; serial, so that it never starts numba's thread pool, and fork safe)."""
    x = np.ascontiguousarray(X, dtype=np.float64)
    out = np.empty((indptr.shape[0] - 1, x.shape[1]))
    serial_twin(nbs.csr_matmul)(
        indptr.astype(np.int64, copy=False),
        indices.astype(np.int64, copy=False),
        np.ascontiguousarray(data, dtype=np.float64),
        x,
        out,
    )
    return out
