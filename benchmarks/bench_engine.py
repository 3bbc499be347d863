"""Data-engine benchmark (issue 2, point 9): teeter against a naive pybullet loop on the same scenes.

Measures, per scene group, scenes per second for

* simulation alone: the naive reference (a fresh DIRECT client, Bullet's default solver settings,
  ``setTimeStep(1/1000)`` and 2000 plain ``stepSimulation`` calls, no early exit, one process,
  the same rigid bodies as teeter.physics.simulation: ``useMaximalCoordinates=True``), teeter's full record
  run and its label-only run; as extra information also pybullet's default multibody bodies
  (``useMaximalCoordinates=False``) and how often their label agrees;
* rendering alone at 128 px (the default) and 800 px (the paper's size);
* the whole per-candidate pipeline (``teeter.data.dataset.make_scene``: sample, full record run,
  fragility nudge, render) in one process, next to the naive pipeline (naive full run of the
  scene and of the same nudged scene, the same renderer);
* ``teeter.data.dataset.generate`` itself on all cores, next to the naive pipeline's cost for every
  candidate that generate considered, and a projection to the paper-scale dataset
  (16 groups x 1000 balanced scenes).

Labels (stable and the fragility flag) are compared wherever both label the same scene, and
teeter's final positions are compared bit for bit with the naive 1 ms-step loop.

    nice -n 10 python benchmarks/bench_engine.py --json docs/bench_engine.json

Results go to stdout as Markdown tables (docs/performance.md quotes them) and to ``--json``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import shutil
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from teeter import __version__
from teeter.data.dataset import GenerateConfig, SceneTask, generate, load_card, make_scene
from teeter.physics.bullet_world import pb
from teeter.physics.simulation import (
    CHECK_EVERY,
    DENSITY,
    DURATION,
    FRICTION,
    GRAVITY,
    HZ,
    RESTITUTION,
    TAU,
    nudged,
    simulate,
)
from teeter.rendering.renderer import DEFAULT_SIZE, render
from teeter.scene.samplers import TowerParams
from teeter.scene.samplers import sample_calibrated as sample_tower
from teeter.scene.tower import GROUPS, Scene, block_rng, parse_groups

NUDGE = 0.001


@dataclass
class NaiveResult:
    stable: bool
    final_positions: list[list[float]]
    final_orientations: list[list[float]]


def naive_simulate(scene: Scene, maximal: bool = True) -> NaiveResult:
    """The reference: a plain loop over 2000 Bullet steps of 1 ms at default solver settings,
    reading every block's position each 10 ms (the label: some block ever beyond tau)."""
    cid = pb.connect(pb.DIRECT)
    pb.setTimeStep(1.0 / HZ, physicsClientId=cid)
    pb.setGravity(0, 0, -GRAVITY, physicsClientId=cid)
    plane = pb.createCollisionShape(pb.GEOM_PLANE, physicsClientId=cid)
    ground = pb.createMultiBody(0, plane, useMaximalCoordinates=maximal, physicsClientId=cid)
    pb.changeDynamics(ground, -1, lateralFriction=FRICTION, restitution=RESTITUTION, physicsClientId=cid)
    bodies = []
    for b in scene.blocks:
        box = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=[s / 2 for s in b.size], physicsClientId=cid)
        body = pb.createMultiBody(
            DENSITY * b.volume,
            box,
            basePosition=b.position,
            baseOrientation=b.orientation,
            useMaximalCoordinates=maximal,
            physicsClientId=cid,
        )
        pb.changeDynamics(body, -1, lateralFriction=FRICTION, restitution=RESTITUTION, physicsClientId=cid)
        bodies.append(body)
    start = np.array([b.position for b in scene.blocks])
    stable = True
    for step in range(1, int(round(DURATION * HZ)) + 1):
        pb.stepSimulation(physicsClientId=cid)
        if stable and step % CHECK_EVERY == 0:
            now = np.array([pb.getBasePositionAndOrientation(i, physicsClientId=cid)[0] for i in bodies])
            stable = bool(np.linalg.norm(now - start, axis=1).max() <= TAU)
    states = [pb.getBasePositionAndOrientation(body, physicsClientId=cid) for body in bodies]
    pb.disconnect(cid)
    return NaiveResult(stable, [list(s[0]) for s in states], [list(s[1]) for s in states])


