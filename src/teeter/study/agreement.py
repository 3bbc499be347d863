"""The study's numbers beside the accuracies: correlations, the first-block question scored, the
failure galleries, the psychometric curves and the model raters' scores, each computed from the
answers table (:func:`teeter.study.export.ratings_frame`)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from teeter.judge import psychometric
from teeter.judge.scoring import first_block_accuracy, judged_to_fall
from teeter.study.errors import StudyError
from teeter.study.model_raters import model_ratings_frame
from teeter.study.ratings import human_credit


def _pearson(x: pd.Series, y: pd.Series) -> tuple[float | None, float | None, int]:
    from scipy.stats import pearsonr

    n = len(x)
    if n < 3 or x.nunique() < 2 or y.nunique() < 2:
        return None, None, n
    r = pearsonr(x.astype(float), y.astype(float))
    return float(r.statistic), float(r.pvalue), n


PARAMETERS = (("n_blocks", "Number of blocks"), ("depth", "Stacking depth"), ("sizes", "Block size"))


def _first_block(ans: pd.DataFrame, meta: dict[str, Any], groups: list[str]) -> dict[str, Any] | None:
    """The first-block question scored, or None for a study that does not ask it. Scored are the
    answers where it was asked (a rating in ``first_block_ratings``) on a tower that falls and a
    click was given: right when the clicked block is one of the blocks that moved first (a click on
    the background is wrong). The "top block falls" baseline is scored on exactly those answers;
    ``chance`` is the expected accuracy of a block picked at random on them."""
    if not meta.get("ask_first_block"):
        return None
    first = ans["first_blocks"].map(lambda t: json.loads(t) if isinstance(t, str) else [])
    asked = ans["rating"].isin(meta["first_block_ratings"])
    falls = ~ans["stable"] & (first.map(len) > 0)
    clicked = ans["click_block"].notna()
    scored = ans[asked & falls & clicked]

    def score(frame: pd.DataFrame) -> dict[str, Any]:
        truth = first[frame.index].tolist()
        pick = [int(b) for b in frame["click_block"]]
        return {
            "answers": len(frame),
            "human": first_block_accuracy(pick, truth),
            "top_block": first_block_accuracy([int(b) for b in frame["top_block"]], truth),
            "chance": float(np.mean([len(f) / n for f, n in zip(truth, frame["n_blocks"], strict=True)]))
            if len(frame)
            else None,
        }

    return {
        "asked_after": list(meta["first_block_ratings"]),
        "asked": int(asked.sum()),
        "asked_on_standing": int((asked & ~falls).sum()),
        "skipped": int((asked & falls & ~clicked).sum()),
        "background": int((scored["click_block"] == -1).sum()),
        "scored": len(scored),
        "overall": score(scored),
        "per_group": [{"group": g, **score(scored[scored["group"] == g])} for g in groups],
    }


def _require_studied(path: Path, preds: pd.DataFrame, studied: list[str]) -> None:
    """StudyError unless ``preds`` has a prediction for every studied scene, so that people and
    the model are scored on the same pictures (as ``teeter score`` asks of every test scene)."""
    have = set(preds["scene_id"])
    missing = [s for s in studied if s not in have]
    if missing:
        raise StudyError(
            f"{path} has no prediction for {len(missing)} of the {len(studied)} studied scenes "
            f"(first: {missing[0]}); give one prediction per studied scene (predict on the study's dataset)"
        )


def _by(frame: pd.DataFrame, col: str) -> list[tuple[Any, pd.DataFrame]]:
    """Groups of ``frame`` by one scene parameter, in the paper's order (4B..14B, 2D 3D, Uni NonUni)."""
    rank = {"2D": 0, "3D": 1, "Uni": 0, "NonUni": 1}
    groups = list(frame.groupby(col, sort=False))
    return sorted(groups, key=lambda g: rank.get(g[0], g[0]) if col != "n_blocks" else int(g[0]))


def _median_ms(ans: pd.DataFrame) -> float | None:
    ms = ans["response_ms"].dropna()
    return float(ms.astype(float).median()) if len(ms) else None


GALLERY_KINDS = {
    "human_false_stable": "Humans said stable, it falls; the model got it right",
    "human_false_unstable": "Humans said unstable, it stands; the model got it right",
    "model_false_stable": "The model said stable, it falls; humans got it right",
    "model_false_unstable": "The model said unstable, it stands; humans got it right",
}


