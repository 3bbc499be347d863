"""MuJoCo's contact settings against Bullet's labels (docs/physics.md#the-mujoco-engine).

Takes a labelled dataset (Bullet labels and analytic margins in its index), picks per group
``--near`` towers within ``--edge`` mm of the analytic edge (where engines disagree) and
``--far`` others at random, labels each with MuJoCo under every setting of the sweep (label-only
runs: the fall exit, no stable exit) and reports agreement with Bullet in each stratum, the
margins of the towers where they disagree, and MuJoCo's CPU time.

    nice -n 15 python benchmarks/measure_mujoco.py --data /tmp/ps/data --near 10 --far 10 \\
        --json docs/results/mujoco-settings-cpu.json

With ``--pool N`` it draws only from N towers of the dataset's train split (:func:`dev_pool`), so
that settings are chosen there and the rest of the dataset stays unseen: every disagreement of
``--also`` in the pool and, per |margin| bin of ``--bins``, all or a random number of the others,
weighted so that each row also projects its disagreements back to the whole pool.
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
from teeter.physics.mujoco_world import MujocoWorld
from teeter.physics.simulation import CHECK_EVERY, GRAVITY, MujocoSettings, PhysicsParams, run_world
from teeter.scene.tower import scene_from_dict

FIRST = MujocoSettings(timeconst=0.02, dampratio=1.0, edge_inset=0.0)
"""The settings of the first sweep (MuJoCo's contact defaults): every row changes these."""


def second(**change: Any) -> tuple[str, dict[str, Any], int]:
    """A row of the second sweep, named by what it changes (1 ms steps)."""
    shown = {
        "edge_inset": lambda v: f"edges {1000 * v:g} mm in",
        "noslip_iterations": lambda v: f"noslip {v}",
        "cone": lambda v: f"{v} cone",
        "solimp": lambda v: f"solimp {v[0]:g} {v[1]:g}",
    }
    name = ", ".join(shown.get(k, lambda v, k=k: f"{k} {v:g}")(v) for k, v in change.items())
    return name, change, 1000


SWEEP: list[tuple[str, dict[str, Any], int]] = [
    ("timeconst 0.02: MuJoCo's default, the first settings", {"timeconst": 0.02}, 1000),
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
    # the second sweep (docs/physics.md#the-second-sweep-damping-and-the-edge), rows 14-38
    *(
        second(**row)
        for row in (
            {"solimp": (0.99, 0.999, 0.001, 0.5, 2.0)},
            {"solimp": (0.95, 0.99, 0.001, 0.5, 2.0)},
            {"cone": "elliptic", "impratio": 10.0},
            {"dampratio": 2.0},
            {"dampratio": 2.0, "noslip_iterations": 10},
            {"timeconst": 0.003, "dampratio": 3.0},
            {"timeconst": 0.01},
            {"timeconst": 0.01, "dampratio": 1.25},
            {"timeconst": 0.01, "dampratio": 1.5},
            {"timeconst": 0.01, "dampratio": 2.0},
            {"timeconst": 0.0075, "dampratio": 1.5},
            {"timeconst": 0.015, "dampratio": 1.5},
            {"edge_inset": 0.0005},
            {"timeconst": 0.0075, "dampratio": 1.5, "edge_inset": 0.00025},
            {"timeconst": 0.0075, "dampratio": 1.5, "edge_inset": 0.0005},
            {"timeconst": 0.0075, "dampratio": 1.5, "edge_inset": 0.00075},
            {"timeconst": 0.005, "dampratio": 1.5, "edge_inset": 0.00025},
            {"timeconst": 0.005, "dampratio": 1.5, "edge_inset": 0.0005},
            {"timeconst": 0.01, "dampratio": 1.5, "edge_inset": 0.00025},
            {"timeconst": 0.0075, "dampratio": 2.0, "edge_inset": 0.00025},
            {"timeconst": 0.0075, "dampratio": 1.25, "edge_inset": 0.00025},
            {
                "timeconst": 0.0075,
                "dampratio": 1.5,
                "edge_inset": 0.00025,
                "solimp": (0.95, 0.99, 0.001, 0.5, 2.0),
            },
            {"timeconst": 0.0075, "dampratio": 1.5, "edge_inset": 0.00025, "noslip_iterations": 5},
            {"timeconst": 0.006, "dampratio": 1.5, "edge_inset": 0.0004},
            {"dampratio": 1.5, "noslip_iterations": 10},
        )
    ),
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


def dev_pool(index: pd.DataFrame, size: int, seed: int = 16) -> set[str]:
    """The scene ids of ``size`` towers of the train split in a seeded order: the pool a sweep
    chooses settings on, so that the rest of the dataset stays unseen (agree_engines.py
    ``--held-out``)."""
    train = index[index["split"] == "train"].sort_values("scene_id")
    return set(train["scene_id"].iloc[np.random.default_rng(seed).permutation(len(train))[:size]])


def pick_bins(index: pd.DataFrame, bins: str, seed: int, disagreed: set[str]) -> pd.DataFrame:
    """Every tower of ``disagreed`` (stratum 'disagreed') and, of the others, per |margin| bin
    ``UPPER:COUNT`` (mm; COUNT 'all' or a number drawn at random), each with the weight that
    projects the bin's count back to the whole of ``index``."""
    rng = np.random.default_rng(seed)
    parts = [index[index["scene_id"].isin(disagreed)].assign(stratum="disagreed", weight=1.0)]
    rest = index[~index["scene_id"].isin(disagreed)]
    edge = rest["margin"].abs()
    lower = 0.0
    for spec in bins.split(","):
        upper_s, count = spec.split(":")
        upper = float(upper_s)
        s = rest[(edge >= lower) & (edge < upper)]
        k = len(s) if count == "all" else min(int(count), len(s))
        name = f"{lower:g}-{upper:g} mm"
        parts.append(s.iloc[rng.permutation(len(s))[:k]].assign(stratum=name, weight=len(s) / max(k, 1)))
        lower = upper
    return pd.concat(parts, ignore_index=True)


def fresh(sampler: str, per_group: int, seed: int) -> pd.DataFrame:
    """``per_group`` candidates of every group as generate samples them, labelled by Bullet."""
    from teeter.physics.simulation import simulate
    from teeter.physics.statics import analytic_judge
    from teeter.scene.samplers import get_sampler
    from teeter.scene.tower import GROUPS, block_rng

    rows = []
    s = get_sampler(sampler)
    for g in GROUPS:
        for k in range(per_group):
            scene = s.sample(g, block_rng(seed, g, k), s.params())
            m = analytic_judge(scene).margin
            margin = 1000 * m if np.isfinite(m) else None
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
    p.add_argument(
        "--pool",
        type=int,
        default=0,
        help="choose within this many towers of the train split (dev_pool), drawn per --bins",
    )
    p.add_argument("--pool-seed", type=int, default=16)
    p.add_argument(
        "--bins",
        default="5:all,20:100,inf:100",
        help="with --pool: per |margin| bin UPPER:COUNT (mm), beside every --also disagreement",
    )
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--only", default=None, help="comma-separated sweep rows to run (0-based)")
    p.add_argument("--json", type=Path, default=None)
    args = p.parse_args(argv)
    if args.data is not None:
        index = pd.read_parquet(
            args.data / "index.parquet", columns=["scene_id", "group", "split", "stable", "margin", "scene"]
        )
        if args.pool:
            index = index[index["scene_id"].isin(dev_pool(index, args.pool, args.pool_seed))]
            ids = set()
            if args.also is not None:
                ids = {d["scene_id"] for d in json.loads(args.also.read_text())["disagreements"]}
            towers = pick_bins(index, args.bins, args.seed, ids)
        else:
            towers = pick(index, args.near, args.far, args.edge, args.seed)
        if args.also is not None and not args.pool:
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
        settings = replace(FIRST, **change)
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
            "by_stratum": {
                k: {"towers": int(len(g)), "agree": int(agree[g.index].sum())}
                for k, g in towers.groupby("stratum", sort=False)
            },
            "disagree": [
                {"scene_id": s, "bullet_stable": bool(b), "margin_mm": round(float(m), 2)}
                for s, b, m, ok in zip(towers["scene_id"], towers["stable"], towers["margin"], agree)
                if not ok
            ],
        }
        if "weight" in towers:
            row["projected_disagreements"] = round(float((towers["weight"] * ~agree).sum()), 1)
            row["pool"] = round(float(towers["weight"].sum()))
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
    if args.pool:
        print(
            "\n| setting | disagreements now agreeing | agreeing towers now disagreeing "
            "| projected disagreements on the pool | CPU ms per tower |\n|---|---:|---:|---:|---:|"
        )
        for r in rows:
            drawn = r["towers"] - r["disagreed"]
            now = drawn - (r["agree"] - r["agree_disagreed"])
            print(
                f"| {r['setting']} | {r['agree_disagreed']}/{r['disagreed']} | {now}/{drawn} "
                f"| {r['projected_disagreements']:g} of {r['pool']} | {r['cpu_ms_per_tower']:.0f} |"
            )
    if args.json:
        out = {"command": " ".join(["python", "benchmarks/measure_mujoco.py", *(argv or sys.argv[1:])])}
        out |= {"versions": versions("mujoco", "pybullet"), "rows": rows}
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(out, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
