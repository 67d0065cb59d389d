"""Spectral features of mesh files: eigenbasis, HKS and WKS per mesh into ``.npz`` files.

The engine of ``torchcotan features``. One mesh: ``mesh_features``. A list of files:
``features_to_files``, in parallel worker processes (spawned, one torch thread each), with one
progress bar over meshes and stages, and failures reported per mesh without stopping the rest.

File layout, ``OUT/<stem>.npz`` (``numpy.load``), float64 unless said otherwise:

==============  ============  ==================================================================
key             shape         meaning
==============  ============  ==================================================================
verts           (V, m)        vertex positions as read
simplices       (S, n+1)      int64 vertex indices
mass            (V,)          lumped masses (diagonal of M)
evals           (k,)          smallest eigenvalues of ``L phi = lambda M phi``, ascending
evecs           (V, k)        M-orthonormal eigenvectors
hks             (V, H)        heat kernel signature at ``hks_times``
hks_times       (H,)          log-spaced from ``4 ln 10 / lambda_max`` to ``4 ln 10 / lambda_1``
wks             (V, W)        wave kernel signature at ``wks_energies`` (log-eigenvalue scale)
wks_energies    (W,)          evenly spaced over ``[log lambda_1, log lambda_max]``
wks_sigma       ()            band width ``7 (e_max - e_min) / W``
scale_invariant ()            bool: HKS/WKS normalised by total mass (and heat trace)
==============  ============  ==================================================================

``k`` must be at most the number of vertices the simplices use (a ValueError otherwise: it is
not lowered, so a mistyped ``k`` does not start a huge dense solve).
"""

from __future__ import annotations

import csv
import os
import time
from collections.abc import Callable, Sequence
from concurrent.futures import Future, ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from ._checks import as_int
from .functional.precompute import compute_operators
from .functional.signatures import (
    default_energies,
    default_times,
    heat_kernel_signature,
    wave_kernel_signature,
)
from .io import MESH_SUFFIXES, load_mesh
from .operators import Operators

STAGES = ("load", "operators", "features", "save")


def default_cache_dir() -> Path:
    """``$XDG_CACHE_HOME/torchcotan/operators`` (``~/.cache/torchcotan/operators``)."""
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "torchcotan" / "operators"


def mesh_features(
    verts: torch.Tensor,
    simplices: torch.Tensor,
    k: int = 128,
    hks: int = 16,
    wks: int = 16,
    scale_invariant: bool = True,
    cache_dir: str | os.PathLike[str] | None = None,
    robust: bool = False,
) -> dict[str, np.ndarray]:
    """Eigenbasis, HKS and WKS of one mesh, as numpy arrays (keys in the module docstring);
    ``robust`` uses the robust operators (``compute_operators(..., robust=True)``)."""
    ops = mesh_operators(verts, simplices, k, cache_dir, robust)
    return features_from_operators(ops, verts, simplices, hks, wks, scale_invariant)


def mesh_operators(
    verts: torch.Tensor,
    simplices: torch.Tensor,
    k: int = 128,
    cache_dir: str | os.PathLike[str] | None = None,
    robust: bool = False,
) -> Operators:
    """``compute_operators`` in float64 without the gradient operator, which no feature here
    uses (``robust``: the robust operators, see there).

    Raises:
        ValueError: k not an int >= 2, or more than the vertices the simplices use (unreferenced
            vertices have zero mass and no eigenfunctions of their own).
    """
    value = as_int(k)
    if value is None or value < 2:
        raise ValueError(f"k must be an int >= 2, got {k!r}")
    k = value
    referenced = torch.unique(simplices).numel()
    if k > referenced:
        raise ValueError(
            f"k = {k} is more than the {referenced} vertices the mesh's simplices use; "
            f"ask for at most {referenced} eigenpairs"
        )
    return compute_operators(
        verts.double(), simplices, k=k, cache_dir=cache_dir, gradients=False, robust=robust
    )


def features_from_operators(
    ops: Operators,
    verts: torch.Tensor,
    simplices: torch.Tensor,
    hks: int = 16,
    wks: int = 16,
    scale_invariant: bool = True,
) -> dict[str, np.ndarray]:
    """The arrays of the file layout from precomputed operators."""
    if hks < 0 or wks < 0:
        raise ValueError(f"hks and wks must be >= 0, got hks={hks}, wks={wks}")
    mass = ops.mass if scale_invariant else None
    out: dict[str, Any] = {
        "verts": verts.double(),
        "simplices": simplices,
        "mass": ops.mass,
        "evals": ops.evals,
        "evecs": ops.evecs,
        "scale_invariant": np.bool_(scale_invariant),
    }
    if hks:
        times = default_times(ops.evals, hks)
        out["hks"] = heat_kernel_signature(ops.evals, ops.evecs, times, mass=mass)
        out["hks_times"] = times
    if wks:
        energies, sigma = default_energies(ops.evals, wks)
        out["wks"] = wave_kernel_signature(ops.evals, ops.evecs, energies, sigma, mass=mass)
        out["wks_energies"], out["wks_sigma"] = energies, np.float64(sigma)
    return {
        key: (v.detach().cpu().numpy() if isinstance(v, torch.Tensor) else v)
        for key, v in out.items()
    }


