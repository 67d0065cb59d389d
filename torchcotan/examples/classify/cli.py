"""The command line: ``python -m torchcotan.examples.classify train|evaluate DATA_DIR ...``."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from dataclasses import fields
from pathlib import Path

from .config import Config
from .evaluation import evaluate
from .training import train


def _add_common(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "data_dir", help="folder of the meshes (paths in the labels file are relative to it)"
    )
    p.add_argument(
        "--labels",
        default=None,
        help="CSV with a header; relative paths that do not exist are looked up in DATA_DIR (default: DATA_DIR/labels.csv)",
    )
    p.add_argument("--file-column", default="file", help="column of mesh paths (default: file)")
    p.add_argument(
        "--category-column", default="category", help="column of class names (default: category)"
    )
    p.add_argument(
        "--cache",
        default=None,
        help="operator cache folder (default: torchcotan's user cache, "
        "$XDG_CACHE_HOME/torchcotan/operators or ~/.cache/torchcotan/operators; "
        "unwritable -> no cache)",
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
        help="torch threads for the run (default: 1, fastest for meshes of a few thousand faces; 0: leave torch's setting)",
    )


def labels_path(given: str | None, data_dir: str) -> str | Path:
    """``--labels`` as given, or by default the data folder's labels.csv (an absolute path: a
    labels.csv in the current folder is not the data's)."""
    return given if given is not None else Path(data_dir).absolute() / "labels.csv"


def add_config_options(p: argparse.ArgumentParser, config_class: type = Config) -> None:
    """One option per field of a config dataclass, ``--no-X`` for the booleans."""
    defaults = config_class()
    for f in fields(config_class):
        value = getattr(defaults, f.name)
        flag = f"--{f.name.replace('_', '-')}"
        shown = f"{value:.4g}" if isinstance(value, float) else str(value)
        help = f"{f.metadata['help']} (default: {shown})"
        if isinstance(value, bool):
            p.add_argument(flag, action=argparse.BooleanOptionalAction, default=value, help=help)
        else:
            p.add_argument(flag, type=type(value), default=value, help=help)


def build_parser() -> argparse.ArgumentParser:
    """The argparse parser of the two commands."""
    parser = argparse.ArgumentParser(
        prog="python -m torchcotan.examples.classify",
        description="Mesh classification with DiffusionNet blocks on heat kernel signatures.",
    )
    sub = parser.add_subparsers(dest="command", required=True)
    tr = sub.add_parser(
        "train",
        help="split per category, train, save the model with its split and settings",
        description="Hold out a seeded fraction of every category (none with --test-fraction 0), "
        "compute the operators and features of the training meshes (cached), train, and save "
        "the state dict, the hyperparameters, the category names and the split. Meshes that "
        "cannot be used are listed and skipped.",
    )
    _add_common(tr)
    tr.add_argument("--out", default="model.pt", help="where to save the model (default: model.pt)")
    add_config_options(tr)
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
        "labels": labels_path(args.labels, args.data_dir),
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
    except (OSError, ValueError) as err:  # FileNotFoundError is an OSError
        print(f"classify: {err}", file=sys.stderr)
        return 2
    return 0
