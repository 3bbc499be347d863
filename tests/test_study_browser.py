"""The study in a real browser: Playwright drives Debian's Chromium against `teeter study serve`
started here on a free loopback port, and the SQLite file is read back after every step."""

from __future__ import annotations

import io
import sqlite3
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from conftest import CHROMIUM, Server, order, require_browser, study_data
from teeter.study import PICTURE_SIZE, RATINGS, create_study

require_browser()

import playwright.sync_api as sync_api  # noqa: E402

pytestmark = pytest.mark.browser

expect = sync_api.expect
NAME = {n: f"{n} {name}" for n, name, _ in RATINGS}
PHONE = {"width": 375, "height": 667}


@pytest.fixture(scope="module")
def browser():
    with sync_api.sync_playwright() as p:
        b = p.chromium.launch(
            executable_path=str(CHROMIUM),
            args=[
                "--no-sandbox",
                "--headless",
                "--disable-gpu",
                "--disable-background-networking",
                "--disable-component-update",
                "--disable-sync",
                "--no-first-run",
            ],  # fmt: skip
        )
        yield b
        b.close()


@pytest.fixture(scope="module")
def study(tmp_path_factory: pytest.TempPathFactory):
    data = study_data(tmp_path_factory)
    db = tmp_path_factory.mktemp("browser") / "study.sqlite"
    return db, create_study(data, db, subjects=4, per_group=3, seed=5)


@pytest.fixture
def server(study):
    srv = Server(study[0])
    yield srv
    srv.stop()


def stored(db: Path, subject: int) -> list[tuple]:
    """(scene, rating, response_ms, answered_at) in showing order."""
    with sqlite3.connect(db) as con:
        return con.execute(
            "SELECT r.scene_id, r.rating, r.response_ms, r.answered_at FROM answers r JOIN assignments a"
            " ON a.subject_id = r.subject_id AND a.scene_id = r.scene_id"
            " WHERE r.subject_id = ? ORDER BY a.position",
            (subject,),
        ).fetchall()


def on_image(page, token: str, scene: str, k: int, total: int) -> None:
    expect(page.locator("#progress")).to_have_text(f"{k + 1} / {total}")
    expect(page.locator("#stimulus")).to_have_attribute("src", f"/s/{token}/image/{scene}")
    page.wait_for_function("() => document.body.dataset.ready && document.images[0].complete")
    assert page.locator("#stimulus").evaluate("i => i.naturalWidth") == PICTURE_SIZE


def rating_for(subject: int, k: int) -> int:
    return 1 + (3 * subject + k) % 5


@pytest.mark.slow
def test_a_participant_answers_a_whole_session_with_clicks_and_keys(browser, study, server) -> None:
    db, subjects = study
    s = subjects[0]
    scenes = order(db, s.id)
    page = browser.new_page(viewport={"width": 1280, "height": 900})
    refused = []
    page.on("console", lambda m: refused.append(m.text) if "Content Security Policy" in m.text else None)
    csp = page.goto(server.url + s.url_path).headers["content-security-policy"]
    directives = dict(d.strip().split(" ", 1) for d in csp.split(";"))
    assert directives["script-src"] == "'self'" and directives["style-src"] == "'self'", csp
    assert "unsafe-inline" not in csp
    assert page.locator(".start").evaluate("a => getComputedStyle(a).display") == "inline-block"
    expect(page.get_by_role("heading", name="Will the tower fall?")).to_be_visible()
    for n in range(1, 6):
        expect(page.get_by_text(NAME[n].split(" ", 1)[1]).first).to_be_visible()
    page.get_by_role("link", name="Start").click()
    for n in range(1, 6):
        expect(page.get_by_role("button", name=NAME[n], exact=True)).to_be_visible()
    assert page.get_by_role("button").count() == 5
    for k, scene in enumerate(scenes):
        on_image(page, s.token, scene, k, len(scenes))
        assert len(stored(db, s.id)) == k
        if k == 3:
            page.reload()
            on_image(page, s.token, scene, k, len(scenes))
            assert len(stored(db, s.id)) == k
        if k % 2:
            page.keyboard.press(str(rating_for(s.id, k)))
        else:
            page.get_by_role("button", name=NAME[rating_for(s.id, k)], exact=True).click()
        if k + 1 < len(scenes):
            expect(page.locator("#progress")).to_have_text(f"{k + 2} / {len(scenes)}")
            assert len(stored(db, s.id)) == k + 1, "each answer must be stored the moment it is given"
    expect(page.get_by_role("heading", name="Thank you!")).to_be_visible()
    got = stored(db, s.id)
    assert [(g[0], g[1]) for g in got] == [(sc, rating_for(s.id, k)) for k, sc in enumerate(scenes)]
    assert all(isinstance(g[2], int) and g[2] >= 0 for g in got)
    assert all(g[3].startswith("20") and g[3].endswith("+00:00") for g in got)
    page.keyboard.press("5")
    page.goto(server.url + s.url_path)
    expect(page.get_by_role("heading", name="Thank you!")).to_be_visible()
    assert stored(db, s.id) == got
    assert refused == [], "the page must need nothing the Content-Security-Policy refuses"
    page.close()