@dataclass(frozen=True)
class FeatureResult:
    """The outcome for one mesh file: ``out`` the written file, or ``error`` why it failed.

    ``bad_input`` tells a failure caused by the file or the options (a ValueError or a missing
    file: an unreadable mesh, k above its vertex count) from one of the machine (memory, a
    worker process that died).
    """

    path: Path
    out: Path | None
    error: str | None
    num_verts: int
    seconds: float
    bad_input: bool = False


def mesh_files(path: str | os.PathLike[str]) -> list[Path]:
    """A mesh file as a one-element list, or the mesh files of a folder (sorted, not recursive)."""
    p = Path(path)
    if p.is_dir():
        files = sorted(f for f in p.iterdir() if f.is_file() and f.suffix.lower() in MESH_SUFFIXES)
        if not files:
            raise ValueError(
                f"the folder {str(p)!r} holds no mesh files (looked for {sorted(MESH_SUFFIXES)})"
            )
        return files
    if not p.is_file():
        raise FileNotFoundError(f"no mesh file or folder at {str(p)!r}")
    return [p]


def _one(
    path: Path,
    out_dir: Path,
    options: dict[str, Any],
    report: Callable[[str, str, bool], None],
) -> FeatureResult:
    """One mesh through the stages; ``report(name, stage, done)`` before and after each."""
    t0 = time.perf_counter()
    V = 0
    name = path.name
    try:
        report(name, "load", False)
        verts, simplices = load_mesh(path)
        V = int(verts.shape[0])
        report(name, "load", True)
        report(name, "operators", False)
        ops = mesh_operators(
            verts, simplices, options["k"], options["cache_dir"], options.get("robust", False)
        )
        report(name, "operators", True)
        report(name, "features", False)
        feats = features_from_operators(
            ops, verts, simplices, options["hks"], options["wks"], options["scale_invariant"]
        )
        report(name, "features", True)
        report(name, "save", False)
        target = out_dir / f"{path.stem}.npz"
        tmp = out_dir / f".{path.stem}.tmp.npz"
        arrays: dict[str, Any] = feats
        np.savez(tmp, **arrays)
        os.replace(tmp, target)
        report(name, "save", True)
        return FeatureResult(path, target, None, V, time.perf_counter() - t0)
    except Exception as err:  # one bad mesh must not stop the others: report it
        return FeatureResult(
            path,
            None,
            f"{type(err).__name__}: {err}",
            V,
            time.perf_counter() - t0,
            bad_input=isinstance(err, (ValueError, FileNotFoundError)),
        )


_queue: Any = None


def _worker_init(queue: Any) -> None:
    global _queue
    _queue = queue
    torch.set_num_threads(1)
    try:
        import numba

        numba.set_num_threads(1)
    except (ImportError, ValueError):
        pass


def _worker(path: Path, out_dir: Path, options: dict[str, Any]) -> FeatureResult:
    return _one(path, out_dir, options, lambda *event: _queue.put(event))


