"""Classify meshes with ``LearnedDiffusion`` blocks on heat kernel signatures (DiffusionNet-style).

The pipeline, each step a function of this module and the two commands the script offers::

    python -m torchcotan.examples.classify train DATA_DIR --labels labels.csv --out model.pt
    python -m torchcotan.examples.classify evaluate DATA_DIR --labels labels.csv --model model.pt

1. ``read_labels``: a CSV with a file column and a category column (``file,category``); mesh paths
   are relative to DATA_DIR. Missing files are an error before anything is computed.
2. ``split_per_category``: a seeded fraction of every category is held out for testing; the split
   depends only on the labels file, the fraction and the seed, and is stored in the model file.
3. ``prepare``: each mesh is cleaned (needle faces and tiny fins dropped, see
   ``normalize_mesh``), centred and scaled to unit total area; its ``Operators`` (lumped mass, L
   and k eigenpairs) come from ``torchcotan.compute_operators`` through its content-hash disk
   cache. The input features per vertex are the log heat kernel signature at fixed times
   (intrinsic) and, by default, two extrinsic features that are still invariant to rigid motions
   and, after the area normalisation, to scale: the log distance to the centroid and the log
   length of the mean curvature normal. A mesh that cannot be read, or whose operators or
   features cannot be computed (non-finite values, fewer vertices than k, a failed
   factorisation, ...), is *reported by name and skipped*; the run goes on with the others.
   Files that are listed but absent are an error instead, raised before any work.
4. ``MeshClassifier``: a linear lift, ``blocks`` residual blocks (spectral ``LearnedDiffusion``,
   then a per-vertex MLP on ``[x, diffused x]``, added back to x), mass-weighted mean and max
   pooling over the vertices, and a linear head.
5. ``train`` fits it with Adam on the training meshes and saves a checkpoint holding the state
   dict, the hyperparameters, the category names, the feature normalisation and the split.
   ``evaluate`` reads a checkpoint and reports accuracy, per-class accuracy and the misclassified
   meshes on the meshes of a labels file that were not used for training (by file content, so a
   renamed training mesh is still recognised), or on all of them with ``include_all``.

Everything is deterministic given the seed (and the number of torch threads). Measured on SHREC
2007 (2 shared CPU cores, defaults, seed 0): 94.7% test accuracy (89 of 94), 34 s of operators
for the 190 training meshes (cold cache) and 60 s of training; see
notebooks/shrec07_classification.ipynb.
"""

from __future__ import annotations

import argparse
import csv
import hashlib
import math
import sys
import tempfile
import time
from collections.abc import Iterable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any, TypeVar

import numpy as np
import scipy.sparse as sp
import torch
import torch.nn.functional as F
from scipy.sparse.csgraph import connected_components
from torch import Tensor, nn

import torchcotan as tc
from torchcotan.io import load_mesh

FORMAT = "torchcotan-classify-1"
DEFAULT_CACHE = ".torchcotan-cache"  # under DATA_DIR
SLIVER_AREA = 1e-8  # faces below this fraction of the mean face area are dropped
PIECE_AREA = 2e-3  # edge-connected pieces below this fraction of the total area are dropped

_T = TypeVar("_T")


# ----------------------------------------------------------------------------- configuration
def _opt(default: Any, help: str) -> Any:
    return field(default=default, metadata={"help": help})