@pytest.mark.slow
def test_a_server_restart_loses_nothing_and_asks_nothing_twice(browser, study) -> None:
    db, subjects = study
    s = subjects[1]
    scenes = order(db, s.id)
    server = Server(db)
    page = browser.new_page()
    try:
        page.goto(server.url + s.url_path + "/rate")
        for k in range(3):
            on_image(page, s.token, scenes[k], k, len(scenes))
            page.keyboard.press(str(rating_for(s.id, k)))
        on_image(page, s.token, scenes[3], 3, len(scenes))
        server.stop(kill=True)
        assert [g[0] for g in stored(db, s.id)] == scenes[:3]
        server = Server(db, port=server.port)
        page.reload()
        on_image(page, s.token, scenes[3], 3, len(scenes))
        page.goto(server.url + s.url_path)
        expect(page.get_by_role("link", name=f"Continue (4 / {len(scenes)})")).to_be_visible()
        page.get_by_role("link", name=f"Continue (4 / {len(scenes)})").click()
        for k in range(3, len(scenes)):
            on_image(page, s.token, scenes[k], k, len(scenes))
            page.get_by_role("button", name=NAME[rating_for(s.id, k)], exact=True).click()
        expect(page.get_by_role("heading", name="Thank you!")).to_be_visible()
    finally:
        page.close()
        server.stop()
    assert [(g[0], g[1]) for g in stored(db, s.id)] == [
        (sc, rating_for(s.id, k)) for k, sc in enumerate(scenes)
    ]


@pytest.mark.slow
def test_two_participants_at_once_keep_their_own_orders_one_on_a_phone(browser, study, server) -> None:
    db, subjects = study
    a, b = subjects[2], subjects[3]
    orders = {a.id: order(db, a.id), b.id: order(db, b.id)}
    assert orders[a.id] != orders[b.id]
    desk = browser.new_context(viewport={"width": 1024, "height": 768})
    phone = browser.new_context(viewport=PHONE, is_mobile=True, has_touch=True, device_scale_factor=2)
    pages = {a.id: desk.new_page(), b.id: phone.new_page()}
    for s in (a, b):
        pages[s.id].goto(server.url + s.url_path)
        pages[s.id].get_by_role("link", name="Start").click()
    p = pages[b.id]
    on_image(p, b.token, orders[b.id][0], 0, len(orders[b.id]))
    assert p.evaluate("document.documentElement.scrollWidth <= window.innerWidth")
    img = p.locator("#stimulus").bounding_box()
    assert (
        img["x"] >= 0 and img["x"] + img["width"] <= PHONE["width"] and img["width"] >= 0.8 * PHONE["width"]
    )
    for n in range(1, 6):
        box = p.get_by_role("button", name=NAME[n], exact=True).bounding_box()
        assert box["x"] >= 0 and box["x"] + box["width"] <= PHONE["width"], NAME[n]
        assert box["y"] + box["height"] <= PHONE["height"], f"{NAME[n]} needs scrolling on a phone"
        assert box["height"] >= 40, "buttons must be big enough to tap"
    for k in range(len(orders[a.id])):
        for s in (a, b):
            page = pages[s.id]
            on_image(page, s.token, orders[s.id][k], k, len(orders[s.id]))
            button = page.get_by_role("button", name=NAME[rating_for(s.id, k)], exact=True)
            button.tap() if s is b else button.click()
    for s in (a, b):
        expect(pages[s.id].get_by_text("Thank you!")).to_be_visible()
        got = [(g[0], g[1]) for g in stored(db, s.id)]
        assert got == [(sc, rating_for(s.id, k)) for k, sc in enumerate(orders[s.id])]
    desk.close()
    phone.close()


@pytest.fixture(scope="module")
def asking(tmp_path_factory: pytest.TempPathFactory):
    """A study with the first-block question at the default 512 px (pictures and masks rendered)."""
    data = study_data(tmp_path_factory)
    db = tmp_path_factory.mktemp("asking") / "study.sqlite"
    return db, create_study(data, db, subjects=1, per_group=2, seed=2, ask_first_block=True)


