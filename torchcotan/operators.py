"""``Operators`` (one mesh) and ``PackedOperators`` (a batch): what a diffusion network needs
from meshes, as plain tensors computed once (``torchcotan.compute_operators``), cacheable,
pickle and ``DataLoader`` safe, movable between devices with ``.to``.

The operators are constants: they carry no gradient to the positions (use ``SimplexMesh`` and
``laplacian_eigs`` directly for that).
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import torch
from torch import Tensor

from ._checks import as_int, check_device, check_finite
from .linalg.pattern import SparsityPattern

_OPTIONAL = ("grad_values", "frames", "simplices", "mass_values")


@dataclass(frozen=True, eq=False, repr=False)
class Operators:
    """Precomputed operators of one mesh.

    Attributes:
        mass: (V,) lumped vertex masses (the diagonal of M).
        L_values: (nnz,) values of the cotan Laplacian L (positive semidefinite) on ``pattern``.
        pattern: the ``SparsityPattern`` of L.
        evals: (k,) the smallest eigenvalues of ``L phi = lambda M phi``, ascending.
        evecs: (V, k) their M-orthonormal eigenvectors.
        grad_values: (d, nnz) the per-vertex gradient operator on ``pattern``
            (``functional.gradients.vertex_gradient_values``), or None.
        frames: (V, d, m) the frames its d components refer to, or None.
        simplices: (S, n + 1) the mesh's simplices (for outputs per simplex), or None.
        mass_values: (nnz,) the full (consistent) mass matrix on ``pattern`` when the eigenpairs
            are of that M (``compute_operators(kind="full")``), else None (M is ``diag(mass)``).
    """

    mass: Tensor
    L_values: Tensor
    pattern: SparsityPattern
    evals: Tensor
    evecs: Tensor
    grad_values: Tensor | None = None
    frames: Tensor | None = None
    simplices: Tensor | None = None
    mass_values: Tensor | None = None

    def __post_init__(self) -> None:
        _check_operators(self)

    @property
    def num_verts(self) -> int:
        return int(self.mass.shape[0])

    @property
    def k(self) -> int:
        """The number of eigenpairs."""
        return int(self.evals.shape[0])

    @property
    def L(self) -> Tensor:
        """L as a coalesced sparse COO tensor (V, V)."""
        return self.pattern.sparse(self.L_values)

    def __repr__(self) -> str:
        extra = "" if self.grad_values is None else f", gradient d={self.grad_values.shape[0]}"
        return (
            f"Operators(num_verts={self.num_verts}, nnz={self.pattern.nnz}, k={self.k}{extra}, "
            f"dtype={self.mass.dtype}, device={self.mass.device})"
        )

    def to(
        self,
        device: torch.device | str | torch.dtype | None = None,
        dtype: torch.dtype | None = None,
    ) -> Operators:
        """A copy on ``device`` and/or with floating tensors of ``dtype`` (``ops.to(dtype)``
        also works, as for tensors).

        A narrower dtype must hold the operators: a value beyond its range or a positive mass
        that would round to zero is a ValueError (rescale the mesh). Masses among its subnormal
        numbers are kept, with fewer digits; ``compute_operators`` on float32 verts is stricter
        and refuses masses below float32's smallest normal number."""
        device, dtype = _device_and_dtype(device, dtype)
        return Operators(
            pattern=self.pattern.to(device) if device is not None else self.pattern,
            **_moved(self, ("mass", "L_values", "evals", "evecs", *_OPTIONAL), device, dtype),
        )

    def state(self) -> dict[str, Tensor | int]:
        """Plain tensors, for ``torch.save`` (``Operators.from_state`` inverts it)."""
        out: dict[str, Tensor | int] = {
            "mass": self.mass,
            "L_values": self.L_values,
            "evals": self.evals,
            "evecs": self.evecs,
            "edges": self.pattern.edges,
            "num_verts": self.pattern.num_verts,
        }
        out.update({k: getattr(self, k) for k in _OPTIONAL if getattr(self, k) is not None})
        return out

    @staticmethod
    def from_state(state: dict[str, Tensor | int]) -> Operators:
        """The ``Operators`` of ``state()``'s dict (checked as the constructor checks)."""
        if not isinstance(state, dict):
            raise TypeError(
                f"state must be the dict of Operators.state(), got {type(state).__name__}"
            )
        missing = [k for k in _STATE_KEYS if k not in state]
        if missing:
            raise ValueError(
                f"state lacks {missing}: Operators.from_state needs the dict of Operators.state()"
            )
        # every known entry but num_verts is a tensor or (an optional one) None: a list was
        # dropped below (a KeyError, or an optional field silently lost)
        bad = [
            f"{k!r} ({type(v).__name__})"
            for k, v in state.items()
            if k in (*_STATE_KEYS, *_OPTIONAL)
            and k not in ("num_verts", "edges")  # (checked by _check_state_edges)
            and not isinstance(v, Tensor)
            and not (v is None and k in _OPTIONAL)
        ]
        if bad:
            raise TypeError(f"state's entries must be tensors, got {', '.join(bad)}")
        tensors = {k: v for k, v in state.items() if isinstance(v, Tensor)}
        num_verts = _check_state_edges(state["edges"], state["num_verts"])
        pattern = SparsityPattern.from_edges(tensors["edges"], num_verts)
        for name in ("mass", "L_values", "evals", "evecs", *_OPTIONAL):
            t = state.get(name)
            if name != "simplices" and isinstance(t, Tensor) and t.is_floating_point():
                check_finite(t, f"state[{name!r}]")
        if isinstance(state["mass"], Tensor) and bool((state["mass"] < 0).any()):
            raise ValueError("state['mass'] must be non-negative (vertex masses)")
        return Operators(
            tensors["mass"],
            tensors["L_values"],
            pattern,
            tensors["evals"],
            tensors["evecs"],
            **{k: tensors.get(k) for k in _OPTIONAL},
        )


