"""The tables beside the paper's: a grid experiment's 4 x 4 table and per-group table, the
cross-group table and the pilot's table of architectures, each with every cell's stable rate,
constant predictor and McNemar test beside it, and the same numbers as a long frame (table.csv).

They take cells and the paper's table, not a set-up: :mod:`teeter.experiments.setups` says which layout an
experiment gets. Torch-free.
"""

from __future__ import annotations

from typing import Any

import pandas as pd

from teeter.base.report import Table, percent, percent_range
from teeter.experiments.cells import _auc, _pct_diff, _r, _test, p_text
from teeter.judge import paper
from teeter.scene.tower import GROUP_NAMES


def blocks_judge_text(pooled: dict[str, Any]) -> str:
    """The pooled numbers of a cell beside the "count the blocks" judge it carries."""
    j = pooled.get("count_blocks")
    ours = (
        f"accuracy {percent(pooled['accuracy'])}% (95% CI {percent_range(pooled['ci95'])}), balanced "
        f"{percent(pooled['balanced_accuracy'])}%, ROC-AUC {_auc(pooled['roc_auc'])}"
    )
    if not j:
        return f"Pooled over its {pooled['n']} test scenes: {ours}."
    return (
        f"Pooled over its {pooled['n']} test scenes: {ours}; a judge that only counts the blocks "
        f"(p_fall = the {j['source']}'s fall rate of towers with the same number of blocks) scores "
        f"accuracy {percent(j['accuracy'])}%, balanced {percent(j['balanced_accuracy'])}%, ROC-AUC "
        f"{_auc(j['roc_auc'])} on the same scenes: a pooled number is to be read against that, not 50% "
        "or 0.5, since base rates alone change with the block count."
    )


def grid_frame(cells: dict[str, Any], reference: paper.PaperTable) -> pd.DataFrame:
    """Long table, one row per group: n, ours and its CI, the paper's number and ours minus it, the
    test cell's stable rate, its constant predictor and ours minus that, balanced accuracy, ROC-AUC
    (percent, ROC-AUC as a fraction)."""
    rows = []
    for g in [g for g in GROUP_NAMES if g in cells]:
        m, ref = cells[g], reference.get(g)
        acc = 100 * m["accuracy"]
        rows.append(
            {
                "group": g,
                "n": m["n"],
                "accuracy": round(acc, 1),
                "ci95_low": _r(m["ci95"][0]),
                "ci95_high": _r(m["ci95"][1]),
                "paper": ref,
                "difference": round(acc - ref, 1) if ref is not None else None,
                "stable_rate": _r(m["stable_rate"]),
                "majority_accuracy": _r(m["majority_accuracy"]),
                "above_majority": _r(m["accuracy"] - m["majority_accuracy"]),
                "balanced_accuracy": _r(m["balanced_accuracy"]),
                "roc_auc": _r(m["roc_auc"], 3, 1.0),
                "mcnemar_p": _test(m)["p"],
                "vs_constant": _test(m)["verdict"],
            }
        )
    return pd.DataFrame(rows)


PILOT_TRIVIAL_NOTE = (
    "Constant = the accuracy of a judge that gives each test group's majority answer (the pilot's "
    "groups differ in block count, so this is the trivial judge to beat, not one answer for all); "
    "balanced = the mean of the recall of falls and of stands (50 for any constant judge); ROC-AUC of "
    "p_fall, falls positive; p = the exact McNemar test of ours against that judge on the same scenes "
    "(two-sided), and vs constant = significantly above, significantly below (p < 0.05) or n.s."
)

TRIVIAL_NOTE = (
    "Stable = the test cell's stable rate; constant = the accuracy of a judge that always gives the "
    "test cell's majority answer; balanced = the mean of the recall of falls and of stands (50 for "
    "any constant judge); ROC-AUC of p_fall, falls positive (0.5 for any constant judge); p = the "
    "exact McNemar test of ours against the constant predictor on the same scenes (two-sided), and "
    "vs constant = significantly above, significantly below (p < 0.05) or n.s."
)


