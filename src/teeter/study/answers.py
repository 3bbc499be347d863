"""What a participant may read and write: where a subject stands, their pictures, and one answer
(with the first-block click) stored in its own transaction or refused with nothing stored."""

from __future__ import annotations

import io
import re
import sqlite3
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from teeter.study.database import CLICK_COLUMNS, _now, _write, study_meta
from teeter.study.errors import AnswerRejected
from teeter.study.ratings import FIRST_BLOCK_RATINGS


@dataclass(frozen=True)
class Progress:
    """Where a subject stands: ``answered`` of ``total`` done, ``scene_id`` next (None when done)."""

    subject_id: int
    answered: int
    total: int
    scene_id: str | None


def _subject(con: sqlite3.Connection, token: str) -> int:
    row = con.execute("SELECT id FROM subjects WHERE token = ?", (token,)).fetchone()
    if row is None:
        raise AnswerRejected(404, "unknown study link; check the address you were given")
    return int(row["id"])


def progress(con: sqlite3.Connection, token: str) -> Progress:
    """The subject's position in their fixed order: the first scene not yet answered."""
    sid = _subject(con, token)
    total = con.execute("SELECT COUNT(*) FROM assignments WHERE subject_id = ?", (sid,)).fetchone()[0]
    answered = con.execute("SELECT COUNT(*) FROM answers WHERE subject_id = ?", (sid,)).fetchone()[0]
    row = con.execute(
        "SELECT a.scene_id FROM assignments a LEFT JOIN answers r"
        " ON r.subject_id = a.subject_id AND r.scene_id = a.scene_id"
        " WHERE a.subject_id = ? AND r.scene_id IS NULL ORDER BY a.position LIMIT 1",
        (sid,),
    ).fetchone()
    return Progress(sid, int(answered), int(total), row["scene_id"] if row else None)


def _parse_rating(value: Any) -> int:
    text = str(value).strip() if value is not None else ""
    if text not in {"1", "2", "3", "4", "5"}:
        raise AnswerRejected(400, f"rating must be one of 1, 2, 3, 4, 5, got {text!r}")
    return int(text)


_WHOLE = re.compile(r"[0-9]{1,10}")


def _parse_ms(value: Any, name: str = "response_ms") -> int | None:
    text = str(value).strip() if value is not None else ""
    if text == "":
        return None
    if not _WHOLE.fullmatch(text):
        raise AnswerRejected(400, f"{name} must be a whole number of milliseconds, got {text!r}")
    return int(text)


@dataclass(frozen=True)
class Click:
    """Where a participant clicked on the picture for "the block you think will fall first": the
    pixel (``x`` right, ``y`` down from the top-left corner, in the picture's own pixels) and the
    time from the rating to the click."""

    x: Any
    y: Any
    ms: Any = None

    def given(self) -> bool:
        return any(str(v).strip() for v in (self.x, self.y) if v is not None)


def _click_block(
    con: sqlite3.Connection, scene: str, rating: int, click: Click
) -> tuple[int, int, int, int | None]:
    """(x, y, block under the pixel or -1 for none, ms) of a click, checked against the study's
    question and the scene's block-id mask; :class:`AnswerRejected` (400) when it cannot be stored."""
    from PIL import Image

    meta = study_meta(con)
    if not meta.get("ask_first_block"):
        raise AnswerRejected(400, "this study does not ask which block falls first; send no click_x, click_y")
    asked = meta.get("first_block_ratings", list(FIRST_BLOCK_RATINGS))
    if rating not in asked:
        raise AnswerRejected(
            400,
            f"the first block is asked only after a rating of {' or '.join(map(str, asked))}, got {rating}",
        )
    row = con.execute("SELECT mask FROM scene_blocks WHERE scene_id = ?", (scene,)).fetchone()
    if row is None:
        raise AnswerRejected(404, "this scene has no block mask, so a click on it cannot be stored")
    mask = np.asarray(Image.open(io.BytesIO(row["mask"])))
    h, w = mask.shape
    xy = []
    for name, value, n in (("click_x", click.x, w), ("click_y", click.y, h)):
        text = str(value).strip() if value is not None else ""
        if not _WHOLE.fullmatch(text) or int(text) >= n:
            raise AnswerRejected(
                400,
                f"{name} must be a whole pixel number from 0 to {n - 1} (inside the picture), got {text!r}",
            )
        xy.append(int(text))
    x, y = xy
    return x, y, int(mask[y, x]) - 1, _parse_ms(click.ms, "click_ms")


