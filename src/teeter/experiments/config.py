"""What every run of the experiments shares (:class:`ExperimentConfig`) and the pilot's models and
groups. Torch-free: the set-ups (:mod:`teeter.experiments.setups`) read it to plan their runs."""

from __future__ import annotations

from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

from teeter.learn.trainconfig import DEFAULT_MODEL, TrainConfig

PILOT_MODELS = ("lenet", DEFAULT_MODEL, "alexnet", "vgg16", "resnet18")
PILOT_GROUPS = ("4B-2D-Uni", "6B-2D-Uni", "10B-2D-Uni", "14B-2D-Uni")
PRETRAINABLE = ("alexnet", "vgg16", "resnet18")
"""Pilot models that start from ImageNet weights when the experiments are pretrained."""


@dataclass
class ExperimentConfig:
    """Settings shared by every run of the experiments."""

    data: str
    out: str
    model: str = DEFAULT_MODEL
    pretrained: bool | str = False
    epochs: int = 20
    intra_epochs: int | None = None
    """Epochs for each intra-group run (one group's data, so more epochs than the pooled runs)."""
    size: int | None = None
    batch_size: int = 64
    max_train_per_group: int | None = None
    val_fraction: float = 0.1
    seed: int = 0
    device: str = "auto"
    target: str = "label"
    """What the runs learn: label, mask or both (:attr:`teeter.learn.training.TrainConfig.target`); the
    pilot's models without a fall-mask decoder learn the label."""
    pilot_models: tuple[str, ...] = PILOT_MODELS
    pilot_groups: tuple[str, ...] = PILOT_GROUPS
    pilot_epochs: int | None = None
    pilot_size: int | None = None
    pilot_max_train_per_group: int | None = None
    progress: bool = True
    verify: str = "fast"
    """How the dataset is checked against its checksums before the first run: "fast" (the index
    digest, every picture's size and SHA-256) or "full" (every picture decoded too);
    :func:`teeter.data.verify.require_verified`."""

    def train_config(
        self, out: Path, train: tuple[str, ...], test: tuple[str, ...], **over: Any
    ) -> TrainConfig:
        """The TrainConfig of one run: every setting the two configs share, then ``over``."""
        shared = {f.name for f in fields(TrainConfig)} & {f.name for f in fields(self)}
        base = {name: getattr(self, name) for name in shared}
        return TrainConfig(**{**base, "out": str(out), "train_groups": train, "test_groups": test, **over})
