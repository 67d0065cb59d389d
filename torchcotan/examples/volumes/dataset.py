"""``tetrahedralize_dataset``: every mesh of a labels file to a Medit tet mesh, with a report of
every mesh (the ones that failed and why), per-tet part labels and the labels file for the output.
"""

from __future__ import annotations

import csv
import shutil
import time
import warnings
from collections.abc import Callable, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

from torch import Tensor

from torchcotan.cleaning import clean_mesh
from torchcotan.io import MeshFileWarning, load_mesh, save_mesh

from ..classify.data import Entry, read_labels, resolve_labels
from ..segment.data import read_face_labels, read_parts, seg_path
from .mesher import MESHERS, MesherError, require_mesher, run_mesher
from .part_labels import labels_from_faces

# cleaning before meshing (torchcotan.cleaning.clean_mesh): repeated faces, faces below this
# fraction of the mean face area (needles, degenerate faces), pieces below this fraction of the
# total area (fins on non-manifold edges); the classify and segment examples use the same
SMALL_FACES = 1e-8
SMALL_PIECES = 2e-3
REPORT_COLUMNS = ("file", "status", "vertices", "tets", "mesher", "seconds", "reason")


@dataclass
class MeshOutcome:
    """One row of ``report.csv``.

    ``status`` "ok" or "failed"; ``vertices``, ``tets`` of the written volume (0 when failed);
    ``mesher`` the one that made it ("tetgen", "pytetwild", or "" when none did); ``seconds``
    the wall time of reading, cleaning and meshing it; ``reason`` why it failed, or for a
    volume made by the fallback why TetGen could not make it.
    """

    file: str
    status: str
    vertices: int = 0
    tets: int = 0
    mesher: str = ""
    seconds: float = 0.0
    reason: str = ""


@dataclass
class _Surface:
    entry: Entry
    verts: Tensor  # as read
    faces: Tensor
    labels: Tensor | None  # per face as read, with seg_dir
    clean_verts: Tensor
    clean_faces: Tensor
    seconds: float  # reading and cleaning


def _read_surface(
    data_dir: Path, entry: Entry, parts: dict[str, list[str]] | None, seg_dir: Path | None
) -> _Surface:
    started = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", MeshFileWarning)  # repeated faces: the cleaning drops them
        verts, faces = load_mesh(data_dir / entry.file)
    if faces.shape[1] != 3 or verts.shape[1] != 3:
        raise ValueError(
            f"expected a triangle surface in R^3, got simplices with {faces.shape[1]} vertices in R^{verts.shape[1]}"
        )
    labels = None
    if parts is not None and seg_dir is not None:
        if entry.category not in parts:
            raise ValueError(f"category {entry.category!r} has no parts in the parts file")
        labels = read_face_labels(
            seg_path(seg_dir, entry.file), faces.shape[0], len(parts[entry.category])
        )
    cleaned = clean_mesh(verts, faces, SMALL_FACES, SMALL_PIECES, duplicates=True)
    seconds = time.perf_counter() - started
    return _Surface(entry, verts, faces, labels, cleaned.verts, cleaned.simplices, seconds)


@dataclass
class _Volume:
    verts: Tensor | None  # None: every mesher failed
    tets: Tensor | None
    mesher: str
    reason: str  # why the meshers before ``mesher`` (all of them, when none worked) failed
    seconds: float


def _mesh(surface: _Surface, meshers: Sequence[str]) -> _Volume:
    """The volume from the first mesher that works, or the reasons why none did."""
    started = time.perf_counter()
    reasons = []
    for mesher in meshers:
        try:
            verts, tets = run_mesher(surface.clean_verts, surface.clean_faces, mesher)
        except MesherError as err:
            reasons.append(str(err))
            continue
        return _Volume(verts, tets, mesher, "; ".join(reasons), time.perf_counter() - started)
    return _Volume(None, None, "", "; ".join(reasons), time.perf_counter() - started)


