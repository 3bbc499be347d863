"""Creating a study: each subject's scenes and token, the study's own pictures (and, for the
first-block question, each scene's block mask), all written at once so that a failed or killed
create leaves nothing a rerun trips over (docs/study.md)."""

from __future__ import annotations

import json
import secrets
import shutil
import sqlite3
import sys
from collections.abc import Iterator
from contextlib import closing, contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from teeter import __version__
from teeter.base.files import atomic_path, process_alive
from teeter.scene.tower import GROUP_NAMES
from teeter.study.database import _MODEL_SCHEMA, _SCHEMA, _now, command_line, connect
from teeter.study.errors import StudyError
from teeter.study.feedback import check_feedback, write_videos
from teeter.study.ratings import FIRST_BLOCK_RATINGS


@dataclass(frozen=True)
class Subject:
    id: int
    token: str

    @property
    def url_path(self) -> str:
        return f"/s/{self.token}"


def sample_assignments(test: pd.DataFrame, subjects: int, per_group: int, seed: int) -> list[list[str]]:
    """Each subject's scene ids in showing order: ``per_group`` test scenes of every group present,
    half stable and half unstable where the group has enough of each (an odd one goes to a random
    side), shuffled. The same (test split, subjects, per_group, seed) gives the same lists."""
    if subjects < 1 or per_group < 1:
        raise StudyError(f"subjects and per_group must be at least 1, got {subjects} and {per_group}")
    present = set(test["group"])
    groups = [g for g in GROUP_NAMES if g in present]
    if not groups:
        raise StudyError("the dataset has no test-split scenes to show")
    pools: dict[str, tuple[list[str], list[str]]] = {}
    for g in groups:
        rows = test[test["group"] == g].sort_values("scene_id")
        if len(rows) < per_group:
            raise StudyError(
                f"group {g} has {len(rows)} test scenes, fewer than `per_group={per_group}`; "
                f"use `per_group={len(rows)}` or less, or a larger dataset"
            )
        stable = rows[rows["stable"].astype(bool)]["scene_id"].tolist()
        unstable = rows[~rows["stable"].astype(bool)]["scene_id"].tolist()
        pools[g] = (stable, unstable)
    rng = np.random.default_rng([seed, 0x5717D])
    out: list[list[str]] = []
    for _ in range(subjects):
        chosen: list[str] = []
        for g in groups:
            stable, unstable = pools[g]
            n_stable = per_group // 2 + (int(rng.integers(2)) if per_group % 2 else 0)
            n_stable = min(n_stable, len(stable))
            n_unstable = min(per_group - n_stable, len(unstable))
            n_stable = per_group - n_unstable
            chosen += [str(s) for s in rng.choice(stable, n_stable, replace=False)] if n_stable else []
            chosen += [str(s) for s in rng.choice(unstable, n_unstable, replace=False)] if n_unstable else []
        out.append([chosen[i] for i in rng.permutation(len(chosen))])
    return out


PAPER_PER_GROUP = 6
"""Images per group per subject in the paper's study, the ``per_group`` used when it is left out and
every group's test split holds that many."""

PICTURE_SIZE = 512
"""The side in px of the pictures participants see (re-rendered from the stored geometry)."""


def fitting_per_group(test: pd.DataFrame) -> int:
    """The largest ``per_group`` the test split allows: the test scenes of its smallest group."""
    counts = test["group"].value_counts()
    return int(counts.min()) if len(counts) else 0


def pictures_folder(db: str | Path) -> Path:
    """The folder beside the study file that holds the pictures participants see: ``<db stem>-pictures``."""
    db = Path(db)
    return db.with_name(f"{db.stem}-pictures")


