"""``teeter video``: a dataset's stored trajectories as MP4 videos and contact strips."""

from __future__ import annotations

import argparse

from teeter.cli.common import Default, Subparsers, UsageError, out_folder


def add_parser(sub: Subparsers) -> None:
    """Add ``video`` and its arguments to the parent's subparsers ``sub``."""
    v = sub.add_parser(
        "video",
        help="the stored trajectories as MP4 videos",
        description="Render each scene's stored trajectory (trajectories.parquet) with the dataset's own "
        "renderer and camera to an H.264 MP4 (PyAV, no system ffmpeg) and a contact strip PNG of its "
        "first, middle and last frame (docs/dataset.md#videos).",
    )
    v.add_argument("data", help="dataset folder with trajectories.parquet")
    v.add_argument("--out", required=True, help="folder for SCENE_ID.mp4 and SCENE_ID-strip.png")
    v.add_argument(
        "--scenes", default=None, help="comma-separated scene ids (default: every scene with a trajectory)"
    )
    v.add_argument(
        "--size",
        type=int,
        default=Default("data.video", "video", "size"),
        help="frame side in px, even (default: the dataset's picture size, so frame 0 is its picture)",
    )
    v.add_argument(
        "--fps",
        type=float,
        default=Default("data.video", "video", "fps"),
        help="frames per second (default: the trajectories' rate, so the fall plays in real time)",
    )
    v.add_argument("--quiet", action="store_true", help="no progress bar")
    v.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Write the videos and strips and print each MP4's path."""
    from teeter.cli.common import given
    from teeter.data.video import video

    scenes = None
    if args.scenes is not None:
        scenes = [s.strip() for s in args.scenes.split(",") if s.strip()]
        if not scenes:
            raise UsageError("--scenes names no scene")
    out = out_folder(args.out)
    for path in video(args.data, out, scenes=scenes, progress=not args.quiet, **given(args, "size", "fps")):
        print(path)
    return 0
