"""Accuracy of one training recipe under each camera: the second criterion behind the default camera.

One dataset of the four 4B/6B-3D groups is generated once; every camera re-renders the same scenes
(same labels, same split, only the pictures differ; the camera the data were generated with is used
as generated), and one towernet is trained from scratch on each, pooled over the four groups, with
the same seed. Reported per camera: accuracy on the test halves with its n and Wilson 95% CI,
balanced accuracy, ROC-AUC and the constant predictor, pooled and per group; and, against the
reference camera (teeter's default), the paired difference on the same test scenes with an exact
McNemar test. Resumable: rerun the same command and finished steps are reused.

    nice -n 5 python benchmarks/measure_camera_accuracy.py --out /tmp/cam --per-group 800 \\
        --epochs 30 --workers 2 --json docs/results/camera-3d-cpu.json

Its numbers and what they say are in docs/generation.md#the-camera.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from scipy.stats import binomtest

from teeter import __version__
from teeter.base.files import atomic_write
from teeter.data.dataset import GenerateConfig, generate, load_card
from teeter.data.rerender import rerender
from teeter.experiments import reuse_or_run
from teeter.experiments.results import cell
from teeter.judge.scoring import judged_to_fall, roc_auc
from teeter.learn.training import TrainConfig
from teeter.scene.camera import Camera

GROUPS = ("4B-3D-Uni", "4B-3D-NonUni", "6B-3D-Uni", "6B-3D-NonUni")
CAMERAS = {
    "pitch12": Camera(pitch=12),
    "pitch25": Camera(pitch=25),
    "pitch35": Camera(pitch=35),
    "pitch45": Camera(pitch=45),
    "pitch35-metric": Camera(pitch=35, framing="metric"),
}
REFERENCE = Camera()
"""Each camera is compared, scene by scene, with teeter's default."""


def pictures(out: Path, name: str, camera: Camera, data: Path, workers: int) -> Path:
    """The dataset folder holding the scenes of ``data`` seen through ``camera``."""
    if Camera(**load_card(data)["parameters"]["camera"]) == camera:
        return data
    rerender(data, out / name, camera=camera, workers=workers, progress=False)
    return out / name


def predictions(run: Path) -> pd.DataFrame:
    """A run's test predictions by scene id, with whether each was judged right."""
    p = pd.read_csv(run / "predictions.csv").set_index("scene_id").sort_index()
    p["right"] = judged_to_fall(p["p_fall"]) == ~p["stable"].astype(bool)
    return p


