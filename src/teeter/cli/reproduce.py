"""``teeter reproduce``: generate data, run the experiments and write the report, or with
--preset photo retrain the photo model and score it on real photos."""

from __future__ import annotations

import argparse
import functools
from collections.abc import Callable
from pathlib import Path
from typing import Any

from teeter.cli.common import (
    Choices,
    Default,
    Subparsers,
    UsageError,
    command_line,
    given,
    positive,
    pretrained_arg,
)
from teeter.cli.options import DEVICE_HELP, PRETRAINED_HELP, add_sampler_flags


def add_parser(sub: Subparsers) -> None:
    """Add ``reproduce`` and its arguments to the parent's subparsers ``sub``."""
    u = sub.add_parser(
        "reproduce",
        help="generate data, run the experiments, write the report",
        description="Generate data, run the paper's three experiments and the pilot, and write the "
        "report; with --preset photo, retrain the photo model's seed-0 member and score it on real photos.",
    )
    rp = functools.partial(Default, "experiments", "reproduce")
    u.add_argument(
        "--preset",
        choices=Choices("experiments", "PRESETS"),
        metavar="PRESET",
        default=rp("preset_name"),
        help="quick: the paper's experiments on small data, minutes on a CPU; paper: the same at "
        "the paper's data size, 16 x 1000 towers; photo: the cube family, the photo model and its "
        "score on real photos (docs/real.md) (default %(default)s)",
    )
    u.add_argument(
        "--photos",
        default=Default("experiments", "reproduce_photo", "photos"),
        help="--preset photo: the photo folder to score on, as teeter photos fetch --out DIR makes it "
        "(default %(default)s, relative to the current folder: where a teeter checkout's sibling "
        "folder holds the photos)",
    )
    u.add_argument("--out", required=True, help="output folder (rerun to resume)")
    u.add_argument("--device", default=rp("device"), help=DEVICE_HELP)
    u.add_argument(
        "--workers",
        type=positive("--workers"),
        default=None,
        help="generation processes (default: all cores)",
    )
    u.add_argument("--pretrained", nargs="?", const="imagenet", default=None, help=PRETRAINED_HELP)
    add_sampler_flags(u, functools.partial(Default, "experiments", "Preset"))
    u.add_argument("--quiet", action="store_true", help="no progress bars")
    u.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Run the preset from data to report and print the overview and the report's files."""
    from teeter.experiments import reproduce, reproduce_photo

    if getattr(args, "preset", None) == "photo":
        if args.pretrained or not isinstance(args.sampler, Default) or args.balanced is not None:
            raise UsageError(
                "--preset photo trains from scratch on the cube family; it takes no "
                "--pretrained, --sampler, --balance or --natural"
            )
        res = reproduce_photo(
            args.out,
            **given(args, "photos", "device"),
            workers=args.workers,
            progress=not args.quiet,
            command=command_line(args),
        )
    else:
        if given(args, "photos"):
            raise UsageError("--photos is for --preset photo")
        res = _reproduce_paper(args, reproduce)
    print("\n".join(res["overview"]))
    for name in ("report.md", "report.html", "results.json"):
        print(Path(args.out) / name)
    return 0


def _reproduce_paper(args: argparse.Namespace, reproduce: Callable[..., Any]) -> Any:
    return reproduce(
        args.out,
        **{"preset_name" if k == "preset" else k: v for k, v in given(args, "preset", "device").items()},
        **given(args, "sampler"),
        balanced=args.balanced,
        workers=args.workers,
        pretrained=pretrained_arg(args.pretrained),
        progress=not args.quiet,
        command=command_line(args),
    )
