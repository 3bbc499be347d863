"""Video feedback in the study (``--feedback video``): each trial's video is made at create time,
and the app serves a scene's feedback page and video only once the subject's answer is stored."""

from __future__ import annotations

import sqlite3
import subprocess
import sys
from pathlib import Path

import pytest

from conftest import Server, order, study_data
from teeter.study import create_study

av = pytest.importorskip("av")
pytestmark = pytest.mark.slow  # a generated dataset or study shared by the module: 3-5 s to make


@pytest.fixture(scope="module")
def study(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list]:
    """A study of a dataset without trajectories, so its videos come from simulating again."""
    data = study_data(tmp_path_factory)
    assert not (data / "trajectories.parquet").exists()
    db = tmp_path_factory.mktemp("feedback") / "study.sqlite"
    return db, create_study(data, db, subjects=1, per_group=2, picture_size=48, feedback="video")


def frames(path: Path) -> list:
    with av.open(str(path)) as container:
        return [f.to_ndarray(format="rgb24") for f in container.decode(container.streams.video[0])]


def test_create_makes_one_video_per_shown_scene_at_the_picture_size(study) -> None:
    db, subjects = study
    folder = db.with_name(f"{db.stem}-pictures")
    scenes = order(db, subjects[0].id)
    assert sorted(p.name for p in folder.glob("*.mp4")) == sorted(f"{s}.mp4" for s in scenes)
    for s in scenes:
        got = frames(folder / f"{s}.mp4")
        assert len(got) == 61 and got[0].shape == (48, 48, 3)


def test_feedback_page_and_video_are_refused_until_the_answer_is_stored(study) -> None:
    db, subjects = study
    s = subjects[0]
    first, second = order(db, s.id)[:2]
    server = Server(db)
    try:
        for path in (f"/feedback/{first}", f"/video/{first}", f"/video/{second}"):
            assert server.request("GET", s.url_path + path)[0] == 404, path
        status, _ = server.request("POST", s.url_path + "/answer", {"scene_id": first, "rating": "2"})
        assert status == 303
        with sqlite3.connect(db) as con:
            assert con.execute("SELECT rating FROM answers WHERE scene_id = ?", (first,)).fetchall() == [(2,)]
        status, body = server.request("GET", s.url_path + f"/feedback/{first}")
        assert status == 200 and f'src="{s.url_path}/video/{first}"'.encode() in body
        status, body = server.request("GET", s.url_path + f"/video/{first}")
        assert status == 200 and body == (db.with_name(f"{db.stem}-pictures") / f"{first}.mp4").read_bytes()
        assert server.request("GET", s.url_path + f"/video/{second}")[0] == 404
    finally:
        server.stop()


def test_feedback_is_off_by_default_and_bad_values_write_nothing(tmp_path_factory, tmp_path) -> None:
    data = study_data(tmp_path_factory)
    plain = tmp_path / "plain.sqlite"
    create_study(data, plain, subjects=1, per_group=1, picture_size=32)
    assert not list(plain.with_name("plain-pictures").glob("*.mp4"))
    for extra, words in ((["--feedback", "sound"], "invalid choice"), (["--picture-size", "33"], "even")):
        db = tmp_path / "bad.sqlite"
        done = subprocess.run(
            [sys.executable, "-m", "teeter", "study", "create", "--data", str(data), "--db", str(db)]
            + ["--feedback", "video", "--per-group", "1", *extra],
            capture_output=True,
            text=True,
        )
        assert done.returncode == 2 and words in done.stderr and done.stderr.count("\n") == 1, done.stderr
        assert sorted(p.name for p in tmp_path.iterdir()) == ["plain-pictures", "plain.sqlite"]
