"""Checking a dataset against its own checksums, so corrupt data is named before it is used.

The card (dataset.json) records the SHA-256 and size of index.parquet; the index records the
SHA-256 and size of every picture (columns ``image_sha256``, ``image_bytes``, ``mask_sha256``,
``mask_bytes``, ``fall_mask_sha256``, ``fall_mask_bytes``; an index made before fall masks existed
lacks the last two). :func:`verify` checks the index against the card, then every picture: its size
and the SHA-256 of its bytes (the fast check: read, not decoded), and with ``full`` that it
decodes. :func:`require_verified` is the guard that the commands reading a dataset call before
they start (docs/dataset.md, Checksums).
"""

from __future__ import annotations

import hashlib
import json
from typing import Any

from teeter.base.errors import TeeterError
from teeter.base.storage import url_fs

CHUNK = 1 << 20
SHOWN = 20
"""The most problems one refusal or ``teeter verify`` lists one by one."""


class VerifyError(TeeterError, ValueError):
    """A dataset that does not match its checksums (or records none)."""


def _digest(fs: Any, path: str) -> tuple[str, int]:
    h, n = hashlib.sha256(), 0
    with fs.open(path, "rb") as f:
        while chunk := f.read(CHUNK):
            h.update(chunk)
            n += len(chunk)
    return h.hexdigest(), n


def _safe(rel: Any, tops: Any = None) -> bool:
    """A picture path the index may hold: relative, inside images/, masks/ or fall_masks/ (or
    the folders ``tops``), no ``..``."""
    from teeter.data.datafolder import FOLDERS

    if not isinstance(rel, str) or rel.startswith("/") or "\\" in rel:
        return False
    parts = rel.split("/")
    tops = FOLDERS.values() if tops is None else tops
    return parts[0] in tops and len(parts) > 1 and not {"", ".", ".."} & set(parts)


def _picture_problem(
    fs: Any, root: str, rel: str, row: dict[str, Any], kind: str, full: bool, where: str = "the index"
) -> str | None:
    """How the picture ``rel`` differs from the size and SHA-256 that ``row`` (of the table
    ``where``) records for ``kind``, or None when it matches."""
    path = f"{root}/{rel}"
    try:
        size = fs.size(path)
    except FileNotFoundError:
        return f"{rel}: missing"
    if size != row[f"{kind}_bytes"]:
        return f"{rel}: {size} bytes, {where} says {row[f'{kind}_bytes']}"
    raw = fs.cat_file(path)
    if hashlib.sha256(raw).hexdigest() != row[f"{kind}_sha256"]:
        return f"{rel}: contents differ from the SHA-256 in {where}"
    if full and not _decodes(raw):
        return f"{rel}: matches its SHA-256 but does not decode as a PNG"
    return None


def _views_problems(fs: Any, root: str, card: dict[str, Any], full: bool) -> list[str]:
    """The problems of views.parquet (a dataset made with depth or views) against the card, and of
    every picture it lists (view 0's image and mask are the index's, checked with it)."""
    import pyarrow.parquet as pq

    from teeter.data.datafolder import index_problem
    from teeter.data.depthviews import VIEW_FOLDERS, VIEW_PICTURES

    recorded = card.get("checksums", {}).get("views.parquet")
    if recorded is None:
        return []
    try:
        digest, size = _digest(fs, f"{root}/views.parquet")
    except FileNotFoundError:
        return ["views.parquet is missing"]
    problem = index_problem(recorded, digest, size)
    if problem is not None:
        return [f"views.parquet: {problem}"]
    with fs.open(f"{root}/views.parquet", "rb") as f:
        rows = pq.read_table(f, use_threads=False, pre_buffer=False).to_pylist()
    problems = []
    tops = {*VIEW_FOLDERS.values(), "views"}
    for row in rows:
        for kind in VIEW_PICTURES:
            rel = row[kind]
            if rel is None or (row["view"] == 0 and kind != "depth_map"):
                continue
            if not _safe(rel, tops):
                where = f"{row['scene_id']}: view {row['view']}"
                problems.append(f"{where} {kind} path {rel!r} is not inside views/ or depths/")
            elif (found := _picture_problem(fs, root, rel, row, kind, full, "views.parquet")) is not None:
                problems.append(found)
    return problems


