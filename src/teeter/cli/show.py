"""``teeter show``: one dataset scene's picture, label, fall mask and final state as a PNG, with
``--video`` its fall as an MP4, and with ``--estimate`` its true boxes beside a reading's."""

from __future__ import annotations

import argparse

from teeter.cli.common import Subparsers, cannot_write, out_file


def add_parser(sub: Subparsers) -> None:
    """Add ``show`` and its arguments to the parent's subparsers ``sub``."""
    w = sub.add_parser(
        "show",
        help="one scene's picture, label, fall mask and final state",
        description="Draw one dataset scene as a PNG: its picture with its label, its fall mask and "
        "its final state; with --estimate, its true boxes beside a reading's.",
    )
    w.add_argument("data", help="dataset folder")
    w.add_argument("scene_id", help="a scene id of its index, like 4B-2D-Uni-000000")
    w.add_argument("--out", default=None, help="PNG to write (default SCENE_ID.png)")
    w.add_argument(
        "--video",
        default=None,
        metavar="MP4",
        help="also write the scene's fall as an MP4 at the dataset's picture size, from its stored "
        "trajectory or, where the dataset has none, simulated again as it was labelled "
        "(docs/dataset.md#videos)",
    )
    w.add_argument(
        "--estimate",
        default=None,
        metavar="FILE.json",
        help="instead, draw the picture twice: the true boxes over one, the boxes of this scene file "
        "(a reading of the picture, as teeter simulate reads) over the other, each with its block "
        "count and statics verdict (docs/baselines.md#judging-a-reading)",
    )
    w.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Write the scene's PNG and print its path."""
    from teeter.data.views import show_dataset_scene

    out = out_file(args.out or f"{args.scene_id}.png", "--out")
    video = out_file(args.video, "--video") if args.video is not None else None
    estimate = None
    if args.estimate is not None:
        from teeter.scene.tower import load_scene

        estimate = load_scene(args.estimate)
    try:
        if video is not None:  # first: the video's checks are the ones a dataset can fail
            from teeter.data.video import dataset_scene_video

            dataset_scene_video(args.data, args.scene_id, video)
        if estimate is not None:
            from teeter.judge.reading_figure import show_reading

            written = show_reading(args.data, args.scene_id, estimate, out)
        else:
            written = show_dataset_scene(args.data, args.scene_id, out)
    except OSError as e:
        raise cannot_write(e, out if video is None or video.exists() else video) from None
    print(written)
    if video is not None:
        print(video)
    return 0
