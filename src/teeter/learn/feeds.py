"""Where training and evaluation get their pictures: a dataset folder (decoded once, cached) or tar
shards (streamed), behind one interface, :func:`open_source`.

A source gives the training loop a :class:`Feed` (batches per epoch, the validation images, the
batch-norm calibration images, what was used) and gives evaluation the labelled scenes of one
split. Pictures are prepared the same way from both (:mod:`teeter.rendering.pictures`): uint8 3 x size x size.
From a folder they are cached per (size, group, split) under DATA/cache/; from shards they are
streamed every epoch (:class:`ShardStream`), each process reading its own shards.
"""

from __future__ import annotations

import hashlib
import heapq
import math
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import pandas as pd
import torch
from torch.utils.data import DataLoader

from teeter.base.errors import TeeterError as TeeterError
from teeter.base.files import atomic_torch_save as atomic_torch_save
from teeter.data.dataset import is_url, load_index
from teeter.data.shards import group_counts, is_shard_source, shard_paths
from teeter.data.shards import iter_shard as iter_shard
from teeter.data.verify import VerifyError as VerifyError
from teeter.learn.devices import Dist as Dist
from teeter.learn.foldercache import cap_per_group as cap_per_group
from teeter.learn.foldercache import carve_validation as carve_validation
from teeter.learn.foldercache import check_fraction as check_fraction
from teeter.learn.foldercache import decode_image as decode_image
from teeter.learn.foldercache import labels_fall as labels_fall
from teeter.learn.foldercache import load_fall_masks as load_fall_masks
from teeter.learn.foldercache import load_images as load_images
from teeter.learn.foldercache import read_block_mask as read_block_mask
from teeter.learn.foldercache import read_fall_mask as read_fall_mask
from teeter.learn.foldercache import read_picture as read_picture
from teeter.learn.foldercache import select_rows as select_rows
from teeter.learn.mirrored import load_mirrored as load_mirrored
from teeter.learn.shardstream import ShardStream as ShardStream
from teeter.learn.shardstream import in_validation as in_validation
from teeter.learn.towerdataset import SPLITS as SPLITS
from teeter.learn.towerdataset import TARGETS as TARGETS
from teeter.learn.towerdataset import TowerDataset as TowerDataset
from teeter.learn.trainconfig import TrainError as TrainError
from teeter.rendering.pictures import TooLarge as TooLarge
from teeter.rendering.pictures import decode as decode
from teeter.scene.tower import scene_digest

if TYPE_CHECKING:
    from teeter.learn.trainconfig import TrainConfig

CALIBRATION = 2048
"""Training images per process that set the batch-norm statistics when training from shards."""


EVAL_BATCH = 256
"""Scenes per batch streamed from shards for evaluation."""


@dataclass
class Feed:
    """What the loop needs from a data source: batches per epoch, and what is held in memory."""

    batches: Callable[[int], Iterator[tuple[torch.Tensor, ...]]]
    """epoch -> iterator of (uint8 images, fall labels) on the device, and, when the run's
    ``target`` is ``mask`` or ``both``, the fall masks (uint8 N x size x size) as a third."""
    steps: int
    calibration: torch.Tensor
    x_val: torch.Tensor
    y_val: torch.Tensor
    counts: dict[str, int]
    splits: dict[str, Any]
    shared: bool
    """Each process validates its own part and the sums are added (shards); else rank 0 alone."""
    split_seed: Any
    """How the validation scenes were chosen, for the run's record."""


Scenes = Iterator[tuple[torch.Tensor, pd.DataFrame]]
"""Batches of (uint8 images, their rows: scene_id, group, stable)."""


