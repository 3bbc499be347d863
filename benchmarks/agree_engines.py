"""A dataset's Bullet labels against another engine's, tower by tower (issue 16).

Labels every tower of ``--data`` (or a random ``--limit`` of them, in a fixed random order so
that any prefix is a uniform sample) with ``--engine`` (default mujoco), and reports agreement
with the stored Bullet labels per group and per |analytic margin| bin, every disagreement with
its margin, and the CPU time. Each run is stepped with the fall exit (a block beyond tau) and
the early exit's stable rule is watched as it runs: the label the ``--early-exit`` run gives
(stable at the moment the rule fires, else the run's label) and the CPU time it would have
taken, up to that moment, are recorded too, and a tower that the rule stops but that falls later
is counted; so is, for every tower that falls, the longest stretch it stood still (the rule's
bound and speed) before it fell: a window longer than the longest of them was never wrong. A tower
the MuJoCo engine leaves to Bullet near the edge (``teeter.physics.simulation.refereed``) is labelled by
Bullet, as ``generate`` labels it (``--no-referee``: by MuJoCo too). One line per tower goes to
``--out`` (JSON lines, appended, so a killed run resumes).

    nice -n 15 python benchmarks/agree_engines.py --data /tmp/ps/data --out /tmp/agree.jsonl \\
        --json docs/results/agreement-mujoco-paper-size-cpu.json
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from teeter import versions
from teeter.physics.simulation import (
    CHECK_EVERY,
    DURATION,
    HZ,
    PhysicsParams,
    engine_record,
    open_world,
    refereed,
    stable_window,
)
from teeter.scene.tower import scene_from_dict

BINS = (0, 1, 2, 5, 10, 20, float("inf"))


def label(engine: str, scene_json: str, params: PhysicsParams, referee: bool = True) -> dict[str, Any]:
    """The fall-exit label, the early-exit label and the CPU time of each, from the engine that
    ``teeter generate --engine ENGINE`` asks: Bullet for a tower the MuJoCo engine leaves to its
    referee (``referee``; else MuJoCo itself)."""
    scene = scene_from_dict(json.loads(scene_json), check=False)
    t0 = time.process_time()
    engine = "bullet" if engine == "mujoco" and referee and refereed(scene) else engine
    world = open_world(engine, scene, params)
    p0 = np.array([b.position for b in scene.blocks])
    window = int(round(stable_window(params, engine) * params.hz / CHECK_EVERY))
    calm, longest, fired, cpu_early, fell_at = 0, 0, None, None, None
    try:
        for chunk in range(1, int(round(DURATION * HZ / CHECK_EVERY)) + 1):
            world.advance()
            disp = np.linalg.norm(world.positions() - p0, axis=1)
            if (disp > params.tau).any():
                fell_at = round(chunk * CHECK_EVERY / HZ, 3)
                break
            still = disp.max() <= params.stable_bound and world.speeds().max() <= params.stable_speed
            calm = calm + 1 if still else 0
            longest = max(longest, calm)
            if fired is None and calm >= window:
                fired, cpu_early = round(chunk * CHECK_EVERY / HZ, 3), time.process_time() - t0
    finally:
        world.close()
    cpu = time.process_time() - t0
    return {
        "labelled_by": engine,
        "stable": fell_at is None,
        "fell_at": fell_at,
        "stable_exit_at": fired,
        "early_stable": fired is not None or fell_at is None,
        "fell_after_stable_exit": fired is not None and fell_at is not None,
        "still_before_fall": None if fell_at is None else round(longest * CHECK_EVERY / HZ, 3),
        "cpu": round(cpu, 5),
        "cpu_early": round(cpu_early if cpu_early is not None else cpu, 5),
    }


def _longest_still(d: pd.DataFrame) -> dict[str, Any] | None:
    """The falling tower that stood still (the stable rule's bound and speed) longest before it fell."""
    if "still_before_fall" not in d or d["still_before_fall"].isna().all():
        return None
    worst = d.loc[d["still_before_fall"].idxmax()]
    return {"scene_id": worst["scene_id"], "seconds": float(worst["still_before_fall"])}


def summarise(done: pd.DataFrame, index: pd.DataFrame) -> dict[str, Any]:
    d = done.merge(index[["scene_id", "group", "stable", "margin"]], on="scene_id", suffixes=("", "_bullet"))
    d["agree"] = d["stable"] == d["stable_bullet"]
    d["agree_early"] = d["early_stable"] == d["stable_bullet"]
    d["bin"] = pd.cut(d["margin"].abs(), BINS, right=False)
    out: dict[str, Any] = {
        "towers": len(d),
        "agree": int(d["agree"].sum()),
        "agree_early_exit": int(d["agree_early"].sum()),
        "fell_after_stable_exit": int(d["fell_after_stable_exit"].sum()),
        "longest_still_before_fall": _longest_still(d),
        "cpu_seconds": round(float(d["cpu"].sum()), 1),
        "cpu_seconds_early_exit": round(float(d["cpu_early"].sum()), 1),
    }
    if "labelled_by" in d:
        out["labelled_by"] = {str(k): int(v) for k, v in d["labelled_by"].value_counts().items()}
    for key in ("group", "bin"):
        out[f"by_{key}"] = [
            {
                key: str(k),
                "towers": len(g),
                "bullet_stable": int(g["stable_bullet"].sum()),
                "agree": int(g["agree"].sum()),
                "agree_early_exit": int(g["agree_early"].sum()),
                "cpu_ms_early_exit": round(1000 * float(g["cpu_early"].mean()), 1),
            }
            for k, g in d.groupby(key, sort=True, observed=True)
        ]
    bad = d[~d["agree"] | ~d["agree_early"]].sort_values("margin")
    out["disagreements"] = [
        {
            "scene_id": r.scene_id,
            "margin_mm": round(float(r.margin), 2),
            "bullet_stable": bool(r.stable_bullet),
            "engine_stable": bool(r.stable),
            "early_exit_stable": bool(r.early_stable),
            "fell_at": None if pd.isna(r.fell_at) else float(r.fell_at),
        }
        for r in bad.itertuples()
    ]
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--data", type=Path, required=True, help="dataset folder with Bullet labels")
    p.add_argument("--engine", default="mujoco")
    p.add_argument(
        "--limit", type=int, default=0, help="only this many towers, a uniform random sample (0: all)"
    )
    p.add_argument("--out", type=Path, required=True, help="JSON lines, one per tower (appended: resumes)")
    p.add_argument("--json", type=Path, default=None, help="the summary")
    p.add_argument("--report-only", action="store_true", help="summarise --out without labelling more")
    p.add_argument(
        "--no-referee",
        action="store_true",
        help="MuJoCo labels every tower, also those the engine leaves to Bullet near the edge",
    )
    p.add_argument(
        "--held-out",
        type=int,
        default=0,
        help="also report the towers outside measure_mujoco.py's pool of this size (settings chosen there)",
    )
    args = p.parse_args(argv)
    index = pd.read_parquet(
        args.data / "index.parquet", columns=["scene_id", "group", "split", "stable", "margin", "scene"]
    )
    order = index.iloc[np.random.default_rng(0).permutation(len(index))]
    if args.limit:
        order = order.head(args.limit)
    seen = set()
    if args.out.exists():
        seen = {
            json.loads(line)["scene_id"] for line in args.out.read_text().splitlines() if line.endswith("}")
        }
    params = PhysicsParams()
    if not args.report_only:
        with args.out.open("a") as f:
            for r in order.itertuples():
                if r.scene_id in seen:
                    continue
                row = label(args.engine, r.scene, params, not args.no_referee)
                f.write(json.dumps({"scene_id": r.scene_id, **row}) + "\n")
                f.flush()
    done = pd.DataFrame(
        [json.loads(line) for line in args.out.read_text().splitlines() if line.endswith("}")]
    )
    done = done[done["scene_id"].isin(set(order["scene_id"]))]
    out = {
        "command": " ".join(["python", "benchmarks/agree_engines.py", *(argv or sys.argv[1:])]),
        "data": str(args.data),
        "engine": engine_record(args.engine),
        "referee": not args.no_referee,
        "stable_rule": {
            "window": stable_window(params, args.engine),
            "bound": params.stable_bound,
            "speed": params.stable_speed,
        },
        "versions": versions("pybullet", "mujoco"),
        **summarise(done, index),
    }
    if args.held_out:
        from measure_mujoco import dev_pool

        pool = dev_pool(index, args.held_out)
        rest = summarise(done[~done["scene_id"].isin(pool)], index)
        out["held_out"] = {
            "pool": args.held_out,
            **{k: rest[k] for k in ("towers", "agree", "agree_early_exit", "fell_after_stable_exit")},
        }
    print(
        f"{out['towers']} towers: {out['agree']} agree ({100 * out['agree'] / out['towers']:.2f}%), with the "
        f"early exit {out['agree_early_exit']}; {out['fell_after_stable_exit']} fell after the stable "
        "rule fired; "
        f"{out['cpu_seconds']:.0f} CPU-s ({out['cpu_seconds_early_exit']:.0f} with the early exit)\n"
    )
    if out["longest_still_before_fall"]:
        w = out["longest_still_before_fall"]
        print(f"longest still stretch before a fall: {w['seconds']} s ({w['scene_id']})\n")
    if args.held_out:
        h = out["held_out"]
        print(
            f"outside the pool of {h['pool']} where the settings were chosen: {h['towers']} towers, "
            f"{h['agree']} agree ({100 * h['agree'] / h['towers']:.2f}%), "
            f"with the early exit {h['agree_early_exit']}\n"
        )
    for key in ("group", "bin"):
        print(f"| {key} | towers | Bullet stable | agree | with early exit | ms per tower, early exit |")
        print("|---|---:|---:|---:|---:|---:|")
        for r in out[f"by_{key}"]:
            print(
                f"| {r[key]} | {r['towers']} | {r['bullet_stable']} | {r['agree']} | {r['agree_early_exit']} "
                f"| {r['cpu_ms_early_exit']} |"
            )
        print()
    print("| scene | margin (mm) | Bullet | engine | early exit | fell at (s) |\n|---|---:|---|---|---|---:|")
    for r in out["disagreements"]:
        word = {True: "stands", False: "falls"}
        print(
            f"| {r['scene_id']} | {r['margin_mm']:+.2f} | {word[r['bullet_stable']]} "
            f"| {word[r['engine_stable']]} | {word[r['early_exit_stable']]} "
            f"| {r['fell_at'] if r['fell_at'] is not None else '-'} |"
        )
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(out, indent=1, default=str) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