def _device_and_dtype(device: Any, dtype: Any) -> tuple[torch.device | None, Any]:
    """``.to``'s arguments: ``(device, dtype)``, ``(dtype)`` or keywords, as for tensors."""
    if isinstance(device, torch.dtype):
        if dtype is not None:
            raise TypeError(
                f"to() takes one dtype, got {device} and {dtype}: call .to(device, dtype) or "
                ".to(dtype)"
            )
        device, dtype = None, device
    return check_device(device), dtype


_STATE_KEYS = ("mass", "L_values", "evals", "evecs", "edges", "num_verts")


def _check_state_edges(edges: Any, num_verts: Any) -> int:
    """A state's edges: (E, 2) integers, ``0 <= lo < hi < num_verts``, sorted and unique (what
    ``SparsityPattern.from_edges`` builds its layout from, unchecked); returns num_verts."""
    V = as_int(num_verts)
    if V is None or V < 0:
        raise ValueError(f"state['num_verts'] must be a non-negative int, got {num_verts!r}")
    if not isinstance(edges, Tensor) or edges.is_floating_point() or edges.is_complex():
        got = edges.dtype if isinstance(edges, Tensor) else type(edges).__name__
        raise TypeError(f"state['edges'] must be an integer tensor (E, 2), got {got}")
    if edges.ndim != 2 or edges.shape[1] != 2:
        raise ValueError(f"state['edges'] must have shape (E, 2), got {tuple(edges.shape)}")
    if edges.shape[0] == 0:
        return V
    e = edges.detach().cpu().to(torch.int64)
    lo, hi = e[:, 0], e[:, 1]
    if not bool(((lo >= 0) & (lo < hi) & (hi < V)).all()):
        raise ValueError(
            f"state['edges'] must hold pairs 0 <= lo < hi < num_verts = {V}, got values in "
            f"[{int(e.min())}, {int(e.max())}] (or pairs with lo >= hi)"
        )
    key = lo * V + hi
    if not bool((key[1:] > key[:-1]).all()):
        raise ValueError(
            "state['edges'] must be sorted and unique (as Operators.state() saves them)"
        )
    return V


