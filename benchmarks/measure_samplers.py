"""Structure and natural stable rate of a tower sampler, per group (docs/generation.md).

For each group, the first N candidates of seed S (no rejection): the stable rate (Bullet, label
only), the median tower height, the fraction of towers that are multi-layer (more than one block
on the ground, or two blocks side by side at one level), the fraction with a block behind another
(y ranges disjoint, x-z projections overlapping: a second depth layer), and the fraction of
single-layer towers (every block centre at y = 0).

    python benchmarks/measure_samplers.py --sampler paper --per-group 60 --seed 1 --workers 2
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace
from typing import Any

from teeter.physics.simulation import simulate
from teeter.scene.samplers import get_sampler, tower_structure
from teeter.scene.tower import GROUPS, Scene, block_rng, parse_group


def one(job: tuple[str, str, int, int, float | None]) -> dict[str, Any]:
    sampler_name, group_name, seed, k, column = job
    sampler = get_sampler(sampler_name)
    params = sampler.params()
    if column is not None:
        params = replace(params, column=column)
    group = parse_group(group_name)
    scene: Scene = sampler.sample(group, block_rng(seed, group, k), params)
    return {"stable": simulate(scene, label_only=True).stable, **tower_structure(scene)}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--sampler", default="paper")
    p.add_argument("--per-group", type=int, default=60)
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--column", type=float, default=None, help="paper sampler: column width (m)")
    p.add_argument("--groups", default="all")
    p.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    p.add_argument("--json", default=None)
    args = p.parse_args(argv)
    groups = [g.name for g in GROUPS] if args.groups == "all" else args.groups.split(",")
    jobs = [(args.sampler, g, args.seed, k, args.column) for g in groups for k in range(args.per_group)]
    with ProcessPoolExecutor(args.workers) as pool:
        res = list(pool.map(one, jobs, chunksize=4))
    rows = []
    print("| group | towers | stable | median height (m) | multi-layer | second depth layer | single-layer |")
    print("|---|---|---|---|---|---|---|")
    for i, g in enumerate(groups):
        part = res[i * args.per_group : (i + 1) * args.per_group]
        n = len(part)
        row = {
            "group": g,
            "towers": n,
            "stable_rate": sum(r["stable"] for r in part) / n,
            "median_height": statistics.median(r["height"] for r in part),
            "multi_layer": sum(r["multi_layer"] for r in part) / n,
            "depth_layers": sum(r["behind"] for r in part) / n,
            "single_layer": sum(r["single_layer"] for r in part) / n,
        }
        rows.append(row)
        print(
            f"| {g} | {n} | {row['stable_rate']:.2f} | {row['median_height']:.2f} | {row['multi_layer']:.2f} "
            f"| {row['depth_layers']:.2f} | {row['single_layer']:.2f} |"
        )
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"args": vars(args), "groups": rows}, f, indent=2)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
