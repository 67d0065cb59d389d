"""Surface -> tetrahedra with an optional mesher from the package registry (tetgen, pytetwild), each
run in a child process of its own, with the options this example uses and why.

TetGen (``pip install tetgen``) is the mesher; fTetWild (``pip install pytetwild``, robust to
self-intersections but some ten seconds a mesh) is the fallback. Neither is a dependency of
torchcotan: ``require_mesher`` says what to install when one is absent. A mesher runs in a child
Python that imports only numpy and the mesher (``_mesher_child.py``): TetGen aborts the whole
process on some self-intersecting surfaces (a corrupted heap, not an exception), can loop for a
long time on others, and prints to stdout; the child is killed after ``timeout`` seconds and
whatever it prints is captured.
"""

from __future__ import annotations

import importlib.util
import json
import math
import signal
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor

MESHERS = ("tetgen", "pytetwild")
INSTALL = {"tetgen": "pip install tetgen", "pytetwild": "pip install 'pytetwild[all]'"}

# TetGen: radius-edge ratio <= 1.5 and dihedral angles >= 10 degrees wherever the boundary allows
TETGEN_RADIUS_EDGE = 1.5
TETGEN_MIN_DIHEDRAL = 10.0
# the final optimisation (flips, smoothing) works on the tets with a dihedral angle above this
# (177 by default): slivers have angles near 0 and 180 degrees; 150 halves the tets under 5
TETGEN_MAX_DIHEDRAL = 150.0
# largest tet volume, in units of the regular tet whose edge is the surface's mean edge length:
# the interior gets about the surface's vertex spacing (SHREC 2007: 1,500 to 4,500 vertices)
TETGEN_VOLUME_FACTOR = 1.0
# fTetWild: target edge length 1/20 of the bounding box diagonal (its default), one thread
PYTETWILD_OPTIONS: dict[str, Any] = {"edge_length_fac": 0.05, "num_threads": 1, "quiet": True}
TIMEOUTS = {"tetgen": 60.0, "pytetwild": 300.0}  # seconds per mesh before the child is killed

_CHILD = Path(__file__).with_name("_mesher_child.py")


class MesherError(RuntimeError):
    """A mesher could not tetrahedralise a surface; the message says which and why."""


def mesher_available(mesher: str) -> bool:
    """Whether ``mesher`` ("tetgen" or "pytetwild") is installed (not imported here)."""
    _check_name(mesher)
    return importlib.util.find_spec(mesher) is not None


def require_mesher(mesher: str) -> None:
    """Raise ``ModuleNotFoundError`` with the install command when ``mesher`` is absent."""
    if not mesher_available(mesher):
        raise ModuleNotFoundError(
            f"tetrahedralising needs the optional package {mesher!r}, which is not installed: "
            f"{INSTALL[mesher]}"
        )


def _check_name(mesher: str) -> None:
    if mesher not in MESHERS:
        raise ValueError(f"mesher must be one of {MESHERS}, got {mesher!r}")


def tetgen_switches(verts: Tensor, faces: Tensor) -> str:
    """TetGen's command line for a surface: ``pq1.5/10Yo/150a<max volume>Q``.

    ``p`` meshes the inside of the closed surface; ``q1.5/10`` refines until every tet has a
    radius-edge ratio <= 1.5 and dihedral angles >= 10 degrees, as far as it can; ``Y`` keeps
    the surface's triangles as they are (no Steiner points on the boundary), so the boundary of
    the volume is the cleaned input surface; ``o/150`` lets the final optimisation (flips and
    vertex smoothing, at TetGen's default level: level 9 took 80 s on some meshes) work on
    every tet with a dihedral angle above 150 degrees;
    ``a`` bounds the tet volume by ``TETGEN_VOLUME_FACTOR`` times that of the regular tet on the
    mean edge length; ``Q`` is quiet.

    Why ``Y``: decimated surfaces such as SHREC 2007's have many needle triangles (up to half of
    them with a corner under 5 degrees). Allowed to split them, TetGen refines the boundary until
    the quality bound holds, which took a 3,000-face surface to 91,000 vertices and 10 s; kept
    as they are, every mesh has a few thousand vertices and takes a fraction of a second. The
    price: tets standing on a needle triangle cannot meet the dihedral bound. On the 270
    SHREC 2007 volumes TetGen made, 4.7% of the tets have a dihedral angle under 10 degrees and
    1.5% under 5 (median mesh: 4.4% and 1.0%; the worst, a bearing whose surface has a corner
    under 5 degrees in 3,700 of its 4,300 faces: 53% and 41%); of the tets with no vertex on
    the boundary, 0.26% are under 10 degrees and 0.016% under 5. On a well-shaped surface (an
    icosphere) 2 tets of 2,000 are under 10 degrees. (fTetWild, which remeshes the surface,
    made 10 such tets in all its 15 volumes.)

    Shape: verts (V, 3), faces (F, 3).
    """
    edges = verts[faces[:, [1, 2, 0]]] - verts[faces]
    mean_edge = float(edges.norm(dim=-1).mean())
    max_volume = TETGEN_VOLUME_FACTOR * mean_edge**3 / (6.0 * math.sqrt(2.0))
    quality = f"q{TETGEN_RADIUS_EDGE:g}/{TETGEN_MIN_DIHEDRAL:g}"
    return f"p{quality}Yo/{TETGEN_MAX_DIHEDRAL:g}a{max_volume:.6g}Q"


