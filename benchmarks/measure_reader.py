"""The block reader (issue 25) on one dataset's test half, per cell and pooled, beside the constant
predictor, the analytic statics judge on the true geometry and, where given, an end-to-end CNN's
results file on the same dataset: stability from the readings (judged by the noisy observer on
statics) and the readings against the stored geometry (block count, centre and size errors).

    python benchmarks/measure_reader.py --run RUN --data DATA \
        --cnn docs/results/paper-size-paper-sampler-cpu.json \
        --command "teeter train --model reader --data DATA --out RUN --size 64" \
        --json docs/results/reader-paper-size-cpu.json

RUN is a reader's run folder (``teeter train --model reader``); its eval.json is recomputed.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from teeter import versions
from teeter.base.files import atomic_write
from teeter.data.datafolder import load_card, load_index
from teeter.experiments.cells import cell, significance
from teeter.judge.scoring import metrics
from teeter.learn.reader_judge import evaluate_reader
from teeter.physics.statics import analytic_judge
from teeter.scene.tower import scene_from_dict


def means(cells: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """Means over the cells (accuracy, the constant's, balanced accuracy) and the counts against the
    constant predictor."""
    cs = list(cells.values())
    sig = significance(cs)
    return {
        "cells": len(cs),
        "mean_accuracy": float(np.mean([c["accuracy"] for c in cs])),
        "mean_majority_accuracy": float(np.mean([c["majority_accuracy"] for c in cs])),
        "mean_balanced_accuracy": float(np.mean([c["balanced_accuracy"] or 0.5 for c in cs])),
        "above_constant": sig.above,
        "significantly_above": sig.significantly_above,
        "significantly_below": sig.significantly_below,
    }


def truth_judge(data: str, groups: list[str]) -> dict[str, dict[str, Any]]:
    """The analytic statics judge on the true geometry of each test tower, per group."""
    rows = load_index(data).query("split == 'test'")
    out = {}
    for g in groups:
        part = rows[rows["group"] == g]
        falls = [
            not analytic_judge(scene_from_dict(json.loads(s), check=False)).stable for s in part["scene"]
        ]
        out[g] = cell(metrics(part["stable"].astype(bool).to_numpy(), np.array(falls, dtype=float)))
    return out


def validation_cut(run: str, data: str, samples: int | None, workers: int) -> tuple[float, float]:
    """The p_fall cut most accurate on the validation share the reader held out of the training half
    (carved as training carved it, its readings judged as the test half's are), and that accuracy."""
    from concurrent.futures import ProcessPoolExecutor

    from teeter.learn.foldercache import carve_validation, load_images, select_rows
    from teeter.learn.reader import load_reader, read
    from teeter.learn.reader_judge import judged

    record = json.loads((Path(run) / "config.json").read_text())["config"]
    groups = tuple(record["train_groups"]) if record.get("train_groups") else None
    rows = select_rows(load_index(data), groups, "train").reset_index(drop=True)
    _, val = carve_validation(rows, record["val_fraction"], record["seed"])
    net, info = load_reader(run)
    readings = read(net, load_images(data, val, info["size"]))
    keys = list(val["scene_id"])
    with ProcessPoolExecutor(workers) as pool:
        p_fall = np.array(list(pool.map(judged, readings, [info] * len(keys), keys, ["statics"] * len(keys),
                                        [samples] * len(keys), chunksize=32)))  # fmt: skip
    stable = val["stable"].astype(bool).to_numpy()
    cuts = np.round(np.arange(0.05, 0.96, 0.05), 2)
    right = [float(np.mean((p_fall >= c) != stable)) for c in cuts]
    return float(cuts[int(np.argmax(right))]), max(right)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--run", required=True)
    ap.add_argument("--data", required=True)
    ap.add_argument(
        "--cnn", default=None, help="an end-to-end results file on the same data (its general cells)"
    )
    ap.add_argument("--command", action="append", default=[], help="a command that made RUN (repeatable)")
    ap.add_argument("--json", required=True)
    ap.add_argument(
        "--samples", type=int, default=None, help="observer samples per tower (default: the run's)"
    )
    ap.add_argument("--workers", type=int, default=1)
    args = ap.parse_args()

    ev = evaluate_reader(args.run, args.data, samples=args.samples, workers=args.workers)
    groups = list(ev["groups"])
    reader = {g: cell(m) for g, m in ev["groups"].items()}
    cut, val_acc = validation_cut(args.run, args.data, args.samples, args.workers)
    preds = pd.read_csv(Path(args.run) / "predictions.csv")
    at_cut = {
        g: cell(metrics(d["stable"].astype(bool).to_numpy(), (d["p_fall"].to_numpy() >= cut).astype(float)))
        for g, d in preds.groupby("group", sort=False)
    }
    at_cut = {g: at_cut[g] for g in groups}
    truth = truth_judge(args.data, groups)
    record = json.loads((Path(args.run) / "config.json").read_text())
    card = load_card(args.data)
    out: dict[str, Any] = {
        "set-up": (
            f"block reader from scratch at {ev['size']} px (width {record['config']['width']}), trained on "
            f"{args.data}'s training half ({card['parameters']['sampler']} sampler, balanced "
            f"{card['parameters']['balanced']}, camera {card['parameters']['camera']}); readings judged by "
            f"the noisy observer on analytic statics (sigma {ev['sigma']:.4f} m from its validation share, "
            f"{record['config']['samples']} samples); CPU"
        ),
        "commands": args.command,
        "data_card": card.get("command"),
        "data_parameters": card["parameters"],
        "general": reader,
        "general_pooled": means(reader),
        "general_at_validation_cut": {
            "cut": cut,
            "validation_accuracy": val_acc,
            "note": "falls where p_fall >= cut, the cut of 0.05-0.95 most accurate on the reader's own "
            "validation share of the training half (its readings judged the same way)",
            "general": at_cut,
            "general_pooled": means(at_cut),
        },
        "reading": ev["reading"],
        "truth_judge": {"general": truth, "general_pooled": means(truth)},
        "cross_note": "not measured: a reader trained on the simple groups alone (and one on the complex) "
        "is two more trainings of about an hour each on 2 cores",
        "best_epoch": ev["best_epoch"],
        "threshold_and_sigma": {"sigma": ev["sigma"]},
        "history": record.get("history"),
        "versions": versions("torch"),
    }
    if args.cnn:
        cnn = json.loads(Path(args.cnn).read_text())
        out["cnn"] = {"file": args.cnn, "set-up": cnn["set-up"], "general_pooled": means(cnn["general"])}
        out["cnn"]["general"] = {g: cnn["general"][g] for g in groups if g in cnn["general"]}
    atomic_write(Path(args.json), (json.dumps(out, indent=1) + "\n").encode())
    table = pd.DataFrame(
        {
            "n": {g: reader[g]["n"] for g in groups},
            "stable": {g: reader[g]["stable_rate"] for g in groups},
            "constant": {g: reader[g]["majority_accuracy"] for g in groups},
            "reader": {g: reader[g]["accuracy"] for g in groups},
            "reader_bal": {g: reader[g]["balanced_accuracy"] for g in groups},
            "at_cut": {g: at_cut[g]["accuracy"] for g in groups},
            "truth_judge": {g: truth[g]["accuracy"] for g in groups},
            "cnn": {g: out.get("cnn", {}).get("general", {}).get(g, {}).get("accuracy") for g in groups},
            "centre_mm": {g: ev["reading"]["groups"][g]["centre_error_median_mm"] for g in groups},
            "recall": {g: ev["reading"]["groups"][g]["recall"] for g in groups},
        }
    )
    print(table.round(3).to_string())
    print(json.dumps({k: out[k] for k in ("general_pooled",)}, indent=1))


if __name__ == "__main__":
    main()
