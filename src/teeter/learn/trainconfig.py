"""What a training run is, without torch: :class:`TrainConfig` and the names its fields take
(the models, the targets, the mirror modes).

The command line reads its choices and defaults here, so that parsing and ``--help`` never import
torch; :mod:`~teeter.learn.models`, :mod:`~teeter.learn.feeds` and :mod:`~teeter.learn.training` re-export
every name.
"""

from __future__ import annotations

import json
import math
from dataclasses import MISSING, asdict, dataclass, fields, replace
from typing import Any

from teeter.base.errors import TeeterError

DEFAULT_MODEL = "towernet"
DEFAULT_SIZE = {"towernet": 64, "towernet-s": 64, "towernet-l": 64, "lenet": 64}
"""Default input size per model; others use 224 (the paper's VGG input), see :func:`default_size`."""


class ModelError(TeeterError, ValueError):
    """An unknown model or weights that cannot be had."""


@dataclass(frozen=True)
class ModelSpec:
    name: str
    family: str
    """'compact' (ours), 'lenet', or 'torchvision'."""
    description: str
    torchvision_name: str | None = None


SPECS: dict[str, ModelSpec] = {
    "towernet": ModelSpec(
        "towernet", "compact", "stride-2 stem + 5 conv-BN-ReLU (16-32-64-64-64), avg+max pool"
    ),
    "towernet-s": ModelSpec("towernet-s", "compact", "towernet at half width (8-16-32-32-32)"),
    "towernet-l": ModelSpec("towernet-l", "compact", "towernet at double width (32-64-128-128-128)"),
    "lenet": ModelSpec("lenet", "lenet", "LeNet-5 style: 2 conv + 3 dense (the paper's from-scratch model)"),
    "alexnet": ModelSpec("alexnet", "torchvision", "torchvision AlexNet", "alexnet"),
    "vgg16": ModelSpec("vgg16", "torchvision", "torchvision VGG-16 (the paper's model)", "vgg16"),
    "resnet18": ModelSpec("resnet18", "torchvision", "torchvision ResNet-18", "resnet18"),
    "mobilenet_v3_small": ModelSpec(
        "mobilenet_v3_small", "torchvision", "torchvision MobileNet-V3 small", "mobilenet_v3_small"
    ),
}
MODEL_NAMES = tuple(SPECS)


def default_size(model: str) -> int:
    """The input size a model trains at unless told otherwise."""
    return DEFAULT_SIZE.get(model, 224)


TARGETS = ("label", "mask", "both")
"""What a model is trained to answer: the fall label, the fall mask, or both (docs/learning.md)."""


def check_target(name: str, target: str) -> None:
    """ModelError unless ``target`` is one of :data:`TARGETS` that model ``name`` can answer."""
    if target not in TARGETS:
        raise ModelError(f"unknown `target` {target!r}; choose one of: {', '.join(TARGETS)}")
    if target != "label" and not name.startswith("towernet"):
        raise ModelError(
            f"`target` {target} needs a fall-mask decoder, which only towernet, towernet-s and "
            f"towernet-l have (got `model` {name})"
        )


class TrainError(TeeterError, ValueError):
    """Bad training arguments, data that cannot be trained on, or a run folder that cannot be used."""


MIRRORS = ("off", "flip", "render")
"""The mirror augmentations (:attr:`TrainConfig.mirror`)."""
NOT_IDENTITY = ("out", "device", "threads", "test_groups", "epochs")
"""Settings that do not make a run another run: where it is written, what runs it, what it is
tested on, and how long it goes on (epochs may grow on resume; see
:func:`teeter.learn.training.refuse_other_run`)."""


def default_lr(model: str, pretrained: bool | str) -> float:
    """Learning rates that train each family reliably with AdamW (measured on the quick data)."""
    if model in ("alexnet", "vgg16"):
        return 1e-4 if pretrained else 2e-4
    if SPECS[model].family == "torchvision":
        return 3e-4 if pretrained else 1e-3
    return 3e-3