def candidate(group_name: str, index: int, seed: int) -> tuple[Scene, Scene]:
    """Candidate ``index`` of a group exactly as generate samples it, and its fragility nudge."""
    group = next(g for g in GROUPS if g.name == group_name)
    rng = block_rng(seed, group, index)
    scene = sample_tower(group, rng, TowerParams())
    scene.meta.update({"group": group_name, "index": index, "seed": seed})
    return scene, nudged(scene, rng, NUDGE)


def load() -> list[float]:
    return [round(v, 2) for v in os.getloadavg()]


def timed(fn: Any, *args: Any, **kwargs: Any) -> tuple[Any, float]:
    """The result and the CPU seconds this process spent on it (other agents' load on the shared
    cores does not inflate CPU time the way it inflates wall time)."""
    t0 = time.process_time()
    out = fn(*args, **kwargs)
    return out, time.process_time() - t0


def rate(n: int, seconds: float) -> float:
    return n / seconds if seconds > 0 else float("nan")


class NaivePipeline:
    """Naive cost of one candidate (full run of the scene and of its nudge, then render), cached."""

    def __init__(self, seed: int, size: int) -> None:
        self.seed, self.size = seed, size
        self.cache: dict[tuple[str, int], dict[str, Any]] = {}

    def __call__(self, group: str, index: int) -> dict[str, Any]:
        key = (group, index)
        if key not in self.cache:
            t0 = time.process_time()
            scene, nudge = candidate(group, index, self.seed)
            base = naive_simulate(scene)
            other = naive_simulate(nudge)
            render(scene, self.size).png()
            self.cache[key] = {
                "stable": base.stable,
                "fragile": other.stable != base.stable,
                "seconds": time.process_time() - t0,
            }
        return self.cache[key]


def bench_simulation(groups: list[str], n: int, seed: int, multibody: bool) -> list[dict[str, Any]]:
    rows = []
    for g in groups:
        scenes = [candidate(g, k, seed)[0] for k in range(n)]
        t = {"naive": 0.0, "multibody": 0.0, "full": 0.0, "label": 0.0}
        agree = agree_label = agree_mb = identical = stable = 0
        label_cpu: dict[bool, list[float]] = {True: [], False: []}
        load0 = load()
        for s in scenes:
            ref, dt = timed(naive_simulate, s)
            t["naive"] += dt
            full, dt = timed(simulate, s)
            t["full"] += dt
            lab, dt = timed(simulate, s, label_only=True)
            t["label"] += dt
            label_cpu[lab.stable].append(dt)
            agree += full.stable == ref.stable
            agree_label += lab.stable == ref.stable
            identical += (
                full.final_positions == ref.final_positions
                and full.final_orientations == ref.final_orientations
            )
            stable += ref.stable
            if multibody:
                mb, dt = timed(naive_simulate, s, maximal=False)
                t["multibody"] += dt
                agree_mb += mb.stable == ref.stable
        row = {
            "group": g,
            "scenes": n,
            "stable": stable,
            "naive_sps": rate(n, t["naive"]),
            "full_sps": rate(n, t["full"]),
            "label_sps": rate(n, t["label"]),
            "full_ratio": t["naive"] / t["full"],
            "label_ratio": t["naive"] / t["label"],
            "labels_agree_full": agree,
            "labels_agree_label_only": agree_label,
            "bit_identical_final_state": identical,
            "load": load0,
            "label_cpu_stable": label_cpu[True],
            "label_cpu_unstable": label_cpu[False],
        }
        if multibody:
            row |= {"multibody_sps": rate(n, t["multibody"]), "multibody_labels_agree": agree_mb}
        rows.append(row)
        print(f"  sim {g}: {json.dumps(row)}", file=sys.stderr)
    return rows


