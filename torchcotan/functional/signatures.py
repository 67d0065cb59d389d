"""Heat and wave kernel signatures from an eigenbasis, their default times and energies, and the
heat decay ``exp(-lambda t)`` shared with spectral diffusion."""

from __future__ import annotations

import math

import torch
from torch import Tensor

from .._checks import as_int, check_count_or_tensor, check_eigenpairs, check_real


def positive_eigenvalues(evals: Tensor) -> Tensor:
    """(k,) bool: the eigenvalues above ``1e-8 max |lambda|`` (the others count as zero)."""
    tol = 1e-8 * float(evals.detach().abs().max()) if evals.numel() else 0.0
    return evals > tol


def _no_positive(evals: Tensor, which: str) -> ValueError:
    """The error for eigenvalues without a positive one (all zero: a null basis; negative
    ones: not a positive semi-definite Laplacian's, or a sign convention other than L's)."""
    text = f"the {which} kernel signature needs at least one non-zero eigenvalue"
    low = float(evals.detach().min()) if evals.numel() else 0.0
    if low < 0:
        text += (
            f"; got eigenvalues down to {low:.3g}: a Laplacian's are >= 0 here (L positive "
            "semi-definite, as laplacian_eigs returns them; negate eigenvalues of -L)"
        )
    return ValueError(text)


def heat_decay(evals: Tensor, t: Tensor) -> Tensor:
    """``exp(-lambda_k t_j)``, (..., k, T) for evals (..., k) and t (T,), with decays below
    ``eps^2`` of the dtype set to zero.

    Those terms cannot change any sum of the result's precision, and in float32 the exponential
    of values between about 87 and 103 is a denormal number, which makes the products that follow
    tens of times slower on x86 CPUs; the clamp keeps them out (without touching global settings
    such as ``torch.set_flush_denormal``).
    """
    decay = torch.exp(-evals[..., :, None] * t)
    return torch.where(decay >= torch.finfo(decay.dtype).eps ** 2, decay, 0.0)


def default_times(evals: Tensor, count: int) -> Tensor:
    """``count`` log-spaced times from ``4 ln 10 / lambda_max`` to ``4 ln 10 / lambda_1``
    (lambda_1 the smallest non-zero eigenvalue): the usual HKS times (Sun et al. 2009)."""
    value = as_int(count)
    if value is None or value < 1:
        raise ValueError(f"the number of times must be a positive int, got {count!r}")
    count = value
    pos = evals[positive_eigenvalues(evals)].detach()
    if pos.numel() < 1:
        raise _no_positive(evals, "heat")
    lo, hi = 4 * math.log(10) / float(pos.max()), 4 * math.log(10) / float(pos.min())
    return torch.logspace(
        math.log10(lo), math.log10(hi), count, dtype=evals.dtype, device=evals.device
    )


def default_energies(evals: Tensor, count: int) -> tuple[Tensor, float]:
    """``(energies, sigma)`` of the usual WKS (Aubry et al. 2011): ``count`` log-energies evenly
    spread over ``[log lambda_1, log lambda_max]`` (non-zero eigenvalues) and the band width
    ``sigma = 7 (e_max - e_min) / count`` (1 when all non-zero eigenvalues are equal)."""
    value = as_int(count)
    if value is None or value < 1:
        raise ValueError(f"the number of energies must be a positive int, got {count!r}")
    count = value
    pos = evals[positive_eigenvalues(evals)].detach()
    if pos.numel() < 1:
        raise _no_positive(evals, "wave")
    lo, hi = float(pos.log().min()), float(pos.log().max())
    energies = torch.linspace(lo, hi, count, dtype=evals.dtype, device=evals.device)
    return energies, (7 * (hi - lo) / count if hi > lo else 1.0)


def _total_mass(mass: Tensor, evecs: Tensor) -> Tensor:
    if not isinstance(mass, Tensor):
        raise TypeError(f"mass must be a torch.Tensor of shape (V,), got {type(mass).__name__}")
    if mass.shape != evecs.shape[:1]:
        raise ValueError(f"mass must have shape ({evecs.shape[0]},), got {tuple(mass.shape)}")
    total = mass.to(evecs).sum()
    if not bool(torch.isfinite(total)) or float(total) <= 0:
        raise ValueError(
            f"mass must be finite with a positive total, got a total of {float(total)}"
        )
    if bool((mass < 0).any()):
        raise ValueError(
            f"mass must hold vertex masses >= 0, got {int((mass < 0).sum())} negative ones "
            f"(down to {float(mass.min()):.3g})"
        )
    return total


def _check_nonnegative(evals: Tensor) -> None:
    """The heat kernel needs L's eigenvalues >= 0 (L is positive semidefinite); rounding-level
    negatives (a null eigenvalue from a solver) are taken."""
    low, top = float(evals.min()), float(evals.abs().max())
    if low < -1e-6 * max(top, 1.0):
        raise ValueError(
            f"evals must be >= 0 (the eigenvalues of the positive semidefinite L), got {low}"
        )


