"""Every input check of the public API, in one place; messages say what was expected and what came."""

from __future__ import annotations

import math
import numbers
import operator
from collections.abc import Iterable
from typing import Any

import numpy as np
import torch
from torch import Tensor

_INT_DTYPES = (torch.int64, torch.int32, torch.int16, torch.int8, torch.uint8)


def _describe(x: Any) -> str:
    if isinstance(x, Tensor):
        return f"a {x.dtype} tensor of shape {tuple(x.shape)}"
    return f"{type(x).__name__}"


def check_simplices(simplices: Any, num_verts: int | None = None) -> Tensor:
    """Validate simplices (S, n+1) of integer indices; return them as contiguous int64."""
    if not isinstance(simplices, Tensor):
        raise TypeError(
            f"simplices must be a torch.Tensor of integer indices, got {_describe(simplices)}"
        )
    if simplices.dtype not in _INT_DTYPES:
        raise TypeError(
            f"simplices must have an integer dtype (int64 or int32), got {simplices.dtype}"
        )
    if simplices.ndim != 2 or simplices.shape[1] < 2:
        raise ValueError(
            f"simplices must have shape (S, n+1) with n >= 1, got {tuple(simplices.shape)}"
        )
    if num_verts is not None:
        check_num_verts(num_verts)
    if simplices.numel():
        lo, hi = int(simplices.min()), int(simplices.max())
        bound = num_verts if num_verts is not None else None
        if lo < 0 or (bound is not None and hi >= bound):
            raise ValueError(
                f"simplices index out of range: expected values in [0, {bound if bound is not None else 'V'}), "
                f"got values in [{lo}, {hi}]"
            )
    return simplices.to(torch.int64).contiguous()


def check_num_verts(num_verts: Any) -> int:
    """A vertex count as a Python int (ints, numpy integers and integer 0-d tensors taken)."""
    try:
        count = check_int(num_verts, "num_verts")
    except TypeError:
        count = -1
    if count < 0:
        raise ValueError(f"num_verts must be a non-negative int, got {num_verts!r}")
    return count


def check_real(value: Any, name: str) -> float:
    """A real number argument as a float: Python and numpy reals and one-element real tensors
    (any dtype but bool and complex) are taken; bools and anything else raise a TypeError."""
    if isinstance(value, Tensor):
        if value.dtype == torch.bool or value.is_complex():
            raise TypeError(f"{name} must be a real number, got a {value.dtype} tensor")
        if value.numel() != 1:
            raise ValueError(
                f"{name} must be a number or a one-element tensor, got shape {tuple(value.shape)}"
            )
        return float(value.detach())
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise TypeError(f"{name} must be a number, got {_describe(value)}")
    return float(value)


def as_int(value: Any) -> int | None:
    """value as a Python int where ``check_int`` takes it (ints, numpy integers, integer 0-d
    tensors; not bools), else None: for checks that raise their own error."""
    try:
        return check_int(value, "value")
    except TypeError:
        return None


def as_positive_ints(values: Any) -> tuple[int, ...] | None:
    """values as a tuple of ints >= 1 where they are an iterable of them (a list, a generator,
    a numpy array; not a string), else None."""
    if isinstance(values, (str, bytes)) or not isinstance(values, Iterable):
        return None
    out = []
    for v in values:
        i = as_int(v)
        if i is None or i < 1:
            return None
        out.append(i)
    return tuple(out)


def as_real(value: Any) -> float | None:
    """value as a float where ``check_real`` takes it (Python and numpy reals, one-element real
    tensors; not bools), else None."""
    try:
        return check_real(value, "value")
    except (TypeError, ValueError):
        return None


def check_int(value: Any, name: str) -> int:
    """An integer argument as a Python int: ints, numpy integers and integer 0-d tensors (anything
    with ``__index__``) are taken; bools, other tensors and other types raise a TypeError."""
    if isinstance(value, bool) or (
        isinstance(value, Tensor) and (value.is_floating_point() or value.ndim != 0)
    ):
        raise TypeError(f"{name} must be an int, got {value!r}")
    try:
        return operator.index(value)
    except TypeError:
        raise TypeError(f"{name} must be an int, got {_describe(value)}") from None


