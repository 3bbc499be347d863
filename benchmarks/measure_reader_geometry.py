"""The geometry learner on the block reader's readings (issue 25, point 2): perception, then learned
physics. The reader reads every picture of a dataset; each reading is lifted through a camera at the
dataset's angles and the distance it read and set down, exactly as ``teeter predict`` does; the
geometry learner of the ceiling ladder (:mod:`teeter.learn.geometry_net`) is trained from scratch on
the readings of the training half (its epoch chosen on a validation share of them) and scored on the
readings of the test half, per cell beside the constant predictor. The results go into the reader's
results file under ``geometry_learner_on_readings``.

    python benchmarks/measure_reader_geometry.py --run RUN --data DATA \
        --json docs/results/reader-paper-size-cpu.json

The reader trained on the training half's pictures, so its readings of them are somewhat better than
of the test half's (validation loss 0.26 against 0.22 on the pictures it fitted): the learner is
trained on readings a little cleaner than those it is scored on.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import pandas as pd

from measure_reader import means  # noqa: E402  (the sibling script: one pooled summary for both)
from teeter.base.files import atomic_write
from teeter.data.datafolder import load_index
from teeter.experiments.cells import cell
from teeter.judge.scoring import metrics
from teeter.learn.foldercache import load_images, select_rows
from teeter.learn.geometry_config import GeometryConfig
from teeter.learn.geometry_net import predict_geometry, train_geometry
from teeter.learn.reader import load_reader, read
from teeter.scene.camera import Camera


def readings(run: str, data: str, split: str) -> pd.DataFrame:
    """The split's index rows with ``scene`` replaced by what the reader read in each picture."""
    net, info = load_reader(run)
    rows = select_rows(load_index(data), None, split).reset_index(drop=True)
    camera = Camera(**info["camera"])
    scenes = []
    for i in range(0, len(rows), 1000):
        part = rows.iloc[i : i + 1000]
        for r in read(net, load_images(data, part, info["size"])):
            s = r.scene(camera)
            scenes.append(
                s.to_json()
                if s.blocks
                else json.dumps({"blocks": [{"size": [1e-3] * 3, "position": [0, 0, 5e-4]}]})
            )
    return rows.assign(scene=scenes)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--run", required=True)
    ap.add_argument("--data", required=True)
    ap.add_argument("--json", required=True, help="the reader's results file, to which the cells are added")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()

    train, test = readings(args.run, args.data, "train"), readings(args.run, args.data, "test")
    run = train_geometry(train, GeometryConfig(seed=args.seed), progress=True)
    p_fall = predict_geometry(run.net, test)
    cells = {}
    for g, part in test.assign(p_fall=p_fall).groupby("group", sort=False):
        cells[g] = cell(metrics(part["stable"].astype(bool).to_numpy(), part["p_fall"].to_numpy()))
    path = Path(args.json)
    out = json.loads(path.read_text())
    order = [g for g in out["general"] if g in cells]
    cells = {g: cells[g] for g in order}
    out["geometry_learner_on_readings"] = {
        "note": "the ceiling ladder's geometry learner (GeometryConfig defaults, seed "
        f"{args.seed}) trained from scratch on the reader's readings of the training half, its epoch "
        "chosen on a 20% validation share of them, scored on the readings of the test half",
        "command": f"python benchmarks/measure_reader_geometry.py --run RUN --data DATA --json {args.json}",
        "training": run.record(),
        "general": cells,
        "general_pooled": means(cells),
    }
    atomic_write(path, (json.dumps(out, indent=1) + "\n").encode())
    for g, c in cells.items():
        bal = 100 * (c["balanced_accuracy"] or 0.5)
        acc, const = 100 * c["accuracy"], 100 * c["majority_accuracy"]
        print(f"{g:14s} {c['n']:4d} constant {const:.1f} learner {acc:.1f} ({bal:.1f})")
    print(json.dumps(out["geometry_learner_on_readings"]["general_pooled"], indent=1))


if __name__ == "__main__":
    main()
