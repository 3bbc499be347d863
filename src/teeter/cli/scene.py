"""``teeter scene``: print a dataset scene as a scene file."""

from __future__ import annotations

import argparse

from teeter.cli.common import Subparsers


def add_parser(sub: Subparsers) -> None:
    """Add ``scene`` and its arguments to the parent's subparsers ``sub``."""
    c = sub.add_parser(
        "scene",
        help="print a dataset scene as a scene file",
        description="Print one stored scene of a dataset as a scene file (JSON: its blocks, and a meta "
        "object with its provenance and look), ready for teeter simulate and teeter render.",
    )
    c.add_argument("data", help="dataset folder")
    c.add_argument("scene_id", help="a scene id of its index, like 4B-2D-Uni-000000")
    c.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Print the dataset scene as scene-file JSON."""
    from teeter.data.dataset import get_scene

    print(get_scene(args.data, args.scene_id).to_json())
    return 0