def check_bool(value: Any, name: str) -> bool:
    """A flag as a Python bool: bools and numpy bools are taken; anything else (a string such as
    "no", which is truthy, an int) raises a TypeError."""
    if isinstance(value, bool | np.bool_):
        return bool(value)
    got = _describe(value) if isinstance(value, Tensor) else repr(value)
    raise TypeError(f"{name} must be True or False, got {got}")


def widest_float(device: torch.device) -> torch.dtype:
    """The widest float dtype the device computes in: float64, float32 on MPS (no float64)."""
    return torch.float32 if device.type == "mps" else torch.float64


def check_not_meta(x: Tensor, name: str) -> None:
    """A ValueError for a tensor on the 'meta' device (no values: every check would fail deep
    inside with torch's message)."""
    if x.device.type == "meta":
        raise ValueError(f"{name} are on the 'meta' device, which holds no values to compute with")


def check_verts(verts: Any, num_verts: int, n: int, name: str = "verts") -> tuple[Tensor, bool]:
    """Validate verts (V, m) or (B, V, m); return them as (B, V, m) and whether a batch was given."""
    if not isinstance(verts, Tensor):
        raise TypeError(f"{name} must be a torch.Tensor, got {_describe(verts)}")
    if not verts.is_floating_point():
        raise TypeError(
            f"{name} must have a floating dtype (float32 or float64; float16 and bfloat16 are "
            f"computed in float64 too), got {verts.dtype}"
        )
    check_not_meta(verts, name)
    if verts.ndim not in (2, 3):
        raise ValueError(f"{name} must have shape (V, m) or (B, V, m), got {tuple(verts.shape)}")
    if verts.shape[-2] != num_verts:
        raise ValueError(
            f"{name} must have {num_verts} vertices (shape (..., {num_verts}, m)), got shape "
            f"{tuple(verts.shape)}; pass num_verts to cover unreferenced vertices"
        )
    m = verts.shape[-1]
    if n > m:
        raise ValueError(
            f"an n-simplex needs ambient dimension m >= n: simplices have n = {n}, {name} have m = {m}"
            " (simplices are rows of n + 1 vertex indices, shape (S, n + 1))"
        )
    if verts.numel():
        _check_coordinate_range(verts, n, name)
    batched = verts.ndim == 3
    return (verts if batched else verts.unsqueeze(0)), batched


# Volumes and weights are computed in float64 whatever the input: squared edge lengths and
# volumes must stay between 2^-1002 and 2^1000 (float64's normal numbers, with room for the
# degeneracy test's tolerance); volumes outside the input dtype's range are refused once
# computed (``check_volume_range``).
_LOG2_KERNEL_MAX = 1000.0
_LOG2_KERNEL_MIN = -1002.0  # float64's smallest normal number is 2^-1022


def _power_of_two(log2: float) -> str:
    """2^log2 in decimal, also where a float cannot hold it (2^-1200 is "5.81e-362")."""
    exponent = math.floor(log2 * math.log10(2.0))
    return f"{10.0 ** (log2 * math.log10(2.0) - exponent):.3g}e{exponent:+d}"


_SCALE_HINTS = {
    "verts": ("the coordinates", "verts / verts.abs().max()"),
    "sq_lengths": ("the squared lengths", "sq_lengths / sq_lengths.max()"),
}


def _check_size(log2_d: float, n: int, what: str, source: str) -> None:
    """Squared lengths and n-volumes of simplices with edges up to 2^log2_d long fit the
    float64 the kernels compute in (``what`` says what spans the mesh; ``source`` is "verts"
    or "sq_lengths", what to scale)."""
    thing, example = _SCALE_HINTS[source]
    exponent = max(2, n) * log2_d  # the squared lengths (curves) or the volumes bind
    if exponent < _LOG2_KERNEL_MIN:
        raise ValueError(
            f"{what}: the squared edge lengths and {n}-volumes of such a mesh (at most "
            f"{_power_of_two(exponent)}) underflow the float64 the kernels compute in; scale "
            f"{thing} up (e.g. {example})"
        )
    if exponent > _LOG2_KERNEL_MAX:
        raise ValueError(
            f"{what}: the squared edge lengths and {n}-volumes of such a mesh (up to "
            f"{_power_of_two(exponent)}) overflow the float64 the kernels compute in; scale "
            f"{thing} down (e.g. {example})"
        )


