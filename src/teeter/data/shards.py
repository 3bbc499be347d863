"""WebDataset-style tar shards of a dataset folder, so that a million scenes is not a million files.

Each shard ``shard-000000.tar`` holds scenes of every group, one of each group in turn, as the
members ``<scene_id>.png`` (the RGB picture), ``<scene_id>.json`` (the scene's index row: label, split,
geometry and physics record) and, when the dataset has masks, ``<scene_id>.mask.png`` (block ids)
and ``<scene_id>.fall.png`` (the fall mask; absent for a scene whose dataset predates them). Members
of one scene are adjacent and share the key before the first dot, as WebDataset expects, so the
shards read with ``webdataset.WebDataset`` as well as with :func:`iter_shards` (plain tarfile).
``shards.json`` beside them lists the shards, their scene counts and their counts per
``group/split``. ``teeter train --data SHARDS`` trains from them (``teeter.learn.feeds.ShardStream``).

Same dataset, same shard bytes: members carry mtime 0, uid/gid 0 and no owner names.
The output may be a local path or an fsspec URL (``memory://``, ``s3://``... where the fsspec
backend is installed); only local paths and ``memory://`` are tested here.
"""

from __future__ import annotations

import io
import json
import math
import tarfile
from collections import Counter
from collections.abc import Iterable, Iterator
from itertools import islice
from pathlib import Path
from typing import Any

import numpy as np

from teeter import __version__
from teeter.base.files import atomic_write_fs
from teeter.base.storage import is_url, url_fs
from teeter.data.datafolder import DatasetError, iter_index, load_card, read_file, sha256
from teeter.data.verify import VerifyError, require_verified

MANIFEST = "shards.json"
JSON_COLUMNS = ("scene", "final_positions", "final_orientations")
"""Index columns stored as JSON strings in the parquet file; shards keep them as objects."""


def _plain(value: Any) -> Any:
    """JSON-ready: numpy to Python, NaN (parquet's missing value, e.g. a block that never
    exceeded tau) to None."""
    if isinstance(value, np.ndarray):
        return [_plain(v) for v in value.tolist()]
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and math.isnan(value):
        return None
    return value


def _record(row: dict[str, Any]) -> dict[str, Any]:
    return {
        k: json.loads(v) if k in JSON_COLUMNS and isinstance(v, str) else _plain(v) for k, v in row.items()
    }


def _member(tar: tarfile.TarFile, name: str, data: bytes) -> None:
    info = tarfile.TarInfo(name)
    info.size = len(data)
    info.mtime = 0
    info.mode = 0o644
    tar.addfile(info, io.BytesIO(data))


def write_shards(
    data: str | Path,
    out: str | Path,
    *,
    per_shard: int = 1000,
    masks: bool = True,
    progress: bool = False,
    mix_groups: bool = True,
) -> list[str]:
    """Write the scenes of dataset folder (or URL) ``data`` into tar shards of ``per_shard`` scenes in
    ``out`` (a folder or fsspec URL) and return the shard paths, in order.

    Scenes go in one from each group in turn (``mix_groups``), so that every shard, and every
    process's share of the shards, holds every group; ``mix_groups=False`` keeps index order.
    Every shard is written under a temporary name; once all are made they are renamed and the
    manifest comes last, so a reader that trusts ``shards.json`` never sees a half-written shard,
    and a run that fails leaves ``out`` as it was (a killed run's temporary shards are removed by
    the next).

    The dataset is verified first (the index digest, every picture's size and SHA-256,
    :func:`teeter.data.verify.require_verified`) and every picture packed must match its digest in the
    index and decode; otherwise VerifyError names it.
    """
    from tqdm.auto import tqdm

    if per_shard < 1:
        raise DatasetError(f"`per_shard` must be at least 1 (got {per_shard})")
    if _same_place(data, out):
        raise DatasetError(f"`out` {out} is the dataset folder itself; give shards a folder of their own")
    require_verified(data)
    rows = iter_index(data, mix_groups=mix_groups)
    card = load_card(data)
    fs, root = url_fs(out)
    base = str(out).rstrip("/")
    try:
        fs.makedirs(root, exist_ok=True)
    except OSError as e:
        raise DatasetError(f"cannot write to {out}: {e.strerror or e}") from None
    for left in fs.glob(f"{root}/.shard-*.tar.tmp"):  # what a killed run left
        fs.rm_file(left)
    paths: list[str] = []
    temps: list[str] = []
    shards: list[dict[str, Any]] = []
    any_mask = False
    bar = tqdm(total=card["counts"]["scenes"], desc="shards", unit="scene", disable=not progress)
    try:
        while chunk := list(islice(rows, per_shard)):
            name = f"shard-{len(paths):06d}.tar"
            buf = io.BytesIO()
            with tarfile.open(fileobj=buf, mode="w", format=tarfile.USTAR_FORMAT) as tar:
                for row in chunk:
                    key = row["scene_id"]
                    _member(tar, f"{key}.png", _picture(data, row, "image"))
                    if masks and row.get("mask"):
                        any_mask = True
                        _member(tar, f"{key}.mask.png", _picture(data, row, "mask"))
                    if masks and row.get("fall_mask"):
                        _member(tar, f"{key}.fall.png", _picture(data, row, "fall_mask"))
                    _member(tar, f"{key}.json", json.dumps(_record(row), sort_keys=True).encode())
                    bar.update(1)
            temps.append(f"{root}/.{name}.tmp")
            try:
                with fs.open(temps[-1], "wb") as f:
                    f.write(buf.getvalue())
            except OSError as e:
                e.filename = e.filename or f"{base}/{name}"
                raise
            paths.append(f"{base}/{name}")
            counts = dict(sorted(Counter(f"{r['group']}/{r['split']}" for r in chunk).items()))
            shards.append({"name": name, "scenes": len(chunk), "counts": counts})
    except BaseException:
        for tmp in temps:
            if fs.exists(tmp):
                fs.rm_file(tmp)
        raise
    finally:
        bar.close()
    old = {s["name"] for s in read_manifest(out)["shards"]} if fs.exists(f"{root}/{MANIFEST}") else set()
    if old:
        fs.rm_file(f"{root}/{MANIFEST}")
    for shard in shards:
        fs.mv(f"{root}/.{shard['name']}.tmp", f"{root}/{shard['name']}")
    for name in sorted(old - {s["name"] for s in shards}):
        fs.rm_file(f"{root}/{name}")
    manifest = {
        "made_by": f"teeter {__version__}",
        "source": str(data),
        "source_command": card.get("command"),
        "scenes": sum(s["scenes"] for s in shards),
        "per_shard": per_shard,
        "masks": any_mask,
        "shards": shards,
    }
    atomic_write_fs(fs, f"{root}/{MANIFEST}", (json.dumps(manifest, indent=2) + "\n").encode())
    return paths


