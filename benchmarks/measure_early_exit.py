"""The sweep behind the stable early exit (docs/physics.md#the-early-exit).

Runs real towers for the full 2 s in each engine, reading every 10 ms each block's displacement
from its start and a bound on the speed of any of its points (|v| + |omega| r), and asks of every
rule "stop as stable once every block has stayed within BOUND of its start and slower than SPEED
for W seconds in a row": how many runs it stops, how many of those the full run labels unstable
(a wrong label), and how much simulated time it saves. It also reports, per (BOUND, SPEED), the
longest such still stretch that any falling tower showed before it fell: a window longer than
that was never wrong in the sweep.

Towers: candidates of all 16 groups of each sampler (``--per-group`` each, seed ``--seed``, as
``generate`` samples them), plus, with ``--data``, the ``--near`` towers per group of a labelled
dataset closest to the analytic edge (the slow tippers a stable rule can get wrong).

    nice -n 15 python benchmarks/measure_early_exit.py --per-group 16 --data /tmp/ps/data --near 10 \\
        --json docs/results/early-exit-sweep-cpu.json
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from itertools import product
from pathlib import Path
from typing import Any

import numpy as np

from teeter import versions
from teeter.physics.simulation import CHECK_EVERY, DURATION, HZ, TAU, PhysicsParams, open_world
from teeter.scene.samplers import SAMPLERS, get_sampler
from teeter.scene.tower import GROUPS, Scene, block_rng, scene_from_dict

BOUNDS = (0.001, 0.002, 0.005)
SPEEDS = (0.002, 0.005, 0.01, 0.02)
WINDOWS = (0.1, 0.2, 0.3, 0.5, 0.75, 1.0)
DT = CHECK_EVERY / HZ


def towers(
    per_group: int,
    seed: int,
    data: Path | None,
    near: int,
    near_offset: float = 0.0,
    late_falls: Path | None = None,
    late_after: float = 0.3,
) -> list[tuple[str, str, Scene]]:
    out = []
    for sampler in SAMPLERS:
        for g in GROUPS:
            for k in range(per_group):
                scene = get_sampler(sampler).sample(g, block_rng(seed, g, k), get_sampler(sampler).params())
                out.append((sampler, f"{g.name}-{k:06d}", scene))
    if data is not None and near:
        import pandas as pd

        index = pd.read_parquet(data / "index.parquet", columns=["scene_id", "group", "margin", "scene"])
        index = index.assign(edge=(index["margin"] - near_offset).abs()).sort_values(["group", "edge"])
        for _, r in index.groupby("group").head(near).iterrows():
            out.append(
                (
                    f"near edge ({data.name})",
                    r["scene_id"],
                    scene_from_dict(json.loads(r["scene"]), check=False),
                )
            )
    if data is not None and late_falls is not None:
        import pandas as pd

        runs = [json.loads(line) for line in late_falls.read_text().splitlines() if line.endswith("}")]
        late = {r["scene_id"] for r in runs if r["fell_at"] is not None and r["fell_at"] > late_after}
        index = pd.read_parquet(data / "index.parquet", columns=["scene_id", "scene"])
        for r in index[index["scene_id"].isin(late)].itertuples():
            out.append(
                (f"late falls ({data.name})", r.scene_id, scene_from_dict(json.loads(r.scene), check=False))
            )
    return out


def trace(engine: str, scene: Scene) -> tuple[np.ndarray, np.ndarray, float]:
    """Per 10 ms chunk the largest displacement and the largest point-speed bound, and CPU s."""
    t0 = time.process_time()
    world = open_world(engine, scene, PhysicsParams())
    p0 = np.array([b.position for b in scene.blocks])
    disp, speed = [], []
    try:
        for _ in range(int(round(DURATION / DT))):
            world.advance()
            disp.append(float(np.linalg.norm(world.positions() - p0, axis=1).max()))
            speed.append(float(world.speeds().max()))
    finally:
        world.close()
    return np.array(disp), np.array(speed), time.process_time() - t0


def streaks(still: np.ndarray) -> np.ndarray:
    """For each chunk, how many chunks in a row up to and including it were still."""
    out = np.zeros(len(still), dtype=int)
    run = 0
    for i, s in enumerate(still):
        run = run + 1 if s else 0
        out[i] = run
    return out


def evaluate(runs: list[dict[str, Any]]) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    rules, longest = [], []
    n_chunks = int(round(DURATION / DT))
    for bound, speed in product(BOUNDS, SPEEDS):
        worst = {"t": 0.0, "tower": None}
        per_run = []
        for r in runs:
            streak = streaks((r["disp"] <= bound) & (r["speed"] <= speed))
            per_run.append(streak)
            if not r["stable"]:
                cross = int(np.argmax(r["disp"] > TAU)) if (r["disp"] > TAU).any() else n_chunks
                s = float(streak[:cross].max() * DT) if cross else 0.0
                if s > worst["t"]:
                    worst = {"t": round(s, 3), "tower": r["tower"], "sampler": r["sampler"]}
        longest.append(
            {"bound": bound, "speed": speed, "longest_still_before_fall_s": worst["t"], "tower": worst}
        )
        for w in WINDOWS:
            need = int(round(w / DT))
            stopped = wrong = 0
            saved = []
            for r, streak in zip(runs, per_run):
                hit = np.nonzero(streak >= need)[0]
                if len(hit) and hit[0] < n_chunks - 1:
                    stopped += 1
                    wrong += not r["stable"]
                    if r["stable"]:
                        saved.append(DURATION - (hit[0] + 1) * DT)
                elif r["stable"]:
                    saved.append(0.0)
            n_stable = sum(r["stable"] for r in runs)
            rules.append(
                {
                    "bound": bound,
                    "speed": speed,
                    "window": w,
                    "stopped": stopped,
                    "wrong": wrong,
                    "stable_runs": n_stable,
                    "stable_stopped": stopped - wrong,
                    "mean_stop_s_stable": round(DURATION - float(np.mean(saved)), 3) if saved else None,
                }
            )
    return rules, longest


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--per-group", type=int, default=16, help="candidates per group and sampler")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--data", type=Path, default=None, help="labelled dataset for near-edge towers")
    p.add_argument("--near", type=int, default=10, help="near-edge towers per group from --data")
    p.add_argument(
        "--near-offset",
        type=float,
        default=0.0,
        help="pick the near-edge towers closest to this margin (mm) instead of 0: an engine's own edge",
    )
    p.add_argument(
        "--late-falls",
        type=Path,
        default=None,
        help="agree_engines.py --out file: add every tower of --data it saw fall after --late-after s",
    )
    p.add_argument("--late-after", type=float, default=0.3)
    p.add_argument("--engines", default="bullet,mujoco")
    p.add_argument("--json", type=Path, default=None)
    args = p.parse_args(argv)
    scenes = towers(
        args.per_group, args.seed, args.data, args.near, args.near_offset, args.late_falls, args.late_after
    )
    result: dict[str, Any] = {
        "command": " ".join(["python", "benchmarks/measure_early_exit.py", *(argv or sys.argv[1:])]),
        "versions": versions("pybullet", "mujoco"),
        "towers": len(scenes),
        "engines": {},
    }
    for engine in args.engines.split(","):
        runs, cpu = [], 0.0
        for sampler, name, scene in scenes:
            disp, speed, dt = trace(engine, scene)
            cpu += dt
            runs.append(
                {
                    "sampler": sampler,
                    "tower": name,
                    "disp": disp,
                    "speed": speed,
                    "stable": bool((np.asarray(disp) <= TAU).all()),
                }
            )
        rules, longest = evaluate(runs)
        by = {}
        for r in runs:
            by.setdefault(r["sampler"], [0, 0])
            by[r["sampler"]][0] += 1
            by[r["sampler"]][1] += bool(r["stable"])
        result["engines"][engine] = {
            "runs": len(runs),
            "stable": int(sum(r["stable"] for r in runs)),
            "by_source": {k: {"runs": v[0], "stable": v[1]} for k, v in by.items()},
            "cpu_seconds": round(cpu, 1),
            "longest_still_before_fall": longest,
            "rules": rules,
        }
        n_stable = result["engines"][engine]["stable"]
        print(f"## {engine}: {len(runs)} full runs, {n_stable} stable, {cpu:.0f} CPU s\n")
        print("| bound (mm) | speed (m/s) | longest still stretch before a fall (s) | that tower |")
        print("|---:|---:|---:|---|")
        for x in longest:
            t = x["tower"]
            who = f"{t.get('sampler', '')} {t['tower'] or '-'}"
            print(
                f"| {1000 * x['bound']:g} | {x['speed']:g} | {x['longest_still_before_fall_s']:.2f} | {who} |"
            )
        print(
            "\n| bound (mm) | speed (m/s) | window (s) | runs stopped as stable | of them unstable "
            "| stable runs stopped | mean stop time, stable (s) |"
        )
        print("|---:|---:|---:|---:|---:|---:|---:|")
        for x in rules:
            print(
                f"| {1000 * x['bound']:g} | {x['speed']:g} | {x['window']:g} | {x['stopped']} "
                f"| {x['wrong']} | "
                f"{x['stable_stopped']}/{x['stable_runs']} | {x['mean_stop_s_stable']} |"
            )
        print()
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(result, indent=1, default=float) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