def _span(x: Tensor) -> tuple[float, float]:
    """(min, max) of x as floats, one host synchronisation; NaN and Inf propagate."""
    y = x.detach()
    lo, hi = torch.stack([y.min(), y.max()]).double().tolist()
    return lo, hi


def _check_coordinate_range(verts: Tensor, n: int, name: str) -> None:
    """Finite coordinates, and a span the kernels' float64 can represent: one host
    synchronisation.

    A mesh whose coordinates span s has edges no longer than d = s sqrt(m) and n-volumes no
    larger than d^n: where d^2 or d^n is below 2^-1002 (a surface spanning 1e-152) or above
    2^1000 (tets spanning 1e100), float64 loses them (zero volumes counted as degenerate, NaN
    weights)."""
    try:
        lo, hi = _span(verts)
    except RuntimeError:  # under vmap values cannot be read: the checks pass
        return
    if not (math.isfinite(lo) and math.isfinite(hi)):
        raise ValueError(f"{name} must be finite, got NaN or Inf coordinates")
    span = hi - lo
    if span == 0.0 or n < 1:
        return  # one point: every simplex is degenerate (zero volume, zero weight)
    log2_d = math.log2(span) + 0.5 * math.log2(verts.shape[-1])
    _check_size(log2_d, n, f"{name} span {span:.3g}", "verts")


def check_volume_range(vol: Tensor, n: int, source: Tensor, source_name: str) -> Tensor:
    """Volumes (B, S) computed in float64 and rounded to a narrower dtype must fit it: Inf
    where one passed its largest number, and where even the largest is below its smallest
    normal number every volume and mass has underflowed or lost its digits (zeros as well,
    where the mesh's size says they are not degenerate). One host synchronisation; none for
    float64 (the span check bounds it). ``source`` is what the volumes came from ("verts"
    (B, V, m) or "sq_lengths" (B, S, P))."""
    if vol.dtype == torch.float64 or vol.numel() == 0:
        return vol
    info = torch.finfo(vol.dtype)
    try:  # each mesh of a batch on its own: a tiny one must not hide behind a normal one
        tops = vol.detach().reshape(-1, vol.shape[-1]).amax(dim=1).double().tolist()
    except RuntimeError:  # vmap
        return vol
    thing, example = _SCALE_HINTS[source_name]
    for b, largest in enumerate(tops):
        of = f" (batch element {b})" if len(tops) > 1 else ""
        if largest > info.max:
            raise ValueError(
                f"simplex volumes must be finite: the mesh's {source_name}{of} give volumes "
                f"past {vol.dtype}'s largest number {info.max:.3g}; scale {thing} down (e.g. "
                f"{example}) or use float64"
            )
        if largest >= info.tiny:
            continue
        if largest == 0.0:  # all degenerate, or all underflowed: the size decides
            lo, hi = _span(source[b] if len(tops) > 1 else source)
            if source_name == "verts":
                log2_d = (
                    math.log2(hi - lo) + 0.5 * math.log2(source.shape[-1]) if hi > lo else -math.inf
                )
            else:
                log2_d = 0.5 * math.log2(hi) if hi > 0 else -math.inf
            if log2_d == -math.inf or n * log2_d >= math.log2(info.tiny):
                continue  # no extent, or room for normal volumes: degenerate simplices
        raise ValueError(
            f"the largest simplex volume of this mesh{of} is {largest:.3g}, below {vol.dtype}'s "
            f"smallest normal number {info.tiny:.3g}: its volumes and masses underflow to zero "
            f"or lose their digits; scale {thing} up (e.g. {example}) or use float64"
        )
    return vol


