"""Mirror augmentation, chosen on validation (issue 26 point 5): train the same recipe with each
``TrainConfig.mirror`` (off, flip, render) and several seeds on one dataset's training half and
compare their validation accuracy; the test half is never read.

    python benchmarks/measure_mirror.py --data DATA --out RUNS --epochs 8 --seeds 0 1 \
        --json docs/results/mirror-cpu.json

Each run is ``teeter train --data DATA --out RUNS/<mode>-s<seed> --epochs E --seed S --mirror
MODE`` (one torch thread; ``--parallel`` runs at once). Reported per mode: each seed's best
validation accuracy (the epoch ``best.pt`` keeps) and last-epoch validation accuracy, their means,
and, pooled over seeds, an exact McNemar test of each mode against ``off`` on the same validation
pictures (the last epoch's answers, recomputed from the runs' ``last.pt``).
"""

from __future__ import annotations

import argparse
import json
from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from teeter import versions
from teeter.base.files import atomic_write
from teeter.judge.scoring import mcnemar
from teeter.learn.training import MIRRORS, TrainConfig, train


def _train(cfg: TrainConfig) -> str:
    train(cfg, progress=False, resume=(Path(cfg.out) / "last.pt").exists())
    return cfg.out


def _validation_answers(run: Path, data: str) -> tuple[list[str], np.ndarray, np.ndarray]:
    """The last epoch's answers on the run's validation pictures: (scene ids, falls, judged falls)."""
    import torch

    from teeter.data.dataset import load_index
    from teeter.learn.feeds import labels_fall, load_images
    from teeter.learn.models import build_model
    from teeter.learn.training import predict_tensor

    ids = json.loads((run / "splits.json").read_text())["validation"]
    ckpt = torch.load(run / "last.pt", map_location="cpu", weights_only=True)
    cfg = ckpt["config"]
    net, _ = build_model(cfg["model"], False, cfg["target"])
    net.load_state_dict(ckpt["model_state"])
    index = load_index(data).set_index("scene_id").loc[ids].reset_index()
    p = predict_tensor(net, load_images(data, index, cfg["size"]), torch.device("cpu"))
    return ids, labels_fall(index).numpy().astype(bool), p >= 0.5


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", required=True)
    ap.add_argument("--out", required=True)
    ap.add_argument("--epochs", type=int, default=8)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    ap.add_argument("--modes", nargs="+", default=list(MIRRORS))
    ap.add_argument("--size", type=int, default=64)
    ap.add_argument("--val-fraction", type=float, default=0.1)
    ap.add_argument("--parallel", type=int, default=2)
    ap.add_argument("--json", required=True)
    args = ap.parse_args()
    base = TrainConfig(
        data=args.data, out="", epochs=args.epochs, size=args.size, val_fraction=args.val_fraction, threads=1
    )
    configs = [
        replace(base, out=str(Path(args.out) / f"{m}-s{s}"), mirror=m, seed=s)
        for m in args.modes
        for s in args.seeds
    ]
    # the rendered twins are cached beside the pictures: make them once before the parallel runs
    first = next((c for c in configs if c.mirror == "render"), None)
    if first is not None:
        _train(replace(first, epochs=1, out=str(Path(args.out) / "warm-render-cache")))
    with ProcessPoolExecutor(args.parallel) as pool:
        list(pool.map(_train, configs))
    rows: dict[str, Any] = {}
    answers: dict[str, np.ndarray] = {}
    for m in args.modes:
        best, last, right = [], [], []
        for s in args.seeds:
            run = Path(args.out) / f"{m}-s{s}"
            metrics = pd.read_csv(run / "metrics.csv")
            best.append(float(metrics["val_accuracy"].max()))
            last.append(float(metrics["val_accuracy"].iloc[-1]))
            _, falls, judged = _validation_answers(run, args.data)
            right.append(falls == judged)
        answers[m] = np.concatenate(right)  # seed by seed: the same pictures for every mode
        rows[m] = {
            "best_val_accuracy": best,
            "last_val_accuracy": last,
            "mean_best_val_accuracy": float(np.mean(best)),
            "mean_last_val_accuracy": float(np.mean(last)),
            "validation_pictures_per_run": int(len(right[0])),
        }
    for m in args.modes:
        if m != "off" and "off" in answers:
            rows[m]["vs_off_last_epoch"] = mcnemar(answers[m], answers["off"])
    record = {
        "what": "validation accuracy by mirror augmentation, same data, recipe and seeds; test half unread",
        "data": args.data,
        "epochs": args.epochs,
        "seeds": args.seeds,
        "size": args.size,
        "val_fraction": args.val_fraction,
        "modes": rows,
        "command": "python benchmarks/measure_mirror.py "
        + " ".join(
            f"--{k.replace('_', '-')} {' '.join(map(str, v)) if isinstance(v, list) else v}"
            for k, v in vars(args).items()
        ),
        "versions": versions("torch"),
    }
    atomic_write(Path(args.json), (json.dumps(record, indent=2) + "\n").encode())
    for m, r in rows.items():
        print(m, r)


if __name__ == "__main__":
    main()