def grid_tables(cells: dict[str, Any], reference: paper.PaperTable) -> list[Table]:
    """A grid experiment's cells (``{group: cell}``) in the paper's 4 x 4 layout beside
    ``reference``, then one row per group with its trivial judges."""

    def text(g: str) -> str | None:
        if g not in cells:
            return None
        ours, ref = 100 * cells[g]["accuracy"], reference.get(g)
        return f"{ours:.1f} / –" if ref is None else f"{ours:.1f} / {ref:.1f} ({ours - ref:+.1f})"

    caption = f"{reference.caption} Cells: ours / paper (ours - paper), accuracy in %."
    header = ["Group", "n", "Ours", "95% CI", "Paper", "Ours - paper", "Stable", "Constant"]
    header += ["Ours - constant", "Balanced", "ROC-AUC", "p", "vs constant"]
    rows = []
    for g in [g for g in GROUP_NAMES if g in cells]:
        m, ref = cells[g], reference.get(g)
        rows.append(
            [
                g,
                str(m["n"]),
                percent(m["accuracy"]),
                percent_range(m["ci95"]),
                percent(ref, scale=1),
                _pct_diff(100 * m["accuracy"], ref),
                percent(m["stable_rate"]),
                percent(m["majority_accuracy"]),
                _pct_diff(100 * m["accuracy"], 100 * m["majority_accuracy"]),
                percent(m["balanced_accuracy"]),
                _auc(m["roc_auc"]),
                p_text(_test(m)["p"]),
                _test(m)["verdict"],
            ]
        )
    per_group = Table(
        header, rows, align="lr" + "r" * 11, caption=f"Each group's test cell, in %. {TRIVIAL_NOTE}"
    )
    return [paper.grid(text, caption=caption), per_group]


def cross_tables(cells: dict[str, Any], reference: paper.PaperTable) -> tuple[list[Table], pd.DataFrame]:
    """The cross-group settings beside ``reference``, one column each, and the same as a frame."""
    keys = [k for k in reference.cells if k in cells]
    header = ["Setting", *(k.replace("_to_", " → ").title() for k in keys)]

    def row(label: str, f: Any) -> list[str]:
        return [label, *(f(cells[k], reference.cells[k]) for k in keys)]

    rows = [
        row("Ours (%)", lambda c, r: percent(c["accuracy"])),
        row("Paper (%)", lambda c, r: percent(r, scale=1)),
        row("Difference", lambda c, r: _pct_diff(100 * c["accuracy"], r)),
        row("Ours 95% CI", lambda c, r: percent_range(c["ci95"])),
        row("n (test scenes)", lambda c, r: str(c["n"])),
        row("Stable (test, %)", lambda c, r: percent(c["stable_rate"])),
        row("Constant (%)", lambda c, r: percent(c["majority_accuracy"])),
        row("Ours - constant", lambda c, r: _pct_diff(c["accuracy"] * 100, 100 * c["majority_accuracy"])),
        row("Balanced (%)", lambda c, r: percent(c["balanced_accuracy"])),
        row("ROC-AUC", lambda c, r: _auc(c["roc_auc"])),
        row("p (McNemar vs constant)", lambda c, r: p_text(_test(c)["p"])),
        row("vs constant (p < 0.05)", lambda c, r: _test(c)["verdict"]),
    ]
    judged = [cells[k].get("count_blocks") for k in keys]
    if all(judged):
        rows += [
            row("Count the blocks (%)", lambda c, r: percent(c["count_blocks"]["accuracy"])),
            row(
                "Count the blocks, balanced (%)", lambda c, r: percent(c["count_blocks"]["balanced_accuracy"])
            ),
            row("Count the blocks, ROC-AUC", lambda c, r: _auc(c["count_blocks"]["roc_auc"])),
        ]
    frame = pd.DataFrame(
        [
            {
                "setting": k,
                "n": cells[k]["n"],
                "accuracy": _r(cells[k]["accuracy"]),
                "ci95_low": _r(cells[k]["ci95"][0]),
                "ci95_high": _r(cells[k]["ci95"][1]),
                "paper": reference.cells[k],
                "difference": round(100 * cells[k]["accuracy"] - reference.cells[k], 1),
                "stable_rate": _r(cells[k]["stable_rate"]),
                "majority_accuracy": _r(cells[k]["majority_accuracy"]),
                "above_majority": _r(cells[k]["accuracy"] - cells[k]["majority_accuracy"]),
                "balanced_accuracy": _r(cells[k]["balanced_accuracy"]),
                "roc_auc": _r(cells[k]["roc_auc"], 3, 1.0),
                "mcnemar_p": _test(cells[k])["p"],
                "vs_constant": _test(cells[k])["verdict"],
                **_blocks_columns(cells[k]),
            }
            for k in keys
        ]
    )
    caption = f"{reference.caption} {reference.note} {TRIVIAL_NOTE}"
    if all(judged):
        sources = sorted({j["source"] for j in judged})
        caption += (
            f" Count the blocks = a judge whose p_fall is the {' / '.join(sources)}'s fall rate of towers "
            "with the same number of blocks, beside the pooled numbers."
        )
    return [Table(header, rows, align="l" + "r" * len(keys), caption=caption)], frame


