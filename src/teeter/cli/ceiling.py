"""``teeter experiment ceiling``: the ceiling ladder on a dataset's test cells
(:mod:`teeter.experiments.ceiling`, docs/results.md#the-ceiling-ladder)."""

from __future__ import annotations

import argparse
import functools
from pathlib import Path

from teeter.cli.common import Default, Subparsers, command_line, given, out_folder, positive


def sizes_arg(text: str) -> tuple[int, ...]:
    """``--sizes 64,128,256`` as whole numbers (their range is the library's to check)."""
    try:
        return tuple(int(s) for s in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"--sizes must be comma-separated whole numbers of pixels, like 64,128,256; got {text!r}"
        ) from None


class _SizesDefault(Default):
    """The default sizes as ``--sizes`` takes them (64,128,256)."""

    def __str__(self) -> str:
        return ",".join(str(s) for s in self.value())


def add_parser(es: Subparsers) -> None:
    """Add ``ceiling`` to ``teeter experiment``'s subcommands ``es``."""
    cfg = functools.partial(Default, "experiments.ceiling", "CeilingConfig")
    geo = functools.partial(Default, "learn.geometry_config", "GeometryConfig")
    c = es.add_parser(
        "ceiling",
        help="the ceiling ladder, from statics to picture models",
        description="On a dataset's test cells, per cell and pooled, each beside the constant predictor: "
        "the analytic statics judge on the true geometry, a learner on the true block boxes (trained "
        "from scratch on the training split), the visibility bound at each picture size (the share of "
        "towers whose deciding overhang spans under one pixel, and an oracle right everywhere else) "
        "and the picture models given. Writes OUT/ceiling.json, ceiling.md, ceiling.html, "
        "predictions.csv and visibility.csv.",
    )
    c.add_argument("--data", required=True, help="dataset folder")
    c.add_argument("--out", required=True, help="output folder")
    c.add_argument(
        "--sizes",
        type=sizes_arg,
        default=_SizesDefault("experiments.ceiling", "CeilingConfig", "sizes"),
        help="picture sizes of the visibility bound, comma-separated px (default %(default)s)",
    )
    c.add_argument(
        "--picture-model",
        action="append",
        dest="picture_models",
        metavar="RUN_OR_NAME",
        help="a picture model drawn at the dataset's size: run folder, .pt file or shipped name "
        "(teeter models); repeat for several (default: none, the rung says 'not given')",
    )
    c.add_argument(
        "--epochs",
        type=positive("--epochs"),
        default=geo("epochs"),
        help="geometry learner epochs (default %(default)s)",
    )
    c.add_argument(
        "--seed", type=int, default=geo("seed"), help="geometry learner seed (default %(default)s)"
    )
    c.add_argument("--device", default=cfg("device"), help="where picture models run (default %(default)s)")
    c.add_argument("--quiet", action="store_true", help="no progress bar")
    c.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Climb the ladder; print each rung's pooled accuracy beside the constant predictor's and its
    mean balanced accuracy over the cells, then the files written."""
    from teeter.base.report import MISSING
    from teeter.experiments.ceiling import WRITTEN, CeilingConfig, run_ceiling
    from teeter.learn.geometry_config import GeometryConfig

    out_folder(args.out)
    config = CeilingConfig(
        data=args.data,
        out=args.out,
        geometry=GeometryConfig(**given(args, "epochs", "seed")),
        command=command_line(args),
        progress=not args.quiet,
        **given(args, "sizes", "device"),
        **({"picture_models": tuple(args.picture_models)} if args.picture_models else {}),
    )
    result = run_ceiling(config)
    for rung in result["ladder"].values():
        p, m = rung["pooled"], rung["mean"]
        balanced = MISSING if m["balanced_accuracy"] is None else f"{100 * m['balanced_accuracy']:.1f}%"
        print(
            f"{rung['title']}: {100 * p['accuracy']:.1f}% pooled "
            f"(constant predictor {100 * p['vs_group_constants']['accuracy']:.1f}%), "
            f"mean balanced accuracy over cells {balanced}"
        )
    for name in WRITTEN:
        print(Path(args.out) / name)
    return 0
