"""The numbers the README and docs quote, checked against the results files they cite.

Generic on purpose: the tests read README.md, docs/*.md and the cited docs/results/*.json, so a
rerun that updates a number and its file passes, and a number that no cited file supports fails.
"""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any

import pytest

from teeter.experiments.results import PAPER_SIZE_RUNS, SHOWN, headline_rows, paper_size_run, significance

ROOT = Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
CITED = re.compile(r"(?:docs/)?results/([\w.+-]+\.json)")
PERCENT = re.compile(r"(?<![\w.])(\d+(?:\.\d+)?)(?:-(\d+(?:\.\d+)?))?%")


def section(text: str, heading: str) -> str:
    """The text under a level-2 heading, up to the next one."""
    start = text.index(f"\n## {heading}\n") + len(heading) + 5
    end = text.find("\n## ", start)
    return text[start : end if end >= 0 else None]


def blocks(text: str) -> list[str]:
    """Paragraphs (blank-line separated), each table row a block of its own."""
    out = []
    for para in re.split(r"\n\s*\n", text):
        rows = [line for line in para.splitlines() if line.startswith("|")]
        out += rows if rows and len(rows) == len(para.splitlines()) else [para]
    return out


def cited(block: str) -> list[Path]:
    return [ROOT / "docs" / "results" / name for name in dict.fromkeys(CITED.findall(block))]


def _numbers(node: Any, totals: tuple[float, ...] = ()) -> set[float]:
    """Every number in a JSON value, and every count over a total in the same object or one
    enclosing it (so "442 of 16000 towers", stored as counts, is 2.8%)."""
    if isinstance(node, bool) or node is None:
        return set()
    if isinstance(node, (int, float)):
        return {float(node)} | {node / t for t in totals if t and 0 <= node <= t}
    if isinstance(node, dict):
        here = tuple(
            float(v) for v in node.values() if isinstance(v, int) and not isinstance(v, bool) and v > 0
        )
        return set().union(*(_numbers(v, totals + here) for v in node.values()), set())
    if isinstance(node, list):
        return set().union(*(_numbers(v, totals) for v in node), set())
    return set()


def supported(path: Path) -> set[float]:
    """What a results file supports: its numbers and counts over totals (:func:`_numbers`), and
    for a file of experiment cells the headline numbers the reports compute from it
    (:func:`teeter.experiments.results.headline_rows`: each grid's mean and its constant predictor's, the
    paper's number beside it)."""
    data = json.loads(path.read_text())
    values = _numbers(data)
    experiments = {k: {"cells": v} for k, v in data.items() if k in SHOWN and SHOWN[k].table}
    if experiments:
        for row in headline_rows(experiments, paper_size_run(None)):
            values |= {row["agg"].mean, row["paper"] / 100}
            if row["agg"].majority is not None:
                values.add(row["agg"].majority)
    return values


def matches(written: str, values: set[float]) -> bool:
    """``written`` (a percentage as the text gives it) is one of ``values``, as a fraction or
    as a percentage, rounded to the decimals written."""
    decimals = len(written.split(".")[1]) if "." in written else 0
    target = float(written)
    return any(round(s * v, decimals) == target for v in values for s in (100.0, 1.0))


README = (ROOT / "README.md").read_text()
WHERE = blocks(section(README, "Where it stands"))
WITH_PERCENT = [b for b in WHERE if PERCENT.search(b)]


def test_where_it_stands_has_percentages_to_check() -> None:
    assert len(WITH_PERCENT) >= 4


@pytest.mark.parametrize("block", WITH_PERCENT, ids=[b[:40] for b in WITH_PERCENT])
def test_every_percentage_in_where_it_stands_is_in_a_results_file_it_cites(block: str) -> None:
    files = cited(block)
    assert files, f"no docs/results/*.json cited beside its percentages: {block[:120]!r}"
    for f in files:
        assert f.is_file(), f"cites {f.relative_to(ROOT)}, which does not exist"
    values = set().union(*(supported(f) for f in files))
    for m in PERCENT.finditer(block):
        for written in filter(None, m.groups()):
            assert matches(written, values), (
                f"{written}% in {block[max(0, m.start() - 60) : m.end() + 10]!r} is in none of "
                f"{[str(f.relative_to(ROOT)) for f in files]}"
            )


# --- "significantly above the constant predictor in K of 16": the counts the code computes ---