def _blocks_columns(c: dict[str, Any]) -> dict[str, Any]:
    j = c.get("count_blocks")
    if not j:
        return {}
    return {
        "count_blocks_source": j["source"],
        "count_blocks_accuracy": _r(j["accuracy"]),
        "count_blocks_balanced_accuracy": _r(j["balanced_accuracy"]),
        "count_blocks_roc_auc": _r(j["roc_auc"], 3, 1.0),
    }


def model_tables(result: dict[str, Any]) -> tuple[list[Table], pd.DataFrame]:
    """The pilot's architectures, one row each with what the model was, and the same as a frame."""
    header = ["Model", "Pretrained", "Size (px)", "Epochs", "Params", "n", "Accuracy (%)", "95% CI"]
    header += ["Constant (%)", "p", "vs constant", "Balanced (%)", "ROC-AUC", "Train s"]
    rows, recs = [], []
    for m, c in result["cells"].items():
        rows.append(
            [
                m,
                "yes" if c["pretrained"] else "no",
                str(c["size"]),
                str(c["epochs"]),
                f"{c['parameters']:,}",
                str(c["n"]),
                percent(c["accuracy"]),
                percent_range(c["ci95"]),
                percent(c["majority_accuracy"]),
                p_text(_test(c)["p"]),
                _test(c)["verdict"],
                percent(c["balanced_accuracy"]),
                _auc(c["roc_auc"]),
                f"{c['train_seconds']:.0f}",
            ]
        )
        flat = {k: v for k, v in c.items() if k not in ("ci95", "confusion", "vs_constant", "count_blocks")}
        recs.append(
            {"model": m, **flat, "mcnemar_p": _test(c)["p"], "vs_constant": _test(c)["verdict"]}
            | _blocks_columns(c)
        )
    caption = (
        f"Pilot on {', '.join(result['groups'])} (train halves -> test halves). {paper.PILOT_NOTE} "
        f"{PILOT_TRIVIAL_NOTE}"
    )
    first = next(iter(result["cells"].values()), {})
    if first.get("count_blocks"):
        j = first["count_blocks"]
        caption += (
            f" On the same {j['n']} test scenes, pooled, a judge that only counts the blocks (p_fall = the "
            f"{j['source']}'s fall rate at each block count) scores {percent(j['accuracy'])}%, balanced "
            f"{percent(j['balanced_accuracy'])}%, ROC-AUC {_auc(j['roc_auc'])}."
        )
    return [Table(header, rows, caption=caption)], pd.DataFrame(recs)
