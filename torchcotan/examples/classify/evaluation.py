"""``evaluate``: accuracy of a saved model on the meshes of a labels file, and its text report."""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
from torch import Tensor

from .data import Entry, file_digest, read_labels
from .preprocess import prepare, usable_cache_dir
from .runtime import torch_threads
from .training import load_checkpoint, predict


@dataclass
class EvalResult:
    """Accuracy of a model on a set of meshes.

    Attributes:
        categories: class names in the model's order; confusion: (C, C) counts, rows true,
            columns predicted.
        predictions: (file, true category, predicted category) per evaluated mesh.
        excluded: files of the labels file left out because they are training meshes (same
            content); copies: those of them listed under another name than the training mesh
            (SHREC 2007 has two pairs of identical files).
        failures: {file: reason} of meshes that could not be prepared (not counted).
        include_all: whether training meshes were evaluated too; operators_s: seconds spent on
            operators and features; per_class: {category: (correct, total)}.
    """

    categories: list[str]
    confusion: Tensor
    predictions: list[tuple[str, str, str]]
    excluded: list[str]
    copies: list[str]
    failures: dict[str, str]
    include_all: bool
    operators_s: float = 0.0
    per_class: dict[str, tuple[int, int]] = field(default_factory=dict)

    @property
    def correct(self) -> int:
        return int(self.confusion.diagonal().sum())

    @property
    def total(self) -> int:
        return int(self.confusion.sum())

    @property
    def accuracy(self) -> float:
        return self.correct / self.total if self.total else float("nan")

    def _left_out(self) -> str:
        n = len(self.excluded) - len(self.copies)
        text = f"{n} training meshes left out"
        if self.copies:
            what = "copy of one" if len(self.copies) == 1 else "copies of them"
            text += f", and {len(self.copies)} identical {what}: {', '.join(self.copies)}"
        return text

    def report(self) -> str:
        """Accuracy, per-class accuracy and the misclassified meshes, as text."""
        which = (
            f"all {self.total} meshes of the labels file (training meshes included)"
            if self.include_all
            else f"{self.total} meshes not used for training ({self._left_out()}; --all includes them)"
        )
        lines = [
            f"evaluated on {which}",
            f"accuracy: {self.correct}/{self.total} = {self.accuracy:.1%}",
            "per class:",
        ]
        width = max(len(c) for c in self.categories)
        for c, (ok, n) in self.per_class.items():
            lines.append(f"  {c:<{width}}  {ok:>3}/{n:<3} {ok / n:7.1%}")
        wrong = [p for p in self.predictions if p[1] != p[2]]
        if wrong:
            lines.append(f"misclassified ({len(wrong)}):")
            lines.extend(f"  {f}: {t} -> {p}" for f, t, p in wrong)
        if self.failures:
            lines.append(f"not evaluated ({len(self.failures)} could not be prepared):")
            lines.extend(f"  {f}: {r}" for f, r in self.failures.items())
        return "\n".join(lines)


def _not_trained_on(
    entries: Sequence[Entry], data_dir: str | Path, train_digests: dict[str, str]
) -> tuple[list[Entry], list[str], list[str]]:
    """(entries whose file content is no training mesh's, excluded files, copies among them)."""
    digests = set(train_digests.values())
    kept: list[Entry] = []
    excluded: list[str] = []
    copies: list[str] = []
    for e in entries:
        digest = file_digest(Path(data_dir) / e.file)
        if digest not in digests:
            kept.append(e)
            continue
        excluded.append(e.file)
        if train_digests.get(e.file) != digest:
            copies.append(e.file)
    return kept, excluded, copies


def nothing_evaluated(failures: dict[str, str]) -> str:
    """The message where no mesh of an evaluation could be read (an accuracy of 0 / 0)."""
    listed = "; ".join(f"{f}: {why}" for f, why in list(failures.items())[:10])
    more = f" (and {len(failures) - 10} more)" if len(failures) > 10 else ""
    return f"no mesh could be evaluated: all {len(failures)} failed: {listed}{more}"


def evaluate(
    data_dir: str | Path,
    model: str | Path | dict[str, Any] = "model.pt",
    labels: str | Path = "labels.csv",
    include_all: bool = False,
    cache: str | Path | None = None,
    use_cache: bool = True,
    categories: Sequence[str] | None = None,
    max_per_category: int | None = None,
    file_column: str = "file",
    category_column: str = "category",
    progress: bool = True,
    threads: int | None = 1,
) -> EvalResult:
    """Accuracy of a saved model on the meshes of a labels file.

    By default only meshes that were not used for training count: a mesh is left out when its
    file's content (SHA-256) equals that of a training mesh, so with the training labels file this
    is exactly the stored held-out split. ``include_all`` evaluates every listed mesh. ``cache``
    and ``threads`` as in ``train``.

    Raises:
        ValueError: the labels file has categories the model does not know, or nothing is left
            to evaluate.
    """
    net, ckpt, config = load_checkpoint(model)
    names: list[str] = list(ckpt["categories"])
    entries = read_labels(
        data_dir, labels, file_column, category_column, categories, max_per_category
    )
    unknown = sorted({e.category for e in entries} - set(names))
    if unknown:
        raise ValueError(
            f"categories {unknown} of the labels file are unknown to the model, which knows {names}"
        )
    excluded: list[str] = []
    copies: list[str] = []
    if not include_all:
        entries, excluded, copies = _not_trained_on(entries, data_dir, ckpt["train_digests"])
    if not entries:
        raise ValueError(
            "every mesh of the labels file was used for training; nothing to evaluate (use --all)"
        )
    cache_dir = usable_cache_dir(cache, use_cache)
    with torch_threads(threads):
        t0 = time.perf_counter()
        samples, failures = prepare(entries, data_dir, config, cache_dir, progress)
        operators_s = time.perf_counter() - t0
        if not samples:
            raise ValueError(nothing_evaluated(failures))
        preds = predict(net, samples, ckpt["feature_mean"], ckpt["feature_std"])
    index = {c: i for i, c in enumerate(names)}
    confusion = torch.zeros(len(names), len(names), dtype=torch.int64)
    predictions = []
    for s, p in zip(samples, preds, strict=True):
        confusion[index[s.category], p] += 1
        predictions.append((s.file, s.category, names[p]))
    per_class = {
        c: (int(confusion[i, i]), int(confusion[i].sum()))
        for i, c in enumerate(names)
        if int(confusion[i].sum())
    }
    return EvalResult(
        names,
        confusion,
        predictions,
        excluded,
        copies,
        failures,
        include_all,
        operators_s,
        per_class,
    )
