"""MuJoCo's contact settings against Bullet's labels (docs/physics.md#the-mujoco-engine).

Takes a labelled dataset (Bullet labels and analytic margins in its index), picks per group
``--near`` towers within ``--edge`` mm of the analytic edge (where engines disagree) and
``--far`` others at random, labels each with MuJoCo under every setting of the sweep (label-only
runs: the fall exit, no stable exit) and reports agreement with Bullet in each stratum, the
margins of the towers where they disagree, and MuJoCo's CPU time.

    nice -n 15 python benchmarks/measure_mujoco.py --data /tmp/ps/data --near 10 --far 10 \\
        --json docs/results/mujoco-settings-cpu.json
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import asdict, replace
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from teeter import versions
from teeter._mujoco import MujocoWorld
from teeter.physics import CHECK_EVERY, GRAVITY, MUJOCO, PhysicsParams, run_world
from teeter.scenes import scene_from_dict

SWEEP: list[tuple[str, dict[str, Any], int]] = [
    ("timeconst 0.02: MuJoCo's default, teeter's", {"timeconst": 0.02}, 1000),
    ("timeconst 0.01", {"timeconst": 0.01}, 1000),
    ("timeconst 0.004 (the issue's)", {"timeconst": 0.004}, 1000),
    ("timeconst 0.002", {"timeconst": 0.002}, 1000),
    ("timeconst 0.004, elliptic cone", {"timeconst": 0.004, "cone": "elliptic"}, 1000),
    ("timeconst 0.004, implicitfast", {"timeconst": 0.004, "integrator": "implicitfast"}, 1000),
    ("timeconst 0.004, dampratio 0.5", {"timeconst": 0.004, "dampratio": 0.5}, 1000),
    ("timeconst 0.004, 2 ms steps", {"timeconst": 0.004}, 500),
    ("timeconst 0.03", {"timeconst": 0.03}, 1000),
    ("timeconst 0.05", {"timeconst": 0.05}, 1000),
    ("timeconst 0.02, noslip 10", {"timeconst": 0.02, "noslip_iterations": 10}, 1000),
    ("timeconst 0.01, noslip 10", {"timeconst": 0.01, "noslip_iterations": 10}, 1000),
    ("timeconst 0.004, noslip 10", {"timeconst": 0.004, "noslip_iterations": 10}, 1000),
    ("timeconst 0.02, impratio 10", {"timeconst": 0.02, "impratio": 10.0}, 1000),
]


def pick(index: pd.DataFrame, near: int, far: int, edge: float, seed: int) -> pd.DataFrame:
    """Per group ``near`` towers with |margin| < edge mm and ``far`` others, at random."""
    rng = np.random.default_rng(seed)
    parts = []
    for _, g in index.groupby("group", sort=False):
        close = g[g["margin"].abs() < edge]
        rest = g[~(g["margin"].abs() < edge)]
        parts.append(close.iloc[rng.permutation(len(close))[:near]].assign(stratum="near"))
        parts.append(rest.iloc[rng.permutation(len(rest))[:far]].assign(stratum="far"))
    return pd.concat(parts, ignore_index=True)


def fresh(sampler: str, per_group: int, seed: int) -> pd.DataFrame:
    """``per_group`` candidates of every group as generate samples them, labelled by Bullet."""
    from teeter.dataset import margin_mm
    from teeter.physics import simulate
    from teeter.samplers import get_sampler
    from teeter.scenes import GROUPS, block_rng

    rows = []
    s = get_sampler(sampler)
    for g in GROUPS:
        for k in range(per_group):
            scene = s.sample(g, block_rng(seed, g, k), s.params())
            margin = margin_mm(scene)
            rows.append(
                {
                    "scene_id": f"{g.name}-{k:06d}",
                    "group": g.name,
                    "stable": simulate(scene, label_only=True).stable,
                    "margin": margin if margin is not None else float("-inf"),
                    "scene": scene.to_json(),
                    "stratum": "near" if margin is not None and abs(margin) < 5 else "far",
                }
            )
    return pd.DataFrame(rows)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--data", type=Path, default=None, help="a dataset folder with Bullet labels")
    p.add_argument(
        "--sampler",
        default=None,
        help="instead of --data: fresh candidates of this sampler, labelled here by Bullet",
    )
    p.add_argument("--per-group", type=int, default=8, help="fresh candidates per group (with --sampler)")
    p.add_argument("--near", type=int, default=10, help="near-edge towers per group")
    p.add_argument("--far", type=int, default=10, help="other towers per group")
    p.add_argument("--edge", type=float, default=5.0, help="near edge: |margin| below this many mm")
    p.add_argument(
        "--also",
        type=Path,
        default=None,
        help="agree_engines.py summary JSON: add its disagreements (stratum 'disagreed')",
    )
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--only", default=None, help="comma-separated sweep rows to run (0-based)")
    p.add_argument("--json", type=Path, default=None)
    args = p.parse_args(argv)
    if args.data is not None:
        index = pd.read_parquet(
            args.data / "index.parquet", columns=["scene_id", "group", "stable", "margin", "scene"]
        )
        towers = pick(index, args.near, args.far, args.edge, args.seed)
        if args.also is not None:
            ids = {d["scene_id"] for d in json.loads(args.also.read_text())["disagreements"]}
            extra = index[index["scene_id"].isin(ids - set(towers["scene_id"]))].assign(stratum="disagreed")
            towers = pd.concat([towers, extra], ignore_index=True)
    else:
        towers = fresh(args.sampler, args.per_group, args.seed + 1)
    scenes = [scene_from_dict(json.loads(s), check=False) for s in towers["scene"]]
    rows = []
    only = {int(k) for k in args.only.split(",")} if args.only else None
    for k, (name, change, hz) in enumerate(SWEEP):
        if only is not None and k not in only:
            continue
        settings = replace(MUJOCO, **change)
        params = PhysicsParams(hz=hz)
        labels, cpu = [], 0.0
        for scene in scenes:
            t0 = time.process_time()
            world = MujocoWorld(scene, params, CHECK_EVERY, GRAVITY, settings)
            labels.append(run_world(world, scene, params, engine="mujoco", label_only=True).stable)
            cpu += time.process_time() - t0
        agree = np.array(labels) == towers["stable"].to_numpy()
        row = {
            "setting": name,
            "settings": asdict(settings),
            "hz": hz,
            "towers": len(scenes),
            "agree": int(agree.sum()),
            "agree_near": int(agree[towers["stratum"] == "near"].sum()),
            "near": int((towers["stratum"] == "near").sum()),
            "agree_far": int(agree[towers["stratum"] == "far"].sum()),
            "far": int((towers["stratum"] == "far").sum()),
            "agree_disagreed": int(agree[towers["stratum"] == "disagreed"].sum()),
            "disagreed": int((towers["stratum"] == "disagreed").sum()),
            "cpu_ms_per_tower": 1000 * cpu / len(scenes),
            "disagree": [
                {"scene_id": s, "bullet_stable": bool(b), "margin_mm": round(float(m), 2)}
                for s, b, m, ok in zip(towers["scene_id"], towers["stable"], towers["margin"], agree)
                if not ok
            ],
        }
        rows.append(row)
        print(json.dumps({k: v for k, v in row.items() if k != "disagree"}), file=sys.stderr)
    print(
        "| setting | agree, all | near edge | far from it | CPU ms per tower | disagreements' margins (mm) |"
    )
    print("|---|---:|---:|---:|---:|---|")
    for r in rows:
        worst = ", ".join(
            f"{d['margin_mm']:+.1f}" for d in sorted(r["disagree"], key=lambda d: abs(d["margin_mm"]))
        )
        print(
            f"| {r['setting']} | {r['agree']}/{r['towers']} | {r['agree_near']}/{r['near']} | "
            f"{r['agree_far']}/{r['far']} | {r['cpu_ms_per_tower']:.0f} | {worst} |"
        )
    if args.json:
        out = {"command": " ".join(["python", "benchmarks/measure_mujoco.py", *(argv or sys.argv[1:])])}
        out |= {"versions": versions("mujoco", "pybullet"), "rows": rows}
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(out, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
