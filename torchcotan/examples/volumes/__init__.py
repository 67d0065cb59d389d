"""Tetrahedral volumes of labelled surfaces, for the classify and segment examples.

Two commands, and the examples that use their output::

    python -m torchcotan.examples.volumes tetrahedralize SRC_DIR OUT_DIR [--labels labels.csv] [--seg SEG_DIR] [--workers N]
    python -m torchcotan.examples.classify train OUT_DIR --labels labels.csv --out model.pt
    python -m torchcotan.examples.segment train OUT_DIR --labels labels.csv --seg OUT_DIR/seg --out seg.pt
    python -m torchcotan.examples.volumes picture seg.pt OUT_DIR --seg OUT_DIR/seg --out parts.png

1. ``mesher``: ``run_mesher`` runs TetGen or fTetWild (optional packages from the registry:
   ``pip install tetgen``, ``pip install 'pytetwild[all]'``) in a child process, with the
   options of ``tetgen_switches`` (quality bound, surface kept, interior spacing of the
   surface's) and ``PYTETWILD_OPTIONS``; a crash, an error or a timeout is a ``MesherError``.
2. ``dataset``: ``tetrahedralize_dataset`` cleans each surface (``torchcotan.cleaning``),
   meshes it with TetGen and, where TetGen fails, fTetWild, and writes ``<stem>.mesh``,
   ``labels.csv`` for the volumes and ``report.csv`` with every mesh, the failures and their
   reasons included; with part labels, ``seg/<stem>.seg`` per tet.
3. ``part_labels``: ``labels_from_faces``, a tet's part is that of the nearest labelled face
   (centroids, a k-d tree).
4. ``pictures``: a volume cut open (``torchcotan.render.surface(..., cut=...)``) coloured by a
   value per tet (``draw_tet_values``, through ``render.plot_field``), ``segmentation_figure``
   and ``picture_of_model`` (the ``picture`` command).

The classify and segment examples read the volumes as they read surfaces (unit volume instead of
unit area; the HKS and the diffusion work for any simplex dimension). Measured on SHREC 2007 (2
CPU cores shared with other jobs): all 285 surfaces tetrahedralised, 270 by TetGen (median 1.6 s
a mesh, child process included; 1,500 to 7,800 vertices, median 2,800) and 15 by fTetWild (14
self-intersecting surfaces and one on which TetGen aborts; median 32 s); the classifier with its
defaults and seed 0: 86.2% held-out accuracy on the volumes (81 of 94) against 94.7% on the
surfaces; the segmenter (width 32, 30 epochs) on teddy, fourleg, airplane and hand: 86.7%
volume-weighted against 83.5% area-weighted on the surfaces. See notebooks/volumes.ipynb.
"""

from .dataset import REPORT_COLUMNS, MeshOutcome, read_report, tetrahedralize_dataset
from .mesher import (
    MESHERS,
    PYTETWILD_OPTIONS,
    MesherError,
    mesher_available,
    mesher_options,
    require_mesher,
    run_mesher,
    tetgen_switches,
)
from .part_labels import labels_from_faces
from .pictures import draw_tet_values, picture_of_model, segmentation_figure, tets_of_triangles

__all__ = [
    "MESHERS",
    "PYTETWILD_OPTIONS",
    "REPORT_COLUMNS",
    "MeshOutcome",
    "MesherError",
    "draw_tet_values",
    "labels_from_faces",
    "mesher_available",
    "mesher_options",
    "picture_of_model",
    "read_report",
    "require_mesher",
    "run_mesher",
    "segmentation_figure",
    "tetgen_switches",
    "tetrahedralize_dataset",
    "tets_of_triangles",
]