@dataclass
class Config:
    """Hyperparameters of features, network and training, all stored in the model file.

    The defaults are the ones measured on SHREC 2007 (see the notebook); every field is also a
    ``train`` option (``--hks-t-min`` for ``hks_t_min``, ``--no-extrinsic`` for a bool).
    """

    k: int = _opt(64, "eigenpairs per mesh, for the HKS and the spectral diffusion")
    hks: int = _opt(16, "heat kernel signature times, log-spaced in [hks_t_min, hks_t_max]")
    hks_t_min: float = _opt(1e-3, "smallest HKS time (on the unit-area mesh)")
    hks_t_max: float = _opt(1.0, "largest HKS time (on the unit-area mesh)")
    hks_normalize: bool = _opt(
        False, "divide the HKS by the heat trace (torchcotan's scale-invariant form)"
    )
    extrinsic: bool = _opt(
        True,
        "add two rigid-motion invariant features: log distance to the centroid and log |mean curvature normal|",
    )
    width: int = _opt(32, "channels of the per-vertex features in the network")
    blocks: int = _opt(4, "diffusion blocks")
    dropout: float = _opt(0.1, "dropout in the per-vertex MLPs and before the head")
    label_smoothing: float = _opt(0.1, "label smoothing of the cross entropy")
    epochs: int = _opt(40, "training epochs (cosine learning-rate decay over them)")
    batch_size: int = _opt(4, "meshes per optimiser step")
    lr: float = _opt(5e-3, "Adam learning rate of the weights")
    time_lr: float = _opt(1e-2, "Adam learning rate of the log diffusion times")
    weight_decay: float = _opt(0.0, "L2 weight decay of the weights")
    test_fraction: float = _opt(
        1 / 3, "fraction of every category held out (rounded; at least one mesh each side)"
    )
    seed: int = _opt(0, "seeds the split, the initialisation, dropout and the batch order")

    def __post_init__(self) -> None:
        positive = ("k", "hks", "width", "blocks", "epochs", "batch_size")
        bad = [name for name in positive if getattr(self, name) < 1]
        if bad:
            raise ValueError(
                f"{', '.join(bad)} must be >= 1, got {[getattr(self, n) for n in bad]}"
            )
        if not 0 < self.hks_t_min <= self.hks_t_max:
            raise ValueError(
                f"need 0 < hks_t_min <= hks_t_max, got {self.hks_t_min}, {self.hks_t_max}"
            )
        if not (0 <= self.dropout < 1 and 0 <= self.label_smoothing < 1):
            raise ValueError(
                f"dropout and label_smoothing must be in [0, 1), got {self.dropout}, {self.label_smoothing}"
            )
        if not 0 < self.test_fraction < 1:
            raise ValueError(f"test_fraction must be in (0, 1), got {self.test_fraction}")
        if self.lr <= 0 or self.time_lr <= 0 or self.weight_decay < 0:
            raise ValueError(
                f"need lr > 0, time_lr > 0, weight_decay >= 0, got {self.lr}, {self.time_lr}, {self.weight_decay}"
            )


# ----------------------------------------------------------------------------- labels and split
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
    with open(path, newline="") as fh:
        reader = csv.DictReader(fh)
        columns = list(reader.fieldnames or [])
        missing = [c for c in (file_column, category_column) if c not in columns]
        if missing:
            raise ValueError(
                f"labels file {str(path)!r} has columns {columns}; expected a file column {file_column!r} and a category column {category_column!r} (missing: {missing}; see --file-column and --category-column)"
            )
        entries: list[Entry] = []
        seen: dict[str, int] = {}
        for line, row in enumerate(reader, start=2):
            name, cat = (
                (row.get(file_column) or "").strip(),
                (row.get(category_column) or "").strip(),
            )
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


def split_per_category(
    entries: Sequence[Entry], test_fraction: float, seed: int
) -> tuple[list[Entry], list[Entry]]:
    """Hold out ``round(test_fraction * n)`` meshes of every category (at least 1, at most n - 1).

    The choice is a seeded permutation of each category's files in sorted order, categories in
    sorted order, so it depends only on the set of rows, the fraction and the seed.

    Returns:
        (train, test), each sorted by category then file.
    """
    if not 0 < test_fraction < 1:
        raise ValueError(f"test_fraction must be in (0, 1), got {test_fraction}")
    by_cat: dict[str, list[Entry]] = {}
    for e in entries:
        by_cat.setdefault(e.category, []).append(e)
    small = {c: len(v) for c, v in by_cat.items() if len(v) < 2}
    if small:
        raise ValueError(
            f"every category needs at least 2 meshes (one to train on, one to test), got {small}"
        )
    gen = torch.Generator().manual_seed(seed)
    train: list[Entry] = []
    test: list[Entry] = []
    for cat in sorted(by_cat):
        group = sorted(by_cat[cat], key=lambda e: e.file)
        n = len(group)
        n_test = min(max(round(test_fraction * n), 1), n - 1)
        held = set(torch.randperm(n, generator=gen)[:n_test].tolist())
        for i, e in enumerate(group):
            (test if i in held else train).append(e)
    return train, test