def _write_csv(path: Path, header: Sequence[str], rows: Sequence[Sequence[object]]) -> None:
    with open(path, "w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(header)
        writer.writerows(rows)


def tetrahedralize_dataset(
    data_dir: str | Path,
    out_dir: str | Path,
    labels: str | Path = "labels.csv",
    seg_dir: str | Path | None = None,
    workers: int = 1,
    meshers: Sequence[str] = ("tetgen", "pytetwild"),
    file_column: str = "file",
    category_column: str = "category",
    on_outcome: Callable[[MeshOutcome], object] | None = None,
) -> list[MeshOutcome]:
    """Tetrahedralise every mesh of a labels file into ``out_dir``.

    Each surface is read, cleaned (``clean_mesh``: repeated faces, needles, fins; see
    ``SMALL_FACES``, ``SMALL_PIECES``) and given to the first of ``meshers`` that can make a
    volume of it (see ``mesher.run_mesher``; a mesher that is not installed counts as failing,
    with the install command as the reason). Writes:

    - ``out_dir/<stem>.mesh``, the volume (Medit, tetrahedra only, in the input's coordinates);
    - ``out_dir/labels.csv``, the labels file of the volumes: the input's rows, the file column
      naming the ``.mesh`` files, for the meshes that succeeded;
    - ``out_dir/report.csv``, one row per listed mesh (``MeshOutcome``), failures included;
    - with ``seg_dir`` (``<stem>.seg`` per-face part ids and ``parts.csv``, as the segment
      example reads): ``out_dir/seg/<stem>.seg``, one part id per tet, each tet taking the label
      of the nearest labelled surface face (``labels_from_faces``), and a copy of ``parts.csv``.

    ``workers`` meshers run at once (each in its own process); reading, cleaning and writing
    happen in the calling thread. ``on_outcome`` is called with every row as it is known.

    Returns:
        The report's rows, in the order of the labels file.

    Raises:
        ModuleNotFoundError: the first mesher is not installed.
        FileNotFoundError, ValueError: as ``read_labels`` and ``read_parts``; two listed meshes
            with the same file stem (their outputs would collide).
    """
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    unknown = [m for m in meshers if m not in MESHERS]
    if not meshers or unknown:
        raise ValueError(f"meshers must name one or more of {MESHERS}, got {list(meshers)}")
    data_dir, out_dir = Path(data_dir), Path(out_dir)
    entries = read_labels(data_dir, labels, file_column, category_column)
    require_mesher(meshers[0])
    stems: dict[str, str] = {}
    for e in entries:
        stem = Path(e.file).stem
        if stem in stems:
            raise ValueError(
                f"{e.file!r} and {stems[stem]!r} have the same stem; their volumes would both be {stem}.mesh"
            )
        stems[stem] = e.file
    seg = Path(seg_dir) if seg_dir is not None else None
    parts = read_parts(seg) if seg is not None else None
    out_dir.mkdir(parents=True, exist_ok=True)
    if seg is not None:
        (out_dir / "seg").mkdir(exist_ok=True)
        shutil.copy(seg / "parts.csv", out_dir / "seg" / "parts.csv")

    outcomes: dict[str, MeshOutcome] = {}

    def record(outcome: MeshOutcome) -> None:
        outcomes[outcome.file] = outcome
        if on_outcome is not None:
            on_outcome(outcome)

    def finish(surface: _Surface, job: Future[_Volume]) -> None:
        name, volume = surface.entry.file, job.result()
        started = time.perf_counter()  # writing counts; waiting for the job does not
        stem = Path(name).stem
        if volume.verts is None or volume.tets is None:
            for stale in (out_dir / f"{stem}.mesh", out_dir / "seg" / f"{stem}.seg"):
                stale.unlink(missing_ok=True)  # from an earlier run: not this run's result
            seconds = surface.seconds + volume.seconds
            record(MeshOutcome(name, "failed", seconds=seconds, reason=volume.reason))
            return
        verts, tets = volume.verts, volume.tets
        save_mesh(out_dir / f"{stem}.mesh", verts, tets)
        if surface.labels is not None:
            tet_labels = labels_from_faces(
                surface.verts, surface.faces, surface.labels, verts, tets
            )
            text = "\n".join(str(int(x)) for x in tet_labels.tolist())
            (out_dir / "seg" / f"{stem}.seg").write_text(text + "\n")
        seconds = surface.seconds + volume.seconds + time.perf_counter() - started
        record(
            MeshOutcome(
                name, "ok", verts.shape[0], tets.shape[0], volume.mesher, seconds, volume.reason
            )
        )

    with ThreadPoolExecutor(max_workers=workers) as pool:
        pending: list[tuple[_Surface, Future[_Volume]]] = []
        for e in entries:
            try:
                surface = _read_surface(data_dir, e, parts, seg)
            except (OSError, ValueError) as err:  # unreadable mesh or labels: reported by name
                record(MeshOutcome(e.file, "failed", reason=f"{type(err).__name__}: {err}"))
                continue
            pending.append((surface, pool.submit(_mesh, surface, tuple(meshers))))
            while pending and pending[0][1].done():
                finish(*pending.pop(0))
        for surface, job in pending:
            finish(surface, job)

    rows = [outcomes[e.file] for e in entries]
    _write_csv(
        out_dir / "report.csv",
        REPORT_COLUMNS,
        [
            [getattr(r, c) if c != "seconds" else f"{r.seconds:.2f}" for c in REPORT_COLUMNS]
            for r in rows
        ],
    )
    _write_labels(
        resolve_labels(data_dir, labels),
        out_dir / "labels.csv",
        file_column,
        {r.file for r in rows if r.status == "ok"},
    )
    return rows


def _write_labels(src: Path, dst: Path, file_column: str, succeeded: set[str]) -> None:
    """The labels CSV with the file column renamed to ``<stem>.mesh``, for the meshes written."""
    with open(src, newline="") as fh:
        reader = csv.DictReader(fh)
        header = list(reader.fieldnames or [])
        rows = []
        for row in reader:
            name = (row.get(file_column) or "").strip()
            if name in succeeded:
                rows.append({**row, file_column: f"{Path(name).stem}.mesh"})
    with open(dst, "w", newline="") as fh:
        writer = csv.DictWriter(fh, header)
        writer.writeheader()
        writer.writerows(rows)


def read_report(path: str | Path) -> list[MeshOutcome]:
    """The rows of a ``report.csv`` written by ``tetrahedralize_dataset``."""
    with open(path, newline="") as fh:
        rows = list(csv.DictReader(fh))
    out = []
    for row in rows:
        out.append(
            MeshOutcome(
                row["file"],
                row["status"],
                int(row["vertices"]),
                int(row["tets"]),
                row["mesher"],
                float(row["seconds"]),
                row["reason"],
            )
        )
    return out
