"""``teeter sheet``: a contact sheet per group of a dataset."""

from __future__ import annotations

import argparse

from teeter.cli.common import Default, Subparsers, given, out_folder, positive


def add_parser(sub: Subparsers) -> None:
    """Add ``sheet`` and its arguments to the parent's subparsers ``sub``."""
    h = sub.add_parser(
        "sheet",
        help="contact sheet per group of a dataset",
        description="Write one contact sheet per scene group (a PNG grid of its first pictures, each "
        "titled with Bullet's answer, stable or falls), to look at a dataset at a glance.",
    )
    h.add_argument("data", help="dataset folder")
    h.add_argument("--out", required=True, help="folder for one PNG per group")
    h.add_argument(
        "--per-group",
        type=positive("--per-group"),
        default=Default("data.views", "contact_sheets", "per_group"),
        help="towers per group (default %(default)s)",
    )
    h.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Write one contact sheet per group and print their paths."""
    from teeter.data.views import contact_sheets

    out_folder(args.out)
    for path in contact_sheets(args.data, args.out, **given(args, "per_group")):
        print(path)
    return 0
