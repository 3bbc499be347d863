"""Writing files so that a reader never sees half of one: write to a temp file, then rename.

A failed write leaves the old file (if any) untouched and removes its temp file.
"""

from __future__ import annotations

import errno
import hashlib
import os
import re
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from teeter.base.errors import TeeterError


class PathError(TeeterError, ValueError):
    """An output path that cannot be written: a folder where a file is wanted, a file where a
    folder is wanted, or a place that cannot be written to."""


def _existing(path: Path) -> Path:
    """``path`` or its nearest ancestor that exists."""
    return next((p for p in [path, *path.parents] if p.exists()), Path("."))


def _writable(base: Path, name: str, path: str | Path) -> None:
    if not base.is_dir():
        raise PathError(f"`{name}` {path}: {base} is a file, not a folder")
    if not os.access(base, os.W_OK | os.X_OK):
        raise PathError(f"`{name}` {path}: the folder {base} is not writable")


DATASET_FILES = ("index.parquet", "dataset.json")
DATASET_FOLDERS = ("images", "masks", "fall_masks", "work", "cache")
SHARD_MANIFEST = "shards.json"


def dataset_file(path: str | Path) -> tuple[str, Path, str] | None:
    """(what the folder is, the folder, the path inside it) when ``path`` is one of that folder's own
    files: a dataset's index.parquet, dataset.json or anything under its picture, ledger or cache
    folders; a shard folder's shards.json or a ``.tar`` beside it. None for any other path (a new
    file beside a dataset's own is allowed)."""
    p = Path(os.path.abspath(path))
    for folder in p.parents:
        rel = p.relative_to(folder).parts
        if any((folder / f).is_file() for f in DATASET_FILES):
            own = (len(rel) == 1 and rel[0] in DATASET_FILES) or (len(rel) > 1 and rel[0] in DATASET_FOLDERS)
            return ("dataset", folder, "/".join(rel)) if own else None
        if (folder / SHARD_MANIFEST).is_file():
            own = len(rel) == 1 and (rel[0] == SHARD_MANIFEST or rel[0].endswith(".tar"))
            return ("shard folder", folder, rel[0]) if own else None
    return None


def writable_file(path: str | Path, name: str = "out") -> Path:
    """``path`` as a file that can be written, checked before any work so that a bad path writes
    nothing; PathError naming the parameter ``name`` otherwise, and for a file of a dataset or
    shard folder (:func:`dataset_file`), which no command writes over."""
    out = Path(path)
    if out.is_dir():
        raise PathError(f"`{name}` {path} is a folder; give a file name")
    own = dataset_file(out)
    if own is not None:
        kind, folder, rel = own
        raise PathError(
            f"`{name}` {path} would write over {rel} of the {kind} {folder}, which only the command "
            "that made it writes; give a path outside its own files"
        )
    _writable(_existing(out.parent), name, path)
    return out


def writable_folder(path: str | Path, name: str = "out") -> Path:
    """``path`` as a folder that exists or can be made and written in, checked before any work;
    PathError naming the parameter ``name`` otherwise, and for a folder inside a dataset's own
    picture, ledger or cache folders (:func:`dataset_file`), whose files no other command writes."""
    out = Path(path)
    if out.exists() and not out.is_dir():
        raise PathError(f"`{name}` {path} is a file; give a folder")
    own = dataset_file(out / "x")
    if own is not None and own[0] == "dataset" and "/" in own[2]:
        raise PathError(
            f"`{name}` {path} is inside {own[2].split('/')[0]}/ of the dataset {own[1]}, whose files only "
            "the command that made it writes; give a folder outside it"
        )
    _writable(_existing(out), name, path)
    return out


@contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """A temp path beside ``path`` to write to; renamed onto ``path`` when the block succeeds,
    removed when it raises."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        yield tmp
        os.replace(tmp, path)
    except OSError as e:
        if e.filename is None:  # a failed write() names no file; name the one being written
            e.filename = str(path)
        raise
    finally:
        tmp.unlink(missing_ok=True)


def atomic_write(path: str | Path, data: bytes) -> None:
    """Write ``data`` to ``path`` all at once."""
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)


TEMP = re.compile(r"^\.(?P<name>.+)\.(?P<pid>\d+)\.tmp$")
"""The name :func:`atomic_path` gives a temp file: ``.NAME.PID.tmp``."""


def atomic_torch_save(obj: Any, path: str | Path) -> None:
    """``torch.save`` to ``path`` all at once; a failed write is the OSError behind it (torch
    reports a full disk as a RuntimeError whose cause is that OSError)."""
    import torch

    with atomic_path(path) as tmp:
        try:
            with tmp.open("wb") as f:
                torch.save(obj, f)
        except RuntimeError as e:
            if isinstance(e.__context__, OSError):
                raise e.__context__ from None
            raise


def target_of(path: str | Path) -> str:
    """The file a temp file of :func:`atomic_path` stands for (``path`` itself when it is none)."""
    p = Path(path)
    m = TEMP.match(p.name)
    return str(p.with_name(m["name"])) if m else str(path)


def process_alive(pid: int) -> bool:
    """Whether a process of this id runs (another user's counts as running)."""
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except OSError:  # another user's process
        return True
    return True


def sweep_temp(folder: str | Path, names: Any = None) -> list[Path]:
    """Remove the temp files a killed process left in ``folder`` (``.NAME.PID.tmp`` whose process
    is gone; only those for NAME in ``names`` when given); return them. A live writer's are kept."""
    folder = Path(folder)
    if not folder.is_dir():
        return []
    gone = []
    for p in folder.iterdir():
        m = TEMP.match(p.name)
        if m and (names is None or m["name"] in names) and not process_alive(int(m["pid"])) and p.is_file():
            p.unlink(missing_ok=True)
            gone.append(p)
    return gone


def os_error_text(e: OSError) -> str:
    """One line for a failed read or write: the path (the real file, not its temp file) and the
    cause, as ``PATH: No space left on device``."""
    where = getattr(e, "filename2", None) or e.filename
    cause = e.strerror or (errno.errorcode.get(e.errno, "") if e.errno else "") or str(e) or type(e).__name__
    return f"{target_of(where)}: {cause}" if where is not None else cause


def atomic_write_fs(fs: Any, path: str, data: bytes) -> None:
    """Write ``data`` to ``path`` on an fsspec filesystem ``fs`` (local, ``memory://``, a bucket)
    under a temp name beside it, then move it into place; the temp file goes on failure."""
    parent, _, name = path.rpartition("/")
    tmp = f"{parent}/.{name}.{os.getpid()}.tmp"
    try:
        with fs.open(tmp, "wb") as f:
            f.write(data)
        fs.mv(tmp, path)
    except OSError as e:
        e.filename = e.filename or path
        raise
    finally:
        if fs.exists(tmp):
            fs.rm_file(tmp)


def sha256_file(path: str | Path) -> str:
    """The SHA-256 of a file's bytes (hex), read a MiB at a time."""
    h = hashlib.sha256()
    with Path(path).open("rb") as f:
        while chunk := f.read(1 << 20):
            h.update(chunk)
    return h.hexdigest()


def checksum(path: str | Path) -> dict[str, int | str]:
    """``{"sha256": ..., "bytes": ...}`` of a file: how a card records its index."""
    return {"sha256": sha256_file(path), "bytes": Path(path).stat().st_size}
