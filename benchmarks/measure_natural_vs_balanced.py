"""Natural against balanced paper-sampler data: the generalization experiment's cells per dataset
and seed, and every model scored on both test sets, paired by exact McNemar on the same towers.

Each dataset has its own test towers and base rates, so its cells are read against their own
constant predictor; the cross-scoring puts the two datasets' models on one test set (each run's
best checkpoint through :func:`teeter.learn.training.evaluate`, on a copy of the run folder so the
experiment's own predictions stay as written) so that the same towers judge both.

    python benchmarks/measure_natural_vs_balanced.py \
        --dataset natural=DATA_N:EXP_N0,EXP_N1,EXP_N2 --dataset balanced=DATA_B:EXP_B0,EXP_B1,EXP_B2 \
        --seeds 0,1,2 --command "teeter generate ..." --json docs/results/natural-vs-balanced-250-cpu.json
"""

from __future__ import annotations

import argparse
import itertools
import json
import shutil
import tempfile
from pathlib import Path
from typing import Any

import pandas as pd

from teeter.base.files import atomic_write
from teeter.data.dataset import load_card
from teeter.experiments.cells import cell, significance
from teeter.judge.scoring import mcnemar, score_predictions
from teeter.learn.training import evaluate

SPREAD = ("mean_accuracy", "mean_majority_accuracy", "mean_balanced_accuracy", "above_constant")
"""The summaries given as mean, min and max over the seeds."""


def summary(cells: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """Means over the cells of accuracy, the constant predictor and balanced accuracy, and the
    counts against the constant predictor."""
    cs = list(cells.values())
    sig = significance(cs)
    return {
        "cells": len(cs),
        "mean_accuracy": sum(c["accuracy"] for c in cs) / len(cs),
        "mean_majority_accuracy": sum(c["majority_accuracy"] for c in cs) / len(cs),
        "mean_balanced_accuracy": sum(c["balanced_accuracy"] for c in cs) / len(cs),
        "above_constant": sig.above,
        "significantly_above": sig.significantly_above,
        "significantly_below": sig.significantly_below,
    }


def spread(values: list[float]) -> dict[str, float]:
    """Mean, min and max over the seeds."""
    return {"mean": sum(values) / len(values), "min": min(values), "max": max(values)}


def predictions_on(run: Path, data: str) -> pd.DataFrame:
    """``run``'s best checkpoint on ``data``'s test split, one row per scene, sorted by scene_id."""
    with tempfile.TemporaryDirectory() as tmp:
        copy = Path(tmp) / "run"
        shutil.copytree(run, copy)
        evaluate(copy, data, threads=1)
        preds = pd.read_csv(copy / "predictions.csv")
    return preds.sort_values("scene_id", ignore_index=True)


def right(preds: pd.DataFrame) -> pd.Series:
    """Whether each answer (falls when p_fall >= 0.5) is the label."""
    return (preds["p_fall"] >= 0.5) == ~preds["stable"].astype(bool)


def paired(a: pd.DataFrame, b: pd.DataFrame) -> dict[str, Any]:
    """Exact McNemar of ``a`` against ``b`` on the same test scenes, pooled and per group."""
    if not a["scene_id"].equals(b["scene_id"]):
        raise SystemExit("the two prediction sets are not on the same test scenes")
    ra, rb = right(a), right(b)
    out = {"pooled": mcnemar(ra, rb), "groups": {}}
    for g in dict.fromkeys(a["group"]):
        m = (a["group"] == g).to_numpy()
        out["groups"][g] = mcnemar(ra[m], rb[m])
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument(
        "--dataset", action="append", required=True, help="NAME=DATA:EXP,EXP,... (one EXP a seed)"
    )
    ap.add_argument("--seeds", required=True, help="the seeds of the EXPs, in order")
    ap.add_argument("--set-up", default="")
    ap.add_argument("--command", action="append", default=[])
    ap.add_argument("--json", required=True)
    args = ap.parse_args()
    seeds = [int(s) for s in args.seeds.split(",")]
    sets: dict[str, tuple[str, list[Path]]] = {}
    for spec in args.dataset:
        name, rest = spec.split("=", 1)
        data, exps = rest.split(":", 1)
        sets[name] = (data, [Path(e) for e in exps.split(",")])

    record: dict[str, Any] = {"set-up": args.set_up, "commands": args.command, "seeds": seeds, "datasets": {}}
    runs: dict[tuple[str, int], Path] = {}
    for name, (data, exps) in sets.items():
        card = load_card(data)
        per_seed = {}
        for seed, exp in zip(seeds, exps, strict=True):
            res = json.loads((exp / "general" / "results.json").read_text())
            per_seed[str(seed)] = {
                "general": res["cells"],
                "general_pooled": res.get("pooled"),
                "summary": summary(res["cells"]),
                "train_seconds": {r: v["seconds"] for r, v in res["runs"].items()},
                "best_epoch": {r: v.get("best_epoch") for r, v in res["runs"].items()},
            }
            runs[name, seed] = exp / "general" / "runs" / "all"
        record["datasets"][name] = {
            "data": data,
            "data_card": card["counts"],
            "candidates": sum(g["candidates"] for g in card["groups"].values()),
            "generate_seconds": card.get("seconds_last_run"),
            "group_stable_rates": {g: v["natural_stable_rate"] for g, v in card["groups"].items()},
            "data_parameters": {
                k: card["parameters"].get(k) for k in ("seed", "split", "sampler", "balanced", "size")
            },
            "seeds": per_seed,
            "over_seeds": {k: spread([s["summary"][k] for s in per_seed.values()]) for k in SPREAD},
        }

    # Every model on every test set; then the pairs on the same towers.
    preds = {(m, s, t): predictions_on(runs[m, s], sets[t][0]) for (m, s) in runs for t in sets}
    cross: dict[str, Any] = {}
    for t in sets:
        on = cross[t] = {"scored": {}, "paired": {}, "seed_pairs": {}}
        for m, s in runs:
            scores = score_predictions(preds[m, s, t])
            cells = {g: cell(v) for g, v in scores["groups"].items()}
            on["scored"][f"{m}-seed{s}"] = {
                "cells": cells,
                "pooled": cell(scores["pooled"]),
                "summary": summary(cells),
            }
        on["over_seeds"] = {
            m: {k: spread([on["scored"][f"{m}-seed{s}"]["summary"][k] for s in seeds]) for k in SPREAD}
            for m in sets
        }
        for a, b in itertools.combinations(sets, 2):
            on["paired"][f"{a}-vs-{b}"] = {str(s): paired(preds[a, s, t], preds[b, s, t]) for s in seeds}
        for m in sets:
            on["seed_pairs"][m] = {
                f"{s}-vs-{r}": paired(preds[m, s, t], preds[m, r, t])["pooled"]
                for s, r in itertools.combinations(seeds, 2)
            }
    record["cross_scoring"] = cross
    atomic_write(Path(args.json), (json.dumps(record, indent=1) + "\n").encode())


if __name__ == "__main__":
    main()
