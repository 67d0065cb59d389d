"""Part labels: the per-face ``.seg`` files and the part names of every category."""

from __future__ import annotations

import csv
import io
from pathlib import Path

import torch
from torch import Tensor


def read_parts(seg_dir: str | Path, parts: str | Path = "parts.csv") -> dict[str, list[str]]:
    """``{category: [part names in id order]}`` from ``SEG_DIR/parts.csv`` (``category,part,name``).

    Raises:
        FileNotFoundError: no parts file; ValueError: a malformed one (missing columns, part ids
            that are not 0..P-1 for a category).
    """
    path = Path(parts) if Path(parts).is_absolute() else Path(seg_dir) / parts
    if not path.is_file():
        raise FileNotFoundError(
            f"parts file not found: {str(path)!r} (expected a CSV with columns category,part,name)"
        )
    names: dict[str, dict[int, str]] = {}
    try:
        text = path.read_bytes().decode("utf-8-sig")
    except UnicodeDecodeError as err:
        raise ValueError(f"parts file {str(path)!r} is not UTF-8 text ({err})") from None
    reader = csv.DictReader(io.StringIO(text, newline=""))
    missing = {"category", "part", "name"} - set(reader.fieldnames or [])
    if missing:
        raise ValueError(f"{str(path)!r} lacks the columns {sorted(missing)}")
    for line, row in enumerate(reader, start=2):
        short = [c for c in ("category", "part", "name") if row.get(c) is None]
        if short:
            raise ValueError(f"{str(path)!r} line {line}: the row has no {', '.join(short)}")
        if row.get(None):  # DictReader's key for extra fields
            raise ValueError(
                f"{str(path)!r} line {line}: the row has more fields than category,part,name: "
                f"{row[None]}"
            )
        try:
            part = int(row["part"])
        except ValueError:
            raise ValueError(
                f"{str(path)!r} line {line}: part must be an integer, got {row['part']!r}"
            ) from None
        table = names.setdefault(row["category"].strip(), {})
        if part in table:
            raise ValueError(
                f"{str(path)!r} line {line}: part {part} of {row['category'].strip()!r} is listed "
                f"twice ({table[part]!r}, then {row['name'].strip()!r})"
            )
        table[part] = row["name"].strip()
    out = {}
    for category, table in names.items():
        if sorted(table) != list(range(len(table))):
            raise ValueError(
                f"{str(path)!r}: the parts of {category!r} must be numbered 0..{len(table) - 1}, got {sorted(table)}"
            )
        out[category] = [table[i] for i in range(len(table))]
    if not out:
        raise ValueError(f"{str(path)!r} lists no parts")
    return out


def seg_path(seg_dir: str | Path, mesh_file: str) -> Path:
    """The label file of a mesh: ``SEG_DIR/<stem>.seg``."""
    return Path(seg_dir) / f"{Path(mesh_file).stem}.seg"


def read_face_labels(path: str | Path, num_faces: int, num_parts: int) -> Tensor:
    """(num_faces,) int64 part ids from a ``.seg`` file (one 0-based id per line, face order).

    Raises:
        FileNotFoundError, or ValueError naming the file when it has another number of lines, a
        non-integer, or an id outside 0..num_parts-1.
    """
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"label file not found: {str(p)!r}")
    try:
        lines = p.read_bytes().decode("utf-8-sig").splitlines()
    except UnicodeDecodeError as err:
        raise ValueError(f"{str(p)!r} is not UTF-8 text ({err})") from None
    while lines and not lines[-1].strip():  # trailing blank lines
        lines.pop()
    try:
        values = [int(line) for line in lines]  # int() takes the surrounding blanks
    except ValueError:
        bad = next(i for i, line in enumerate(lines, 1) if not _is_int(line))
        raise ValueError(
            f"{str(p)!r} must hold one integer part id per line, got {lines[bad - 1].strip()!r} "
            f"on line {bad}"
        ) from None
    if len(values) != num_faces:
        raise ValueError(f"{str(p)!r} holds {len(values)} labels for a mesh of {num_faces} faces")
    labels = torch.tensor(values, dtype=torch.int64)
    if labels.numel() and (int(labels.min()) < 0 or int(labels.max()) >= num_parts):
        raise ValueError(
            f"{str(p)!r} holds part ids in [{int(labels.min())}, {int(labels.max())}], "
            f"expected 0..{num_parts - 1}"
        )
    return labels


def _is_int(text: str) -> bool:
    try:
        int(text)
    except ValueError:
        return False
    return True