def bench_rendering(groups: list[str], n: int, n_big: int, seed: int) -> list[dict[str, Any]]:
    rows = []
    for g in groups:
        scenes = [candidate(g, k, seed)[0] for k in range(n)]
        load0 = load()
        t0 = time.process_time()
        for s in scenes:
            render(s, DEFAULT_SIZE).png()
        small = time.process_time() - t0
        t0 = time.process_time()
        for s in scenes[:n_big]:
            render(s, 800).png()
        big = time.process_time() - t0
        row = {
            "group": g,
            "sps_128": rate(n, small),
            "sps_800": rate(n_big, big),
            "n_800": n_big,
            "load": load0,
        }
        rows.append(row)
        print(f"  render {g}: {json.dumps(row)}", file=sys.stderr)
    return rows


def bench_pipeline(groups: list[str], n: int, seed: int, naive: NaivePipeline) -> list[dict[str, Any]]:
    cfg = GenerateConfig(seed=seed)
    rows = []
    for g in groups:
        load0 = load()
        ours = naive_s = 0.0
        agree = agree_fragile = 0
        by_label: dict[bool, list[float]] = {True: [], False: []}
        naive_by_label: dict[bool, list[float]] = {True: [], False: []}
        for k in range(n):
            task = SceneTask(g, k, seed, cfg.size, cfg.mask, cfg.nudges, cfg.tower, cfg.physics)
            out, dt = timed(make_scene, task)
            ours += dt
            ref = naive(g, k)
            naive_s += ref["seconds"]
            agree += out.sim.stable == ref["stable"]
            agree_fragile += out.sim.fragile == ref["fragile"]
            by_label[out.sim.stable].append(dt)
            naive_by_label[ref["stable"]].append(ref["seconds"])
        row = {
            "group": g,
            "scenes": n,
            "teeter_sps": rate(n, ours),
            "naive_sps": rate(n, naive_s),
            "ratio": naive_s / ours,
            "labels_agree": agree,
            "fragile_agree": agree_fragile,
            "load": load0,
            "cpu_stable": by_label[True],
            "cpu_unstable": by_label[False],
            "naive_cpu_stable": naive_by_label[True],
            "naive_cpu_unstable": naive_by_label[False],
        }
        rows.append(row)
        print(f"  pipeline {g}: {json.dumps(row)}", file=sys.stderr)
    return rows


