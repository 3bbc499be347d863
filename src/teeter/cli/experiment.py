"""``teeter experiment``: the paper's experiments (intra, cross, general, pilot, all), a trained
model scored on real photos (real), or the ceiling ladder (ceiling, :mod:`teeter.cli.ceiling`)."""

from __future__ import annotations

import argparse
import functools
from pathlib import Path
from typing import Any

from teeter.cli import ceiling
from teeter.cli.common import (
    Default,
    Parser,
    Subparsers,
    UsageError,
    command_line,
    given,
    out_folder,
    positive,
    pretrained_arg,
)
from teeter.cli.options import DEVICE_HELP, TRAIN_OPTIONS, add_training_flags, add_verify_flag


def add_parser(sub: Subparsers) -> None:
    """Add ``experiment`` and its subcommands to the parent's subparsers ``sub``."""
    e = sub.add_parser(
        "experiment",
        help="the paper's experiments, real photos, the ceiling",
        description="The paper's experiments (intra, cross, general, pilot, all), a trained model "
        "scored on real photos (real), or the ceiling ladder of judges from statics to pictures (ceiling).",
    )
    es = e.add_subparsers(dest="which", required=True, parser_class=Parser)
    helps = {
        "intra": "train and test within each group",
        "cross": "train on simple groups, test on complex ones, and back",
        "general": "train one model on every group, test it on each group",
        "pilot": "several networks on four groups",
        "all": "intra, cross, general and pilot, and results.json",
    }
    ex = functools.partial(Default, "experiments", "ExperimentConfig")
    for which, what in helps.items():
        x = es.add_parser(which, help=what)
        x.add_argument("--data", required=True, help="dataset folder")
        x.add_argument("--out", default="experiments", help="output folder (default experiments)")
        add_training_flags(x, ex)
        x.add_argument(
            "--intra-epochs",
            type=positive("--intra-epochs"),
            default=ex("intra_epochs"),
            help="default: --epochs",
        )
        x.add_argument(
            "--pilot-models", default=None, help="comma-separated (default: the paper's three + 2)"
        )
        add_verify_flag(x, ex("verify"))
        x.add_argument("--quiet", action="store_true", help="no progress bar")
        x.set_defaults(func=run)

    er = es.add_parser(
        "real",
        help="score a model on real photos beside people and VLMs",
        description="Score a trained model on a folder of real photos (labels.csv: image,falls; "
        "optionally humans.csv and vlms.csv) and write OUT/results.json, report.md and report.html "
        "(docs/real.md).",
    )
    rl = functools.partial(Default, "experiments.real", "evaluate_photos")
    cv = functools.partial(Default, "experiments.photo_folds", "cross_validate")
    er.add_argument(
        "--model",
        required=True,
        action="append",
        help="a shipped model's name (teeter models lists them, e.g. paper), a run folder, a .pt file or "
        "an ensemble folder, as teeter predict takes it; give several (--model A --model B, or A,B) to "
        "have one picked on the other folds of --folds",
    )
    er.add_argument(
        "--photos",
        required=True,
        help="folder with labels.csv (image,falls; 1 = falls), the photos in images/ (or beside "
        "labels.csv), optionally humans.csv and vlms.csv (e.g. ../shared/real/lerer-photos)",
    )
    er.add_argument("--out", required=True, help="folder for results.json, report.md, report.html")
    er.add_argument(
        "--gallery",
        type=int,
        default=rl("gallery"),
        help="most photos in each gallery, wrong and right (default %(default)s)",
    )
    er.add_argument(
        "--folds",
        type=int,
        default=cv("folds"),
        help="K: besides the plain score, score out of fold every choice made on photos (the threshold "
        "on p_fall, which --model) over K folds stratified by label, and write OUT/results.json of "
        "them, each model's own report in OUT/models/ (default %(default)s where several --model are "
        "given; else none)",
    )
    er.add_argument(
        "--fold-seed", type=int, default=cv("seed"), help="seed of the folds (default %(default)s)"
    )
    er.add_argument(
        "--finetune",
        action="store_true",
        help="also fine-tune the model on the photos of all folds but one and score the one left out, "
        "for every fold, into OUT/finetune/ (a few-shot model, reported out of fold only)",
    )
    er.add_argument("--device", default=rl("device"), help=DEVICE_HELP)
    er.set_defaults(func=run_real)
    ceiling.add_parser(es)