def _same_place(data: str | Path, out: str | Path) -> bool:
    if is_url(data) or is_url(out):
        return str(data).rstrip("/") == str(out).rstrip("/")
    return Path(data).resolve() == Path(out).resolve()


def _picture(data: str | Path, row: dict[str, Any], kind: str) -> bytes:
    """The bytes of a scene's picture (``kind`` image, mask or fall_mask), checked against the index's
    SHA-256 and decoded once; VerifyError naming it otherwise."""
    from PIL import Image, UnidentifiedImageError

    rel = row[kind]
    png = read_file(data, rel)
    if sha256(png) != row.get(f"{kind}_sha256"):
        raise VerifyError(
            f"{rel}: contents differ from the SHA-256 in the index; see teeter verify {data} --full"
        )
    try:
        with Image.open(io.BytesIO(png)) as im:
            im.load()
    except (OSError, UnidentifiedImageError, SyntaxError, ValueError) as e:
        raise VerifyError(
            f"{rel} does not decode as a picture: {str(e).splitlines()[0] if str(e) else e}"
        ) from None
    return png


def is_shard_source(source: str | Path) -> bool:
    """Whether ``source`` is one tar shard or a shard folder (it has a ``shards.json``)."""
    fs, root = url_fs(source)
    return root.endswith(".tar") or fs.exists(f"{root}/{MANIFEST}")


def read_manifest(source: str | Path) -> dict[str, Any]:
    """The ``shards.json`` of a shard folder."""
    fs, root = url_fs(source)
    manifest = f"{root}/{MANIFEST}"
    if not fs.exists(manifest):
        raise DatasetError(f"{source} has no {MANIFEST}; make shards with: teeter shards DIR --out {source}")
    with fs.open(manifest, "rb") as f:
        return json.loads(f.read())


def group_counts(source: str | Path) -> dict[str, dict[str, int]]:
    """{group: {split: scenes}} of a shard folder, from its manifest ({} for one tar file)."""
    out: dict[str, dict[str, int]] = {}
    if str(source).rstrip("/").endswith(".tar"):
        return out
    for shard in read_manifest(source)["shards"]:
        for key, n in shard.get("counts", {}).items():
            group, split = key.split("/")
            out.setdefault(group, {}).setdefault(split, 0)
            out[group][split] += n
    return out


def shard_paths(source: str | Path) -> list[str]:
    """The shards of a shard folder (from its manifest, in order), or ``source`` itself if it is
    one tar file."""
    base = str(source).rstrip("/")
    if base.endswith(".tar"):
        return [base]
    return [f"{base}/{s['name']}" for s in read_manifest(source)["shards"]]


def _decode(data: bytes) -> np.ndarray:
    from PIL import Image

    return np.asarray(Image.open(io.BytesIO(data)))


MEMBERS = {"png": "image", "mask.png": "mask", "fall.png": "fall_mask"}
"""Each picture member of a scene (by its name after the key) and the index column whose
``<column>_sha256`` in the scene's json is its digest."""


