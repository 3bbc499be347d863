"""``teeter generate``: make a dataset of labelled, rendered towers, on this machine's cores or on
a Dask cluster."""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import functools

from teeter.base.errors import TeeterError
from teeter.cli.common import (
    Choices,
    Default,
    Subparsers,
    UsageError,
    camera_arg,
    command_line,
    first_line,
    given,
    positive,
)
from teeter.cli.options import add_camera_flags, add_engine_flags, add_sampler_flags
from teeter.cli.scheduler import SCHEDULER_TIMEOUT, dask_client, lost


def add_parser(sub: Subparsers) -> None:
    """Add ``generate`` and its arguments to the parent's subparsers ``sub``."""
    g = sub.add_parser(
        "generate",
        help="make a dataset of labelled, rendered towers",
        description="Sample towers for each scene group, label each by simulating it (Bullet, or MuJoCo "
        "with --engine mujoco), render its picture (and block and fall masks), and write a dataset "
        "folder: pictures, index.parquet (one row per scene) and the card dataset.json "
        "(docs/dataset.md). Rerunning the same command resumes where it stopped.",
    )
    g.add_argument(
        "--out",
        required=True,
        help="dataset folder or fsspec URL, e.g. s3://bucket/towers (rerun to resume or add --groups)",
    )
    g.add_argument(
        "--staging", default=None, help="local folder for the ledgers when --out is a URL (default: a cache)"
    )
    g.add_argument(
        "--groups",
        default="all",
        help="a family, 'all' (the paper's 16 groups) or 'cubes' (2C, 3C, 4C: towers of 2-4 painted "
        "cubes, docs/real.md), or comma-separated names like 4B-2D-Uni",
    )
    g.add_argument(
        "--randomize",
        default=None,
        help="domain randomization: all, none, or factors like camera,blur=0.5 or all,-colour "
        "(size, colour, light, backdrop, camera, blur, noise, jpeg, crop; docs/real.md) "
        "(default: all for cubes, none for the paper's groups)",
    )
    gen = functools.partial(Default, "data.dataset", "GenerateConfig")
    g.add_argument(
        "--per-group",
        type=positive("--per-group"),
        default=gen("per_group"),
        help="scenes per group (default %(default)s)",
    )
    g.add_argument("--size", type=int, default=gen("size"), help="image size in px (default %(default)s)")
    g.add_argument(
        "--seed",
        type=int,
        default=gen("seed"),
        help="seed (default %(default)s); seed 0 is reserved: the shipped models trained on its scenes",
    )
    g.add_argument(
        "--split",
        choices=Choices("data.dataset", "SPLITS"),
        metavar="RULE",
        default=gen("split"),
        help="how scenes are dealt to train and test: pairs, so that datasets of one seed agree on "
        "every scene they share; legacy, the rule before 2026-12-21, to remake an older dataset "
        "(default: pairs for a new dataset, as recorded for one being resumed)",
    )
    g.add_argument(
        "--allow-reserved-seed",
        action="store_true",
        help="make a dataset with a reserved seed anyway (to retrain a shipped model; its scenes "
        "are no test of that model)",
    )
    g.add_argument(
        "--workers", type=positive("--workers"), default=None, help="processes (default: all cores)"
    )
    add_sampler_flags(g, gen, "(default: cubes for --groups cubes, else paper)")
    add_camera_flags(g, "default")
    masks = g.add_mutually_exclusive_group()
    masks.add_argument(
        "--mask",
        action="store_const",
        const=True,
        default=gen("mask"),
        help="write a block-id mask and a fall mask (the blocks that move) beside each picture "
        "(the default for a new dataset; one being resumed keeps what it recorded)",
    )
    masks.add_argument(
        "--no-mask", dest="mask", action="store_const", const=False, help="pictures only, no masks"
    )
    g.add_argument(
        "--depth",
        action="store_true",
        default=gen("depth"),
        help="also write a depth map beside each picture of every view: 16-bit PNG, z-depth in mm, "
        "0 for the background (docs/dataset.md#depth-and-views)",
    )
    views = g.add_mutually_exclusive_group()
    views.add_argument(
        "--views",
        metavar="N",
        default=None,
        help="draw each scene through N cameras evenly spaced in yaw around the tower, the first "
        "the dataset's own; each view's camera goes into views.parquet (default: one picture)",
    )
    views.add_argument(
        "--yaws",
        metavar="DEGREES",
        default=None,
        help="the views as turns about the tower in degrees, e.g. 0,90,180 (the first 0)",
    )
    g.add_argument(
        "--nudges",
        type=int,
        default=gen("nudges"),
        help="~1 mm nudge re-simulations per scene to flag fragile labels (default %(default)s; 0: off)",
    )
    tower = functools.partial(Default, "scene.samplers", "PaperParams")
    g.add_argument(
        "--size-sigma",
        type=float,
        default=tower("size_sigma"),
        help="NonUni scale sigma (default %(default)s)",
    )
    g.add_argument(
        "--size-delta",
        type=float,
        default=tower("size_delta"),
        help="NonUni truncation delta (default %(default)s)",
    )
    add_engine_flags(g, gen("engine"), gen("early_exit"))
    g.add_argument(
        "--trajectories",
        nargs="?",
        type=float,
        const=Default("data.trajectories", "DEFAULT_RATE"),
        default=None,
        metavar="HZ",
        help="also store each block's pose over the labelling run, HZ samples a second (%(const)s "
        "when HZ is left out; at most 100), in trajectories.parquet (docs/dataset.md#trajectories)",
    )
    g.add_argument("--scheduler", default=None, help="Dask scheduler address tcp://HOST:PORT to run on")
    g.add_argument(
        "--scheduler-timeout",
        type=float,
        default=SCHEDULER_TIMEOUT,
        metavar="SECONDS",
        help="how long --scheduler waits for the scheduler to answer, then for a worker to join "
        "(default %(default)g)",
    )
    g.add_argument("--quiet", action="store_true", help="no progress bar")
    g.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Make (or resume) the dataset in --out and print its counts."""
    from teeter.data.dataset import GenerateConfig, generate, load_card
    from teeter.data.depthviews import parse_views
    from teeter.scene.randomize import parse
    from teeter.scene.samplers import get_sampler, sampler_for
    from teeter.scene.tower import parse_groups

    try:
        groups = tuple(g.name for g in parse_groups(args.groups))
    except ValueError as e:
        raise UsageError(str(e)) from None
    sampler = given(args, "sampler").get("sampler") or sampler_for(groups)
    nonuni = given(args, "size_sigma", "size_delta")
    if nonuni and sampler == "cubes":
        raise UsageError("--size-sigma and --size-delta shape the paper's NonUni blocks; the cubes are equal")
    tower = get_sampler(sampler).params(**nonuni)
    views = parse_views(args.views, args.yaws)
    config = GenerateConfig(
        groups=groups,
        balanced=args.balanced,
        tower=tower,
        sampler=sampler,
        camera=camera_arg(args, get_sampler(sampler).camera),
        randomize=parse(args.randomize) if args.randomize is not None else None,
        views=views,
        **given(args, "per_group", "size", "seed", "nudges", "engine", "early_exit", "mask", "split"),
        **given(args, "depth"),
    )
    if args.trajectories is not None:
        rate = args.trajectories
        config = dataclasses.replace(
            config, trajectory_rate=rate.value() if isinstance(rate, Default) else rate
        )
    executor = None
    if args.scheduler_timeout <= 0:
        raise UsageError(f"--scheduler-timeout must be > 0 seconds, got {args.scheduler_timeout:g}")
    if args.scheduler:
        executor = dask_client(args.scheduler, args.scheduler_timeout)
    command = command_line(args)
    try:
        index = generate(
            args.out,
            config,
            workers=args.workers,
            executor=executor,
            progress=not args.quiet,
            command=command,
            staging=args.staging,
            allow_reserved_seed=args.allow_reserved_seed,
        )
    except Exception as e:
        if executor is None or isinstance(e, TeeterError) or not lost(executor, e):
            raise
        raise UsageError(
            f"lost the Dask scheduler at {args.scheduler} mid-run ({first_line(e)}); every scene made "
            "so far is kept: start it again and rerun the same command to resume"
        ) from None
    finally:
        if executor is not None:
            with contextlib.suppress(Exception):
                executor.close(timeout=5)
    card = load_card(args.out)
    c = card["counts"]
    print(f"{c['scenes']} scenes ({c['stable']} stable, {c['train']} train / {c['test']} test) -> {index}")
    return 0