def run(args: argparse.Namespace) -> int:
    """Run the chosen paper experiment(s) and print each table's path."""
    from teeter.experiments import run_experiments

    ec = _experiment_config(args)
    for name in run_experiments(ec, args.which):
        print(Path(args.out) / name / "table.md")
    return 0


def _experiment_config(args: argparse.Namespace) -> Any:
    from teeter.experiments import ExperimentConfig

    return ExperimentConfig(
        data=args.data,
        out=args.out,
        pretrained=pretrained_arg(args.pretrained),
        progress=not args.quiet,
        **given(args, *TRAIN_OPTIONS, "intra_epochs", "verify"),
        **({"pilot_models": tuple(args.pilot_models.split(","))} if args.pilot_models else {}),
    )


def run_real(args: argparse.Namespace) -> int:
    """Score the model on the photos and print its accuracy beside the other judges."""
    from teeter.experiments.real import evaluate_photos

    out_folder(args.out)
    models = [m for arg in args.model for m in arg.split(",") if m]
    if not models:
        raise UsageError("--model names no model; give a shipped name, a run folder or a .pt file")
    if len(models) > 1 or not isinstance(args.folds, Default) or args.finetune:
        return _run_folds(args, models)
    res = evaluate_photos(
        models[0], args.photos, args.out, **given(args, "gallery", "device"), command=command_line(args)
    )
    lo, hi = res["ci95"]
    print(
        f"{res['model_record']['name']}: {100 * res['accuracy']:.1f}% of {res['n']} photos "
        f"(95% CI {100 * lo:.1f}-{100 * hi:.1f})"
    )
    for name, j in res["judges"].items():
        if name != "model":
            print(f"  {name}: {100 * j['accuracy']:.1f}%")
    for name in ("report.md", "report.html", "results.json"):
        print(Path(args.out) / name)
    return 0


def _run_folds(args: argparse.Namespace, models: list[str]) -> int:
    """Score the models plainly and out of fold (and fine-tuned out of fold) and print each score."""
    from teeter.experiments.photo_folds import cross_validate, finetune_out_of_fold

    if args.finetune and len(models) > 1:
        raise UsageError("--finetune fine-tunes one model; give one --model")
    folds = given(args, "folds")
    cmd = command_line(args)
    seed = {"seed": args.fold_seed} if not isinstance(args.fold_seed, Default) else {}
    res = cross_validate(
        models, args.photos, args.out, **folds, **seed, **given(args, "gallery", "device"), command=cmd
    )
    k = res["folds"]["k"]
    for name, m in res["models"].items():
        plain, oof = m["plain"], m["threshold"]
        print(
            f"{name}: {100 * plain['accuracy']:.1f}% of {plain['n']} photos at threshold 0.5; threshold "
            f"chosen out of fold ({k} folds): {100 * oof['accuracy']:.1f}% "
            f"(95% CI {100 * oof['ci95'][0]:.1f}-{100 * oof['ci95'][1]:.1f})"
        )
    if res["pick"]:
        pick = res["pick"]
        print(
            f"model picked out of fold: {100 * pick['accuracy']:.1f}% "
            f"(95% CI {100 * pick['ci95'][0]:.1f}-{100 * pick['ci95'][1]:.1f}; picked "
            + ", ".join(f["picked"] for f in pick["folds"])
            + ")"
        )
    if args.finetune:
        ft = finetune_out_of_fold(
            models[0],
            args.photos,
            Path(args.out) / "finetune",
            **folds,
            **seed,
            **given(args, "device"),
            command=cmd,
        )
        print(
            f"fine-tuned on the other folds: {100 * ft['accuracy']:.1f}% "
            f"(95% CI {100 * ft['ci95'][0]:.1f}-{100 * ft['ci95'][1]:.1f})"
        )
    for name in ("report.md", "report.html", "results.json"):
        print(Path(args.out) / name)
    return 0