def mesher_options(mesher: str, verts: Tensor, faces: Tensor) -> dict[str, Any]:
    """The options ``run_mesher`` passes by default (see ``tetgen_switches``, ``PYTETWILD_OPTIONS``)."""
    _check_name(mesher)
    if mesher == "tetgen":
        return {"switches": tetgen_switches(verts, faces)}
    return dict(PYTETWILD_OPTIONS)


def run_mesher(
    verts: Tensor,
    faces: Tensor,
    mesher: str = "tetgen",
    timeout: float | None = None,
    options: dict[str, Any] | None = None,
) -> tuple[Tensor, Tensor]:
    """Tetrahedralise the inside of a triangle surface in a child process.

    Args:
        verts: (V, 3) positions; faces: (F, 3) vertex indices of a closed surface (TetGen needs
            it closed and free of self-intersections; fTetWild does not).
        mesher: "tetgen" or "pytetwild".
        timeout: seconds before the child is killed (default ``TIMEOUTS[mesher]``).
        options: the mesher's arguments (default ``mesher_options``): ``{"switches": ...}``
            for TetGen, keyword arguments of ``pytetwild.tetrahedralize``.

    Returns:
        verts (V', 3) float64 and tets (T, 4) int64, the used vertices only.

    Raises:
        MesherError: the mesher is not installed, raised an error, crashed, ran past the timeout
            or returned no tetrahedra; the message says which.
    """
    _check_name(mesher)
    if verts.ndim != 2 or verts.shape[1] != 3 or faces.ndim != 2 or faces.shape[1] != 3:
        raise ValueError(
            f"expected verts (V, 3) and triangles (F, 3), got {tuple(verts.shape)} and {tuple(faces.shape)}"
        )
    if not mesher_available(mesher):
        raise MesherError(f"{mesher} is not installed ({INSTALL[mesher]})")
    opts = {
        "mesher": mesher,
        **(options if options is not None else mesher_options(mesher, verts, faces)),
    }
    limit = TIMEOUTS[mesher] if timeout is None else timeout
    with tempfile.TemporaryDirectory(prefix="torchcotan-mesher-") as tmp:
        src, dst = Path(tmp) / "in.npz", Path(tmp) / "out.npz"
        np.savez(
            src,
            verts=verts.detach().cpu().double().numpy(),
            faces=faces.cpu().numpy().astype(np.int32),
            options=json.dumps(opts),
        )
        try:
            proc = subprocess.run(
                [sys.executable, "-c", _CHILD.read_text(), str(src), str(dst)],
                cwd=tmp,
                capture_output=True,
                text=True,
                timeout=limit,
            )
        except subprocess.TimeoutExpired:
            raise MesherError(f"{mesher} did not finish in {limit:g} s (killed)") from None
        if proc.returncode != 0 or not dst.is_file():
            raise MesherError(f"{mesher} {_exit_reason(proc)}")
        with np.load(dst) as out:
            if "error" in out:
                raise MesherError(f"{mesher}: {out['error']}")
            nodes, tets = out["verts"], out["tets"]
    if tets.ndim != 2 or tets.shape[0] == 0 or tets.shape[1] != 4:
        raise MesherError(f"{mesher} returned no tetrahedra (is the surface closed?)")
    used = np.unique(tets)
    remap = np.full(nodes.shape[0], -1, dtype=np.int64)
    remap[used] = np.arange(used.size)
    return torch.from_numpy(nodes[used]), torch.from_numpy(remap[tets])


def _exit_reason(proc: subprocess.CompletedProcess[str]) -> str:
    """'crashed (SIGABRT: <first line of stderr>)' or 'exited with status N: <last line>'."""
    lines = [line.strip() for line in (proc.stderr or "").splitlines() if line.strip()]
    if proc.returncode < 0:  # a C library's abort message comes first
        try:
            name = signal.Signals(-proc.returncode).name
        except ValueError:
            name = f"signal {-proc.returncode}"
        return f"crashed ({name}{': ' + lines[0] if lines else ''})"
    if proc.returncode == 0:
        return "wrote no result"
    return f"exited with status {proc.returncode}{': ' + lines[-1] if lines else ''}"
