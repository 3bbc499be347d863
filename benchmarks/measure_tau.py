"""Why tau = 1 cm: the distribution of each tower's largest block displacement after 2 s.

Simulates fresh candidate towers from every group with no threshold at all and reports how
far blocks of standing towers jitter while settling and how far blocks of falling towers go.
A good tau sits in the empty gap between the two modes.

    python benchmarks/measure_tau.py --per-group 40 --out docs/figures/tau.png
"""

from __future__ import annotations

import argparse
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from teeter.physics.simulation import TAU, simulate
from teeter.scene.samplers import sample_calibrated as sample_tower
from teeter.scene.tower import GROUPS, block_rng, parse_group


def max_displacement(job: tuple[str, int]) -> float:
    group = parse_group(job[0])
    return simulate(sample_tower(group, block_rng(1000, group, job[1]))).max_displacement


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--per-group", type=int, default=40)
    ap.add_argument("--out", default="docs/figures/tau.png")
    args = ap.parse_args()
    jobs = [(g.name, k) for g in GROUPS for k in range(args.per_group)]
    with ProcessPoolExecutor() as pool:
        disp = np.array(list(pool.map(max_displacement, jobs, chunksize=4)))
    still, moving = disp[disp <= TAU], disp[disp > TAU]
    gap = disp[(disp > 1e-3) & (disp < 0.05)]
    print(f"towers: {len(disp)}; at most tau ({TAU} m): {len(still)}, beyond: {len(moving)}")
    print(f"standing towers' largest displacement: median {np.median(still):.2e} m, max {still.max():.2e} m")
    print(f"falling towers' largest displacement: min {moving.min():.3f} m, median {np.median(moving):.3f} m")
    print(f"towers between 1 mm and 5 cm: {len(gap)}")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3))
    ax.hist(np.log10(np.maximum(disp, 1e-7)), bins=60, color="#8a6d3b")
    ax.axvline(np.log10(TAU), color="#b42318", label=f"tau = {TAU} m")
    ax.set_xlabel("log10 largest block displacement after 2 s (m)")
    ax.set_ylabel("towers")
    ax.legend()
    fig.tight_layout()
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=110)
    print(f"figure: {args.out}")


if __name__ == "__main__":
    main()