def _check_operators(ops: Operators) -> None:
    """Shapes, dtypes and devices of an ``Operators`` agree (see its attributes): a mismatch is
    a ValueError here that names the attribute, not a shape error deep in a layer."""
    for name in ("mass", "L_values", "evals", "evecs", "mass_values", "grad_values", "frames"):
        t = getattr(ops, name)
        if t is None and name in _OPTIONAL:
            continue
        if not isinstance(t, Tensor) or not t.is_floating_point():
            got = t.dtype if isinstance(t, Tensor) else type(t).__name__
            raise TypeError(f"Operators.{name} must be a floating point tensor, got {got}")
    if not isinstance(ops.pattern, SparsityPattern):
        raise TypeError(
            f"Operators.pattern must be a SparsityPattern, got {type(ops.pattern).__name__}"
        )
    V, nnz = ops.pattern.num_verts, ops.pattern.nnz
    k = ops.evals.shape[0] if ops.evals.ndim == 1 else -1
    expected: dict[str, tuple[int, ...]] = {
        "mass": (V,),
        "L_values": (nnz,),
        "evals": (k,),
        "evecs": (V, k),
        "mass_values": (nnz,),
    }
    grad = ops.grad_values
    if grad is not None:
        expected["grad_values"] = (grad.shape[0] if grad.ndim == 2 else -1, nnz)
        if ops.frames is not None:
            m = ops.frames.shape[-1] if ops.frames.ndim == 3 else -1
            expected["frames"] = (V, expected["grad_values"][0], m)
    for name, shape in expected.items():
        t = getattr(ops, name)
        if t is not None and tuple(t.shape) != shape:
            raise ValueError(
                f"Operators.{name} must have shape {shape} for a pattern of {V} vertices and "
                f"{nnz} entries (and {k} eigenpairs), got {tuple(t.shape)}"
            )
    if ops.simplices is not None:
        if ops.simplices.ndim != 2 or ops.simplices.is_floating_point():
            raise ValueError(
                f"Operators.simplices must be an integer tensor (S, n + 1), got "
                f"{ops.simplices.dtype} of shape {tuple(ops.simplices.shape)}"
            )
        if ops.simplices.numel():
            lo, hi = torch.stack([ops.simplices.min(), ops.simplices.max()]).tolist()
            if lo < 0 or hi >= V:
                raise ValueError(
                    f"Operators.simplices must index the {V} vertices, got indices in [{lo}, {hi}]"
                )
    floats = [
        t
        for t in (getattr(ops, n) for n in ("mass", "L_values", "evals", "evecs", *_OPTIONAL))
        if t is not None and t.is_floating_point()
    ]
    if len({t.dtype for t in floats}) > 1 or len({t.device for t in floats}) > 1:
        raise ValueError(
            "Operators' tensors must share one dtype and device, got "
            f"{sorted({str(t.dtype) for t in floats})} on {sorted({str(t.device) for t in floats})}"
        )


def _check_fits(obj: Any, names: Sequence[str], dtype: torch.dtype) -> None:
    """The operators must fit a narrower dtype (float16, bfloat16, float32 from float64): no
    value beyond its range, no positive mass that would round to zero (below its smallest
    subnormal number; masses among the subnormals keep fewer digits, as in torch's casts)."""
    info, src = torch.finfo(dtype), torch.finfo(obj.mass.dtype)
    if info.bits >= src.bits and info.max >= src.max and info.tiny <= src.tiny:
        return
    smallest = info.tiny * info.eps
    tensors = [
        t for t in (getattr(obj, n) for n in names) if t is not None and t.is_floating_point()
    ]
    top = 0.0
    for t in tensors:
        if t.numel():
            lo, hi = t.aminmax()  # no copy, unlike abs().max()
            top = max(top, -float(lo), float(hi))
    mass = obj.mass[obj.mass > 0]
    low = float(mass.min()) if mass.numel() else info.tiny
    if top <= info.max and low >= smallest:
        return
    raise ValueError(
        f"these operators do not fit {dtype}: values up to {top:.3g} and masses down to "
        f"{low:.3g}, where {dtype} holds {smallest:.3g} to {info.max:.3g} (masses and "
        "eigenvalues scale with powers of the mesh's size): rescale the mesh (e.g. "
        "torchcotan.cleaning.normalize_volume) before compute_operators, or keep float32 "
        "operators (autocast regions and the layers cast where they need to)"
    )


