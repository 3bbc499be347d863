"""Make the ceiling ladder of docs/results.md#the-ceiling-ladder again: a fresh paper-sampler dataset,
then `teeter experiment ceiling` on it with the shipped `paper` model, and check what any ladder
must show (issue 21 point 2). With ``--record NAME`` the ladder's ceiling.json is copied to
docs/results/NAME.

    nice python benchmarks/measure_ceiling.py --per-group 40 --seed 41 --work /tmp/c40 \
        --record ceiling-small-cpu.json
    nice python benchmarks/measure_ceiling.py --per-group 250 --seed 43 --work /tmp/c250 \
        --record ceiling-250-per-group-cpu.json

The checks (accuracy goals live here, not in the timed tests): the analytic judge beats the
constant predictor pooled; the oracle's accuracy does not fall and the share under one pixel does
not grow as the pictures grow; every oracle cell is at or above its constant predictor.
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def teeter(*argv: str) -> float:
    """Run ``python -m teeter argv`` (failing loudly) and return its wall time in seconds."""
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "teeter", *argv], check=True)
    return time.perf_counter() - t0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--per-group", type=int, default=40)
    ap.add_argument("--seed", type=int, default=41, help="a seed no doc or test uses (not 0, 1, 2)")
    ap.add_argument(
        "--work", required=True, help="folder for the dataset (WORK/data) and the ladder (WORK/ladder)"
    )
    ap.add_argument("--record", default=None, help="copy ceiling.json to docs/results/RECORD")
    args = ap.parse_args()
    data, out = Path(args.work) / "data", Path(args.work) / "ladder"
    made = teeter(
        "generate", "--sampler", "paper", "--engine", "mujoco", "--early-exit", "--per-group",
        str(args.per_group), "--size", "64", "--seed", str(args.seed), "--nudges", "0", "--no-mask",
        "--workers", "1", "--quiet", "--out", str(data),
    )  # fmt: skip
    climbed = teeter(
        "experiment", "ceiling", "--data", str(data), "--out", str(out), "--picture-model", "paper"
    )
    result = json.loads((out / "ceiling.json").read_text())
    ladder = result["ladder"]
    constant = ladder["constant"]
    assert ladder["analytic"]["pooled"]["accuracy"] > constant["pooled"]["accuracy"]
    oracles = [ladder[f"visibility_{s}"] for s in result["sizes"]]
    for small, large in zip(oracles, oracles[1:]):
        assert small["pooled"]["accuracy"] <= large["pooled"]["accuracy"]
        assert small["under_one_pixel"] >= large["under_one_pixel"]
    for oracle in oracles:
        for g, c in oracle["cells"].items():
            assert c["accuracy"] >= constant["cells"][g]["accuracy"], g
    print(f"generate {made:.1f} s, ladder {climbed:.1f} s (wall)")
    for rung in ladder.values():
        print(f"{rung['title']}: {100 * rung['pooled']['accuracy']:.1f}%")
    if args.record:
        shutil.copy(out / "ceiling.json", ROOT / "docs" / "results" / args.record)
        print(ROOT / "docs" / "results" / args.record)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
