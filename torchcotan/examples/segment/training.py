"""Fitting a ``PartSegmenter``, predicting with it, and the model file (``train``, ``load_model``)."""

from __future__ import annotations

import time
import warnings
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any

import torch
import torch.nn.functional as F
from torch import Tensor

from torchcotan.io import MeshFileWarning

from ..classify.data import Entry, file_digest, read_labels, split_per_category
from ..classify.preprocess import usable_cache_dir
from ..classify.runtime import check_output_path, progress_bar, read_model_file, torch_threads
from ..classify.training import check_converging
from .config import SegConfig
from .data import read_parts
from .model import PartSegmenter
from .preprocess import SegSample, prepare

FORMAT = "torchcotan-segment-1"


def _loss(logits: Sequence[Tensor], batch: Sequence[SegSample], smoothing: float) -> Tensor:
    """Mean over the meshes of the area-weighted cross entropy of their kept faces."""
    total = logits[0].new_zeros(())
    for lo, s in zip(logits, batch, strict=True):
        w = s.area[s.kept].to(lo.dtype)
        ce = F.cross_entropy(lo, s.labels[s.kept], reduction="none", label_smoothing=smoothing)
        total = total + (ce * w).sum() / w.sum()
    return total / len(batch)


def _inputs(batch: Sequence[SegSample], mean: Tensor, std: Tensor) -> Tensor:
    return (torch.cat([s.features for s in batch]) - mean) / std


def fit(
    samples: Sequence[SegSample],
    parts: dict[str, list[str]],
    config: SegConfig,
    progress: bool = True,
    variants: Sequence[Sequence[SegSample]] | None = None,
) -> tuple[PartSegmenter, Tensor, Tensor, list[float]]:
    """Train on prepared samples: Adam, cosine decay, packed batches of ``config.batch_size``.

    ``variants[i]`` (optional) are other versions of ``samples[i]`` (its stretched copies, see
    ``augment``): every time mesh i comes up, one of its versions (itself included) is taken at
    random. The features are normalised by the mean and std of ``samples``.

    Returns:
        (model in eval mode, feature mean (F,), feature std (F,), per-epoch mean loss).
    """
    if not samples:
        raise ValueError("no training meshes could be prepared")
    if variants is not None and len(variants) != len(samples):
        raise ValueError(
            f"variants must have one sequence per sample ({len(samples)}), got {len(variants)}"
        )
    versions = [[s, *v] for s, v in zip(samples, variants, strict=True)] if variants else None
    torch.manual_seed(config.seed)
    gen = torch.Generator().manual_seed(config.seed)
    features = torch.cat([s.features for s in samples])
    mean, std = features.mean(0), features.std(0).clamp_min(1e-6)
    model = PartSegmenter(
        features.shape[1],
        {c: len(p) for c, p in parts.items()},
        config.width,
        config.blocks,
        config.dropout,
        config.gradient_features,
    )
    opt = torch.optim.Adam(model.parameters(), lr=config.lr)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=config.epochs)
    history: list[float] = []
    for _ in progress_bar(range(config.epochs), config.epochs, "training", progress):
        model.train()
        order = torch.randperm(len(samples), generator=gen).tolist()
        total = 0.0
        for j in range(0, len(order), config.batch_size):
            picked = order[j : j + config.batch_size]
            if versions is None:
                batch = [samples[i] for i in picked]
            else:
                batch = [versions[i][_draw(len(versions[i]), gen)] for i in picked]
            logits = model(
                _inputs(batch, mean, std), [s.ops for s in batch], [s.category for s in batch]
            )
            loss = _loss(logits, batch, config.label_smoothing)
            opt.zero_grad()
            loss.backward()
            opt.step()
            total += float(loss.detach()) * len(batch)
        sched.step()
        check_converging(total / len(samples), len(history) + 1)
        history.append(total / len(samples))
    model.eval()
    return model, mean, std, history


def _draw(n: int, gen: torch.Generator) -> int:
    """A uniform random index in [0, n) from ``gen``."""
    return int(torch.randint(n, (1,), generator=gen))


@torch.no_grad()
def predict_faces(model: PartSegmenter, sample: SegSample, mean: Tensor, std: Tensor) -> Tensor:
    """(S,) predicted part of every face of the file (dropped faces take their source's)."""
    model.eval()
    (logits,) = model(_inputs([sample], mean, std), [sample.ops], [sample.category])
    return logits.argmax(1)[sample.source]


@dataclass
class SegTrainResult:
    """What ``train`` did: the checkpoint it saved (see ``load_model``) and timings."""

    checkpoint: dict[str, Any]
    failures: dict[str, str]
    operators_s: float
    training_s: float
    out: Path | None


def _quiet(*args: object) -> None:
    pass


