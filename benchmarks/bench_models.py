"""Accuracy per CPU-minute of candidate models, and the latency of ``predict``.

Trains each model on the training halves of a dataset (the generalization setting), scores it on
the test halves, and reports the CPU seconds it used (process time, all threads: a fair measure
on a machine that other jobs share), accuracy above chance per CPU-minute, and how long one
prediction takes (decode + forward, batch of one, median of repeated calls).

    python benchmarks/bench_models.py --data DIR --models towernet,lenet --epochs 12 --json OUT.json

    python benchmarks/bench_models.py --steps-only --models towernet,lenet --json OUT.json

Results are written to docs/results.md by hand with the command that made them.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import tempfile
import time
from pathlib import Path

import torch

from teeter.data.dataset import load_index
from teeter.learn.training import TrainConfig, evaluate, load_model, predict_images, train


def predict_latency(run: Path, image: str, repeats: int = 30) -> dict[str, float]:
    """Median seconds for one predict_images call on one picture, and for the forward pass alone."""
    model, meta = load_model(run)
    x = torch.randint(0, 256, (1, 3, meta["size"], meta["size"]), dtype=torch.uint8)
    with torch.no_grad():
        for _ in range(3):
            model(x)
        fwd = []
        for _ in range(repeats):
            t = time.perf_counter()
            model(x)
            fwd.append(time.perf_counter() - t)
    full = []
    for _ in range(max(5, repeats // 3)):
        t = time.perf_counter()
        predict_images(run, [image])
        full.append(time.perf_counter() - t)
    batch = [image] * 16
    per16 = []
    for _ in range(5):
        t = time.perf_counter()
        predict_images(run, batch)
        per16.append((time.perf_counter() - t) / 16)
    return {
        "forward_ms": 1000 * statistics.median(fwd),
        "predict_call_ms": 1000 * statistics.median(full),
        "predict_per_image_ms_16": 1000 * statistics.median(per16),
    }


def step_times(models: list[str], threads: list[int], size: int, batch: int, steps: int = 4) -> list[dict]:
    """CPU and wall milliseconds per picture of one training step, per model and torch thread count."""
    from teeter.learn.models import build_model

    rows = []
    for name in models:
        for n in threads:
            torch.set_num_threads(n)
            torch.manual_seed(0)
            model, _ = build_model(name)
            opt = torch.optim.AdamW(model.parameters())
            x = torch.randint(0, 256, (batch, 3, size, size), dtype=torch.uint8)
            y = torch.rand(batch).round()
            loss_fn = torch.nn.BCEWithLogitsLoss()
            for i in range(steps + 2):
                if i == 2:
                    cpu0, wall0 = time.process_time(), time.perf_counter()
                loss = loss_fn(model(x), y)
                opt.zero_grad()
                loss.backward()
                opt.step()
            per = steps * batch
            row = {
                "model": name,
                "threads": n,
                "size": size,
                "batch": batch,
                "cpu_ms_per_picture": round(1000 * (time.process_time() - cpu0) / per, 2),
                "wall_ms_per_picture": round(1000 * (time.perf_counter() - wall0) / per, 2),
            }
            rows.append(row)
            print(json.dumps(row), flush=True)
    return rows


def bench(args: argparse.Namespace) -> list[dict[str, object]]:
    rows = []
    image = str(Path(args.data) / load_index(args.data)["image"].iloc[0])
    with tempfile.TemporaryDirectory() as tmp:
        for name in args.models.split(","):
            run = Path(tmp) / name
            cfg = TrainConfig(
                data=args.data,
                out=str(run),
                model=name,
                epochs=args.epochs,
                size=args.size,
                batch_size=args.batch_size,
                max_train_per_group=args.max_train_per_group,
                device="cpu",
                threads=args.threads,
            )
            cpu0, wall0 = time.process_time(), time.time()
            train(cfg, progress=not args.quiet)
            cpu, wall = time.process_time() - cpu0, time.time() - wall0
            ev = evaluate(run, args.data, device="cpu")
            acc = ev["pooled"]["accuracy"]
            info = json.loads((run / "config.json").read_text())
            row = {
                "model": name,
                "parameters": info["model_info"]["parameters"],
                "size": info["config"]["size"],
                "fit_images": info["counts"]["fit"],
                "epochs": args.epochs,
                "threads": args.threads,
                "test_accuracy": round(acc, 4),
                "test_ci95": [round(v, 4) for v in ev["pooled"]["ci95"]],
                "roc_auc": round(ev["pooled"]["roc_auc"], 4),
                "train_cpu_s": round(cpu, 1),
                "train_wall_s": round(wall, 1),
                "above_chance_per_cpu_min": round((acc - 0.5) / (cpu / 60), 4),
                **{k: round(v, 2) for k, v in predict_latency(run, image).items()},
            }
            rows.append(row)
            print(json.dumps(row), flush=True)
    return rows


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", default=None, help="dataset folder (not needed with --steps-only)")
    p.add_argument("--steps-only", action="store_true", help="only time training steps (see --step-threads)")
    p.add_argument("--step-threads", default="1,2,1,2", help="thread counts to alternate (default 1,2,1,2)")
    p.add_argument("--models", default="towernet-s,towernet,towernet-l,lenet,resnet18")
    p.add_argument("--epochs", type=int, default=12)
    p.add_argument("--size", type=int, default=64)
    p.add_argument("--batch-size", type=int, default=32)
    p.add_argument("--max-train-per-group", type=int, default=None)
    p.add_argument("--threads", type=int, default=1, help="torch CPU threads (default 1)")
    p.add_argument("--json", default=None, help="write the rows here")
    p.add_argument("--quiet", action="store_true")
    args = p.parse_args()
    if args.steps_only:
        threads = [int(t) for t in args.step_threads.split(",")]
        rows = step_times(args.models.split(","), threads, args.size, args.batch_size)
    elif not args.data:
        p.error("--data is required unless --steps-only")
    else:
        rows = bench(args)
    if args.json:
        meta = {
            "command": "python benchmarks/bench_models.py " + " ".join(sys.argv[1:]),
            "machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores",
            "load_average": os.getloadavg(),
            "torch": torch.__version__,
            "threads": torch.get_num_threads(),
        }
        Path(args.json).write_text(json.dumps({"meta": meta, "rows": rows}, indent=2) + "\n")


if __name__ == "__main__":
    main()
