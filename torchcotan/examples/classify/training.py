"""Fitting a ``MeshClassifier``, predicting with it, and the model file (``train``, ``load_checkpoint``)."""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any

import torch
import torch.nn.functional as F
from torch import Tensor

from .config import Config
from .data import file_digest, read_labels, split_per_category
from .model import MeshClassifier
from .preprocess import Sample, prepare, usable_cache_dir
from .runtime import check_output_path, progress_bar, read_model_file, torch_threads

FORMAT = "torchcotan-classify-1"


def check_converging(loss: float, epoch: int) -> None:
    """A NaN or Inf epoch loss (a learning rate far too large) stops training with a word,
    before a model of NaN parameters is saved."""
    if not math.isfinite(loss):
        raise ValueError(
            f"training diverged in epoch {epoch} (mean loss {loss}): lower --lr and check the "
            "inputs"
        )


def _batches(samples: Sequence[Sample], size: int, gen: torch.Generator) -> list[list[Sample]]:
    order = torch.randperm(len(samples), generator=gen).tolist()
    return [[samples[i] for i in order[j : j + size]] for j in range(0, len(order), size)]


def _forward(model: MeshClassifier, batch: Sequence[Sample], mean: Tensor, std: Tensor) -> Tensor:
    x = (torch.cat([s.features for s in batch]) - mean) / std
    return model(x, [s.ops for s in batch])


def fit(
    samples: Sequence[Sample],
    categories: Sequence[str],
    config: Config,
    progress: bool = True,
) -> tuple[MeshClassifier, Tensor, Tensor, list[dict[str, float]]]:
    """Train a ``MeshClassifier`` on prepared samples: Adam, cosine decay, label smoothing.

    The features are standardised per channel with the training set's mean and std; the log
    diffusion times get their own learning rate (``config.time_lr``) and no weight decay.

    Returns:
        (model in eval mode, feature mean (F,), feature std (F,), per-epoch {loss, accuracy}).
    """
    if not samples:
        raise ValueError("no training meshes could be prepared")
    index = {c: i for i, c in enumerate(categories)}
    torch.manual_seed(config.seed)
    gen = torch.Generator().manual_seed(config.seed)
    all_features = torch.cat([s.features for s in samples])
    mean, std = all_features.mean(0), all_features.std(0).clamp_min(1e-6)
    model = MeshClassifier(
        samples[0].features.shape[1], len(categories), config.width, config.blocks, config.dropout
    )
    times = [p for n, p in model.named_parameters() if n.endswith("log_time")]
    others = [p for n, p in model.named_parameters() if not n.endswith("log_time")]
    opt = torch.optim.Adam(
        [
            {"params": others, "lr": config.lr, "weight_decay": config.weight_decay},
            {"params": times, "lr": config.time_lr, "weight_decay": 0.0},
        ]
    )
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=config.epochs)
    history: list[dict[str, float]] = []
    for _ in progress_bar(range(config.epochs), config.epochs, "training", progress):
        model.train()
        total_loss, correct = 0.0, 0
        for batch in _batches(samples, config.batch_size, gen):
            target = torch.tensor([index[s.category] for s in batch])
            logits = _forward(model, batch, mean, std)
            loss = F.cross_entropy(logits, target, label_smoothing=config.label_smoothing)
            opt.zero_grad()
            loss.backward()
            opt.step()
            total_loss += loss.item() * len(batch)
            correct += int((logits.argmax(1) == target).sum())
        sched.step()
        check_converging(total_loss / len(samples), len(history) + 1)
        history.append({"loss": total_loss / len(samples), "accuracy": correct / len(samples)})
    model.eval()
    return model, mean, std, history


@torch.no_grad()
def predict(
    model: MeshClassifier, samples: Sequence[Sample], mean: Tensor, std: Tensor
) -> list[int]:
    """Class indices, one mesh at a time, in eval mode."""
    model.eval()
    return [int(_forward(model, [s], mean, std).argmax(1)) for s in samples]


@dataclass
class TrainResult:
    """What ``train`` did: the checkpoint it saved (see ``load_checkpoint``) and timings."""

    checkpoint: dict[str, Any]
    failures: dict[str, str]
    operators_s: float
    training_s: float
    out: Path | None


def _quiet(*args: object) -> None:
    pass