def file_digest(path: str | Path) -> str:
    """SHA-256 of a file's bytes (how ``evaluate`` recognises the training meshes)."""
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


# ----------------------------------------------------------------------------- features
@dataclass
class Sample:
    """A prepared mesh: (V, F) input features and float32 ``Operators``, both float32."""

    file: str
    category: str
    features: Tensor
    ops: tc.Operators


def _face_components(faces: Tensor) -> Tensor:
    """(S,) label of the component of every face, faces being linked across manifold edges (edges
    of exactly two faces): faces that meet only at a vertex or at a non-manifold edge (a fin)
    are in different components."""
    f = faces.numpy()
    S = f.shape[0]
    edges = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
    _, edge_id, count = np.unique(edges, axis=0, return_inverse=True, return_counts=True)
    edge_id = edge_id.reshape(-1)
    order = np.argsort(edge_id, kind="stable")
    owner = np.tile(np.arange(S), 3)[order]
    first = np.concatenate([[0], np.cumsum(count)[:-1]])  # start of every edge's faces in order
    pairs = first[count == 2]
    a, b = owner[pairs], owner[pairs + 1]
    graph = sp.coo_matrix((np.ones(a.shape[0]), (a, b)), shape=(S, S))
    _, labels = connected_components(graph, directed=False)
    return torch.from_numpy(labels)


def normalize_mesh(verts: Tensor, faces: Tensor) -> tuple[Tensor, Tensor]:
    """Clean, centre on the area-weighted centroid and scale to unit total area.

    Cleaning removes what decimation left behind and what would dominate the spectral features:
    faces with less than ``SLIVER_AREA`` times the mean face area (degenerate faces and needles,
    which on the simplified SHREC 2007 meshes carry cotan weights up to 1e14 and make the
    eigensolver's Cholesky factorisation fail); then edge-connected pieces with less than
    ``PIECE_AREA`` of the total area (fins of a few faces on a non-manifold edge or vertex,
    which about a third of those meshes have; their tiny area gives them extreme heat kernel
    signatures); then the vertices that no remaining face uses.
    """
    area = tc.simplex_volumes(verts, faces)
    keep = area > SLIVER_AREA * area.mean()
    faces, area = faces[keep], area[keep]
    if faces.shape[0] == 0:
        raise ValueError("the mesh has no faces of positive area")
    labels = _face_components(faces)
    piece_area = torch.zeros(int(labels.max()) + 1, dtype=area.dtype).index_add(0, labels, area)
    faces = faces[piece_area[labels] >= PIECE_AREA * area.sum()]
    used = torch.zeros(verts.shape[0], dtype=torch.bool)
    used[faces.reshape(-1)] = True
    if not bool(used.all()):
        remap = torch.cumsum(used.long(), 0) - 1
        verts, faces = verts[used], remap[faces]
    total = float(tc.simplex_volumes(verts, faces).sum())
    if not math.isfinite(total) or total <= 0:
        raise ValueError(f"the mesh has no area (total {total})")
    mass = tc.mass_matrix(verts, faces).values()
    centroid = (mass[:, None] * verts).sum(0) / mass.sum()
    return (verts - centroid) / math.sqrt(total), faces


def hks_times(config: Config, dtype: torch.dtype = torch.float64) -> Tensor:
    """The fixed HKS times, log-spaced in [hks_t_min, hks_t_max]."""
    return torch.logspace(
        math.log10(config.hks_t_min), math.log10(config.hks_t_max), config.hks, dtype=dtype
    )