def bench_generate(
    groups: list[str], per_group: int, seed: int, workers: int, naive: NaivePipeline, keep: Path | None
) -> dict[str, Any]:
    out = keep or Path(tempfile.mkdtemp(prefix="teeter-bench-"))
    if out.exists():
        shutil.rmtree(out)
    cfg = GenerateConfig(groups=tuple(groups), per_group=per_group, seed=seed)
    load0 = load()
    cpu0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    generate(out, cfg, workers=workers, progress=False)
    wall = time.perf_counter() - t0
    cpu1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    workers_cpu = (cpu1.ru_utime + cpu1.ru_stime) - (cpu0.ru_utime + cpu0.ru_stime)
    load1 = load()
    card = load_card(out)
    considered: dict[str, list[dict[str, Any]]] = {}
    ledger_seconds = 0.0
    for g in groups:
        lines = (out / "work" / f"{g}.jsonl").read_text().splitlines()
        rows = [json.loads(line) for line in lines]
        ledger_seconds += sum(r["seconds"] for r in rows)
        last = max(r["index"] for r in rows if r["accepted"])
        considered[g] = [r for r in rows if r["index"] <= last]
    cpu_per_wall = workers_cpu / ledger_seconds
    naive_s = 0.0
    agree = agree_fragile = fragile_checked = n_candidates = 0
    per_group_rows = []
    for g in groups:
        worker_s = 0.0
        for r in considered[g]:
            ref = naive(g, r["index"])
            naive_s += ref["seconds"]
            worker_s += r["seconds"]
            agree += ref["stable"] == r["stable"]
            if r["sim"]["fragile"] is not None:
                fragile_checked += 1
                agree_fragile += ref["fragile"] == r["sim"]["fragile"]
        n_candidates += len(considered[g])
        info = card["groups"][g]
        per_group_rows.append(
            {
                "group": g,
                "candidates": len(considered[g]),
                "natural_stable_rate": info["natural_stable_rate"],
                "worker_cpu_seconds_per_candidate": cpu_per_wall * worker_s / len(considered[g]),
            }
        )
    if keep is None:
        shutil.rmtree(out)
    return {
        "groups": len(groups),
        "per_group": per_group,
        "workers": workers,
        "scenes": per_group * len(groups),
        "candidates": n_candidates,
        "wall_seconds": wall,
        "scenes_per_second": per_group * len(groups) / wall,
        "workers_cpu_seconds": workers_cpu,
        "ideal_wall_seconds": workers_cpu / workers,
        "naive_seconds_same_candidates": naive_s,
        "ratio": naive_s / wall,
        "ideal_ratio": naive_s / (workers_cpu / workers),
        "labels_agree": agree,
        "fragile_agree": agree_fragile,
        "fragile_checked": fragile_checked,
        "load_before": load0,
        "load_after": load1,
        "by_group": per_group_rows,
    }


def stable_rates(groups: list[str], start: int, n: int, seed: int) -> dict[str, dict[str, Any]]:
    """Natural stable rate per group from label-only runs of candidates start..start+n-1 (the
    benchmark's other sections label candidates 0..start-1; both samples are pooled later)."""
    out = {}
    for g in groups:
        labels = [simulate(candidate(g, k, seed)[0], label_only=True).stable for k in range(start, start + n)]
        out[g] = {"stable": sum(labels), "scenes": n}
        print(f"  labels {g}: {out[g]}", file=sys.stderr)
    return out


def _mean(values: list[float], fallback: list[float]) -> float:
    pool = values or fallback
    return float(np.mean(pool)) if pool else 0.0


def projection(
    sim: list[dict[str, Any]],
    pipe: list[dict[str, Any]],
    rates: dict[str, dict[str, Any]],
    workers: int,
    target: int = 1000,
) -> dict[str, Any]:
    """Paper-scale estimate from CPU costs measured in one process, over ``workers`` cores.

    Per group: p, the natural stable rate (all labels this run saw); N = (target / 2) / min(p, 1 - p),
    the expected candidates for target/2 of the rarer label; c_s and c_u, the CPU seconds of
    make_scene on a stable and an unstable candidate; l_s and l_u, of a label-only run. If every
    candidate got the whole pipeline (teeter before commit 46c4718) it would cost
    N (p c_s + (1 - p) c_u). generate now only labels a candidate whose label's quota is full, so
    the target scenes cost make_scene and the N - target surplus of the commoner label costs l_s or
    l_u. The naive reference pays its per-candidate cost on all N candidates, in one process.
    """
    groups, totals = {}, {"current": 0.0, "proposed": 0.0, "naive": 0.0}
    for srow, prow in zip(sim, pipe, strict=True):
        g = srow["group"]
        s = srow["stable"] + rates.get(g, {}).get("stable", 0)
        n = srow["scenes"] + rates.get(g, {}).get("scenes", 0)
        p = min(max(s / n, 0.5 / n), 1 - 0.5 / n)
        big = (target / 2) / min(p, 1 - p)
        every = prow["cpu_stable"] + prow["cpu_unstable"]
        c_s, c_u = _mean(prow["cpu_stable"], every), _mean(prow["cpu_unstable"], every)
        labels = srow["label_cpu_stable"] + srow["label_cpu_unstable"]
        l_s, l_u = _mean(srow["label_cpu_stable"], labels), _mean(srow["label_cpu_unstable"], labels)
        naive_all = prow["naive_cpu_stable"] + prow["naive_cpu_unstable"]
        n_s, n_u = _mean(prow["naive_cpu_stable"], naive_all), _mean(prow["naive_cpu_unstable"], naive_all)
        current = big * (p * c_s + (1 - p) * c_u)
        surplus = (big - target) * (l_s if p >= 0.5 else l_u)
        proposed = target / 2 * (c_s + c_u) + surplus
        naive = big * (p * n_s + (1 - p) * n_u)
        groups[g] = {
            "stable_rate": round(p, 3),
            "labelled": n,
            "candidates": round(big),
            "current_min": current / workers / 60,
            "proposed_min": proposed / workers / 60,
            "naive_min": naive / 60,
        }
        totals["current"] += current / workers
        totals["proposed"] += proposed / workers
        totals["naive"] += naive
    return {
        "target_per_group": target,
        "workers": workers,
        "current_minutes": totals["current"] / 60,
        "proposed_minutes": totals["proposed"] / 60,
        "naive_minutes": totals["naive"] / 60,
        "current_ratio": totals["naive"] / totals["current"],
        "proposed_ratio": totals["naive"] / totals["proposed"],
        "groups": groups,
    }