@dataclass
class TrainConfig:
    """Everything that decides a training run."""

    data: str
    """A dataset folder (index.parquet and PNGs) or tar shards (a folder with shards.json, or a URL)."""
    out: str
    train_groups: tuple[str, ...] | None = None
    """Groups whose training halves are used (None: every group in the dataset)."""
    test_groups: tuple[str, ...] | None = None
    """Groups whose test halves :func:`teeter.learn.training.evaluate` scores after training (None: the
    training groups)."""
    model: str = DEFAULT_MODEL
    pretrained: bool | str = False
    epochs: int = 20
    size: int | None = None
    batch_size: int = 64
    lr: float | None = None
    weight_decay: float = 1e-4
    val_fraction: float = 0.1
    max_train_per_group: int | None = None
    mirror: str = "off"
    """Left-right mirror augmentation of a random half of each batch (:data:`MIRRORS`): ``off``;
    ``flip``, the picture flipped, which is the picture of the mirrored tower lit from the mirrored
    side (the key light moves from the left to the right); ``render``, the renderer's own picture
    of the mirrored tower under the dataset's light and camera (dataset folders of pictures drawn
    without a look; rendered once and cached). docs/learning.md#training says which helped."""
    seed: int = 0
    device: str = "auto"
    amp: bool | None = None
    threads: int | None = None
    """CPU threads for torch (None: 1; see docs/learning.md for why one thread is the default)."""
    loader_workers: int = 0
    """DataLoader worker processes that decode shard images (shards only; 0: in the training process)."""
    shuffle_buffer: int = 2000
    """Scenes held to shuffle a shard stream (shards only)."""
    target: str = "label"
    """What the model learns to answer: ``label`` (falls or not), ``mask`` (which pixels fall) or
    ``both`` (docs/learning.md#fall-masks-which-blocks-fall)."""
    mask_weight: float = 0.5
    """Weight of the fall-mask loss (pixel BCE + soft Dice) beside the label's BCE (``both``); 0.5
    was chosen over 0.25 and 1 by validation accuracy at the paper's data size (docs/results.md)."""

    def resolved(self) -> TrainConfig:
        """The config with every default filled in (what is recorded)."""
        if self.model not in SPECS:
            raise ModelError(f"unknown model {self.model!r}; choose one of: {', '.join(SPECS)}")
        check_target(self.model, self.target)
        if not (math.isfinite(self.mask_weight) and self.mask_weight > 0):
            raise TrainError(f"`mask_weight` must be a positive number, got {self.mask_weight}")
        mirror = {True: "flip", False: "off"}.get(self.mirror, self.mirror)  # records before 2026-12-21
        if mirror not in MIRRORS:
            raise TrainError(f"unknown `mirror` {self.mirror!r}; choose one of: {', '.join(MIRRORS)}")
        return replace(
            self,
            mirror=mirror,
            size=self.size or default_size(self.model),
            lr=self.lr if self.lr is not None else default_lr(self.model, self.pretrained),
            train_groups=tuple(self.train_groups) if self.train_groups else None,
            test_groups=tuple(self.test_groups) if self.test_groups else None,
        )

    def identity(self) -> dict[str, Any]:
        """The resolved settings, as JSON values, that a run continued in the same folder must share
        (all but :data:`NOT_IDENTITY`); the one rule of ``train --resume`` and ``experiment``."""
        record = json.loads(json.dumps(asdict(self.resolved())))
        return {k: v for k, v in record.items() if k not in NOT_IDENTITY}

    @classmethod
    def from_record(cls, record: dict[str, Any]) -> TrainConfig:
        """The config a run folder recorded, with the defaults of settings added since it was written
        (so that older runs still resume and are still reused); unknown keys are dropped."""
        names = {f.name for f in fields(cls)}
        return cls(**{k: v for k, v in recorded_config(record).items() if k in names})


def recorded_config(record: dict[str, Any]) -> dict[str, Any]:
    """A config as recorded in a run folder, with the defaults of settings added since it was
    written, so that older runs still resume and are still reused."""
    defaults = {f.name: f.default for f in fields(TrainConfig) if f.default is not MISSING}
    return {**json.loads(json.dumps(defaults)), **record}
