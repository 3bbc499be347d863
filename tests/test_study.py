"""The human study without a browser: create, every bad request at the HTTP level against a real
server process, concurrent participants, export, and the analysis on hand-worked answers."""

from __future__ import annotations

import http.client
import io
import json
import math
import shutil
import socket
import sqlite3
import subprocess
import sys
import threading
from contextlib import closing
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from PIL import Image

from conftest import STUDY_GROUPS as GROUPS
from conftest import Server, order, study_data
from teeter import cli
from teeter.base.files import checksum
from teeter.data.dataset import get_scene, load_index
from teeter.judge.scoring import read_predictions, wilson
from teeter.rendering.renderer import render
from teeter.study import (
    EXPORT_COLUMNS,
    AnswerRejected,
    Click,
    analyze,
    connect,
    create_study,
    human_credit,
    model_bin,
    pictures_folder,
    record_answer,
    study_meta,
)


@pytest.fixture(scope="module")
def data(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return study_data(tmp_path_factory)


@pytest.fixture(scope="module")
def study(data: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list]:
    db = tmp_path_factory.mktemp("http") / "study.sqlite"
    return db, create_study(data, db, subjects=12, per_group=2, seed=3)


@pytest.fixture(scope="module")
def server(study: tuple[Path, list]):
    srv = Server(study[0])
    yield srv
    srv.stop()


def others_scene(db: Path, subject: int) -> str:
    """A scene of the study that another subject sees but ``subject`` does not."""
    with sqlite3.connect(db) as con:
        return con.execute(
            "SELECT scene_id FROM assignments WHERE scene_id NOT IN"
            " (SELECT scene_id FROM assignments WHERE subject_id = ?) ORDER BY scene_id LIMIT 1",
            (subject,),
        ).fetchone()[0]


def answers(db: Path) -> list[tuple]:
    with sqlite3.connect(db) as con:
        return sorted(con.execute("SELECT * FROM answers").fetchall())


# --- create ---------------------------------------------------------------------------------------


def test_create_samples_balanced_shuffled_orders_fixed_by_seed(data: Path, tmp_path: Path, capsys) -> None:
    labels = load_index(data).set_index("scene_id")
    assert cli.main(["study", "create", "--data", str(data), "--db", str(tmp_path / "a.sqlite"),
                     "--subjects", "4", "--per-group", "4", "--seed", "7", "--picture-size", "64",
                     "--json"]) == 0  # fmt: skip
    out = json.loads(capsys.readouterr().out)
    assert [s["id"] for s in out["subjects"]] == [1, 2, 3, 4]
    tokens = [s["url_path"].removeprefix("/s/") for s in out["subjects"]]
    assert all(s["url_path"].startswith("/s/") for s in out["subjects"])
    assert len(set(tokens)) == 4 and all(len(t) >= 22 for t in tokens)
    orders = [order(tmp_path / "a.sqlite", i) for i in range(1, 5)]
    for o in orders:
        assert len(o) == 8 and len(set(o)) == 8
        assert set(labels.loc[o, "split"]) == {"test"}
        for g in GROUPS:
            mine = [s for s in o if labels.loc[s, "group"] == g]
            assert len(mine) == 4 and labels.loc[mine, "stable"].sum() == 2
    assert len({tuple(o) for o in orders}) > 1, "subjects must not share one order"
    assert create_study(data, tmp_path / "b.sqlite", subjects=4, per_group=4, seed=7, picture_size=64)
    assert [order(tmp_path / "b.sqlite", i) for i in range(1, 5)] == orders
    assert create_study(data, tmp_path / "c.sqlite", subjects=4, per_group=4, seed=8, picture_size=64)
    assert [order(tmp_path / "c.sqlite", i) for i in range(1, 5)] != orders
    assert [
        s.token
        for s in create_study(data, tmp_path / "d.sqlite", subjects=4, per_group=4, seed=7, picture_size=64)
    ] != tokens
    with sqlite3.connect(tmp_path / "a.sqlite") as con:
        assert con.execute("PRAGMA journal_mode").fetchone()[0] == "wal"


def test_create_odd_per_group_balances_as_far_as_possible(data: Path, tmp_path: Path) -> None:
    labels = load_index(data).set_index("scene_id")
    create_study(data, tmp_path / "s.sqlite", subjects=6, per_group=3, seed=0, picture_size=64)
    for i in range(1, 7):
        o = order(tmp_path / "s.sqlite", i)
        for g in GROUPS:
            n_stable = int(labels.loc[[s for s in o if labels.loc[s, "group"] == g], "stable"].sum())
            assert n_stable in (1, 2)


def test_create_bad_input_exits_2_and_writes_nothing(data: Path, tmp_path: Path, capsys) -> None:
    db = tmp_path / "s.sqlite"
    assert cli.main(["study", "create", "--data", str(data), "--db", str(db), "--per-group", "5"]) == 2
    err = capsys.readouterr().err
    assert "fewer than --per-group 5" in err and "Traceback" not in err
    assert list(tmp_path.iterdir()) == []
    assert cli.main(["study", "create", "--data", str(tmp_path / "nope"), "--db", str(db)]) == 2
    assert "no index.parquet" in capsys.readouterr().err
    create_study(data, db, subjects=1, per_group=1, picture_size=64)
    before = db.read_bytes()
    assert cli.main(["study", "create", "--data", str(data), "--db", str(db), "--per-group", "1"]) == 2
    assert "already exists" in capsys.readouterr().err
    assert db.read_bytes() == before
    with pytest.raises(SystemExit) as e:
        cli.main(["study", "create", "--data", str(data), "--db", str(tmp_path / "x"), "--subjects", "0"])
    assert e.value.code == 2


@pytest.mark.slow
def test_create_killed_part_way_leaves_nothing_that_blocks_its_rerun(data: Path, tmp_path: Path) -> None:
    """``kill -9`` while the pictures are being rendered; the same command then makes the study
    whole, and no partial folder or temporary study file is left."""
    import os
    import time

    db = tmp_path / "s.sqlite"
    argv = [sys.executable, "-m", "teeter", "study", "create", "--data", str(data), "--db", str(db),
            "--subjects", "2", "--per-group", "4", "--picture-size", "1536"]  # fmt: skip
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)}
    proc = subprocess.Popen(argv, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + 120
        while not any(tmp_path.rglob("*.png")) and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.02)
        assert proc.poll() is None, "create finished before it could be killed; render larger pictures"
        proc.kill()
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.stderr.close()
    assert not db.exists() and any(tmp_path.rglob("*.png"))
    done = subprocess.run(argv, env=env, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    pictures = pictures_folder(db)
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([db.name, pictures.name])
    with sqlite3.connect(db) as con:
        scenes = {r[0] for r in con.execute("SELECT scene_id FROM scenes")}
    assert len(scenes) == 8
    assert sorted(p.name for p in pictures.iterdir()) == sorted(f"{s}.png" for s in scenes)


def test_create_renders_the_pictures_at_picture_size_from_the_stored_geometry(
    data: Path, tmp_path: Path, capsys
) -> None:
    db = tmp_path / "s.sqlite"
    assert cli.main(["study", "create", "--data", str(data), "--db", str(db), "--subjects", "2",
                     "--per-group", "1", "--seed", "4"]) == 0  # fmt: skip
    assert "512 px pictures in" in capsys.readouterr().out
    used = sorted(set(order(db, 1)) | set(order(db, 2)))
    folder = pictures_folder(db)
    assert folder == tmp_path / "s-pictures"
    assert sorted(p.name for p in folder.iterdir()) == [f"{sid}.png" for sid in used]
    for sid in used:
        png = (folder / f"{sid}.png").read_bytes()
        assert Image.open(io.BytesIO(png)).size == (512, 512)
        assert png == render(get_scene(data, sid), 512).png()
    with closing(connect(db)) as con:
        meta = study_meta(con)
    assert (meta["pictures"], meta["picture_size"], meta["pictures_made"]) == ("s-pictures", 512, "rendered")
    copied = create_study(data, tmp_path / "c.sqlite", subjects=1, per_group=1, picture_size=64)
    images = load_index(data).set_index("scene_id")["image"]
    for sid in order(tmp_path / "c.sqlite", copied[0].id):
        assert (tmp_path / "c-pictures" / f"{sid}.png").read_bytes() == (data / images[sid]).read_bytes()
    before = _files(tmp_path)
    assert cli.main(["study", "create", "--data", str(data), "--db", str(tmp_path / "x.sqlite"),
                     "--picture-size", "8"]) == 2  # fmt: skip
    assert "--picture-size must be 16 to 2048 px, got 8" in capsys.readouterr().err
    (tmp_path / "y-pictures").mkdir()
    (tmp_path / "y-pictures" / "mine.txt").write_text("keep")
    assert cli.main(["study", "create", "--data", str(data), "--db", str(tmp_path / "y.sqlite")]) == 2
    err = capsys.readouterr().err
    assert "y-pictures already exists" in err and err.count("\n") == 1
    assert _files(tmp_path) == {*before, tmp_path / "y-pictures"}
    assert [p.name for p in (tmp_path / "y-pictures").iterdir()] == ["mine.txt"]


def _files(folder: Path) -> set[Path]:
    """What is in ``folder``, leaving out SQLite's -wal and -shm files of open connections."""
    return {p for p in folder.iterdir() if not p.name.endswith(("-wal", "-shm"))}


def test_create_default_per_group_fits_a_small_dataset_and_prints_full_links(
    data: Path, tmp_path: Path, capsys
) -> None:
    db = tmp_path / "s.sqlite"
    base = ["study", "create", "--data", str(data), "--subjects", "2", "--picture-size", "64"]
    assert cli.main([*base, "--db", str(db), "--base-url", "https://study.example.org/lab/"]) == 0
    out, err = capsys.readouterr()
    assert "--per-group 4: the smallest group's test split has 4 scenes" in err
    with closing(connect(db)) as con:
        tokens = [r[0] for r in con.execute("SELECT token FROM subjects ORDER BY id")]
        assert study_meta(con)["per_group"] == 4
    assert [line for line in out.splitlines() if line.startswith("subject ")] == [
        f"subject {i}: https://study.example.org/lab/s/{t}" for i, t in enumerate(tokens, start=1)
    ]
    assert len(order(db, 1)) == 8
    assert cli.main([*base, "--db", str(tmp_path / "j.sqlite"), "--json", "--base-url", "http://h:8000"]) == 0
    got = json.loads(capsys.readouterr().out)["subjects"]
    assert all(s["url"] == "http://h:8000" + s["url_path"] for s in got)
    before = _files(tmp_path)
    for bad in ["study.example.org", "ftp://h/", "https://", "https://h/?a=1"]:
        assert cli.main([*base, "--db", str(tmp_path / "bad.sqlite"), "--base-url", bad]) == 2, bad
        err = capsys.readouterr().err
        assert "--base-url must look like https://" in err and err.count("\n") == 1
    assert _files(tmp_path) == before


def test_status_shows_each_subjects_progress(data: Path, tmp_path: Path, capsys) -> None:
    db = tmp_path / "s.sqlite"
    subjects = create_study(data, db, subjects=3, per_group=1, picture_size=64)
    con = connect(db)
    for sid in order(db, 2)[:2]:
        record_answer(con, subjects[1].token, sid, 4, 10)
    (last,) = con.execute("SELECT MAX(answered_at) FROM answers").fetchone()
    con.close()
    assert cli.main(["study", "status", "--db", str(db), "--base-url", "https://h"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines == [
        f"study {db}: 2 of 6 answers; 1 of 3 subjects started, 1 finished",
        f"subject 1: 0 / 2, last answer -, https://h/s/{subjects[0].token}",
        f"subject 2: 2 / 2, last answer {last}, https://h/s/{subjects[1].token}",
        f"subject 3: 0 / 2, last answer -, https://h/s/{subjects[2].token}",
    ]
    assert cli.main(["study", "status", "--db", str(db), "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)["subjects"]
    assert [(r["id"], r["answered"], r["assigned"], r["last_answer"]) for r in rows] == [
        (1, 0, 2, None), (2, 2, 2, last), (3, 0, 2, None)
    ]  # fmt: skip
    assert all("url" not in r and subjects[0].token not in json.dumps(r) for r in rows)
    assert cli.main(["study", "status", "--db", str(tmp_path / "none.sqlite")]) == 2
    assert "no study at" in capsys.readouterr().err


def test_missing_pictures_are_refused_and_a_symlinked_images_folder_works(
    data: Path, tmp_path: Path, capsys
) -> None:
    ds = tmp_path / "ds"
    shutil.copytree(data, ds, ignore=shutil.ignore_patterns("images"))
    elsewhere = tmp_path / "other-disk" / "images"
    shutil.copytree(data / "images", elsewhere)
    (ds / "images").symlink_to(elsewhere)
    idx = load_index(ds)
    victim = sorted(idx[idx["split"] == "test"]["image"])[0]
    gone = ds / victim
    gone.rename(tmp_path / "gone.png")
    out = tmp_path / "studies"
    out.mkdir()
    args = ["study", "create", "--data", str(ds), "--db", str(out / "s.sqlite"), "--per-group", "4"]
    assert cli.main([*args, "--picture-size", "64"]) == 2
    err = capsys.readouterr().err
    assert f"{ds.resolve()} does not match its checksums: {victim}: missing" in err
    assert err.count("\n") == 1 and list(out.iterdir()) == []
    (tmp_path / "gone.png").rename(gone)
    db = out / "s.sqlite"
    subjects = create_study(ds, db, subjects=1, per_group=4, picture_size=64)
    with sqlite3.connect(db) as c:  # as a study made before studies had their own pictures
        c.execute("DELETE FROM study WHERE key = 'pictures'")
    shutil.rmtree(pictures_folder(db))
    srv = Server(db)
    try:
        sid = order(db, 1)[0]
        code, body = srv.request("GET", f"/s/{subjects[0].token}/image/{sid}")
        assert code == 200 and body == (ds / idx.set_index("scene_id").loc[sid, "image"]).read_bytes()
    finally:
        srv.stop()


def test_serve_refuses_missing_pictures_and_answers_for_pictures_it_cannot_show(
    data: Path, tmp_path: Path
) -> None:
    db = tmp_path / "s.sqlite"
    (s,) = create_study(data, db, subjects=1, per_group=2, picture_size=64)
    scenes = order(db, 1)
    first = pictures_folder(db) / f"{scenes[0]}.png"
    first.rename(tmp_path / "away.png")
    exe = shutil.which("teeter")
    cmd = [*([exe] if exe else [sys.executable, "-m", "teeter.cli"]), "study", "serve", "--db", str(db)]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and r.stdout == "" and r.stderr.count("\n") == 1, r.stderr
    assert (
        f"1 of the study's 4 pictures are missing from {pictures_folder(db)} (first: {first.name})"
        in r.stderr
    )
    (tmp_path / "away.png").rename(first)
    srv = Server(db)
    try:
        assert srv.request("GET", f"/s/{s.token}/image/{scenes[0]}")[0] == 200
        first.unlink()  # deleted while the study runs
        assert srv.request("GET", f"/s/{s.token}/image/{scenes[0]}")[0] == 404
        code, text = srv.request("POST", f"/s/{s.token}/answer", {"scene_id": scenes[0], "rating": "4"})
        assert code == 404 and b"missing" in text
        assert answers(db) == []
    finally:
        srv.stop()


# --- the HTTP surface -------------------------------------------------------------------------------


def test_bad_inputs_get_4xx_and_change_nothing(study, server: Server) -> None:
    db, subjects = study
    a = subjects[0]
    first = order(db, a.id)[0]
    not_mine = others_scene(db, a.id)
    ok = {"scene_id": first, "rating": "4", "response_ms": "1200"}
    before = answers(db)
    bad = [
        ({**ok, "rating": "0"}, 400),
        ({**ok, "rating": "6"}, 400),
        ({**ok, "rating": "-1"}, 400),
        ({**ok, "rating": "3.5"}, 400),
        ({**ok, "rating": "two"}, 400),
        ({"scene_id": first, "response_ms": "5"}, 400),
        ({**ok, "response_ms": "-4"}, 400),
        ({**ok, "response_ms": "fast"}, 400),
        ({**ok, "scene_id": "4B-2D-Uni-999999"}, 404),
        ({**ok, "scene_id": "../../dataset.json"}, 404),
        ({**ok, "scene_id": not_mine}, 404),
        ({**ok, "scene_id": order(db, a.id)[1]}, 409),
        ({"rating": "4"}, 404),
    ]
    for body, status in bad:
        code, text = server.request("POST", f"/s/{a.token}/answer", body)
        assert code == status, (body, code, text)
        assert answers(db) == before
    wrong = a.token[:-1] + ("y" if a.token.endswith("x") else "x")
    for path in [f"/s/{wrong}/answer", "/s//answer", "/s/answer", f"/s/{a.token}/answer/", "/answer"]:
        assert server.request("POST", path, ok)[0] in (404, 405), path
        assert answers(db) == before
    assert server.request("GET", f"/s/{a.token}/answer")[0] == 405
    for path in ["/s/", "/s/wrong-token", "/s/wrong-token/rate", f"/s/wrong-token/image/{first}", "/s//rate"]:
        assert server.request("GET", path)[0] == 404, path
    code, _ = server.request("POST", f"/s/{a.token}/answer", ok)
    assert code == 303
    after = answers(db)
    assert len(after) == len(before) + 1
    for again in [ok, {**ok, "rating": "1"}]:
        assert server.request("POST", f"/s/{a.token}/answer", again)[0] == 409
    assert answers(db) == after
    (row,) = [r for r in after if r[0] == a.id and r[1] == first]
    assert row[2:4] == (4, 1200)


def test_images_only_by_assigned_scene_id_no_path_traversal(study, server: Server, data: Path) -> None:
    db, subjects = study
    a = subjects[2]
    mine = order(db, a.id)
    code, body = server.request("GET", f"/s/{a.token}/image/{mine[0]}")
    assert code == 200 and body == (pictures_folder(db) / f"{mine[0]}.png").read_bytes()
    assert Image.open(io.BytesIO(body)).size == (512, 512)
    other = others_scene(db, a.id)
    secrets_ = [
        (data / "dataset.json").read_bytes()[:40],
        Path("/etc/passwd").read_bytes()[:20],
        b"SQLite format",
    ]
    for path in [
        f"/s/{a.token}/image/{other}",
        f"/s/{a.token}/image/../../../../etc/passwd",
        f"/s/{a.token}/image/..%2F..%2F..%2F..%2Fetc%2Fpasswd",
        f"/s/{a.token}/image/%2e%2e%2f%2e%2e%2fdataset.json",
        f"/s/{a.token}/image/images%2F4B-2D-Uni%2F{mine[0]}.png",
        f"/s/{a.token}/image/images/4B-2D-Uni/{mine[0]}.png",
        f"/s/{a.token}/image/{mine[0]}.png",
        f"/s/{a.token}/image/..",
        f"/s/{a.token}/image/%00",
        f"/s/{a.token}/image/",
        f"/s/{a.token}/../../../../etc/passwd",
        "/../../../../etc/passwd",
        f"/images/4B-2D-Uni/{mine[0]}.png",
        "/static/../../dataset.json",
        f"/s/{a.token}/{db.name}",
    ]:
        code, body = server.request("GET", path)
        assert 400 <= code < 500, (path, code)
        assert not any(s in body for s in secrets_), path


def test_pages_reveal_no_label_and_nothing_of_other_subjects(study, server: Server, data: Path) -> None:
    db, subjects = study
    labels = load_index(data).set_index("scene_id")["stable"]
    pages: dict[bool, str] = {}
    for s in subjects[3:]:
        scene = order(db, s.id)[0]
        code, body = server.request("GET", f"/s/{s.token}/rate")
        assert code == 200
        text = body.decode()
        assert scene in text
        for other in subjects:
            if other is not s:
                assert other.token not in text
        pages.setdefault(bool(labels[scene]), text.replace(s.token, "T").replace(scene, "S"))
        code, body = server.request("GET", f"/s/{s.token}")
        assert code == 200 and "Will the tower fall?" in body.decode() and scene not in body.decode()
    assert set(pages) == {True, False}, "need one stable and one unstable first scene to compare"
    assert pages[True] == pages[False], (
        "the page for a stable scene must not differ from one for an unstable scene"
    )
    code, body = server.request("GET", "/")
    assert code == 200 and not any(s.token in body.decode() for s in subjects)


def test_no_page_can_be_framed_by_another_site(study, server: Server) -> None:
    db, subjects = study
    s = subjects[2]
    for path in ["/", f"/s/{s.token}", f"/s/{s.token}/rate", f"/s/{s.token}/image/{order(db, s.id)[0]}",
                 "/nope"]:  # fmt: skip
        con = http.client.HTTPConnection("127.0.0.1", server.port, timeout=30)
        con.request("GET", path)
        resp = con.getresponse()
        resp.read()
        con.close()
        csp = [d.strip() for d in (resp.getheader("Content-Security-Policy") or "").split(";")]
        assert "frame-ancestors 'none'" in csp, (path, csp)
        assert resp.getheader("X-Frame-Options") == "DENY", path


def test_many_participants_at_once_lose_nothing(study, server: Server) -> None:
    db, subjects = study
    group = subjects[4:12]
    errors: list[str] = []

    def participant(s) -> None:
        for k, scene in enumerate(order(db, s.id)):
            body = {"scene_id": scene, "rating": str(1 + (s.id + k) % 5), "response_ms": str(k)}
            code, _ = server.request("POST", f"/s/{s.token}/answer", body)
            if code != 303:
                errors.append(f"subject {s.id} scene {scene}: {code}")

    threads = [threading.Thread(target=participant, args=(s,)) for s in group]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert errors == []
    got = {(r[0], r[1]): r[2:4] for r in answers(db) if r[0] in {s.id for s in group}}
    want = {(s.id, sc): (1 + (s.id + k) % 5, k) for s in group for k, sc in enumerate(order(db, s.id))}
    assert got == want
    for s in group:
        code, body = server.request("GET", f"/s/{s.token}/rate")
        assert code == 200 and "Thank you" in body.decode()


def test_the_same_answer_sent_at_once_is_stored_once(study, server: Server) -> None:
    db, subjects = study
    s = subjects[3]
    scene = order(db, s.id)[0]
    codes: list[int] = []
    barrier = threading.Barrier(8)

    def send(rating: int) -> None:
        barrier.wait()
        codes.append(
            server.request("POST", f"/s/{s.token}/answer", {"scene_id": scene, "rating": str(rating)})[0]
        )

    threads = [threading.Thread(target=send, args=(1 + i % 5,)) for i in range(8)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert sorted(codes) == [303] + [409] * 7
    assert len([r for r in answers(db) if r[0] == s.id]) == 1


@pytest.mark.slow
def test_serve_bad_input_is_one_line_and_exit_2(study, server: Server, tmp_path: Path) -> None:
    exe = shutil.which("teeter")
    cmd = [exe] if exe else [sys.executable, "-m", "teeter.cli"]
    junk = tmp_path / "junk.sqlite"
    junk.write_text("not a database")
    for args, message in [
        (["--db", str(study[0]), "--port", str(server.port)], "cannot listen on 127.0.0.1"),
        (["--db", str(junk)], "is not a teeter study database"),
        (["--db", str(tmp_path / "none.sqlite")], "no study at"),
        (["--db", str(study[0]), "--data", str(tmp_path / "moved")], "dataset folder"),
    ]:
        r = subprocess.run([*cmd, "study", "serve", *args], capture_output=True, text=True, timeout=60)
        assert r.returncode == 2, (args, r.stderr)
        assert message in r.stderr and r.stderr.count("\n") == 1 and r.stdout == ""


# --- a server that survives bad clients ----------------------------------------------------------

IDLE, DEADLINE = 2, 4  # the strict server's --idle-timeout and --request-timeout


@pytest.fixture(scope="module")
def strict(data: Path, tmp_path_factory: pytest.TempPathFactory):
    db = tmp_path_factory.mktemp("strict") / "study.sqlite"
    subjects = create_study(data, db, subjects=3, per_group=2, seed=9, picture_size=64)
    srv = Server(db, extra=("--idle-timeout", str(IDLE), "--request-timeout", str(DEADLINE)))
    yield db, subjects, srv
    srv.stop()


def _rss_kb(pid: int) -> int:
    status = Path(f"/proc/{pid}/status").read_text()
    return int(next(line for line in status.splitlines() if line.startswith("VmRSS:")).split()[1])


def _until_closed(sock: socket.socket, wait: float) -> tuple[bytes, bool]:
    """Everything the server sends until it closes the connection (True) or ``wait`` s pass (False)."""
    sock.settimeout(wait)
    got = b""
    try:
        while chunk := sock.recv(65536):
            got += chunk
    except TimeoutError:
        return got, False
    except ConnectionResetError:
        pass
    return got, True


def _post_head(port: int, path: str, length: int, extra: str = "") -> bytes:
    return (
        f"POST {path} HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nContent-Type: application/x-www-form-urlencoded"
        f"\r\nContent-Length: {length}\r\n{extra}\r\n"
    ).encode()


def _post(port: int, path: str, body: bytes | str, headers: dict[str, str]) -> tuple[int, dict[str, str]]:
    con = http.client.HTTPConnection("127.0.0.1", port, timeout=30)
    try:
        con.request("POST", path, body=body, headers=headers)
        resp = con.getresponse()
        resp.read()
        return resp.status, dict(resp.getheaders())
    finally:
        con.close()


def test_oversized_bodies_get_413_unread_and_the_server_stays_small(strict) -> None:
    db, subjects, srv = strict
    s = subjects[0]
    form = {"Content-Type": "application/x-www-form-urlencoded"}
    ok = f"scene_id={order(db, s.id)[0]}&rating=4&response_ms=5&pad="
    assert _post(srv.port, f"/s/{s.token}/answer", ok + "x" * 4096, form)[0] == 413
    rss = _rss_kb(srv.proc.pid)
    megabyte = b"x" * 2**20
    for token, status in [(s.token, 413), ("made-up-token", 404)]:
        with socket.create_connection(("127.0.0.1", srv.port), timeout=30) as sock:
            sock.sendall(_post_head(srv.port, f"/s/{token}/answer", 300 * 2**20) + megabyte)
            assert sock.recv(64).startswith(f"HTTP/1.1 {status} ".encode())
            try:
                for _ in range(150):
                    sock.sendall(megabyte)
            except OSError:
                pass  # the server may hang up before all 150 MB are sent
    grown = _rss_kb(srv.proc.pid) - rss
    assert grown < 40_000, f"the server grew by {grown} kB on bodies it refused"
    assert answers(db) == []


@pytest.mark.slow
def test_stalled_and_trickling_connections_are_closed_by_the_server(strict) -> None:
    db, subjects, srv = strict
    path = f"/s/{subjects[0].token}/answer"
    with socket.create_connection(("127.0.0.1", srv.port)) as sock:  # a body announced, never sent
        sock.sendall(_post_head(srv.port, path, 1000))
        got, closed = _until_closed(sock, IDLE + 10)
        assert closed and got.startswith(b"HTTP/1.1 400 "), got[:80]
    with socket.create_connection(("127.0.0.1", srv.port)) as sock:  # headers never finished
        sock.sendall(_post_head(srv.port, path, 10)[:40])
        assert _until_closed(sock, IDLE + 10) == (b"", True)
    with socket.create_connection(("127.0.0.1", srv.port)) as sock:  # one byte every half second
        closed, sent = False, 0
        for byte in _post_head(srv.port, path, 10)[:60]:
            try:
                sock.send(bytes([byte]))
            except OSError:
                closed = True
                break
            sent += 1
            got, closed = _until_closed(sock, 0.5)
            if closed:
                break
        assert closed and sent < 60, "a trickling client must not keep its connection past the deadline"
    assert answers(db) == []


def test_cross_origin_posts_get_403(strict) -> None:
    db, subjects, srv = strict
    s = subjects[1]
    path = f"/s/{s.token}/answer"
    body = f"scene_id={order(db, s.id)[0]}&rating=2"
    form = {"Content-Type": "application/x-www-form-urlencoded"}
    for headers in [
        {"Origin": "http://evil.example"},
        {"Origin": "null"},
        {"Origin": f"http://127.0.0.1:{srv.port + 1}"},
        {"Sec-Fetch-Site": "cross-site"},
        {"Sec-Fetch-Site": "same-site"},
        {"Origin": f"http://127.0.0.1:{srv.port}", "Sec-Fetch-Site": "cross-site"},
    ]:
        assert _post(srv.port, path, body, {**form, **headers})[0] == 403, headers
        assert answers(db) == []
    same = {"Origin": f"http://127.0.0.1:{srv.port}"}
    assert _post(srv.port, path, body, {**form, **same})[0] == 303
    assert len(answers(db)) == 1
    chromium = {"Origin": "null", "Sec-Fetch-Site": "same-origin"}  # a form POST under no-referrer
    body = f"scene_id={order(db, s.id)[1]}&rating=2"
    assert _post(srv.port, path, body, {**form, **chromium})[0] == 303
    assert len(answers(db)) == 2


def test_malformed_fields_and_bodies_get_400_not_500(strict) -> None:
    db, subjects, srv = strict
    s = subjects[2]
    path = f"/s/{s.token}/answer"
    scene = order(db, s.id)[0]
    before = answers(db)
    form = {"Content-Type": "application/x-www-form-urlencoded"}
    for body in [
        f"scene_id={scene}&rating=4&response_ms=%C2%B2",  # a superscript two: isdigit() but not int()
        f"scene_id={scene}&rating=4&response_ms=%D9%A1%D9%A2",  # Arabic-Indic digits
        f"scene_id={scene}&rating=4&response_ms=1e3",
        f"scene_id={scene}&rating=4&response_ms=12345678901",
        f"scene_id={scene}&rating=%D9%A4",
        f"scene_id={scene}&rating=%zz",
        f"scene_id={scene}&rating=%ff",
        "\udcff",
    ]:
        assert _post(srv.port, path, body.encode("utf-8", "surrogateescape"), form)[0] == 400, body
    assert _post(srv.port, path, b"--x\r\nbad", {"Content-Type": "multipart/form-data"})[0] == 400
    for head, status in [
        ("Content-Length: abc\r\n", 400),
        ("Content-Length: -5\r\n", 400),
        ("Transfer-Encoding: chunked\r\n", 411),
    ]:
        with socket.create_connection(("127.0.0.1", srv.port)) as sock:
            sock.sendall(f"POST {path} HTTP/1.1\r\nHost: h\r\n{head}\r\n".encode())
            got, _ = _until_closed(sock, IDLE + 10)
            assert got.startswith(f"HTTP/1.1 {status} ".encode()), (head, got[:60])
    assert answers(db) == before


def test_no_server_banner(strict) -> None:
    db, subjects, srv = strict
    s = subjects[0]
    for method, path in [("GET", "/"), ("GET", f"/s/{s.token}/image/{order(db, s.id)[0]}"), ("GET", "/nope"),
                         ("POST", "/s/x/answer")]:  # fmt: skip
        con = http.client.HTTPConnection("127.0.0.1", srv.port, timeout=30)
        con.request(method, path)
        resp = con.getresponse()
        resp.read()
        con.close()
        assert resp.getheader("Server") is None, (path, resp.getheader("Server"))
    with socket.create_connection(("127.0.0.1", srv.port)) as sock:  # a request http.server refuses
        sock.sendall(b"GET / HTTP/1.1\r\n" + b"X-Many: yes\r\n" * 200 + b"\r\n")
        got, _ = _until_closed(sock, IDLE + 10)
    assert got.startswith(b"HTTP/1.1 431 ") and b"\r\nServer:" not in got and b"Werkzeug" not in got


def test_record_answer_rejections_carry_their_status(study) -> None:
    db, subjects = study
    con = connect(db)
    s = subjects[5]
    with pytest.raises(AnswerRejected) as e:
        record_answer(con, "no-such-token", order(db, s.id)[0], 3)
    assert e.value.status == 404
    with pytest.raises(AnswerRejected) as e:
        record_answer(con, subjects[0].token, order(db, subjects[0].id)[1], 9)
    assert e.value.status == 400
    con.close()


# --- export and analysis ------------------------------------------------------------------------------


@pytest.fixture
def rated(data: Path, tmp_path: Path) -> tuple[Path, Path, dict[str, str]]:
    """Subject 1 rates all 8 test scenes (worked-out answers below); subject 2 has not started.

    In each group the two stable scenes S1 < S2 and the two unstable U1 < U2 (by id) get
        4B-2D-Uni: ratings S1 5, S2 3, U1 4, U2 1; p_fall S1 .10, S2 .70, U1 .90, U2 .25
        4B-3D-Uni: ratings S1 5, S2 4, U1 2, U2 1; p_fall S1 .05, S2 .30, U1 .65, U2 .90
    """
    db = tmp_path / "study.sqlite"
    subjects = create_study(data, db, subjects=2, per_group=4, seed=1, picture_size=64)
    idx = load_index(data)
    test = idx[idx["split"] == "test"].sort_values("scene_id")
    plan = {
        "4B-2D-Uni": ((5, 0.10), (3, 0.70), (4, 0.90), (1, 0.25)),
        "4B-3D-Uni": ((5, 0.05), (4, 0.30), (2, 0.65), (1, 0.90)),
    }
    rating: dict[str, int] = {}
    p_fall: dict[str, float] = {}
    names: dict[str, str] = {}
    for g, values in plan.items():
        rows = test[test["group"] == g]
        ids = rows[rows["stable"]]["scene_id"].tolist() + rows[~rows["stable"]]["scene_id"].tolist()
        for name, sid, (r, p) in zip(("S1", "S2", "U1", "U2"), ids, values, strict=True):
            rating[sid], p_fall[sid], names[f"{g[3:5]}-{name}"] = r, p, sid
    con = connect(db)
    for k, sid in enumerate(order(db, subjects[0].id)):
        record_answer(con, subjects[0].token, sid, rating[sid], 100 * (k + 1))
    con.close()
    run = tmp_path / "run"
    run.mkdir()
    preds = idx[["scene_id", "group", "stable"]].assign(p_fall=[p_fall.get(s, 0.5) for s in idx["scene_id"]])
    preds.to_csv(run / "predictions.csv", index=False)
    return db, run, names


def test_export_writes_every_answer(rated, tmp_path: Path, capsys) -> None:
    db, _, names = rated
    out = tmp_path / "ratings.csv"
    assert cli.main(["study", "export", "--db", str(db), "--out", str(out)]) == 0
    assert "8 answers" in capsys.readouterr().out
    df = pd.read_csv(out)
    assert len(df) == 8 and set(df["subject"]) == {1}
    assert df["position"].tolist() == list(range(8))
    assert sorted(df["response_ms"]) == [100 * k for k in range(1, 9)]
    assert df.set_index("scene_id").loc[names["2D-S2"], "rating"] == 3
    assert df.set_index("scene_id").loc[names["3D-U1"], "stable"] == False  # noqa: E712
    assert pd.to_datetime(df["answered_at"]).notna().all()


def test_export_and_create_at_a_bad_path_are_one_line_and_leave_nothing(
    rated, data: Path, tmp_path: Path, capsys
) -> None:
    db, _, _ = rated
    here = tmp_path / "bad-paths"
    folder, a_file = here / "folder", here / "a-file"
    folder.mkdir(parents=True)
    a_file.write_bytes(b"mine")
    not_a_folder = f"{a_file} is a file, not a folder"
    cases = [
        (["export", "--db", str(db), "--out", str(folder)], f"--out {folder} is a folder"),
        (["export", "--db", str(db), "--out", str(a_file / "x.csv")], not_a_folder),
        (
            ["create", "--data", str(data), "--db", str(a_file / "s.sqlite")],
            f"{a_file} is a file, not a folder",
        ),
    ]
    for argv, says in cases:
        assert cli.main(["study", *argv]) == 2, argv
        err = capsys.readouterr().err
        assert says in err and len(err.strip().splitlines()) == 1, err
    assert sorted(p.name for p in here.iterdir()) == ["a-file", "folder"]
    assert list(folder.iterdir()) == [] and a_file.read_bytes() == b"mine"


def _pearson(x: list[float], y: list[float]) -> float:
    mx, my = sum(x) / len(x), sum(y) / len(y)
    sxy = sum((a - mx) * (b - my) for a, b in zip(x, y, strict=True))
    return sxy / math.sqrt(sum((a - mx) ** 2 for a in x) * sum((b - my) ** 2 for b in y))


@pytest.mark.parametrize(
    ("cannot_tell", "human_2d", "model_2d", "human_4b", "model_4b"),
    [
        ("half", 62.5, 50.0, 81.25, 75.0),  # 2D: 1 + .5 + 0 + 1 of 4; model right on S1, U1
        ("wrong", 50.0, 50.0, 75.0, 75.0),
        ("exclude", 200 / 3, 200 / 3, 600 / 7, 600 / 7),  # S2 left out: humans S1, U2 of 3; model S1, U1 of 3
    ],
)
def test_analysis_gives_the_hand_worked_numbers(
    rated, tmp_path, cannot_tell, human_2d, model_2d, human_4b, model_4b
):
    db, run, names = rated
    out = tmp_path / f"report-{cannot_tell}"
    report = analyze(db, out, run, cannot_tell=cannot_tell)
    s = json.loads((out / "summary.json").read_text())
    assert s["answers"] == 8 and s["assigned"] == 16 and s["subjects_started"] == 1 and s["subjects"] == 2
    pg = {r["group"]: r for r in s["per_group"]}
    assert pg["4B-2D-Uni"]["human"] == pytest.approx(human_2d)
    assert pg["4B-2D-Uni"]["model"] == pytest.approx(model_2d)
    assert pg["4B-3D-Uni"]["human"] == pytest.approx(100.0) and pg["4B-3D-Uni"]["model"] == pytest.approx(
        100.0
    )
    depth = {r["value"]: r for r in s["per_parameter"]["depth"]}
    assert depth["2D"]["human"] == pytest.approx(human_2d) and depth["3D"]["model"] == pytest.approx(100.0)
    (blocks,) = s["per_parameter"]["n_blocks"]
    assert blocks["value"] == 4
    assert blocks["human"] == pytest.approx(human_4b) and blocks["model"] == pytest.approx(model_4b)
    assert s["histogram"]["human"] == [2, 1, 1, 2, 2]  # ratings 5 3 4 1 / 5 4 2 1
    assert s["histogram"]["model"] == [2, 2, 0, 2, 2]  # P(stable) .9 .3 .1 .75 / .95 .7 .35 .1
    corr = {r["value"]: r for r in s["correlation"]["depth"]}
    assert corr["2D"]["r"] == pytest.approx(_pearson([5, 3, 4, 1], [0.9, 0.3, 0.1, 0.75]))
    assert corr["3D"]["r"] == pytest.approx(_pearson([5, 4, 2, 1], [0.95, 0.7, 0.35, 0.1]))
    (uni,) = s["correlation"]["sizes"]
    assert uni["r"] == pytest.approx(
        _pearson([5, 3, 4, 1, 5, 4, 2, 1], [0.9, 0.3, 0.1, 0.75, 0.95, 0.7, 0.35, 0.1])
    )
    assert s["galleries"] == {
        "human_false_stable": [names["2D-U1"]],
        "human_false_unstable": [],
        "model_false_stable": [names["2D-U2"]],
        "model_false_unstable": [],
    }
    md = report.read_text()
    cell = {"half": "**62.5**/50.0", "wrong": "50.0/50.0", "exclude": "66.7/66.7"}[cannot_tell]
    assert f"| 4B | {cell} | 100.0/100.0 |" in md
    assert (
        "| 4B | 79.1/**91.7** | 93.8/**100.0** | 72.9/**93.8** | 92.7/**100.0** |" in md
    )  # the paper's table
    html = (out / "report.html").read_text()
    for fig in ["parameters_alone", "histograms", "scatter_n_blocks", "scatter_depth", "scatter_sizes",
                "gallery_human_false_stable", "gallery_model_false_stable"]:  # fmt: skip
        assert (out / "figures" / f"{fig}.png").stat().st_size > 1000
        assert f"figures/{fig}.png" in md and f"figures/{fig}.png" in html
    assert not (out / "figures" / "gallery_model_false_unstable.png").exists()
    # psychometric: ratings 5 3 4 1 / 5 4 2 1 as p_fall 0 .5 .25 1 / 0 .25 .75 1, summing to 3.75
    people, machine = (
        s["psychometric"]["people (rating as p_fall)"],
        s["psychometric"]["model (rated scenes)"],
    )
    assert sum(b["n"] for b in people) == 8 == sum(b["n"] for b in machine)
    assert sum(b["n"] * b["p_fall"] for b in people) == pytest.approx(3.75)
    assert sum(b["n"] * b["p_fall"] for b in machine) == pytest.approx(
        8 - (0.9 + 0.3 + 0.1 + 0.75 + 0.95 + 0.7 + 0.35 + 0.1)  # 8 scenes, p_fall = 1 - P(stable)
    )
    assert "figures/psychometric.png" in md and "Psychometric curve, people" in md


@pytest.mark.slow
def test_analyze_cli_reruns_as_the_study_goes_on(rated, tmp_path: Path, capsys) -> None:
    db, run, _ = rated
    out = tmp_path / "rep"
    args = ["study", "analyze", "--db", str(db), "--predictions", str(run), "--out", str(out)]
    assert cli.main(args) == 0
    assert capsys.readouterr().out.split() == [str(out / "report.md"), str(out / "report.html")]
    con = connect(db)
    (token,) = con.execute("SELECT token FROM subjects WHERE id = 2").fetchone()
    record_answer(con, token, order(db, 2)[0], 5, 900)
    con.close()
    assert cli.main([*args, "--cannot-tell", "wrong"]) == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["answers"] == 9 and s["subjects_started"] == 2 and s["cannot_tell"] == "wrong"
    assert s["predictions"] == str(run / "predictions.csv") and s["teeter_version"]
    assert cli.main(["study", "analyze", "--db", str(db), "--out", str(tmp_path / "humans")]) == 0
    s = json.loads((tmp_path / "humans" / "summary.json").read_text())
    assert s["overall"]["model"] is None and s["histogram"]["model"] is None and s["correlation"] == {}
    with sqlite3.connect(db) as c:
        (stable,) = c.execute("SELECT stable FROM scenes WHERE scene_id = ?", (order(db, 2)[0],)).fetchone()
    assert s["overall"]["human"] == pytest.approx((6.5 + stable) / 9 * 100)  # subject 2 rated a 5
    assert "No model predictions given" in (tmp_path / "humans" / "report.md").read_text()


def test_analyze_bad_input_exits_2(rated, data: Path, tmp_path: Path, capsys) -> None:
    db, run, _ = rated
    empty = tmp_path / "empty.sqlite"
    empty_run = tmp_path / "empty-run"
    empty_run.mkdir()
    create_study(data, empty, subjects=1, per_group=1, picture_size=64)
    cases = [
        (["--db", str(empty), "--predictions", str(run)], "no answers yet"),
        (["--db", str(tmp_path / "none.sqlite")], "no study at"),
        (["--db", str(db), "--predictions", str(tmp_path / "missing")], "not found"),
        (["--db", str(db), "--predictions", str(empty_run)], "prediction files"),
    ]
    bad = tmp_path / "bad.csv"
    bad.write_text("scene_id,p\nx,0.5\n")
    cases.append((["--db", str(db), "--predictions", str(bad)], "lacks column(s) p_fall"))
    worse = tmp_path / "worse.csv"
    worse.write_text("scene_id,p_fall\nx,1.5\n")
    cases.append((["--db", str(db), "--predictions", str(worse)], "between 0 and 1"))
    for extra, message in cases:
        assert cli.main(["study", "analyze", "--out", str(tmp_path / "r"), *extra]) == 2, extra
        err = capsys.readouterr().err
        assert message in err and "Traceback" not in err and err.count("\n") == 1
    assert not (tmp_path / "r" / "report.md").exists()
    assert not (tmp_path / "none.sqlite").exists()


def test_analyze_refuses_predictions_that_miss_studied_scenes(rated, tmp_path: Path, capsys) -> None:
    """People and the model must be scored on the same pictures: a prediction file without one of
    the studied scenes is refused in one line, as teeter score refuses it, and nothing is written."""
    from teeter.study.errors import StudyError

    db, run, _ = rated
    preds = pd.read_csv(run / "predictions.csv")
    scene = order(db, 1)[3]
    partial = tmp_path / "partial.csv"
    preds[preds["scene_id"] != scene].to_csv(partial, index=False)
    out = tmp_path / "r"
    argv = ["study", "analyze", "--db", str(db), "--predictions", str(partial), "--out", str(out)]
    assert cli.main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err
    assert "no prediction for 1 of the 8 studied scenes" in err and scene in err, err
    assert not out.exists()
    with pytest.raises(StudyError, match="studied scenes"):
        analyze(db, out, partial)
    assert not out.exists()


def test_predictions_found_in_a_run_folder_or_file(tmp_path: Path) -> None:
    df = pd.DataFrame({"scene_id": ["a", "b"], "p_fall": [0.25, 0.75], "group": ["g", "g"]})
    (tmp_path / "run").mkdir()
    df.to_parquet(tmp_path / "run" / "scores.parquet")
    got, path = read_predictions(tmp_path / "run")
    assert path.name == "scores.parquet" and got["p_fall"].tolist() == [0.25, 0.75]
    df.to_csv(tmp_path / "run" / "predictions.csv", index=False)
    assert read_predictions(tmp_path / "run")[1].name == "predictions.csv"
    assert read_predictions(tmp_path / "run" / "scores.parquet")[0]["scene_id"].tolist() == ["a", "b"]


def test_binarizing_and_binning_rules() -> None:
    r = pd.Series([1, 2, 3, 4, 5, 1, 2, 3, 4, 5])
    st = pd.Series([False] * 5 + [True] * 5)
    assert human_credit(r, st, "half").tolist() == [1, 1, 0.5, 0, 0, 0, 0, 0.5, 1, 1]
    assert human_credit(r, st, "wrong").tolist() == [1, 1, 0, 0, 0, 0, 0, 0, 1, 1]
    ex = human_credit(r, st, "exclude")
    assert ex.isna().tolist() == [False, False, True, False, False] * 2
    assert model_bin(pd.Series([1.0, 0.85, 0.61, 0.5, 0.39, 0.15, 0.0])).tolist() == [1, 1, 2, 3, 4, 5, 5]


# --- model raters -------------------------------------------------------------------------------------

# Model p_fall per worked-out scene; by the cut points (.1, .35, .65, .9) the ratings are
#   4B-2D-Uni: S1 .05 -> 5, S2 .50 -> 3, U1 .95 -> 1, U2 .20 -> 4   credits 1, .5 (or left out), 1, 0
#   4B-3D-Uni: S1 .05 -> 5, S2 .20 -> 4, U1 .70 -> 2, U2 .40 -> 3   credits 1, 1, 1, .5 (or left out)
MODEL_P = {
    "2D-S1": 0.05, "2D-S2": 0.50, "2D-U1": 0.95, "2D-U2": 0.20,
    "3D-S1": 0.05, "3D-S2": 0.20, "3D-U1": 0.70, "3D-U2": 0.40,
}  # fmt: skip


def baseline_json(path: Path, names: dict[str, str], sigma: float = 0.02, drop: str | None = None) -> Path:
    """A results file in the form ``teeter baseline ipe --out`` writes, with the p_fall above."""
    preds = [{"scene_id": names[k], "p_fall": p} for k, p in MODEL_P.items() if k != drop]
    preds.append({"scene_id": "4B-2D-Uni-999999", "p_fall": 0.5})  # not in the study: ignored
    path.write_text(
        json.dumps(
            {"model": f"model:ipe(sigma={sigma:g})", "parameters": {"sigma": sigma}, "predictions": preds}
        )
    )
    return path


def test_add_model_stores_one_rating_per_assigned_scene_as_a_model(rated, tmp_path: Path, capsys) -> None:
    db, _, names = rated
    with sqlite3.connect(db) as c:
        c.execute("DROP TABLE model_ratings")  # a study file made before model raters existed
        subjects_before = c.execute("SELECT * FROM subjects ORDER BY id").fetchall()
    src = baseline_json(tmp_path / "ipe.json", names)
    assert cli.main(["study", "add-model", "--db", str(db), "--ratings", str(src)]) == 0
    assert "model:ipe(sigma=0.02): 8 ratings" in capsys.readouterr().out
    with sqlite3.connect(db) as c:
        rows = c.execute("SELECT rater, scene_id, rating, p_fall FROM model_ratings").fetchall()
        assigned = {r[0] for r in c.execute("SELECT DISTINCT scene_id FROM assignments")}
        assert c.execute("SELECT * FROM subjects ORDER BY id").fetchall() == subjects_before
    assert len(rows) == len(assigned) == 8 and {r[1] for r in rows} == assigned
    assert {r[0] for r in rows} == {"model:ipe(sigma=0.02)"}
    by_name = {k: {r[1]: r[2] for r in rows}[sid] for k, sid in names.items()}
    assert by_name == {
        "2D-S1": 5,
        "2D-S2": 3,
        "2D-U1": 1,
        "2D-U2": 4,
        "3D-S1": 5,
        "3D-S2": 4,
        "3D-U1": 2,
        "3D-U2": 3,
    }
    assert len(pd.read_csv(_export(db, tmp_path))) == 8  # the export holds people's answers only


def _export(db: Path, tmp_path: Path) -> Path:
    out = tmp_path / "export.csv"
    assert cli.main(["study", "export", "--db", str(db), "--out", str(out)]) == 0
    return out


@pytest.mark.parametrize(
    ("cannot_tell", "m2d", "m3d", "overall"),
    [("half", 62.5, 87.5, 75.0), ("exclude", 200 / 3, 100.0, 500 / 6)],
)
@pytest.mark.slow
def test_analyze_reports_model_raters_apart_from_humans(
    rated, tmp_path: Path, cannot_tell, m2d, m3d, overall
) -> None:
    db, run, names = rated
    analyze(db, tmp_path / "before", run, cannot_tell=cannot_tell, command="x")
    assert (
        cli.main(
            [
                "study",
                "add-model",
                "--db",
                str(db),
                "--ratings",
                str(baseline_json(tmp_path / "a.json", names)),
            ]
        )
        == 0
    )
    analyze(db, tmp_path / "after", run, cannot_tell=cannot_tell, command="x")
    before = json.loads((tmp_path / "before" / "summary.json").read_text())
    after = json.loads((tmp_path / "after" / "summary.json").read_text())
    assert before.pop("model_raters") == {}
    raters = after.pop("model_raters")
    assert after == before  # every human (and --predictions model) number, subjects included, unchanged
    (rater,) = raters
    assert rater == "model:ipe(sigma=0.02)"
    r = raters[rater]
    pg = {x["group"]: x for x in r["per_group"]}
    assert pg["4B-2D-Uni"]["accuracy"] == pytest.approx(m2d) and pg["4B-3D-Uni"]["accuracy"] == pytest.approx(
        m3d
    )
    assert r["overall"] == pytest.approx(overall)
    assert r["histogram"] == [1, 1, 2, 2, 2]  # ratings 5 3 1 4 / 5 4 2 3
    table = pd.read_csv(tmp_path / "after" / "per_group.csv")
    old = pd.read_csv(tmp_path / "before" / "per_group.csv")
    pd.testing.assert_frame_equal(table[old.columns], old)
    assert table.set_index("group").loc["4B-2D-Uni", rater] == pytest.approx(m2d)
    md = (tmp_path / "after" / "report.md").read_text()
    assert "## Model raters (models that answered the study; not subjects)" in md
    h2d = before["per_group"][0]
    assert f"| 4B-2D-Uni | {h2d['human']:.1f} | {h2d['answers']} | {m2d:.1f} |" in md
    assert "subjects" in md and f"from 1 of {before['subjects']} subjects" in md


def test_add_model_bad_input_exits_2_and_stores_nothing(rated, tmp_path: Path, capsys) -> None:
    db, _, names = rated
    no_preds = tmp_path / "np.json"
    no_preds.write_text(json.dumps({"model": "model:ipe(sigma=0.01)", "groups": {}}))
    not_json = tmp_path / "x.json"
    not_json.write_text("{")
    cases = [
        (tmp_path / "missing.json", "not found"),
        (no_preds, "no 'predictions'"),
        (not_json, "as JSON"),
        (
            baseline_json(tmp_path / "short.json", names, drop="3D-U2"),
            "no prediction for 1 of the 8 assigned",
        ),
    ]
    for path, message in cases:
        assert cli.main(["study", "add-model", "--db", str(db), "--ratings", str(path)]) == 2, path
        err = capsys.readouterr().err
        assert message in err and "Traceback" not in err and err.count("\n") == 1, err
    with sqlite3.connect(db) as c:
        assert c.execute("SELECT COUNT(*) FROM model_ratings").fetchone()[0] == 0
    good = baseline_json(tmp_path / "ok.json", names)
    assert cli.main(["study", "add-model", "--db", str(db), "--ratings", str(good)]) == 0
    assert cli.main(["study", "add-model", "--db", str(db), "--ratings", str(good)]) == 2
    assert "already has ratings from model:ipe(sigma=0.02)" in capsys.readouterr().err
    with sqlite3.connect(db) as c:
        assert c.execute("SELECT COUNT(*) FROM model_ratings").fetchone()[0] == 8


def test_a_real_ipe_baseline_answers_the_study(rated, data: Path, tmp_path: Path, capsys) -> None:
    """sigma 0 reproduces the labels, so the IPE rates every image 1 or 5 and is right on all of them."""
    db, _, _ = rated
    out = tmp_path / "ipe.json"
    base = ["baseline", "ipe", "--data", str(data), "--noise", "0", "--samples", "1", "--workers", "1"]
    assert cli.main([*base, "--out", str(out), "--quiet"]) == 0
    assert cli.main(["study", "add-model", "--db", str(db), "--ratings", str(out)]) == 0
    analyze(db, tmp_path / "rep", command="x")
    s = json.loads((tmp_path / "rep" / "summary.json").read_text())
    r = s["model_raters"]["model:ipe(sigma=0)"]
    assert [x["accuracy"] for x in r["per_group"]] == [100.0, 100.0] and r["images"] == 8
    assert r["histogram"][1:4] == [0, 0, 0] and r["histogram"][0] == r["histogram"][4] == 4


# --- the first-block question --------------------------------------------------------------------------


def stored_mask(db: Path, scene_id: str) -> np.ndarray:
    """The block-id mask kept in the study for a scene: 0 nothing, k + 1 block k."""
    with sqlite3.connect(db) as c:
        (png,) = c.execute("SELECT mask FROM scene_blocks WHERE scene_id = ?", (scene_id,)).fetchone()
    return np.asarray(Image.open(io.BytesIO(png)))


def pixel_of(mask: np.ndarray, value: int) -> tuple[int, int]:
    """(x, y) of a pixel with ``value`` in ``mask``."""
    ys, xs = np.nonzero(mask == value)
    return int(xs[len(xs) // 2]), int(ys[len(ys) // 2])


@pytest.fixture
def asking(data: Path, tmp_path: Path, capsys) -> tuple[Path, list]:
    """A study with the first-block question: 1 subject, all 8 test scenes, 64 px (copied pictures)."""
    db = tmp_path / "asks.sqlite"
    args = ["study", "create", "--data", str(data), "--db", str(db), "--subjects", "1", "--per-group", "4",
            "--seed", "1", "--picture-size", "64", "--ask-first-block"]  # fmt: skip
    assert cli.main(args) == 0
    assert "asks which block falls first after a rating of 1 or 2" in capsys.readouterr().out
    with sqlite3.connect(db) as c:
        subjects = c.execute("SELECT id, token FROM subjects").fetchall()
    return db, subjects


def test_first_block_question_keeps_masks_and_truth_and_stores_clicks(
    asking, data: Path, tmp_path: Path
) -> None:
    db, [(sid_, token)] = asking
    with closing(connect(db)) as con:
        meta = study_meta(con)
    assert (meta["ask_first_block"], meta["first_block_ratings"], meta["pictures_made"]) == (
        True,
        [1, 2],
        "copied",
    )
    idx = load_index(data).set_index("scene_id")
    scenes = order(db, sid_)
    for s in scenes:
        drawn = render(get_scene(data, s), 64)
        assert (stored_mask(db, s) == drawn.mask + 1).all(), "the mask must be the picture's own"
        assert (pictures_folder(db) / f"{s}.png").read_bytes() == (data / idx.loc[s, "image"]).read_bytes()
    with sqlite3.connect(db) as c:
        truth = {
            r[0]: (json.loads(r[1]), r[2])
            for r in c.execute("SELECT scene_id, first_blocks, top_block FROM scene_blocks")
        }
    for s in scenes:
        times = [None if math.isnan(t) else t for t in idx.loc[s, "first_exceeded"]]
        moved = [t for t in times if t is not None]
        want = [k for k, t in enumerate(times) if moved and t == min(moved)]
        assert truth[s][0] == want and (want == []) == bool(idx.loc[s, "stable"])
    con = connect(db)
    a, b, c_, d = scenes[:4]
    block = int(stored_mask(db, a).max())  # some block seen in the picture, id + 1
    x, y = pixel_of(stored_mask(db, a), block)
    record_answer(con, token, a, 1, 900, click=Click(str(x), str(y), "1500"))
    bx, by = pixel_of(stored_mask(db, b), 0)
    record_answer(con, token, b, 2, 800, click=Click(bx, by))  # the background
    record_answer(con, token, c_, 1, 700, click=Click("", ""))  # skipped
    record_answer(con, token, d, 4, 600)  # not asked
    con.close()
    with sqlite3.connect(db) as c:
        rows = {
            r[0]: r[1:]
            for r in c.execute("SELECT scene_id, click_x, click_y, click_block, click_ms FROM answers")
        }
    assert rows == {a: (x, y, block - 1, 1500), b: (bx, by, -1, None), c_: (None,) * 4, d: (None,) * 4}
    out = tmp_path / "export.csv"
    assert cli.main(["study", "export", "--db", str(db), "--out", str(out)]) == 0
    df = pd.read_csv(out, dtype={"click_block": "Int64", "click_x": "Int64"}).set_index("scene_id")
    assert (df.loc[a, "click_block"], df.loc[a, "click_x"], df.loc[b, "click_block"]) == (block - 1, x, -1)
    assert df.loc[[c_, d], "click_block"].isna().all()
    assert json.loads(df.loc[a, "first_blocks"]) == truth[a][0] and df.loc[a, "top_block"] == truth[a][1]
    assert list(pd.read_csv(out, nrows=0).columns) == EXPORT_COLUMNS


def test_first_block_bad_clicks_get_400_and_store_nothing(asking, data: Path, tmp_path: Path) -> None:
    db, [(sid_, token)] = asking
    first = order(db, sid_)[0]
    ok = {"scene_id": first, "rating": "1", "response_ms": "5"}
    srv = Server(db)
    try:
        for extra, message in [
            ({"click_x": "64", "click_y": "3"}, b"click_x must be a whole pixel number from 0 to 63"),
            ({"click_x": "3", "click_y": "-1"}, b"click_y must be a whole pixel number"),
            ({"click_x": "3"}, b"click_y must be"),
            ({"click_x": "1.5", "click_y": "3"}, b"click_x must be"),
            ({"click_x": "3", "click_y": "3", "click_ms": "soon"}, b"click_ms must be a whole number"),
            ({"click_x": "3", "click_y": "3", "rating": "4"}, b"only after a rating of 1 or 2, got 4"),
        ]:
            code, body = srv.request("POST", f"/s/{token}/answer", {**ok, **extra})
            assert code == 400 and message in body, (extra, code, body)
            assert answers(db) == []
        assert srv.request("POST", f"/s/{token}/answer", {**ok, "click_x": "0", "click_y": "63"})[0] == 303
        assert [r[5:8] for r in answers(db)] == [(0, 63, int(stored_mask(db, first)[63, 0]) - 1)]
    finally:
        srv.stop()
    db2 = tmp_path / "plain.sqlite"  # a study without the question
    (s,) = create_study(data, db2, subjects=1, per_group=1, picture_size=64)
    srv = Server(db2)
    try:
        body = {"scene_id": order(db2, 1)[0], "rating": "1", "click_x": "3", "click_y": "3"}
        code, text = srv.request("POST", f"/s/{s.token}/answer", body)
        assert code == 400 and b"does not ask which block falls first" in text
        assert answers(db2) == []
        assert b"data-first-block" not in srv.request("GET", f"/s/{s.token}/rate")[1]
    finally:
        srv.stop()


def test_a_study_file_from_before_the_question_still_opens(data: Path, tmp_path: Path) -> None:
    db = tmp_path / "old.sqlite"
    (s,) = create_study(data, db, subjects=1, per_group=1, picture_size=64)
    with sqlite3.connect(db) as c:  # the schema before the first-block question
        for col in ("click_x", "click_y", "click_block", "click_ms"):
            c.execute(f"ALTER TABLE answers DROP COLUMN {col}")
        c.execute("DROP TABLE scene_blocks")
    scenes = order(db, 1)
    srv = Server(db)
    try:
        code, _ = srv.request("POST", f"/s/{s.token}/answer", {"scene_id": scenes[0], "rating": "2"})
        assert code == 303
        bad = {"scene_id": scenes[1], "rating": "2", "click_x": "1", "click_y": "1"}
        assert srv.request("POST", f"/s/{s.token}/answer", bad)[0] == 400
    finally:
        srv.stop()
    out = tmp_path / "old.csv"
    assert cli.main(["study", "export", "--db", str(db), "--out", str(out)]) == 0
    df = pd.read_csv(out)
    assert len(df) == 1 and df[["click_x", "click_block", "first_blocks", "top_block"]].isna().all().all()
    analyze(db, tmp_path / "rep", command="x")
    summary = json.loads((tmp_path / "rep" / "summary.json").read_text())
    assert summary["first_block"] is None and summary["answers"] == 1
    assert "Which block falls first" not in (tmp_path / "rep" / "report.md").read_text()


def test_analyze_scores_first_block_clicks_against_the_first_block_to_move(asking, tmp_path: Path) -> None:
    """Hand-made answers on the 8 test scenes (per group S1 < S2 stand, U1 < U2 fall, by id):
    2D-U1 rated 1, click on a first block (right); 2D-U2 rated 2, click on a block that did not
    move first (wrong); 3D-U1 rated 1, click on the background (wrong); 3D-U2 rated 2, skipped;
    2D-S1 rated 1 with a click (asked, but the tower stands); every other scene rated 4 or 5."""
    db, [(sid_, token)] = asking
    with sqlite3.connect(db) as c:
        info = {r[0]: (bool(r[1]), r[2]) for r in c.execute("SELECT scene_id, stable, grp FROM scenes")}
        truth = {
            r[0]: (json.loads(r[1]), r[2])
            for r in c.execute("SELECT scene_id, first_blocks, top_block FROM scene_blocks")
        }
    names = {}
    for g in ("2D", "3D"):
        mine = sorted(s for s in info if info[s][1] == f"4B-{g}-Uni")
        stand, fall = [s for s in mine if info[s][0]], [s for s in mine if not info[s][0]]
        names |= {f"{g}-S1": stand[0], f"{g}-S2": stand[1], f"{g}-U1": fall[0], f"{g}-U2": fall[1]}
    m = {k: stored_mask(db, s) for k, s in names.items()}
    right = next(k for k in truth[names["2D-U1"]][0] if (m["2D-U1"] == k + 1).any())
    wrong = next(k for k in range(4) if k not in truth[names["2D-U2"]][0] and (m["2D-U2"] == k + 1).any())
    plan = {
        "2D-U1": (1, Click(*pixel_of(m["2D-U1"], right + 1))),
        "2D-U2": (2, Click(*pixel_of(m["2D-U2"], wrong + 1))),
        "3D-U1": (1, Click(*pixel_of(m["3D-U1"], 0))),
        "3D-U2": (2, None),
        "2D-S1": (1, Click(*pixel_of(m["2D-S1"], int(m["2D-S1"].max())))),
    }
    by_id = {s: k for k, s in names.items()}
    con = connect(db)
    for s in order(db, sid_):
        rating, click = plan.get(by_id[s], (5 if info[s][0] else 4, None))
        record_answer(con, token, s, rating, 100, click=click)
    con.close()
    analyze(db, tmp_path / "rep", command="x")
    fb = json.loads((tmp_path / "rep" / "summary.json").read_text())["first_block"]
    assert (fb["asked_after"], fb["asked"], fb["asked_on_standing"], fb["skipped"]) == ([1, 2], 5, 1, 1)
    assert (fb["scored"], fb["background"]) == (3, 1)
    assert (fb["overall"]["human"]["correct"], fb["overall"]["human"]["n"]) == (1, 3)
    assert fb["overall"]["human"]["ci95"] == pytest.approx(list(wilson(1, 3)))
    pg = {r["group"]: r for r in fb["per_group"]}
    assert pg["4B-2D-Uni"]["human"]["accuracy"] == 0.5 and pg["4B-3D-Uni"]["human"]["accuracy"] == 0.0
    scored = [names["2D-U1"], names["2D-U2"], names["3D-U1"]]
    tops = sum(truth[s][1] in truth[s][0] for s in scored)
    assert fb["overall"]["top_block"]["correct"] == tops and fb["overall"]["top_block"]["n"] == 3
    assert fb["overall"]["chance"] == pytest.approx(np.mean([len(truth[s][0]) / 4 for s in scored]))
    md = (tmp_path / "rep" / "report.md").read_text()
    assert "## Which block falls first (the first-block question)" in md
    assert "| Overall | 3 | 33.3 |" in md and "1 on the background" in md


def test_ask_first_block_on_a_dataset_without_first_exceeded_is_one_line(
    data: Path, tmp_path: Path, capsys
) -> None:
    old = tmp_path / "old-data"  # as a dataset made before the index had per-block times
    shutil.copytree(data, old)
    load_index(old).drop(columns=["first_exceeded"]).to_parquet(old / "index.parquet")
    card = json.loads((old / "dataset.json").read_text())
    card["checksums"]["index.parquet"] = checksum(old / "index.parquet")
    (old / "dataset.json").write_text(json.dumps(card))
    out = tmp_path / "studies"
    out.mkdir()
    base = ["study", "create", "--data", str(old), "--db", str(out / "s.sqlite"), "--picture-size", "64"]
    assert cli.main([*base, "--ask-first-block"]) == 2
    err = capsys.readouterr().err
    assert "has no per-block first_exceeded column" in err and "--ask-first-block" in err
    assert err.count("\n") == 1 and list(out.iterdir()) == []
    assert cli.main(base) == 0, "without the question such a dataset is still fine"


def test_analyze_says_why_there_is_no_psychometric_curve(rated, tmp_path: Path) -> None:
    db, run, _ = rated
    out = tmp_path / "no-curve"
    report = analyze(db, out, run, data=tmp_path / "gone")
    s = json.loads((out / "summary.json").read_text())
    assert s["psychometric"].startswith("no psychometric curve: the study's dataset cannot be read")
    assert "No psychometric curve" in report.read_text()
    assert not (out / "figures" / "psychometric.png").exists()


def test_the_rating_cuts_live_below_the_study() -> None:
    """The p_fall-to-answer names the study re-exports are the very objects of :mod:`teeter.judge.ratings`."""
    import teeter.judge.ratings
    import teeter.study.ratings

    for name in ("RATING_CUTS", "MODEL_PREFIX", "rating_from_p_fall", "model_rater"):
        assert getattr(teeter.study.ratings, name) is getattr(teeter.judge.ratings, name)


def test_the_judges_load_without_the_study() -> None:
    """The IPE answers on the study's scale from :mod:`teeter.judge.ratings`, so importing the judges loads
    nothing of the human study (which sits above them)."""
    code = (
        "import sys, teeter.judge.baselines\nprint([m for m in sys.modules if m.startswith('teeter.study')])"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"


STORE_NAMES = (
    "CLICK_COLUMNS EXPORT_COLUMNS INCOMPLETE PAPER_PER_GROUP PICTURE_SIZE Click Pictures Progress Subject "
    "SubjectStatus add_model command_line connect create_study export_csv fitting_per_group image_path "
    "model_ratings_frame pictures_folder progress ratings_frame record_answer sample_assignments study_meta "
    "study_pictures study_status subjects_of"
).split()


def test_the_split_modules_keep_the_old_import_paths() -> None:
    """``store`` and ``analysis`` are split by concept; every name they held is still importable from
    them and from the package, as the very object the module holding it defines."""
    import teeter.study
    import teeter.study.analysis
    import teeter.study.store

    assert [n for n in STORE_NAMES if not hasattr(teeter.study.store, n)] == []
    for name in set(STORE_NAMES) & set(teeter.study.__all__):
        assert getattr(teeter.study.store, name) is getattr(teeter.study, name)
    for name in ("PARAMETERS", "GALLERY_KINDS", "analyze"):
        assert getattr(teeter.study.analysis, name) is getattr(teeter.study, name)
    assert teeter.study.create_study.__module__ == "teeter.study.create"
    assert teeter.study.analyze.__module__ == "teeter.study.analysis"
