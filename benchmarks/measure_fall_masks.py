"""Fall masks at the paper's data size (issue 12): a `--target both` run beside a `--target label`
run of the same recipe on the same data, summarised into one JSON file.

    python benchmarks/measure_fall_masks.py --label RUN_LABEL --both RUN_BOTH \
        --json docs/results/fall-masks-cpu.json --command "..." --command "..."

Reads each run's eval.json, predictions.csv, config.json and metrics.csv (nothing is trained or
evaluated here) and writes the headline keys (`mask_iou`, `baseline_mask_iou`, `accuracy`,
`label_only_accuracy`, `first_block_accuracy`) with their n and 95% CIs, the baselines, a paired
comparison of the two runs' binary answers on the same test scenes (exact McNemar test on the
scenes where they disagree), and the set-up both runs share.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import pandas as pd
from scipy.stats import binomtest

from teeter.base.files import atomic_write
from teeter.data.dataset import load_card
from teeter.judge.scoring import judged_to_fall


def _run(path: Path) -> dict[str, Any]:
    config = json.loads((path / "config.json").read_text())
    metrics = pd.read_csv(path / "metrics.csv")
    return {
        "eval": json.loads((path / "eval.json").read_text()),
        "predictions": pd.read_csv(path / "predictions.csv"),
        "config": config,
        "epoch_seconds": metrics["seconds"].tolist(),
    }


def _paired(label: pd.DataFrame, both: pd.DataFrame) -> dict[str, Any]:
    """Exact McNemar test of the two runs' answers on the same test scenes."""
    merged = label.merge(both, on="scene_id", suffixes=("_label", "_both"))
    falls = ~merged["stable_label"].astype(bool)
    right_label = judged_to_fall(merged["p_fall_label"]) == falls
    right_both = judged_to_fall(merged["p_fall_both"]) == falls
    only_label, only_both = int((right_label & ~right_both).sum()), int((right_both & ~right_label).sum())
    p = binomtest(only_both, only_label + only_both).pvalue if only_label + only_both else 1.0
    return {
        "n": len(merged),
        "right_only_label_only_model": only_label,
        "right_only_both_model": only_both,
        "mcnemar_exact_p": float(p),
        "accuracy_difference": float(right_both.mean() - right_label.mean()),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--label", required=True, type=Path, help="run folder of teeter train --target label")
    ap.add_argument("--both", required=True, type=Path, help="run folder of teeter train --target both")
    ap.add_argument("--json", required=True, type=Path, help="where to write the summary")
    ap.add_argument("--command", action="append", default=[], help="a command that made the runs (repeat)")
    ap.add_argument("--note", action="append", default=[], help="a note to keep with the numbers (repeat)")
    args = ap.parse_args()

    label, both = _run(args.label), _run(args.both)
    masks = both["eval"]["masks"]
    model, top, crit = masks["model"], masks["top_block"], masks["critical_stack"]["baseline"]
    cfg = both["config"]["config"]
    shared = {
        k: v for k, v in cfg.items() if k not in ("out", "target") and label["config"]["config"].get(k) == v
    }
    card = load_card(cfg["data"])
    params = card["parameters"]
    summary = {
        "mask_iou": model["mask_iou"]["mean"],
        "mask_iou_ci95": model["mask_iou"]["ci95"],
        "baseline_mask_iou": top["mask_iou"]["mean"],
        "baseline_mask_iou_ci95": top["mask_iou"]["ci95"],
        "baseline": "top block falls: the highest block(s) by centre height (within 1 mm)",
        "critical_stack_mask_iou": crit["mask_iou"]["mean"],
        "critical_stack_scenes": masks["critical_stack"]["scenes"],
        "mask_scenes": masks["scenes"],
        "accuracy": both["eval"]["pooled"]["accuracy"],
        "accuracy_ci95": both["eval"]["pooled"]["ci95"],
        "label_only_accuracy": label["eval"]["pooled"]["accuracy"],
        "label_only_accuracy_ci95": label["eval"]["pooled"]["ci95"],
        "n": both["eval"]["pooled"]["n"],
        "roc_auc": both["eval"]["pooled"]["roc_auc"],
        "label_only_roc_auc": label["eval"]["pooled"]["roc_auc"],
        "majority_accuracy": both["eval"]["pooled"]["majority_accuracy"],
        "first_block_accuracy": model["first_block_accuracy"]["accuracy"],
        "first_block_accuracy_ci95": model["first_block_accuracy"]["ci95"],
        "first_block_n": model["first_block_accuracy"]["n"],
        "baseline_first_block_accuracy": top["first_block_accuracy"]["accuracy"],
        "block_accuracy": model["block_accuracy"]["accuracy"],
        "block_accuracy_ci95": model["block_accuracy"]["ci95"],
        "block_n": model["block_accuracy"]["n"],
        "baseline_block_accuracy": top["block_accuracy"]["accuracy"],
        "paired": _paired(label["predictions"], both["predictions"]),
        "masks": masks,
        "best_epoch": {"both": both["eval"]["best_epoch"], "label": label["eval"]["best_epoch"]},
        "train_seconds": {
            "both": both["eval"].get("train_seconds"),
            "label": label["eval"].get("train_seconds"),
        },
        "epoch_seconds": {"both": both["epoch_seconds"], "label": label["epoch_seconds"]},
        "parameters": {
            "both": both["config"]["model_info"]["parameters"],
            "label": label["config"]["model_info"]["parameters"],
        },
        "set-up": {
            "data": cfg["data"],
            "data_command": card.get("command"),
            "rerendered_from": card.get("rerendered_from"),
            "sampler": params.get("sampler"),
            "balanced": params.get("balanced"),
            "camera": params.get("camera"),
            "picture_size": params.get("size"),
            "groups": len(params.get("groups", [])),
            "per_group": params.get("per_group"),
            "counts": both["config"]["counts"],
            "pretrained": both["config"]["pretrained"],
            "device": both["config"]["device"],
            "threads": both["config"]["threads"],
            "training": shared,
            "versions": both["config"]["versions"],
        },
        "commands": args.command,
        "notes": args.note,
    }
    atomic_write(args.json, (json.dumps(summary, indent=2) + "\n").encode())
    print(json.dumps({k: summary[k] for k in list(summary)[:16]}, indent=1))


if __name__ == "__main__":
    main()
