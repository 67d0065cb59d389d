"""The command line: ``python -m torchcotan.examples.segment train|evaluate MESH_DIR ...``."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from dataclasses import fields

from ..classify.cli import add_config_options, labels_path
from .config import SegConfig
from .evaluation import evaluate
from .training import train


def _add_common(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "mesh_dir", help="folder of the meshes (paths in the labels file are relative to it)"
    )
    p.add_argument(
        "--labels",
        default=None,
        help="CSV file,category; a relative path that does not exist is looked up in MESH_DIR (default: MESH_DIR/labels.csv)",
    )
    p.add_argument(
        "--seg",
        required=True,
        help="folder of the <stem>.seg labels (one per face, or per tet for volumes) and parts.csv",
    )
    p.add_argument(
        "--cache",
        default=None,
        help="operator cache folder (default: $XDG_CACHE_HOME/torchcotan/operators or "
        "~/.cache/torchcotan/operators; unwritable -> no cache)",
    )
    p.add_argument("--no-cache", action="store_true", help="compute operators without a disk cache")
    p.add_argument("--categories", default=None, help="comma-separated subset of the categories")
    p.add_argument(
        "--max-per-category", type=int, default=None, help="the first N meshes of every category"
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    p.add_argument(
        "--threads", type=int, default=1, help="torch threads (default 1; 0: leave torch's setting)"
    )


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m torchcotan.examples.segment",
        description="Part segmentation with torchcotan.nn.DiffusionNet (one trunk, a head per category).",
    )
    sub = parser.add_subparsers(dest="command", required=True)
    tr = sub.add_parser(
        "train",
        help="split per category, train, save the model",
        description="Hold out a seeded fraction of every category (none with --test-fraction 0), "
        "compute operators and features of the training meshes (cached), train, save.",
    )
    _add_common(tr)
    tr.add_argument("--out", default="model.pt", help="where to save the model (default: model.pt)")
    add_config_options(tr, SegConfig)
    ev = sub.add_parser(
        "evaluate",
        help="area-weighted accuracy on the meshes not used for training, per category",
        description="Prints 'accuracy: X%%' (area-weighted per-face accuracy, volume-weighted per "
        "tet on volumes, the mean over the "
        "categories present) and one line per category; meshes or labels that cannot be read are "
        "listed and skipped.",
    )
    _add_common(ev)
    ev.add_argument(
        "--model", default="model.pt", help="a model saved by train (default: model.pt)"
    )
    ev.add_argument("--all", action="store_true", help="evaluate training meshes too")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run a command; errors in the inputs print a message and return 2."""
    args = build_parser().parse_args(argv)
    common = {
        "labels": labels_path(args.labels, args.mesh_dir),
        "seg_dir": args.seg,
        "cache": args.cache,
        "use_cache": not args.no_cache,
        "categories": args.categories.split(",") if args.categories else None,
        "max_per_category": args.max_per_category,
        "progress": not args.no_progress,
        "threads": args.threads or None,
    }
    try:
        if args.command == "train":
            config = SegConfig(**{f.name: getattr(args, f.name) for f in fields(SegConfig)})
            train(args.mesh_dir, out=args.out, config=config, **common)
        else:
            result = evaluate(args.mesh_dir, model=args.model, include_all=args.all, **common)
            print(result.report())
    except (OSError, ValueError) as err:  # FileNotFoundError is an OSError
        print(f"segment: {err}", file=sys.stderr)
        return 2
    return 0
