"""``evaluate``: area-weighted per-face accuracy of a saved ``PartSegmenter``, per category."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch

from ..classify.data import file_digest, read_labels
from ..classify.evaluation import nothing_evaluated
from ..classify.preprocess import usable_cache_dir
from ..classify.runtime import torch_threads
from .preprocess import SegSample, prepare
from .training import load_model, predict_faces


def area_accuracy(pred: torch.Tensor, sample: SegSample) -> float:
    """The fraction of the mesh's area labelled correctly (all faces of the file; for a tet
    volume, the fraction of its volume)."""
    area = sample.area.double()
    return float((area * (pred == sample.labels)).sum() / area.sum())


@dataclass
class SegEvalResult:
    """Per-mesh area-weighted accuracies (``{file: (category, accuracy)}``), what was left out
    (training meshes, by content) and what could not be read (``failures``)."""

    per_mesh: dict[str, tuple[str, float]]
    excluded: list[str]
    failures: dict[str, str]
    predictions: dict[str, torch.Tensor] = field(default_factory=dict)

    @property
    def per_category(self) -> dict[str, float]:
        groups: dict[str, list[float]] = {}
        for category, acc in self.per_mesh.values():
            groups.setdefault(category, []).append(acc)
        return {c: sum(v) / len(v) for c, v in sorted(groups.items())}

    @property
    def accuracy(self) -> float:
        """The mean over the categories present of their mean per-mesh accuracy."""
        per = self.per_category
        return sum(per.values()) / len(per) if per else float("nan")

    def report(self) -> str:
        """``accuracy: X%`` on the first line, then one line per category, then what was
        skipped."""
        lines = [f"accuracy: {100 * self.accuracy:.2f}%"]
        counts: dict[str, int] = {}
        for category, _ in self.per_mesh.values():
            counts[category] = counts.get(category, 0) + 1
        width = max((len(c) for c in counts), default=0)
        for c, acc in self.per_category.items():
            lines.append(f"  {c:<{width}}  {100 * acc:6.2f}%  ({counts[c]} meshes)")
        if self.excluded:
            lines.append(f"left out {len(self.excluded)} training meshes (same content)")
        if self.failures:
            lines.append(f"not evaluated ({len(self.failures)} could not be read):")
            lines.extend(f"  {f}: {r}" for f, r in self.failures.items())
        return "\n".join(lines)


def evaluate(
    data_dir: str | Path,
    model: str | Path | dict[str, Any] = "model.pt",
    labels: str | Path = "labels.csv",
    seg_dir: str | Path = "psb_seg",
    cache: str | Path | None = None,
    use_cache: bool = True,
    categories: Sequence[str] | None = None,
    max_per_category: int | None = None,
    include_all: bool = False,
    progress: bool = True,
    threads: int | None = 1,
) -> SegEvalResult:
    """Area-weighted accuracy on the meshes of a labels file that were not used for training
    (recognised by file content; ``include_all`` evaluates all of them).

    Raises:
        ValueError: nothing is left to evaluate, no mesh could be read, or the labels file has
            categories the model was not trained on.
    """
    net, ckpt, config = load_model(model)
    parts: dict[str, list[str]] = ckpt["parts"]
    entries = read_labels(
        data_dir, labels, categories=categories, max_per_category=max_per_category
    )
    trained_on = ckpt.get("trained_categories")
    if trained_on is None:  # models saved before the key: their split's training files say
        train_files = set(ckpt["split"]["train"])
        trained_on = sorted({e.category for e in entries if e.file in train_files}) or None
    unknown = sorted({e.category for e in entries} - set(trained_on or parts))
    if unknown:
        raise ValueError(
            f"categories {unknown} of the labels file were not trained by the model, which was "
            f"trained on {trained_on}: evaluate those only (categories={trained_on!r}, "
            f"--categories {','.join(trained_on or [])})"
        )
    excluded: list[str] = []
    if not include_all:
        trained = set(ckpt["train_digests"].values())
        kept = []
        for e in entries:
            if file_digest(Path(data_dir) / e.file) in trained:
                excluded.append(e.file)
            else:
                kept.append(e)
        entries = kept
    if not entries:
        raise ValueError("every mesh of the labels file was used for training; nothing to evaluate")
    with torch_threads(threads):
        samples, failures = prepare(
            entries, data_dir, seg_dir, parts, config, usable_cache_dir(cache, use_cache), progress
        )
        if not samples:
            raise ValueError(nothing_evaluated(failures))
        result = SegEvalResult({}, excluded, failures)
        for s in samples:
            pred = predict_faces(net, s, ckpt["feature_mean"], ckpt["feature_std"])
            result.per_mesh[s.file] = (s.category, area_accuracy(pred, s))
            result.predictions[s.file] = pred
    return result
