"""Scoring stability predictions, without torch: the one set of metrics every judge is scored by.

A prediction is a fall probability ``p_fall`` per scene. The positive class is *falls* (1), so
true positives are towers that fell and were judged to fall; a tower is judged to fall when
``p_fall >= threshold`` (0.5). The CNNs (teeter.learn.training), the model-based baselines
(teeter.judge.baselines), the human study (teeter.study) and the experiment tables all score with
:func:`metrics` and :func:`score_predictions`, so their numbers can sit in one table.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from teeter.base.errors import TeeterError
from teeter.scene.tower import GROUP_NAMES

THRESHOLD = 0.5
Z95 = 1.959963984540054
"""The standard normal's 97.5% quantile (scipy.stats.norm.ppf(0.975))."""
PREDICTION_FILES = (
    "predictions.csv",
    "test_predictions.csv",
    "predictions.parquet",
    "test_predictions.parquet",
)
"""The names a run folder's prediction file is looked for under, in this order."""


class ScoringError(TeeterError, ValueError):
    """Predictions that cannot be scored: a missing file or column, p_fall outside [0, 1]."""


def judged_to_fall(p_fall: Any, threshold: float = THRESHOLD) -> Any:
    """The decision rule: a tower is judged to fall when p_fall >= threshold (arrays or scalars)."""
    return np.asarray(p_fall, dtype=float) >= threshold


def wilson(k: float, n: int, z: float = Z95) -> tuple[float, float]:
    """Wilson score interval for k successes in n trials; (0, 1) when n = 0. ``k`` may be a sum
    of probabilities (:func:`teeter.judge.psychometric.curve`)."""
    if n == 0:
        return (0.0, 1.0)
    p = k / n
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return (max(0.0, centre - half), min(1.0, centre + half))


def roc_auc(falls: Any, p_fall: Any) -> float | None:
    """Area under the ROC curve of ``p_fall`` for the positive class ``falls`` (Mann-Whitney form,
    ties counted half); None with one class only."""
    from scipy.stats import rankdata

    pos = np.asarray(falls).astype(bool)
    n1, n0 = int(pos.sum()), int((~pos).sum())
    if n1 == 0 or n0 == 0:
        return None
    ranks = rankdata(np.asarray(p_fall, dtype=float))
    return float((ranks[pos].sum() - n1 * (n1 + 1) / 2) / (n1 * n0))


def confusion(stable: Any, p_fall: Any, threshold: float = THRESHOLD) -> dict[str, int]:
    """Counts with falls as the positive class: tp fell and judged to fall, fp stood but judged to fall."""
    stable_a = np.asarray(stable, dtype=bool)
    falls, pred = ~stable_a, judged_to_fall(p_fall, threshold)
    return {
        "tp": int((pred & falls).sum()),
        "fp": int((pred & stable_a).sum()),
        "tn": int((~pred & stable_a).sum()),
        "fn": int((~pred & falls).sum()),
    }


def balanced_accuracy(counts: dict[str, int]) -> float | None:
    """Mean of the recalls of the classes present (falls: tp / (tp + fn), stands: tn / (tn + fp))."""
    tp, fp, tn, fn = counts["tp"], counts["fp"], counts["tn"], counts["fn"]
    recalls = ([tp / (tp + fn)] if tp + fn else []) + ([tn / (tn + fp)] if tn + fp else [])
    return float(np.mean(recalls)) if recalls else None