def mesh_features(
    path: str | Path, config: Config, cache_dir: str | Path | None = None
) -> tuple[Tensor, tc.Operators]:
    """Load and normalise a mesh; its operators (computed, or read from the cache) and features.

    Returns:
        features (V, hks + 2) float32, or (V, hks) without ``config.extrinsic``: log HKS at
        ``hks_times(config)``, then log distance to the centroid and log ``|L x| / m`` (the length
        of the mean curvature normal, twice the mean curvature), on the unit-area mesh; and its
        ``Operators`` in float32.

    Raises:
        FileNotFoundError, ValueError (and whatever reading or the eigensolver raise) for a mesh
        that cannot be used; ``prepare`` reports and skips those.
    """
    verts, faces = load_mesh(path)
    if faces.shape[1] != 3:
        raise ValueError(f"expected a triangle mesh, got simplices with {faces.shape[1]} vertices")
    verts, faces = normalize_mesh(verts, faces)
    if verts.shape[0] < config.k:
        raise ValueError(f"the mesh has {verts.shape[0]} vertices, fewer than k = {config.k}")
    ops = tc.compute_operators(verts, faces, k=config.k, cache_dir=cache_dir)
    mass = ops.mass if config.hks_normalize else None
    hks = tc.heat_kernel_signature(ops.evals, ops.evecs, hks_times(config), mass=mass)
    features = torch.log(hks.clamp_min(1e-12))
    if config.extrinsic:
        r = verts.norm(dim=1, keepdim=True)
        H = tc.apply_laplacian(verts, faces, verts).norm(dim=1, keepdim=True) / ops.mass[:, None]
        features = torch.cat([features, r.clamp_min(1e-6).log(), H.clamp_min(1e-6).log()], 1)
    if not (bool(torch.isfinite(features).all()) and bool(torch.isfinite(ops.evecs).all())):
        raise ValueError("non-finite eigenvectors or features")
    return features.float(), ops.to(dtype=torch.float32)


@contextmanager
def cpu_settings(threads: int | None) -> Iterator[None]:
    """Run the block with ``torch.set_num_threads(threads)`` (None: leave it) and denormal floats
    flushed to zero, restoring both after.

    Flushing matters: in float32 the spectral diffusion's ``exp(-lambda t)`` falls into the
    denormal range for ``lambda t`` between about 87 and 103, and matrix products with denormals
    run some 30 times slower on x86 CPUs (measured here: 0.66 s instead of 0.02 s per mesh and
    training step). One thread is usually fastest for meshes of a few thousand faces; on a
    machine shared with other jobs more threads can be many times slower (spinning workers).
    Enter it again after the first use of torchcotan's numba kernels in a process: their OpenMP
    layer raises torch's thread count back to the number of cores.
    """
    if threads is not None and threads < 1:
        raise ValueError(f"threads must be >= 1, got {threads}")
    before = torch.get_num_threads()
    if threads is not None:
        torch.set_num_threads(threads)
    flushing = torch.set_flush_denormal(True)
    try:
        yield
    finally:
        if flushing:
            torch.set_flush_denormal(False)
        torch.set_num_threads(before)


def _progress(items: Iterable[_T], total: int, desc: str, enabled: bool) -> Iterator[_T]:
    """tqdm when it is installed and wanted; a plain iterator otherwise."""
    if enabled:
        try:
            from tqdm import tqdm
        except ImportError:
            enabled = False
    if not enabled:
        yield from items
        return
    bar = tqdm(items, total=total, desc=desc, file=sys.stderr, mininterval=1.0)
    try:
        yield from bar
    finally:
        bar.close()


def prepare(
    entries: Sequence[Entry],
    data_dir: str | Path,
    config: Config,
    cache_dir: str | Path | None = None,
    progress: bool = True,
) -> tuple[list[Sample], dict[str, str]]:
    """Features and operators of every mesh; failures are collected, not raised.

    Returns:
        (samples in the order of ``entries`` minus the failures, {file: reason} of the failures).
    """
    samples: list[Sample] = []
    failures: dict[str, str] = {}
    for e in _progress(entries, len(entries), "operators", progress):
        try:
            features, ops = mesh_features(Path(data_dir) / e.file, config, cache_dir)
        except Exception as err:  # a bad mesh is reported by name and skipped
            failures[e.file] = f"{type(err).__name__}: {err}"
            continue
        samples.append(Sample(e.file, e.category, features, ops))
    return samples, failures


