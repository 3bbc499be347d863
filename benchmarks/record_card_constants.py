"""Record in the shipped listing, for a shipped model, the constant predictor of its own test cells
and the groups it trained on (issue 27 point 2), so `teeter models` shows each accuracy beside the
score of a judge that only knows each group's majority answer, and `teeter predict` can name a
picture outside what the model learnt.

    python benchmarks/record_card_constants.py --model paper --data DATA
    python benchmarks/record_card_constants.py --model photo --data DATA --photos ../shared/real/lerer-photos

DATA must be the model's own data (remade with its card's commands): the digests of its training
half must equal the card's ``trained_scenes`` digests, and the model must score exactly the card's
accuracy on its test half, or nothing is written. For ``paper``: ``teeter generate --out DATA
--per-group 250 --size 64 --seed 0 --allow-reserved-seed --split legacy``; for ``photo``: ``teeter
generate --out DATA --groups cubes --per-group 700 --size 96 --nudges 0 --seed 0
--allow-reserved-seed --split legacy``. The constant comes from the test half's labels
(:func:`teeter.learn.checkpoints.constant_record`), the groups from the training half, and with
``--photos`` the photos' constant from their labels.csv (:func:`teeter.learn.checkpoints.photo_constant`).
"""

from __future__ import annotations

import argparse
import json
import os
import re
import sys
from pathlib import Path

from teeter.base.files import atomic_write
from teeter.data.dataset import load_card, load_index
from teeter.judge.scoring import score_predictions
from teeter.learn.checkpoints import ENV, LISTING, constant_record, groups_of, photo_constant, registry_folder
from teeter.learn.feeds import load_images
from teeter.learn.training import load_model, predict_tensor
from teeter.scene.tower import scene_digest


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--model", required=True, help="a shipped model's name")
    ap.add_argument("--data", required=True, help="its training data, remade")
    ap.add_argument("--photos", default=None, help="a photo folder it was scored on (labels.csv)")
    ap.add_argument("--registry", default=None, help="default: the package's own")
    args = ap.parse_args()
    if args.registry:
        os.environ[ENV] = args.registry
    folder = registry_folder(args.registry)
    listing = json.loads((folder / LISTING).read_text())
    (entry,) = [e for e in listing["checkpoints"] if e["name"] == args.model]
    card, index = load_card(args.data), load_index(args.data)
    train, test = index[index["split"] == "train"], index[index["split"] == "test"].reset_index(drop=True)
    if sorted(scene_digest(s) for s in train["scene"]) != sorted(entry["trained_scenes"]["digests"]):
        sys.exit(f"{args.data}'s training half is not the scenes {args.model} trained on; nothing written")
    model = load_model(args.model)
    p_fall = predict_tensor(model.net, load_images(args.data, test, model.size), model.device)
    scored = score_predictions(test.assign(p_fall=p_fall))
    if (
        scored["pooled"]["n"] != entry["accuracy"]["n"]
        or scored["pooled"]["accuracy"] != entry["accuracy"]["accuracy"]
    ):
        sys.exit(
            f"{args.model} scores {scored['pooled']['accuracy']} on {scored['pooled']['n']} test scenes of "
            f"{args.data}, not its card's {entry['accuracy']['accuracy']}; nothing written"
        )
    command = re.sub(r"--out \S+", "--out DATA", card["command"])
    entry["accuracy"]["constant"] = constant_record(
        scored["groups"],
        f"from the test-half labels of `{command}` (its training half's {len(train)} scene digests equal "
        "the card's trained_scenes, and the model scores the card's accuracy on its test half); "
        "benchmarks/record_card_constants.py",
    )
    entry["groups"] = list(groups_of(list(train["scene_id"])))
    if args.photos:
        from teeter.experiments.photo_folder import load_photos

        labels = load_photos(args.photos).labels
        if len(labels) != entry["accuracy"]["photos"]["n"]:
            sys.exit(
                f"{args.photos} holds {len(labels)} photos, not the card's {entry['accuracy']['photos']['n']}"
            )
        entry["accuracy"]["photos"]["constant"] = photo_constant(
            int(labels["falls"].sum()), len(labels), f"from {Path(args.photos).name}/labels.csv"
        )
    atomic_write(Path(folder) / LISTING, (json.dumps(listing, indent=2) + "\n").encode())
    c = entry["accuracy"]["constant"]
    print(
        f"{args.model}: accuracy {scored['pooled']['accuracy']:.4f} on {c['n']} test scenes, constant "
        f"{c['accuracy']:.4f} (mean over groups {c['mean_over_groups']:.4f}); "
        f"groups {', '.join(entry['groups'])}"
        + (
            f"; photos constant {entry['accuracy']['photos']['constant']['accuracy']:.2f}"
            if args.photos
            else ""
        )
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