def metrics(
    stable: Sequence[bool] | np.ndarray, p_fall: Sequence[float] | np.ndarray, threshold: float = THRESHOLD
) -> dict[str, Any]:
    """Accuracy with its Wilson 95% CI, balanced accuracy, ROC-AUC, base rate and confusion counts
    of fall probabilities ``p_fall`` against the labels ``stable``."""
    stable_a = np.asarray(stable, dtype=bool)
    n = len(stable_a)
    counts = confusion(stable_a, p_fall, threshold)
    correct = counts["tp"] + counts["tn"]
    lo, hi = wilson(correct, n)
    return {
        "n": n,
        "accuracy": correct / n if n else None,
        "ci95": [lo, hi],
        "balanced_accuracy": balanced_accuracy(counts),
        "roc_auc": roc_auc(~stable_a, np.asarray(p_fall, dtype=float)),
        "base_rate_stable": float(stable_a.mean()) if n else None,
        "majority_accuracy": float(max(stable_a.mean(), (~stable_a).mean())) if n else None,
        "confusion": counts,
    }


ALPHA = 0.05
"""The significance level of every test teeter reports (two-sided)."""
VERDICTS = ("above", "below", "n.s.")


def mcnemar_p(b: int, c: int) -> float:
    """Exact two-sided McNemar p-value of ``b`` items one judge got right and the other wrong
    against ``c`` the reverse: a two-sided binomial test of b in b + c at p = 0.5
    (scipy.stats.binomtest); 1.0 when no item is discordant."""
    from scipy.stats import binomtest

    return float(binomtest(int(b), int(b) + int(c), 0.5).pvalue) if b + c else 1.0


def verdict(b: int, c: int, p: float, alpha: float = ALPHA) -> str:
    """ "above" (judge A significantly better: p < alpha and b > c), "below" (p < alpha, b < c), "n.s."."""
    if p >= alpha or b == c:
        return "n.s."
    return "above" if b > c else "below"


def mcnemar(right_a: Any, right_b: Any, alpha: float = ALPHA) -> dict[str, Any]:
    """Exact McNemar test of two judges on the same items, from whether each got each item right:
    ``b`` items A right and B wrong, ``c`` the reverse, the two-sided ``p`` (:func:`mcnemar_p`) and
    A's ``verdict`` against B (:func:`verdict`)."""
    a, o = np.asarray(right_a, dtype=bool), np.asarray(right_b, dtype=bool)
    if a.shape != o.shape:
        raise ValueError(f"McNemar needs both judges on the same items, got {a.shape} and {o.shape}")
    b, c = int((a & ~o).sum()), int((~a & o).sum())
    p = mcnemar_p(b, c)
    return {"b": b, "c": c, "p": p, "verdict": verdict(b, c, p, alpha)}


def against_constant(counts: dict[str, int], alpha: float = ALPHA) -> dict[str, Any]:
    """A model against the constant predictor of the same test cell (its majority answer; "stands"
    on a tie, as :func:`teeter.experiments.results.constant_predictions`), by the exact McNemar test
    (:func:`mcnemar`), from the model's confusion counts alone.

    The constant's correctness on a scene follows from the scene's label alone (right on every
    tower of the majority class, wrong on every other), so the paired table is in the confusion
    counts: when the constant says "stands", the model is right where the constant is wrong on
    the falls it judged to fall (b = tp) and wrong where the constant is right on the stands it
    judged to fall (c = fp); when it says "falls", b = tn and c = fn. b - c is n times the model's
    accuracy minus the constant's. Returns ``constant`` (its answer), ``b``, ``c``, ``p``, ``verdict``."""
    stands = counts["tn"] + counts["fp"] >= counts["tp"] + counts["fn"]
    b, c = (counts["tp"], counts["fp"]) if stands else (counts["tn"], counts["fn"])
    p = mcnemar_p(b, c)
    return {
        "constant": "stands" if stands else "falls",
        "b": b,
        "c": c,
        "p": p,
        "verdict": verdict(b, c, p, alpha),
    }


def group_constant_accuracy(groups: dict[str, dict[str, Any]]) -> float | None:
    """The accuracy, pooled over the scenes of several test groups (each with ``n`` and
    ``majority_accuracy``), of the judge that gives each group's majority answer; None for none."""
    n = sum(int(m["n"]) for m in groups.values())
    right = sum(round(m["majority_accuracy"] * m["n"]) for m in groups.values())
    return right / n if n else None


