"""The command line: ``python -m torchcotan.examples.volumes tetrahedralize SRC_DIR OUT_DIR ...``
and ``... picture MODEL MESH_DIR --seg SEG_DIR --out PNG``."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

from .dataset import MeshOutcome, tetrahedralize_dataset
from .mesher import MESHERS


def build_parser() -> argparse.ArgumentParser:
    """The argparse parser of the two commands."""
    parser = argparse.ArgumentParser(
        prog="python -m torchcotan.examples.volumes",
        description="Tetrahedral volumes of labelled surfaces, for the classify and segment examples.",
    )
    sub = parser.add_subparsers(dest="command", required=True)
    tet = sub.add_parser(
        "tetrahedralize",
        help="every mesh of a labels file to OUT_DIR/<stem>.mesh, with report.csv",
        description="Clean every surface of the labels file (repeated faces, needles, fins), "
        "tetrahedralise it with TetGen (fTetWild when TetGen fails), write OUT_DIR/<stem>.mesh, "
        "OUT_DIR/labels.csv (the meshes written) and OUT_DIR/report.csv (every mesh: status, "
        "sizes, mesher, seconds, reason). With --seg, also OUT_DIR/seg/<stem>.seg (the part of "
        "every tet: that of the nearest labelled face) and parts.csv. Failures are listed on "
        "stderr; the exit status is 1 when any mesh failed.",
    )
    tet.add_argument(
        "src_dir", help="folder of the surfaces (paths in the labels file are relative to it)"
    )
    tet.add_argument("out_dir", help="folder for the volumes (created)")
    tet.add_argument(
        "--labels",
        default="labels.csv",
        help="CSV file,category; a relative path that does not exist is looked up in SRC_DIR (default: labels.csv)",
    )
    tet.add_argument(
        "--seg", default=None, help="folder of <stem>.seg per-face part ids and parts.csv"
    )
    tet.add_argument("--workers", type=int, default=1, help="meshers running at once (default: 1)")
    tet.add_argument(
        "--meshers",
        default=",".join(MESHERS),
        help="comma-separated meshers to try in turn (default: tetgen,pytetwild)",
    )
    tet.add_argument("--quiet", action="store_true", help="no line per mesh on stderr")
    pic = sub.add_parser(
        "picture",
        help="a held-out volume cut open, its part labels and a segment model's prediction",
        description="Draw one volume of MESH_DIR cut open (render.surface(..., cut=CUT)): the "
        "part labels carried to its tets and the parts predicted by a model saved by "
        "python -m torchcotan.examples.segment train; writes a PNG.",
    )
    pic.add_argument("model", help="a model saved by the segment example's train")
    pic.add_argument("mesh_dir", help="folder of the volumes")
    pic.add_argument("--seg", required=True, help="folder of the per-tet <stem>.seg and parts.csv")
    pic.add_argument(
        "--file", default=None, help="the volume to draw (default: the first held-out one)"
    )
    pic.add_argument("--labels", default="labels.csv", help="labels CSV (default: labels.csv)")
    pic.add_argument(
        "--cut", default="z:0.5", help="render's cut, AXIS[:FRACTION] (default: z:0.5)"
    )
    pic.add_argument("--up", default="y", help="the axis drawn vertically (default: y)")
    pic.add_argument(
        "--elev", type=float, default=20.0, help="camera elevation, degrees (default: 20)"
    )
    pic.add_argument(
        "--azim",
        type=float,
        default=-30.0,
        help="camera azimuth, degrees (default: -30: with --up y, a z cut faces the camera)",
    )
    pic.add_argument("--out", default="volume_segmentation.png", help="the PNG to write")
    return parser


def _line(outcome: MeshOutcome) -> str:
    if outcome.status == "ok":
        how = f" (fallback; {outcome.reason})" if outcome.reason else ""
        return (
            f"{outcome.file}: {outcome.vertices} vertices, {outcome.tets} tets, "
            f"{outcome.mesher}, {outcome.seconds:.2f} s{how}"
        )
    return f"{outcome.file}: FAILED: {outcome.reason}"


def main(argv: Sequence[str] | None = None) -> int:
    """Run a command: 0 on success, 1 when a mesh failed, 2 on bad input."""
    args = build_parser().parse_args(argv)
    try:
        if args.command == "picture":
            from .pictures import picture_of_model

            path = picture_of_model(
                args.model,
                args.mesh_dir,
                args.seg,
                args.out,
                args.file,
                args.labels,
                args.cut,
                args.up,
                elev=args.elev,
                azim=args.azim,
            )
            print(f"wrote {str(path)!r}")
            return 0
        meshers = [m.strip() for m in args.meshers.split(",") if m.strip()]
        say = None if args.quiet else (lambda o: print(_line(o), file=sys.stderr, flush=True))
        rows = tetrahedralize_dataset(
            args.src_dir, args.out_dir, args.labels, args.seg, args.workers, meshers, on_outcome=say
        )
    except (OSError, ModuleNotFoundError, ValueError) as err:  # OSError: FileExistsError too
        print(f"volumes: {err}", file=sys.stderr)
        return 2
    failed = [r for r in rows if r.status != "ok"]
    fallback = [r for r in rows if r.status == "ok" and r.reason]
    print(
        f"{len(rows) - len(failed)} of {len(rows)} meshes tetrahedralised "
        f"({len(fallback)} by the fallback), {len(failed)} failed; report: "
        f"{Path(args.out_dir) / 'report.csv'}"
    )
    if failed:
        print(f"{len(failed)} meshes could not be tetrahedralised:", file=sys.stderr)
        for r in failed:
            print(f"  {r.file}: {r.reason}", file=sys.stderr)
        return 1
    return 0
