"""What trajectories cost the labelling run (issue 24 point 1): each scene of a dataset simulated as
its card says it was labelled, once plainly and once with a 30 Hz recorder, interleaved scene by
scene so both see the same load, timed by this process's CPU time. With an early exit the
recorded run is stepped on to the end, which is most of its extra cost.

    PYTHONPATH=src nice python3 benchmarks/measure_trajectories.py DIR [--early-exit --engine mujoco]
"""

from __future__ import annotations

import argparse
import json
import time

from teeter.data.dataset import load_card, load_index
from teeter.data.trajectories import DEFAULT_RATE, dataset_setup, record
from teeter.physics.simulation import simulate
from teeter.scene.tower import scene_from_dict


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("data")
    ap.add_argument("--engine", default=None, help="engine (default: the dataset's)")
    ap.add_argument("--early-exit", action="store_true", help="simulate with the early exit")
    ap.add_argument("--rate", type=float, default=DEFAULT_RATE)
    args = ap.parse_args()
    physics, engine, early = dataset_setup(load_card(args.data))
    engine, early = args.engine or engine, args.early_exit or early
    scenes = [scene_from_dict(json.loads(s), check=False) for s in load_index(args.data)["scene"]]
    plain = recorded = 0.0
    for scene in scenes:
        t0 = time.process_time()
        a = simulate(scene, physics, engine=engine, early_exit=early)
        t1 = time.process_time()
        b, _ = record(scene, physics, args.rate, engine=engine, early_exit=early)
        t2 = time.process_time()
        assert a.to_dict() == b.to_dict()
        plain, recorded = plain + t1 - t0, recorded + t2 - t1
    n = len(scenes)
    print(
        json.dumps(
            {
                "scenes": n,
                "engine": engine,
                "early_exit": early,
                "plain_cpu_s_per_scene": round(plain / n, 4),
                "recorded_cpu_s_per_scene": round(recorded / n, 4),
                "extra_cpu_s_per_1000_scenes": round(1000 * (recorded - plain) / n, 1),
            }
        )
    )


if __name__ == "__main__":
    main()
