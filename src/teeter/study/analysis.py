"""The human-versus-machine analysis of a study's answers, as in the paper (docs/study.md):
accuracy per group and per scene parameter, rating histograms, correlations, failure galleries,
model raters apart from people, and, in a study that asks it, which block people think falls first;
written as report.md/html, summary.json, per_group.csv, figures/."""

from __future__ import annotations

import json
from contextlib import closing
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from teeter import __version__, versions
from teeter.base.files import atomic_path, atomic_write
from teeter.base.report import write as write_report
from teeter.judge import psychometric
from teeter.judge.scoring import judged_to_fall, read_predictions
from teeter.scene.tower import GROUP_NAMES
from teeter.study.agreement import GALLERY_KINDS as GALLERY_KINDS
from teeter.study.agreement import (
    PARAMETERS,
    _by,
    _first_block,
    _galleries,
    _median_ms,
    _model_raters,
    _pearson,
    _psychometric,
    _require_studied,
)
from teeter.study.answers import study_pictures
from teeter.study.database import command_line, connect, study_meta
from teeter.study.errors import StudyError
from teeter.study.export import ratings_frame
from teeter.study.figures import _figures
from teeter.study.ratings import human_credit, model_bin
from teeter.study.report import _report_blocks


def analyze(
    db: str | Path,
    out: str | Path,
    predictions: str | Path | None = None,
    *,
    cannot_tell: str = "half",
    data: str | Path | None = None,
    gallery: int = 8,
    command: str | None = None,
) -> Path:
    """Write the paper's human-study analysis for the answers given so far to ``out``
    (report.md, report.html, summary.json, per_group.csv, figures/) and return report.md."""
    ans = ratings_frame(db)
    if ans.empty:
        raise StudyError(f"{db} has no answers yet; nothing to analyse")
    with closing(connect(db)) as con:
        meta = study_meta(con)
        assigned = con.execute("SELECT COUNT(*) FROM assignments").fetchone()[0]
        n_subjects = con.execute("SELECT COUNT(*) FROM subjects").fetchone()[0]
        studied = [r[0] for r in con.execute("SELECT DISTINCT scene_id FROM assignments ORDER BY scene_id")]
    ans["credit"] = human_credit(ans["rating"], ans["stable"], cannot_tell)
    pred_path = None
    missing_pred = 0
    if predictions is not None:
        preds, pred_path = read_predictions(predictions)
        _require_studied(pred_path, preds, studied)
        ans = ans.merge(preds[["scene_id", "p_fall"]], on="scene_id", how="left")
        missing_pred = int(ans["p_fall"].isna().sum())
        has = ans["p_fall"].notna()
        ans["model_correct"] = np.where(has, ~judged_to_fall(ans["p_fall"]) == ans["stable"], np.nan)
        ans["p_stable"] = 1.0 - ans["p_fall"]
    out = Path(out)
    figs = out / "figures"
    figs.mkdir(parents=True, exist_ok=True)
    model = pred_path is not None
    counted = ans[ans["credit"].notna()]

    def acc(frame: pd.DataFrame) -> tuple[float | None, float | None, int]:
        h = frame["credit"].mean() * 100 if len(frame) else None
        m = None
        if model and frame["model_correct"].notna().any():
            m = frame["model_correct"].dropna().astype(float).mean() * 100
        return h, m, len(frame)

    per_group = []
    for g in GROUP_NAMES:
        h, m, n = acc(counted[counted["group"] == g])
        if n or g in meta.get("groups", []):
            per_group.append({"group": g, "answers": n, "human": h, "model": m})
    per_param = {
        col: [
            dict(zip(("value", "human", "model", "answers"), (v, *acc(f)), strict=True))
            for v, f in _by(counted, col)
        ]
        for col, _ in PARAMETERS
    }
    hist_h = [int((ans["rating"] == k).sum()) for k in range(1, 6)]
    hist_m = None
    corr: dict[str, list[dict[str, Any]]] = {}
    with_p = ans[ans["p_fall"].notna()] if model else ans.iloc[0:0]
    if model:
        bins = model_bin(with_p["p_fall"])
        hist_m = [int((bins == k).sum()) for k in range(1, 6)]
        for col, _ in PARAMETERS:
            corr[col] = []
            for v, f in _by(with_p, col):
                r, pval, n = _pearson(f["rating"], f["p_stable"])
                corr[col].append({"value": v, "r": r, "p": pval, "answers": n})
    galleries = _galleries(ans, model)
    overall_h, overall_m, _ = acc(counted)
    raters = _model_raters(db, ans, counted, cannot_tell, [r["group"] for r in per_group])
    summary = {
        "teeter_version": __version__,
        "versions": versions("numpy", "scipy"),
        "command": command or command_line(),
        "db": str(Path(db).resolve()),
        "predictions": str(pred_path) if pred_path else None,
        "cannot_tell": cannot_tell,
        "study": meta,
        "subjects": n_subjects,
        "subjects_started": int(ans["subject"].nunique()),
        "answers": len(ans),
        "assigned": int(assigned),
        "answers_counted": len(counted),
        "answers_without_prediction": missing_pred,
        "overall": {"human": overall_h, "model": overall_m},
        "per_group": per_group,
        "per_parameter": per_param,
        "histogram": {"human": hist_h, "model": hist_m},
        "correlation": corr,
        "galleries": {k: v["scene_id"].tolist() for k, v in galleries.items()},
        "response_ms_median": _median_ms(ans),
        "model_raters": raters,
        "first_block": _first_block(ans, meta, [r["group"] for r in per_group]),
    }
    with closing(connect(db)) as con:
        pictures = study_pictures(con, db, data)
    figures = _figures(per_param, hist_h, hist_m, with_p, galleries, pictures, figs, gallery)
    curves, why_not = _psychometric(ans, model, data or meta.get("data"))
    summary["psychometric"] = {k: psychometric.records(t) for k, t in curves.items()} or why_not
    if curves:
        title = "People" + (" and the model" if model else "") + ": p_fall by analytic margin"
        png = psychometric.plot(curves, figs / "psychometric.png", title)
        figures["psychometric"] = f"figures/{png.name}"
    table = pd.DataFrame(per_group)
    for rater, r in raters.items():
        table[rater] = [x["accuracy"] for x in r["per_group"]]
    with atomic_path(out / "per_group.csv") as tmp:
        table.to_csv(tmp, index=False)
    atomic_write(out / "summary.json", (json.dumps(summary, indent=2, default=_jsonable) + "\n").encode())
    blocks = _report_blocks(summary, figures, galleries, gallery)
    md, _ = write_report(blocks, out / "report.md", out / "report.html", title="Human study report")
    return md


def _jsonable(o: Any) -> Any:
    if isinstance(o, np.generic):
        return o.item()
    raise TypeError(f"cannot write {type(o).__name__} as JSON")
