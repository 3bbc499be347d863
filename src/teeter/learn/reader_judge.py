"""A block reader put to use: its readings judged, per picture and over a dataset's split.

:func:`judge_pictures` gives p_fall for pictures as ``teeter predict`` prints it (and, with
``blocks``, writes each picture's read tower as a scene file ``teeter simulate`` reads);
:func:`evaluate_reader` scores a run on a split of a dataset, beside what the reading got right
(block count, centre and size errors against the stored geometry), into predictions.csv and
eval.json, as :func:`teeter.learn.training.evaluate` does for the end-to-end networks.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import pandas as pd
import torch

from teeter.base.files import atomic_path, atomic_write
from teeter.base.json_files import MadeBy, write_results
from teeter.data.datafolder import load_card, load_index
from teeter.judge.readings import JUDGES, judge_reading, match_blocks, reading_errors
from teeter.judge.scoring import score_predictions
from teeter.learn.foldercache import load_images, select_rows
from teeter.learn.reader import ReaderNet, Reading, lifted, load_reader, read
from teeter.learn.trainconfig import TrainError
from teeter.scene.camera import Camera
from teeter.scene.tower import Scene


def judged(
    reading: Reading, info: dict[str, Any], key: str, judge: str = "statics", samples: int | None = None
) -> float:
    """p_fall of one reading: the noisy observer with the reader's own error as its noise, with the
    reader's number of samples (``samples`` another)."""
    return judged_scene(reading.scene(Camera(**info["camera"])), info, key, judge, samples)


def judged_scene(
    scene: Scene, info: dict[str, Any], key: str, judge: str = "statics", samples: int | None = None
) -> float:
    """p_fall of a read tower already lifted and set down (:meth:`Reading.scene`), as :func:`judged`."""
    if not scene.blocks:
        return 0.0
    sigma = float(info.get("sigma") or 0.0)
    samples = (samples or int(info.get("samples", 1))) if sigma > 0 else 1
    return judge_reading(
        scene, sigma=sigma, samples=samples, seed=int(info.get("seed", 0)), key=key, judge=judge
    ).p_fall


def _judged(task: tuple[Reading, dict[str, Any], str, str, int | None]) -> float:
    return judged(*task)


def judge_pictures(
    net: ReaderNet,
    info: dict[str, Any],
    images: torch.Tensor,
    paths: Sequence[str],
    *,
    judge: str = "statics",
    blocks: str | Path | None = None,
) -> list[dict[str, Any]]:
    """``{"image", "p_fall", "falls", "n_blocks"}`` per picture (and ``blocks``, the scene file
    written under the folder ``blocks``, named for the picture's stem), as ``teeter predict`` prints."""
    rows = []
    camera = Camera(**info["camera"])
    for path, reading in zip(paths, read(net, images), strict=True):
        scene = reading.scene(camera)
        p = judged_scene(scene, info, Path(path).stem, judge)
        row: dict[str, Any] = {"image": str(path), "p_fall": round(p, 6), "falls": bool(p >= 0.5)}
        row["n_blocks"] = len(reading.fields)
        if blocks is not None:
            target = Path(blocks) / f"{Path(path).stem}.scene.json"
            target.parent.mkdir(parents=True, exist_ok=True)
            atomic_write(target, (scene.to_json() + "\n").encode())
            row["blocks"] = str(target)
        rows.append(row)
    return rows


def evaluate_reader(
    run: str | Path,
    data: str | Path,
    groups: tuple[str, ...] | None = None,
    *,
    split: str = "test",
    judge: str = "statics",
    samples: int | None = None,
    workers: int = 1,
    write: bool = True,
) -> dict[str, Any]:
    """Score the reader in ``run`` on ``split`` of ``groups`` (None: the groups it trained on):
    stability from its readings, and the readings against the stored geometry (each lifted through
    its picture's own view, so errors are in metres), on ``workers`` processes. Writes
    predictions.csv and eval.json."""
    if judge not in JUDGES:
        raise TrainError(f"unknown judge {judge!r}; choose one of: {', '.join(JUDGES)}")
    net, info = load_reader(run)
    groups = groups or (tuple(info["train_groups"]) if info.get("train_groups") else None)
    rows = select_rows(load_index(data), groups, split).reset_index(drop=True)
    if rows.empty:
        raise TrainError(f"no {split} scenes in {data} for groups {groups}")
    card_camera = load_card(data)["parameters"]["camera"]
    readings = read(net, load_images(data, rows, info["size"]))
    matches = []
    for text, reading in zip(rows["scene"], readings, strict=True):
        matches.append(match_blocks(*lifted(text, reading, card_camera)))
    tasks = [(r, info, key, judge, samples) for r, key in zip(readings, rows["scene_id"], strict=True)]
    if workers > 1:
        from concurrent.futures import ProcessPoolExecutor

        with ProcessPoolExecutor(workers) as pool:
            p_fall = list(pool.map(_judged, tasks, chunksize=32))
    else:
        p_fall = [_judged(t) for t in tasks]
    frame = pd.DataFrame(
        {
            "scene_id": rows["scene_id"],
            "group": rows["group"],
            "stable": rows["stable"].astype(bool),
            "p_fall": p_fall,
            "n_read": [len(r.fields) for r in readings],
        }
    )
    out = {
        "model": "reader",
        "size": info["size"],
        "best_epoch": info["epoch"],
        "split": split,
        "judge": judge,
        "sigma": info.get("sigma"),
        "samples": samples or info.get("samples"),
        **score_predictions(frame),
        "reading": reading_errors(matches, list(frame["group"])),
    }
    asked = {"run": str(run), "data": str(data), "groups": groups, "split": split, "samples": samples}
    made = MadeBy.now(None, asked, "torch")
    if write:
        with atomic_path(Path(run) / "predictions.csv") as tmp:
            frame.to_csv(tmp, index=False, float_format="%.6f")
        write_results(Path(run) / "eval.json", out, made)
    return made.stamp(out)
