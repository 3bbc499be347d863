"""``teeter render``: draw a scene file, or re-render a whole dataset folder."""

from __future__ import annotations

import argparse
from pathlib import Path

from teeter.cli.common import (
    Default,
    Subparsers,
    UsageError,
    camera_arg,
    cannot_write,
    command_line,
    given,
    load_scene_arg,
    out_file,
    positive,
)
from teeter.cli.options import add_camera_flags


def add_parser(sub: Subparsers) -> None:
    """Add ``render`` and its arguments to the parent's subparsers ``sub``."""
    r = sub.add_parser(
        "render",
        help="draw a scene file, or re-render a dataset folder",
        description="Render a scene file exactly as the dataset does, or re-render a whole dataset "
        "folder at another size, camera or look (nothing is re-simulated).",
    )
    r.add_argument(
        "scene", help="scene JSON file, or a dataset folder to re-render (nothing is re-simulated)"
    )
    r.add_argument("--out", required=True, help="PNG to write, or for a dataset the new dataset folder")
    r.add_argument(
        "--size",
        type=int,
        default=Default("rendering.renderer", "render", "size"),
        help="image size in px (default %(default)s for a scene file, the source's for a dataset)",
    )
    add_camera_flags(r, "default: the source dataset's; for a scene file")
    r.add_argument(
        "--mask",
        nargs="?",
        const=True,
        default=None,
        metavar="PNG",
        help="scene file: also write the block-id mask PNG here; dataset: bare --mask also writes block "
        "masks and fall masks (from the stored moved blocks) into the new folder (always when the source "
        "has masks)",
    )
    r.add_argument(
        "--randomize",
        default=None,
        help="dataset only: draw every scene's look again under this randomization (all, none, "
        "camera,blur ..., as generate takes it; the size factor stays the source's) "
        "(default: keep the looks)",
    )
    r.add_argument("--workers", type=positive("--workers"), default=None, help="processes (all cores)")
    r.add_argument("--quiet", action="store_true", help="no progress bar")
    r.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Draw a scene file into --out, or re-render a dataset folder."""
    from teeter.base.files import atomic_path
    from teeter.rendering.renderer import render

    if Path(args.scene).is_dir():
        return _rerender(args)
    if args.randomize is not None:
        raise UsageError(
            "--randomize is for a dataset folder; a scene file is drawn with the look it carries"
        )
    if args.mask is True:
        raise UsageError(
            "--mask needs a PNG path for a scene file (--mask MASK.png); bare --mask is for a dataset"
        )
    from teeter.scene.camera import Camera

    out = out_file(args.out, "--out")
    mask = out_file(args.mask, "--mask") if args.mask else None
    scene = load_scene_arg(args.scene)
    look = scene.meta.get("look") if isinstance(scene.meta.get("look"), dict) else {}
    own = Camera(**look["camera"]) if "camera" in look else None
    pic = render(scene, **given(args, "size"), camera=camera_arg(args, own))
    try:
        with atomic_path(out) as tmp:  # paths checked above; the mask is renamed first, the picture last
            tmp.write_bytes(pic.png())
            if mask is not None:
                with atomic_path(mask) as tmp_mask:
                    tmp_mask.write_bytes(pic.mask_png())
    except OSError as e:
        raise cannot_write(e, out) from None
    print(out)
    return 0


def _rerender(args: argparse.Namespace) -> int:
    from teeter.data.dataset import load_card
    from teeter.data.rerender import LEGACY_CAMERA, rerender
    from teeter.scene.camera import Camera
    from teeter.scene.randomize import parse

    if args.mask not in (None, True):
        raise UsageError(
            f"--mask takes no path for a dataset (got {args.mask!r}): bare --mask writes block and fall "
            "masks into the new dataset folder"
        )
    randomize = parse(args.randomize) if args.randomize is not None else None
    source_camera = Camera(**load_card(args.scene)["parameters"].get("camera", LEGACY_CAMERA))
    index = rerender(
        args.scene,
        args.out,
        size=given(args, "size").get("size"),
        camera=camera_arg(args, source_camera),
        masks=args.mask is True,
        workers=args.workers,
        progress=not args.quiet,
        command=command_line(args),
        randomize=randomize,
    )
    print(index)
    return 0
