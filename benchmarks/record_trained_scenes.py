"""Record in the shipped listing which scenes a shipped model trained on (issue 26 point 2), for
models shipped before runs recorded them: the digests of the training half of a remake of the
model's training data (the card's commands, made with the code of the model's time).

    python benchmarks/record_trained_scenes.py --model paper --data DATA

DATA must be the model's own training data remade: same seed, sampler, groups, per-group count
and split rule (for ``paper``: ``teeter generate --out DATA --per-group 250 --size 64 --seed 0
--allow-reserved-seed --split legacy``). The listing's ``trained_scenes`` gets ``seed``, the
dataset's ``command`` and ``digests`` (:func:`teeter.scene.tower.scene_digest` of every training-half
scene: the ones the model fit on and was chosen on).
"""

from __future__ import annotations

import argparse
import json
import re
from pathlib import Path

from teeter.base.files import atomic_write
from teeter.data.dataset import load_card, load_index
from teeter.learn.checkpoints import LISTING, registry_folder
from teeter.scene.tower import scene_digest


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--model", required=True, help="a shipped model's name")
    ap.add_argument("--data", required=True, help="its training data, remade")
    ap.add_argument("--registry", default=None, help="default: the package's own")
    args = ap.parse_args()
    folder = registry_folder(args.registry)
    listing = json.loads((folder / LISTING).read_text())
    (entry,) = [e for e in listing["checkpoints"] if e["name"] == args.model]
    card, index = load_card(args.data), load_index(args.data)
    train = index[index["split"] == "train"]
    entry["trained_scenes"] = {
        "seed": card["parameters"]["seed"],
        "command": re.sub(r"--out \S+", "--out DATA", card["command"]),
        "digests": sorted(scene_digest(s) for s in train["scene"]),
    }
    atomic_write(Path(folder) / LISTING, (json.dumps(listing, indent=2) + "\n").encode())
    print(f"{args.model}: {len(train)} training scenes of seed {card['parameters']['seed']} recorded")


if __name__ == "__main__":
    main()