class FolderSource:
    """A dataset folder (index.parquet and pictures): decoded once into memory, cached on disk."""

    kind = "folder"

    def __init__(self, data: str | Path) -> None:
        self.data = data

    def check(self, verify: str) -> None:
        """Before any work: a local folder matching its checksums
        (:func:`~teeter.data.verify.require_verified`,
        ``verify`` "fast" or "full")."""
        from teeter.data.verify import require_verified

        self._local()
        require_verified(self.data, full=verify)

    def _local(self) -> None:
        if is_url(self.data):
            raise TrainError(
                f"{self.data} has no shards.json; to train from a URL, pack shards first: "
                f"teeter shards {self.data} --out SHARDS"
            )

    def feed(self, cfg: TrainConfig, dist: Dist, device: torch.device, progress: bool) -> Feed:
        """The training half of ``cfg.train_groups``, carved into fit and validation by the seed."""
        from torch.utils.data import DistributedSampler

        self._local()
        index = load_index(self.data)
        train_rows = cap_per_group(select_rows(index, cfg.train_groups, "train"), cfg.max_train_per_group)
        if train_rows.empty:
            raise TrainError(f"no training scenes in {self.data} for groups {cfg.train_groups}")
        assert (train_rows["split"] == "train").all()
        fit_rows, val_rows = carve_validation(train_rows, cfg.val_fraction, cfg.seed)
        x_fit = load_images(self.data, fit_rows, cfg.size, progress=progress and dist.main).to(device)
        y_fit = labels_fall(fit_rows).to(device)
        m_fit = None
        if cfg.target != "label":
            m_fit = load_fall_masks(self.data, fit_rows, cfg.size, progress=progress and dist.main).to(device)
        calibration = x_fit
        if cfg.mirror == "render":  # each picture's rendered twin beside it: channels 3-5, mask 1
            twins, twin_falls = load_mirrored(self.data, fit_rows, cfg.size, progress=progress and dist.main)
            x_fit = torch.cat([x_fit, twins.to(device)], 1)
            if m_fit is not None:
                m_fit = torch.stack([m_fit, twin_falls.to(device)], 1)
        sampler = DistributedSampler(
            range(len(fit_rows)), num_replicas=dist.world, rank=dist.rank, seed=cfg.seed
        )
        steps = max(1, math.ceil(len(sampler) / cfg.batch_size))

        def batches(epoch: int) -> Iterator[tuple[torch.Tensor, ...]]:
            sampler.set_epoch(epoch)
            order = torch.as_tensor(list(iter(sampler)))
            for s in range(steps):
                idx = order[s * cfg.batch_size : (s + 1) * cfg.batch_size].to(device)
                if len(idx):
                    yield (x_fit[idx], y_fit[idx]) if m_fit is None else (x_fit[idx], y_fit[idx], m_fit[idx])

        return Feed(
            batches,
            steps,
            calibration,
            load_images(self.data, val_rows, cfg.size).to(device),
            labels_fall(val_rows),
            {"fit": len(fit_rows), "validation": len(val_rows), "train_half": len(train_rows)},
            {
                "fit": list(fit_rows["scene_id"]),
                "validation": list(val_rows["scene_id"]),
                "digests": sorted(scene_digest(sc) for sc in train_rows["scene"]),
            },
            shared=False,
            split_seed=[cfg.seed, 4241],
        )

    def scenes(self, groups: tuple[str, ...] | None, split: str, size: int) -> Scenes:
        """One split of ``groups``, all in one batch (decoded through the cache)."""
        rows = select_rows(load_index(self.data), groups, split)
        if len(rows):
            yield load_images(self.data, rows, size), rows[["scene_id", "group", "stable"]]