def _report_failures(failures: dict[str, str], say: Callable[[str], object]) -> None:
    """Tell ``say`` which meshes were skipped and why."""
    if failures:
        say(f"skipped {len(failures)} meshes that could not be used:")
        for name, reason in failures.items():
            say(f"  {name}: {reason}")


def train(
    data_dir: str | Path,
    labels: str | Path = "labels.csv",
    out: str | Path | None = "model.pt",
    config: Config | None = None,
    cache: str | Path | None = None,
    use_cache: bool = True,
    categories: Sequence[str] | None = None,
    max_per_category: int | None = None,
    file_column: str = "file",
    category_column: str = "category",
    progress: bool = True,
    verbose: bool = True,
    threads: int | None = 1,
) -> TrainResult:
    """Split, prepare the training meshes, fit, and save the checkpoint to ``out`` (if not None).

    The test meshes of the split are not read at all here; ``evaluate`` reads them. With
    ``config.test_fraction = 0`` every mesh is trained on (the checkpoint's test list is empty;
    evaluate on another folder or labels file). Meshes that cannot be used are reported
    (``verbose``) and listed in ``TrainResult.failures`` and in the checkpoint. ``cache`` None is
    torchcotan's user cache (see ``usable_cache_dir``); nothing is written into ``data_dir``.
    ``threads``: torch threads for the run (None: leave them), see ``torch_threads``.
    """
    config = config or Config()
    check_output_path(out)
    say: Callable[[str], object] = print if verbose else _quiet
    entries = read_labels(
        data_dir, labels, file_column, category_column, categories, max_per_category
    )
    names = sorted({e.category for e in entries})
    if len(names) < 2:  # a one-class classifier learns nothing (its loss is 0 from the start)
        raise ValueError(
            f"classification needs meshes of at least 2 categories; the labels name only {names}"
        )
    train_entries, test_entries = split_per_category(entries, config.test_fraction, config.seed)
    held = (
        f"{len(test_entries)} held out"
        if config.test_fraction > 0
        else "none held out (evaluate on another folder or labels file)"
    )
    say(
        f"{len(entries)} meshes in {len(names)} categories; split per category "
        f"(seed {config.seed}, test fraction {config.test_fraction:.3g}): "
        f"{len(train_entries)} to train on, {held}"
    )
    cache_dir = usable_cache_dir(cache, use_cache, say)
    with torch_threads(threads):
        t0 = time.perf_counter()
        samples, failures = prepare(train_entries, data_dir, config, cache_dir, progress)
        operators_s = time.perf_counter() - t0
        say(
            f"operators and features of {len(samples)} training meshes (k = {config.k}, cache "
            f"{str(cache_dir) if cache_dir else 'off'}): {operators_s:.1f} s"
        )
        _report_failures(failures, say)
        t0 = time.perf_counter()
        model, mean, std, history = fit(samples, names, config, progress)
        training_s = time.perf_counter() - t0
    say(
        f"trained {config.epochs} epochs in {training_s:.1f} s: final loss "
        f"{history[-1]['loss']:.4f}, training accuracy {history[-1]['accuracy']:.1%}"
    )
    checkpoint: dict[str, Any] = {
        "format": FORMAT,
        "categories": names,
        "config": asdict(config),
        "in_features": int(samples[0].features.shape[1]),
        "state_dict": model.state_dict(),
        "feature_mean": mean,
        "feature_std": std,
        "split": {
            "train": [e.file for e in train_entries],
            "test": [e.file for e in test_entries],
        },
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
    return TrainResult(checkpoint, failures, operators_s, training_s, out_path)


def load_checkpoint(
    model: str | Path | dict[str, Any],
) -> tuple[MeshClassifier, dict[str, Any], Config]:
    """(network in eval mode, the checkpoint dict, its Config) from a path or a loaded dict."""
    if isinstance(model, dict):
        ckpt = model
    else:
        ckpt = read_model_file(model, FORMAT, "classifier saved by train")
    known = {f.name for f in fields(Config)}
    stored = {k: v for k, v in ckpt["config"].items() if k in known}
    stored.setdefault("robust", False)  # saved before the option: those models cleaned meshes
    config = Config(**stored)
    net = MeshClassifier(
        ckpt["in_features"], len(ckpt["categories"]), config.width, config.blocks, config.dropout
    )
    net.load_state_dict(ckpt["state_dict"])
    net.eval()
    return net, ckpt, config