def against_group_constants(groups: dict[str, dict[str, Any]], alpha: float = ALPHA) -> dict[str, Any]:
    """A model tested on several groups against the constant predictor that gives each test
    group's majority answer, the one every report puts beside a number: that judge's pooled
    ``accuracy`` over the groups' scenes, and the exact McNemar test over all of them (each
    group's discordant counts from :func:`against_constant`, summed: ``b``, ``c``, ``p``,
    ``verdict``). ``groups`` maps a group to its metrics (``n``, ``majority_accuracy``,
    ``confusion``)."""
    tests = [against_constant(m["confusion"]) for m in groups.values()]
    b, c = sum(t["b"] for t in tests), sum(t["c"] for t in tests)
    p = mcnemar_p(b, c)
    return {
        "accuracy": group_constant_accuracy(groups),
        "b": b,
        "c": c,
        "p": p,
        "verdict": verdict(b, c, p, alpha),
    }


def blocks_of(groups: Any) -> np.ndarray:
    """The block count of each scene from its group's name ("10B-3D-Uni" -> 10)."""
    from teeter.scene.tower import parse_group

    names = pd.Series(np.asarray(groups, dtype=object)).astype(str)
    counts = {g: parse_group(g).n_blocks for g in names.unique()}
    return names.map(counts).to_numpy(dtype=int)


def count_the_blocks(
    test_blocks: Any, test_stable: Any, train: tuple[Any, Any] | None = None
) -> tuple[np.ndarray, str]:
    """The "count the blocks" judge: each test tower's p_fall is the fall rate of the towers with
    the same number of blocks on the training side ``train`` (its block counts and stable labels),
    or, without a training side or where it lacks one of the test side's block counts, in the test
    pool itself (which flatters the judge: it knows the test rates). Returns the p_fall of each test
    scene and which rates it used: "training side" or "test pool"."""
    blocks, stable = np.asarray(test_blocks, dtype=int), np.asarray(test_stable, dtype=bool)
    source, rate_blocks, rate_stable = "test pool", blocks, stable
    if train is not None:
        tb, ts = np.asarray(train[0], dtype=int), np.asarray(train[1], dtype=bool)
        if len(tb) and set(blocks.tolist()) <= set(tb.tolist()):
            source, rate_blocks, rate_stable = "training side", tb, ts
    rates = {int(k): float((~rate_stable[rate_blocks == k]).mean()) for k in np.unique(blocks)}
    return np.array([rates[int(k)] for k in blocks], dtype=float), source


def blocks_judge(
    test_blocks: Any, test_stable: Any, train: tuple[Any, Any] | None = None, threshold: float = THRESHOLD
) -> dict[str, Any]:
    """What the "count the blocks" judge (:func:`count_the_blocks`) scores on a pooled test set:
    ``source`` of its rates, n, accuracy, balanced_accuracy, roc_auc (:func:`metrics`): the number a
    pooled score over several block counts is to be read against, since base rates alone, which
    change with the block count, give a pooled balanced accuracy and ROC-AUC well above 0.5."""
    p, source = count_the_blocks(test_blocks, test_stable, train)
    m = metrics(np.asarray(test_stable, dtype=bool), p, threshold)
    return {"source": source, **{k: m[k] for k in ("n", "accuracy", "balanced_accuracy", "roc_auc")}}


def cohen_kappa(a: Any, b: Any) -> float | None:
    """Cohen's kappa of two judges' 0/1 answers on the same items: (p_o - p_e) / (1 - p_e), the
    agreement beyond what their own answer rates give by chance; None for no items, or when both
    always give the same one answer (p_e = 1)."""
    a_, b_ = np.asarray(a, dtype=bool), np.asarray(b, dtype=bool)
    if len(a_) != len(b_):
        raise ValueError(f"kappa needs answers on the same items, got {len(a_)} and {len(b_)}")
    if len(a_) == 0:
        return None
    observed = float((a_ == b_).mean())
    chance = float(a_.mean() * b_.mean() + (~a_).mean() * (~b_).mean())
    return None if chance == 1 else (observed - chance) / (1 - chance)


