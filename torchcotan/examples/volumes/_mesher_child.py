"""Run one mesher on one surface, in a child process of its own (see ``mesher.run_mesher``).

Usage: ``python -c "<this file's text>" IN.npz OUT.npz``. IN holds ``verts`` (V, 3) float64,
``faces`` (F, 3) int32 and ``options`` (a JSON string with ``mesher`` and its arguments); OUT gets
``verts`` and ``tets``, or ``error`` (a message). Only numpy and the mesher are imported, never
torchcotan: the meshers are C++ libraries that can abort the whole process on bad input (TetGen
corrupts its heap on some self-intersecting surfaces), and what they print stays in this process's
captured output.
"""

import json
import sys
from typing import Any

import numpy as np


def _tetgen(verts: np.ndarray, faces: np.ndarray, options: dict[str, Any]) -> tuple[Any, Any]:
    import tetgen

    mesh = tetgen.TetGen(verts, faces)
    nodes, elems, *_ = mesh.tetrahedralize(switches=options["switches"])
    return nodes, elems


def _pytetwild(verts: np.ndarray, faces: np.ndarray, options: dict[str, Any]) -> tuple[Any, Any]:
    try:
        import pytetwild
    except ModuleNotFoundError as err:
        if err.name == "pytetwild":
            raise
        raise ModuleNotFoundError(
            f"pytetwild could not be imported: {err} (pytetwild 0.3 and later import pyvista; "
            "pip install pyvista)"
        ) from None
    args = {k: v for k, v in options.items() if k != "mesher"}
    nodes, tets = pytetwild.tetrahedralize(verts, faces, **args)
    return nodes, tets


def main(src: str, dst: str) -> None:
    data = np.load(src)
    options = json.loads(str(data["options"]))
    run = {"tetgen": _tetgen, "pytetwild": _pytetwild}[options["mesher"]]
    try:
        nodes, elems = run(data["verts"], data["faces"], options)
    except Exception as err:  # the parent reports it by mesh name
        np.savez(dst, error=f"{type(err).__name__}: {err}")
        return
    np.savez(dst, verts=np.asarray(nodes, np.float64), tets=np.asarray(elems, np.int64))


if __name__ == "__main__":  # run as ``python -c``; importing it does nothing
    main(sys.argv[1], sys.argv[2])
