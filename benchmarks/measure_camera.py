"""How many depth-only overhangs a camera shows: the geometry behind the default camera.

For the first N candidates per 3D group (4B and 6B by default) of a sampler, every tower whose
analytic margin is negative is traced to its critical sub-stack: the centre of mass of the load
and the convex hull of the contacts it rests on. The overhang is *depth-only* when the vertical
line x = c_x crosses the hull (seen from the front, the centre is over the support) and the
centre lies beyond it in y. For each camera the overhang is projected into a 64 px picture:
the pixel distance between the centre and the support's edge, at the contact height. Reported:
how many depth-only overhangs there are, their median in px, and the fraction reaching 1 px.

    python benchmarks/measure_camera.py --sampler paper --per-group 200 --seed 1 --workers 2
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
from concurrent.futures import ProcessPoolExecutor
from typing import Any

import numpy as np
from scipy.spatial import ConvexHull

from teeter.judge.baselines import analytic_judge
from teeter.scene.camera import Camera, matrices, to_pixels
from teeter.scene.samplers import get_sampler
from teeter.scene.tower import Scene, block_rng, parse_group

CAMERAS = [
    Camera(pitch=p, yaw=y, framing=f)
    for f in ("auto", "metric")
    for p, y in ((12, 0), (25, 0), (35, 0), (45, 0), (25, 10), (35, 10))
]


def depth_overhang(scene: Scene) -> tuple[np.ndarray, np.ndarray] | None:
    """(centre, edge point) of a negative-margin tower's depth-only overhang, else None."""
    a = analytic_judge(scene)
    if a.margin >= 0 or not np.isfinite(a.margin):
        return None
    boxes = [(c.min(axis=0), c.max(axis=0)) for c in (b.corners() for b in scene.blocks)]
    load, todo = {a.critical}, [a.critical]
    while todo:
        k = todo.pop()
        for i, sup in enumerate(a.supports):
            if k in sup and i not in load:
                load.add(i)
                todo.append(i)
    pts, z = [], min(boxes[k][0][2] for k in load)
    for k in load:
        lo, hi = boxes[k]
        for j in a.supports[k]:
            if j in load:
                continue
            jlo, jhi = (lo, hi) if j < 0 else boxes[j]
            x0, x1, y0, y1 = max(lo[0], jlo[0]), min(hi[0], jhi[0]), max(lo[1], jlo[1]), min(hi[1], jhi[1])
            pts += [(x0, y0), (x1, y0), (x1, y1), (x0, y1)]
    vol = np.array([scene.blocks[k].volume for k in sorted(load)])
    com = (vol[:, None] * np.array([scene.blocks[k].position for k in sorted(load)])).sum(0) / vol.sum()
    ring = np.array(pts)[ConvexHull(np.array(pts)).vertices]
    ys = []
    for p, q in zip(ring, np.roll(ring, -1, axis=0), strict=True):
        if (p[0] - com[0]) * (q[0] - com[0]) <= 0 and p[0] != q[0]:
            ys.append(p[1] + (com[0] - p[0]) * (q[1] - p[1]) / (q[0] - p[0]))
    if not ys:
        return None  # seen from the front the centre is beside the support: not depth-only
    y_lo, y_hi = min(ys), max(ys)
    if y_lo <= com[1] <= y_hi:
        return None
    edge = y_hi if com[1] > y_hi else y_lo
    return np.array([com[0], com[1], z]), np.array([com[0], edge, z])


def one(job: tuple[str, str, int, int]) -> list[float] | None:
    sampler_name, group_name, seed, k = job
    group = parse_group(group_name)
    scene = get_sampler(sampler_name).sample(
        group, block_rng(seed, group, k), get_sampler(sampler_name).params()
    )
    found = depth_overhang(scene)
    if found is None:
        return None
    out = []
    for cam in CAMERAS:
        view, proj = matrices(scene, cam)
        px = to_pixels(np.array(found), 64, view, proj)
        out.append(float(np.linalg.norm(px[0] - px[1])))
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--sampler", default="paper")
    p.add_argument("--groups", default="4B-3D-Uni,4B-3D-NonUni,6B-3D-Uni,6B-3D-NonUni")
    p.add_argument("--per-group", type=int, default=200)
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    p.add_argument("--json", default=None)
    args = p.parse_args(argv)
    jobs = [(args.sampler, g, args.seed, k) for g in args.groups.split(",") for k in range(args.per_group)]
    with ProcessPoolExecutor(args.workers) as pool:
        found = [r for r in pool.map(one, jobs, chunksize=8) if r is not None]
    print(f"{args.sampler}: {len(found)} depth-only overhangs among {len(jobs)} candidates")
    print("| framing | pitch | yaw | median px at 64 px | reach 1 px |\n|---|---|---|---|---|")
    rows: list[dict[str, Any]] = []
    for i, cam in enumerate(CAMERAS):
        px = [r[i] for r in found]
        row = {
            **cam.__dict__,
            "median_px": statistics.median(px) if px else None,
            "reach_1px": sum(v >= 1 for v in px) / len(px) if px else None,
        }
        rows.append(row)
        print(
            f"| {cam.framing} | {cam.pitch:g} | {cam.yaw:g} "
            f"| {row['median_px']:.2f} | {row['reach_1px']:.2f} |"
        )
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"args": vars(args), "overhangs": len(found), "cameras": rows}, f, indent=2)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