def answers_accuracy(falls: Any, answers: Any) -> dict[str, Any]:
    """Accuracy of a judge's 0/1 answers (1 = falls) against the labels ``falls``, where an answer
    may be missing (NaN): every item asked counts, so a missing answer is not correct (as a judge
    that gives no answer has not got it right). ``n`` the items asked, ``answered`` those with an
    answer, ``accuracy`` with its Wilson 95% ``ci95`` over ``n``, and ``accuracy_answered`` over
    the answered ones alone."""
    truth = np.asarray(falls, dtype=float)
    given = np.asarray(answers, dtype=float)
    has = ~np.isnan(given)
    correct = int((given[has] == truth[has]).sum())
    n, answered = len(truth), int(has.sum())
    lo, hi = wilson(correct, n)
    return {
        "n": n,
        "answered": answered,
        "correct": correct,
        "accuracy": correct / n if n else None,
        "ci95": [lo, hi],
        "accuracy_answered": correct / answered if answered else None,
    }


def correlation(x: Any, y: Any) -> dict[str, Any]:
    """Pearson's r and Spearman's rho (scipy.stats) of two paired series, with their two-sided
    p-values and n; None where fewer than 3 pairs or either series has no spread."""
    from scipy.stats import pearsonr, spearmanr

    x_, y_ = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    keep = ~(np.isnan(x_) | np.isnan(y_))
    x_, y_ = x_[keep], y_[keep]
    out: dict[str, Any] = {"n": int(len(x_)), "pearson_r": None, "pearson_p": None}
    out |= {"spearman_rho": None, "spearman_p": None}
    if len(x_) < 3 or np.ptp(x_) == 0 or np.ptp(y_) == 0:
        return out
    r, rho = pearsonr(x_, y_), spearmanr(x_, y_)
    return out | {
        "pearson_r": float(r.statistic),
        "pearson_p": float(r.pvalue),
        "spearman_rho": float(rho.statistic),
        "spearman_p": float(rho.pvalue),
    }


def score_predictions(preds: Any, threshold: float = THRESHOLD) -> dict[str, Any]:
    """``{"pooled": metrics, "groups": {group: metrics}}`` of prediction records (or a DataFrame,
    e.g. a run's predictions.csv) with columns group, stable, p_fall; groups in the order of
    GROUP_NAMES, any others after them sorted."""
    df = pd.DataFrame(preds)
    missing = {"group", "stable", "p_fall"} - set(df.columns)
    if missing:
        raise ScoringError(
            f"predictions lack the column(s) {', '.join(sorted(missing))}; need group, stable, p_fall"
        )
    present = set(df["group"])
    order = [g for g in GROUP_NAMES if g in present] + sorted(present - set(GROUP_NAMES))

    def score(d: pd.DataFrame) -> dict[str, Any]:
        return metrics(d["stable"].astype(bool).to_numpy(), d["p_fall"].to_numpy(dtype=float), threshold)

    return {"pooled": score(df), "groups": {g: score(df[df["group"] == g]) for g in order}}