def _entries(path: str) -> Iterator[tuple[str, dict[str, bytes]]]:
    """(key, {member suffix: bytes}) for every scene of one shard, in stored order."""
    fs, p = url_fs(path)
    with fs.open(p, "rb") as f, tarfile.open(fileobj=f, mode="r|") as tar:
        key, parts = None, {}
        for member in tar:
            if not member.isfile():
                continue
            base = member.name.rsplit("/", 1)[-1]
            k, _, ext = base.partition(".")
            if key is not None and k != key:
                yield key, parts
                parts = {}
            key = k
            parts[ext] = tar.extractfile(member).read()  # type: ignore[union-attr]
        if key is not None:
            yield key, parts


def _problems(path: str, key: str, parts: dict[str, bytes]) -> tuple[dict[str, Any] | None, list[str]]:
    """(the scene's record, the ways its members differ from the digests the record carries)."""
    where = f"shard {path}, member"
    if "png" not in parts or "json" not in parts:
        return None, [f"{where} {key}: lacks its {'png' if 'png' not in parts else 'json'} member"]
    try:
        record = json.loads(parts["json"])
    except ValueError:
        return None, [f"{where} {key}.json is not valid JSON"]
    if not isinstance(record, dict):
        return None, [f"{where} {key}.json is not a scene record"]
    problems = []
    for ext, column in MEMBERS.items():
        want = record.get(f"{column}_sha256")
        if ext in parts and want is not None and sha256(parts[ext]) != want:
            problems.append(f"{where} {key}.{ext}: contents differ from the {column}_sha256 in {key}.json")
    return record, problems


def iter_shard(path: str, *, decode: bool = True) -> Iterator[tuple[Any, dict[str, Any]]]:
    """(image, record) for every scene in one shard, in stored order; ``record['mask_image']`` is
    the block-id mask and ``record['fall_mask_image']`` the fall mask when the shard has them.
    Images are H x W x 3 uint8 arrays (PNG bytes with ``decode=False``); ``record`` is the scene's
    index row. Every picture is checked against the digest its record carries as it is read:
    VerifyError naming the shard and member otherwise."""
    for key, parts in _entries(path):
        record, problems = _problems(path, key, parts)
        if record is None:
            raise DatasetError(problems[0])
        if problems:
            raise VerifyError(
                f"{problems[0]} (damaged since it was written); make the shards again from a verified "
                "dataset: teeter shards DIR --out SHARDS"
            )
        yield _sample(record, parts, decode)


def _sample(record: dict[str, Any], parts: dict[str, bytes], decode: bool) -> tuple[Any, dict[str, Any]]:
    if "mask.png" in parts:
        record["mask_image"] = _decode(parts["mask.png"]) if decode else parts["mask.png"]
    if "fall.png" in parts:
        record["fall_mask_image"] = _decode(parts["fall.png"]) if decode else parts["fall.png"]
    image = _decode(parts["png"]) if decode else parts["png"]
    return image, record


def _first_line(e: BaseException) -> str:
    text = str(e).strip()
    return text.splitlines()[0] if text else type(e).__name__


def verify_shards(source: str | Path) -> list[str]:
    """The ways shard folder (or URL) ``source`` differs from its manifest and from the digests
    every scene's json carries, one line each; empty when it matches. Every shard is read whole."""
    try:
        manifest = read_manifest(source)
        listed = [(s["name"], s["scenes"]) for s in manifest["shards"]]
    except ValueError:
        return [f"{MANIFEST} is not valid JSON"]
    except (KeyError, TypeError):
        return [f"{MANIFEST} does not list its shards with their scene counts; make the shards again"]
    fs, root = url_fs(source)
    problems: list[str] = []
    for name, scenes in listed:
        path = f"{str(source).rstrip('/')}/{name}"
        if not fs.exists(f"{root}/{name}"):
            problems.append(f"{name}: missing")
            continue
        n = 0
        try:
            for key, parts in _entries(path):
                n += 1
                problems.extend(_problems(path, key, parts)[1])
        except (tarfile.TarError, EOFError, OSError) as e:
            problems.append(f"{name} cannot be read as a tar file ({_first_line(e)})")
            continue
        if n != scenes:
            problems.append(f"{name}: {n} scenes, {MANIFEST} says {scenes}")
    return problems


def iter_shards(
    source: str | Path | Iterable[str], *, decode: bool = True, rank: int = 0, world: int = 1
) -> Iterator[tuple[Any, dict[str, Any]]]:
    """(image, record) for every scene of a shard folder (or a list of shard paths).

    ``rank``/``world`` give process ``rank`` of ``world`` every world-th shard, so that data-parallel
    processes read disjoint parts without coordination.
    """
    paths = shard_paths(source) if isinstance(source, str | Path) else list(source)
    if not 0 <= rank < world:
        raise DatasetError(f"`rank` must be in 0..{world - 1} (got {rank})")
    for path in paths[rank::world]:
        yield from iter_shard(path, decode=decode)
