"""The study file: one SQLite file (WAL mode) per study (docs/study.md): its schema, opening it,
writing to it in one transaction and reading what was recorded at creation.

It holds the scenes shown (with their labels, which only the researcher's commands read), one
private token per subject, each subject's fixed order of scenes, the answers (subject, scene,
rating 1..5, response time in ms and a UTC timestamp, written the moment a participant gives
them; in a study that asks which block falls first, also the pixel clicked and the block under
it), each scene's block-id mask and first block to move (for that question) and, apart from the
subjects, the answers of model raters.
"""

from __future__ import annotations

import json
import shlex
import sqlite3
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

from teeter.study.errors import StudyError

_SCHEMA = """
CREATE TABLE study (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE scenes (
    scene_id TEXT PRIMARY KEY, grp TEXT NOT NULL, n_blocks INTEGER NOT NULL, depth TEXT NOT NULL,
    sizes TEXT NOT NULL, stable INTEGER NOT NULL, height REAL, image TEXT NOT NULL
);
CREATE TABLE subjects (id INTEGER PRIMARY KEY, token TEXT NOT NULL UNIQUE);
CREATE TABLE assignments (
    subject_id INTEGER NOT NULL REFERENCES subjects(id), position INTEGER NOT NULL,
    scene_id TEXT NOT NULL REFERENCES scenes(scene_id),
    PRIMARY KEY (subject_id, position), UNIQUE (subject_id, scene_id)
);
CREATE TABLE answers (
    subject_id INTEGER NOT NULL, scene_id TEXT NOT NULL,
    rating INTEGER NOT NULL CHECK (rating BETWEEN 1 AND 5),
    response_ms INTEGER CHECK (response_ms IS NULL OR response_ms >= 0),
    answered_at TEXT NOT NULL,
    click_x INTEGER CHECK (click_x IS NULL OR click_x >= 0),
    click_y INTEGER CHECK (click_y IS NULL OR click_y >= 0),
    click_block INTEGER CHECK (click_block IS NULL OR click_block >= -1),
    click_ms INTEGER CHECK (click_ms IS NULL OR click_ms >= 0),
    PRIMARY KEY (subject_id, scene_id),
    FOREIGN KEY (subject_id, scene_id) REFERENCES assignments(subject_id, scene_id)
);
CREATE TABLE scene_blocks (
    scene_id TEXT PRIMARY KEY REFERENCES scenes(scene_id), mask BLOB NOT NULL,
    first_blocks TEXT NOT NULL, top_block INTEGER NOT NULL
);
"""
CLICK_COLUMNS = ("click_x", "click_y", "click_block", "click_ms")
"""The first-block question's columns of ``answers``; a study file made before it has none of them
(and no ``scene_blocks``), never asks the question and is read with these empty."""
_MODEL_SCHEMA = """
CREATE TABLE IF NOT EXISTS model_ratings (
    rater TEXT NOT NULL CHECK (rater LIKE 'model:%'),
    scene_id TEXT NOT NULL REFERENCES scenes(scene_id),
    rating INTEGER NOT NULL CHECK (rating BETWEEN 1 AND 5),
    p_fall REAL NOT NULL, source TEXT NOT NULL, command TEXT NOT NULL, added_at TEXT NOT NULL,
    PRIMARY KEY (rater, scene_id)
);
"""
"""Model raters live apart from ``subjects``: they have no token, so never a participant link, and are
never counted as subjects. Created on first use, so study files made before it still open."""


def connect(db: str | Path) -> sqlite3.Connection:
    """A connection to an existing study file (foreign keys on, waits up to 30 s for a writer)."""
    path = Path(db)
    if not path.is_file():
        raise StudyError(f"no study at {db}; make one with: teeter study create --data DIR --db {db}")
    con = sqlite3.connect(path, timeout=30, isolation_level=None, check_same_thread=False)
    con.row_factory = sqlite3.Row
    try:
        con.execute("PRAGMA foreign_keys = ON")
        con.execute("PRAGMA synchronous = FULL")
        con.execute("SELECT value FROM study WHERE key = 'teeter_study'").fetchone()
    except sqlite3.DatabaseError:
        con.close()
        raise StudyError(f"{db} is not a teeter study database") from None
    return con


@contextmanager
def _write(con: sqlite3.Connection) -> Iterator[sqlite3.Connection]:
    con.execute("BEGIN IMMEDIATE")
    try:
        yield con
    except BaseException:
        con.execute("ROLLBACK")
        raise
    con.execute("COMMIT")


def study_meta(con: sqlite3.Connection) -> dict[str, Any]:
    """The parameters and provenance recorded when the study was created."""
    return {r["key"]: json.loads(r["value"]) for r in con.execute("SELECT key, value FROM study")}


def _has_table(con: sqlite3.Connection, name: str) -> bool:
    return bool(
        con.execute("SELECT 1 FROM sqlite_master WHERE type = 'table' AND name = ?", (name,)).fetchone()
    )


def _now() -> str:
    return datetime.now(timezone.utc).isoformat(timespec="milliseconds")


def command_line() -> str:
    return "teeter " + " ".join(shlex.quote(a) for a in sys.argv[1:])
