"""Video feedback in a real browser: Playwright drives Debian's Chromium against `teeter study
serve`; the SQLite file is read at the moment the browser asks for each video."""

from __future__ import annotations

import sqlite3
from pathlib import Path

import pytest

from conftest import CHROMIUM, Server, order, require_browser, study_data
from teeter.study import RATINGS, create_study

require_browser()

import playwright.sync_api as sync_api  # noqa: E402

pytestmark = [pytest.mark.browser, pytest.mark.slow]
expect = sync_api.expect
NAME = {n: f"{n} {name}" for n, name, _ in RATINGS}


def answer_of(db: Path, subject: int, scene: str) -> list[tuple]:
    with sqlite3.connect(db) as con:
        return con.execute(
            "SELECT rating FROM answers WHERE subject_id = ? AND scene_id = ?", (subject, scene)
        ).fetchall()


def test_each_answer_is_stored_before_its_video_is_asked_for_and_plays(tmp_path_factory) -> None:
    data = study_data(tmp_path_factory)
    db = tmp_path_factory.mktemp("feedback-browser") / "study.sqlite"
    (s,) = create_study(data, db, subjects=1, per_group=2, picture_size=64, feedback="video")
    scenes = order(db, s.id)
    stable = dict(sqlite3.connect(db).execute("SELECT scene_id, stable FROM scenes").fetchall())
    asked: list[tuple[str, list]] = []

    def on_video(route, request) -> None:
        scene = request.url.rsplit("/", 1)[1]
        asked.append((scene, answer_of(db, s.id, scene)))
        route.continue_()

    server = Server(db)
    with sync_api.sync_playwright() as p:
        browser = p.chromium.launch(executable_path=str(CHROMIUM), args=["--no-sandbox", "--headless"])
        try:
            page = browser.new_page()
            refused = []
            page.on("console", lambda m: refused.append(m.text) if "Content Security" in m.text else None)
            page.route("**/video/**", on_video)
            page.goto(server.url + s.url_path)
            page.get_by_role("link", name="Start").click()
            for k, scene in enumerate(scenes):
                expect(page.locator("#progress")).to_have_text(f"{k + 1} / {len(scenes)}")
                assert answer_of(db, s.id, scene) == []
                page.get_by_role("button", name=NAME[1 + k % 5], exact=True).click()
                expect(page).to_have_url(f"{server.url}{s.url_path}/feedback/{scene}")
                page.wait_for_function("() => document.body.dataset.playing === '1'", timeout=20_000)
                assert asked and asked[-1] == (scene, [(1 + k % 5,)]), "the video came before its answer"
                size = page.locator("#outcome").evaluate("v => [v.videoWidth, v.videoHeight, v.duration]")
                assert size[:2] == [64, 64] and 1.9 < size[2] < 2.2
                words = "The tower stood." if stable[scene] else "The tower fell."
                expect(page.locator("#outcome-text")).to_have_text(words)
                page.wait_for_function("() => document.body.dataset.ended === '1'", timeout=20_000)
                page.keyboard.press("Enter")
            expect(page.get_by_role("heading", name="Thank you!")).to_be_visible()
            assert {a[0] for a in asked} == set(scenes)
            assert refused == [], "the page must need nothing the Content-Security-Policy refuses"
        finally:
            browser.close()
            server.stop()
