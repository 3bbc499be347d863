"""The study report's text: the blocks (headings, paragraphs, tables, figures) that
:func:`teeter.base.report.write` turns into report.md and report.html, read from summary.json's numbers."""

from __future__ import annotations

from typing import Any

import pandas as pd

from teeter.base.report import (
    MISSING,
    Block,
    Figure,
    Heading,
    Paragraph,
    Table,
    code_text,
    percent,
    percent_range,
)
from teeter.judge import paper, psychometric
from teeter.study.agreement import GALLERY_KINDS, PARAMETERS
from teeter.study.ratings import CONFIDENCE_BINS, RATINGS


def _ab(h: float | None, m: float | None) -> str:
    """'human/model' percentages, the larger in bold, as the paper prints its human-test table."""
    a, b = percent(h, scale=1), percent(m, scale=1)
    if h is not None and m is not None:
        if round(h, 1) > round(m, 1):
            a = f"**{a}**"
        elif round(m, 1) > round(h, 1):
            b = f"**{b}**"
    return f"{a}/{b}"


def _table(rows: list[list[str]]) -> Table:
    return Table(rows[0], rows[1:])


def _report_blocks(
    summary: dict[str, Any], figures: dict[str, str], galleries: dict[str, pd.DataFrame], gallery: int
) -> list[Block]:
    s = summary
    model = s["predictions"] is not None
    choice = {
        "half": "counts half right (the expected score of a coin flip)",
        "wrong": "counts as wrong",
        "exclude": "is left out of the accuracies",
    }[s["cannot_tell"]]
    b: list[Block] = [Heading("Human subject study: humans versus the image-based model")]
    b.append(
        Paragraph(
            f"{s['answers']} of {s['assigned']} assigned ratings from {s['subjects_started']} of "
            f"{s['subjects']} subjects (study seed {s['study']['seed']}, "
            f"{s['study']['per_group']} images per group per subject). "
            "Ratings 1-2 are binarized to *unstable*, 4-5 to *stable*; "
            f'"3 Cannot tell" {choice} (`--cannot-tell {s["cannot_tell"]}`).',
        )
    )
    if model:
        extra = (
            f" {s['answers_without_prediction']} ratings have no model prediction and count for humans only."
            if s["answers_without_prediction"]
            else ""
        )
        b.append(
            Paragraph(
                f"Model predictions: `{s['predictions']}`; the model says *stable* when p_fall < 0.5 and is "
                f"scored on exactly the rated images, once per rating.{extra}",
            )
        )
    else:
        b.append(Paragraph("No model predictions given (`--predictions RUN`): human results only."))
    b.append(
        Paragraph(
            f"Overall: humans {percent(s['overall']['human'], scale=1)}%"
            + (f", model {percent(s['overall']['model'], scale=1)}%" if model else "")
            + (
                f"; median response time {s['response_ms_median'] / 1000:.1f} s."
                if s["response_ms_median"] is not None
                else "."
            ),
        )
    )
    pg = {r["group"]: r for r in s["per_group"]}
    b.append(Heading("Results from the human subject test (human a / model b, %)", 2))
    b.append(paper.grid(lambda g: _ab(pg[g]["human"], pg[g]["model"]) if g in pg else None))
    b.append(Paragraph("Ratings counted per group:"))
    b.append(paper.grid(lambda g: str(pg[g]["answers"]) if g in pg else None))
    b.append(Heading('The paper\'s Table "Results from human subject test" (a/b, %)', 3))
    b.append(paper.grid(lambda g: _ab(paper.HUMAN.get(g), paper.HUMAN_MODEL.get(g))))
    b.append(Heading("Accuracy against each scene parameter alone", 2))
    rows = [["Parameter", "Value", "Human (%)", "Model (%)", "Ratings"]]
    for col, title in PARAMETERS:
        for r in s["per_parameter"][col]:
            v = f"{r['value']}B" if col == "n_blocks" else str(r["value"])
            rows.append(
                [title, v, percent(r["human"], scale=1), percent(r["model"], scale=1), str(r["answers"])]
            )
    b.append(_table(rows))
    b.append(Figure(figures["parameters"], "Average accuracy for each scene parameter"))
    b.append(Heading("Human ratings and model confidence", 2))
    names = [f"{n} {name}" for n, name, _ in RATINGS]
    rows = [["Bin", "Human ratings", "Model P(stable) bin", "Model"]]
    bounds = CONFIDENCE_BINS
    hm = s["histogram"]["model"]
    for k in range(5):
        rows.append([names[k], str(s["histogram"]["human"][k]), bounds[k], str(hm[k]) if hm else MISSING])
    b.append(_table(rows))
    b.append(Figure(figures["histograms"], "Human rating distribution (left) and model confidence (right)"))
    if "psychometric" in figures:
        tables = {k: psychometric.from_records(v) for k, v in s["psychometric"].items()}
        b.append(Heading("Psychometric curve", 2))
        b.append(
            Paragraph(
                "Each answer's rating as a fall probability (1 -> 1, 2 -> 0.75, 3 -> 0.5, 4 -> 0.25, "
                "5 -> 0), binned by the tower's signed analytic margin: a judge that sees statics "
                "answers *falls* below 0 mm and *stands* above."
            )
        )
        b.append(Figure(figures["psychometric"], psychometric.caption("people", tables)))
    elif isinstance(s.get("psychometric"), str):
        b.append(Paragraph(s["psychometric"].capitalize() + "."))
    if model:
        b.append(Heading("Correlation between human and model predictions", 2))
        b.append(
            Paragraph(
                "Pearson r between each rating (1-5) and the model's P(stable) = 1 - p_fall for that image "
                "(scipy.stats.pearsonr; – where fewer than 3 ratings or no spread).",
            )
        )
        paper_corr = {"n_blocks": paper.CORR_BLOCKS, "depth": paper.CORR_DEPTH, "sizes": paper.CORR_SIZE}
        for col, title in PARAMETERS:
            rows = [[title, "Pearson r", "p-value", "Ratings", "Paper r"]]
            for r in s["correlation"][col]:
                v = f"{r['value']}B" if col == "n_blocks" else str(r["value"])
                row = [
                    v,
                    MISSING if r["r"] is None else f"{r['r']:.3f}",
                    MISSING if r["p"] is None else f"{r['p']:.2g}",
                    str(r["answers"]),
                ]
                pv = paper_corr[col].get(v)
                rows.append([*row, MISSING if pv is None else f"{pv:.3f}"])
            b.append(_table(rows))
            if f"scatter_{col}" in figures:
                b.append(
                    Figure(figures[f"scatter_{col}"], f"Human rating vs model P(stable) by {title.lower()}")
                )
        b.append(Heading("Failure cases", 2))
        b.append(
            Paragraph(
                "Per image, humans' verdict is the side of 3 that the mean rating falls on (exactly 3: no "
                f"verdict). Tallest towers first; at most {gallery} shown per gallery.",
            )
        )
        for kind, title in GALLERY_KINDS.items():
            frame = galleries[kind]
            b.append(Heading(f"{title} ({len(frame)})", 3))
            if f"gallery_{kind}" in figures:
                b.append(Figure(figures[f"gallery_{kind}"], title))
            if len(frame):
                b.append(Paragraph(", ".join(f"`{x}`" for x in frame["scene_id"])))
            else:
                b.append(Paragraph("None."))
    raters = s.get("model_raters") or {}
    if raters:
        names = list(raters)
        b.append(Heading("Model raters (models that answered the study; not subjects)", 2))
        b.append(
            Paragraph(
                "Each model rater answered every assigned image once on the same 1-5 scale (p_fall by "
                "the cut points of `teeter.study.ratings.RATING_CUTS`); it is scored once per image on the "
                "images people rated, with the same binarization. These numbers are kept out of every "
                "human number.",
            )
        )
        rows = [["Group", "Human (%)", "Ratings"] + [f"{n} (%)" for n in names] + ["Images"]]
        for i, r in enumerate(s["per_group"]):
            rows.append(
                [r["group"], percent(r["human"], scale=1), str(r["answers"])]
                + [percent(raters[n]["per_group"][i]["accuracy"], scale=1) for n in names]
                + [str(raters[names[0]]["per_group"][i]["images"])]
            )
        rows.append(
            ["Overall", percent(s["overall"]["human"], scale=1), str(s["answers_counted"])]
            + [percent(raters[n]["overall"], scale=1) for n in names]
            + [str(raters[names[0]]["images"])]
        )
        b.append(_table(rows))
        rows = [["Rating", "Human ratings"] + names]
        for k, (n, name, _) in enumerate(RATINGS):
            rows.append(
                [f"{n} {name}", str(s["histogram"]["human"][k])]
                + [str(raters[m]["histogram"][k]) for m in names]
            )
        b.append(_table(rows))
    if s.get("first_block"):
        b += _first_block_blocks(s["first_block"])
    b.append(Paragraph(f"Made by `{s['command']}`. {code_text(s.get('versions'))} Numbers in summary.json."))
    return b


