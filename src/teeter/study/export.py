"""What the experimenter reads out of a study while it runs or after: each subject's progress and
every answer as a table or a CSV file."""

from __future__ import annotations

from contextlib import closing
from dataclasses import dataclass
from pathlib import Path

import pandas as pd

from teeter.base.files import atomic_path
from teeter.study.database import CLICK_COLUMNS, _has_table, connect
from teeter.study.errors import StudyError


@dataclass(frozen=True)
class SubjectStatus:
    """One subject's progress for the experimenter: ``answered`` of ``assigned``, first and last answer
    times (UTC ISO 8601, None before the first answer)."""

    id: int
    token: str
    answered: int
    assigned: int
    first_answer: str | None
    last_answer: str | None

    @property
    def url_path(self) -> str:
        return f"/s/{self.token}"


def study_status(db: str | Path) -> list[SubjectStatus]:
    """Every subject's progress, by subject id (read-only: safe while the study is being served)."""
    with closing(connect(db)) as con:
        rows = con.execute(
            "SELECT s.id, s.token,"
            " (SELECT COUNT(*) FROM assignments a WHERE a.subject_id = s.id) AS assigned,"
            " COUNT(r.scene_id) AS answered, MIN(r.answered_at) AS first, MAX(r.answered_at) AS last"
            " FROM subjects s LEFT JOIN answers r ON r.subject_id = s.id GROUP BY s.id ORDER BY s.id"
        ).fetchall()
    return [
        SubjectStatus(r["id"], r["token"], r["answered"], r["assigned"], r["first"], r["last"]) for r in rows
    ]


EXPORT_COLUMNS = [
    "subject",
    "position",
    "scene_id",
    "group",
    "n_blocks",
    "depth",
    "sizes",
    "stable",
    "height",
    "rating",
    "response_ms",
    "answered_at",
    "image",
    *CLICK_COLUMNS,
    "first_blocks",
    "top_block",
]
"""The export's columns. The last six belong to the first-block question: the pixel clicked, the
block under it (-1: the background or ground) and the time from rating to click, empty where no
click was given; the block(s) that moved first (JSON list, ``[]`` for a tower that stands) and the
top block, empty in a study that does not ask."""


def ratings_frame(db: str | Path) -> pd.DataFrame:
    """Every answer given so far, one row each, with the scene's parameters and label (and, for
    the first-block question, the click and the scene's first and top blocks)."""
    with closing(connect(db)) as con:
        have = {r["name"] for r in con.execute("PRAGMA table_info(answers)")}
        clicks = ", ".join(f"r.{c}" if c in have else f"NULL AS {c}" for c in CLICK_COLUMNS)
        blocks = _has_table(con, "scene_blocks")
        rows = con.execute(
            "SELECT r.subject_id AS subject, a.position, r.scene_id, s.grp AS 'group', s.n_blocks, s.depth,"
            f" s.sizes, s.stable, s.height, r.rating, r.response_ms, r.answered_at, s.image, {clicks},"
            + (" b.first_blocks, b.top_block" if blocks else " NULL AS first_blocks, NULL AS top_block")
            + " FROM answers r JOIN assignments a ON a.subject_id = r.subject_id AND a.scene_id = r.scene_id"
            " JOIN scenes s ON s.scene_id = r.scene_id"
            + (" LEFT JOIN scene_blocks b ON b.scene_id = r.scene_id" if blocks else "")
            + " ORDER BY r.subject_id, a.position"
        ).fetchall()
    df = pd.DataFrame([dict(r) for r in rows], columns=EXPORT_COLUMNS)
    df["stable"] = df["stable"].astype(bool)
    for col in ("response_ms", *CLICK_COLUMNS, "top_block"):
        df[col] = df[col].astype("Int64")
    return df


def export_csv(db: str | Path, out: str | Path) -> tuple[Path, int]:
    """Write the answers to ``out`` as CSV (atomically) and return (path, number of answers)."""
    df = ratings_frame(db)
    out = Path(out)
    if out.is_dir():
        raise StudyError(f"`out` {out} is a folder; give a CSV file name like {out / 'ratings.csv'}")
    try:
        with atomic_path(out) as tmp:
            df.to_csv(tmp, index=False)
    except OSError as e:
        raise StudyError(f"cannot write {out}: {e.strerror or e}") from None
    return out, len(df)