def stable_exit_study(groups: list[str], n: int, seed: int) -> dict[str, Any]:
    """Would an early "stable" verdict be safe? Run the scene and its nudge (the runs that decide
    fragility) once each for the full 2 s, reading every block's speed every 10 ms, and judge
    offline rules "stable once, from t0 on, every block is slower than v and no block has moved
    more than tau/2" against the full run's label."""
    import teeter.physics.simulation as ph

    rules = [(t0, v) for t0 in (0.3, 0.5, 1.0) for v in (1e-2, 3e-3, 1e-3)]
    traces = []
    for g in groups:
        for k in range(n):
            for scene in candidate(g, k, seed):
                traces.append(_trace(scene, ph))
    out = []
    for t0, v in rules:
        wrong = exits = 0
        saved = 0.0
        for stable, times, speed, disp in traces:
            hit = next(
                (
                    t
                    for t, sp, d in zip(times, speed, disp, strict=True)
                    if t >= t0 and sp < v and d < TAU / 2
                ),
                None,
            )
            if hit is not None:
                exits += 1
                wrong += not stable
                saved += DURATION - hit
        out.append(
            {
                "t0": t0,
                "v": v,
                "runs": len(traces),
                "early_stable": exits,
                "wrong": wrong,
                "seconds_saved_per_run": saved / len(traces),
            }
        )
        print(f"  stable-exit rule {out[-1]}", file=sys.stderr)
    return {"runs": len(traces), "unstable": sum(not t[0] for t in traces), "rules": out}