def check_field(X: Any, num_verts: int, batch: int | None, name: str = "X") -> tuple[Tensor, bool]:
    """Validate a per-vertex field (V, C) or (B, V, C); return it as (B', V, C) and batchedness."""
    if not isinstance(X, Tensor):
        raise TypeError(f"{name} must be a torch.Tensor, got {_describe(X)}")
    if not X.is_floating_point():
        raise TypeError(f"{name} must have a floating dtype, got {X.dtype}")
    if X.ndim not in (2, 3) or X.shape[-2] != num_verts:
        raise ValueError(
            f"{name} must have shape ({num_verts}, C) or (B, {num_verts}, C), got {tuple(X.shape)}"
        )
    if X.ndim == 3 and batch is not None and batch != 1 and X.shape[0] not in (1, batch):
        raise ValueError(
            f"{name} has batch size {X.shape[0]} but verts has batch size {batch}: they must "
            "match (or either be 1)"
        )
    check_finite(X, name)
    return (X if X.ndim == 3 else X.unsqueeze(0)), X.ndim == 3


def check_sq_lengths(sq: Any, num_simplices: int, n: int) -> tuple[Tensor, bool]:
    """Validate squared edge lengths (S, P) or (B, S, P), P = n(n+1)/2."""
    P = n * (n + 1) // 2
    if not isinstance(sq, Tensor):
        raise TypeError(f"sq_lengths must be a torch.Tensor, got {_describe(sq)}")
    if not sq.is_floating_point():
        raise TypeError(f"sq_lengths must have a floating dtype, got {sq.dtype}")
    if sq.ndim not in (2, 3) or sq.shape[-2:] != (num_simplices, P):
        raise ValueError(
            f"sq_lengths must have shape ({num_simplices}, {P}) or (B, {num_simplices}, {P}) "
            f"(one entry per local edge of each {n}-simplex, in simplex_edge_order({n})), "
            f"got {tuple(sq.shape)}"
        )
    if sq.numel():
        lo, hi = _span(sq)
        if not (math.isfinite(lo) and math.isfinite(hi)):
            raise ValueError("sq_lengths must be finite, got NaN or Inf")
        if lo < 0:
            raise ValueError(
                f"sq_lengths must be non-negative (squared lengths), got values down to {lo:.3g}"
            )
        if hi > 0:
            what = f"the longest edge of sq_lengths is {math.sqrt(hi):.3g}"
            _check_size(0.5 * math.log2(hi), n, what, "sq_lengths")
    return (sq if sq.ndim == 3 else sq.unsqueeze(0)), sq.ndim == 3


MASS_KINDS = ("lumped", "full", "voronoi")


def check_mass_kind(kind: Any, n: int | None = None) -> str:
    """A mass matrix kind: "lumped" (barycentric), "full" (P1) or "voronoi" (triangles only)."""
    if kind not in MASS_KINDS:
        raise ValueError(
            f'kind must be "lumped" or "full", got {kind!r} ("voronoi" too, for triangle meshes)'
        )
    if kind == "voronoi" and n is not None and n != 2:
        raise ValueError(
            f'kind="voronoi" is defined for triangle meshes (n = 2), got n = {n}: the '
            "circumcentric dual cells of tetrahedra and higher simplices have negative volume "
            'where the mesh is not Delaunay; use kind="lumped" or "full"'
        )
    return str(kind)


def check_floating(x: Any, name: str = "x") -> Tensor:
    """x must be a floating point torch.Tensor (float32, float64, ...); returns it."""
    if not isinstance(x, Tensor) or not x.is_floating_point():
        got = x.dtype if isinstance(x, Tensor) else type(x).__name__
        raise TypeError(f"{name} must be a floating point torch.Tensor, got {got}")
    return x


def check_like_params(x: Tensor, param: Tensor, name: str, owner: str, var: str) -> None:
    """x must have the dtype and device of a module's parameters (``param``): a TypeError or
    ValueError naming both, instead of torch's message from deep inside a product. ``owner``
    names the module's class, ``var`` a variable for it in the hint. Under an enabled autocast
    the dtypes may differ (autocast casts them)."""
    if x.device != param.device:
        raise ValueError(
            f"{name} is on {x.device} but the parameters of the {owner} are on "
            f"{param.device}: move one, e.g. {var}.to({str(x.device)!r})"
        )
    if x.dtype != param.dtype and not torch.is_autocast_enabled(x.device.type):
        raise TypeError(
            f"{name} is {x.dtype} but the parameters of the {owner} are {param.dtype}: "
            f"convert one, e.g. {var}.to({x.dtype}) or {name}.to({param.dtype})"
        )


