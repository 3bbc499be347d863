"""``teeter study``: the human study, from its links (create) and web app (serve) to its answers
(status, export), model raters (add-model) and analysis (analyze)."""

from __future__ import annotations

import argparse
import contextlib
import functools
import json
import sys
from typing import Any

from teeter.cli.common import (
    Choices,
    Default,
    Parser,
    Subparsers,
    UsageError,
    command_line,
    given,
    out_file,
    out_folder,
    positive,
)
from teeter.cli.options import add_verify_flag


def add_parser(sub: Subparsers) -> None:
    """Add ``study`` and its subcommands to the parent's subparsers ``sub``."""
    st = sub.add_parser(
        "study",
        help="the human study, from its links to its analysis",
        description="The human study: create, serve, status, export, add-model, analyze (docs/study.md).",
    )
    ss = st.add_subparsers(dest="study_command", required=True, parser_class=Parser)
    sc = ss.add_parser("create", help="sample test scenes per subject into a new study file")
    sc.add_argument("--data", required=True, help="dataset folder (its test split is shown)")
    sc.add_argument("--db", required=True, help="study database to create (never overwritten)")
    cs = functools.partial(Default, "study", "create_study")
    sc.add_argument(
        "--subjects",
        type=positive("--subjects"),
        default=cs("subjects"),
        help="participants (default %(default)s)",
    )
    sc.add_argument(
        "--per-group",
        type=positive("--per-group"),
        default=cs("per_group"),
        help="images per group per subject (default: the paper's 6, or what the smallest group's "
        "test split holds when fewer)",
    )
    sc.add_argument(
        "--seed", type=int, default=cs("seed"), help="seed of the samples and orders (default %(default)s)"
    )
    sc.add_argument(
        "--picture-size",
        type=positive("--picture-size"),
        default=cs("picture_size"),
        help="side of the pictures participants see, px, rendered from the stored geometry "
        "(copied when the dataset has that size; default %(default)s)",
    )
    sc.add_argument(
        "--ask-first-block",
        action="store_true",
        default=cs("ask_first_block"),
        help="after a rating of 1 or 2 also ask 'click the block you think will fall first' on the "
        "picture (off by default; needs a dataset index with first_exceeded)",
    )
    sc.add_argument(
        "--feedback",
        choices=Choices("study.feedback", "FEEDBACK"),
        metavar="WHAT",
        default=cs("feedback"),
        help="what a participant sees after each answer: none, or video (the tower's fall or "
        "stillness, played once the answer is stored; made now from the dataset's trajectories, "
        "needs an even --picture-size) (default %(default)s)",
    )
    add_verify_flag(sc, cs("verify"))
    sc.add_argument("--base-url", default=None, help="the server's public address: print full links")
    sc.add_argument(
        "--json", action="store_true", help='print {"subjects": [{"id", "url_path", "url" with --base-url}]}'
    )
    sc.set_defaults(func=run_create)
    sv = ss.add_parser("serve", help="run the study web app for participants")
    sd = functools.partial(Default, "study", "serve")
    sv.add_argument("--db", required=True, help="study database")
    sv.add_argument("--host", default=sd("host"), help="address to listen on (default %(default)s)")
    sv.add_argument(
        "--port",
        type=int,
        default=sd("port"),
        help="port (default %(default)s; 0 picks a free one)",
    )
    sv.add_argument(
        "--data", default=None, help="dataset folder, for a study made without its own pictures, if moved"
    )
    sv.add_argument("--quiet", action="store_true", help="do not log each request")
    sv.add_argument(
        "--max-body",
        type=positive("--max-body"),
        default=sd("max_body"),
        help="bytes a request body may have; larger gets 413 unread (default %(default)s)",
    )
    sv.add_argument(
        "--idle-timeout",
        type=positive("--idle-timeout"),
        default=sd("idle_timeout"),
        help="seconds a connection may stay silent (default %(default)s)",
    )
    sv.add_argument(
        "--request-timeout",
        type=positive("--request-timeout"),
        default=sd("request_timeout"),
        help="seconds a whole request may take (default %(default)s)",
    )
    sv.set_defaults(func=run_serve)
    sz = ss.add_parser("status", help="each subject's answers so far and last answer")
    sz.add_argument("--db", required=True, help="study database")
    sz.add_argument("--base-url", default=None, help="the server's public address: print each link too")
    sz.add_argument("--json", action="store_true", help='print {"subjects": [{"id", "answered", ...}]}')
    sz.set_defaults(func=run_status)
    sx = ss.add_parser("export", help="write every answer so far to CSV")
    sx.add_argument("--db", required=True, help="study database")
    sx.add_argument("--out", required=True, help="CSV file to write")
    sx.set_defaults(func=run_export)
    sm = ss.add_parser("add-model", help="a model answers every assigned image, as a rater")
    sm.add_argument("--db", required=True, help="study database")
    sm.add_argument("--ratings", required=True, help="baseline JSON from teeter baseline ... --out FILE.json")
    sm.set_defaults(func=run_add_model)
    sa = ss.add_parser("analyze", help="the paper's human-versus-model analysis (MD, HTML)")
    sa.add_argument("--db", required=True, help="study database")
    sa.add_argument("--predictions", default=None, help="run folder or CSV/parquet with scene_id, p_fall")
    sa.add_argument("--out", required=True, help="report folder")
    sa.add_argument(
        "--cannot-tell",
        choices=Choices("study.ratings", "CANNOT_TELL_CHOICES"),
        metavar="HOW",
        default=Default("study", "analyze", "cannot_tell"),
        help="how a rating of 3 (cannot tell) scores: half, half right; wrong, as a wrong answer; "
        "exclude, left out of the accuracies (default %(default)s)",
    )
    sa.add_argument("--data", default=None, help="dataset folder for the galleries, if moved")
    sa.add_argument(
        "--gallery",
        type=positive("--gallery"),
        default=Default("study", "analyze", "gallery"),
        help="images per failure gallery (default %(default)s)",
    )
    sa.set_defaults(func=run_analyze)


