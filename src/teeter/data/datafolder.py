"""A dataset folder on disk and reading it: the layout, the pictures' paths and digests, the
index and the card, one scene's stored geometry and physics record.

Layout of a dataset folder DIR (docs/dataset.md):

    DIR/index.parquet           one row per scene (written last, atomically)
    DIR/dataset.json            the dataset card: parameters, versions, counts, command
    DIR/images/<group>/<scene_id>.png
    DIR/masks/<group>/<scene_id>.png    (with mask=True)
    DIR/fall_masks/<group>/<scene_id>.png    (with mask=True)
    DIR/work/config.json        the parameters a resumed run must match
    DIR/work/<group>.jsonl      one line per candidate scene, in candidate order

DIR may also be an fsspec URL (:mod:`teeter.base.storage`). Every reader checks the index against the
checksum the card records before it uses it. :mod:`teeter.data.dataset` writes such a folder and names
everything here.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pandas as pd

from teeter.base.errors import TeeterError
from teeter.base.storage import is_url, url_fs
from teeter.scene.tower import Scene, scene_from_dict


class DatasetError(TeeterError, ValueError):
    """Bad arguments or a folder that cannot hold this dataset."""


def sha256(data: bytes) -> str:
    """The SHA-256 of ``data`` in hex, as the index and the card record every file's."""
    return hashlib.sha256(data).hexdigest()


PICTURES = ("image", "mask", "fall_mask")
"""The kinds of picture a scene may have, each an index column of its path relative to the dataset
with ``<kind>_sha256`` and ``<kind>_bytes`` beside it."""
FOLDERS = {"image": "images", "mask": "masks", "fall_mask": "fall_masks"}
"""The folder under the dataset that holds each kind of picture, one subfolder per group."""


def picture_path(kind: str, group: str, scene: str) -> str:
    """Where a scene's picture of ``kind`` lives, relative to the dataset folder."""
    return f"{FOLDERS[kind]}/{group}/{scene}.png"


def _open(data: str | Path, name: str) -> Any:
    """A file of a dataset folder or URL opened for reading; DatasetError if it is missing."""
    try:
        if is_url(data):
            fs, root = url_fs(data)
            return fs.open(f"{root}/{name}", "rb")
        return open(Path(data) / name, "rb")
    except FileNotFoundError:
        hint = f"; make one with: teeter generate --out {data}" if "/" not in name else ""
        raise DatasetError(f"{data} has no {name}{hint}") from None


def read_file(data: str | Path, name: str) -> bytes:
    """One file of a dataset folder or URL, ``name`` relative to it; DatasetError if it is missing."""
    with _open(data, name) as f:
        return f.read()


def _recorded_index(data: str | Path) -> dict[str, Any] | None:
    """The size and SHA-256 of index.parquet as the card records them (None: no card, or one made
    before checksums, whose index can only be checked by reading it)."""
    try:
        card = load_card(data)
    except DatasetError:
        return None
    sums = card.get("checksums")
    recorded = sums.get("index.parquet") if isinstance(sums, dict) else None
    return recorded if isinstance(recorded, dict) else None


def index_problem(recorded: dict[str, Any], digest: str, size: int) -> str | None:
    """How an index.parquet of this digest and size differs from the card's ``recorded`` checksum
    (``bytes``, ``sha256``), in words; None when it is the recorded one. Shared by every reader of
    the index and by :func:`teeter.data.verify.verify`."""
    if size != recorded.get("bytes"):
        return f"{size} bytes, dataset.json says {recorded.get('bytes')}"
    if digest != recorded.get("sha256"):
        return "contents differ from the SHA-256 in dataset.json"
    return None


def _index_mismatch(data: str | Path, digest: str, size: int) -> None:
    """DatasetError when index.parquet (of this digest and size) is not the one the card records."""
    recorded = _recorded_index(data)
    problem = None if recorded is None else index_problem(recorded, digest, size)
    if problem is None:
        return
    raise DatasetError(
        f"{data}/index.parquet: {problem} (damaged or replaced); see teeter verify {data}, "
        "and make the dataset again with its teeter generate command"
    )


