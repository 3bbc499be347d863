"""A dataset folder being written: its ledgers (one line per candidate, replayed on a rerun), the
check that a folder holds nothing but this dataset (:func:`existing_groups`), its claim
(work/config.json), the quotas a replay leaves, and the fsspec URL a dataset is written to
(:class:`Remote`, its ledgers staged locally: :func:`teeter.base.storage.staging_folder`).

A folder is only ever resumed or extended with more groups, never overwritten: a dataset recorded
with other parameters is refused, naming them (:func:`teeter.base.identity.differing`).
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import Any

from teeter.base.files import atomic_write, sweep_temp
from teeter.base.identity import differ, differing
from teeter.base.json_files import write_json
from teeter.base.storage import url_fs
from teeter.data.datafolder import FOLDERS, PICTURES, DatasetError
from teeter.data.depthviews import VIEW_FOLDERS, VIEW_PICTURES
from teeter.data.genconfig import RECORDED_DEFAULTS, GenerateConfig

TREES = (*FOLDERS.values(), VIEW_FOLDERS["depth_map"], "views")
"""The folders under a dataset that hold its pictures: those of the index, and the depth maps and
other views of views.parquet (:mod:`teeter.data.depthviews`)."""


def read_ledger(path: Path) -> list[dict[str, Any]]:
    """The complete lines of a ledger; a torn last line (a killed run) is cut off."""
    if not path.exists():
        return []
    rows, good = [], 0
    with path.open("rb") as f:
        for line in f:
            if not line.endswith(b"\n"):
                break
            try:
                row = json.loads(line)
            except json.JSONDecodeError:
                break
            if row["index"] != len(rows):
                break
            rows.append(row)
            good += len(line)
    if good != path.stat().st_size:
        with path.open("r+b") as f:
            f.truncate(good)
    return rows


def _differing(theirs: dict[str, Any], mine: dict[str, Any]) -> list[str]:
    """The keys (``tower.size_sigma`` for nested ones) whose values differ; a key that ``theirs``
    lacks (recorded by an older teeter) counts as holding today's default, but those of
    :data:`RECORDED_DEFAULTS`, which count as what a dataset made before them had (no masks, the
    legacy split)."""
    before = {k: old for k, (_, old) in RECORDED_DEFAULTS.items()}
    return differing(theirs, mine, json.loads(json.dumps(GenerateConfig(**before).identity())))


def _refuse_other(where: str, theirs: dict[str, Any], config: GenerateConfig, source: str) -> None:
    """DatasetError when the parameters recorded in ``source`` differ from ``config``'s.

    A dataset recorded without a camera was made by teeter 0.1, whose sampler record and lighting
    this version cannot reproduce, so it is never extended: its new pictures would not match."""
    if "camera" not in theirs:
        raise DatasetError(
            f"{where} was made by teeter 0.1 (no camera recorded, says {source}), whose pictures this "
            "version cannot match; choose another `out` for a new dataset"
        )
    diff = _differing(theirs, json.loads(json.dumps(config.identity())))
    if diff:
        raise DatasetError(
            f"{where} holds a dataset made with other parameters ({differ(diff)}, says {source}); "
            "rerun with the same arguments or choose another `out`"
        )


def _card_groups(where: str, card: Any, config: GenerateConfig) -> list[str]:
    """The groups of an existing dataset card, once its parameters are found to match."""
    if not (isinstance(card, dict) and str(card.get("made_by", "")).startswith("teeter")):
        raise DatasetError(f"{where}/dataset.json is not a teeter dataset card; choose another `out`")
    params = card.get("parameters")
    if not isinstance(params, dict) or not isinstance(params.get("groups"), list):
        raise DatasetError(f"{where}/dataset.json records no parameters; choose another `out`")
    theirs = {k: v for k, v in params.items() if k != "groups"}
    _refuse_other(where, theirs, config, "dataset.json")
    return list(params["groups"])


def _json_file(path: Path, what: str) -> Any:
    try:
        return json.loads(path.read_bytes())
    except (OSError, ValueError) as e:
        raise DatasetError(f"{path} cannot be read as {what}: {getattr(e, 'strerror', None) or e}") from None


def reader(folder: Path) -> Callable[[str], bytes | None]:
    """A reader of ``folder``'s files for :func:`teeter.data.genconfig.with_recorded`: a file's bytes, or
    None if there is none."""

    def read(rel: str) -> bytes | None:
        path = folder / rel
        return path.read_bytes() if path.is_file() else None

    return read


def existing_groups(out: Path, config: GenerateConfig) -> list[str]:
    """The groups already in the dataset folder ``out`` (none for a new or empty folder), after
    checking that it is a teeter dataset made with ``config``'s parameters. Reads only.

    A folder that holds anything but a teeter dataset is refused, and so is a dataset whose card
    (dataset.json) or ledger parameters (work/config.json) differ from ``config``: a folder is
    only ever resumed or extended with more groups, never overwritten."""
    if not out.exists():
        return []
    if not out.is_dir():
        raise DatasetError(f"cannot write to {out}: it is a file, not a folder")
    card, claim = out / "dataset.json", out / "work" / "config.json"
    if not card.exists() and not claim.exists():
        if any(out.iterdir()):
            raise DatasetError(
                f"{out} is not empty and holds no teeter dataset (no dataset.json or work/config.json); "
                "choose a new or empty `out`"
            )
        return []
    if claim.exists():
        _refuse_other(str(out), _json_file(claim, "teeter parameters"), config, "work/config.json")
    return _card_groups(str(out), _json_file(card, "a dataset card"), config) if card.exists() else []


def all_groups(config: GenerateConfig, have: list[str]) -> GenerateConfig:
    """``config`` with the groups already made first, in their order, then the new ones."""
    return replace(config, groups=tuple(dict.fromkeys([*have, *config.groups])))


def claim_folder(out: Path, config: GenerateConfig) -> None:
    """Make sure ``out`` can be written to, then record the parameters if it is new."""
    try:
        (out / "work").mkdir(parents=True, exist_ok=True)
        probe = out / "work" / f".probe-{os.getpid()}"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as e:
        raise DatasetError(f"cannot write to {out}: {e.strerror}") from None
    path = out / "work" / "config.json"
    if not path.exists():
        write_json(path, config.identity())


def _targets(config: GenerateConfig) -> tuple[int, int]:
    stable = config.per_group // 2
    return stable, config.per_group - stable


def wanted(rows: list[dict[str, Any]], config: GenerateConfig) -> tuple[int, int, int]:
    """(stable still wanted, unstable still wanted, accepted so far) after replaying ``rows``."""
    need_s, need_u = _targets(config)
    accepted = 0
    for row in rows:
        if row["accepted"] and accepted < config.per_group:
            accepted += 1
            if row["stable"]:
                need_s -= 1
            else:
                need_u -= 1
    return need_s, need_u, accepted


def accepts(stable: bool, need_s: int, need_u: int, accepted: int, config: GenerateConfig) -> bool:
    """Whether a candidate of this label is taken, given what :func:`wanted` says is still wanted."""
    if accepted >= config.per_group:
        return False
    if not config.balanced:
        return True
    return need_s > 0 if stable else need_u > 0


class Remote:
    """An fsspec URL that a dataset is written to: one whole object per file, so a reader never
    sees half a picture, and the index last."""

    def __init__(self, url: str) -> None:
        self.url = url.rstrip("/")
        try:
            self.fs, self.root = url_fs(self.url)
            self.fs.makedirs(self.root, exist_ok=True)
            self.fs.pipe_file(f"{self.root}/.teeter-probe", b"")
            self.fs.rm_file(f"{self.root}/.teeter-probe")
        except (ImportError, ValueError, OSError) as e:
            reason = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
            raise DatasetError(f"cannot write to {url}: {reason}") from None

    def put(self, rel: str, data: bytes) -> None:
        self.fs.pipe_file(f"{self.root}/{rel}", data)

    def get(self, rel: str) -> bytes:
        return self.fs.cat_file(f"{self.root}/{rel}")

    def read(self, rel: str) -> bytes | None:
        """:meth:`get`, or None if there is no file ``rel`` at the URL."""
        return self.get(rel) if self.fs.exists(f"{self.root}/{rel}") else None

    def existing_groups(self, config: GenerateConfig) -> list[str]:
        """:func:`existing_groups` for the URL: refuse one that holds anything but a teeter
        dataset made with ``config``'s parameters."""
        claim, card = f"{self.root}/work/config.json", f"{self.root}/dataset.json"
        if self.fs.exists(claim):
            _refuse_other(self.url, json.loads(self.fs.cat_file(claim)), config, "work/config.json")
        elif not self.fs.exists(card) and self.fs.ls(self.root, detail=False):
            raise DatasetError(
                f"{self.url} is not empty and holds no teeter dataset (no dataset.json or work/config.json); "
                "choose a new or empty `out`"
            )
        return (
            _card_groups(self.url, json.loads(self.fs.cat_file(card)), config) if self.fs.exists(card) else []
        )

    def pictures(self) -> set[str]:
        """The files under the picture folders (:data:`TREES`) at the URL, relative to it."""
        found = set()
        for sub in TREES:
            if self.fs.exists(f"{self.root}/{sub}"):
                found |= {p[len(self.root) + 1 :] for p in self.fs.find(f"{self.root}/{sub}")}
        return found

    def publish(self, local: Path) -> str:
        """Upload the ledgers, the card and then the index of the finished dataset in ``local``."""
        for path in sorted((local / "work").glob("*")):
            self.put(f"work/{path.name}", path.read_bytes())
        if (local / "views.parquet").exists():
            self.put("views.parquet", (local / "views.parquet").read_bytes())
        self.put("dataset.json", (local / "dataset.json").read_bytes())
        self.put("index.parquet", (local / "index.parquet").read_bytes())
        return f"{self.url}/index.parquet"