def run_create(args: argparse.Namespace) -> int:
    """Create the study file and print each subject's link."""
    from teeter.study import PAPER_PER_GROUP, connect, create_study, pictures_folder, study_meta

    base = _base_url(args.base_url)
    command = command_line(args)
    out_file(args.db, "--db")
    subjects = create_study(
        args.data,
        args.db,
        command=command,
        progress=not args.json,
        **given(
            args, "subjects", "per_group", "seed", "picture_size", "ask_first_block", "verify", "feedback"
        ),
    )
    with contextlib.closing(connect(args.db)) as con:
        meta = study_meta(con)
    if isinstance(args.per_group, Default) and meta["per_group"] < PAPER_PER_GROUP:
        sys.stderr.write(
            f"teeter study create: --per-group {meta['per_group']}: the smallest group's test split has "
            f"{meta['per_group']} scenes (the paper showed {PAPER_PER_GROUP}; a larger dataset allows more)\n"
        )
    if args.json:
        rows = [
            {"id": s.id, "url_path": s.url_path} | ({"url": base + s.url_path} if base else {})
            for s in subjects
        ]
        print(json.dumps({"subjects": rows}))
    else:
        print(
            f"study {args.db}: {len(subjects)} links, {meta['per_group']} images per group, "
            f"{meta['picture_size']} px pictures in {pictures_folder(args.db)}"
            f"{_asks(meta)}; "
            f"serve it with: teeter study serve --db {args.db}"
        )
        for s in subjects:
            print(f"subject {s.id}: {base + s.url_path if base else s.url_path}")
    return 0


def _asks(meta: dict[str, Any]) -> str:
    shows = " (shows each tower's video after its answer)" if meta.get("feedback") == "video" else ""
    if not meta.get("ask_first_block"):
        return shows
    after = " or ".join(map(str, meta["first_block_ratings"]))
    return f" (asks which block falls first after a rating of {after}){shows}"


def _base_url(text: str | None) -> str:
    """``--base-url`` without its trailing slash, checked to be an http(s) address with a host."""
    if text is None:
        return ""
    from urllib.parse import urlsplit

    try:
        parts = urlsplit(text)
    except ValueError:
        parts = None
    if (
        parts is None
        or parts.scheme not in ("http", "https")
        or not parts.netloc
        or parts.query
        or parts.fragment
    ):
        raise UsageError(
            f"--base-url must look like https://study.example.org or http://host:port/path, got {text!r}"
        )
    return text.rstrip("/")


def run_serve(args: argparse.Namespace) -> int:
    """Serve the study until interrupted."""
    from teeter.study import serve

    try:
        serve(
            args.db,
            data=args.data,
            quiet=args.quiet,
            **given(args, "host", "port", "max_body", "idle_timeout", "request_timeout"),
        )
    except KeyboardInterrupt:
        sys.stderr.write("teeter study serve: stopped; every answer given so far is saved\n")
    return 0


def run_status(args: argparse.Namespace) -> int:
    """Print each subject's progress, as text or with --json as JSON."""
    from teeter.study import study_status

    base = _base_url(args.base_url)
    rows = study_status(args.db)
    if args.json:
        out = [
            {
                "id": r.id,
                "answered": r.answered,
                "assigned": r.assigned,
                "first_answer": r.first_answer,
                "last_answer": r.last_answer,
            }
            | ({"url": base + r.url_path} if base else {})
            for r in rows
        ]
        print(json.dumps({"subjects": out}))
        return 0
    answered, assigned = sum(r.answered for r in rows), sum(r.assigned for r in rows)
    done = sum(r.answered == r.assigned for r in rows)
    started = sum(r.answered > 0 for r in rows)
    print(
        f"study {args.db}: {answered} of {assigned} answers; {started} of {len(rows)} subjects started, "
        f"{done} finished"
    )
    for r in rows:
        line = f"subject {r.id}: {r.answered} / {r.assigned}, last answer {r.last_answer or '-'}"
        print(line + (f", {base + r.url_path}" if base else ""))
    return 0


def run_export(args: argparse.Namespace) -> int:
    """Write every answer to the CSV --out."""
    from teeter.study import export_csv

    out_file(args.out, "--out")
    path, n = export_csv(args.db, args.out)
    print(f"{n} answers -> {path}")
    return 0


def run_add_model(args: argparse.Namespace) -> int:
    """Add a baseline's ratings to the study as a model rater."""
    from teeter.study import add_model

    command = command_line(args)
    rater, n = add_model(args.db, args.ratings, command=command)
    print(f"{rater}: {n} ratings added to {args.db} (a model rater, not a subject)")
    return 0


def run_analyze(args: argparse.Namespace) -> int:
    """Write the human-versus-model report and print its two files."""
    from teeter.study import analyze

    command = command_line(args)
    out_folder(args.out)
    report = analyze(
        args.db,
        args.out,
        args.predictions,
        **given(args, "cannot_tell", "gallery"),
        data=args.data,
        command=command,
    )
    print(report)
    print(report.with_suffix(".html"))
    return 0