def _stretched_copies(
    samples: Sequence[SegSample],
    entries: Sequence[Entry],
    data_dir: str | Path,
    seg_dir: str | Path,
    parts: dict[str, list[str]],
    config: SegConfig,
    cache_dir: Path | None,
    progress: bool,
) -> tuple[list[list[SegSample]] | None, dict[str, str]]:
    """``config.augment`` stretched copies of every prepared sample (see ``augment``), in the
    order of ``samples``, whose entries (in that order) are ``entries``; None without
    augmentation. Each round of copies draws its stretches from a seed drawn from
    ``config.seed``. A copy that cannot be prepared (a stretch that made a mesh unusable) is
    left out, its mesh keeps its other versions; returns ``{"file (copy r)": reason}`` for those."""
    if not config.augment:
        return None, {}
    if len(entries) != len(samples):
        raise ValueError(f"{len(entries)} entries for {len(samples)} samples")
    copies: list[list[SegSample]] = [[] for _ in samples]
    lost: dict[str, str] = {}
    gen = torch.Generator().manual_seed(config.seed)
    seeds = torch.randint(2**62, (config.augment,), generator=gen).tolist()
    for r, seed in enumerate(seeds):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", MeshFileWarning)  # said once, for the originals
            extra, failed = prepare(
                entries, data_dir, seg_dir, parts, config, cache_dir, progress, stretch_seed=seed
            )
        lost.update({f"{name} (stretched copy {r + 1})": why for name, why in failed.items()})
        made = iter(extra)  # prepare keeps the order of the entries it did not fail
        for i, e in enumerate(entries):
            if e.file not in failed:
                copies[i].append(next(made))
    return copies, lost


def train(
    data_dir: str | Path,
    labels: str | Path = "labels.csv",
    seg_dir: str | Path = "psb_seg",
    out: str | Path | None = "model.pt",
    config: SegConfig | None = None,
    cache: str | Path | None = None,
    use_cache: bool = True,
    categories: Sequence[str] | None = None,
    max_per_category: int | None = None,
    progress: bool = True,
    verbose: bool = True,
    threads: int | None = 1,
) -> SegTrainResult:
    """Split per category, prepare the training meshes, fit, and save the model to ``out``.

    The held-out meshes of the split are not read here (``evaluate`` reads them). Meshes or
    label files that cannot be used are reported and skipped.
    """
    config = config or SegConfig()
    check_output_path(out)
    say: Callable[..., object] = print if verbose else _quiet
    entries = read_labels(
        data_dir, labels, categories=categories, max_per_category=max_per_category
    )
    parts = read_parts(seg_dir)
    train_entries, test_entries = split_per_category(entries, config.test_fraction, config.seed)
    say(
        f"{len(entries)} meshes in {len({e.category for e in entries})} categories; "
        f"{len(train_entries)} to train on, {len(test_entries)} held out (seed {config.seed})"
    )
    cache_dir = usable_cache_dir(cache, use_cache, say)
    with torch_threads(threads):
        t0 = time.perf_counter()
        samples, failures = prepare(
            train_entries, data_dir, seg_dir, parts, config, cache_dir, progress
        )
        kept = [e for e in train_entries if e.file not in failures]
        variants, lost = _stretched_copies(
            samples, kept, data_dir, seg_dir, parts, config, cache_dir, progress
        )
        operators_s = time.perf_counter() - t0
        copies = f" and {config.augment} stretched copies of each" if config.augment else ""
        say(f"operators and features of {len(samples)} meshes{copies}: {operators_s:.1f} s")
        for name, why in failures.items():
            say(f"  skipped {name}: {why}")
        for name, why in lost.items():
            say(f"  left out {name}: {why}")
        t0 = time.perf_counter()
        model, mean, std, history = fit(samples, parts, config, progress, variants)
        training_s = time.perf_counter() - t0
    say(f"trained {config.epochs} epochs in {training_s:.1f} s: final loss {history[-1]:.4f}")
    checkpoint: dict[str, Any] = {
        "format": FORMAT,
        "config": asdict(config),
        "parts": parts,
        "trained_categories": sorted({s.category for s in samples}),
        "in_features": int(samples[0].features.shape[1]),
        "state_dict": model.state_dict(),
        "feature_mean": mean,
        "feature_std": std,
        "split": {"train": [e.file for e in train_entries], "test": [e.file for e in test_entries]},
        "train_digests": {s.file: file_digest(Path(data_dir) / s.file) for s in samples},
        "failures": failures,
        "history": history,
        "timing": {"operators_s": operators_s, "training_s": training_s},
    }
    out_path = None
    if out is not None:
        out_path = Path(out)
        out_path.parent.mkdir(parents=True, exist_ok=True)
        torch.save(checkpoint, out_path)
        say(f"saved {str(out_path)!r}")
    return SegTrainResult(checkpoint, failures, operators_s, training_s, out_path)


def load_model(
    model: str | Path | dict[str, Any],
) -> tuple[PartSegmenter, dict[str, Any], SegConfig]:
    """(network in eval mode, the checkpoint, its ``SegConfig``) from a path or a loaded dict."""
    if isinstance(model, dict):
        ckpt = model
    else:
        ckpt = read_model_file(model, FORMAT, "model saved by segment train")
    known = {f.name for f in fields(SegConfig)}
    stored = {k: v for k, v in ckpt["config"].items() if k in known}
    stored.setdefault("robust", False)  # saved before the option: those models cleaned meshes
    stored.setdefault("shape", False)  # and had no local shape features
    stored.setdefault("augment", 0)  # nor stretched copies (training only: the record)
    config = SegConfig(**stored)
    parts: dict[str, list[str]] = ckpt["parts"]
    net = PartSegmenter(
        ckpt["in_features"],
        {c: len(p) for c, p in parts.items()},
        config.width,
        config.blocks,
        config.dropout,
        config.gradient_features,
    )
    net.load_state_dict(ckpt["state_dict"])
    net.eval()
    return net, ckpt, config