class ShardSource:
    """Tar shards (a folder or URL with shards.json): streamed each epoch, a share per process."""

    kind = "shards"

    def __init__(self, data: str | Path) -> None:
        self.data = str(data)

    def check(self, verify: str) -> None:
        """Each shard is checked as it streams (a readable tar, every picture matching the digest
        its scene's json carries and decoding), and named when it is not."""

    def feed(self, cfg: TrainConfig, dist: Dist, device: torch.device, progress: bool) -> Feed:
        """This process's shards of the training half: validation scenes (by :func:`in_validation`)
        and a calibration sample held in memory, the fit scenes streamed in ``steps`` batches."""
        if cfg.mirror == "render":
            raise TrainError("`mirror` 'render' needs a dataset folder; for shards choose 'flip' or 'off'")
        if cfg.max_train_per_group:
            raise TrainError("`max_train_per_group` needs a dataset folder; shards are used whole")
        if cfg.target != "label":
            raise TrainError(f"`target` {cfg.target} needs a dataset folder; shards train on the label only")
        check_fraction(cfg.val_fraction)
        paths = shard_paths(self.data)
        if len(paths) < dist.world:
            raise TrainError(
                f"{self.data} has {len(paths)} shard(s) for {dist.world} processes; write at least one "
                "shard per process (teeter shards --per-shard N)"
            )
        _check_shard_groups(self.data, cfg.train_groups)
        mine = paths[dist.rank :: dist.world]
        kw: dict[str, Any] = dict(size=cfg.size, split="train", groups=cfg.train_groups)
        kw.update(val_fraction=cfg.val_fraction, seed=cfg.seed)
        x_val, y_val, calibration, n_fit = _hold_out(ShardStream(mine, **kw), cfg)
        n_all, n_val, steps = self._agree_counts(n_fit, len(x_val), cfg, dist, device)
        stream = ShardStream(mine, part="fit", shuffle=True, buffer=cfg.shuffle_buffer, **kw)
        rule = "validation: the first 8 bytes of sha256(f'{seed}/{scene_id}'), big-endian, < fraction * 2**64"
        return Feed(
            _fixed_steps(stream, steps, cfg.batch_size, cfg.loader_workers, device),
            steps,
            calibration.to(device),
            x_val.to(device),
            y_val,
            {"fit": n_all - n_val, "validation": n_val, "train_half": n_all},
            {"rule": rule, "seed": cfg.seed, "fraction": cfg.val_fraction, "shards": len(paths)},
            shared=True,
            split_seed="hash rule, see splits.json",
        )

    def _agree_counts(
        self, n_fit: int, n_val: int, cfg: TrainConfig, dist: Dist, device: torch.device
    ) -> tuple[int, int, int]:
        """(training-half scenes, validation scenes, steps per epoch) over all processes: the
        process with the most fit scenes sets everyone's steps."""
        # [train half, validation, most batches of a process, -(fewest fit scenes of a process)]
        local = [n_fit + n_val, n_val, math.ceil(n_fit / cfg.batch_size), -n_fit]
        totals = torch.tensor(local, dtype=torch.float64)
        if dist.world > 1:
            import torch.distributed as tdist

            totals = totals.to(device)
            sums, most = totals[:2].clone(), totals[2:].clone()
            tdist.all_reduce(sums)
            tdist.all_reduce(most, op=tdist.ReduceOp.MAX)
            totals = torch.cat([sums, most])
        n_all, n_val, steps, minus_fewest = (int(v) for v in totals.tolist())
        if n_all == 0:
            raise TrainError(f"no training scenes in {self.data} for groups {cfg.train_groups}")
        if minus_fewest == 0:
            raise TrainError(
                f"a process has no training scenes in its shards of {self.data} (after `train_groups` "
                "and `val_fraction`); write more, smaller shards (teeter shards --per-shard N) or use "
                "fewer processes"
            )
        return n_all, n_val, steps

    def scenes(self, groups: tuple[str, ...] | None, split: str, size: int) -> Scenes:
        """One split of ``groups``, streamed in batches of :data:`EVAL_BATCH`."""
        _check_shard_groups(self.data, groups)
        stream = ShardStream(shard_paths(self.data), size=size, split=split, groups=groups, ids=True)
        for x, falls, ids, group in DataLoader(stream, batch_size=EVAL_BATCH):
            stable = (falls == 0).tolist()
            yield x, pd.DataFrame({"scene_id": list(ids), "group": list(group), "stable": stable})