def _first_block_blocks(fb: dict[str, Any]) -> list[Block]:
    after = " or ".join(map(str, fb["asked_after"]))

    def cell(m: dict[str, Any]) -> list[str]:
        return [percent(m["accuracy"]), percent_range(m["ci95"]) if m["n"] else MISSING]

    rows = [["Group", "Answers scored", "Humans (%)", "95% CI", "Top block (%)", "95% CI", "Chance (%)"]]
    for r in [*fb["per_group"], {"group": "Overall", **fb["overall"]}]:
        rows.append(
            [r["group"], str(r["answers"]), *cell(r["human"]), *cell(r["top_block"]), percent(r["chance"])]
        )
    return [
        Heading("Which block falls first (the first-block question)", 2),
        Paragraph(
            f"After a rating of {after} people were asked to click the block they think will fall first. "
            f"{fb['asked']} answers were asked; {fb['asked_on_standing']} of them were on towers that stand "
            f"(no first block to score), {fb['skipped']} skipped the click, and {fb['scored']} clicks on "
            f"towers that fall are scored ({fb['background']} on the background, which count as wrong). "
            "A click is right when its block is one of those that first moved more than tau in Bullet "
            "(blocks that crossed at the same checked time all count). *Top block*: the baseline that "
            "says the highest block falls first, on the same answers; *chance*: a block picked at random. "
            "95% Wilson intervals."
        ),
        _table(rows),
    ]
