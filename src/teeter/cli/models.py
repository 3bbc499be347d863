"""``teeter models``: list the shipped checkpoints, each beside the constant predictor."""

from __future__ import annotations

import argparse
import json
from typing import Any

from teeter.cli.common import Subparsers


def add_parser(sub: Subparsers) -> None:
    """Add ``models`` and its arguments to the parent's subparsers ``sub``."""
    mo = sub.add_parser(
        "models",
        help="list the shipped checkpoints (for --model NAME)",
        description="List the trained checkpoints shipped with teeter, for predict --model NAME: each "
        "one's test accuracy beside the constant predictor on the same scenes, and the groups it was "
        "trained for.",
    )
    mo.add_argument(
        "--json", action="store_true", help="the whole listing: how measured, commands to retrain"
    )
    mo.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """List the shipped checkpoints, as text or with --json as JSON."""
    from teeter.learn.checkpoints import describe_groups, shipped

    table = shipped()
    if args.json:
        print(json.dumps({"checkpoints": [e.listing() for e in table.values()]}, indent=2))
        return 0
    if not table:
        print("no shipped checkpoints")
        return 0
    for e in table.values():
        a = e.accuracy
        seconds = "not recorded" if e.train_seconds is None else f"{e.train_seconds:.3g} s"
        how = "ImageNet start" if e.pretrained else "from scratch"
        print(f"{e.name}  {e.model}, {e.size} px, {how}, training time {seconds}")
        print(f"  trained for: {describe_groups(e.groups)}")
        print(f"  test accuracy: {_beside_constant(a)}")
        if a.get("photos"):
            print(f"  photos {_beside_constant(a['photos'], 'photos')}")
        print(f"  trained on: {e.trained_on}")
    print(
        "constant = a judge that gives each test group's majority answer, on the same scenes; outside "
        "its groups a model still answers, but teeter predict warns. Use one: teeter predict --model "
        "NAME IMG...; how each was measured, how to retrain: --json"
    )
    return 0


def _beside_constant(a: dict[str, Any], what: str = "scenes") -> str:
    """ "77.8% (95% CI 75.9-79.5, n=2000); constant predictor 77.9% on the same scenes"."""
    lo, hi = a["ci95"]
    out = f"{100 * a['accuracy']:.1f}% (95% CI {100 * lo:.1f}-{100 * hi:.1f}, n={a['n']})"
    c = a.get("constant")
    if c and c.get("accuracy") is not None:
        return f"{out}; constant predictor {100 * c['accuracy']:.1f}% on the same {what}"
    return f"{out}; constant predictor not recorded"