def _trace(scene: Scene, ph: Any) -> tuple[bool, list[float], list[float], list[float]]:
    """Label, and per 10 ms the time, the fastest block's speed and the largest displacement."""
    cid = pb.connect(pb.DIRECT)
    try:
        pb.setPhysicsEngineParameter(
            fixedTimeStep=ph.CHECK_EVERY / HZ, numSubSteps=ph.CHECK_EVERY, physicsClientId=cid
        )
        pb.setGravity(0, 0, -GRAVITY, physicsClientId=cid)
        plane = pb.createCollisionShape(pb.GEOM_PLANE, physicsClientId=cid)
        ground = pb.createMultiBody(0, plane, useMaximalCoordinates=True, physicsClientId=cid)
        pb.changeDynamics(ground, -1, lateralFriction=FRICTION, restitution=RESTITUTION, physicsClientId=cid)
        ids = []
        for b in scene.blocks:
            box = pb.createCollisionShape(
                pb.GEOM_BOX, halfExtents=[x / 2 for x in b.size], physicsClientId=cid
            )
            body = pb.createMultiBody(
                DENSITY * b.volume,
                box,
                basePosition=b.position,
                baseOrientation=b.orientation,
                useMaximalCoordinates=True,
                physicsClientId=cid,
            )
            pb.changeDynamics(
                body, -1, lateralFriction=FRICTION, restitution=RESTITUTION, physicsClientId=cid
            )
            ids.append(body)
        p0 = np.array([b.position for b in scene.blocks])
        times, speed, disp = [], [], []
        for chunk in range(1, int(round(DURATION * HZ / ph.CHECK_EVERY)) + 1):
            pb.stepSimulation(physicsClientId=cid)
            pos = np.array([pb.getBasePositionAndOrientation(i, physicsClientId=cid)[0] for i in ids])
            vel = np.array([pb.getBaseVelocity(i, physicsClientId=cid)[0] for i in ids])
            times.append(chunk * ph.CHECK_EVERY / HZ)
            speed.append(float(np.linalg.norm(vel, axis=1).max()))
            disp.append(float(np.linalg.norm(pos - p0, axis=1).max()))
    finally:
        pb.disconnect(cid)
    return max(disp) <= TAU, times, speed, disp


def projection_summary(proj: dict[str, Any], n_groups: int) -> str:
    rows = [{"group": g, **v} for g, v in proj["groups"].items()]
    head = (
        f"## Projection: {n_groups} groups x {proj['target_per_group']} balanced scenes, "
        f"{DEFAULT_SIZE} px, 1 nudge, {proj['workers']} workers on otherwise idle cores\n\n"
    )
    body = table(
        rows,
        [
            ("group", "group", ""),
            ("labelled", "labels seen", "d"),
            ("stable_rate", "natural stable rate", ".3f"),
            ("candidates", "expected candidates", "d"),
            ("naive_min", "naive, 1 process (min)", ".1f"),
            ("current_min", "teeter, whole pipeline for every candidate (min)", ".1f"),
            ("proposed_min", "teeter now: surplus only labelled (min)", ".1f"),
        ],
    )
    foot = (
        f"\n\nTotal: naive {proj['naive_minutes']:.0f} min; teeter with the whole pipeline for every "
        f"candidate {proj['current_minutes']:.0f} min ({proj['current_ratio']:.2f}x); teeter now "
        f"{proj['proposed_minutes']:.0f} min ({proj['proposed_ratio']:.2f}x).\n"
    )
    return head + body + foot


def generate_summary(gen: dict[str, Any]) -> str:
    n = gen["candidates"]
    return (
        f"{gen['scenes']} balanced scenes ({gen['per_group']} per group x {gen['groups']} groups, "
        f"{n} candidates) in {gen['wall_seconds']:.1f} s wall = {gen['scenes_per_second']:.2f} scenes/s; "
        f"the naive pipeline on the same candidates: {gen['naive_seconds_same_candidates']:.1f} CPU s; "
        f"ratio {gen['ratio']:.2f}x by wall time. The workers' CPU time over {gen['workers']} cores "
        "(what an otherwise idle machine would take; it includes the up to 4 x workers - 1 tasks per "
        "group still in flight when the group fills, computed and discarded): "
        f"{gen['ideal_wall_seconds']:.1f} s, ratio {gen['ideal_ratio']:.2f}x. "
        f"Labels equal {gen['labels_agree']}/{n}; fragile flags equal {gen['fragile_agree']}/"
        f"{gen['fragile_checked']} (the candidates generate nudged: those of a label still wanted); "
        f"load before {gen['load_before']}, after {gen['load_after']}."
    )


def table(rows: list[dict[str, Any]], cols: list[tuple[str, str, str]]) -> str:
    head = "| " + " | ".join(c[1] for c in cols) + " |"
    sep = "|" + "|".join("---" for _ in cols) + "|"
    body = []
    for r in rows:
        cells = []
        for key, _, fmt in cols:
            v = r.get(key)
            cells.append(format(v, fmt) if isinstance(v, int | float) and fmt else str(v))
        body.append("| " + " | ".join(cells) + " |")
    return "\n".join([head, sep, *body])