def check_device(device: Any) -> torch.device | None:
    """A device that this torch build can allocate on (None passes): a ValueError that says so
    where it cannot (``"cuda"`` on a CPU build, an unknown string), instead of torch's
    AssertionError from the first copy."""
    if device is None:
        return None
    try:
        dev = torch.device(device)
    except (RuntimeError, TypeError):
        raise ValueError(
            f"device must be a torch.device or a string such as 'cpu' or 'cuda:0', got {device!r}"
        ) from None
    if dev.type == "meta":  # no values to compute with or copy
        raise ValueError(
            "device 'meta' holds no values: operators and meshes need a device with memory "
            "('cpu', 'cuda', ...)"
        )
    try:
        torch.empty(0, device=dev)
    except (RuntimeError, AssertionError) as err:
        raise ValueError(f"device {str(dev)!r} is not available here: {err}") from None
    return dev


LOG_HINT = (
    " (the log of a signature that is 0, as the HKS of a vertex without simplices is, gives "
    "-inf: clamp before the log, e.g. hks.clamp_min(1e-12).log())"
)


def all_true(condition: Tensor) -> bool:
    """``bool(condition.all())``, or True where the value cannot be read: under a function
    transform (``torch.func.vmap``), which has no data-dependent control flow, checks pass."""
    try:
        return bool(condition.all())
    except RuntimeError:  # vmap: "data-dependent control flow" is not supported
        return True


def check_finite(x: Tensor, name: str, hint: str = "") -> Tensor:
    """x must hold no NaN or Inf (one host synchronisation); returns it.

    The test is the sum's finiteness, exact in one direction (a NaN or Inf entry makes the sum
    NaN or Inf) and about 14x cheaper than ``isfinite(x).all()`` (17 against 240 us for
    1500 x 64 float32 on one thread, paid by every diffusion in a network); a sum that
    overflows is decided entry by entry."""
    if x.numel() == 0:
        return x
    y = x.detach()
    total = y.sum(dtype=torch.float64 if y.dtype == torch.float64 else torch.float32)
    if all_true(torch.isfinite(total)) or all_true(torch.isfinite(y)):
        return x
    bad = int((~torch.isfinite(y)).sum())
    raise ValueError(f"{name} must be finite, got {bad} NaN or Inf entries{hint}")


def check_eigenpairs(evals: Any, evecs: Any) -> None:
    """evals (k,) and evecs (V, k), finite floating point tensors."""
    check_floating(evals, "evals")
    check_floating(evecs, "evecs")
    check_finite(evals, "evals")
    check_finite(evecs, "evecs")
    if evals.ndim != 1 or evecs.ndim != 2 or evecs.shape[1] != evals.shape[0]:
        raise ValueError(
            "evals and evecs must have shapes (k,) and (V, k), got "
            f"{tuple(evals.shape)} and {tuple(evecs.shape)}"
        )
    if evals.dtype != evecs.dtype or evals.device != evecs.device:
        raise ValueError(
            f"evals and evecs must share dtype and device, got {evals.dtype} on {evals.device} "
            f"and {evecs.dtype} on {evecs.device}"
        )


def check_count_or_tensor(value: Any, name: str) -> int | Tensor:
    """value must be an int (a count: numpy integers taken) or a 1-D floating point tensor;
    returns it as a Python int or the tensor."""
    if isinstance(value, Tensor) and value.ndim == 1:
        if not value.is_floating_point():
            raise ValueError(
                f"{name} must be a 1-D floating point tensor, got {value.dtype} of shape "
                f"{tuple(value.shape)}"
            )
        return value
    if isinstance(value, Tensor) and value.ndim != 0:
        raise ValueError(
            f"{name} must be a 1-D floating point tensor, got shape {tuple(value.shape)}"
        )
    try:
        return check_int(value, name)
    except TypeError:
        raise TypeError(
            f"{name} must be an int or a 1-D torch.Tensor, got {_describe(value)}"
        ) from None
