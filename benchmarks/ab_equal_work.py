"""Issue 16's equal work for two (or more) teeter checkouts, alternated, so that both see the same load.

One sample: in a fresh process that imports teeter from one ``--src``, ``generate --engine mujoco
--early-exit`` makes the label and 128 px picture of the first ``--per-group`` candidates of every
group (one process, no balancing, no nudge; after a one-per-group warm-up, so imports are not
counted), then the plain pybullet loop (``naive_simulate`` of bench_engine.py) and that
checkout's renderer run on the same scenes. Both are timed by the process's CPU time. Rounds
alternate the checkouts (A, B, A, B, ...), and the medians are reported: on a shared machine
single runs of the same code differ by 10-30%, more than most changes one wants to see.

    nice -n 15 python benchmarks/ab_equal_work.py --src /tmp/before/src --src src --rounds 3 \\
        --json docs/results/engines-ab-cpu.json
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

SAMPLERS = ("paper", "calibrated")


def one(sampler: str, per_group: int, work: Path) -> dict[str, float]:
    """One sample in this process (the teeter on PYTHONPATH)."""
    from bench_engine import naive_simulate
    from teeter.data.dataset import GenerateConfig, generate, load_index
    from teeter.rendering.renderer import DEFAULT_SIZE, render
    from teeter.scene.tower import scene_from_dict

    kw = dict(size=DEFAULT_SIZE, seed=0, balanced=False, nudges=0, sampler=sampler)
    kw.update(engine="mujoco", early_exit=True)
    generate(work / "warm", GenerateConfig(per_group=1, **kw), workers=1, progress=False)  # type: ignore[arg-type]
    t0 = time.process_time()
    generate(work / "run", GenerateConfig(per_group=per_group, **kw), workers=1, progress=False)  # type: ignore[arg-type]
    teeter_cpu = time.process_time() - t0
    scenes = [scene_from_dict(json.loads(s), check=False) for s in load_index(work / "run")["scene"]]
    sim = picture = 0.0
    for scene in scenes:
        t0 = time.process_time()
        naive_simulate(scene)
        t1 = time.process_time()
        render(scene, DEFAULT_SIZE).png()
        sim, picture = sim + t1 - t0, picture + time.process_time() - t1
    n = len(scenes)
    return {
        "scenes": n,
        "teeter_ms": 1000 * teeter_cpu / n,
        "plain_ms": 1000 * (sim + picture) / n,
        "plain_render_ms": 1000 * picture / n,
        "x_plain_loop": (sim + picture) / teeter_cpu,
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--src", action="append", type=Path, help="a checkout's src folder (give two or more)")
    p.add_argument("--rounds", type=int, default=3, help="samples per checkout and sampler (default 3)")
    p.add_argument("--per-group", type=int, default=4, help="candidates per group (the issue: 4)")
    p.add_argument("--samplers", default=",".join(SAMPLERS))
    p.add_argument("--json", type=Path, default=None)
    p.add_argument("--one", default=None, help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.one:
        work = Path(tempfile.mkdtemp(prefix="teeter-ab-"))
        try:
            print(json.dumps(one(args.one, args.per_group, work)))
        finally:
            shutil.rmtree(work, ignore_errors=True)
        return 0
    if not args.src or len(args.src) < 2:
        p.error("give --src at least twice: the checkouts to compare")
    result: dict[str, Any] = {
        "command": " ".join(["python", "benchmarks/ab_equal_work.py", *(argv or sys.argv[1:])]),
        "load_start": [round(v, 2) for v in os.getloadavg()],
        "samples": [],
    }
    for sampler in args.samplers.split(","):
        for r in range(args.rounds):
            for src in args.src:
                env = {**os.environ, "PYTHONPATH": str(src.resolve())}
                cmd = [sys.executable, __file__, "--one", sampler, "--per-group", str(args.per_group)]
                out = subprocess.run(cmd, env=env, check=True, capture_output=True, text=True).stdout
                sample = {"src": str(src), "sampler": sampler, "round": r, **json.loads(out.splitlines()[-1])}
                result["samples"].append(sample)
                print(json.dumps(sample), file=sys.stderr)
    result["load_end"] = [round(v, 2) for v in os.getloadavg()]
    result["medians"] = []
    print("| sampler | checkout | teeter ms per scene | plain loop ms (of which picture) | x plain loop |")
    print("|---|---|---:|---:|---:|")
    for sampler in args.samplers.split(","):
        for src in args.src:
            mine = [s for s in result["samples"] if s["sampler"] == sampler and s["src"] == str(src)]
            med = {
                k: statistics.median(s[k] for s in mine)
                for k in ("teeter_ms", "plain_ms", "plain_render_ms", "x_plain_loop")
            }
            result["medians"].append({"sampler": sampler, "src": str(src), **med})
            print(
                f"| {sampler} | {src} | {med['teeter_ms']:.1f} | {med['plain_ms']:.1f} "
                f"({med['plain_render_ms']:.1f}) | {med['x_plain_loop']:.2f} |"
            )
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(result, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