def record_answer(
    con: sqlite3.Connection,
    token: str,
    scene_id: Any,
    rating: Any,
    response_ms: Any = None,
    pictures: Pictures | None = None,
    click: Click | None = None,
) -> Progress:
    """Store one answer in its own transaction, or raise :class:`AnswerRejected` and store nothing.

    Only the subject's next unanswered scene can be answered, once: an unknown or unassigned
    scene is 404, as is one whose picture is not among ``pictures`` (so never seen), a repeated
    or out-of-order answer 409, a bad rating or time 400. A ``click`` (the first-block question)
    is stored with the block under its pixel; it is 400 in a study that does not ask, after a
    rating the question does not follow, or outside the picture. No click (skipped) is fine."""
    with _write(con):
        before = progress(con, token)
        value = _parse_rating(rating)
        ms = _parse_ms(response_ms)
        scene = str(scene_id or "")
        assigned = con.execute(
            "SELECT 1 FROM assignments WHERE subject_id = ? AND scene_id = ?", (before.subject_id, scene)
        ).fetchone()
        if assigned is None:
            raise AnswerRejected(404, f"scene {scene!r} is not part of your session")
        done = con.execute(
            "SELECT 1 FROM answers WHERE subject_id = ? AND scene_id = ?", (before.subject_id, scene)
        ).fetchone()
        if done is not None:
            raise AnswerRejected(409, "this image has already been rated; each image is rated once")
        if scene != before.scene_id:
            raise AnswerRejected(409, "this is not the image you are on; reload the page to continue")
        if pictures is not None and pictures.path(scene) is None:
            raise AnswerRejected(404, "the picture of this scene is missing, so its answer is not stored")
        row = (before.subject_id, scene, value, ms, _now())
        if click is not None and click.given():
            con.execute(
                "INSERT INTO answers (subject_id, scene_id, rating, response_ms, answered_at,"
                f" {', '.join(CLICK_COLUMNS)}) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?)",
                (*row, *_click_block(con, scene, value, click)),
            )
        else:
            con.execute(
                "INSERT INTO answers (subject_id, scene_id, rating, response_ms, answered_at)"
                " VALUES (?, ?, ?, ?, ?)",
                row,
            )
    return progress(con, token)


@dataclass(frozen=True)
class Pictures:
    """Where a study's pictures are: the folder ``root`` (resolved once, so that links inside it,
    such as a dataset whose ``images/`` lives on another disk, are followed) and each scene's file
    relative to it, as written by :func:`create_study` (never taken from a request)."""

    root: Path
    files: dict[str, str]

    def path(self, scene_id: str) -> Path | None:
        """The scene's picture, or None when the study has none or its file is not there."""
        rel = self.files.get(scene_id)
        if rel is None or Path(rel).is_absolute() or ".." in Path(rel).parts:
            return None
        path = self.root / rel
        return path if path.is_file() else None

    def missing(self) -> list[str]:
        """The files (relative to ``root``) that are not there, in scene order."""
        return [self.files[s] for s in sorted(self.files) if self.path(s) is None]


def study_pictures(con: sqlite3.Connection, db: str | Path, data: str | Path | None = None) -> Pictures:
    """The pictures a study shows: its picture folder beside ``db`` (:func:`pictures_folder`), or,
    for a study made before studies had one, the dataset's own pictures (``data`` overrides the
    dataset folder recorded at creation)."""
    meta = study_meta(con)
    scenes = con.execute("SELECT scene_id, image FROM scenes ORDER BY scene_id").fetchall()
    if "pictures" in meta:
        root = Path(db).parent / meta["pictures"]
        return Pictures(root.resolve(), {r["scene_id"]: f"{r['scene_id']}.png" for r in scenes})
    return Pictures(Path(data or meta["data"]).resolve(), {r["scene_id"]: r["image"] for r in scenes})


def image_path(con: sqlite3.Connection, token: str, scene_id: str, pictures: Pictures) -> Path:
    """The picture of a scene assigned to this subject, found by id in the study (never by a path
    taken from the request) under the study's picture folder."""
    sid = _subject(con, token)
    row = con.execute(
        "SELECT 1 FROM assignments WHERE subject_id = ? AND scene_id = ?", (sid, scene_id)
    ).fetchone()
    if row is None:
        raise AnswerRejected(404, "no such image in your session")
    path = pictures.path(scene_id)
    if path is None:
        raise AnswerRejected(404, "image file missing from the study")
    return path