def read_predictions(path: str | Path) -> tuple[pd.DataFrame, Path]:
    """Predictions (at least scene_id and p_fall in [0, 1], or falls 0/1 for a judge that gives no
    probability; one row per scene) from a CSV/parquet file or a run folder holding one of
    :data:`PREDICTION_FILES` (else the only CSV/parquet in it with those columns); returns the
    frame, with p_fall, and the file read."""
    p = Path(path)
    if p.is_dir():
        named = [p / n for n in PREDICTION_FILES if (p / n).is_file()]
        if named:
            p = named[0]
        else:
            found = [f for f in sorted(p.iterdir()) if f.suffix in (".csv", ".parquet") and _has_columns(f)]
            if len(found) != 1:
                what = "no" if not found else f"{len(found)} ({', '.join(f.name for f in found)})"
                raise ScoringError(
                    f"{path} holds {what} prediction files; expected {PREDICTION_FILES[0]} with columns "
                    "scene_id, p_fall (as teeter train writes), or pass the file itself"
                )
            p = found[0]
    elif not p.is_file():
        raise ScoringError(f"predictions {path} not found; pass a run folder or a CSV/parquet file")
    df = _read_table(p).copy()
    if "p_fall" not in df.columns and "falls" in df.columns:
        falls = df["falls"].map({1: 1.0, 0: 0.0, "1": 1.0, "0": 0.0})  # True == 1
        if falls.isna().any():
            raise ScoringError(f"{p}: falls must be 0 or 1 (1 = the tower falls)")
        df["p_fall"] = falls
    missing = {"scene_id", "p_fall"} - set(df.columns)
    if missing:
        raise ScoringError(
            f"{p} lacks column(s) {', '.join(sorted(missing))}; it needs scene_id and p_fall (or falls, 0/1)"
        )
    df["scene_id"] = df["scene_id"].astype(str)
    df["p_fall"] = pd.to_numeric(df["p_fall"], errors="coerce")
    if df["p_fall"].isna().any() or not df["p_fall"].between(0, 1).all():
        raise ScoringError(f"{p}: p_fall must be numbers between 0 and 1")
    if df["scene_id"].duplicated().any():
        dup = df.loc[df["scene_id"].duplicated(), "scene_id"].iloc[0]
        raise ScoringError(f"{p}: scene {dup} appears more than once; give one prediction per scene")
    return df, p


def load_scores(path: str | Path) -> dict[str, Any]:
    """Scores (``{"pooled", "groups"}``) from a baseline's JSON, a training run folder or a
    predictions file."""
    path = Path(path)
    if path.suffix == ".json":
        if not path.is_file():
            raise ScoringError(
                f"{path} does not exist; give a baseline JSON, a run folder or a predictions CSV"
            )
        data = json.loads(path.read_text())
        return score_predictions(data["predictions"]) if "predictions" in data else data
    return score_predictions(read_predictions(path)[0])


def _read_table(p: Path) -> pd.DataFrame:
    try:
        return pd.read_parquet(p, pre_buffer=False) if p.suffix == ".parquet" else pd.read_csv(p)
    except Exception as e:  # noqa: BLE001 - any unreadable file is the same user error
        raise ScoringError(f"cannot read predictions {p}: {e}") from None


def _has_columns(p: Path) -> bool:
    try:
        cols = pd.read_parquet(p).columns if p.suffix == ".parquet" else pd.read_csv(p, nrows=0).columns
    except Exception:  # noqa: BLE001
        return False
    return "scene_id" in cols and bool({"p_fall", "falls"} & set(cols))


# --- fall masks: which pixels and which blocks fall ----------------------------------------

TOP_TOLERANCE = 1e-3
"""Blocks whose centres lie within this many metres of the highest centre count as "the top block"."""


def top_blocks(heights: Sequence[float], tolerance: float = TOP_TOLERANCE) -> list[int]:
    """The highest block(s) by centre height: the "top block falls" baseline's answer."""
    z = np.asarray(heights, dtype=float)
    return [int(k) for k in np.flatnonzero(z >= z.max() - tolerance)] if len(z) else []


def block_means(prob: Any, block_mask: Any, n_blocks: int) -> np.ndarray:
    """Mean predicted fall probability over each block's pixels (NaN for a block not seen)."""
    ids = np.asarray(block_mask, dtype=np.int64).ravel()
    p = np.asarray(prob, dtype=float).ravel()
    counts = np.bincount(ids, minlength=n_blocks + 1)[1 : n_blocks + 1]
    sums = np.bincount(ids, weights=p, minlength=n_blocks + 1)[1 : n_blocks + 1]
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(counts > 0, sums / np.maximum(counts, 1), np.nan)


