"""The web app participants use: Flask, with its pages in templates/ and its CSS and JavaScript
in static/, so the Content-Security-Policy allows no inline script or style."""

from __future__ import annotations

import socket
import sqlite3
from collections.abc import Iterator
from contextlib import closing, contextmanager
from pathlib import Path
from typing import Any

from teeter.study.answers import Click, image_path, progress, record_answer, study_pictures
from teeter.study.create import subjects_of
from teeter.study.database import connect, study_meta
from teeter.study.errors import AnswerRejected, StudyError
from teeter.study.feedback import answered, video_file
from teeter.study.ratings import RATINGS

CSP = (
    "default-src 'none'; img-src 'self'; media-src 'self'; style-src 'self'; script-src 'self'; "
    "form-action 'self'; "
    "frame-ancestors 'none'"
)

MAX_BODY = 4096
"""Bytes a request body may have: an answer is three short fields (under 100 bytes)."""


def create_app(db: str | Path, data: str | Path | None = None, *, max_body: int = MAX_BODY) -> Any:
    """The Flask app participants use. ``data`` overrides the dataset folder recorded in a study made
    before studies kept their own pictures. Refused (StudyError) when a picture of the study is missing."""
    try:
        from flask import Flask, abort, redirect, render_template, request, send_file
        from werkzeug.exceptions import HTTPException
    except ImportError:
        raise StudyError(
            "teeter study serve needs Flask, part of teeter's install: python3 -m pip install -e . "
            "in teeter's checkout"
        ) from None

    if max_body < 1:
        raise StudyError(f"`max_body` must be at least 1 byte, got {max_body}")
    if data is not None and not Path(data).is_dir():
        raise StudyError(f"dataset folder {data} not found; pass the moved dataset as `data=DIR`")
    with closing(connect(db)) as con:
        journal = con.execute("PRAGMA journal_mode").fetchone()[0]
        pictures = study_pictures(con, db, data)
        meta = study_meta(con)
    first_block = (
        " ".join(map(str, meta.get("first_block_ratings", []))) if meta.get("ask_first_block") else ""
    )
    if journal != "wal":
        raise StudyError(f"{db} is not in WAL mode ({journal}); was it made by teeter study create?")
    if not pictures.root.is_dir():
        raise StudyError(
            f"picture folder {pictures.root} not found; keep it beside the study file "
            "(or, for a study without one, pass the moved dataset as `data=DIR`)"
        )
    videos = meta.get("feedback") == "video"
    missing = pictures.missing()
    if videos:
        missing += [
            video_file(s) for s in sorted(pictures.files) if not (pictures.root / video_file(s)).is_file()
        ]
    what = "pictures and videos" if videos else "pictures"
    if missing:
        raise StudyError(
            f"{len(missing)} of the study's {len(pictures.files) * (1 + videos)} {what} are missing from "
            f"{pictures.root} (first: {missing[0]}); restore them before serving"
        )
    app = Flask(__name__, static_folder="static", static_url_path="/static")
    app.url_map.merge_slashes = False
    app.config.update(
        TEETER_DB=str(db), MAX_CONTENT_LENGTH=max_body, MAX_FORM_MEMORY_SIZE=max_body, MAX_FORM_PARTS=16
    )

    def page(kind: str, status: int = 200, **kw: Any) -> Any:
        body = render_template(f"{kind}.html", ratings=RATINGS, title=kw.pop("title", "Tower study"), **kw)
        return body, status

    @contextmanager
    def db_con() -> Iterator[sqlite3.Connection]:
        con = connect(app.config["TEETER_DB"])
        try:
            yield con
        finally:
            con.close()

    @app.errorhandler(AnswerRejected)
    def rejected(e: AnswerRejected) -> Any:
        token = request.view_args.get("token") if request.view_args else None
        back = f"/s/{token}/rate" if token and e.status not in (403, 404) else None
        return page(
            "error",
            e.status,
            title="Not saved" if request.method == "POST" else "Not found",
            message=str(e),
            back_url=back,
        )

    messages = {
        404: ("Not found", "There is nothing here; open the link you were given."),
        405: ("Not allowed", "This address does not accept that request."),
        411: ("Not saved", "An answer must say its length (Content-Length)."),
        413: ("Not saved", f"The request is larger than this study accepts ({max_body} bytes)."),
    }

    @app.errorhandler(HTTPException)
    def http_error(e: Any) -> Any:
        title, message = messages.get(e.code, ("Not saved", "The request could not be understood."))
        return page("error", e.code or 400, title=title, message=message)

    @app.after_request
    def headers(resp: Any) -> Any:
        resp.headers["Cache-Control"] = "no-store"
        resp.headers["Referrer-Policy"] = "no-referrer"
        resp.headers["X-Content-Type-Options"] = "nosniff"
        resp.headers["Content-Security-Policy"] = CSP
        resp.headers["X-Frame-Options"] = "DENY"
        return resp

    @app.get("/")
    def home() -> Any:
        return page(
            "error", title="Tower study", message="Open the private link you were given to take part."
        )

    @app.get("/s/<token>")
    def instructions(token: str) -> Any:
        with db_con() as con:
            p = progress(con, token)
        if p.scene_id is None:
            return redirect(f"/s/{token}/rate", 303)
        return page("instructions", total=p.total, answered=p.answered, rate_url=f"/s/{token}/rate")

    @app.get("/s/<token>/rate")
    def rate(token: str) -> Any:
        with db_con() as con:
            p = progress(con, token)
        if p.scene_id is None:
            return page("done", total=p.total, title="Thank you")
        return page(
            "rate",
            total=p.total,
            answered=p.answered,
            scene_id=p.scene_id,
            image_url=f"/s/{token}/image/{p.scene_id}",
            answer_url=f"/s/{token}/answer",
            first_block=first_block,
        )

    @app.post("/s/<token>/answer")
    def answer(token: str) -> Any:
        same_origin(request.headers)
        with db_con() as con:
            progress(con, token)  # an unknown token is refused before the body is read
            if request.content_length is None and "Transfer-Encoding" in request.headers:
                abort(411)
            form = request.form
            click = Click(form.get("click_x"), form.get("click_y"), form.get("click_ms"))
            record_answer(
                con, token, form.get("scene_id"), form.get("rating"), form.get("response_ms"), pictures, click
            )
        if videos:  # the answer is stored (committed) by now: only then is its video reachable
            return redirect(f"/s/{token}/feedback/{form.get('scene_id')}", 303)
        return redirect(f"/s/{token}/rate", 303)

    def answered_scene(con: sqlite3.Connection, token: str, scene_id: str) -> Any:
        if not videos:
            abort(404)
        row = answered(con, progress(con, token).subject_id, scene_id)
        if row is None:
            raise AnswerRejected(404, "there is no video of this scene for you yet; answer it first")
        return row

    @app.get("/s/<token>/feedback/<scene_id>")
    def feedback(token: str, scene_id: str) -> Any:
        with db_con() as con:
            row = answered_scene(con, token, scene_id)
            p = progress(con, token)
        return page(
            "feedback",
            total=p.total,
            answered=p.answered,
            video_url=f"/s/{token}/video/{scene_id}",
            next_url=f"/s/{token}/rate",
            fell=not row["stable"],
        )

    @app.get("/s/<token>/video/<scene_id>")
    def video(token: str, scene_id: str) -> Any:
        with db_con() as con:
            answered_scene(con, token, scene_id)
        path = pictures.root / video_file(scene_id)
        return send_file(path, mimetype="video/mp4", max_age=0, etag=False, conditional=True)

    @app.get("/s/<token>/image/<scene_id>")
    def image(token: str, scene_id: str) -> Any:
        with db_con() as con:
            path = image_path(con, token, scene_id, pictures)
        return send_file(path, mimetype="image/png", max_age=0, etag=False, conditional=False)

    return app