def usable_cache_dir(data_dir: str | Path, cache: str | Path | None, enabled: bool) -> Path | None:
    """The operator cache folder (default DATA_DIR/.torchcotan-cache), or None when disabled or
    not writable (a message says so; the run goes on without a cache)."""
    if not enabled:
        return None
    path = Path(cache) if cache is not None else Path(data_dir) / DEFAULT_CACHE
    try:
        path.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=path, prefix=".probe-"):
            pass
    except OSError as err:
        print(f"operator cache {str(path)!r} is not writable ({err}); running without a cache")
        return None
    return path


# ----------------------------------------------------------------------------- the network
class DiffusionBlock(nn.Module):
    """``x + MLP([x, diffuse(x)])``: spectral diffusion with learned per-channel times, then a
    per-vertex two-layer MLP on the features and their diffused copy, as a residual."""

    def __init__(self, width: int, dropout: float = 0.0, init_time: float = 1e-3) -> None:
        super().__init__()
        self.diffusion = tc.nn.LearnedDiffusion(width, method="spectral", init_time=init_time)
        self.mlp = nn.Sequential(
            nn.Linear(2 * width, width),
            nn.ReLU(),
            nn.Dropout(dropout),
            nn.Linear(width, width),
        )

    def forward(self, x: Tensor, ops: Sequence[tc.Operators]) -> Tensor:
        """x: packed (sum V_i, width) features of the meshes of ``ops``, in order."""
        return x + self.mlp(torch.cat([x, self.diffusion(x, ops)], dim=-1))


class MeshClassifier(nn.Module):
    """Per-vertex features -> diffusion blocks -> mean and max pooling -> class logits.

    Args:
        in_features: input channels per vertex; num_classes: outputs.
        width, blocks, dropout: as in ``Config``. The diffusion times of the blocks start spread
            log-uniformly over [1e-3, 1e-1] (unit-area meshes), so that the first steps already
            see several scales.
    """

    def __init__(
        self, in_features: int, num_classes: int, width: int, blocks: int, dropout: float
    ) -> None:
        super().__init__()
        self.lift = nn.Linear(in_features, width)
        self.blocks = nn.ModuleList(DiffusionBlock(width, dropout) for _ in range(blocks))
        with torch.no_grad():
            for block in self.blocks:
                assert isinstance(block, DiffusionBlock)
                block.diffusion.log_time.copy_(
                    torch.linspace(math.log(1e-3), math.log(1e-1), width)
                )
        self.drop = nn.Dropout(dropout)
        self.head = nn.Linear(2 * width, num_classes)

    def forward(self, x: Tensor, ops: Sequence[tc.Operators]) -> Tensor:
        """x: packed (sum V_i, in_features) for the meshes of ``ops`` -> (len(ops), num_classes)."""
        h = self.lift(x)
        for block in self.blocks:
            h = block(h, ops)
        pooled = []
        for part, o in zip(torch.split(h, [o.num_verts for o in ops]), ops, strict=True):
            w = o.mass / o.mass.sum()
            pooled.append(torch.cat([(w[:, None] * part).sum(0), part.amax(0)]))
        return self.head(self.drop(torch.stack(pooled)))


