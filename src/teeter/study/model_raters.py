"""Model raters: a model's answers to a study, kept apart from the subjects (docs/study.md)."""

from __future__ import annotations

import json
from contextlib import closing
from pathlib import Path

import pandas as pd

from teeter.judge.ratings import MODEL_PREFIX, rating_from_p_fall
from teeter.study.database import _MODEL_SCHEMA, _has_table, _now, _write, command_line, connect
from teeter.study.errors import StudyError


def add_model(db: str | Path, ratings: str | Path, *, command: str | None = None) -> tuple[str, int]:
    """Let a model answer the study: rate every distinct scene assigned to people once, from a
    baseline JSON (``teeter baseline ... --out FILE.json``) whose ``predictions`` give p_fall per scene,
    by the documented cut points (:data:`teeter.study.ratings.RATING_CUTS`). Stored in ``model_ratings``
    under a ``model:...`` rater name; returns (rater, ratings stored)."""
    from teeter.judge.baselines import ipe_ratings

    path = Path(ratings)
    if not path.is_file():
        raise StudyError(
            f"ratings {ratings} not found; write one with: teeter baseline ipe ... --out FILE.json"
        )
    try:
        data = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise StudyError(f"cannot read ratings {path} as JSON: {e}") from None
    preds = data.get("predictions") if isinstance(data, dict) else None
    if not isinstance(preds, list) or not preds:
        raise StudyError(f"{path} has no 'predictions'; give a JSON written by teeter baseline ... --out")
    try:
        by_id = {str(r["scene_id"]): float(r["p_fall"]) for r in preds}
    except (KeyError, TypeError, ValueError):
        raise StudyError(f"{path}: each prediction needs scene_id and a numeric p_fall") from None
    if not all(0.0 <= p <= 1.0 for p in by_id.values()):
        raise StudyError(f"{path}: p_fall must be numbers between 0 and 1")
    sigma = (data.get("parameters") or {}).get("sigma")
    name = str(data.get("model") or "")
    if sigma is None and not name.startswith(MODEL_PREFIX):
        raise StudyError(f"{path} names no model ('model: model:...') and no IPE sigma; not a baseline file")
    with closing(connect(db)) as con:
        assigned = [r[0] for r in con.execute("SELECT DISTINCT scene_id FROM assignments ORDER BY scene_id")]
        missing = [s for s in assigned if s not in by_id]
        if missing:
            raise StudyError(
                f"{path} has no prediction for {len(missing)} of the {len(assigned)} assigned scenes "
                f"(e.g. {missing[0]}); run the baseline on the study's dataset"
            )
        records = [{"scene_id": s, "p_fall": by_id[s]} for s in assigned]
        if sigma is not None:
            rated = ipe_ratings(records, float(sigma))
        else:
            rated = [{"scene_id": s, "rating": rating_from_p_fall(by_id[s]), "rater": name} for s in assigned]
        rater = rated[0]["rater"]
        con.executescript(_MODEL_SCHEMA)
        with _write(con):
            if con.execute("SELECT 1 FROM model_ratings WHERE rater = ? LIMIT 1", (rater,)).fetchone():
                raise StudyError(f"{db} already has ratings from {rater}; a rater is added once")
            now, cmd = _now(), command or command_line()
            con.executemany(
                "INSERT INTO model_ratings VALUES (?, ?, ?, ?, ?, ?, ?)",
                [
                    (rater, r["scene_id"], r["rating"], by_id[r["scene_id"]], str(path), cmd, now)
                    for r in rated
                ],
            )
    return rater, len(rated)


def model_ratings_frame(db: str | Path) -> pd.DataFrame:
    """Every model rater's answers (rater, scene_id, rating, p_fall, group, stable); empty for a study
    without any (also one made before model raters existed)."""
    cols = ["rater", "scene_id", "rating", "p_fall", "group", "stable"]
    with closing(connect(db)) as con:
        if not _has_table(con, "model_ratings"):
            return pd.DataFrame(columns=cols)
        rows = con.execute(
            "SELECT m.rater, m.scene_id, m.rating, m.p_fall, s.grp AS 'group', s.stable FROM model_ratings m"
            " JOIN scenes s ON s.scene_id = m.scene_id ORDER BY m.rater, m.scene_id"
        ).fetchall()
    df = pd.DataFrame([dict(r) for r in rows], columns=cols)
    df["stable"] = df["stable"].astype(bool)
    return df
