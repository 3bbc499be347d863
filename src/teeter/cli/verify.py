"""``teeter verify``: check a dataset or its shards against their checksums."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from teeter.cli.common import Subparsers


def add_parser(sub: Subparsers) -> None:
    """Add ``verify`` and its arguments to the parent's subparsers ``sub``."""
    vf = sub.add_parser(
        "verify",
        help="check a dataset against its checksums",
        description="Check a dataset against its checksums: one line per difference on stderr, exit "
        "status 2 if there is any.",
    )
    vf.add_argument("data", help="dataset folder or URL")
    vf.add_argument(
        "--full",
        action="store_true",
        help="also decode every picture (default: the index digest, every picture's size and SHA-256)",
    )
    vf.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Check the dataset or its shards: status 0 when all match, else 2 with the differences."""
    from teeter.data.shards import is_shard_source, verify_shards
    from teeter.data.verify import SHOWN, verify

    shards = is_shard_source(args.data) and not (Path(args.data) / "index.parquet").exists()
    problems = verify_shards(args.data) if shards else verify(args.data, full=args.full)
    if not problems:
        if shards:
            print(f"{args.data}: every shard holds the scenes shards.json lists, each picture its digest")
        else:
            what = "sizes and contents; every picture decodes" if args.full else "sizes and contents"
            print(f"{args.data}: the index and every picture match the checksums ({what})")
        return 0
    for line in problems[:SHOWN]:
        sys.stderr.write(f"teeter verify: {line}\n")
    if len(problems) > SHOWN:
        sys.stderr.write(f"teeter verify: ... and {len(problems) - SHOWN} more\n")
    return 2