# ----------------------------------------------------------------------------- training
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
    """Train a ``MeshClassifier`` on prepared samples.

    Returns:
        (model in eval mode, feature mean, feature std, per-epoch {loss, accuracy}).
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
    epochs = _progress(range(config.epochs), config.epochs, "training", progress)
    for _ in epochs:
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
        history.append({"loss": total_loss / len(samples), "accuracy": correct / len(samples)})
        if hasattr(epochs, "set_postfix"):
            epochs.set_postfix(loss=f"{history[-1]['loss']:.3f}")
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

    The test meshes of the split are not read at all here; ``evaluate`` reads them. Meshes that
    cannot be used are reported (``verbose``) and listed in ``TrainResult.failures`` and in the
    checkpoint; ``threads`` is passed to ``cpu_settings``.
    """
    config = config or Config()
    say = print if verbose else (lambda *a, **k: None)
    entries = read_labels(
        data_dir, labels, file_column, category_column, categories, max_per_category
    )
    names = sorted({e.category for e in entries})
    train_entries, test_entries = split_per_category(entries, config.test_fraction, config.seed)
    say(
        f"{len(entries)} meshes in {len(names)} categories; split per category "
        f"(seed {config.seed}, test fraction {config.test_fraction:.3g}): "
        f"{len(train_entries)} to train on, {len(test_entries)} held out"
    )
    cache_dir = usable_cache_dir(data_dir, cache, use_cache)
    t0 = time.perf_counter()
    with cpu_settings(threads):
        samples, failures = prepare(train_entries, data_dir, config, cache_dir, progress)
    operators_s = time.perf_counter() - t0
    say(
        f"operators and features of {len(samples)} training meshes (k = {config.k}, cache "
        f"{str(cache_dir) if cache_dir else 'off'}): {operators_s:.1f} s"
    )
    _report_failures(failures, say)
    t0 = time.perf_counter()
    with cpu_settings(threads):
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


def _report_failures(failures: dict[str, str], say: Any) -> None:
    if failures:
        say(f"skipped {len(failures)} meshes that could not be used:")
        for name, reason in failures.items():
            say(f"  {name}: {reason}")