def _unreadable_index(data: str | Path, e: Exception) -> DatasetError:
    text = str(e).strip()
    reason = text.splitlines()[0] if text else type(e).__name__
    return DatasetError(
        f"{data}/index.parquet cannot be read as a dataset index ({reason}); see teeter verify {data}"
    )


def iter_index(data: str | Path, batch: int = 1000, *, mix_groups: bool = False) -> Iterator[dict[str, Any]]:
    """The index rows one by one as plain Python values (lists, None), reading ``batch`` rows at
    a time, so that a million-scene index is never all in memory.

    ``mix_groups`` takes one row from each group in turn instead of one group after another
    (reading each group's row group side by side; an index written as one row group, by
    teeter before 0.1.1, is read whole for that). The index is checked first, as by
    :func:`load_index`.
    """
    import pyarrow.parquet as pq

    h, size = hashlib.sha256(), 0
    with _open(data, "index.parquet") as f:
        while chunk := f.read(1 << 20):
            h.update(chunk)
            size += len(chunk)
    _index_mismatch(data, h.hexdigest(), size)
    f = _open(data, "index.parquet")
    try:
        index = pq.ParquetFile(f)
    except Exception as e:  # pyarrow's errors for a file that is not parquet (truncated, say)
        f.close()
        raise _unreadable_index(data, e) from None

    def rows() -> Iterator[dict[str, Any]]:
        with f:
            if not mix_groups:
                for part in index.iter_batches(batch_size=batch):
                    yield from part.to_pylist()
                return
            if index.num_row_groups > 1:
                groups = range(index.num_row_groups)
                parts = [index.iter_batches(batch_size=batch, row_groups=[k]) for k in groups]
                streams = [(r for part in it for r in part.to_pylist()) for it in parts]
            else:
                by_group: dict[str, list[dict[str, Any]]] = {}
                for r in index.read().to_pylist():
                    by_group.setdefault(r["group"], []).append(r)
                streams = [iter(v) for v in by_group.values()]
            while streams:
                for stream in list(streams):
                    row = next(stream, None)
                    if row is None:
                        streams.remove(stream)
                    else:
                        yield row

    return rows()


def load_index(data: str | Path) -> pd.DataFrame:
    """The index of a dataset folder (or URL) as a DataFrame, checked first: DatasetError if there
    is none or it cannot be read, VerifyError if it is not the index the card records (size and
    SHA-256, where the card has them)."""
    import io

    raw = read_file(data, "index.parquet")
    _index_mismatch(data, sha256(raw), len(raw))
    try:
        return pd.read_parquet(io.BytesIO(raw), pre_buffer=False)
    except Exception as e:  # pyarrow's errors for a file that is not parquet (truncated, say)
        raise _unreadable_index(data, e) from None


def load_card(data: str | Path) -> dict[str, Any]:
    """The dataset card (dataset.json) of a dataset folder or URL; DatasetError if it is not one."""
    try:
        card = json.loads(read_file(data, "dataset.json"))
    except ValueError as e:
        raise DatasetError(f"{data}/dataset.json is not a dataset card ({e})") from None
    if not isinstance(card, dict):
        raise DatasetError(f"{data}/dataset.json is not a dataset card (not a JSON object)")
    return card


def _row(data: str | Path, scene_id: str) -> pd.Series:
    df = load_index(data)
    row = df[df["scene_id"] == scene_id]
    if row.empty:
        some = ", ".join(df["scene_id"].head(3))
        raise DatasetError(f"no scene {scene_id!r} in {data} (ids look like {some}, ...)")
    return row.iloc[0]


def get_scene(data: str | Path, scene_id: str) -> Scene:
    """The stored geometry of one scene of a dataset."""
    return scene_from_dict(json.loads(_row(data, scene_id)["scene"]))


def get_sim(data: str | Path, scene_id: str) -> dict[str, Any]:
    """The stored geometry and physics record of one scene (final state included)."""
    row = _row(data, scene_id)
    return {
        "scene": scene_from_dict(json.loads(row["scene"])),
        "stable": bool(row["stable"]),
        "n_moved": int(row["n_moved"]),
        "moved": [int(k) for k in row["moved"]],
        "final_positions": json.loads(row["final_positions"]),
        "final_orientations": json.loads(row["final_orientations"]),
    }
