"""Time one whole paper-scale ``teeter generate`` run (issue 16: at most 15 minutes on 2 cores).

Runs the real command line in a child process, on a new folder, and records its wall time, the CPU
time of the command and its workers (``RUSAGE_CHILDREN``), the load average before and after,
the versions and what the dataset holds. By default the mode the issue asks about: the paper
sampler at teeter's defaults (16 groups x 1000, natural rates, 128 px, one nudge, masks) with
``--engine mujoco --early-exit``; any other ``teeter generate`` flags can follow ``--``.

    nice -n 5 python benchmarks/measure_paper_scale.py --out /tmp/paper-scale \
        --json docs/results/paper-scale-mujoco-cpu.json
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from teeter import versions
from teeter.data.dataset import load_card, load_index

MODE = ("--per-group", "1000", "--engine", "mujoco", "--early-exit")


def measure(out: Path, flags: list[str], workers: int) -> dict[str, Any]:
    """One ``teeter generate`` run into the new folder ``out``, timed."""
    if out.exists():
        raise SystemExit(f"{out} exists: a resumed run would not time the whole dataset; choose a new --out")
    command = [sys.executable, "-m", "teeter.cli", "generate", "--out", str(out), "--workers", str(workers)]
    command += flags
    before, load_start, t0 = resource.getrusage(resource.RUSAGE_CHILDREN), os.getloadavg(), time.time()
    subprocess.run(command, check=True)
    wall, after = time.time() - t0, resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    index, card = load_index(out), load_card(out)
    return {
        "command": " ".join(["teeter", *command[3:]]),
        "versions": versions("pybullet", "mujoco"),
        "cpus": os.cpu_count(),
        "workers": workers,
        "load_start": [round(v, 2) for v in load_start],
        "load_end": [round(v, 2) for v in os.getloadavg()],
        "wall_seconds": round(wall, 1),
        "wall_minutes": round(wall / 60, 2),
        "cpu_seconds": round(cpu, 1),
        "cpu_minutes_over_workers": round(cpu / workers / 60, 2),
        "scenes": len(index),
        "stable": int(index["stable"].sum()),
        "by_group": {g: int(n) for g, n in index.groupby("group").size().items()},
        "parameters": card["parameters"],
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", type=Path, required=True, help="a new folder for the dataset")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--json", type=Path, default=None)
    p.add_argument("flags", nargs="*", help="teeter generate flags (after --); default: " + " ".join(MODE))
    args = p.parse_args(argv)
    result = measure(args.out, args.flags or list(MODE), args.workers)
    print(json.dumps({k: v for k, v in result.items() if k != "parameters"}, indent=1))
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(result, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
