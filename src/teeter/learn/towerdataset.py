"""A dataset folder as a map-style torch ``Dataset`` (:class:`TowerDataset`, ``teeter.TowerDataset``):
a picture and its label, fall mask, per-block labels or any index column."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import torch
from torch.utils.data import Dataset

from teeter.data.dataset import is_url, load_index
from teeter.data.shards import is_shard_source
from teeter.learn.foldercache import decode_image, fall_column, labels_fall, read_fall_mask, select_rows
from teeter.learn.trainconfig import TrainError

SPLITS = ("train", "test", None)


TARGETS = ("label", "fall_mask", "blocks")
"""What :class:`TowerDataset` gives as an item's target, besides any index column."""


class TowerDataset(Dataset):
    """A dataset folder as a map-style torch ``Dataset``, in torchvision's style: item i is
    ``(transform(image), target_transform(target))``, the image a float tensor 3 x size x size in
    [0, 1], decoded and resized exactly as training does (:func:`decode_image`).

    ``split`` is "train", "test" or None (both halves); ``groups`` some group names (None: all).
    ``target`` is one of :data:`TARGETS` or an index column ("scene_id", "group", "stable", ...):

    - ``label``: 1 if the tower falls, else 0 (the positive class everywhere in teeter);
    - ``fall_mask``: the stored fall mask as a uint8 tensor size x size, 1 on the pixels of the
      blocks that moved (docs/dataset.md#fall-masks; drawn from the block mask and ``moved``
      where the index has no stored fall mask), resized by nearest neighbour;
    - ``blocks``: the per-block fall labels, an int64 tensor of ``n_blocks``, 1 for each block
      in ``moved`` (the scene's block order, docs/dataset.md#per-block-ground-truth).

    ``transform`` is applied to the image tensor, ``target_transform`` to the target. ``rows``
    holds the selected index rows, row i for item i. A dataset made with ``--no-mask`` has no
    fall masks: asking it for ``fall_mask`` is a TrainError naming the flag.
    """

    def __init__(
        self,
        data: str | Path,
        split: str | None = "train",
        size: int | None = None,
        transform: Callable[[torch.Tensor], Any] | None = None,
        target: str = "label",
        groups: str | tuple[str, ...] | list[str] | None = None,
        target_transform: Callable[[Any], Any] | None = None,
    ) -> None:
        if split not in SPLITS:
            raise TrainError(f"`split` must be 'train', 'test' or None (both), got {split!r}")
        if size is not None and not 1 <= size <= 4096:
            raise TrainError(f"`size` must be 1 to 4096 px (or None: as stored), got {size}")
        if is_url(data) or is_shard_source(data):
            raise TrainError(
                f"{data} is tar shards or a URL; TowerDataset reads a local dataset folder "
                "(stream shards with teeter.learn.feeds.ShardStream)"
            )
        if isinstance(groups, str):
            groups = tuple(g for g in groups.split(",") if g)
        self.data, self.size, self.target = Path(data), size, target
        self.transform, self.target_transform = transform, target_transform
        self.rows = select_rows(load_index(data), tuple(groups) if groups else None, split)
        if target not in TARGETS and target not in self.rows.columns:
            raise TrainError(
                f"`target` must be one of {', '.join(TARGETS)} or an index column "
                f"({', '.join(self.rows.columns)}), got {target!r}"
            )
        self._mask_column = self._mask_source() if target == "fall_mask" and len(self.rows) else "fall_mask"

    def _mask_source(self) -> str:
        """Where fall masks are read from (:func:`fall_column`); TrainError for a dataset without
        masks."""
        column = fall_column(self.rows)
        if column == "mask" and ("mask" not in self.rows.columns or self.rows["mask"].isna().any()):
            raise TrainError(
                f"{self.data} has no fall masks (made with --no-mask), so `target` 'fall_mask' has none "
                "to give; add them: teeter render DIR --out DIR2 --mask"
            )
        return column

    def __len__(self) -> int:
        return len(self.rows)

    def __getitem__(self, i: int) -> tuple[Any, Any]:
        row = self.rows.iloc[i]
        x = decode_image(self.data / row["image"], self.size).float().div_(255)
        if self.transform is not None:
            x = self.transform(x)
        y = self._target(row)
        return x, y if self.target_transform is None else self.target_transform(y)

    def _target(self, row: pd.Series) -> Any:
        if self.target == "label":
            return int(not row["stable"])
        if self.target == "fall_mask":
            column = self._mask_column
            return torch.from_numpy(read_fall_mask(self.data / row[column], row["moved"], self.size, column))
        if self.target == "blocks":
            falls = torch.zeros(int(row["n_blocks"]), dtype=torch.int64)
            falls[[int(k) for k in row["moved"]]] = 1
            return falls
        y = row[self.target]
        return y.item() if isinstance(y, np.generic) else y

    def labels(self) -> torch.Tensor:
        """1 where the tower falls, else 0, for every item (int64), without decoding a picture."""
        return labels_fall(self.rows).long()