SIGNIFICANT = re.compile(
    r"significantly above \(p < 0\.05, exact McNemar against the constant predictor\)[^.;]*? in (?:only )?"
    r"(\d+) of (\d+)(?:[^.;]*?significantly below in (\d+))?"
)
EXPERIMENT = re.compile(r"generali[sz]ation|intra-group|cross-group", re.IGNORECASE)
NAMES = {
    "generalization": "general",
    "generalisation": "general",
    "intra-group": "intra",
    "cross-group": "cross",
}


def claims() -> list[tuple[str, str, int, int, int | None, Path]]:
    """Every "significantly above (...) in K of N[, significantly below in L]" in the README and
    docs, with the experiment named last before it and the results file cited last before it
    (in a README table row: the row's cited file and the experiment its header names)."""
    out = []
    for md in [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]:
        text = md.read_text()
        for para in re.split(r"\n\s*\n", text):
            lines = para.splitlines()
            if lines and all(line.startswith("|") for line in lines):  # a table: its header names the claim
                header = [h.strip() for h in lines[0].strip("|").split("|")]
                col = next((i for i, h in enumerate(header) if h.startswith("significantly above")), None)
                if col is None:
                    continue
                exp = NAMES[EXPERIMENT.search(lines[0]).group(0).lower()]
                for row in lines[2:]:
                    value = [c.strip() for c in row.strip("|").split("|")][col]
                    m = re.match(r"(\d+) of (\d+)(?: \((\d+) significantly below\))?", value)
                    if m:
                        (f,) = cited(row)
                        out.append((md.name, exp, int(m[1]), int(m[2]), int(m[3]) if m[3] else None, f))
                continue
            for m in SIGNIFICANT.finditer(para):
                before = para[: m.start()]
                exps = EXPERIMENT.findall(before)
                files = [(f.start(), f.group(1)) for f in CITED.finditer(before)]
                assert exps and files, (
                    f"{md.name}: a count with no experiment or file before it: {m.group(0)!r}"
                )
                f = ROOT / "docs" / "results" / files[-1][1]
                low = int(m[3]) if m[3] else None
                out.append((md.name, NAMES[exps[-1].lower()], int(m[1]), int(m[2]), low, f))
    return out


CLAIMS = claims()


def test_the_readme_and_results_page_say_how_many_cells_are_significantly_above() -> None:
    assert {name for name, *_ in CLAIMS} >= {"README.md", "results.md"}


@pytest.mark.parametrize(
    "claim", CLAIMS, ids=[f"{c[0]}-{c[1]}-{c[5].stem}-{i}" for i, c in enumerate(CLAIMS)]
)
def test_significantly_above_counts_are_what_the_code_computes_from_the_cited_file(claim: tuple) -> None:
    _, exp, k, n, low, path = claim
    sig = significance(json.loads(path.read_text())[exp])
    assert (k, n) == (sig.significantly_above, sig.cells), f"{exp} in {path.name}: {sig.text()}"
    if low is not None:
        assert low == sig.significantly_below


# --- every results file, page and anchor the README and docs point to exists ---

NAMED = re.compile(r"(?:docs/)?results/([\w.+-]+\.(?:json|png))")
LINK = re.compile(r"\]\(([^)\s]+)\)")


def anchors(page: Path) -> set[str]:
    """The anchors GitHub gives a page's headings: lower case, punctuation dropped, spaces to
    hyphens (code blocks skipped)."""
    out, fenced = set(), False
    for line in page.read_text().splitlines():
        fenced ^= line.startswith("```")
        if not fenced and re.match(r"#{1,6} ", line):
            out.add(re.sub(r"[^\w\- ]", "", line.lstrip("#").strip().lower()).replace(" ", "-"))
    return out


def test_every_results_file_the_readme_and_docs_name_exists() -> None:
    named = [(page, m.group(0), m.group(1)) for page in PAGES for m in NAMED.finditer(page.read_text())]
    assert len(named) > 20
    missing = [
        f"{page.name}: {text}"
        for page, text, name in named
        if not (ROOT / "docs" / "results" / name).is_file()
    ]
    assert not missing, f"named but not in docs/results/: {missing}"


def test_every_relative_link_in_the_readme_and_docs_reaches_a_file_and_its_anchor() -> None:
    checked, broken = 0, []
    for page in PAGES:
        for target in LINK.findall(page.read_text()):
            if re.match(r"[a-z]+:", target):
                continue
            path, _, anchor = target.partition("#")
            dest = (page.parent / path) if path else page
            checked += 1
            if not dest.exists():
                broken.append(f"{page.name}: {target} (no such file)")
            elif anchor and dest.suffix == ".md" and anchor not in anchors(dest):
                broken.append(f"{page.name}: {target} (no heading with that anchor)")
    assert checked > 50
    assert not broken, broken


