"""Classify meshes with DiffusionNet blocks on heat kernel signatures, using torchcotan's public API.

Two commands::

    python -m torchcotan.examples.classify train DATA_DIR --labels labels.csv --out model.pt
    python -m torchcotan.examples.classify evaluate DATA_DIR --labels labels.csv --model model.pt

The pipeline, one module per step:

1. ``data``: ``read_labels`` reads a CSV with a file column and a category column
   (``file,category``; mesh paths relative to DATA_DIR; a listed file that is absent is an error
   before anything is computed). ``split_per_category`` holds out a seeded fraction of every
   category for testing (none with ``test_fraction = 0``, to train on every mesh and evaluate on
   another folder); the split depends only on the labels, the fraction and the seed, and is
   stored in the model file.
2. ``preprocess``: ``normalize_mesh`` centres each mesh and scales it to unit total area
   (surfaces) or volume (tetrahedral meshes, such as ``torchcotan.examples.volumes`` writes);
   ``mesh_features`` computes its ``Operators`` (lumped mass, L and k eigenpairs) with
   ``torchcotan.compute_operators(..., robust=True)``, the robust operators that take the
   meshes as given (needles, repeated faces, non-manifold fins; ``--no-robust`` cleans them with
   ``torchcotan.cleaning`` first and uses the plain cotan operators, as models saved before the
   option did), through the content-hash disk cache (by default torchcotan's
   user cache, never next to the data), and the input features per vertex: the log heat kernel
   signature at fixed times (intrinsic) and, by default, two extrinsic features still invariant
   to rigid motions and, after the normalisation, to scale (the log distance to the centroid and
   the log length of the mean curvature normal; on volumes, where that normal is zero inside,
   the log distance to the boundary instead). ``prepare`` reports a mesh that cannot be used
   (unreadable, non-finite values, fewer vertices than k, a failed factorisation, ...) by name
   and goes on with the others.
3. ``model``: ``MeshClassifier``, a linear lift, ``torchcotan.nn.DiffusionNetBlock`` residual
   blocks, ``torchcotan.nn.global_pool`` (mass-weighted mean and max) and a linear head.
4. ``training``: ``train`` fits it with Adam on the training meshes (``fit``) and saves a
   checkpoint with the state dict, the ``Config``, the category names, the feature
   normalisation and the split (``load_checkpoint`` reads it back).
5. ``evaluation``: ``evaluate`` reports accuracy, per-class accuracy and the misclassified meshes
   on the meshes of a labels file that were not used for training (by file content, so a renamed
   training mesh is still recognised), or on all of them with ``include_all``.

``config`` holds the hyperparameters, ``runtime`` the thread count and progress bars, ``cli`` the
command line. Everything is deterministic given the seed and the number of torch threads. Measured
on SHREC 2007 (2 shared CPU cores, defaults, one thread): 94.7% test accuracy with seed 0 (89 of
94), 38 s of operators for the 190 training meshes (cold cache) and 82 s of training; 94.6% (88 of
93) with seed 1. See notebooks/shrec07_classification.ipynb.
"""

from .cli import build_parser, main
from .config import Config
from .data import Entry, file_digest, read_labels, resolve_labels, split_per_category
from .evaluation import EvalResult, evaluate
from .model import MeshClassifier
from .preprocess import (
    PIECE_AREA,
    SLIVER_AREA,
    Sample,
    hks_times,
    mesh_features,
    normalize_mesh,
    prepare,
    usable_cache_dir,
)
from .runtime import torch_threads
from .training import FORMAT, TrainResult, fit, load_checkpoint, predict, train

__all__ = [
    "FORMAT",
    "PIECE_AREA",
    "SLIVER_AREA",
    "Config",
    "Entry",
    "EvalResult",
    "MeshClassifier",
    "Sample",
    "TrainResult",
    "build_parser",
    "evaluate",
    "file_digest",
    "fit",
    "hks_times",
    "load_checkpoint",
    "main",
    "mesh_features",
    "normalize_mesh",
    "predict",
    "prepare",
    "read_labels",
    "resolve_labels",
    "split_per_category",
    "torch_threads",
    "train",
    "usable_cache_dir",
]