def heat_kernel_signature(
    evals: Tensor,
    evecs: Tensor,
    times: Tensor | int = 16,
    mass: Tensor | None = None,
) -> Tensor:
    """HKS(x, t) = sum_k exp(-lambda_k t) phi_k(x)^2.

    Args:
        evals: (k,) eigenvalues, ascending; evecs: (V, k) M-orthonormal eigenvectors.
        times: (T,) diffusion times, or a count T for ``default_times(evals, T)``.
        mass: (V,) lumped vertex masses; when given, the signature is made scale invariant:
            multiplied by the total mass and divided by the heat trace ``sum_k exp(-lambda_k t)``
            (with the default times, a uniformly scaled shape then has the same signature).

    Returns:
        (V, T) signatures, differentiable w.r.t. evals and evecs (default times are computed
        from the detached evals: constants of the gradient).

    Raises:
        ValueError: negative eigenvalues (beyond rounding: L is positive semidefinite), times
            that are negative or not finite, masses of the wrong shape or whose total is not
            finite and positive. TypeError: masses that are not a tensor.
    """
    check_eigenpairs(evals, evecs)
    times = check_count_or_tensor(times, "times")
    t = default_times(evals, times) if isinstance(times, int) else times.to(evals)
    if not bool(torch.isfinite(t).all()) or bool((t < 0).any()):
        raise ValueError(f"heat kernel times must be finite and >= 0, got {t.detach().tolist()}")
    if evals.numel():
        _check_nonnegative(evals.detach())
    if mass is None:
        return (evecs * evecs) @ heat_decay(evals, t)
    total = _total_mass(mass, evecs)
    if evals.numel() == 0:
        return evecs.new_zeros((evecs.shape[0], t.shape[0]))
    # the ratio to the heat trace does not change when every exponent is shifted by the
    # smallest eigenvalue, and so its largest term is 1: a trace below the dtype's range (long
    # times without the null eigenvalue, whose decays all vanish) cannot make 0 / 0
    decay = heat_decay(evals - evals.detach().min(), t)  # (k, T)
    return ((evecs * evecs) @ decay) * (total / decay.sum(0, keepdim=True))


def wave_kernel_signature(
    evals: Tensor,
    evecs: Tensor,
    energies: Tensor | int = 16,
    sigma: float | None = None,
    mass: Tensor | None = None,
) -> Tensor:
    """WKS(x, e) = sum_k phi_k(x)^2 g_e(lambda_k) / sum_k g_e(lambda_k), with the log-normal band
    ``g_e(lambda) = exp(-(e - log lambda)^2 / (2 sigma^2))`` (Aubry et al. 2011).

    Args:
        evals, evecs: as for ``heat_kernel_signature``; zero eigenvalues are left out.
        energies: (E,) log-energies, or a count E for ``default_energies(evals, E)``.
        sigma: band width; default ``7 (e_max - e_min) / E``.
        mass: (V,) lumped vertex masses; when given, the signature is multiplied by the total
            mass, which with the default energies makes it invariant to a uniform scaling.

    Returns:
        (V, E) signatures, differentiable w.r.t. evals and evecs (default energies and band
        width are computed from the detached evals: constants of the gradient), and w.r.t.
        given energies (through the band width too, when sigma is None).
    """
    check_eigenpairs(evals, evecs)
    energies = check_count_or_tensor(energies, "energies")
    pos = positive_eigenvalues(evals)
    if int(pos.sum()) < 1:
        raise _no_positive(evals, "wave")
    log_ev = torch.log(evals[pos])
    phi2 = (evecs * evecs)[:, pos]
    width: float | Tensor
    if isinstance(energies, int):
        e, width = default_energies(evals, energies)
    else:
        e = energies.to(evals)
        if e.numel() == 0:  # no energies: no columns, as the HKS of no times
            return evecs.new_zeros((evecs.shape[0], 0))
        if not bool(torch.isfinite(e).all()):
            raise ValueError(f"wave kernel energies must be finite, got {e.detach().tolist()}")
        # a tensor: given energies that are learned get the band width's share of the gradient
        width = 7 * (e.max() - e.min()) / e.numel()
    if sigma is not None:
        sigma = check_real(sigma, "sigma")
        if not math.isfinite(sigma):
            raise ValueError(f"sigma must be finite and positive, got {sigma}")
    width = width if sigma is None else sigma
    size = float(width.detach()) if isinstance(width, Tensor) else width
    if size <= 0:
        raise ValueError(
            f"sigma must be positive, got {size}"
            + ("" if sigma is not None else " (from a single energy: give sigma)")
        )
    # the band's exponent less its largest value per energy: the ratio is unchanged, and a band
    # far from every eigenvalue does not underflow to 0 / 0. As a product of the distances'
    # difference and sum, each over the width, it neither overflows for a width of 1e200 nor
    # gives inf - inf for one of 1e-200 (the band then picks the nearest eigenvalue; the sum's
    # factor is kept finite there, where the difference's is 0)
    u = (e[None, :] - log_ev[:, None]).abs()  # (k, E)
    tiny = torch.finfo(u.dtype).tiny  # 1e-200 is 0 in float32: 0 / 0
    width = width.clamp_min(tiny) if isinstance(width, Tensor) else max(width, tiny)
    nearest = u.detach().min(0, keepdim=True).values
    total = ((u + nearest) / width).clamp(max=torch.finfo(u.dtype).max)
    g = torch.exp(-0.5 * ((u - nearest) / width) * total)
    wks = (phi2 @ g) / g.sum(0, keepdim=True)
    return wks if mass is None else wks * _total_mass(mass, evecs)
