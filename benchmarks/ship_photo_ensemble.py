"""Ship the five-seed ensemble of the photo recipe as the `photo` checkpoint (docs/real.md, issue 22).

Run after benchmarks/measure_photo_seeds.py, whose runs WORK/s0 ... WORK/s4 it combines: one
checkpoint file holding the members (``teeter.learn.inference.save_ensemble``) in a run folder of
its own (WORK/ship: the members' training half as splits.json, the first member's config with
every seed, every member's epochs as metrics.csv), scored on the rendered test half
(``teeter.learn.training.evaluate``) and on the photos (``evaluate_photos``, once), then added to
the package's registry by ``teeter.learn.checkpoints.ship``:

    nice -n 15 python3 benchmarks/ship_photo_ensemble.py --data DATA --work WORK \\
        --photos ../shared/real/lerer-photos --registry src/teeter/learn/checkpoints
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import pandas as pd

GENERATE = (
    "teeter generate --out DATA --groups cubes --per-group 700 --size 96 --nudges 0 --seed 0 "
    "--allow-reserved-seed --split legacy --engine mujoco --early-exit --no-mask"
)
TRAIN = "teeter train --data DATA --out RUN{seed} --epochs 20 --size 64 --mirror flip --seed {seed}"


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", required=True)
    p.add_argument("--work", required=True, help="the folder holding s0 ... s4")
    p.add_argument("--photos", required=True)
    p.add_argument("--seeds", default="0,1,2,3,4")
    p.add_argument("--registry", required=True, help="the checkpoint folder to ship into")
    args = p.parse_args()

    from teeter.base.json_files import write_json
    from teeter.experiments.real import evaluate_photos
    from teeter.learn.checkpoints import ship
    from teeter.learn.inference import save_ensemble
    from teeter.learn.training import evaluate

    work = Path(args.work)
    seeds = [int(s) for s in args.seeds.split(",")]
    members = [work / f"s{s}" for s in seeds]
    run = work / "ship"
    run.mkdir(parents=True, exist_ok=True)
    save_ensemble([m / "best.pt" for m in members], run / "best.pt")
    first = json.loads((members[0] / "config.json").read_text())
    first["config"] = {**first["config"], "seed": seeds, "out": str(run)}
    write_json(run / "config.json", first)
    splits = [json.loads((m / "splits.json").read_text()) for m in members]
    fit = sorted({s for sp in splits for s in sp["fit"]})
    validation = sorted({s for sp in splits for s in sp["validation"]} - set(fit))
    digests = sorted({d for sp in splits for d in sp["digests"]})
    write_json(run / "splits.json", {"fit": fit, "validation": validation, "digests": digests})
    epochs = [pd.read_csv(m / "metrics.csv").assign(seed=s) for m, s in zip(members, seeds, strict=True)]
    pd.concat(epochs, ignore_index=True).to_csv(run / "metrics.csv", index=False)  # train_seconds: their sum
    ev = evaluate(run, args.data, device="cpu")
    real = evaluate_photos(run, args.photos, work / "ship-real", gallery=8)
    photos = {k: real[k] for k in ("accuracy", "n", "ci95", "balanced_accuracy", "roc_auc", "confusion")}
    photos["kappa_human_majority"] = real["kappa_human_majority"]
    photos["measured"] = (
        "the 100 shared photographs (../shared/real/lerer-photos: Lerer, Gross and Fergus 2016's photos "
        "with the subset and answers of Schulze Buschoff, Akata, Bethge and Schulz 2025), scored once with "
        "teeter experiment real; the ensemble and its recipe involve no choice made on the photos (the "
        "seeds are all five trained, none picked), so this is also its out-of-fold score; Wilson 95% CI"
    )
    trained_on = (
        f"the cube family (2C, 3C, 4C: towers of 2-4 painted 10 cm cubes after Lerer et al. 2016) x 700 "
        f"scenes (350 train / 350 test per group, balanced 50/50), every domain-randomization factor on, "
        f"rendered at 96 px in the cloth style and seen at 64 px, labelled by MuJoCo with the Bullet "
        f"referee and the early exit; {len(seeds)} towernets trained on it with seeds "
        f"{', '.join(map(str, seeds))} and answering together (the mean of their p_fall)"
    )
    notes = (
        f"an ensemble of {len(seeds)} towernets from scratch (no ImageNet weights), the photo recipe (20 "
        "epochs, 64 px, --mirror flip, the default TrainConfig otherwise) with training seeds "
        f"{', '.join(map(str, seeds))}, each its best epoch by validation accuracy on its own 10% of the "
        "training half; p_fall is the mean of the members' (teeter.learn.inference.EnsembleNet), the five "
        "best.pt combined into one file by teeter.learn.inference.save_ensemble "
        "(benchmarks/ship_photo_ensemble.py). Shipped because it beat a single member picked out of fold "
        "on the photos (docs/real.md#out-of-fold-scores). The data took 82 s to generate; the seed-0 member "
        "is byte for byte the model teeter reproduce --preset photo made on 2026-12-21 from Bullet's labels. "
        "Trained on renders only: for photos, a tower of 2-4 cubes standing near the middle of a square "
        "picture, camera slightly above, as in docs/real.md."
    )
    entry = ship(
        run,
        "photo",
        trained_on=trained_on,
        commands=[GENERATE, *(TRAIN.format(seed=s) for s in seeds)],
        notes=notes,
        registry=args.registry,
        photos=photos,
    )
    print(
        f"shipped {entry.name}: {entry.path} ({entry.path.stat().st_size} bytes); rendered test "
        f"{100 * ev['pooled']['accuracy']:.1f}%, photos {100 * real['accuracy']:.1f}%"
    )


if __name__ == "__main__":
    main()
