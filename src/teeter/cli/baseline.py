"""``teeter baseline``: judge a dataset split with the ipe or analytic baseline and score it."""

from __future__ import annotations

import argparse
import functools

from teeter.cli.common import (
    Choices,
    Default,
    Subparsers,
    UsageError,
    command_line,
    given,
    out_file,
    positive,
)


def add_parser(sub: Subparsers) -> None:
    """Add ``baseline`` and its arguments to the parent's subparsers ``sub``."""
    bl = sub.add_parser(
        "baseline",
        help="judge a dataset with a model-based baseline",
        description="Judge a dataset split with a model-based baseline, ipe or analytic, and score it "
        "in the layout of the learning experiments (docs/baselines.md).",
    )
    bl.add_argument(
        "method",
        choices=Choices("judge.baselines", "METHODS"),
        metavar="METHOD",
        help="ipe: the intuitive physics engine, Bullet run on --samples copies of each tower with "
        "noisy block positions (the noise fitted on the training half unless --noise); analytic: "
        "the statics of the exact geometry, nothing simulated (docs/baselines.md)",
    )
    bl.add_argument("--data", required=True, help="dataset folder")
    ble = functools.partial(Default, "judge.baselines", "evaluate")
    bl.add_argument(
        "--split",
        choices=Choices("judge.baselines", "SPLITS"),
        metavar="SPLIT",
        default=ble("split"),
        help="the half of the dataset to judge: train or test (default %(default)s)",
    )
    bl.add_argument("--noise", type=float, default=None, help="IPE position noise sigma, m (default: fit)")
    bl.add_argument("--samples", type=positive("--samples"), default=None, help="IPE samples K (default 9)")
    bl.add_argument("--grid", default=None, help="sigmas (m) to fit over (default 0.0025,0.005,...,0.04)")
    bl.add_argument(
        "--seed", type=int, default=ble("seed"), help="seed of the perceptual noise (default %(default)s)"
    )
    bl.add_argument("--workers", type=positive("--workers"), default=None, help="processes (all cores)")
    bl.add_argument("--out", required=True, help="results JSON to write (a Markdown table goes beside it)")
    bl.add_argument("--quiet", action="store_true", help="no progress bar")
    bl.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Judge --data with the baseline, write --out and its Markdown table."""
    from teeter.judge.baselines import DEFAULT_SAMPLES, SIGMA_GRID, evaluate, write_results

    if args.noise is not None and args.noise < 0:
        raise UsageError(f"--noise must be >= 0 (position noise in m), got {args.noise:g}")
    if args.method == "analytic" and (args.noise is not None or args.samples is not None):
        raise UsageError("--noise and --samples are for the ipe baseline; analytic simulates nothing")
    try:
        grid = tuple(float(v) for v in args.grid.split(",")) if args.grid else SIGMA_GRID
    except ValueError:
        raise UsageError(f"--grid takes sigmas in m like 0.005,0.01, not {args.grid!r}") from None
    if any(v <= 0 for v in grid):
        raise UsageError("--grid sigmas must be > 0 (sigma 0 is the label generator itself)")
    out_file(args.out, "--out")
    result = evaluate(
        args.data,
        args.method,
        sigma=args.noise,
        samples=args.samples or DEFAULT_SAMPLES,
        grid=grid,
        workers=args.workers,
        progress=not args.quiet,
        command=command_line(args),
        **given(args, "split", "seed"),
    )
    out, md = write_results(args.out, result)
    p = result["pooled"]
    sigma = f" at sigma={result['parameters']['sigma']:g} m" if args.method == "ipe" else ""
    print(f"{args.method}{sigma}: accuracy {100 * p['accuracy']:.1f}% on {p['n']} scenes -> {out}, {md}")
    return 0
