"""The ``teeter`` command: a thin layer over the Python API.

Every user error ends in one line on stderr and exit status 2.
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any, NoReturn

from . import __version__


class UsageError(Exception):
    """A user error: printed as one line, exit status 2."""


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:
        sys.stderr.write(f"{self.prog}: error: {message} (see {self.prog} --help)\n")
        raise SystemExit(2)


def _positive(name: str) -> Callable[[str], int]:
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} must be a whole number, got {text!r}") from None
        if value < 1:
            raise argparse.ArgumentTypeError(f"{name} must be at least 1, got {value}")
        return value

    return parse


# --- data engine ----------------------------------------------------------------------------


def cmd_generate(args: argparse.Namespace) -> int:
    from .dataset import GenerateConfig, generate
    from .scenes import TowerParams, parse_groups

    try:
        groups = tuple(g.name for g in parse_groups(args.groups))
    except ValueError as e:
        raise UsageError(str(e)) from None
    tower = TowerParams(size_sigma=args.size_sigma, size_delta=args.size_delta)
    config = GenerateConfig(
        groups=groups,
        per_group=args.per_group,
        size=args.size,
        seed=args.seed,
        balanced=not args.natural,
        mask=args.mask,
        nudges=args.nudges,
        tower=tower,
    )
    executor = None
    if args.scheduler:
        executor = _dask_client(args.scheduler)
    command = "teeter " + " ".join(shlex.quote(a) for a in sys.argv[1:]) if sys.argv[1:] else None
    index = generate(args.out, config, workers=args.workers, executor=executor, progress=not args.quiet, command=command)
    card = json.loads((Path(args.out) / "dataset.json").read_text())
    c = card["counts"]
    print(f"{c['scenes']} scenes ({c['stable']} stable, {c['train']} train / {c['test']} test) -> {index}")
    return 0


def _dask_client(address: str) -> Any:
    try:
        from dask.distributed import Client
    except ImportError:
        raise UsageError("--scheduler needs dask[distributed]: pip install 'teeter[dask]'") from None
    try:
        return Client(address, timeout="10s")
    except (OSError, TimeoutError) as e:
        raise UsageError(f"cannot reach the Dask scheduler at {address}: {e}") from None


def _load_scene_arg(path: str) -> Any:
    from .scenes import load_scene

    return load_scene(path)


def cmd_simulate(args: argparse.Namespace) -> int:
    from .physics import simulate

    scene = _load_scene_arg(args.scene)
    result = simulate(scene, label_only=args.label_only)
    out = result.to_dict()
    if args.json:
        print(json.dumps(out))
    else:
        verdict = "stable" if result.stable else f"unstable: blocks {result.moved} moved"
        print(f"{verdict} (max displacement {result.max_displacement:.4f} m)")
    return 0


def cmd_scene(args: argparse.Namespace) -> int:
    from .dataset import get_scene

    print(get_scene(args.data, args.scene_id).to_json())
    return 0


def cmd_render(args: argparse.Namespace) -> int:
    from .rendering import render

    scene = _load_scene_arg(args.scene)
    pic = render(scene, args.size)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_bytes(pic.png())
    if args.mask:
        Path(args.mask).write_bytes(pic.mask_png())
    print(out)
    return 0


def cmd_show(args: argparse.Namespace) -> int:
    from .views import show_dataset_scene

    out = args.out or f"{args.scene_id}.png"
    print(show_dataset_scene(args.data, args.scene_id, out))
    return 0


def cmd_sheet(args: argparse.Namespace) -> int:
    from .views import contact_sheets

    for path in contact_sheets(args.data, args.out, per_group=args.per_group):
        print(path)
    return 0


# --- the parser -----------------------------------------------------------------------------


def build_parser() -> argparse.ArgumentParser:
    from .rendering import DEFAULT_SIZE

    p = _Parser(prog="teeter", description="Visual physical-stability prediction for block towers.")
    p.add_argument("--version", action="version", version=f"teeter {__version__}")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)

    g = sub.add_parser("generate", help="make a dataset of labelled, rendered towers")
    g.add_argument("--out", required=True, help="dataset folder (created; rerun to resume)")
    g.add_argument("--groups", default="all", help="'all' or comma-separated names like 4B-2D-Uni")
    g.add_argument("--per-group", type=_positive("--per-group"), default=100, help="scenes per group (default 100)")
    g.add_argument("--size", type=int, default=DEFAULT_SIZE, help=f"image size in px (default {DEFAULT_SIZE})")
    g.add_argument("--seed", type=int, default=0, help="seed (default 0)")
    g.add_argument("--workers", type=_positive("--workers"), default=None, help="processes (default: all cores)")
    g.add_argument("--natural", action="store_true", help="keep the natural stable rate instead of 50/50")
    g.add_argument("--mask", action="store_true", help="also write a per-pixel block-id mask per scene")
    g.add_argument("--nudges", type=int, default=1, help="~1 mm nudge re-simulations per scene to flag fragile labels (0: off)")
    g.add_argument("--size-sigma", type=float, default=0.1, help="NonUni scale sigma (default 0.1)")
    g.add_argument("--size-delta", type=float, default=0.2, help="NonUni truncation delta (default 0.2)")
    g.add_argument("--scheduler", default=None, help="Dask scheduler address tcp://HOST:PORT to run on")
    g.add_argument("--quiet", action="store_true", help="no progress bar")
    g.set_defaults(func=cmd_generate)

    s = sub.add_parser("simulate", help="label a scene file with Bullet")
    s.add_argument("scene", help="scene JSON file")
    s.add_argument("--json", action="store_true", help="print one JSON object")
    s.add_argument("--label-only", action="store_true", help="stop as soon as the label is certain")
    s.set_defaults(func=cmd_simulate)

    c = sub.add_parser("scene", help="print a dataset scene as a scene file")
    c.add_argument("data", help="dataset folder")
    c.add_argument("scene_id")
    c.set_defaults(func=cmd_scene)

    r = sub.add_parser("render", help="render a scene file exactly as the dataset does")
    r.add_argument("scene", help="scene JSON file")
    r.add_argument("--out", required=True, help="PNG to write")
    r.add_argument("--size", type=int, default=DEFAULT_SIZE, help=f"image size in px (default {DEFAULT_SIZE})")
    r.add_argument("--mask", default=None, help="also write the block-id mask PNG here")
    r.set_defaults(func=cmd_render)

    w = sub.add_parser("show", help="picture of one dataset scene with its label and final state")
    w.add_argument("data", help="dataset folder")
    w.add_argument("scene_id")
    w.add_argument("--out", default=None, help="PNG to write (default SCENE_ID.png)")
    w.set_defaults(func=cmd_show)

    h = sub.add_parser("sheet", help="contact sheet per group of a dataset")
    h.add_argument("data", help="dataset folder")
    h.add_argument("--out", required=True, help="folder for one PNG per group")
    h.add_argument("--per-group", type=_positive("--per-group"), default=16)
    h.set_defaults(func=cmd_sheet)
    return p


def main(argv: list[str] | None = None) -> int:
    from .dataset import DatasetError
    from .scenes import SceneError

    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except (UsageError, SceneError, DatasetError, ValueError, FileNotFoundError) as e:
        sys.stderr.write(f"teeter {args.command}: error: {e}\n")
        return 2
    except KeyboardInterrupt:
        sys.stderr.write("teeter: interrupted; rerun the same command to resume\n")
        return 130


if __name__ == "__main__":
    raise SystemExit(main())
