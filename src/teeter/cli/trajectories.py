"""``teeter trajectories``: re-simulate a dataset's scenes as they were labelled and store each
block's pose over the run (trajectories.parquet)."""

from __future__ import annotations

import argparse

from teeter.cli.common import Default, Subparsers, positive


def add_parser(sub: Subparsers) -> None:
    """Add ``trajectories`` and its arguments to the parent's subparsers ``sub``."""
    t = sub.add_parser(
        "trajectories",
        help="store the blocks' poses over each labelling run",
        description="Simulate every scene of a dataset again exactly as it was labelled (its engine, "
        "physics and early exit), check each run ends as the index records, and write each block's "
        "pose at a fixed rate to one parquet table (docs/dataset.md#trajectories).",
    )
    t.add_argument("data", help="dataset folder")
    t.add_argument(
        "--rate",
        type=float,
        default=Default("data.trajectories", "trajectories", "rate"),
        metavar="HZ",
        help="samples per second, above 0 and at most 100 (default %(default)s)",
    )
    t.add_argument("--out", default=None, help="table to write (default DATA/trajectories.parquet)")
    t.add_argument(
        "--workers", type=positive("--workers"), default=None, help="processes (default: all cores)"
    )
    t.add_argument("--quiet", action="store_true", help="no progress bar")
    t.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Write the table and print its path and size."""
    from teeter.cli.common import given, out_file
    from teeter.data.trajectories import trajectories

    out = out_file(args.out, "--out") if args.out is not None else None
    path = trajectories(
        args.data, out=out, workers=args.workers, progress=not args.quiet, **given(args, "rate")
    )
    print(path)
    return 0
