"""The labels file, the seeded split per category, and file digests (how training meshes are known)."""

from __future__ import annotations

import csv
import hashlib
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import torch


@dataclass(frozen=True)
class Entry:
    """One row of the labels file: ``file`` as written there (relative to DATA_DIR)."""

    file: str
    category: str


def resolve_labels(data_dir: str | Path, labels: str | Path) -> Path:
    """The labels file: ``labels`` as given if it exists (or is absolute), else DATA_DIR/labels."""
    p = Path(labels)
    if p.is_absolute() or p.exists():
        return p
    return Path(data_dir) / p


def read_labels(
    data_dir: str | Path,
    labels: str | Path = "labels.csv",
    file_column: str = "file",
    category_column: str = "category",
    categories: Sequence[str] | None = None,
    max_per_category: int | None = None,
) -> list[Entry]:
    """Read and check the labels CSV.

    Args:
        data_dir: the folder the mesh paths are relative to.
        labels: the CSV (see ``resolve_labels``), with a header naming the two columns.
        categories: keep only these categories (each must occur in the file).
        max_per_category: keep the first N rows of every category (in file order), for quick runs.

    Raises:
        FileNotFoundError: the data folder, the labels file or a listed mesh does not exist.
        ValueError: a column is missing, a row is empty or repeated, or ``categories`` names one
            that the file lacks.
    """
    data_dir = Path(data_dir)
    if not data_dir.is_dir():
        raise FileNotFoundError(f"data directory not found: {str(data_dir)!r}")
    path = resolve_labels(data_dir, labels)
    if not path.is_file():
        raise FileNotFoundError(
            f"labels file not found: {str(path)!r} (expected a CSV with columns {file_column!r} and {category_column!r})"
        )
    try:
        entries = _read_rows(path, file_column, category_column)
    except UnicodeDecodeError as err:
        raise ValueError(f"labels file {str(path)!r} is not UTF-8 text ({err})") from None
    if categories is not None:
        present = {e.category for e in entries}
        unknown = sorted(set(categories) - present)
        if unknown:
            raise ValueError(
                f"categories {unknown} are not in {str(path)!r}, which has {sorted(present)}"
            )
        entries = [e for e in entries if e.category in set(categories)]
    if max_per_category is not None:
        if max_per_category < 1:
            raise ValueError(f"max_per_category must be >= 1, got {max_per_category}")
        counts: dict[str, int] = {}
        kept = []
        for e in entries:
            counts[e.category] = counts.get(e.category, 0) + 1
            if counts[e.category] <= max_per_category:
                kept.append(e)
        entries = kept
    absent = [e.file for e in entries if not (data_dir / e.file).is_file()]
    if absent:
        shown = ", ".join(repr(a) for a in absent[:10]) + (" ..." if len(absent) > 10 else "")
        raise FileNotFoundError(
            f"{len(absent)} of the {len(entries)} meshes listed in {str(path)!r} are not in {str(data_dir)!r}: {shown}"
        )
    return entries


def _read_rows(path: Path, file_column: str, category_column: str) -> list[Entry]:
    """The rows of the CSV, checked: both columns present, no empty or repeated row."""
    with open(path, newline="", encoding="utf-8-sig") as fh:
        reader = csv.DictReader(fh)
        columns = list(reader.fieldnames or [])
        missing = [c for c in (file_column, category_column) if c not in columns]
        if missing:
            raise ValueError(
                f"labels file {str(path)!r} has columns {columns}; expected a file column {file_column!r} and a category column {category_column!r} (missing: {missing}; classify takes other names with --file-column and --category-column)"
            )
        entries: list[Entry] = []
        seen: dict[str, int] = {}
        for line, row in enumerate(reader, start=2):
            name = (row.get(file_column) or "").strip()
            cat = (row.get(category_column) or "").strip()
            if not name or not cat:
                raise ValueError(
                    f"{str(path)!r} line {line}: expected a file and a category, got {name!r}, {cat!r}"
                )
            if name in seen:
                raise ValueError(
                    f"{str(path)!r} line {line}: {name!r} is listed twice (first on line {seen[name]})"
                )
            seen[name] = line
            entries.append(Entry(name, cat))
    if not entries:
        raise ValueError(f"labels file {str(path)!r} lists no meshes")
    return entries


def split_per_category(
    entries: Sequence[Entry], test_fraction: float, seed: int
) -> tuple[list[Entry], list[Entry]]:
    """Hold out ``round(test_fraction * n)`` meshes of every category (at least 1, at most n - 1).

    The choice is a seeded permutation of each category's files in sorted order, categories in
    sorted order, so it depends only on the set of rows, the fraction and the seed.
    ``test_fraction = 0`` holds out nothing: every mesh is for training (evaluate on another
    folder or labels file).

    Returns:
        (train, test), each sorted by category then file.

    Raises:
        ValueError: ``test_fraction`` is not in [0, 1), or it is positive and a category has
            fewer than 2 meshes.
    """
    if not 0 <= test_fraction < 1:
        raise ValueError(f"test_fraction must be in [0, 1), got {test_fraction}")
    by_cat: dict[str, list[Entry]] = {}
    for e in entries:
        by_cat.setdefault(e.category, []).append(e)
    groups = {cat: sorted(by_cat[cat], key=lambda e: e.file) for cat in sorted(by_cat)}
    if test_fraction == 0:
        return [e for group in groups.values() for e in group], []
    small = {c: len(v) for c, v in groups.items() if len(v) < 2}
    if small:
        raise ValueError(
            f"every category needs at least 2 meshes (one to train on, one to test), got {small}"
        )
    gen = torch.Generator().manual_seed(seed)
    train: list[Entry] = []
    test: list[Entry] = []
    for group in groups.values():
        n = len(group)
        n_test = min(max(round(test_fraction * n), 1), n - 1)
        held = set(torch.randperm(n, generator=gen)[:n_test].tolist())
        for i, e in enumerate(group):
            (test if i in held else train).append(e)
    return train, test


def file_digest(path: str | Path) -> str:
    """SHA-256 of a file's bytes (how ``evaluate`` recognises the training meshes)."""
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()
