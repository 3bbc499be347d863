"""A report on experiments: its opening (what was run on which data, the headline numbers beside a
constant predictor, the paper and the paper-size run, and the reading of them), how to read its
tables, and each experiment's section (tables, notes, figures, fall masks).

Torch-free: ``teeter score`` writes its report with these.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

from teeter.base import report
from teeter.base.report import MISSING, Figure, Heading, Paragraph, Table, percent, percent_range
from teeter.base.report import code_text as code_text
from teeter.experiments.cells import _pct_diff, _test, significance
from teeter.experiments.reference_runs import PAPER_TRAIN_PER_GROUP, ReferenceRun, paper_size_run
from teeter.experiments.setups import SETUPS, headline, tables
from teeter.judge import paper
from teeter.judge.fall_mask_report import mask_blocks
from teeter.judge.scoring import wilson


def describe_data(card: dict[str, Any] | None) -> str:
    """One sentence on a dataset from its card: size, split per group, picture size, sampler,
    balance and camera (each said to be unrecorded where an older card lacks it)."""
    if not card:
        return "no dataset card (dataset.json) was found."
    p, groups = card.get("parameters", {}), card.get("groups", {})
    split = " / ".join(f"{_span([v[k] for v in groups.values()])} {k}" for k in ("train", "test") if groups)
    sampler = p.get("sampler")
    sampler_text = (
        f"the `{sampler}` sampler"
        if sampler
        else "sampler not recorded (the card predates named samplers, so it is the one now called calibrated)"
    )
    balanced = p.get("balanced")
    if balanced is True:
        balance = "balanced 50/50 stable/unstable per group and split, so a constant judge scores 50%"
    elif balanced is False:
        balance = "natural stable rates (no balancing), so a constant judge can score well above 50%"
    else:
        balance = "balance not recorded"
    cam = p.get("camera")
    camera = (
        f"camera pitch {cam['pitch']:g} degrees, yaw {cam['yaw']:g}, field of view {cam['fov']:g}, "
        f"{cam['framing']} framing"
        if isinstance(cam, dict)
        else "camera not recorded (teeter then had one camera: pitch 12 degrees, fit to each tower)"
    )
    counts = card.get("counts", {})
    return (
        f"{counts.get('scenes', '?')} scenes in {len(groups)} groups ({split} per group), "
        f"{p.get('size', '?')} px pictures; {sampler_text}; {balance}; {camera}."
    )


def _span(values: list[int]) -> str:
    return str(values[0]) if min(values) == max(values) else f"{min(values)}-{max(values)}"


def _setting(key: str) -> str:
    return key.replace("_to_", " → ").replace("_", " ")


def headline_rows(results: dict[str, dict[str, Any]], ours: ReferenceRun) -> list[dict[str, Any]]:
    """One row per headline number (each grid's mean, each cross-group setting) with the constant
    predictor, the paper and teeter's paper-size run ``ours`` beside it."""
    rows = []
    for name, res in results.items():
        shown = SETUPS[name]
        for key, agg in headline(shown, res["cells"]).items():
            ref = paper.TABLES[shown.table]
            if key in ("mean", "paper_groups"):
                common = tuple(g for g in ref.cells if g in res["cells"])
                if key == "mean":
                    what, cells = f"{shown.title}, mean over {agg.k} groups", res["cells"]
                    theirs, theirs_note = paper.mean_over(ref), ""
                    if set(common) == set(res["cells"]) and len(common) < len(ref.cells):
                        theirs = paper.mean_over(ref, common)  # the same groups; its own mean beside
                        own = percent(paper.mean_over(ref), scale=1)
                        theirs_note = f" (these {agg.k}; all {len(ref.cells)}: {own})"
                    elif len(ref.cells) != agg.k:
                        theirs_note = f" ({len(ref.cells)} groups)"
                else:
                    what = f"{shown.title}, mean over the {agg.k} groups the paper also reports"
                    cells = {g: res["cells"][g] for g in common}
                    theirs, theirs_note = paper.mean_over(ref, common), ""
                sig = significance(cells)
                tested = (
                    MISSING
                    if sig.significantly_above is None
                    else f"{sig.significantly_above} of {sig.cells} ({sig.significantly_below} below)"
                )
            else:
                what, theirs, theirs_note = f"{shown.title}, {_setting(key)}", ref.cells[key], ""
                t = _test(res["cells"][key])
                tested = t["verdict"] if t["p"] is None else f"{t['verdict']} (p {_p_phrase(t['p'])})"
            rows.append(
                {
                    "what": what,
                    "agg": agg,
                    "vs_constant": tested,
                    "paper": theirs,
                    "paper_note": theirs_note,
                    "paper_size_run": ours.accuracy.get(name, {}).get(key),
                }
            )
    return rows


def headline_table(rows: list[dict[str, Any]]) -> Table:
    header = ["Result", "Ours (%)", "95% CI", "n", "Constant (%)", "Ours - constant"]
    header += ["Against the constant (p < 0.05)", "Paper (%)", "Paper-size run (%)"]
    body = [
        [
            r["what"],
            f"**{percent(r['agg'].mean)}**",
            percent_range(r["agg"].ci95),
            str(r["agg"].n),
            percent(r["agg"].majority),
            _pct_diff(100 * r["agg"].mean, 100 * r["agg"].majority),
            r["vs_constant"],
            percent(r["paper"], scale=1) + r["paper_note"],
            percent(r["paper_size_run"]),
        ]
        for r in rows
    ]
    return Table(header, body, align="lrrrrrrrr")


def headline_lines(rows: list[dict[str, Any]]) -> list[str]:
    """The headline as short lines for a terminal."""
    return [
        f"{r['what']}: {percent(r['agg'].mean)}% (95% CI {percent_range(r['agg'].ci95)}, n {r['agg'].n}); "
        f"constant {percent(r['agg'].majority)}% "
        f"({_pct_diff(100 * r['agg'].mean, 100 * r['agg'].majority)} points), "
        f"paper {percent(r['paper'], scale=1)}{r['paper_note']}, "
        f"paper-size run {percent(r['paper_size_run'])}; significantly above the constant (p < 0.05, "
        f"exact McNemar): {r['vs_constant']}"
        for r in rows
    ]


def _p_phrase(p: float) -> str:
    return "< 0.001" if p < 0.001 else f"= {p:.3f}"


def _typical_half_width(results: dict[str, dict[str, Any]]) -> tuple[int, float] | None:
    ns = [
        c["n"]
        for name, res in results.items()
        if SETUPS[name].layout.per_group
        for c in res["cells"].values()
    ]
    if not ns:
        return None
    n = sorted(ns)[len(ns) // 2]
    lo, hi = wilson(round(0.75 * n), n)
    return n, 100 * (hi - lo) / 2


def overview(
    results: dict[str, dict[str, Any]],
    *,
    what: str,
    card: dict[str, Any] | None,
    train_per_group: int | None = None,
    made: str = "",
    setup: dict[str, Any] | None = None,
    base: Path | None = None,
) -> tuple[list[report.Block], list[str]]:
    """The opening of a report (blocks) and the same in a few terminal lines: what was run on
    which data, the headline numbers with their CIs beside a constant predictor, the paper and
    the paper-size run, and the reading of them that the numbers support
    (:func:`teeter.experiments.explain.reading`; ``setup``: this run's settings, see
    :func:`teeter.experiments.explain.setup_of`). Links are relative to ``base``, the report's folder."""
    from teeter.experiments import explain

    ours = paper_size_run(card)
    rows = headline_rows(results, ours)
    data = describe_data(card)
    blocks: list[report.Block] = [Paragraph(f"**What was run.** {what} Data: {data} {made}".strip())]
    lines = [f"What: {what}", f"Data: {data}"] + ([made] if made else [])
    if rows:
        blocks.append(headline_table(rows))
        lines += headline_lines(rows)
    source = source_link(ours.source, base)
    compare = (
        "Constant = a judge that always gives each test group's majority answer (the mean over the "
        "groups); ours - constant in points. Against the constant: the cells where ours is "
        "significantly above (p < 0.05, exact McNemar against the constant predictor on the same "
        "scenes), and how many are significantly below; for a cross-group setting, its one cell's "
        "verdict. CI: Wilson 95% interval of the accuracy over all those test scenes. The paper "
        "fine-tuned an ImageNet VGG on 500 training pictures per group at 800 px, with its own tower "
        "sampler and Panda3D's Bullet; the paper-size run is "
        f"{ours.description}; its results are {source}. A difference "
        "from either compares whole set-ups, not only models."
    )
    blocks.append(Paragraph(compare))
    if setup is None and train_per_group is not None:
        setup = {"train_per_group": train_per_group}
    found = explain.reading(rows, results, card, ours, f"{ours.name}, {source}", setup)
    if found:
        width = _typical_half_width(results)
        sentences = found.sentences
        if width and train_per_group is not None and train_per_group < PAPER_TRAIN_PER_GROUP:
            sentences += (
                f"Each group's cell has about {width[0]} test scenes, so its 95% CI is about "
                f"±{width[1]:.0f} points.",
            )
        text = f"**{found.title}.** " + " ".join(sentences)
        blocks.append(Paragraph(text))
        lines.append(f"{found.title}: " + " ".join(sentences))
    return blocks, lines


def source_link(path: str, base: Path | None) -> str:
    """A repository file as a Markdown link relative to ``base`` where teeter runs from a
    checkout that has it, else its path in the teeter repository, in words."""
    import os

    here = Path(__file__).resolve().parents[3] / path
    if base is None or not here.is_file():
        return f"`{path}` in the teeter repository"
    return f"[{path}]({Path(os.path.relpath(here, Path(base).resolve())).as_posix()})"


def made_text(runs: Sequence[dict[str, Any]]) -> str:
    """'Made in 300 s (...) on DATE; resumed in 8 s.' from the records of every call that made it."""
    if not runs:
        return ""
    first = runs[0]
    text = (
        f"Made in {first['seconds']:.0f} s (data {first['data_seconds']:.0f} s, experiments "
        f"{first['experiment_seconds']:.0f} s), started {first['started']}"
    )
    if len(runs) > 1:
        text += "; resumed in " + ", ".join(f"{r['seconds']:.0f} s" for r in runs[1:])
    return text + ". " + code_text(first.get("versions"))


def experiment_sections(results: dict[str, dict[str, Any]], base: Path) -> list[report.Block]:
    """Each experiment's tables beside the paper's, its means and figures, in the paper's order."""
    blocks: list[report.Block] = []
    for name, shown in SETUPS.items():
        if name not in results:
            continue
        res = results[name]
        made, _ = tables(shown, res)
        blocks.append(Heading(shown.title, 2))
        for t in made:
            blocks += [t, Paragraph(t.caption)]
        blocks += shown.layout.notes(shown, res)
        blocks += [Figure(fig, _caption(fig, res), base / fig) for fig in res.get("figures", [])]
        for run, scores in res.get("masks", {}).items():
            gallery = base / scores["gallery"] if scores.get("gallery") else None
            blocks += mask_blocks(scores, gallery, base, f"Which blocks fall: {shown.title}, run {run}")
    return blocks


def _caption(fig: str, result: dict[str, Any]) -> str:
    """The caption of one of an experiment's figures (its path, for all but the psychometric one)."""
    from teeter.judge import psychometric

    if Path(fig).name == "by_parameter.png":
        return (
            "Mean accuracy over the groups that share each value of one scene parameter (number "
            "of blocks; stacking depth, 2D or 3D; block sizes, Uni or NonUni): ours (circles), the "
            "paper's (squares, over the groups it reports) and the constant predictor's (dotted). "
            "Where ours follows the dotted line, the model answers with the groups' base rates."
        )
    if Path(fig).name != "psychometric.png" or not result.get("psychometric"):
        return fig
    tables = {label: psychometric.from_records(rows) for label, rows in result["psychometric"].items()}
    return psychometric.caption("CNN", tables)


READING = (
    "Accuracies are in %; the positive class is *falls* (a tower is judged to fall when p_fall >= 0.5). "
    "A group such as 10B-3D-NonUni holds towers of 10 blocks stacked in 3D (several layers deep; "
    "2D: a single layer, a wall facing the camera) with blocks of varied sizes (NonUni; Uni: all one "
    "size), the paper's 16 groups. "
    "Grid cells read 'ours / paper (ours - paper)'; the per-group tables put each test cell's stable "
    "rate and constant predictor beside ours, so a number can be read against a trivial judge."
)


def write_report(
    out: str | Path, title: str, opening: list[report.Block], results: dict[str, dict[str, Any]]
) -> list[Path]:
    """OUT/report.md and OUT/report.html: a heading, ``opening`` (see :func:`overview`), how to
    read the tables, then every experiment's section."""
    out = Path(out)
    terms = f" Every term here is in {source_link('docs/glossary.md', out)}."
    blocks = [Heading(title), *opening, Paragraph(READING + terms), *experiment_sections(results, out)]
    return report.write(blocks, out / "report.md", out / "report.html", title=title)