def features_to_files(
    paths: Sequence[str | os.PathLike[str]] | str | os.PathLike[str],
    out_dir: str | os.PathLike[str],
    *,
    k: int = 128,
    hks: int = 16,
    wks: int = 16,
    scale_invariant: bool = True,
    cache_dir: str | os.PathLike[str] | None = None,
    workers: int = 1,
    progress: bool = True,
    on_result: Callable[[FeatureResult], None] | None = None,
    robust: bool = False,
) -> list[FeatureResult]:
    """Write ``OUT/<stem>.npz`` for each mesh file and ``OUT/summary.csv`` (one row per file).

    Args:
        paths: mesh files, or one (stems must be distinct: they name the outputs).
        out_dir: created if missing.
        k, hks, wks, scale_invariant, cache_dir, robust: as for ``mesh_features``.
        workers: processes; 1 works in this process, more spawn a pool (one torch thread each).
        progress: a tqdm bar over meshes and their stages (load, operators, features, save);
            the postfix names the mesh and the stage it is in as the stage begins.
        on_result: called with each mesh's ``FeatureResult`` as it is done (in this process),
            for example to print failures as they come; nothing is printed here.

    Returns:
        One ``FeatureResult`` per path, in order. Failures are recorded, not raised; a failed
        mesh leaves no ``<stem>.npz`` (one from an earlier run is deleted), so every file in
        OUT matches an "ok" row of summary.csv.
    """
    from tqdm.auto import tqdm

    if isinstance(paths, (str, os.PathLike)):  # one file (a string is no list of paths)
        paths = [Path(paths)]
    paths = [Path(p) for p in paths]
    counts = {"k": as_int(k), "hks": as_int(hks), "wks": as_int(wks), "workers": as_int(workers)}
    wrong = {
        name: given
        for name, given in zip(counts, (k, hks, wks, workers), strict=True)
        if counts[name] is None
    }
    if wrong:
        said = ", ".join(f"{name}={given!r}" for name, given in wrong.items())
        raise TypeError(f"k, hks, wks and workers must each be an int, got {said}")
    k, hks, wks, workers = (int(v) for v in counts.values())  # type: ignore[arg-type]
    if k < 1 or hks < 0 or wks < 0 or hks + wks == 0:
        raise ValueError(
            f"need k >= 1, hks and wks >= 0 and not both 0, got k={k}, hks={hks}, wks={wks}"
        )
    stems = [p.stem for p in paths]
    clashes = sorted({s for s in stems if stems.count(s) > 1})
    if clashes:
        raise ValueError(f"mesh files must have distinct names (they name the outputs): {clashes}")
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    options: dict[str, Any] = {"k": k, "hks": hks, "wks": wks, "scale_invariant": scale_invariant}
    options["robust"] = robust
    options["cache_dir"] = None if cache_dir is None else str(cache_dir)
    bar = tqdm(total=len(paths) * len(STAGES), disable=not progress, unit="stage")

    def advance(name: str, stage: str, done: bool) -> None:
        if done:
            bar.update(1)
        else:  # shown now, before a stage that may take minutes
            bar.set_postfix_str(f"{name}: {stage}", refresh=True)

    def finish(result: FeatureResult) -> None:
        if result.error is not None:  # no stale output beside a "failed" row
            (out / f"{result.path.stem}.npz").unlink(missing_ok=True)
            (out / f".{result.path.stem}.tmp.npz").unlink(missing_ok=True)
        if on_result is not None:
            on_result(result)

    results: list[FeatureResult] = []
    if workers == 1 or len(paths) == 1:
        for p in paths:
            results.append(_one(p, out, options, advance))
            finish(results[-1])
    else:
        import multiprocessing as mp

        ctx = mp.get_context("spawn")  # fork is unsafe with torch's and numba's thread pools
        with ctx.Manager() as manager:
            queue = manager.Queue()
            with ProcessPoolExecutor(
                min(workers, len(paths)),
                mp_context=ctx,
                initializer=_worker_init,
                initargs=(queue,),
            ) as pool:
                futures: dict[Future[FeatureResult], Path] = {
                    pool.submit(_worker, p, out, options): p for p in paths
                }
                done: dict[Path, FeatureResult] = {}
                while len(done) < len(futures):
                    _drain(queue, advance)
                    for f, p in futures.items():
                        if p not in done and f.done():
                            done[p] = _outcome(f, p)
                            finish(done[p])
                    time.sleep(0.05)
                _drain(queue, advance)
                results = [done[p] for p in paths]
    bar.update(bar.total - bar.n)  # the stages failed meshes did not reach
    bar.close()
    _write_summary(out / "summary.csv", results)
    return results


def _outcome(future: Future[FeatureResult], path: Path) -> FeatureResult:
    try:
        return future.result()
    except Exception as err:  # the worker process died (BrokenProcessPool) or could not pickle
        return FeatureResult(
            path, None, f"worker process failed: {type(err).__name__}: {err}", 0, 0.0
        )


def _drain(queue: Any, advance: Callable[[str, str, bool], None]) -> None:
    import queue as q

    while True:
        try:
            name, stage, done = queue.get_nowait()
        except q.Empty:
            return
        advance(name, stage, done)


def _write_summary(path: Path, results: Sequence[FeatureResult]) -> None:
    with open(path, "w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(["file", "status", "vertices", "seconds", "output", "error"])
        for r in results:
            writer.writerow(
                [
                    str(r.path),
                    "ok" if r.error is None else "failed",
                    r.num_verts,
                    f"{r.seconds:.3f}",
                    "" if r.out is None else r.out.name,
                    r.error or "",
                ]
            )