def same_origin(headers: Any) -> None:
    """Refuse (403) a request a browser says came from elsewhere. ``Sec-Fetch-Site`` (set by the
    browser, not by the page) decides when present: only ``same-origin`` passes; the ``Origin`` of
    such a request may be ``null`` (what browsers send under ``Referrer-Policy: no-referrer``).
    Without it, an ``Origin`` must name the ``Host`` asked for (host and port, so that a TLS proxy
    that keeps ``Host`` passes). A client that sends neither header (not a browser) passes."""
    from urllib.parse import urlsplit

    site = headers.get("Sec-Fetch-Site")
    origin = headers.get("Origin")
    if site is not None:
        ok = site == "same-origin"
    elif origin is not None:
        try:
            netloc = urlsplit(origin).netloc
        except ValueError:
            netloc = ""
        ok = bool(netloc) and netloc.lower() == str(headers.get("Host", "")).lower()
    else:
        ok = True
    if not ok:
        raise AnswerRejected(403, "answers are only accepted from the study's own pages")


def _handler(idle_timeout: float, request_timeout: float) -> type:
    """Werkzeug's request handler with a socket timeout (``idle_timeout``: a read or write that waits
    longer ends the connection), a deadline for each whole request (``request_timeout``: the
    connection is shut down when it passes, so a client that trickles bytes cannot hold a thread)
    and no ``Server`` header (no versions to advertise)."""
    import threading

    from werkzeug.serving import WSGIRequestHandler

    class Handler(WSGIRequestHandler):
        timeout = idle_timeout

        def handle_one_request(self) -> None:
            timer = threading.Timer(request_timeout, self._cut)
            timer.daemon = True
            timer.start()
            try:
                super().handle_one_request()
            finally:
                timer.cancel()

        def _cut(self) -> None:
            try:
                self.connection.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass

        def send_header(self, keyword: str, value: str) -> None:
            if keyword.lower() != "server":
                super().send_header(keyword, value)

    return Handler


