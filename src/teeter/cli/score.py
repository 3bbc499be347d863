"""``teeter score``: any model's predictions in the paper's tables."""

from __future__ import annotations

import argparse
from pathlib import Path

from teeter.cli.common import Subparsers, command_line, out_folder


def add_parser(sub: Subparsers) -> None:
    """Add ``score`` and its arguments to the parent's subparsers ``sub``."""
    sco = sub.add_parser(
        "score",
        help="score any model's predictions in the paper's tables",
        description="Put any model's predictions (scene_id,p_fall or scene_id,falls) into the "
        "paper's tables, beside a constant predictor and the analytic judge.",
    )
    sco.add_argument(
        "--predictions", required=True, help="CSV or Parquet: scene_id and p_fall in [0, 1], or falls 0/1"
    )
    sco.add_argument("--data", required=True, help="dataset folder; every test scene needs a prediction")
    sco.add_argument("--out", required=True, help="folder for report.md, report.html, results.json, tables")
    sco.add_argument(
        "--no-analytic", action="store_true", help="leave out the analytic statics judge on the same scenes"
    )
    sco.add_argument("--quiet", action="store_true", help="no progress bar")
    sco.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Score the predictions in the paper's tables and print the overview and the report's files."""
    from teeter.experiments.results import score_file

    out_folder(args.out)
    res = score_file(
        args.predictions,
        args.data,
        args.out,
        analytic=not args.no_analytic,
        command=command_line(args),
        progress=not args.quiet,
    )
    print("\n".join(res["overview"]))
    for name in ("report.md", "report.html", "results.json"):
        print(Path(args.out) / name)
    return 0