def create_study(
    data: str | Path,
    db: str | Path,
    *,
    subjects: int = 8,
    per_group: int | None = None,
    seed: int = 0,
    picture_size: int = PICTURE_SIZE,
    ask_first_block: bool = False,
    progress: bool = False,
    command: str | None = None,
    verify: str = "fast",
    feedback: str = "none",
) -> list[Subject]:
    """Write a new study file ``db`` for ``data``'s test split and return its subjects.

    ``per_group`` left out is the paper's 6, or fewer when a group's test split is smaller. The
    pictures of the chosen scenes go into :func:`pictures_folder` at ``picture_size`` px: copied
    when the dataset was made at that size, otherwise rendered again from the geometry in the
    index (with the dataset's camera), so nobody sees a small picture
    scaled up. ``ask_first_block`` adds the question "click the block you think will fall first"
    after a rating of :data:`~teeter.study.ratings.FIRST_BLOCK_RATINGS`: each scene's block-id mask
    is rendered at ``picture_size`` with the same camera and kept in the study file (so a click's
    pixel names a block), beside the block(s) that moved first by the index's ``first_exceeded`` and
    the top block (the baseline). The scene orders follow from the seed; the tokens come from
    :mod:`secrets` and cannot be guessed (nor reproduced). The dataset is checked against its
    checksums first (``verify`` "fast" or "full", :func:`teeter.data.verify.require_verified`), so a
    missing or changed picture is named before anything is made. ``feedback="video"`` shows each
    scene's fall (or stillness) after its answer is stored (:mod:`teeter.study.feedback`): the
    videos are made now, at ``picture_size`` (even), from the dataset's trajectories or its
    labelling runs simulated again. Nothing is written before every
    check has passed, the pictures are made in a hidden folder and the study file under a temporary
    name, both moved into place at the end, and a failed create leaves neither behind; one killed
    part-way (``kill -9``) leaves them for its rerun to remove (:func:`_clear_interrupted`). An
    existing ``db`` or picture folder is never overwritten."""
    from teeter.data.dataset import is_url, load_card, load_index
    from teeter.data.verify import require_verified

    if is_url(data):
        raise StudyError(
            f"a study is made from a local dataset folder, not {data}; copy the dataset down first"
        )
    db = Path(db)
    pictures = pictures_folder(db)
    if db.exists():
        raise StudyError(f"{db} already exists; a study is never overwritten, choose another `db`")
    _clear_interrupted(db)
    if pictures.exists():
        raise StudyError(
            f"{pictures} already exists (it would hold the study's pictures); move it or choose another `db`"
        )
    if not 16 <= picture_size <= 2048:
        raise StudyError(f"`picture_size` must be 16 to 2048 px, got {picture_size}")
    check_feedback(feedback, picture_size)
    root = Path(data).resolve()
    require_verified(root, full=verify)
    index = load_index(root)
    test = index[index["split"] == "test"]
    if per_group is None:
        per_group = min(PAPER_PER_GROUP, fitting_per_group(test)) or PAPER_PER_GROUP
    orders = sample_assignments(test, subjects, per_group, seed)
    used = sorted({s for order in orders for s in order})
    rows = test.set_index("scene_id").loc[used]
    if ask_first_block and "first_exceeded" not in rows.columns:
        raise StudyError(
            f"{root}'s index has no per-block first_exceeded column, which the first-block question is "
            "scored by; make the dataset again with this teeter's generate, or leave out `ask_first_block`"
        )
    card = load_card(root)
    params = card.get("parameters", {})
    render_kw = _render_options(params)
    meta = {
        "teeter_study": 1,
        "teeter_version": __version__,
        "created_at": _now(),
        "data": str(root),
        "dataset_seed": params.get("seed"),
        "dataset_command": card.get("command"),
        "subjects": subjects,
        "per_group": per_group,
        "seed": seed,
        "groups": [g for g in GROUP_NAMES if g in set(test["group"])],
        "pictures": pictures.name,
        "picture_size": picture_size,
        "pictures_made": "copied" if params.get("size") == picture_size else "rendered",
        "camera": params.get("camera"),
        "ask_first_block": bool(ask_first_block),
        "first_block_ratings": list(FIRST_BLOCK_RATINGS) if ask_first_block else [],
        "feedback": feedback,
        "command": command or command_line(),
        "python": sys.version.split()[0],
    }
    tokens = [secrets.token_urlsafe(18) for _ in orders]
    partial = _partial_folder(db)
    try:
        masks = _write_pictures(
            root,
            rows,
            partial,
            picture_size,
            meta["pictures_made"] == "copied",
            render_kw,
            progress,
            masks=ask_first_block,
        )
        if feedback == "video":
            write_videos(root, rows, partial, picture_size, render_kw["camera"], progress)
        _write_db(db, meta, rows, tokens, orders, masks, before_rename=lambda: partial.rename(pictures))
        (pictures / INCOMPLETE).unlink()
    except BaseException as e:
        shutil.rmtree(partial, ignore_errors=True)
        if not db.exists() and (pictures / INCOMPLETE).exists():
            shutil.rmtree(pictures, ignore_errors=True)
        if isinstance(e, OSError):
            where = getattr(e, "filename", None) or db
            raise StudyError(f"cannot write the study {db}: {where}: {e.strerror or e}") from None
        raise
    return [Subject(i, t) for i, t in enumerate(tokens, start=1)]


INCOMPLETE = ".teeter-study-incomplete"
"""The file in a picture folder that ``create_study`` is still filling; removed once the study
file is in place, so a folder holding it beside no study file is a killed create's."""


def _partial_folder(db: Path) -> Path:
    """Where ``create_study`` fills the picture folder before it is renamed into place."""
    return db.with_name(f".{pictures_folder(db).name}.partial")


def _clear_interrupted(db: Path) -> None:
    """Remove what a ``create_study`` of ``db`` killed part-way (``kill -9``) left behind, so that
    its rerun starts afresh: the picture folder it was filling, a picture folder renamed into
    place just before the study file could be, and the temporary study file of a process that is
    gone. Called only while ``db`` does not exist."""
    shutil.rmtree(_partial_folder(db), ignore_errors=True)
    pictures = pictures_folder(db)
    if (pictures / INCOMPLETE).is_file():
        shutil.rmtree(pictures, ignore_errors=True)
    for tmp in db.parent.glob(f".{db.name}.*.tmp*"):
        pid = tmp.name[len(db.name) + 2 :].split(".")[0]
        if pid.isdigit() and not process_alive(int(pid)):
            tmp.unlink(missing_ok=True)