def _galleries(ans: pd.DataFrame, model: bool) -> dict[str, pd.DataFrame]:
    """Per image, humans' verdict is the side of 3 their mean rating falls on (exactly 3: no verdict);
    the model says stable when p_fall < 0.5. Tallest towers first."""
    empty = pd.DataFrame(columns=["scene_id", "group", "stable", "height", "mean_rating", "p_fall"])
    if not model:
        return {k: empty for k in GALLERY_KINDS}
    per = (
        ans[ans["p_fall"].notna()]
        .groupby("scene_id")
        .agg(
            group=("group", "first"),
            stable=("stable", "first"),
            height=("height", "first"),
            image=("image", "first"),
            mean_rating=("rating", "mean"),
            p_fall=("p_fall", "first"),
            raters=("rating", "size"),
        )
        .reset_index()
    )
    human_stable = per["mean_rating"] > 3
    human_unstable = per["mean_rating"] < 3
    human_right = (human_stable & per["stable"]) | (human_unstable & ~per["stable"])
    human_wrong = (human_stable & ~per["stable"]) | (human_unstable & per["stable"])
    model_right = ~judged_to_fall(per["p_fall"]) == per["stable"]
    sel = {
        "human_false_stable": human_wrong & model_right & ~per["stable"],
        "human_false_unstable": human_wrong & model_right & per["stable"],
        "model_false_stable": human_right & ~model_right & ~per["stable"],
        "model_false_unstable": human_right & ~model_right & per["stable"],
    }
    return {
        k: per[m].sort_values(["height", "scene_id"], ascending=[False, True]).reset_index(drop=True)
        for k, m in sel.items()
    }


def _psychometric(
    ans: pd.DataFrame, model: bool, data: str | Path | None
) -> tuple[dict[str, pd.DataFrame], str | None]:
    """People's psychometric curve (each answer's rating as p_fall, :data:`HUMAN_P_FALL`) and, with
    predictions, the model's on the same rated scenes, by the margins in the study's dataset; or
    no curves and why (a dataset that cannot be read, or one made before margins)."""
    from teeter.base.errors import TeeterError
    from teeter.data.dataset import load_index

    try:
        index = load_index(data) if data else None
    except (TeeterError, OSError) as e:
        return {}, f"no psychometric curve: the study's dataset cannot be read ({e})"
    if index is None or "margin" not in index.columns:
        return {}, "no psychometric curve: the study's dataset records no margins"
    people = ans.assign(p_fall=ans["rating"].astype(int).map(psychometric.HUMAN_P_FALL))
    try:
        curves = {
            "people (rating as p_fall)": psychometric.curve_of(psychometric.join(people, index, "ratings"))
        }
        if model and ans["p_fall"].notna().any():
            scenes = ans[ans["p_fall"].notna()].drop_duplicates("scene_id")
            curves["model (rated scenes)"] = psychometric.curve_of(
                psychometric.join(scenes, index, "predictions")
            )
    except psychometric.PsychometricError as e:
        return {}, f"no psychometric curve: {e}"
    return curves, None


def _model_raters(
    db: str | Path, ans: pd.DataFrame, counted: pd.DataFrame, cannot_tell: str, groups: list[str]
) -> dict[str, dict[str, Any]]:
    """Per model rater, scored once per image on exactly the images people's counted answers cover;
    its rating histogram is over the images people have rated so far."""
    mr = model_ratings_frame(db)
    out: dict[str, dict[str, Any]] = {}
    seen = set(counted["scene_id"])
    for rater, f in mr.groupby("rater", sort=True):
        rated = f[f["scene_id"].isin(set(ans["scene_id"]))]
        hist = [int((rated["rating"] == k).sum()) for k in range(1, 6)]
        f = f[f["scene_id"].isin(seen)].copy()
        f["credit"] = human_credit(f["rating"], f["stable"], cannot_tell)
        f = f[f["credit"].notna()]
        per = []
        for g in groups:
            fg = f[f["group"] == g]
            per.append(
                {"group": g, "images": len(fg), "accuracy": fg["credit"].mean() * 100 if len(fg) else None}
            )
        out[str(rater)] = {
            "overall": f["credit"].mean() * 100 if len(f) else None,
            "images": len(f),
            "per_group": per,
            "histogram": hist,
        }
    return out