def iou(pred: Any, true: Any) -> float:
    """Intersection over union of two bool masks; 1.0 when both are empty."""
    a, b = np.asarray(pred, dtype=bool), np.asarray(true, dtype=bool)
    union = int((a | b).sum())
    return float((a & b).sum() / union) if union else 1.0


@dataclass(frozen=True)
class MaskScene:
    """One test scene as the mask metrics see it: the predicted fall probability per pixel, the
    block-id mask (same size), which blocks moved, when each first moved, each block's centre
    height, and the analytic judge's fall set (``critical``: its ``critical_stack``, the load of
    the lowest block whose load's centre of mass leaves its support; None where it has none)."""

    prob: np.ndarray
    block_mask: np.ndarray
    moved: tuple[int, ...]
    first_exceeded: tuple[float, ...]
    heights: tuple[float, ...]
    critical: tuple[int, ...] | None = None

    def falling(self, blocks: Sequence[int] | None = None) -> np.ndarray:
        """The pixels of ``blocks`` (None: the blocks that moved) as bool: the scene's fall mask,
        :func:`teeter.rendering.renderer.fall_mask` of its block-id mask."""
        from teeter.rendering.renderer import fall_mask

        return fall_mask(np.asarray(self.block_mask), list(self.moved if blocks is None else blocks)) > 0


def _mean_ci(values: Sequence[float]) -> dict[str, Any]:
    v = np.asarray(values, dtype=float)
    n = len(v)
    if n == 0:
        return {"n": 0, "mean": None, "ci95": [None, None]}
    half = Z95 * float(v.std(ddof=1)) / math.sqrt(n) if n > 1 else 0.0
    m = float(v.mean())
    return {"n": n, "mean": m, "ci95": [max(0.0, m - half), min(1.0, m + half)]}


def _proportion(k: int, n: int) -> dict[str, Any]:
    return {"n": n, "accuracy": k / n if n else None, "ci95": list(wilson(k, n))}


def _judge_scores(
    scenes: Sequence[MaskScene], answer: Callable[[MaskScene], tuple[np.ndarray, set[int], int | None]]
) -> dict[str, Any]:
    """Mask IoU, per-block and first-block accuracy of one judge; ``answer(scene)`` gives its
    fall mask, the blocks it says fall, and the block it says falls first."""
    from teeter.physics.simulation import first_moved

    ious, block_right, block_n, picks, truths = [], 0, 0, [], []
    for s in scenes:
        pred_mask, falls, first = answer(s)
        ious.append(iou(pred_mask, s.falling()))
        seen = np.flatnonzero(np.bincount(s.block_mask.ravel(), minlength=len(s.heights) + 1)[1:] > 0)
        moved = set(s.moved)
        block_right += sum((int(k) in falls) == (int(k) in moved) for k in seen)
        block_n += len(seen)
        truth = first_moved(s.first_exceeded)
        if truth:
            picks.append(first)
            truths.append(truth)
    return {
        "mask_iou": _mean_ci(ious),
        "block_accuracy": _proportion(block_right, block_n),
        "first_block_accuracy": first_block_accuracy(picks, truths),
    }


def _model_answer(s: MaskScene, threshold: float) -> tuple[np.ndarray, set[int], int | None]:
    """The model's fall mask, the blocks whose mean probability is above ``threshold``, and as
    the first to fall the one of those seen highest in the picture (else its most probable block)."""
    means = block_means(s.prob, s.block_mask, len(s.heights))
    falls = {int(k) for k in np.flatnonzero(np.nan_to_num(means, nan=-1.0) > threshold)}
    if falls:
        first: int | None = min(falls, key=lambda k: (picture_row(s.block_mask, k), k))
    else:
        first = int(np.nanargmax(means)) if np.isfinite(means).any() else None
    return np.asarray(s.prob) >= threshold, falls, first


