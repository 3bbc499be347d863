"""``teeter score``: any model's predictions (a file of ``scene_id, p_fall``) in the paper's
tables against a dataset's test split, beside a constant predictor, a judge that only counts the
blocks and the analytic statics judge. Torch-free.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import pandas as pd

from teeter import versions
from teeter.base.json_files import MadeBy, write_results
from teeter.base.report import Heading, Paragraph, code_text
from teeter.experiments.cells import cell
from teeter.experiments.paper_tables import blocks_judge_text
from teeter.experiments.report import overview, write_report
from teeter.experiments.setups import SETUPS, summary, write_tables
from teeter.judge.scoring import (
    ScoringError,
    blocks_judge,
    blocks_of,
    count_the_blocks,
    read_predictions,
    score_predictions,
)


def _first(ids: Sequence[str]) -> str:
    return f"(first: {sorted(ids)[0]})"


def check_coverage(preds: pd.DataFrame, index: pd.DataFrame, data: str | Path) -> pd.DataFrame:
    """The test scenes of ``index`` with their prediction, or a :class:`ScoringError` that counts
    the scene ids ``data`` does not have and the test scenes without a prediction. Rows for the
    training split are left out (a model may be run over the whole dataset)."""
    known = set(index["scene_id"])
    test = index[index["split"] == "test"]
    given = set(preds["scene_id"])
    unknown = sorted(given - known)
    missing = sorted(set(test["scene_id"]) - given)
    problems = []
    if unknown:
        problems.append(f"{len(unknown)} scene ids not in {data} {_first(unknown)}")
    if missing:
        problems.append(f"{len(missing)} test scenes of {data} have no prediction {_first(missing)}")
    if problems:
        raise ScoringError(
            "; ".join(problems) + "; give one prediction per test scene (scene_id as in the index)"
        )
    return test.merge(preds[["scene_id", "p_fall"]], on="scene_id", how="left")


def constant_predictions(test: pd.DataFrame) -> pd.DataFrame:
    """A judge that always gives each group's majority answer on its test scenes (stands on a tie)."""
    stable_rate = test.groupby("group")["stable"].transform("mean")
    return test.assign(p_fall=(stable_rate < 0.5).astype(float))


ONE_FILE = (
    "One file, the paper's three tables: the per-group grid is the generalization layout (one judge "
    "on every group's test half); beside the paper's intra-group table it compares like with like only "
    "when the file's answers come from one model per group. The cross-group columns are the file's "
    "accuracy on the complex (10B/14B) and on the simple (4B/6B) test scenes: a transfer result only "
    "when the model was trained on the other kind alone."
)


def score_file(
    predictions: str | Path,
    data: str | Path,
    out: str | Path,
    *,
    analytic: bool = True,
    command: str | None = None,
    progress: bool = False,
) -> dict[str, Any]:
    """Put a file of ``scene_id, p_fall`` (or ``falls`` 0/1) into the paper's tables against the
    test split of the dataset ``data``: OUT/report.md|html, OUT/results.json and each
    experiment's tables and figures under OUT/<experiment>/. Every test scene needs a prediction;
    rows for training scenes are left out and counted. Beside it: a constant predictor and, with
    ``analytic``, the analytic statics judge on the same scenes. Returns results.json's content;
    its ``overview`` is the report's opening as a few terminal lines."""
    from teeter.data.dataset import load_card, load_index

    out = Path(out)
    preds, path = read_predictions(predictions)
    index = load_index(data)
    scored = check_coverage(preds, index, data)
    ignored = len(preds) - len(scored)
    trained = trained_warnings(path, index[index["scene_id"].isin(scored["scene_id"])])
    scores = score_predictions(scored)
    groups = tuple(scores["groups"])
    # no training side is known for a file of predictions: the blocks judge's rates are the test pool's
    blocks, stable = blocks_of(scored["group"]), scored["stable"].astype(bool).to_numpy()
    pooled = {**cell(scores["pooled"]), "count_blocks": blocks_judge(blocks, stable)}
    results: dict[str, dict[str, Any]] = {}
    for shown in SETUPS.values():
        cells = shown.layout.score_cells(shown, scored, scores["groups"])
        if cells:
            results[shown.name] = {"cells": cells, "groups": groups}
    if "general" in results:
        results["general"]["pooled"] = pooled
    for name, res in results.items():
        res["figures"] = write_tables(SETUPS[name], res, out / name, out)
    judges = {
        path.name: scores,
        "constant": score_predictions(constant_predictions(scored)),
        "count the blocks": score_predictions(scored.assign(p_fall=count_the_blocks(blocks, stable)[0])),
    }
    if analytic:
        from teeter.judge.baselines import evaluate

        judges["analytic"] = evaluate(data, "analytic", split="test", progress=progress)
    what = f"The predictions in `{path}`, {len(scored)} test scenes scored" + (
        f" ({ignored} rows for training scenes left out)." if ignored else "."
    )
    what += (
        " One set of answers, split into each table's test cells: the experiments' own runs train "
        "one model per cell (per group, per cross-group side), so these tables read the same "
        "answers the paper's way, not the experiments themselves."
    )
    try:
        card = load_card(data)
    except (OSError, ValueError):
        card = None
    what += " " + code_text(versions())
    opening, lines = overview(results, what=what, card=card, base=out)
    lines.append(blocks_judge_text(pooled))
    from teeter.judge.baselines import comparison_table

    beside = comparison_table(judges)
    opening += [
        Paragraph(ONE_FILE),
        Heading("Beside the built-in judges", 2),
        Paragraph(
            "Accuracy (%) on the same test scenes: the file's, a constant predictor's (each group's "
            "majority answer), a judge that only counts the blocks (p_fall = the fall rate of the test "
            "pool's towers with the same number of blocks; no training side is known for a file)"
            + (
                ", and the analytic statics judge's (it reads each scene's geometry, not the picture)."
                if analytic
                else "."
            )
        ),
        beside,
    ]
    write_report(out, f"teeter score: {path.name}", opening, results)
    numbers = {
        **summary(results),
        "pooled": pooled,
        "scored": len(scored),
        "ignored_train_rows": ignored,
        "judges": {
            name: {"pooled": cell(j["pooled"]), "groups": {g: cell(m) for g, m in j["groups"].items()}}
            for name, j in judges.items()
        },
        "trained_scene_warnings": trained,
        "overview": lines,
    }
    made = MadeBy.now(command, {"predictions": str(path), "data": str(data)}, "numpy", "pandas")
    return write_results(out / "results.json", numbers, made)


def trained_warnings(predictions: Path, rows: pd.DataFrame) -> list[str]:
    """The warnings (each also issued, :func:`teeter.learn.checkpoints.warn_if_trained`) for scored
    scenes that a model which may have made ``predictions`` trained on: the run whose folder holds
    the file (RUN/predictions.csv beside RUN/splits.json), and every shipped model."""
    from teeter.learn.checkpoints import shipped, warn_if_trained
    from teeter.scene.tower import scene_digest

    digests = {sid: scene_digest(sc) for sid, sc in zip(rows["scene_id"], rows["scene"])}
    models = [predictions.parent] if (predictions.parent / "splits.json").is_file() else []
    out = [warn_if_trained(m, digests, "scored test scenes") for m in [*models, *shipped()]]
    return [m for m in out if m]