def _render_options(params: dict[str, Any]) -> dict[str, Any]:
    """``camera=`` for :func:`teeter.rendering.renderer.render`: the dataset card's camera, or the camera of
    datasets made before cameras were a parameter."""
    from teeter.data.rerender import LEGACY_CAMERA
    from teeter.scene.camera import Camera

    return {"camera": Camera(**params.get("camera", LEGACY_CAMERA))}


def _write_pictures(
    root: Path,
    rows: pd.DataFrame,
    out: Path,
    size: int,
    copy: bool,
    render_kw: dict[str, Any],
    progress: bool,
    masks: bool = False,
) -> dict[str, bytes]:
    """One ``<scene_id>.png`` per scene of ``rows`` in the new folder ``out``; with ``masks``, each
    scene's block-id mask PNG (:meth:`teeter.rendering.renderer.Rendering.mask_png`) of the same rendering
    (rendered for the mask alone where the picture is copied), by scene id."""
    from tqdm.auto import tqdm

    from teeter.base.files import atomic_write
    from teeter.rendering.renderer import render
    from teeter.scene.tower import scene_from_dict

    out.mkdir(parents=True)
    (out / INCOMPLETE).write_bytes(b"")
    desc = "copy pictures" if copy else f"render pictures at {size} px"
    desc += f", render block masks at {size} px" if masks and copy else ""
    made: dict[str, bytes] = {}
    for sid, r in tqdm(rows.iterrows(), total=len(rows), desc=desc, unit="picture", disable=not progress):
        drawn = None
        if masks or not copy:
            drawn = render(scene_from_dict(json.loads(r["scene"]), check=False), size, **render_kw)
        if copy or drawn is None:
            atomic_write(out / f"{sid}.png", (root / r["image"]).read_bytes())
        else:
            atomic_write(out / f"{sid}.png", drawn.png())
        if masks and drawn is not None:
            made[str(sid)] = drawn.mask_png()
    return made


def _write_db(
    db: Path,
    meta: dict[str, Any],
    rows: pd.DataFrame,
    tokens: list[str],
    orders: list[list[str]],
    masks: dict[str, bytes],
    before_rename: Any = None,
) -> None:
    """Write the study file under a temporary name, call ``before_rename`` (once it is complete)
    and move it into place."""
    with atomic_path(db) as tmp, _sidecars(tmp):
        with closing(sqlite3.connect(tmp, isolation_level=None)) as con:
            con.execute("PRAGMA journal_mode = WAL")
            con.executescript(_SCHEMA + _MODEL_SCHEMA)
            con.execute("BEGIN")
            con.executemany("INSERT INTO study VALUES (?, ?)", [(k, json.dumps(v)) for k, v in meta.items()])
            con.executemany(
                "INSERT INTO scenes VALUES (?, ?, ?, ?, ?, ?, ?, ?)",
                [
                    (
                        sid,
                        r["group"],
                        int(r["n_blocks"]),
                        r["depth"],
                        r["sizes"],
                        int(bool(r["stable"])),
                        float(r["height"]) if "height" in r else None,
                        r["image"],
                    )
                    for sid, r in rows.iterrows()
                ],
            )
            con.executemany(
                "INSERT INTO scene_blocks VALUES (?, ?, ?, ?)",
                [(sid, mask, *_first_and_top(rows.loc[sid])) for sid, mask in masks.items()],
            )
            for i, (token, order) in enumerate(zip(tokens, orders, strict=True), start=1):
                con.execute("INSERT INTO subjects VALUES (?, ?)", (i, token))
                con.executemany(
                    "INSERT INTO assignments VALUES (?, ?, ?)", [(i, k, s) for k, s in enumerate(order)]
                )
            con.execute("COMMIT")
        if before_rename is not None:
            before_rename()


def _first_and_top(row: pd.Series) -> tuple[str, int]:
    """A scene's first block(s) to move (JSON list, empty when it stands) and its top block."""
    from teeter.judge.scoring import top_block
    from teeter.physics.simulation import first_moved
    from teeter.scene.tower import scene_from_dict

    first = first_moved(list(row["first_exceeded"]) if row["first_exceeded"] is not None else [])
    return json.dumps(first), top_block(scene_from_dict(json.loads(row["scene"]), check=False))


@contextmanager
def _sidecars(tmp: Path) -> Iterator[None]:
    """Remove SQLite's -wal and -shm files of a temporary database however the block ends."""
    try:
        yield
    finally:
        for p in (Path(f"{tmp}-wal"), Path(f"{tmp}-shm")):
            p.unlink(missing_ok=True)


def subjects_of(db: str | Path) -> list[Subject]:
    with closing(connect(db)) as con:
        return [
            Subject(r["id"], r["token"]) for r in con.execute("SELECT id, token FROM subjects ORDER BY id")
        ]
