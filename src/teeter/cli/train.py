"""``teeter train``: train a stability classifier on a dataset's training half and evaluate it."""

from __future__ import annotations

import argparse
import functools

from teeter.cli.common import Default, Subparsers, UsageError, given, groups_arg, positive, pretrained_arg
from teeter.cli.options import TRAIN_OPTIONS, add_training_flags, add_verify_flag
from teeter.learn.reader_config import READER, TRAIN_MODELS
from teeter.learn.trainconfig import MIRRORS


def add_parser(sub: Subparsers) -> None:
    """Add ``train`` and its arguments to the parent's subparsers ``sub``."""
    t = sub.add_parser(
        "train",
        help="train a classifier on a dataset's training half",
        description="Train a stability classifier on a dataset's training half and evaluate it on "
        "the test half (docs/learning.md).",
    )
    t.add_argument(
        "--data", required=True, help="dataset folder, or tar shards (a folder or URL with shards.json)"
    )
    t.add_argument("--out", required=True, help="run folder (config, metrics, checkpoints, predictions)")
    t.add_argument("--train-groups", default=None, help="'all' or comma-separated groups (default: all)")
    t.add_argument("--test-groups", default=None, help="groups to evaluate on (default: the training groups)")
    tc = functools.partial(Default, "learn.trainconfig", "TrainConfig")
    add_training_flags(t, tc, TRAIN_MODELS)
    t.add_argument("--lr", type=float, default=tc("lr"), help="peak learning rate (default: per model)")
    t.add_argument(
        "--val-fraction",
        type=float,
        default=tc("val_fraction"),
        help="of the training half (default %(default)s)",
    )
    t.add_argument(
        "--mask-weight",
        type=float,
        default=tc("mask_weight"),
        help="weight of the fall-mask loss beside the label's (default %(default)s)",
    )
    t.add_argument(
        "--mirror",
        choices=MIRRORS,
        default=tc("mirror"),
        help="left-right mirror augmentation of half of each batch: off, no mirroring; flip, the picture "
        "flipped (so the mirrored tower lit from the other side); render, the renderer's picture of "
        "the mirrored tower under the dataset's own light (dataset folders of paper-style pictures) "
        "(default %(default)s)",
    )
    t.add_argument(
        "--no-mirror", action="store_true", help="the same as --mirror off (kept for older commands)"
    )
    t.add_argument(
        "--threads", type=positive("--threads"), default=tc("threads"), help="CPU threads (default 1)"
    )
    t.add_argument(
        "--loader-workers",
        type=int,
        default=tc("loader_workers"),
        help="processes decoding shard images (default %(default)s: none)",
    )
    add_verify_flag(t, Default("data.verify", "DEFAULT_LEVEL"))
    t.add_argument("--resume", action="store_true", help="continue the run in --out from its last checkpoint")
    t.add_argument("--quiet", action="store_true", help="no progress bar")
    t.set_defaults(func=run)


READER_FLAGS = ("epochs", "size", "batch_size", "seed", "lr", "val_fraction", "threads")
"""The flags that apply to the block reader; every other training flag is refused with it."""
NOT_READER = ("pretrained", "target", "max_train_per_group", "mask_weight", "loader_workers", "device")
"""The training flags of the end-to-end networks that the block reader refuses."""


def run(args: argparse.Namespace) -> int:
    """Train and evaluate a network as the flags say, and print its test accuracy."""
    if args.model == READER:
        return run_reader(args)
    from teeter.learn.training import TrainConfig, end_distributed, train_and_evaluate

    config = TrainConfig(
        data=args.data,
        out=args.out,
        train_groups=groups_arg(args.train_groups),
        test_groups=groups_arg(args.test_groups),
        pretrained=pretrained_arg(args.pretrained),
        **({"mirror": "off"} if args.no_mirror else given(args, "mirror")),
        **given(args, *TRAIN_OPTIONS, "lr", "val_fraction", "threads", "loader_workers"),
        **given(args, "mask_weight"),
    )
    try:
        ev = train_and_evaluate(config, resume=args.resume, progress=not args.quiet, **given(args, "verify"))
    finally:
        end_distributed()
    if ev:
        _print_test(ev, args.out)
    return 0


def run_reader(args: argparse.Namespace) -> int:
    """Train the block reader and score its readings, judged by statics, on the test half."""
    from teeter.learn.reader import train_reader
    from teeter.learn.reader_config import ReaderConfig
    from teeter.learn.reader_judge import evaluate_reader

    other = [
        n for n in NOT_READER if not isinstance(getattr(args, n), Default) and getattr(args, n) is not None
    ]
    if other:
        takes = ", ".join(_flag(n) for n in (*READER_FLAGS, "mirror"))
        raise UsageError(f"{', '.join(map(_flag, other))}: not for --model reader, which takes {takes}")
    mirror = given(args, "mirror").get("mirror", "flip")
    if mirror == "render":
        raise UsageError(
            "--mirror render: not for --model reader, which mirrors by flipping (flip) or not (off)"
        )
    config = ReaderConfig(
        data=args.data,
        out=args.out,
        train_groups=groups_arg(args.train_groups),
        mirror=not args.no_mirror and mirror == "flip",
        **given(args, *READER_FLAGS),
    )
    train_reader(config, resume=args.resume, progress=not args.quiet)
    ev = evaluate_reader(args.out, args.data, groups_arg(args.test_groups) or config.train_groups)
    _print_test(ev, args.out)
    return 0


def _flag(name: str) -> str:
    return "--" + name.replace("_", "-")


def _print_test(ev: dict, out: str) -> None:
    if ev:
        from teeter.judge.scoring import against_group_constants

        m = ev["pooled"]
        lo, hi = m["ci95"]
        k = against_group_constants(ev["groups"])
        print(
            f"test accuracy {100 * m['accuracy']:.1f}% (95% CI {100 * lo:.1f}-{100 * hi:.1f}, n={m['n']}); "
            f"constant predictor (each test group's majority) {100 * k['accuracy']:.1f}%, "
            f"{_verdict(k)}; ROC-AUC "
            f"{m['roc_auc'] if m['roc_auc'] is None else round(m['roc_auc'], 3)} -> {out}"
        )


def _verdict(test: dict) -> str:
    said = {
        "above": "significantly above it",
        "below": "significantly below it",
        "n.s.": "not significantly different from it",
    }
    return f"{said[test['verdict']]} (exact McNemar p {test['p']:.3g})"
