"""``teeter predict``: each picture's probability of falling, as JSON lines."""

from __future__ import annotations

import argparse
import json
import warnings

from teeter.cli.common import Subparsers


def add_parser(sub: Subparsers) -> None:
    """Add ``predict`` and its arguments to the parent's subparsers ``sub``."""
    q = sub.add_parser(
        "predict",
        help="probability of falling per picture, as JSON lines",
        description="Print each picture's probability of falling as one JSON line: image, p_fall, falls "
        "(a block reader adds n_blocks, the blocks it read).",
    )
    q.add_argument(
        "--model",
        required=True,
        help="a shipped model's name (teeter models lists them, e.g. paper), a run folder (its best.pt), "
        "a checkpoint .pt, or an ensemble (a folder with ensemble.json listing members); pictures are "
        "resized to the model's size as training did",
    )
    q.add_argument(
        "--masks",
        default=None,
        help="folder for <image stem>.fall.png: each pixel's fall probability as grey 0-255, the picture's "
        "size (needs a model trained with --target mask or both)",
    )
    q.add_argument(
        "--blocks",
        default=None,
        help="folder for <image stem>.scene.json: the tower a block reader (teeter train --model reader) "
        "read in each picture, a scene file teeter simulate and teeter show --estimate take",
    )
    q.add_argument("images", nargs="+", help="PNG/JPEG pictures of towers")
    q.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Print each picture's p_fall as one JSON line."""
    from teeter.learn.inference import SizeWarning, predict

    with warnings.catch_warnings():
        warnings.simplefilter("always", SizeWarning)
        rows = predict(args.model, args.images, masks=args.masks, blocks=args.blocks)
    for row in rows:
        print(json.dumps(row))
    return 0