def claim_staging(local: Path, remote: Remote) -> None:
    """A staging folder serves one URL: refuse to resume another URL's ledgers."""
    path = local / "work" / "target.json"
    if path.exists():
        url = json.loads(path.read_text())["url"]
        if url != remote.url:
            raise DatasetError(f"staging folder {local} holds the ledgers of {url}; choose another `staging`")
    else:
        write_json(path, {"url": remote.url}, indent=None)


def sweep(local: Path, groups: tuple[str, ...]) -> None:
    """Remove the temp files a killed run left in a local dataset folder: beside the card and the
    index, among the ledgers, and among each group's pictures."""
    views = [p for p in (local / "views").glob("*/*") if p.is_dir()]
    trees = [local / sub for sub in (*FOLDERS.values(), VIEW_FOLDERS["depth_map"])] + views
    for folder in (local, local / "work", *(tree / g for tree in trees for g in groups)):
        sweep_temp(folder)


def local_pictures(local: Path) -> set[str]:
    """The files under the picture folders (:data:`TREES`) of a local dataset folder, relative to it."""
    return {p.relative_to(local).as_posix() for sub in TREES for p in (local / sub).rglob("*.png")}


def _paths(row: dict[str, Any]) -> list[str | None]:
    """The paths of every picture a ledger row records: the index's kinds, then its views'."""
    views = [v[k] for v in row.get("views") or [] for k in VIEW_PICTURES]
    return [row.get(k) for k in PICTURES] + views


def drop_missing(local: Path, config: GenerateConfig, have: set[str]) -> None:
    """Cut each ledger back to before its first accepted scene whose picture is not in ``have``
    (a wiped or half-copied bucket or folder), so that the run makes those scenes again."""
    for group in config.groups:
        path = local / "work" / f"{group}.jsonl"
        rows = read_ledger(path)
        gone = [
            i
            for i, r in enumerate(rows)
            if r["accepted"] and any(rel is not None and rel not in have for rel in _paths(r))
        ]
        if gone:
            lines = path.read_bytes().splitlines(keepends=True)
            atomic_write(path, b"".join(lines[: gone[0]]))
