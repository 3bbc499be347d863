"""What ``teeter reproduce`` can run: the paper's experiments at a quick or the paper's size
(:class:`Preset`, :func:`preset`), or the photo model retrained from scratch (:class:`PhotoPreset`)."""

from __future__ import annotations

from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

from teeter.data.dataset import GenerateConfig
from teeter.experiments.config import PILOT_MODELS, ExperimentConfig
from teeter.learn.trainconfig import DEFAULT_MODEL, TrainConfig, TrainError
from teeter.scene.samplers import DEFAULT_SAMPLER

PRESETS = ("quick", "paper", "photo")
"""What :func:`reproduce` can run: the paper's experiments at a quick or the paper's size
(:func:`preset`), or the photo model retrained and scored on real photos (:func:`reproduce_photo`)."""


QUICK_PER_GROUP = 80
QUICK_EPOCHS = 30
QUICK_INTRA_EPOCHS = 30
QUICK_PILOT_EPOCHS = 15


@dataclass(frozen=True)
class Preset:
    name: str
    per_group: int
    render_size: int
    model: str
    size: int
    epochs: int
    intra_epochs: int
    batch_size: int
    pilot_models: tuple[str, ...]
    pilot_epochs: int
    pilot_size: int
    pilot_max_train_per_group: int | None
    groups: tuple[str, ...] | None = None
    """Scene groups to generate (None: all 16)."""
    notes: str = ""
    sampler: str = DEFAULT_SAMPLER
    """Tower sampler of the generated data (teeter.scene.samplers.SAMPLERS): the paper's by default."""
    balanced: bool | None = None
    """None: the sampler's own default (natural rates for paper, 50/50 for calibrated)."""

    def experiment_settings(self) -> dict[str, Any]:
        """The preset's values of the :class:`ExperimentConfig` settings it fixes (same names)."""
        names = {f.name for f in fields(ExperimentConfig)}
        return {f.name: getattr(self, f.name) for f in fields(self) if f.name in names}


def preset(name: str, gpu: bool) -> Preset:
    """The quick (16 x 80 scenes; about 11 minutes on 2 CPU cores, docs/results.md) or paper-scale
    (16 x 1000 scenes) settings."""
    if name == "quick":
        return Preset(
            "quick",
            per_group=QUICK_PER_GROUP,
            render_size=64,
            model=DEFAULT_MODEL,
            size=64,
            epochs=QUICK_EPOCHS,
            intra_epochs=QUICK_INTRA_EPOCHS,
            batch_size=32,
            pilot_models=("lenet", DEFAULT_MODEL, "resnet18"),
            pilot_epochs=QUICK_PILOT_EPOCHS,
            pilot_size=64,
            pilot_max_train_per_group=None,
            notes="16 x 80 scenes at 64 px: data, 22 trainings and the report",
        )
    if name == "paper":
        if gpu:
            return Preset(
                "paper",
                per_group=1000,
                render_size=224,
                model="vgg16",
                size=224,
                epochs=30,
                intra_epochs=40,
                batch_size=64,
                pilot_models=PILOT_MODELS,
                pilot_epochs=15,
                pilot_size=224,
                pilot_max_train_per_group=None,
                notes="the paper's VGG-16 at 224 px on a GPU",
            )
        return Preset(
            "paper",
            per_group=1000,
            render_size=128,
            model=DEFAULT_MODEL,
            size=64,
            epochs=30,
            intra_epochs=40,
            batch_size=64,
            pilot_models=("lenet", DEFAULT_MODEL, "resnet18", "alexnet", "vgg16"),
            pilot_epochs=8,
            pilot_size=64,
            pilot_max_train_per_group=200,
            notes="paper-size data, the CPU default model",
        )
    raise TrainError(f"unknown preset {name!r}; choose {', '.join(PRESETS[:-1])} or {PRESETS[-1]}")


SHARED_PHOTOS = "../shared/real/lerer-photos"
"""The shared photo folder, relative to the project's root (its README: never copy it in)."""


@dataclass(frozen=True)
class PhotoPreset:
    """How one member of the shipped ``photo`` ensemble (the seed-0 one) is made (docs/real.md):
    randomized cube renders, a towernet from scratch with the recipe chosen on a rendered validation
    split, then the photos."""

    name: str = "photo"
    per_group: int = 700
    render_size: int = 96
    nudges: int = 0
    seed: int = 0
    model: str = DEFAULT_MODEL
    size: int = 64
    epochs: int = 20
    lr: float | None = None
    """None: the model's default."""
    mirror: str = "flip"
    """The shipped model's augmentation (randomized cube pictures cannot be re-rendered mirrored)."""
    notes: str = "3 x 700 randomized cube towers at 96 px, towernet from scratch at 64 px"

    def generate_config(self) -> GenerateConfig:
        from teeter.scene.tower import CUBE_GROUPS

        return GenerateConfig(
            groups=tuple(g.name for g in CUBE_GROUPS),
            per_group=self.per_group,
            size=self.render_size,
            nudges=self.nudges,
            seed=self.seed,
            split="legacy",
        )

    def train_config(self, data: str | Path, out: str | Path, device: str = "auto") -> TrainConfig:
        return TrainConfig(
            data=str(data),
            out=str(out),
            model=self.model,
            size=self.size,
            epochs=self.epochs,
            lr=self.lr,
            seed=self.seed,
            device=device,
            mirror=self.mirror,
        )

    def commands(self, data: str = "DATA", run: str = "RUN") -> list[str]:
        """The commands that make the data and retrain the checkpoint from scratch."""
        train = (
            f"teeter train --data {data} --out {run} --epochs {self.epochs} --size {self.size} "
            f"--mirror {self.mirror}"
        )
        if self.lr is not None:
            train += f" --lr {self.lr:g}"
        return [
            f"teeter generate --out {data} --groups cubes --per-group {self.per_group} "
            f"--size {self.render_size} --nudges {self.nudges} --seed {self.seed} --allow-reserved-seed "
            "--split legacy",
            train,
        ]