def _moved(
    obj: Any, names: Sequence[str], device: torch.device | str | None, dtype: torch.dtype | None
) -> dict[str, Any]:
    if dtype is not None and not (isinstance(dtype, torch.dtype) and dtype.is_floating_point):
        raise TypeError(f"dtype must be a floating point torch.dtype, got {dtype!r}")
    if dtype is not None:
        _check_fits(obj, names, dtype)
    out: dict[str, Any] = {}
    for name in names:
        t = getattr(obj, name)
        if t is None:
            out[name] = None
        elif t.is_floating_point():
            out[name] = t.to(device=device, dtype=dtype)
        else:
            out[name] = t.to(device=device)
    return out


@dataclass(frozen=True, eq=False, repr=False)
class PackedOperators:
    """The operators of several meshes as one block-diagonal set (``pack_operators``).

    Per-vertex data of all meshes are concatenated, mesh after mesh ((sum V_i, ...) tensors); L
    and the gradient operator live on one block-diagonal ``pattern``, so every sparse product
    and solve is one call for the whole batch. The eigenbases are padded to (B, V_max, k_max)
    (zeros beyond each mesh's V_i and k_i); spectral diffusion multiplies each mesh's rows by
    the first V_i rows of its block (products per mesh, no copies), or, for small meshes, runs
    two batched products over the padded layout (``functional.diffusion.PACKED_PER_MESH_VERTS``).

    Attributes:
        mass: (sum V_i,). L_values: (sum nnz_i,). pattern: block diagonal.
        evals: (B, k_max), zero-padded. evecs: (B, V_max, k_max), zero-padded.
        vert_to_mesh: (sum V_i,) int64 mesh of every vertex. pad_index: (sum V_i,) int64 row of
            every vertex in the padded (B * V_max) layout.
        grad_values: (d, sum nnz_i) or None; frames: (sum V_i, d, m) or None.
        simplices: (sum S_i, n + 1) with vertex offsets, or None; simplex_to_mesh: (sum S_i,).
        mass_values: (sum nnz_i,) the eigenproblems' mass matrices on ``pattern`` when some
            mesh's is full (the others' diagonals), else None.
        sizes: V_i of every mesh.
    """

    mass: Tensor
    L_values: Tensor
    pattern: SparsityPattern
    evals: Tensor
    evecs: Tensor
    vert_to_mesh: Tensor
    pad_index: Tensor
    sizes: tuple[int, ...]
    grad_values: Tensor | None = None
    frames: Tensor | None = None
    simplices: Tensor | None = None
    simplex_to_mesh: Tensor | None = None
    mass_values: Tensor | None = None

    @property
    def num_verts(self) -> int:
        return int(self.mass.shape[0])

    @property
    def num_meshes(self) -> int:
        return len(self.sizes)

    def __repr__(self) -> str:
        return (
            f"PackedOperators(meshes={self.num_meshes}, num_verts={self.num_verts}, "
            f"nnz={self.pattern.nnz}, k={self.evals.shape[1]}, dtype={self.mass.dtype}, "
            f"device={self.mass.device})"
        )

    def to(
        self,
        device: torch.device | str | torch.dtype | None = None,
        dtype: torch.dtype | None = None,
    ) -> PackedOperators:
        """A copy on ``device`` and/or with floating tensors of ``dtype`` (``ops.to(dtype)``
        also works, as for tensors)."""
        device, dtype = _device_and_dtype(device, dtype)
        names = (
            "mass",
            "L_values",
            "evals",
            "evecs",
            "vert_to_mesh",
            "pad_index",
            *_OPTIONAL,
            "simplex_to_mesh",
        )
        return PackedOperators(
            pattern=self.pattern.to(device) if device is not None else self.pattern,
            sizes=self.sizes,
            **_moved(self, names, device, dtype),
        )


