"""``teeter shards``: pack a dataset into WebDataset-style tar shards."""

from __future__ import annotations

import argparse

from teeter.cli.common import Default, Subparsers, given, out_folder, positive


def add_parser(sub: Subparsers) -> None:
    """Add ``shards`` and its arguments to the parent's subparsers ``sub``."""
    sh = sub.add_parser(
        "shards",
        help="pack a dataset into WebDataset-style tar shards",
        description="Pack a dataset into WebDataset-style tar shards, a PNG and a JSON record per "
        "scene, for training that streams them.",
    )
    sh.add_argument(
        "data", help="dataset folder or URL (verified first: index digest, picture sizes and digests)"
    )
    sh.add_argument("--out", required=True, help="folder or fsspec URL for shard-NNNNNN.tar and shards.json")
    sh.add_argument(
        "--per-shard",
        type=positive("--per-shard"),
        default=Default("data.shards", "write_shards", "per_shard"),
        help="scenes per shard (default %(default)s)",
    )
    sh.add_argument("--no-masks", action="store_true", help="leave the block-id masks and fall masks out")
    sh.add_argument("--quiet", action="store_true", help="no progress bar")
    sh.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Pack the dataset into tar shards in --out."""
    from teeter.data.shards import write_shards

    masks, progress = not args.no_masks, not args.quiet
    out_folder(args.out)
    paths = write_shards(args.data, args.out, masks=masks, progress=progress, **given(args, "per_shard"))
    print(f"{len(paths)} shards of up to {args.per_shard} scenes -> {args.out}")
    return 0