def paired(ref: pd.DataFrame, other: pd.DataFrame, seed: int = 0, draws: int = 2000) -> dict[str, Any]:
    """Other minus reference on the same test scenes: the accuracy difference with its exact
    McNemar test, and the ROC-AUC difference with a paired bootstrap 95% interval."""
    if not ref.index.equals(other.index):
        raise SystemExit("the runs were tested on different scenes")
    a, b = ref["right"].to_numpy(), other["right"].to_numpy()
    only_other, only_ref = int((b & ~a).sum()), int((a & ~b).sum())
    flips = only_other + only_ref
    falls = ~ref["stable"].astype(bool).to_numpy()
    pa, pb = ref["p_fall"].to_numpy(), other["p_fall"].to_numpy()
    rng = np.random.default_rng(seed)
    boot = []
    for _ in range(draws):
        k = rng.integers(0, len(falls), len(falls))
        boot.append(roc_auc(falls[k], pb[k]) - roc_auc(falls[k], pa[k]))
    return {
        "n": len(a),
        "accuracy_difference": (only_other - only_ref) / len(a),
        "only_this_right": only_other,
        "only_reference_right": only_ref,
        "mcnemar_p": float(binomtest(only_other, flips, 0.5).pvalue) if flips else 1.0,
        "roc_auc_difference": roc_auc(falls, pb) - roc_auc(falls, pa),
        "roc_auc_difference_ci95": [float(x) for x in np.percentile(boot, [2.5, 97.5])],
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", required=True, help="work folder: data, re-renders, runs")
    ap.add_argument("--per-group", type=int, default=800)
    ap.add_argument("--size", type=int, default=64)
    ap.add_argument("--sampler", default=GenerateConfig.sampler)
    ap.add_argument("--epochs", type=int, default=30)
    ap.add_argument("--seed", type=int, default=0, help="training seed (the data use seed 0)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--cameras", default=",".join(CAMERAS), help=f"subset of {','.join(CAMERAS)}")
    ap.add_argument("--json", default=None, help="also write the results here")
    args = ap.parse_args(argv)
    out = Path(args.out)
    data = out / "data"
    t0 = time.time()
    config = GenerateConfig(
        groups=GROUPS, per_group=args.per_group, size=args.size, nudges=0, sampler=args.sampler
    )
    generate(data, config, workers=args.workers, progress=False)
    card = load_card(data)
    print(f"data: {card['counts']} in {time.time() - t0:.0f} s", file=sys.stderr)
    cameras: dict[str, Any] = {}
    runs: dict[str, Path] = {}
    for name in args.cameras.split(","):
        camera = CAMERAS[name]
        folder = pictures(out, name, camera, data, args.workers)
        cfg = TrainConfig(
            data=str(folder),
            out=str(out / f"run-{name}-seed{args.seed}"),
            epochs=args.epochs,
            size=args.size,
            seed=args.seed,
            device="cpu",
        )
        ev = reuse_or_run(cfg, progress=False)
        runs[name] = Path(cfg.out)
        groups = {g: cell(ev["groups"][g]) for g in GROUPS}
        cameras[name] = {
            "camera": asdict(camera),
            "pooled": cell(ev["pooled"]),
            "constant_per_group": sum(c["n"] * c["majority_accuracy"] for c in groups.values())
            / sum(c["n"] for c in groups.values()),
            "groups": groups,
            "best_epoch": ev["best_epoch"],
            "train_seconds": ev["train_seconds"],
        }
        c = cameras[name]["pooled"]
        print(f"{name}: accuracy {c['accuracy']:.4f} auc {c['roc_auc']:.4f} n {c['n']}", file=sys.stderr)
    ref = next((n for n, c in CAMERAS.items() if c == REFERENCE and n in runs), None)
    if ref is not None:
        for name, run in runs.items():
            cameras[name]["paired_vs_reference"] = paired(predictions(runs[ref]), predictions(run))
    result = {
        "what": "one towernet per camera, from scratch, pooled over the four 4B/6B-3D groups, same "
        "scenes, labels, split and seed; only the camera differs",
        "command": " ".join(["python", "benchmarks/measure_camera_accuracy.py", *(argv or sys.argv[1:])]),
        "data": {
            "groups": GROUPS,
            "per_group": args.per_group,
            "size": args.size,
            "sampler": card["parameters"]["sampler"],
            "balanced": card["parameters"]["balanced"],
            "train_per_group": {g: v["train"] for g, v in card["groups"].items()},
            "test_per_group": {g: v["test"] for g, v in card["groups"].items()},
        },
        "training": {
            **{
                k: getattr(cfg.resolved(), k)
                for k in ("model", "epochs", "size", "batch_size", "lr", "val_fraction", "seed")
            },
            "pretrained": False,
        },
        "reference": ref,
        "cameras": cameras,
        "seconds_this_call": round(time.time() - t0, 1),
        "machine": f"{platform.machine()}, {os.cpu_count()} cores, load {os.getloadavg()[0]:.1f} at the end",
        "teeter": __version__,
    }
    text = json.dumps(result, indent=2) + "\n"
    if args.json:
        atomic_write(args.json, text.encode())
    print(table(result))
    print()
    print(group_table(result))
    return 0


def table(result: dict[str, Any]) -> str:
    """The Markdown table of docs/generation.md: one row per camera, pooled over the four groups."""
    rows = [
        "| camera | accuracy | 95% CI | n | constant (per group) | balanced acc. | ROC-AUC "
        "| accuracy vs reference (McNemar p) | ROC-AUC vs reference (95% CI) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for name, c in result["cameras"].items():
        p, d = c["pooled"], c.get("paired_vs_reference")
        vs = ["", ""]
        if d is not None and name != result["reference"]:
            lo, hi = d["roc_auc_difference_ci95"]
            vs = [
                f"{100 * d['accuracy_difference']:+.1f} (p = {d['mcnemar_p']:.2g})",
                f"{d['roc_auc_difference']:+.3f} ({lo:+.3f} to {hi:+.3f})",
            ]
        rows.append(
            f"| {name} | {100 * p['accuracy']:.1f} | {100 * p['ci95'][0]:.1f}-{100 * p['ci95'][1]:.1f} | "
            f"{p['n']} | {100 * p['majority_accuracy']:.1f} ({100 * c['constant_per_group']:.1f}) | "
            f"{100 * p['balanced_accuracy']:.1f} | {p['roc_auc']:.3f} | {vs[0]} | {vs[1]} |"
        )
    return "\n".join(rows)


def group_table(result: dict[str, Any]) -> str:
    """Accuracy / constant / ROC-AUC per group and camera."""
    groups = result["data"]["groups"]
    rows = ["| camera | " + " | ".join(groups) + " |", "|---|" + "---|" * len(groups)]
    for name, c in result["cameras"].items():
        cells = [
            f"{100 * g['accuracy']:.1f} / {100 * g['majority_accuracy']:.1f} / {g['roc_auc']:.2f}"
            for g in (c["groups"][x] for x in groups)
        ]
        rows.append(f"| {name} | " + " | ".join(cells) + " |")
    return "\n".join(rows)


if __name__ == "__main__":
    sys.exit(main())
