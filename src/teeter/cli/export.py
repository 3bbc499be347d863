"""``teeter export``: a dataset folder as files other tools load (Hugging Face ``datasets``, Croissant)."""

from __future__ import annotations

import argparse

from teeter.cli.common import Choices, Default, Subparsers, given, out_folder


def add_parser(sub: Subparsers) -> None:
    """Add ``export`` and its arguments to the parent's subparsers ``sub``."""
    ex = sub.add_parser(
        "export",
        help="export a dataset for Hugging Face and Croissant",
        description="Export a dataset as parquet files per split with the pictures embedded, a dataset "
        "card README.md that datasets.load_dataset(OUT) and the Hub read, and a Croissant croissant.json. "
        "Reading them needs the hf extra (python3 -m pip install -e '.[hf]'); writing them does not.",
    )
    ex.add_argument(
        "data", help="dataset folder or URL (verified first: index digest, picture sizes and digests)"
    )
    ex.add_argument(
        "--format",
        required=True,
        choices=Choices("data.export", "FORMATS"),
        metavar="FORMAT",
        help="what to write: hf (Hugging Face datasets parquet, README.md card, croissant.json)",
    )
    ex.add_argument("--out", required=True, help="a new or empty folder for the export")
    ex.add_argument(
        "--license",
        default=Default("data.export", "export_hf", "license"),
        help="the licence the card states, an SPDX id as the Hub spells it (default %(default)s)",
    )
    ex.add_argument("--name", help="the dataset's name in the card (default: the card's dataset name)")
    ex.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Export the dataset into --out."""
    from teeter.data.export import export_hf

    out_folder(args.out)
    out = export_hf(args.data, args.out, name=args.name, **given(args, "license"))
    print(f"{args.data} -> {out} (data/*.parquet, README.md, croissant.json)")
    return 0