def _hold_out(reader: ShardStream, cfg: TrainConfig) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, int]:
    """One pass over a process's shards: (validation images, their fall labels, a seeded sample of
    the fit images for the batch-norm statistics, the number of fit scenes)."""
    held_val: list[tuple[Any, ...]] = []
    sample: list[tuple[int, str, tuple[Any, ...]]] = []
    n_fit = 0
    for png, record, shard in reader._scenes(reader.paths):
        sid = record["scene_id"]
        if in_validation(sid, cfg.seed, cfg.val_fraction):
            held_val.append(reader.item(png, record, shard))
            continue
        n_fit += 1
        rank = -int.from_bytes(hashlib.sha256(f"bn/{cfg.seed}/{sid}".encode()).digest()[:8], "big")
        if len(sample) < CALIBRATION:
            heapq.heappush(sample, (rank, sid, reader.item(png, record, shard)))
        elif rank > sample[0][0]:
            heapq.heapreplace(sample, (rank, sid, reader.item(png, record, shard)))
    x_val, y_val = _stack(held_val, cfg.size)
    calibration, _ = _stack([item for *_, item in sorted(sample, reverse=True)], cfg.size)
    return x_val, y_val, calibration, n_fit


def _fixed_steps(
    stream: ShardStream, steps: int, batch_size: int, workers: int, device: torch.device
) -> Callable[[int], Iterator[tuple[torch.Tensor, torch.Tensor]]]:
    """epoch -> ``steps`` batches on every process: one with fewer scenes starts its epoch over,
    as DistributedSampler pads, so that all take the same optimizer steps.

    Scenes, not batches, come from the loader's workers: batched here, a pass over this process's
    shards is exactly ceil(n_fit / batch) batches whatever the number of workers.
    """
    loader = DataLoader(stream, batch_size=None, num_workers=workers)

    def batch(items: list[tuple[torch.Tensor, int]]) -> tuple[torch.Tensor, torch.Tensor]:
        x = torch.stack([it[0] for it in items]).to(device)
        return x, torch.tensor([float(it[1]) for it in items], device=device)

    def batches(epoch: int) -> Iterator[tuple[torch.Tensor, torch.Tensor]]:
        try:
            yield from epoch_batches(epoch)
        except TrainError as e:  # from a worker: its message holds the worker's traceback
            last = str(e).strip().splitlines()[-1]
            raise TrainError(last.split("TrainError: ", 1)[-1]) from None

    def epoch_batches(epoch: int) -> Iterator[tuple[torch.Tensor, torch.Tensor]]:
        stream.set_epoch(epoch)
        made = 0
        while True:
            held: list[tuple[torch.Tensor, int]] = []
            for item in loader:
                held.append(item)
                if len(held) == batch_size:
                    yield batch(held)
                    held, made = [], made + 1
                    if made == steps:
                        return
            if held:
                yield batch(held)
                made += 1
                if made == steps:
                    return

    return batches


def _check_shard_groups(source: str, groups: tuple[str, ...] | None) -> None:
    have = group_counts(source)
    missing = [g for g in groups or () if have and g not in have]
    if missing:
        raise TrainError(f"group(s) {', '.join(missing)} not in these shards; they have {', '.join(have)}")


def _stack(items: list[tuple[Any, ...]], size: int) -> tuple[torch.Tensor, torch.Tensor]:
    """(uint8 images, fall labels) of streamed items."""
    if not items:
        return torch.zeros((0, 3, size, size), dtype=torch.uint8), torch.zeros(0)
    return torch.stack([it[0] for it in items]), torch.tensor([float(it[1]) for it in items])


def open_source(data: str | Path) -> FolderSource | ShardSource:
    """The source behind ``data``: tar shards where it holds shards.json, else a dataset folder."""
    return ShardSource(data) if is_shard_source(data) else FolderSource(data)