def verify(data: Any, *, full: bool = False) -> list[str]:
    """The ways dataset folder (or URL) ``data`` differs from its checksums, one line each;
    empty when it matches.

    Fast: the index's size and SHA-256 against the card, every picture's presence, size and
    SHA-256 against the index. ``full`` also decodes every picture. A shard folder (shards.json,
    no index) is checked by :func:`teeter.data.shards.verify_shards` instead (``teeter verify`` picks it)."""
    import pyarrow.parquet as pq

    fs, root = url_fs(data)
    index = f"{root}/index.parquet"
    if not fs.exists(index):
        if fs.exists(f"{root}/shards.json"):
            return [
                f"{data} is a shard folder; check it with teeter verify {data} "
                "(teeter.data.shards.verify_shards)"
            ]
        return [f"{data} has no index.parquet; make one with: teeter generate --out {data}"]
    try:
        card = json.loads(fs.cat_file(f"{root}/dataset.json"))
    except FileNotFoundError:
        return [f"{data} has no dataset.json (not a teeter dataset, or one not finished)"]
    except ValueError:
        return ["dataset.json is not valid JSON"]
    recorded = card.get("checksums", {}).get("index.parquet") if isinstance(card, dict) else None
    if not isinstance(recorded, dict):
        return [_no_checksums(card)]
    try:
        digest, size = _digest(fs, index)
    except FileNotFoundError:
        return ["index.parquet is missing"]
    from teeter.data.datafolder import PICTURES, index_problem

    problem = index_problem(recorded, digest, size)
    if problem is not None:
        return [f"index.parquet: {problem}"]

    try:
        with fs.open(index, "rb") as f:
            names = set(pq.read_schema(f).names)
            kinds = [kind for kind in PICTURES if kind != "fall_mask" or kind in names]
            columns = ["scene_id", *[f"{kind}{part}" for kind in kinds for part in ("", "_sha256", "_bytes")]]
            f.seek(0)
            table = pq.read_table(f, columns=columns, use_threads=False, pre_buffer=False)
    except Exception as e:  # pyarrow's errors for a file that matches its digest but lacks columns
        return [f"index.parquet cannot be read: {str(e).splitlines()[0] if str(e) else type(e).__name__}"]
    problems = []
    scenes = card.get("counts", {}).get("scenes")
    if table.num_rows != scenes:
        problems.append(f"index.parquet: {table.num_rows} scenes, dataset.json says {scenes}")
    for row in table.to_pylist():
        for kind in kinds:
            rel = row[kind]
            if rel is None:
                continue
            if not _safe(rel):
                problems.append(
                    f"{row['scene_id']}: {kind} path {rel!r} is not inside images/, masks/ or fall_masks/"
                )
                continue
            found = _picture_problem(fs, root, rel, row, kind, full)
            if found is not None:
                problems.append(found)
    return problems + _views_problems(fs, root, card, full)


def _decodes(raw: bytes) -> bool:
    import io

    from PIL import Image

    try:
        with Image.open(io.BytesIO(raw)) as im:
            im.load()
    except (OSError, SyntaxError, ValueError, Image.DecompressionBombError):
        return False
    return True


def _no_checksums(card: Any) -> str:
    """The problem of a card without checksums, with the fix: rerun its command (which adds them),
    or for a teeter 0.1 dataset (no camera recorded), which no later teeter extends or re-renders,
    make it anew into another folder."""
    card = card if isinstance(card, dict) else {}
    command = card.get("command") or "its teeter generate command"
    params = card.get("parameters")
    if isinstance(params, dict) and "camera" not in params:
        return (
            "dataset.json records no checksums: it was made by teeter 0.1, whose pictures this version "
            f"cannot check or match; make it anew into another folder (it was made by: {command})"
        )
    return f"dataset.json records no checksums (an older dataset); rerun {command} to add them"


LEVELS = ("fast", "full")
"""How much ``--verify`` checks: the index digest and every picture's size and SHA-256, or also that
every picture decodes."""
DEFAULT_LEVEL = "fast"
"""The check :func:`teeter.learn.training.train` makes unless told otherwise."""


def require_verified(data: Any, *, full: bool | str = False) -> None:
    """VerifyError, one line naming the first problem and how many there are, unless ``data``
    matches its checksums: the check ``shards``, ``train``, ``experiment`` and ``study create``
    run before they start. ``full`` is a bool or one of :data:`LEVELS`."""
    if isinstance(full, str):
        if full not in LEVELS:
            raise VerifyError(f"`verify` must be {' or '.join(LEVELS)}, got {full!r}")
        full = full == "full"
    problems = verify(data, full=full)
    if problems:
        more = f" (and {len(problems) - 1} more: teeter verify {data})" if len(problems) > 1 else ""
        raise VerifyError(f"{data} does not match its checksums: {problems[0]}{more}")
