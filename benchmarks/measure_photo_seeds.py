"""The `photo` recipe over several seeds, their ensemble, and a fine-tune on photos, each scored out
of fold on a photo folder (docs/real.md, issue 22).

Each seed trains the shipped recipe (towernet from scratch, 64 px, 20 epochs, ``--mirror flip``) on
one randomized cube dataset; the seed sets the initial weights, the validation split and the batch
order. Every run, and their ensemble (the mean of the members' p_fall), is scored on the photos
plainly and with the threshold chosen out of fold; a single member is picked out of fold
(``teeter.experiments.photo_folds``); each ``--finetune`` model is fine-tuned on k - 1 folds and
scored on the last. The data is the photo data's recipe, labelled by MuJoCo with the early exit;
PHOTO_SINGLE is the single towernet shipped as `photo` before the ensemble
(`git show e147427:src/teeter/learn/checkpoints/photo.pt > PHOTO_SINGLE`):

    teeter generate --out DATA --groups cubes --per-group 700 --size 96 --nudges 0 --seed 0 \\
        --allow-reserved-seed --split legacy --engine mujoco --early-exit --no-mask --workers 2
    nice -n 15 python3 benchmarks/measure_photo_seeds.py --data DATA --work WORK \\
        --photos ../shared/real/lerer-photos --finetune PHOTO_SINGLE --finetune WORK/s0 \\
        --out docs/results/photo-seeds-cpu.json
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

RECIPE: dict[str, Any] = {"size": 64, "epochs": 20, "mirror": "flip"}
"""The shipped photo recipe (checkpoints.json's `photo` commands), over the TrainConfig defaults."""


def train(data: str, out: Path, seed: int) -> dict[str, Any]:
    from teeter.learn.training import TrainConfig, train_and_evaluate

    cfg = TrainConfig(data=data, out=str(out), seed=seed, threads=1, **RECIPE)
    t0 = time.time()
    ev = train_and_evaluate(cfg, resume=(out / "config.json").exists(), progress=False)
    seconds = pd.read_csv(out / "metrics.csv")["seconds"].sum()
    return {
        "seed": seed,
        "best_epoch": ev.get("best_epoch"),
        "val_accuracy": ev["best_val_accuracy"],
        "rendered_test": {k: ev["pooled"][k] for k in ("accuracy", "n", "ci95", "roc_auc")},
        "train_seconds": round(float(seconds), 1),
        "wall_seconds_this_call": round(time.time() - t0, 1),
    }


def spread(values: list[float]) -> dict[str, float]:
    a = np.asarray(values, dtype=float)
    return {"mean": float(a.mean()), "sd": float(a.std(ddof=1)), "min": float(a.min()), "max": float(a.max())}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", required=True, help="the randomized cube dataset")
    p.add_argument("--work", required=True, help="folder for the runs, the ensemble and the scores")
    p.add_argument("--photos", required=True, help="photo folder (../shared/real/lerer-photos)")
    p.add_argument("--seeds", default="0,1,2,3,4", help="training seeds, comma-separated")
    p.add_argument("--folds", type=int, default=5)
    p.add_argument(
        "--finetune",
        action="append",
        default=[],
        help="a model (one network) fine-tuned on the photos out of fold; repeat for more",
    )
    p.add_argument("--out", required=True, help="results JSON")
    args = p.parse_args()

    from teeter.base.json_files import MadeBy, write_results
    from teeter.experiments.photo_folds import cross_validate, finetune_out_of_fold, out_of_fold_pick
    from teeter.learn.inference import write_ensemble

    work = Path(args.work)
    seeds = [int(s) for s in args.seeds.split(",")]
    runs = [train(args.data, work / f"s{s}", s) for s in seeds]
    members = [work / f"s{s}" for s in seeds]
    ensemble = work / "ensemble"
    write_ensemble(ensemble, [m / "best.pt" for m in members])
    t0 = time.time()
    cv = cross_validate([*members, ensemble], args.photos, work / "cv", folds=args.folds, gallery=4)
    table = pd.read_csv(work / "cv" / "folds.csv")
    falls, fold = table["falls"].to_numpy(), table["fold"].to_numpy()
    names = list(cv["models"])
    member_names, ensemble_name = names[:-1], names[-1]
    pick = out_of_fold_pick({m: table[f"p_fall {m}"].to_numpy() for m in member_names}, falls, fold)
    for run, name in zip(runs, member_names, strict=True):
        run["photos"] = cv["models"][name]["plain"]
        run["photos_threshold_out_of_fold"] = cv["models"][name]["threshold"]
    ens = cv["models"][ensemble_name]
    numbers: dict[str, Any] = {
        "recipe": RECIPE,
        "data": args.data,
        "folds": cv["folds"],
        "seeds": runs,
        "photo_spread": spread([r["photos"]["accuracy"] for r in runs]),
        "rendered_test_spread": spread([r["rendered_test"]["accuracy"] for r in runs]),
        "ensemble": {
            "members": [str(m / "best.pt") for m in members],
            "bytes": sum((m / "best.pt").stat().st_size for m in members),
            "plain": ens["plain"],
            "threshold_out_of_fold": ens["threshold"],
        },
        "member_picked_out_of_fold": pick,
        "score_seconds": round(time.time() - t0, 1),
    }
    numbers["finetune"] = []
    for i, model in enumerate(args.finetune):
        t1 = time.time()
        ft = finetune_out_of_fold(model, args.photos, work / f"finetune-{i}", folds=args.folds)
        numbers["finetune"].append(
            {
                "model": model,
                **{k: ft[k] for k in ("accuracy", "correct", "n", "ci95", "mean_over_folds", "plain")},
                "folds": [{k: f[k] for k in ("fold", "n", "correct", "accuracy")} for f in ft["folds"]],
                "parameters": ft["parameters"],
                "seconds": round(time.time() - t1, 1),
            }
        )
    given = [(k, v) for k, v in vars(args).items() if k != "finetune"] + [
        ("finetune", m) for m in args.finetune
    ]
    command = "python3 benchmarks/measure_photo_seeds.py " + " ".join(f"--{k} {v}" for k, v in given)
    made = MadeBy.now(command, vars(args), "numpy", "torch")
    write_results(args.out, numbers, made)
    fine = numbers["finetune"]
    each = ", ".join(f"{100 * r['photos']['accuracy']:.0f}%" for r in runs)
    print(
        f"seeds {seeds}: photos {each}; "
        f"ensemble {100 * ens['plain']['accuracy']:.1f}%; member picked out of fold "
        f"{100 * pick['accuracy']:.1f}%"
        + "".join(f"; {f['model']} fine-tuned out of fold {100 * f['accuracy']:.1f}%" for f in fine)
    )


if __name__ == "__main__":
    main()
