"""A dataset folder as tensors for learning: which of its rows (:func:`select_rows`,
:func:`cap_per_group`, :func:`carve_validation`, :func:`labels_fall`), and their pictures and fall
masks decoded once and cached per (size, group, split) under DATA/cache/ (:func:`load_images`,
:func:`load_fall_masks`), every picture prepared as :mod:`teeter.rendering.pictures` prepares it
(:func:`decode_image`).
"""

from __future__ import annotations

import hashlib
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import torch

from teeter.base.files import atomic_torch_save
from teeter.data.dataset import load_index
from teeter.learn.trainconfig import TrainError
from teeter.rendering.pictures import TooLarge, decode

# --- rows of a dataset folder ---------------------------------------------------------------


def select_rows(index: pd.DataFrame, groups: tuple[str, ...] | None, split: str | None) -> pd.DataFrame:
    """The rows of one split (None: both) of some groups, in index order; TrainError for a group not
    in the data."""
    have = list(dict.fromkeys(index["group"]))
    if groups:
        missing = [g for g in groups if g not in have]
        if missing:
            raise TrainError(f"group(s) {', '.join(missing)} not in this dataset; it has {', '.join(have)}")
    keep = index["group"].isin(groups or have)
    if split is not None:
        keep &= index["split"] == split
    return index[keep].reset_index(drop=True)


