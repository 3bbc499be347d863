"""The `photo` checkpoint's recipes and the randomization ablation, measured (docs/real.md).

Each recipe is a towernet training from scratch on a randomized cube dataset; the recipe is chosen
by its validation accuracy, carved from the rendered training half (never by the photos). Every run
is then scored once on the photo folder with ``teeter.experiments.real.evaluate_photos`` (the shared folder is
``../shared/real/lerer-photos``: Lerer, Gross & Fergus 2016's photographs with the answers Schulze
Buschoff et al. 2025 collected). The ablation trains the chosen recipe on re-renders of the same
towers under less randomization (``teeter render DATA --out DIR --randomize SPEC``), so the towers
and labels are the same and only the pictures differ.

    nice -n 15 python3 benchmarks/measure_photo.py --data /tmp/cubes/full \\
        --ablation none=/tmp/cubes/none --ablation all,-colour,-light=/tmp/cubes/nocl \\
        --photos ../shared/real/lerer-photos --work /tmp/cubes/runs --out docs/results/photo-cpu.json
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

RECIPES: dict[str, dict[str, Any]] = {
    "64px-20ep": {"size": 64, "epochs": 20},
    "64px-20ep-wd1e-3": {"size": 64, "epochs": 20, "weight_decay": 1e-3},
}
"""The recipes tried, each over the TrainConfig defaults (towernet, from scratch, mirror, seed 0)."""


def run(data: str, out: Path, settings: dict[str, Any], photos: str) -> dict[str, Any]:
    from teeter.experiments.real import evaluate_photos
    from teeter.learn.training import TrainConfig, train_and_evaluate

    cfg = TrainConfig(data=data, out=str(out), threads=1, **settings)
    t0 = time.time()
    ev = train_and_evaluate(cfg, resume=(out / "config.json").exists(), progress=False)
    seconds = time.time() - t0
    real = evaluate_photos(out, photos, out / "real", gallery=8)
    return {
        "data": data,
        "settings": settings,
        "best_epoch": ev.get("best_epoch"),
        "val_accuracy": ev["best_val_accuracy"],
        "rendered_test": {k: ev["pooled"][k] for k in ("accuracy", "n", "ci95", "roc_auc")},
        "photos": {k: real[k] for k in ("accuracy", "n", "ci95", "balanced_accuracy", "roc_auc")},
        "kappa_human_majority": real["kappa_human_majority"],
        "seconds": round(seconds, 1),
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument(
        "--data", required=True, help="the randomized cube dataset (teeter generate --groups cubes)"
    )
    p.add_argument(
        "--ablation", action="append", default=[], help="SPEC=DIR: a re-render under --randomize SPEC"
    )
    p.add_argument("--photos", required=True, help="photo folder (../shared/real/lerer-photos)")
    p.add_argument("--work", required=True, help="folder for the runs")
    p.add_argument("--out", required=True, help="JSON to write")
    p.add_argument("--recipes", default=",".join(RECIPES), help="recipes to run (default all)")
    args = p.parse_args()
    from teeter import versions

    work = Path(args.work)
    recipes = {
        name: run(args.data, work / name, RECIPES[name], args.photos) for name in args.recipes.split(",")
    }
    chosen = max(recipes, key=lambda n: recipes[n]["val_accuracy"])  # a tie goes to the first listed
    ablation = {"all": recipes[chosen]}
    for item in args.ablation:
        spec, _, folder = item.partition("=")
        ablation[spec] = run(
            folder, work / f"ablation-{spec.replace(',', '_')}", RECIPES[chosen], args.photos
        )
    result = {
        "what": "towernet from scratch on randomized cube renders; recipe chosen by validation accuracy "
        "(rendered), each run scored once on the photos",
        "photos": args.photos,
        "recipes": recipes,
        "chosen": chosen,
        "ablation": ablation,
        "versions": versions("torch", "numpy"),
    }
    Path(args.out).write_text(json.dumps(result, indent=2) + "\n")
    for name, r in {**recipes, **{f"ablation {k}": v for k, v in ablation.items()}}.items():
        print(
            f"{name}: val {100 * r['val_accuracy']:.1f}%, "
            f"rendered test {100 * r['rendered_test']['accuracy']:.1f}%, "
            f"photos {100 * r['photos']['accuracy']:.1f}% {r['photos']['ci95']}, {r['seconds']} s"
        )


if __name__ == "__main__":
    main()
