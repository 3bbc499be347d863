"""How the block reader is trained, without torch: the command line reads its defaults (and
``--help`` prints them) from :class:`ReaderConfig` without loading torch; :mod:`teeter.learn.reader`
trains by it."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

from teeter.learn.trainconfig import MODEL_NAMES, TrainError

READER = "reader"
"""The model name ``teeter train --model`` takes for the block reader."""
TRAIN_MODELS = (*MODEL_NAMES, READER)
"""What ``teeter train --model`` takes: the end-to-end networks and the block reader."""
MAX_SLOTS = 16
"""The most blocks a reader can read from one picture (the paper's towers have up to 14)."""


@dataclass(frozen=True)
class ReaderConfig:
    """A block-reader run (docs/learning.md#the-block-reader): the dataset, the run folder and the
    recipe. Every field but ``out``, ``threads`` and ``epochs`` is part of the run's identity, so a
    run resumed with other settings is refused."""

    data: str
    out: str
    train_groups: tuple[str, ...] | None = None
    """Groups trained on (None: every group of the dataset)."""
    size: int = 64
    """Input size in px; pictures are resized to it."""
    epochs: int = 30
    batch_size: int = 64
    lr: float = 2e-3
    weight_decay: float = 1e-4
    width: int = 16
    """Channels of the stem; the four stride-2 stages have 2, 4, 8 and 8 times as many, the pyramid 2."""
    slots: int = 14
    """How many blocks the reader can name in one picture (at least the most in any training tower)."""
    val_fraction: float = 0.1
    """Share of the training split held out to choose the epoch (stratified by group and label)."""
    mirror: bool = True
    """Mirror half of each batch left-right (the reading mirrored with it: u -> -u)."""
    samples: int = 16
    """Perceptual samples per tower when a reading is judged (the noisy observer's K)."""
    seed: int = 0
    threads: int | None = None

    def check(self) -> ReaderConfig:
        """The config itself, or TrainError naming the first bad setting and what is valid."""
        for name in ("epochs", "batch_size", "width", "slots", "samples"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise TrainError(f"block reader: `{name}` must be a whole number >= 1, got {v!r}")
        if self.slots > MAX_SLOTS:
            raise TrainError(f"block reader: `slots` must be at most {MAX_SLOTS}, got {self.slots}")
        if isinstance(self.size, bool) or not isinstance(self.size, int) or not 32 <= self.size <= 512:
            raise TrainError(
                f"block reader: `size` must be a whole number of pixels, 32 to 512; got {self.size!r}"
            )
        if self.size % 16:
            raise TrainError(
                f"block reader: `size` must be a multiple of 16 (four stride-2 stages), got {self.size}"
            )
        for name in ("lr", "weight_decay"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v >= 0):
                raise TrainError(f"block reader: `{name}` must be a number >= 0, got {v!r}")
        if not 0 < self.val_fraction < 1:
            raise TrainError(f"block reader: `val_fraction` must be in (0, 1), got {self.val_fraction!r}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int):
            raise TrainError(f"block reader: `seed` must be a whole number, got {self.seed!r}")
        return self

    def identity(self) -> dict[str, Any]:
        """What makes this run this run (JSON values): everything but where it is written, what
        runs it and how long it goes on."""
        out = asdict(self)
        for k in ("out", "threads", "epochs"):
            out.pop(k)
        out["train_groups"] = list(self.train_groups) if self.train_groups else None
        return out
