"""``teeter photos fetch``: download the real tower photos and their answers, checked."""

from __future__ import annotations

import argparse
import functools

from teeter.cli.common import Default, Parser, Subparsers, given


def add_parser(sub: Subparsers) -> None:
    """Add ``photos`` and its subcommands to the parent's subparsers ``sub``."""
    ph = sub.add_parser(
        "photos",
        help="get the 100 real tower photos and their answers",
        description="The real-photo folder that teeter experiment real and reproduce --preset photo "
        "score on: photos of Lerer et al. 2016's real towers with the answers of people and VLMs.",
    )
    phs = ph.add_subparsers(dest="photos_command", required=True, parser_class=Parser)
    pf = phs.add_parser(
        "fetch",
        help="download the photos and answers, checked, into a photo folder",
        description="Download the 100 photos (Lerer, Gross and Fergus 2016) and the labels and answers "
        "(Schulze Buschoff et al. 2025) from the pinned commit of github.com/lsbuschoff/multimodal, check "
        "every file's SHA-256, and write OUT for teeter experiment real --photos OUT (docs/real.md).",
    )
    pff = functools.partial(Default, "experiments.photos", "fetch_photos")
    pf.add_argument("--out", required=True, help="the photo folder to make (new or empty)")
    pf.add_argument(
        "--url",
        default=pff("url"),
        help="where the upstream files are: a base URL (https://, file://) or a local folder laid out as "
        "the repository (default: the manifest's, the pinned commit's raw files on GitHub)",
    )
    pf.add_argument(
        "--manifest",
        default=pff("manifest"),
        help="JSON naming the commit, its URL and every file's SHA-256 (default: the shipped %(default)s)",
    )
    pf.add_argument("--quiet", action="store_true", help="no progress bar")
    pf.set_defaults(func=run_fetch)


def run_fetch(args: argparse.Namespace) -> int:
    """Fetch and verify the photos into --out (nothing when they are already there)."""
    from teeter.experiments.photos import fetch_photos

    res = fetch_photos(args.out, **given(args, "url", "manifest"), progress=not args.quiet)
    if res.fetched:
        print(f"{res.photos} photos and their answers, verified against {res.source} -> {res.folder}")
    else:
        print(
            f"{res.folder} already holds the {res.photos} verified photos of {res.source}; nothing downloaded"
        )
    return 0