def block_mask(db: Path, scene: str) -> np.ndarray:
    with sqlite3.connect(db) as con:
        (png,) = con.execute("SELECT mask FROM scene_blocks WHERE scene_id = ?", (scene,)).fetchone()
    return np.asarray(Image.open(io.BytesIO(png)))


def inside(mask: np.ndarray, value: int, margin: int = 4) -> tuple[int, int]:
    """(x, y) of a pixel of ``value`` whose whole (2 margin + 1)^2 neighbourhood has that value, so a
    click a pixel off from rounding still lands on it."""
    same = mask == value
    h, w = mask.shape
    ok = np.ones_like(same)
    for dy in range(-margin, margin + 1):
        for dx in range(-margin, margin + 1):
            ok &= np.roll(np.roll(same, dy, 0), dx, 1)
    ok[:margin] = ok[-margin:] = False
    ok[:, :margin] = ok[:, -margin:] = False
    ys, xs = np.nonzero(ok)
    assert len(xs), f"no pixel deep inside value {value}"
    return int(xs[len(xs) // 2]), int(ys[len(ys) // 2])


def clicks(db: Path) -> dict[str, tuple]:
    with sqlite3.connect(db) as con:
        return {
            r[0]: r[1:]
            for r in con.execute(
                "SELECT scene_id, rating, click_x, click_y, click_block, click_ms FROM answers"
            )
        }


@pytest.mark.slow
def test_the_first_block_question_stores_the_block_under_the_click(browser, asking) -> None:
    db, (s,) = asking
    scenes = order(db, s.id)
    server = Server(db)
    page = browser.new_page(viewport={"width": 1024, "height": 600})  # the picture shown at about 2/3
    refused = []
    page.on("console", lambda m: refused.append(m.text) if "Content Security Policy" in m.text else None)
    prompt = page.get_by_text("Click the block you think will fall first.")
    try:
        page.goto(server.url + s.url_path + "/rate")
        on_image(page, s.token, scenes[0], 0, len(scenes))
        expect(prompt).to_be_hidden()
        mask = block_mask(db, scenes[0])
        assert mask.shape == (PICTURE_SIZE, PICTURE_SIZE)
        block = int(np.bincount(mask.ravel())[1:].argmax()) + 1  # the block seen largest, id + 1
        x, y = inside(mask, block)
        page.get_by_role("button", name=NAME[1], exact=True).click()
        expect(prompt).to_be_visible()
        expect(page.get_by_role("button", name=NAME[1], exact=True)).to_be_hidden()
        assert clicks(db) == {}, "the rating waits for the click"
        page.keyboard.press("3")  # rating keys do nothing while the picture asks for a click
        box = page.locator("#stimulus").bounding_box()
        scale = box["width"] / PICTURE_SIZE
        assert scale < 0.8, "the picture must be shown scaled down, so that the scaling is tested"
        page.mouse.click(box["x"] + (x + 0.5) * scale, box["y"] + (y + 0.5) * scale)
        on_image(page, s.token, scenes[1], 1, len(scenes))
        got = clicks(db)[scenes[0]]
        assert got[0] == 1 and abs(got[1] - x) <= 2 and abs(got[2] - y) <= 2, (got, x, y)
        assert got[3] == block - 1 == int(mask[got[2], got[1]]) - 1, (
            "the stored block is the one under the pixel"
        )
        assert got[4] >= 0

        bx, by = inside(block_mask(db, scenes[1]), 0)  # the background
        page.keyboard.press("2")
        expect(prompt).to_be_visible()
        page.mouse.click(box["x"] + (bx + 0.5) * scale, box["y"] + (by + 0.5) * scale)
        on_image(page, s.token, scenes[2], 2, len(scenes))
        got = clicks(db)[scenes[1]]
        assert got[0] == 2 and abs(got[1] - bx) <= 2 and abs(got[2] - by) <= 2 and got[3] == -1, got

        page.get_by_role("button", name=NAME[1], exact=True).click()
        page.get_by_role("button", name="Skip").click()
        on_image(page, s.token, scenes[3], 3, len(scenes))
        assert clicks(db)[scenes[2]] == (1, None, None, None, None)

        page.get_by_role("button", name=NAME[5], exact=True).click()  # a stable rating: not asked
        expect(page.get_by_role("heading", name="Thank you!")).to_be_visible()
        assert clicks(db)[scenes[3]] == (5, None, None, None, None)
    finally:
        page.close()
        server.stop()
    assert refused == [], "the page must need nothing the Content-Security-Policy refuses"