def serve(
    db: str | Path,
    host: str = "127.0.0.1",
    port: int = 8000,
    *,
    data: str | Path | None = None,
    quiet: bool = False,
    max_body: int = MAX_BODY,
    idle_timeout: int = 10,
    request_timeout: int = 30,
) -> None:
    """Run the study on a threaded WSGI server until interrupted; ``port`` 0 picks a free one.

    Bodies over ``max_body`` bytes get 413 unread; a connection silent for ``idle_timeout`` seconds,
    or a request not done in ``request_timeout`` seconds, is closed."""
    import logging

    from werkzeug.serving import make_server

    if not 0 <= port <= 65535:
        raise StudyError(f"`port` must be 0 to 65535, got {port}")
    if idle_timeout < 1 or request_timeout < 1:
        raise StudyError(
            "`idle_timeout` and `request_timeout` must be at least 1 s, "
            f"got {idle_timeout} and {request_timeout}"
        )
    app = create_app(db, data, max_body=max_body)
    if quiet:
        logging.getLogger("werkzeug").setLevel(logging.WARNING)
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    try:
        sock = socket.create_server((host, port), family=family, backlog=128)
    except OSError as e:
        raise StudyError(
            f"cannot listen on {host}:{port}: {e.strerror or e}; choose another `port`"
        ) from None
    handler = _handler(idle_timeout, request_timeout)
    server = make_server(host, port, app, threaded=True, fd=sock.fileno(), request_handler=handler)
    n = len(subjects_of(db))
    print(
        f"serving {n} subjects of {db} at http://{host}:{server.port}/ "
        "(each participant opens /s/<their token>; Ctrl-C stops)",
        flush=True,
    )
    try:
        server.serve_forever()
    finally:
        server.server_close()
        sock.close()
