"""Feedback after each answer (``create_study(feedback="video")``): the tower's fall, or its
stillness, played once the answer is stored, as in the classic intuitive-physics experiments.

Each trial's video is made when the study is created, from the dataset's stored trajectories (or
the labelling runs simulated again where it has none), at the study's picture size through the
dataset's camera, and kept beside its picture (``<scene_id>.mp4``). The app shows it on a page of
its own that a subject reaches only by answering: that page and the video itself are refused (404)
for a scene the subject has not answered, so no video can start before its answer is stored.
"""

from __future__ import annotations

import json
import sqlite3
from pathlib import Path
from typing import Any

import pandas as pd

from teeter.study.errors import StudyError

FEEDBACK = ("none", "video")
"""What a subject sees after each answer: nothing (the paper's study) or the tower's video."""


def check_feedback(feedback: str, picture_size: int) -> None:
    """StudyError unless ``feedback`` is one of :data:`FEEDBACK` and, for videos, the picture size
    is even (H.264) and PyAV is installed."""
    if feedback not in FEEDBACK:
        raise StudyError(f"`feedback` must be one of {', '.join(FEEDBACK)}, got {feedback!r}")
    if feedback == "video":
        from teeter.data.video import VideoError, _av

        if picture_size % 2:
            raise StudyError(f"video feedback needs an even `picture_size` (H.264), got {picture_size}")
        try:
            _av()
        except VideoError as e:
            raise StudyError(str(e)) from None


def write_videos(root: Path, rows: pd.DataFrame, out: Path, size: int, camera: Any, progress: bool) -> None:
    """One ``<scene_id>.mp4`` per scene of ``rows`` (indexed by scene id) in ``out``, from the
    dataset ``root``'s trajectories, drawn at ``size`` px through ``camera``."""
    from tqdm.auto import tqdm

    from teeter.data.trajectories import trajectories_for
    from teeter.data.video import scene_video
    from teeter.scene.tower import scene_from_dict

    trajs = trajectories_for(root, [str(s) for s in rows.index], progress=progress)
    bar = tqdm(
        rows.iterrows(), total=len(rows), desc=f"videos at {size} px", unit="video", disable=not progress
    )
    for sid, r in bar:
        scene = scene_from_dict(json.loads(r["scene"]), check=False)
        scene_video(scene, trajs[str(sid)], out / f"{sid}.mp4", size=size, camera=camera)


def video_file(scene_id: str) -> str:
    """A scene's video in the study's picture folder."""
    return f"{scene_id}.mp4"


def answered(con: sqlite3.Connection, subject_id: int, scene_id: str) -> sqlite3.Row | None:
    """The scene's row of ``scenes`` (its label) when the subject has answered it, else None."""
    return con.execute(
        "SELECT s.scene_id, s.stable FROM answers r JOIN scenes s ON s.scene_id = r.scene_id"
        " WHERE r.subject_id = ? AND r.scene_id = ?",
        (subject_id, scene_id),
    ).fetchone()