def pack_operators(ops: Sequence[Operators] | Iterable[Operators]) -> PackedOperators:
    """Pack the ``Operators`` of several meshes (any sizes, any k) into one ``PackedOperators``.

    All must share dtype and device. The gradient operators, frames and simplices are packed
    when every mesh has them and they agree in shape (the same number d of gradient components
    with frames of one shape (d, m), simplex dimension); otherwise the packed set holds none of
    that kind (a batch that mixes surfaces and volumes, or surfaces in R^3 and flat meshes in
    R^2, can still diffuse, not take gradients).
    """
    if isinstance(ops, Operators):
        raise ValueError("pack_operators takes a non-empty sequence of Operators, got one")
    if not isinstance(ops, Sequence):
        if not isinstance(ops, Iterable):
            raise TypeError(
                f"pack_operators takes a sequence of Operators, got {type(ops).__name__}"
            )
        ops = list(ops)  # a generator, say
    if len(ops) == 0:
        raise ValueError("pack_operators takes a non-empty sequence of Operators")
    bad = [i for i, o in enumerate(ops) if not isinstance(o, Operators)]
    if bad:
        raise TypeError(
            f"pack_operators takes Operators, got {type(ops[bad[0]]).__name__} at {bad[0]}"
        )
    first = ops[0]
    for i, o in enumerate(ops):
        if o.mass.dtype != first.mass.dtype or o.mass.device != first.mass.device:
            raise ValueError(
                f"ops[{i}] is {o.mass.dtype} on {o.mass.device} but ops[0] is "
                f"{first.mass.dtype} on {first.mass.device}: pack operators of one dtype and device"
            )
    sizes = tuple(o.num_verts for o in ops)
    dev = first.mass.device
    offsets = torch.tensor((0, *sizes), device=dev).cumsum(0)
    edges = torch.cat([o.pattern.edges + offsets[i] for i, o in enumerate(ops)])
    pattern = SparsityPattern.from_edges(edges, int(offsets[-1]))
    B, Vmax, kmax = len(ops), max(sizes), max(o.k for o in ops)
    evals = first.evals.new_zeros((B, kmax))
    evecs = first.evecs.new_zeros((B, Vmax, kmax))
    for i, o in enumerate(ops):
        evals[i, : o.k] = o.evals
        evecs[i, : o.num_verts, : o.k] = o.evecs
    vert_to_mesh = torch.repeat_interleave(
        torch.arange(B, device=dev), torch.tensor(sizes, device=dev)
    )
    local = torch.arange(int(offsets[-1]), device=dev) - offsets[vert_to_mesh]
    optional: dict[str, Tensor | None] = {name: None for name in (*_OPTIONAL, "simplex_to_mesh")}
    frames = [o.frames for o in ops]
    same_frames = (
        all(f is not None for f in frames)
        and len({f.shape[1:] for f in frames if f is not None}) == 1
    )
    if same_frames:
        optional["frames"] = torch.cat(frames)  # type: ignore[arg-type]
    grads = [o.grad_values for o in ops]
    if (
        all(g is not None for g in grads)
        and len({g.shape[0] for g in grads if g is not None}) == 1
        and (same_frames or all(f is None for f in frames))
    ):  # the gradients' meaning is their frames': surfaces in R^3 and flat meshes in R^2 both
        # have d = 2 but take different gradient features
        optional["grad_values"] = torch.cat(grads, 1)  # type: ignore[arg-type]
    simplices = [o.simplices for o in ops]
    if (
        all(s is not None for s in simplices)
        and len({s.shape[1] for s in simplices if s is not None}) == 1
    ):
        simp = [s + offsets[i] for i, s in enumerate(simplices)]  # type: ignore[operator]
        optional["simplices"] = torch.cat(simp)
        optional["simplex_to_mesh"] = torch.repeat_interleave(
            torch.arange(B, device=dev), torch.tensor([s.shape[0] for s in simp], device=dev)
        )
    if any(o.mass_values is not None for o in ops):
        optional["mass_values"] = torch.cat(
            [
                o.mass_values if o.mass_values is not None else o.pattern.diagonal_values(o.mass)
                for o in ops
            ]
        )
    return PackedOperators(
        torch.cat([o.mass for o in ops]),
        torch.cat([o.L_values for o in ops]),
        pattern,
        evals,
        evecs,
        vert_to_mesh,
        vert_to_mesh * Vmax + local,
        sizes,
        **optional,
    )
