"""The option groups several commands take alike: the sampler, the camera, the physics engine,
the checksum check before a run, and the flags that say how a network is trained."""

from __future__ import annotations

import argparse
from collections.abc import Callable

from teeter.cli.common import Default, positive
from teeter.learn.reader_config import READER
from teeter.learn.trainconfig import MODEL_NAMES, TARGETS

DEVICE_HELP = "auto (the first of cuda, mps, cpu there is), cpu, cuda, cuda:N or mps (default %(default)s)"
PRETRAINED_HELP = (
    "start from ImageNet weights: 'imagenet' (torch cache) or a state_dict FILE (default: scratch)"
)

TRAIN_OPTIONS = ("model", "epochs", "size", "batch_size", "max_train_per_group", "seed", "device", "target")
"""Options of both ``train`` and ``experiment``, named as TrainConfig and ExperimentConfig name them."""


def add_sampler_flags(
    parser: argparse.ArgumentParser, default: Callable[[str], Default], which: str = "(default %(default)s)"
) -> None:
    """--sampler and --balance/--natural, as ``generate`` and ``reproduce`` both take them; ``which``
    says which sampler is used when --sampler is left out."""
    from teeter.scene.samplers import SAMPLERS

    parser.add_argument(
        "--sampler",
        choices=tuple(SAMPLERS),
        default=default("sampler"),
        help="how towers are drawn: paper, Battaglia et al.'s bottom-up process at natural stable "
        "rates; calibrated, teeter's per-group reach, balanced 50/50; cubes, the cube family's "
        f"towers of 2-4 painted cubes (docs/real.md) {which}",
    )
    balance = parser.add_mutually_exclusive_group()
    balance.add_argument(
        "--balance",
        dest="balanced",
        action="store_const",
        const=True,
        default=None,
        help="reject candidates until each group is 50/50 (calibrated's default)",
    )
    balance.add_argument(
        "--natural",
        dest="balanced",
        action="store_const",
        const=False,
        help="keep the natural stable rate (paper's default)",
    )


def add_camera_flags(p: argparse.ArgumentParser, defaults: str) -> None:
    """--pitch, --yaw, --fov, --framing and --span; ``defaults`` says whose defaults the help shows."""
    from teeter.scene.camera import FRAMINGS, Camera

    p.add_argument(
        "--pitch", type=float, default=None, help=f"degrees looking down, 0-89 ({defaults} {Camera.pitch:g})"
    )
    p.add_argument(
        "--yaw",
        type=float,
        default=None,
        help=f"degrees turned about the vertical, -45-45 ({defaults} {Camera.yaw:g})",
    )
    p.add_argument(
        "--fov", type=float, default=None, help=f"field of view, degrees, 5-90 ({defaults} {Camera.fov:g})"
    )
    p.add_argument(
        "--framing",
        choices=FRAMINGS,
        default=None,
        help="auto: each tower fitted to the picture; metric: one scale for every picture, --span "
        "metres across, so a small tower looks small; ground: a tripod's view, one scale, the "
        f"camera aimed just above the tower's foot so the ground sits at one height ({defaults} "
        f"{Camera.framing})",
    )
    p.add_argument(
        "--span",
        type=float,
        default=None,
        help=f"metric and ground framing: metres across the picture ({defaults} {Camera.span:g})",
    )


def add_engine_flags(p: argparse.ArgumentParser, engine: Default, early_exit: Default) -> None:
    """--engine and --early-exit, as ``generate`` and ``simulate`` both take them."""
    from teeter.physics.simulation import ENGINES, MUJOCO

    p.add_argument(
        "--engine",
        choices=ENGINES,
        default=engine,
        help="physics engine: bullet (the paper's) or mujoco (faster; needs the mujoco extra; towers "
        f"within {1000 * MUJOCO.referee:g} mm of the analytic edge it leaves to Bullet, docs/physics.md) "
        "(default %(default)s)",
    )
    p.add_argument(
        "--early-exit",
        action="store_const",
        const=True,
        default=early_exit,
        help="stop a simulation once its label is settled: a block beyond tau, or every block still "
        "for the validated stable window (docs/physics.md); the record is then the state at that time",
    )


def add_verify_flag(p: argparse.ArgumentParser, default: Default) -> None:
    """--verify, the checksum check a command runs on its dataset before starting."""
    from teeter.data.verify import LEVELS

    p.add_argument(
        "--verify",
        choices=LEVELS,
        default=default,
        help="check the dataset folder against its checksums before starting: fast (the index digest, "
        "every picture's size and SHA-256) or full (every picture decoded too) (default %(default)s)",
    )


def add_training_flags(
    p: argparse.ArgumentParser, default: Callable[[str], Default], models: tuple[str, ...] = MODEL_NAMES
) -> None:
    """The flags that say how a network is trained, as `train` and every paper experiment take them;
    ``default(name)`` reads each default from the command's own dataclass; ``models`` the choices."""
    p.add_argument(
        "--model",
        choices=models,
        metavar="MODEL",
        default=default("model"),
        help="the network: towernet, a compact CNN for CPUs (98k parameters); towernet-s and "
        "towernet-l, the same at half and double width; lenet, the paper's from-scratch LeNet; "
        "alexnet, vgg16 (the paper's), resnet18 and mobilenet_v3_small, torchvision's, which "
        "--pretrained can start from ImageNet weights"
        + (
            "; reader, the block reader: it reads each block out of the picture and physics judges "
            "them (docs/learning.md#the-block-reader)"
            if READER in models
            else ""
        )
        + " (default %(default)s)",
    )
    p.add_argument(
        "--pretrained",
        nargs="?",
        const="imagenet",
        default=None,
        help=PRETRAINED_HELP,
    )
    p.add_argument(
        "--epochs",
        type=positive("--epochs"),
        default=default("epochs"),
        help="passes over the training scenes (default %(default)s)",
    )
    p.add_argument(
        "--size", type=positive("--size"), default=default("size"), help="input px (default: per model)"
    )
    p.add_argument(
        "--batch-size",
        type=positive("--batch-size"),
        default=default("batch_size"),
        help="pictures per training step (default %(default)s)",
    )
    p.add_argument(
        "--max-train-per-group",
        type=positive("--max-train-per-group"),
        default=default("max_train_per_group"),
        help="use at most this many training scenes of each group (default: all of them)",
    )
    p.add_argument(
        "--target",
        choices=TARGETS,
        default=default("target"),
        help="what the network learns to answer: label, whether the tower falls; mask, which pixels "
        "fall (needs a dataset with block masks and a towernet model); both, the two at once "
        "(default %(default)s)",
    )
    p.add_argument(
        "--seed",
        type=int,
        default=default("seed"),
        help="seed of the initial weights, the validation split and the batch order (default %(default)s)",
    )
    p.add_argument(
        "--device",
        default=default("device"),
        help=DEVICE_HELP,
    )
