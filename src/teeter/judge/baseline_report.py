"""The model-based baselines in a report: their tables beside the paper's, results.json with
its report, the psychometric curve and the margin plot (what ``teeter baseline`` writes)."""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from teeter.base import report
from teeter.base.files import atomic_path
from teeter.base.json_files import write_json
from teeter.judge import paper
from teeter.physics.statics import AGREEMENT_TOL, BaselineError


def grid_table(scores: Mapping[str, Any]) -> report.Table:
    """Accuracy (%) per group in the paper's layout (teeter.judge.paper.grid), as the learning experiments
    print it; rows without any group left out."""

    def cell(g: str) -> str | None:
        m = scores["groups"].get(g)
        return report.percent(m["accuracy"]) if m else None

    return paper.grid(cell, skip_empty=True)


def comparison_table(results: Mapping[str, Mapping[str, Any]]) -> report.Table:
    """One row per group, one accuracy (%) column per judge, the pooled row last: ``results`` maps a
    column title to scores (``evaluate(...)``, ``teeter.judge.scoring.load_scores(run folder)``) on the
    same scenes. ``str()`` of the table is its Markdown."""
    names = list(results)
    groups: list[str] = []
    for r in results.values():
        groups += [g for g in r["groups"] if g not in groups]
    first = results[names[0]]
    rows = []
    for g in groups:
        n = next(r["groups"][g]["n"] for r in results.values() if g in r["groups"])
        cells = [
            report.percent(r["groups"][g]["accuracy"]) if g in r["groups"] else report.MISSING
            for r in results.values()
        ]
        rows.append([g, str(n), *cells])
    rows.append(
        [
            "all",
            str(first["pooled"]["n"]),
            *(report.percent(r["pooled"]["accuracy"]) for r in results.values()),
        ]
    )
    return report.Table(["group", "n", *names], rows, align="lr" + "r" * len(names))


def group_table(scores: Mapping[str, Any]) -> report.Table:
    """One row per group: n, accuracy with its 95% CI, balanced accuracy and ROC-AUC (%), pooled last."""
    rows = []
    for g, m in [*scores["groups"].items(), ("all", scores["pooled"])]:
        auc = report.MISSING if m["roc_auc"] is None else f"{m['roc_auc']:.3f}"
        rows.append(
            [
                g,
                str(m["n"]),
                report.percent(m["accuracy"]),
                report.percent_range(m["ci95"]),
                report.percent(m["balanced_accuracy"]),
                auc,
            ]
        )
    header = ["group", "n", "accuracy (%)", "95% CI", "balanced (%)", "ROC-AUC"]
    return report.Table(header, rows, align="lrrrrr")


def write_results(out: str | Path, result: dict[str, Any]) -> tuple[Path, Path]:
    """Write ``result`` to ``out`` (JSON) and its tables beside it (``.md``), each atomically."""
    out = Path(out)
    md = out.with_suffix(".md")
    try:
        write_json(out, result, indent=1)
        figure = None
        if result.get("psychometric"):
            figure = out.with_name(f"{out.stem}-psychometric.png")
            _plot_psychometric(result, figure)
        report.write(_report(result, figure), md)
    except OSError as e:
        raise BaselineError(f"cannot write {out}: {e.strerror}") from None
    return out, md


def _plot_psychometric(result: dict[str, Any], path: Path) -> None:
    """The baseline's psychometric curve (its p_fall by analytic margin) as a PNG at ``path``."""
    from teeter.judge import psychometric

    table = psychometric.from_records(result["psychometric"])
    title = f"{result['model']} on {Path(result['data']).name} ({result['parameters']['split']} split)"
    psychometric.plot({result["model"]: table}, path, title)


def _report(result: dict[str, Any], psychometric_png: Path | None = None) -> list[report.Block]:
    p = result["parameters"]
    blocks: list[report.Block] = [
        report.Heading(f"{result['model']} on {result['data']} ({p['split']} split)")
    ]
    if result.get("command"):
        blocks.append(report.Paragraph(f"Made by: `{result['command']}`"))
    if p["method"] == "ipe":
        how = "fitted on the train half by maximum likelihood" if p["fitted"] else "given"
        blocks.append(
            report.Paragraph(
                f"sigma = {p['sigma']:g} m ({how}), K = {p['samples']} samples, seed {p['seed']}."
            )
        )
        if result.get("fit"):
            rows = [
                [f"{c['sigma']:g}", f"{c['log_likelihood']:.2f}", report.percent(c["train_accuracy"])]
                for c in result["fit"]["grid"]
            ]
            header = ["sigma (m)", "train log-likelihood", "train accuracy (%)"]
            blocks.append(report.Table(header, rows, align="rrr"))
    blocks += [
        report.Paragraph("Accuracy (%) in the paper's layout:"),
        grid_table(result),
        group_table(result),
    ]
    if psychometric_png is not None:
        from teeter.judge import psychometric

        table = {result["model"]: psychometric.from_records(result["psychometric"])}
        caption = psychometric.caption(result["model"], table)
        blocks.append(report.Figure(psychometric_png.name, caption, psychometric_png))
    return blocks


def plot_margins(
    predictions: Iterable[Mapping[str, Any]], out: str | Path, tol: float = AGREEMENT_TOL
) -> Path:
    """Strip plot of the analytic margin of each tower (x, symmetric log scale) by its Bullet label,
    with the band |margin| <= tol where the two may disagree; wrong verdicts drawn as crosses."""
    from matplotlib.figure import Figure

    rows = [p for p in predictions if p.get("margin") is not None]
    fig = Figure(figsize=(7, 2.6))
    ax = fig.subplots()
    rng = np.random.default_rng(0)
    for y, stable in ((1, True), (0, False)):
        pts = [p for p in rows if p["stable"] == stable]
        for correct, marker in ((True, "o"), (False, "x")):
            sel = [p["margin"] for p in pts if p["correct"] == correct]
            jitter = y + rng.uniform(-0.15, 0.15, len(sel))
            ax.scatter(
                sel,
                jitter,
                s=14 if correct else 40,
                marker=marker,
                alpha=0.7 if correct else 1.0,
                color="tab:green" if stable else "tab:red",
                label=None,
            )
    ax.axvspan(-tol, tol, color="0.85", zorder=0)
    ax.axvline(0, color="0.4", lw=0.8)
    ax.set_xscale("symlog", linthresh=0.001)
    ax.set_yticks([0, 1], ["falls in Bullet", "stands in Bullet"])
    ax.set_xlabel(f"analytic stability margin (m); grey: |margin| <= {tol:g} m; x: verdict wrong")
    fig.tight_layout()
    out = Path(out)
    with atomic_path(out) as tmp:
        fig.savefig(tmp, dpi=120, format="png")
    return out