# ----------------------------------------------------------------------------- evaluation
def load_checkpoint(
    model: str | Path | dict[str, Any],
) -> tuple[MeshClassifier, dict[str, Any], Config]:
    """(network in eval mode, the checkpoint dict, its Config) from a path or a loaded dict."""
    if isinstance(model, dict):
        ckpt = model
    else:
        path = Path(model)
        if not path.is_file():
            raise FileNotFoundError(f"model file not found: {str(path)!r}")
        ckpt = torch.load(path, weights_only=True)
        if not isinstance(ckpt, dict) or ckpt.get("format") != FORMAT:
            got = ckpt.get("format") if isinstance(ckpt, dict) else type(ckpt).__name__
            raise ValueError(
                f"{str(path)!r} is not a classifier saved by train (expected format {FORMAT!r}, got {got!r})"
            )
    known = {f.name for f in fields(Config)}
    config = Config(**{k: v for k, v in ckpt["config"].items() if k in known})
    net = MeshClassifier(
        ckpt["in_features"], len(ckpt["categories"]), config.width, config.blocks, config.dropout
    )
    net.load_state_dict(ckpt["state_dict"])
    net.eval()
    return net, ckpt, config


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
            "all meshes of the labels file (training meshes included)"
            if self.include_all
            else f"meshes not used for training ({self._left_out()}; --all includes them)"
        )
        lines = [
            f"evaluated on {self.total} {which}",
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
    is exactly the stored held-out split. ``include_all`` evaluates every listed mesh.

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
        train_digests: dict[str, str] = ckpt["train_digests"]
        digests = set(train_digests.values())
        kept = []
        for e in entries:
            digest = file_digest(Path(data_dir) / e.file)
            if digest not in digests:
                kept.append(e)
                continue
            excluded.append(e.file)
            if train_digests.get(e.file) != digest:
                copies.append(e.file)
        entries = kept
    if not entries:
        raise ValueError(
            "every mesh of the labels file was used for training; nothing to evaluate (use --all)"
        )
    cache_dir = usable_cache_dir(data_dir, cache, use_cache)
    t0 = time.perf_counter()
    with cpu_settings(threads):
        samples, failures = prepare(entries, data_dir, config, cache_dir, progress)
    operators_s = time.perf_counter() - t0
    with cpu_settings(threads):  # again: numba's OpenMP layer may have changed torch's threads
        preds = predict(net, samples, ckpt["feature_mean"], ckpt["feature_std"]) if samples else []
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


# ----------------------------------------------------------------------------- command line
def _add_common(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "data_dir", help="folder of the meshes (paths in the labels file are relative to it)"
    )
    p.add_argument(
        "--labels",
        default="labels.csv",
        help="CSV with a header; relative paths that do not exist are looked up in DATA_DIR (default: labels.csv)",
    )
    p.add_argument("--file-column", default="file", help="column of mesh paths (default: file)")
    p.add_argument(
        "--category-column", default="category", help="column of class names (default: category)"
    )
    p.add_argument(
        "--cache",
        default=None,
        help=f"operator cache folder (default: DATA_DIR/{DEFAULT_CACHE}; unwritable -> no cache)",
    )
    p.add_argument("--no-cache", action="store_true", help="compute operators without a disk cache")
    p.add_argument(
        "--categories", default=None, help="comma-separated subset of the categories to use"
    )
    p.add_argument(
        "--max-per-category",
        type=int,
        default=None,
        help="use only the first N meshes of every category (quick runs)",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    p.add_argument(
        "--threads",
        type=int,
        default=1,
        help="torch threads (default: 1, fastest for meshes of a few thousand faces; 0: torch's default)",
    )


def build_parser() -> argparse.ArgumentParser:
    """The argparse parser of the two commands."""
    parser = argparse.ArgumentParser(
        prog="python -m torchcotan.examples.classify",
        description="Mesh classification with LearnedDiffusion blocks on heat kernel signatures.",
    )
    sub = parser.add_subparsers(dest="command", required=True)
    tr = sub.add_parser(
        "train",
        help="split per category, train, save the model with its split and settings",
        description="Hold out a seeded fraction of every category, compute the operators and "
        "features of the training meshes (cached), train, and save the state dict, the "
        "hyperparameters, the category names and the split. Meshes that cannot be used are "
        "listed and skipped.",
    )
    _add_common(tr)
    tr.add_argument("--out", default="model.pt", help="where to save the model (default: model.pt)")
    defaults = Config()
    for f in fields(Config):
        value = getattr(defaults, f.name)
        flag = f"--{f.name.replace('_', '-')}"
        shown = f"{value:.4g}" if isinstance(value, float) else str(value)
        if isinstance(value, bool):
            tr.add_argument(
                flag,
                action=argparse.BooleanOptionalAction,
                default=value,
                help=f"{f.metadata['help']} (default: {shown})",
            )
        else:
            tr.add_argument(
                flag,
                type=type(value),
                default=value,
                help=f"{f.metadata['help']} (default: {shown})",
            )
    ev = sub.add_parser(
        "evaluate",
        help="accuracy on the meshes not used for training, per class, misclassified",
        description="Accuracy, per-class accuracy and the misclassified meshes of a saved model "
        "on the meshes of the labels file not used for training (recognised by file content), "
        "or on all of them with --all.",
    )
    _add_common(ev)
    ev.add_argument(
        "--model", default="model.pt", help="a model saved by train (default: model.pt)"
    )
    ev.add_argument(
        "--all", action="store_true", help="evaluate every listed mesh, training meshes included"
    )
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run a command; errors in the inputs print a message and return 2."""
    args = build_parser().parse_args(argv)
    common = {
        "labels": args.labels,
        "cache": args.cache,
        "use_cache": not args.no_cache,
        "categories": args.categories.split(",") if args.categories else None,
        "max_per_category": args.max_per_category,
        "file_column": args.file_column,
        "category_column": args.category_column,
        "progress": not args.no_progress,
        "threads": args.threads or None,
    }
    try:
        if args.command == "train":
            config = Config(**{f.name: getattr(args, f.name) for f in fields(Config)})
            train(args.data_dir, out=args.out, config=config, **common)
        else:
            result = evaluate(args.data_dir, model=args.model, include_all=args.all, **common)
            print(result.report())
    except (FileNotFoundError, ValueError) as err:
        print(f"classify: {err}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