def cap_per_group(rows: pd.DataFrame, cap: int | None) -> pd.DataFrame:
    """At most ``cap`` rows per group, half stable and half not where possible (first by scene id)."""
    if not cap:
        return rows
    keep = []
    for _, g in rows.groupby("group", sort=False):
        stable, falls = g[g["stable"]], g[~g["stable"]]
        ns = min(len(stable), cap // 2 + (cap % 2 if len(falls) < cap // 2 else 0))
        nf = min(len(falls), cap - ns)
        keep.append(pd.concat([stable.head(ns), falls.head(nf)]))
    return pd.concat(keep).sort_index().reset_index(drop=True)


def check_fraction(fraction: float) -> None:
    """TrainError unless ``fraction`` (the validation share) is in [0, 1)."""
    if not 0 <= fraction < 1:
        raise TrainError(f"`val_fraction` must be in [0, 1), got {fraction}")


def carve_validation(rows: pd.DataFrame, fraction: float, seed: int) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Split training rows into (fit, validation), stratified by group and label, fixed by the seed."""
    check_fraction(fraction)
    if fraction == 0:
        return rows.reset_index(drop=True), rows.iloc[:0].reset_index(drop=True)
    rng = np.random.default_rng([seed, 4241])
    val_idx: list[int] = []
    for _, stratum in rows.groupby(["group", "stable"], sort=True):
        n = len(stratum)
        k = int(round(fraction * n)) if n >= 2 else 0
        if k == 0 and n >= 2:
            k = 1
        val_idx.extend(rng.choice(stratum.index.to_numpy(), size=k, replace=False).tolist())
    is_val = rows.index.isin(val_idx)
    return rows[~is_val].reset_index(drop=True), rows[is_val].reset_index(drop=True)


def labels_fall(rows: pd.DataFrame) -> torch.Tensor:
    """1.0 where the tower falls (the positive class), 0.0 where it stands."""
    return torch.tensor((~rows["stable"].astype(bool)).to_numpy(), dtype=torch.float32)


# --- pictures and fall masks, cached ---------------------------------------------------------


def read_picture(path: str | Path, size: int | None) -> tuple[torch.Tensor, tuple[int, int]]:
    """(:func:`decode_image` of the picture, its own (width, height) before resizing)."""
    from PIL import UnidentifiedImageError

    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"no image file {p}")
    try:
        array, own = decode(p, size)
    except TooLarge as e:
        raise TrainError(f"cannot read image {p}: too large, {e}; shrink it first") from None
    except (UnidentifiedImageError, OSError, SyntaxError, ValueError) as e:
        raise TrainError(
            f"cannot read image {p}: not a readable PNG/JPEG picture ({type(e).__name__})"
        ) from None
    return torch.from_numpy(array.copy()), own


def decode_image(path: str | Path, size: int | None) -> torch.Tensor:
    """One picture as a 3 x size x size uint8 tensor, prepared exactly as training prepares them
    (:func:`teeter.rendering.pictures.prepare`: upright, RGB over white, centre square, resized bilinearly;
    ``size`` None: kept at its own size).
    TrainError for an unreadable picture or one over Pillow's decompression-bomb limit."""
    return read_picture(path, size)[0]


def load_images(data: str | Path, rows: pd.DataFrame, size: int, progress: bool = False) -> torch.Tensor:
    """N x 3 x size x size uint8 for ``rows``, via a cache per (size, group, split) under DATA/cache.

    The cache is written only for the (group, split) blocks asked for, so loading training rows never
    opens a test image. A dataset folder that cannot be written is decoded in memory each time.
    ``rows`` may be any selection of the index (``df[df.split == "test"]``): image i is row i.
    """
    return _load_blocks(data, rows, size, progress, "image")


def load_fall_masks(data: str | Path, rows: pd.DataFrame, size: int, progress: bool = False) -> torch.Tensor:
    """N x size x size uint8 fall masks for ``rows`` (1 on the pixels of blocks that moved): the
    stored fall masks (index column ``fall_mask``) where the index has them, else each scene's
    block-id mask (``mask``) restricted to its ``moved`` blocks; resized by nearest neighbour and
    cached beside the pictures (DATA/cache/<size>px/<group>-<split>.fall.pt). TrainError when a
    scene has neither."""
    return _load_blocks(data, rows, size, progress, "fall")


def read_block_mask(path: str | Path, size: int | None = None) -> np.ndarray:
    """A block-id mask picture (0 = no block, k + 1 = block k) as an int array, resized to
    ``size`` square by nearest neighbour (so ids stay ids)."""
    from PIL import Image, UnidentifiedImageError

    try:
        with Image.open(path) as im:
            if size and im.size != (size, size):
                im = im.resize((size, size), Image.NEAREST)
            return np.asarray(im, dtype=np.int64)
    except (UnidentifiedImageError, OSError, SyntaxError, ValueError) as e:
        raise TrainError(f"cannot read block mask {path}: not a readable PNG ({type(e).__name__})") from None


def read_fall_mask(path: str | Path, moved: Any, size: int | None, column: str = "mask") -> np.ndarray:
    """A scene's fall mask, uint8 size x size, 1 on the blocks that moved: from a stored fall mask
    (``column`` "fall_mask", nonzero = falls) or a block mask restricted to ``moved``
    (:func:`teeter.rendering.renderer.fall_mask`), resized by nearest neighbour."""
    from teeter.rendering.renderer import fall_mask

    pixels = read_block_mask(path, size)
    if column == "mask":
        pixels = fall_mask(pixels, [int(k) for k in moved])
    return (pixels > 0).astype(np.uint8)


def fall_column(rows: pd.DataFrame) -> str:
    """Where fall masks are read from: the index's stored fall masks (``fall_mask``, 255 = falls)
    when every row has one, else the block masks (``mask``), restricted to ``moved`` here."""
    if "fall_mask" in rows.columns and rows["fall_mask"].notna().all():
        return "fall_mask"
    return "mask"


def _require_block_masks(data: Path, rows: pd.DataFrame) -> None:
    """TrainError unless every scene of ``rows`` has a fall mask or a block mask to draw it from."""
    if fall_column(rows) == "fall_mask":
        return
    missing = int(rows["mask"].isna().sum()) if "mask" in rows.columns else len(rows)
    if missing:
        raise TrainError(
            f"{missing} of {len(rows)} scenes of {rows['group'].iloc[0]} in {data} have no block mask, "
            "and the fall mask is drawn from it (made with --no-mask?); re-render it with masks: "
            "teeter render DIR --out DIR2 --mask"
        )


def _load_blocks(data: str | Path, rows: pd.DataFrame, size: int, progress: bool, kind: str) -> torch.Tensor:
    data = Path(data)
    rows = rows.reset_index(drop=True)
    shape = (3, size, size) if kind == "image" else (size, size)
    if rows.empty:
        return torch.zeros((0, *shape), dtype=torch.uint8)
    index = load_index(data)
    out = torch.empty((len(rows), *shape), dtype=torch.uint8)
    suffix = "" if kind == "image" else f".{kind}"
    for (group, split), block in rows.groupby(["group", "split"], sort=False):
        full = index[(index["group"] == group) & (index["split"] == split)]
        if kind == "fall":
            _require_block_masks(data, full)
        path = data / "cache" / f"{size}px" / f"{group}-{split}{suffix}.pt"
        tensor = _cached_block(data, full, path, size, progress, kind)
        pos = {sid: i for i, sid in enumerate(full["scene_id"])}
        where = [pos[s] for s in block["scene_id"]]
        out[torch.tensor(block.index.to_numpy())] = tensor[torch.tensor(where)]
    return out


def _cached_block(
    data: Path, full: pd.DataFrame, path: Path, size: int, progress: bool, kind: str = "image"
) -> torch.Tensor:
    """The decoded pictures (or, ``kind`` "fall", fall masks) of one (group, split) block, from its
    cache file or decoded and cached."""
    from tqdm.auto import tqdm

    key = cache_key(data, full, size, kind)
    saved = read_cache(path, key)
    if saved is not None:
        return saved["images"]
    group, split = full["group"].iloc[0], full["split"].iloc[0]
    if kind == "image":
        paths = [data / p for p in full["image"]]
        bar = tqdm(paths, desc=f"decode {group} {split}", unit="img", disable=not progress, leave=False)
        tensor = torch.stack([decode_image(p, size) for p in bar])
    else:
        column = fall_column(full)
        pairs = list(zip(full[column], full["moved"], strict=True))
        bar = tqdm(pairs, desc=f"fall masks {group} {split}", unit="img", disable=not progress, leave=False)
        tensor = torch.stack(
            [torch.from_numpy(read_fall_mask(data / m, moved, size, column)) for m, moved in bar]
        )
    write_cache(path, {"key": key, "ids": list(full["scene_id"]), "images": tensor})
    return tensor


def cache_key(data: Path, rows: pd.DataFrame, size: int, kind: str = "image") -> str:
    """What a cached block was decoded from: the size, the scene ids and the SHA-256 of every
    picture as the index records it (``image_sha256``), so a replaced picture whose digest the
    index was given again is decoded again. An index without digests (teeter before checksums)
    keys on each picture's path, size in bytes and modification time instead. ``kind`` "fall"
    keys fall masks on the pictures they are read from (:func:`fall_column`) and the ``moved``
    lists instead."""
    column = "image" if kind == "image" else fall_column(rows)
    h = hashlib.sha256(
        f"teeter-cache-2/{size}\n".encode()
        if kind == "image"
        else f"teeter-fall-1/{size}/{column}\n".encode()
    )
    h.update("\n".join(rows["scene_id"]).encode())
    if kind == "fall":
        h.update(repr([list(map(int, m)) for m in rows["moved"]]).encode())
    if f"{column}_sha256" in rows.columns and rows[f"{column}_sha256"].notna().all():
        h.update("\n".join(rows[f"{column}_sha256"]).encode())
    else:
        for rel in rows[column]:
            st = (data / rel).stat()
            h.update(f"\n{rel} {st.st_size} {st.st_mtime_ns}".encode())
    return h.hexdigest()[:32]


def read_cache(path: Path, key: str) -> dict[str, Any] | None:
    """A cache file's record when it was made from ``key`` (else None: it is made again)."""
    if not path.exists():
        return None
    try:
        saved = torch.load(path, weights_only=True)
    except (RuntimeError, OSError, EOFError):
        return None
    return saved if isinstance(saved, dict) and saved.get("key") == key else None


def write_cache(path: Path, record: dict[str, Any]) -> None:
    """Write a cache file whole, or not at all (a folder that cannot be written keeps none)."""
    try:
        atomic_torch_save(record, path)
    except OSError:
        pass
