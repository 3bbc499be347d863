"""How the geometry learner of the ceiling ladder is trained, without torch, so that the command
line reads its defaults (and ``--help`` prints them) without loading torch; :mod:`teeter.learn.geometry_net`
trains by it."""

from __future__ import annotations

import math
from dataclasses import dataclass

from teeter.learn.trainconfig import TrainError


@dataclass(frozen=True)
class GeometryConfig:
    """How the geometry learner is trained (docs/learning.md#the-geometry-learner)."""

    epochs: int = 60
    batch_size: int = 64
    lr: float = 2e-3
    weight_decay: float = 1e-4
    width: int = 64
    """Features per block inside the network."""
    val_fraction: float = 0.2
    """Share of the training split held out to choose the epoch (stratified by group and label)."""
    augment: bool = True
    """Random quarter turns about the vertical and mirror images of each batch."""
    seed: int = 0

    def check(self) -> GeometryConfig:
        """The config itself, or TrainError naming the first bad setting."""
        for name in ("epochs", "batch_size", "width"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise TrainError(f"geometry learner: `{name}` must be a whole number >= 1, got {v!r}")
        for name in ("lr", "weight_decay"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v >= 0):
                raise TrainError(f"geometry learner: `{name}` must be a number >= 0, got {v!r}")
        if not 0 < self.val_fraction < 1:
            raise TrainError(f"geometry learner: `val_fraction` must be in (0, 1), got {self.val_fraction!r}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int):
            raise TrainError(f"geometry learner: `seed` must be a whole number, got {self.seed!r}")
        return self