# --- a number the docs call "the headline" is in the results file they cite beside it ---

SENTENCE_END = re.compile(r"(?<=[.!?])\s+(?=[A-Z*`(\[])")
CONFIDENCE = re.compile(r"\s*(?:Wilson\s+)?(?:CIs?|confidence)\b")


def sentences(text: str) -> list[tuple[str, str]]:
    """(sentence, its paragraph or table row) for every sentence of ``text``."""
    return [(s, block) for block in blocks(text) for s in SENTENCE_END.split(block)]


def headline_claims() -> list[tuple[str, str, str, list[Path]]]:
    """Every percentage a sentence of the README or docs calls the headline (a confidence level
    such as "95% CI" is not one), with the results files cited in that sentence, else in its
    paragraph."""
    out = []
    for page in PAGES:
        for sentence, block in sentences(page.read_text()):
            if not re.search(r"\bheadline\b", sentence, re.IGNORECASE):
                continue
            for m in PERCENT.finditer(sentence):
                if CONFIDENCE.match(sentence, m.end()):
                    continue
                for written in filter(None, m.groups()):
                    out.append((page.name, written, sentence, cited(sentence) or cited(block)))
    return out


HEADLINES = headline_claims()


def test_the_docs_say_what_the_headline_is() -> None:
    assert HEADLINES


@pytest.mark.parametrize("claim", HEADLINES, ids=[f"{c[0]}-{c[1]}-{i}" for i, c in enumerate(HEADLINES)])
def test_every_headline_number_is_in_the_results_file_cited_beside_it(claim: tuple) -> None:
    page, written, sentence, files = claim
    assert files, f"{page}: {written}% is called the headline with no results file beside it: {sentence!r}"
    assert matches(written, set().union(*(supported(f) for f in files))), (
        f"{page}: the headline {written}% is in none of {[f.name for f in files]}: {sentence!r}"
    )


# --- what the docs say reports quote beside their own numbers is what the code quotes ---


def test_the_paper_size_run_the_docs_say_reports_quote_is_one_the_code_quotes() -> None:
    """A sentence that says what a report quotes as the paper-size run cites only the files of
    :data:`teeter.experiments.results.PAPER_SIZE_RUNS`."""
    sources = {ROOT / run.source for run in PAPER_SIZE_RUNS.values()}
    said = [
        (page.name, sentence)
        for page in PAGES
        for sentence, _ in sentences(page.read_text())
        if re.search(r"paper-size run", sentence) and re.search(r"\breports?\b", sentence) and cited(sentence)
    ]
    assert said
    for page, sentence in said:
        stray = [f.name for f in cited(sentence) if f not in sources]
        assert not stray, (
            f"{page}: reports quote {sorted(s.name for s in sources)}, not {stray}: {sentence!r}"
        )


def test_every_framing_list_the_docs_show_is_the_one_the_camera_takes() -> None:
    from teeter.scene.camera import FRAMINGS

    shown = [
        (page.name, m.group(0))
        for page in PAGES
        for m in re.finditer(r"--framing ([a-z]+(?:\\?\|[a-z]+)+)", page.read_text())
    ]
    assert shown
    for page, text in shown:
        assert tuple(text.split(" ", 1)[1].replace("\\", "").split("|")) == FRAMINGS, f"{page}: {text}"


def test_every_teeter_name_the_readme_and_docs_use_can_be_imported() -> None:
    """`teeter.x.y` in README.md or docs/*.md names a module or an attribute that exists, so a
    refactor that moves a name cannot leave the docs pointing at nothing; and none is an old flat
    path (those are named once, in docs/architecture.md, as what they were)."""
    import importlib
    import warnings

    from teeter.base.moved import MOVED

    used = {
        (page.name, name)
        for page in [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
        for code in re.findall(r"`([^`]+)`", page.read_text())
        for name in re.findall(r"\bteeter(?:\.[A-Za-z_]\w*)+", code)
    }
    assert len(used) > 50
    missing = []
    for page, name in sorted(used):
        parts = name.split(".")
        for i in range(len(parts), 0, -1):
            try:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore", DeprecationWarning)
                    found: Any = importlib.import_module(".".join(parts[:i]))
            except ImportError:
                continue
            for attr in parts[i:]:
                found = getattr(found, attr, None)
            break
        if found is None:
            missing.append(f"{page}: {name}")
        if parts[1] in MOVED and page != "architecture.md":
            missing.append(f"{page}: {name} is an old path (now teeter.{MOVED[parts[1]]})")
    assert missing == []