def picture_row(block_mask: Any, block: int) -> float:
    """The mean row (0 = top of the picture) of a block's pixels; inf for a block not seen."""
    rows = np.nonzero(np.asarray(block_mask) == block + 1)[0]
    return float(rows.mean()) if len(rows) else math.inf


def _blocks_answer(s: MaskScene, blocks: Sequence[int]) -> tuple[np.ndarray, set[int], int | None]:
    """A judge that says ``blocks`` fall, the highest of them first."""
    first = max(blocks, key=lambda k: (s.heights[k], -k)) if blocks else None
    return s.falling(blocks), set(blocks), first


def mask_scores(scenes: Sequence[MaskScene], threshold: float = THRESHOLD) -> dict[str, Any]:
    """The fall-mask metrics of a model on unstable test scenes, beside baselines.

    ``mask_iou``: mean over scenes of the IoU of the predicted mask (p >= ``threshold``) with
    the true fall mask (:func:`fall_mask`), with a normal 95% CI. ``block_accuracy``: over every
    block seen in a scene's block mask, a block judged to fall when the mean probability over its
    pixels is above ``threshold``, scored against ``moved`` (Wilson CI). ``first_block_accuracy``:
    of the blocks judged to fall, the one seen highest in the picture (none judged to fall: the
    block with the highest mean probability), against the block(s) that first moved. Baselines:
    ``top_block`` (the highest block(s) fall, the highest first) and, on the scenes the analytic
    judge can judge, ``critical_stack`` (its critical sub-stack falls, the highest of its blocks
    first), with the model scored on those same scenes beside it.
    """
    out: dict[str, Any] = {
        "scenes": len(scenes),
        "threshold": threshold,
        "model": _judge_scores(scenes, lambda s: _model_answer(s, threshold)),
        "top_block": _judge_scores(scenes, lambda s: _blocks_answer(s, top_blocks(s.heights))),
    }
    judged = [s for s in scenes if s.critical is not None]
    out["critical_stack"] = {
        "scenes": len(judged),
        "baseline": _judge_scores(judged, lambda s: _blocks_answer(s, list(s.critical or ()))),
        "model": _judge_scores(judged, lambda s: _model_answer(s, threshold)),
    }
    return out


# --- which block falls first -------------------------------------------------------------------


def top_block(scene: Any) -> int:
    """The "top block falls" baseline as one block of a :class:`teeter.scene.tower.Scene`: the first of
    its :func:`top_blocks` (the highest by centre height, ties to the lower index)."""
    return top_blocks([float(b.position[2]) for b in scene.blocks])[0]


def first_block_accuracy(
    predicted_block: Sequence[int | None], first_blocks: Sequence[Sequence[int]]
) -> dict[str, Any]:
    """How often ``predicted_block`` (one block index per item, None or -1 for no block) is one of
    the item's ``first_blocks`` (:func:`~teeter.physics.simulation.first_moved`): ``{"n", "correct",
    "accuracy", "ci95"}``
    with the Wilson 95% interval. Items without a first block (a tower that stands) cannot be
    scored and are refused."""
    if len(predicted_block) != len(first_blocks):
        raise ScoringError(
            f"{len(predicted_block)} predicted blocks for {len(first_blocks)} items; give one per item"
        )
    if any(len(f) == 0 for f in first_blocks):
        raise ScoringError("an item has no first block (a tower that stands); score unstable towers only")
    correct = sum(
        p is not None and int(p) >= 0 and int(p) in set(f)
        for p, f in zip(predicted_block, first_blocks, strict=True)
    )
    return {"correct": int(correct), **_proportion(int(correct), len(first_blocks))}