def totals(rows: list[dict[str, Any]], rate_keys: list[str], count: str = "scenes") -> dict[str, Any]:
    """Scenes per second over all groups together (total scenes over total seconds)."""
    out: dict[str, Any] = {"group": "**all**"}
    for key in rate_keys:
        n = sum(r[count] for r in rows)
        out[key] = n / sum(r[count] / r[key] for r in rows)
    for key in rows[0]:
        if key not in out and all(isinstance(r[key], int) for r in rows):
            out[key] = sum(r[key] for r in rows)
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--groups", default="all", help="'all' or comma-separated group names")
    p.add_argument("--scenes", type=int, default=6, help="scenes per group for simulation and pipeline")
    p.add_argument("--render-scenes", type=int, default=6, help="scenes per group rendered at 128 px")
    p.add_argument("--render-800", type=int, default=2, help="scenes per group rendered at 800 px")
    p.add_argument("--per-group", type=int, default=6, help="scenes per group for the generate run (0: skip)")
    p.add_argument("--generate-groups", default=None, help="groups for the generate run (default: --groups)")
    p.add_argument("--workers", type=int, default=os.cpu_count() or 1, help="generate's workers")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument(
        "--label-scenes", type=int, default=24, help="extra label-only runs per group for the rates"
    )
    p.add_argument(
        "--stable-exit", type=int, default=0, help="candidates per group for the early-stable study"
    )
    p.add_argument("--no-multibody", action="store_true", help="skip the useMaximalCoordinates=False runs")
    p.add_argument(
        "--skip", default="", help="comma-separated sections to skip: sim,render,pipeline,generate"
    )
    p.add_argument("--keep", type=Path, default=None, help="keep the generated dataset here")
    p.add_argument("--json", type=Path, default=None, help="also write all figures to this JSON file")
    args = p.parse_args(argv)
    groups = [g.name for g in parse_groups(args.groups)]
    skip = set(filter(None, args.skip.split(",")))
    naive = NaivePipeline(args.seed, DEFAULT_SIZE)
    started = time.time()
    result: dict[str, Any] = {
        "command": " ".join(["python", "benchmarks/bench_engine.py", *(argv or sys.argv[1:])]),
        "teeter": __version__,
        "python": platform.python_version(),
        "pybullet": _version("pybullet"),
        "cpus": os.cpu_count(),
        "machine": platform.processor() or platform.machine(),
        "load_start": load(),
    }
    if "sim" not in skip:
        rows = bench_simulation(groups, args.scenes, args.seed, not args.no_multibody)
        rows.append(
            totals(
                rows, ["naive_sps", "full_sps", "label_sps", *(["multibody_sps"] * (not args.no_multibody))]
            )
        )
        for r in rows[-1:]:
            n = sum(x["scenes"] / x["naive_sps"] for x in rows[:-1])
            r["full_ratio"] = n / sum(x["scenes"] / x["full_sps"] for x in rows[:-1])
            r["label_ratio"] = n / sum(x["scenes"] / x["label_sps"] for x in rows[:-1])
        result["simulation"] = rows
        cols = [
            ("group", "group", ""),
            ("scenes", "scenes", "d"),
            ("stable", "stable", "d"),
            ("naive_sps", "naive /s", ".2f"),
            ("full_sps", "teeter full /s", ".2f"),
            ("full_ratio", "x", ".2f"),
            ("label_sps", "teeter label-only /s", ".2f"),
            ("label_ratio", "x", ".2f"),
            ("labels_agree_full", "labels = (full)", "d"),
            ("labels_agree_label_only", "labels = (label-only)", "d"),
            ("bit_identical_final_state", "final state bit-identical", "d"),
        ]
        if not args.no_multibody:
            cols += [
                ("multibody_sps", "multibody /s", ".2f"),
                ("multibody_labels_agree", "multibody labels =", "d"),
            ]
        cols.append(("load", "load 1/5/15", ""))
        print("## Simulation (one process, scenes per second)\n")
        print(table(rows, cols) + "\n")
    if "render" not in skip:
        rows = bench_rendering(groups, args.render_scenes, args.render_800, args.seed)
        result["rendering"] = rows
        n1 = sum(args.render_scenes / r["sps_128"] for r in rows)
        n8 = sum(args.render_800 / r["sps_800"] for r in rows)
        rows.append(
            {
                "group": "**all**",
                "sps_128": len(rows) * args.render_scenes / n1,
                "sps_800": len(rows) * args.render_800 / n8,
                "n_800": len(rows) * args.render_800,
            }
        )
        print("## Rendering (one process, scenes per second, PNG encoding included)\n")
        print(
            table(
                rows,
                [
                    ("group", "group", ""),
                    ("sps_128", "128 px /s", ".1f"),
                    ("sps_800", "800 px /s", ".2f"),
                    ("n_800", "scenes at 800", "d"),
                    ("load", "load 1/5/15", ""),
                ],
            )
            + "\n"
        )
    if "pipeline" not in skip:
        rows = bench_pipeline(groups, args.scenes, args.seed, naive)
        tot = totals(rows, ["teeter_sps", "naive_sps"])
        tot["ratio"] = tot["teeter_sps"] / tot["naive_sps"]
        rows.append(tot)
        result["pipeline"] = rows
        print("## Whole pipeline per candidate, one process (make_scene vs naive)\n")
        print(
            table(
                rows,
                [
                    ("group", "group", ""),
                    ("scenes", "scenes", "d"),
                    ("naive_sps", "naive /s", ".2f"),
                    ("teeter_sps", "teeter /s", ".2f"),
                    ("ratio", "x", ".2f"),
                    ("labels_agree", "labels =", "d"),
                    ("fragile_agree", "fragile =", "d"),
                    ("load", "load 1/5/15", ""),
                ],
            )
            + "\n"
        )
    if args.per_group and "generate" not in skip:
        gen_groups = [g.name for g in parse_groups(args.generate_groups)] if args.generate_groups else groups
        gen = bench_generate(gen_groups, args.per_group, args.seed, args.workers, naive, args.keep)
        result["generate"] = gen
        print(f"## generate, {args.workers} workers\n")
        print(generate_summary(gen) + "\n")
    if "simulation" in result and "pipeline" in result:
        rates = stable_rates(groups, args.scenes, args.label_scenes, args.seed) if args.label_scenes else {}
        proj = projection(result["simulation"][:-1], result["pipeline"][:-1], rates, args.workers)
        result["projection"] = proj
        print(projection_summary(proj, len(groups)))
    if args.stable_exit:
        study = stable_exit_study(groups, args.stable_exit, args.seed)
        result["stable_exit"] = study
        print(
            f"## Early 'stable' exit, offline study ({study['runs']} full runs: candidates and nudges, "
            f"{study['unstable']} unstable)\n"
        )
        print(
            table(
                study["rules"],
                [
                    ("t0", "from t0 (s)", ".1f"),
                    ("v", "all blocks slower than (m/s)", "g"),
                    ("early_stable", "runs it stops early", "d"),
                    ("wrong", "of them truly unstable", "d"),
                    ("seconds_saved_per_run", "simulated s saved per run", ".2f"),
                ],
            )
            + "\n"
        )
    result["load_end"] = load()
    result["seconds"] = time.time() - started
    print(
        f"Total benchmark time {result['seconds']:.0f} s; load at start {result['load_start']}, "
        f"at end {result['load_end']}."
    )
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(result, indent=1, default=float) + "\n")
    return 0


def _version(name: str) -> str | None:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version(name)
    except PackageNotFoundError:
        return None


if __name__ == "__main__":
    raise SystemExit(main())
