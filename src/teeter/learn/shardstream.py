"""Tar shards streamed as scenes (:class:`ShardStream`): each process and each DataLoader worker
reads its own shards, shuffled per epoch, and a hash of (seed, scene id) holds out the validation
scenes (:func:`in_validation`) without a pass over the data."""

from __future__ import annotations

import hashlib
import io
import tarfile
from collections.abc import Iterator
from itertools import islice
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils.data import IterableDataset, get_worker_info

from teeter.base.errors import TeeterError
from teeter.data.dataset import is_url
from teeter.data.shards import is_shard_source, iter_shard, shard_paths
from teeter.data.verify import VerifyError
from teeter.learn.trainconfig import TrainError
from teeter.rendering.pictures import decode


def in_validation(scene_id: str, seed: int, fraction: float) -> bool:
    """Whether a training-half scene is held out for validation when training from shards.

    A hash of (seed, scene id), so every process decides alone, without a pass over the data,
    and the same seed holds out the same scenes; about ``fraction`` of each group, not exactly.
    """
    h = hashlib.sha256(f"{seed}/{scene_id}".encode()).digest()
    return int.from_bytes(h[:8], "big") < fraction * 2**64


class ShardStream(IterableDataset):
    """Scenes of some tar shards, streamed: (uint8 image 3 x size x size, 1 if the tower falls
    else 0), with ``ids=True`` also the scene id and group.

    ``paths`` is a shard folder (with shards.json), one .tar file, or a list of .tar files.

    ``split``, ``groups`` and ``part`` ("fit" or "val", by :func:`in_validation`) filter the
    scenes. With ``shuffle`` each epoch (:meth:`set_epoch`) reads the shards in an order drawn
    from (seed, epoch), ``interleave`` of them at a time, through a shuffle buffer of ``buffer``
    scenes; DataLoader workers split the shards among themselves. Images are prepared exactly
    as for a dataset folder.
    """

    def __init__(
        self,
        paths: str | Path | list[str],
        *,
        size: int | None = None,
        split: str | None = None,
        groups: tuple[str, ...] | None = None,
        part: str | None = None,
        val_fraction: float = 0.0,
        seed: int = 0,
        shuffle: bool = False,
        buffer: int = 2000,
        interleave: int = 16,
        ids: bool = False,
    ) -> None:
        self.paths, self.size, self.split, self.groups = _shard_list(paths), size, split, groups
        self.part, self.val_fraction, self.seed = part, val_fraction, seed
        self.shuffle, self.buffer, self.ids, self.epoch = shuffle, buffer, ids, 0
        self.interleave = max(1, interleave)

    def set_epoch(self, epoch: int) -> None:
        self.epoch = epoch

    def _keep(self, record: dict[str, Any]) -> bool:
        if self.split and record["split"] != self.split:
            return False
        if self.groups and record["group"] not in self.groups:
            return False
        if self.part:
            return in_validation(record["scene_id"], self.seed, self.val_fraction) == (self.part == "val")
        return True

    def item(self, png: bytes, record: dict[str, Any], shard: str = "") -> tuple[Any, ...]:
        """One scene as this stream yields it; TrainError naming the shard and member when its
        picture does not decode."""
        try:
            x = torch.from_numpy(decode(io.BytesIO(png), self.size)[0].copy())
        except (OSError, SyntaxError, ValueError) as e:
            where = f"shard {shard}, member" if shard else "shard member"
            raise TrainError(
                f"{where} {record['scene_id']}.png does not decode as a picture ({_reason(e)}); "
                "make the shards again from a verified dataset: teeter shards DIR --out SHARDS"
            ) from None
        falls = int(not record["stable"])
        return (x, falls, record["scene_id"], record["group"]) if self.ids else (x, falls)

    def records(self, paths: list[str] | None = None) -> Iterator[tuple[bytes, dict[str, Any]]]:
        """(PNG bytes, record) of the scenes this stream keeps, in stored order, undecoded."""
        for png, record, _ in self._scenes(self.paths if paths is None else paths):
            yield png, record

    def _scenes(self, paths: list[str]) -> Iterator[tuple[bytes, dict[str, Any], str]]:
        """(PNG bytes, record, shard path) of the kept scenes; TrainError naming the shard when
        it is not a readable tar of teeter scenes (truncated, say)."""
        for path in paths:
            try:
                for png, record in iter_shard(path, decode=False):
                    if self._keep(record):
                        yield png, record, path
            except (tarfile.TarError, EOFError, OSError, ValueError, KeyError, TeeterError) as e:
                if isinstance(e, FileNotFoundError | TrainError):
                    raise
                if isinstance(e, VerifyError):  # names the shard and member already
                    raise TrainError(str(e)) from None
                raise TrainError(
                    f"shard {path} cannot be read ({_reason(e)}); make the shards again: "
                    "teeter shards DIR --out SHARDS"
                ) from None

    def _interleaved(self, paths: list[str]) -> Iterator[tuple[bytes, dict[str, Any], str]]:
        """The kept scenes of ``paths``, read from ``interleave`` shards at once, one scene from
        each in turn, so that a batch mixes shards (with the shuffle buffer after it) even where
        each shard holds one group."""
        queue = iter(paths)
        open_ = [self._scenes([p]) for p in islice(queue, self.interleave)]
        while open_:
            for reader in list(open_):
                got = next(reader, None)
                if got is None:
                    open_.remove(reader)
                    following = next(queue, None)
                    if following is not None:
                        open_.append(self._scenes([following]))
                    continue
                yield got

    def __iter__(self) -> Iterator[tuple[Any, ...]]:
        rng = np.random.default_rng([self.seed, self.epoch, 6131])
        paths = [self.paths[i] for i in rng.permutation(len(self.paths))] if self.shuffle else self.paths
        info = get_worker_info()
        if info is not None:
            paths = paths[info.id :: info.num_workers]
        if not self.shuffle:
            yield from (self.item(*scene) for scene in self._scenes(paths))
            return
        items = (self.item(*scene) for scene in self._interleaved(paths))
        held: list[tuple[Any, ...]] = []
        for item in items:
            if len(held) < self.buffer:
                held.append(item)
                continue
            k = int(rng.integers(len(held)))
            yield held[k]
            held[k] = item
        for k in rng.permutation(len(held)):
            yield held[k]


def _shard_list(paths: str | Path | list[str]) -> list[str]:
    """The tar files behind ``paths``: a shard folder (its shards.json), one .tar, or a list of .tar
    files; TrainError for a folder without shards.json (a dataset folder, say)."""
    if isinstance(paths, (str, Path)):
        if not is_shard_source(paths):
            raise _not_shards(paths)
        return shard_paths(paths)
    out = [str(p) for p in paths]
    for p in out:
        if not is_url(p) and Path(p).is_dir():
            raise _not_shards(p)
    return out


def _not_shards(path: str | Path) -> TrainError:
    what = "a dataset folder" if (Path(path) / "index.parquet").exists() else "not tar shards"
    return TrainError(
        f"{path} is {what}: ShardStream reads tar shards (a folder made by `teeter shards DIR --out "
        f"SHARDS`, or its shard_paths()); for a dataset folder use teeter.TowerDataset({str(path)!r})"
    )


def _reason(e: BaseException) -> str:
    """The first line of an exception's message, or its type's name."""
    text = str(e).strip()
    return text.splitlines()[0] if text else type(e).__name__
