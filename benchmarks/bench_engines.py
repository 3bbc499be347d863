"""Both engines and the early exit against the plain pybullet loop, at equal work (issue 16).

Equal work is the issue's: the label and a 128 px picture of the first ``--per-group``
candidates of every group, in one process, with no balancing and no nudge. The plain loop
(``naive_simulate`` of benchmarks/bench_engine.py: a fresh DIRECT client, 2000 plain 1 ms steps,
teeter's bodies) plus the same renderer is timed on exactly the candidates that
``teeter generate --workers 1 --natural --nudges 0`` makes in each mode, in the same run, by
CPU time of this process (``time.process_time``: generate runs inline with one worker). Labels of
every mode are compared with the plain loop's.

    nice -n 15 python benchmarks/bench_engines.py --per-group 4 --json docs/results/engines-cpu.json

With ``--project N`` it also times the paper-scale mode (``--engine mujoco --early-exit`` at the
defaults: 128 px, one nudge, natural rates) on N candidates per group and projects 16 x 1000 on
two cores.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

from bench_engine import naive_simulate
from teeter import versions
from teeter.data.dataset import GenerateConfig, generate, load_index
from teeter.rendering.renderer import DEFAULT_SIZE, render
from teeter.scene.samplers import SAMPLERS
from teeter.scene.tower import GROUPS, scene_from_dict

MODES = (("bullet", False), ("bullet", True), ("mujoco", False), ("mujoco", True))


def mode_name(engine: str, early: bool) -> str:
    return f"{engine}{' --early-exit' if early else ''}"


def run_generate(out: Path, config: GenerateConfig) -> float:
    """CPU seconds of ``generate`` with one worker (inline, in this process)."""
    if out.exists():
        shutil.rmtree(out)
    t0 = time.process_time()
    generate(out, config, workers=1, progress=False)
    return time.process_time() - t0


def bench_sampler(sampler: str, per_group: int, seed: int, work: Path) -> dict[str, Any]:
    base = GenerateConfig(
        per_group=per_group,
        size=DEFAULT_SIZE,
        seed=seed,
        balanced=False,
        nudges=0,
        sampler=sampler,
        mask=False,  # the plain loop draws the picture only
    )
    modes: dict[str, Any] = {}
    for engine, early in MODES:
        config = replace(base, engine=engine, early_exit=early)
        cpu = run_generate(work / f"{sampler}-{engine}-{early}", config)
        modes[mode_name(engine, early)] = {"cpu": cpu, "out": work / f"{sampler}-{engine}-{early}"}
    index = load_index(modes[mode_name(*MODES[0])]["out"])
    naive_cpu = naive_render = 0.0
    naive_labels = {}
    by_group: dict[str, dict[str, float]] = {g.name: {"naive": 0.0} for g in GROUPS}
    for _, row in index.iterrows():
        scene = scene_from_dict(json.loads(row["scene"]), check=False)
        t0 = time.process_time()
        result = naive_simulate(scene)
        t1 = time.process_time()
        render(scene, DEFAULT_SIZE).png()
        dt = time.process_time() - t0
        naive_cpu += dt
        naive_render += dt - (t1 - t0)
        by_group[row["group"]]["naive"] += dt
        naive_labels[row["scene_id"]] = result.stable
    out = {
        "sampler": sampler,
        "scenes": len(index),
        "naive_cpu": naive_cpu,
        "naive_render_cpu": naive_render,
        "modes": {},
    }
    for name, m in modes.items():
        idx = load_index(m["out"])
        agree = sum(bool(s) == naive_labels[i] for i, s in zip(idx["scene_id"], idx["stable"]))
        differ = [
            {"scene_id": i, "naive_stable": naive_labels[i], "margin_mm": round(float(mg), 2)}
            for i, s, mg in zip(idx["scene_id"], idx["stable"], idx["margin"])
            if bool(s) != naive_labels[i]
        ]
        out["modes"][name] = {
            "cpu": m["cpu"],
            "scenes_per_cpu_s": len(idx) / m["cpu"],
            "x_plain_loop": naive_cpu / m["cpu"],
            "labels_agree": agree,
            "disagree": differ,
        }
        shutil.rmtree(m["out"])
    out["naive_scenes_per_cpu_s"] = len(index) / naive_cpu
    out["stable"] = int(index["stable"].sum())
    return out


def project(per_group: int, seed: int, work: Path, workers: int = 2) -> dict[str, Any]:
    """The paper-scale mode on ``per_group`` candidates of each group, group by group, projected
    to 1000 per group (natural rates: every candidate is kept) over ``workers`` cores."""
    rows, total = [], 0.0
    for g in GROUPS:
        config = GenerateConfig(
            groups=(g.name,), per_group=per_group, seed=seed, engine="mujoco", early_exit=True
        )
        cpu = run_generate(work / f"project-{g.name}", config)
        shutil.rmtree(work / f"project-{g.name}")
        rows.append({"group": g.name, "cpu_s_per_scene": cpu / per_group})
        total += 1000 * cpu / per_group
    return {
        "per_group": per_group,
        "by_group": rows,
        "cpu_seconds_16000": total,
        "minutes_on_cores": total / workers / 60,
        "workers": workers,
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--per-group", type=int, default=4, help="candidates per group (the issue: 4)")
    p.add_argument(
        "--samplers",
        default=",".join(s for s in SAMPLERS if s != "cubes"),
        help="the paper family's samplers (the cube family's groups are not the paper's 16)",
    )
    p.add_argument("--seed", type=int, default=0)
    p.add_argument(
        "--project", type=int, default=0, help="candidates per group for the paper-scale projection"
    )
    p.add_argument("--json", type=Path, default=None)
    args = p.parse_args(argv)
    work = Path(tempfile.mkdtemp(prefix="teeter-engines-"))
    result: dict[str, Any] = {
        "command": " ".join(["python", "benchmarks/bench_engines.py", *(argv or sys.argv[1:])]),
        "versions": versions("pybullet", "mujoco"),
        "cpus": os.cpu_count(),
        "load_start": [round(v, 2) for v in os.getloadavg()],
        "samplers": [],
    }
    try:
        for sampler in args.samplers.split(","):
            r = bench_sampler(sampler, args.per_group, args.seed, work)
            result["samplers"].append(r)
            print(f"## {sampler} sampler: {r['scenes']} scenes ({r['stable']} stable), one process\n")
            print(
                "| mode | scenes per CPU-s | x plain pybullet loop | labels = plain loop "
                "| differing (margin mm) |"
            )
            print("|---|---:|---:|---:|---|")
            print(f"| plain pybullet loop + render | {r['naive_scenes_per_cpu_s']:.2f} | 1.00 | - | |")
            for name, m in r["modes"].items():
                diff = ", ".join(f"{d['scene_id']} ({d['margin_mm']:+.1f})" for d in m["disagree"])
                print(
                    f"| generate --engine {name} | {m['scenes_per_cpu_s']:.2f} | {m['x_plain_loop']:.2f} "
                    f"| {m['labels_agree']}/{r['scenes']} | {diff} |"
                )
            print()
        if args.project:
            proj = project(args.project, args.seed, work)
            result["projection"] = proj
            print(
                "Paper-scale projection (--engine mujoco --early-exit, 128 px, 1 nudge, natural, "
                f"paper sampler; "
                f"{args.project} candidates per group): {proj['cpu_seconds_16000']:.0f} CPU-s for 16 x 1000, "
                f"{proj['minutes_on_cores']:.1f} min on {proj['workers']} cores."
            )
    finally:
        shutil.rmtree(work, ignore_errors=True)
    result["load_end"] = [round(v, 2) for v in os.getloadavg()]
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(result, indent=1, default=str) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
