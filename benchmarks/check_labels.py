"""Re-label a dataset's scenes with the naive pybullet loop and count where the labels agree.

The naive loop is ``naive_simulate`` of bench_engine.py: a fresh DIRECT client, Bullet's default
solver settings, 2000 plain steps of 1 ms, no early exit. ``--bodies multibody`` builds the blocks
as pybullet builds them by default (``useMaximalCoordinates=False``), ``maximal`` as teeter does.
This checks "identical labels where both label the same scene" on many more scenes than the
benchmark's sample.

    python benchmarks/check_labels.py --data /work/data/paper --per-group 125 --bodies multibody \\
        --workers 2 --json /tmp/labels-multibody.json
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))

from bench_engine import naive_simulate  # noqa: E402
from teeter.data.dataset import load_index  # noqa: E402
from teeter.scene.tower import scene_from_dict  # noqa: E402


def relabel(job: tuple[str, str, bool]) -> tuple[str, bool]:
    scene_id, scene_json, maximal = job
    return scene_id, naive_simulate(scene_from_dict(json.loads(scene_json), check=False), maximal).stable


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--data", required=True, type=Path, help="dataset folder")
    p.add_argument("--per-group", type=int, default=0, help="first N scenes of each group (0: all)")
    p.add_argument("--bodies", choices=("multibody", "maximal"), default="multibody")
    p.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    p.add_argument("--json", type=Path, default=None, help="also write the figures here")
    args = p.parse_args(argv)

    df = load_index(args.data)
    if args.per_group:
        df = df.groupby("group", sort=False).head(args.per_group)
    jobs = [(r.scene_id, r.scene, args.bodies == "maximal") for r in df.itertuples()]
    t0, wall0 = resource.getrusage(resource.RUSAGE_CHILDREN), time.time()
    with ProcessPoolExecutor(args.workers) as pool:
        naive = dict(pool.map(relabel, jobs, chunksize=8))
    t1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (t1.ru_utime - t0.ru_utime) + (t1.ru_stime - t0.ru_stime)
    df = df.assign(naive=df["scene_id"].map(naive))
    rows = []
    for group, g in df.groupby("group", sort=False):
        differ = g[g["naive"] != g["stable"]]
        rows.append(
            {
                "group": group,
                "scenes": len(g),
                "agree": len(g) - len(differ),
                "differ": list(differ["scene_id"]),
            }
        )
    out = {
        "data": str(args.data),
        "bodies": args.bodies,
        "scenes": len(df),
        "agree": sum(r["agree"] for r in rows),
        "groups": rows,
        "reference_cpu_seconds": round(cpu, 1),
        "wall_seconds": round(time.time() - wall0, 1),
        "load": list(os.getloadavg()),
    }
    print("| group | scenes | labels agree | differing scenes |\n|---|---|---|---|")
    for r in rows:
        print(f"| {r['group']} | {r['scenes']} | {r['agree']} | {', '.join(r['differ']) or '-'} |")
    print(f"| **all** | {out['scenes']} | {out['agree']} | |")
    print(f"\nreference ({args.bodies}): {cpu:.0f} CPU-s for {len(df)} scenes, wall {out['wall_seconds']} s")
    if args.json:
        args.json.write_text(json.dumps(out, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
