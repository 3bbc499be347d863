"""Train a stability classifier on a dataset's training half and evaluate it on the test half.

A run folder RUN holds (docs/learning.md):

    RUN/config.json       the TrainConfig, the model record (pretrained or not), seeds, device, versions
    RUN/splits.json       the scene ids used to fit and to validate (all from the training half)
    RUN/metrics.csv       one row per epoch: train loss/accuracy, validation loss/accuracy, seconds
    RUN/last.pt           the checkpoint written after every epoch (``--resume`` starts from it)
    RUN/best.pt           the weights of the epoch with the best validation accuracy
    RUN/predictions.csv   scene_id, group, stable, p_fall for every evaluated test image
    RUN/eval.json         accuracy, balanced accuracy, ROC-AUC, Wilson 95% CI, base rate, confusion, per group

The test half is read only by :func:`evaluate`, after training, and never to choose a checkpoint.
The pictures come from :mod:`teeter.learn.feeds` (a dataset folder decoded once and cached, or tar shards
streamed every epoch). Under ``torchrun`` the loop runs DistributedDataParallel (gloo on CPU, nccl
on GPU); rank 0 alone writes.

This module holds a whole run (:func:`train_and_evaluate`) and its evaluation (:func:`evaluate`,
:func:`evaluate_masks`), and names everything of the learning stage where it has long been
importable: the loop (:mod:`teeter.learn.trainloop`), the run folder (:mod:`teeter.learn.runfolder`), devices
and processes (:mod:`teeter.learn.devices`), loading and prediction (:mod:`teeter.learn.inference`) and the
pictures (:mod:`teeter.learn.feeds`).
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import pandas as pd
import torch

from teeter import versions as versions
from teeter.base.errors import TeeterWarning as TeeterWarning
from teeter.base.files import atomic_path, sweep_temp
from teeter.base.files import atomic_torch_save as atomic_torch_save
from teeter.base.json_files import MadeBy, write_results
from teeter.data.dataset import DatasetError as DatasetError
from teeter.data.dataset import load_index
from teeter.data.verify import DEFAULT_LEVEL
from teeter.judge.scoring import metrics, roc_auc, score_predictions, wilson
from teeter.learn.checkpoints import resolve_model as resolve_model
from teeter.learn.devices import DEVICE_TYPES as DEVICE_TYPES
from teeter.learn.devices import Dist, pick_device, set_cpu_threads
from teeter.learn.devices import end_distributed as end_distributed
from teeter.learn.devices import init_distributed as init_distributed
from teeter.learn.feeds import Feed as Feed
from teeter.learn.feeds import open_source
from teeter.learn.foldercache import carve_validation, decode_image, labels_fall, load_images, select_rows
from teeter.learn.foldercache import check_fraction as check_fraction
from teeter.learn.foldercache import read_picture as read_picture
from teeter.learn.inference import (
    SizeWarning,
    TrainedModel,
    load_model,
    predict,
    predict_images,
    predict_masks,
    predict_tensor,
    predict_with_model,
)
from teeter.learn.inference import write_fall_png as write_fall_png
from teeter.learn.networks import StabilityNet
from teeter.learn.networks import build_model as build_model
from teeter.learn.networks import check_pretrained as check_pretrained
from teeter.learn.runfolder import RUN_FILES as RUN_FILES
from teeter.learn.runfolder import WRITTEN, refuse_other_run
from teeter.learn.shardstream import ShardStream, in_validation
from teeter.learn.trainconfig import MIRRORS as MIRRORS
from teeter.learn.trainconfig import NOT_IDENTITY as NOT_IDENTITY
from teeter.learn.trainconfig import ModelError as ModelError
from teeter.learn.trainconfig import TrainConfig, TrainError
from teeter.learn.trainconfig import default_lr as default_lr
from teeter.learn.trainconfig import recorded_config as recorded_config
from teeter.learn.trainloop import TrainResult, mirror, train
from teeter.learn.trainloop import check_config as check_config
from teeter.learn.trainloop import mask_loss as mask_loss
from teeter.learn.trainloop import recalibrate_batchnorm as recalibrate_batchnorm


def evaluate(
    run: str | Path,
    data: str | Path,
    groups: tuple[str, ...] | None = None,
    *,
    split: str = "test",
    device: str = "auto",
    write: bool = True,
    threads: int | None = None,
) -> dict[str, Any]:
    """Score a run's best checkpoint on one split of ``groups``; write predictions.csv and eval.json.

    Returns ``{"pooled": metrics, "groups": {group: metrics}, "model": ..., "pretrained": ...}``.
    """
    run = Path(run)
    dev = pick_device(device)
    set_cpu_threads(threads)
    model, meta = load_model(run, dev)
    parts = [
        rows.assign(stable=rows["stable"].astype(bool), p_fall=predict_tensor(model, x, dev))
        for x, rows in open_source(data).scenes(groups, split, meta["size"])
    ]
    if not parts:
        raise TrainError(f"no {split} scenes in {data} for groups {groups}")
    preds = pd.concat(parts, ignore_index=True)
    out = {
        "model": meta["model_info"]["model"],
        "pretrained": bool(meta["model_info"]["pretrained"]),
        "size": meta["size"],
        "best_epoch": meta["epoch"],
        "split": split,
        **score_predictions(preds),
    }
    if model.has_masks:
        out["target"] = model.target
        out["masks"] = evaluate_masks(model, data, groups, split, meta["size"], dev, run if write else None)
    made = MadeBy.now(None, {"run": str(run), "data": str(data), "groups": groups, "split": split}, "torch")
    if write:
        sweep_temp(run, WRITTEN)
        with atomic_path(run / "predictions.csv") as tmp:
            preds.to_csv(tmp, index=False, float_format="%.6f")
        write_results(run / "eval.json", out, made)
    return made.stamp(out)


GALLERY = 8
"""Unstable test scenes shown in a run's fall-mask gallery (evenly spread over the test half)."""


def evaluate_masks(
    model: StabilityNet,
    data: str | Path,
    groups: tuple[str, ...] | None,
    split: str,
    size: int,
    device: torch.device,
    run: Path | None = None,
) -> dict[str, Any]:
    """Fall-mask metrics (:func:`teeter.judge.scoring.mask_scores`) of a model with a fall mask on the
    unstable scenes of one split of a dataset folder with block masks; with ``run``, also
    RUN/fall-masks.png (the gallery) and RUN/report.md and report.html (the metrics beside the
    baselines, and the gallery). A dataset without block masks (or tar shards) gets a note instead."""
    from teeter.base import report
    from teeter.judge.fall_mask_report import mask_blocks, plot_fall_masks
    from teeter.judge.scoring import MaskScene, mask_scores
    from teeter.learn.feeds import read_block_mask
    from teeter.physics.statics import BaselineError, analytic_judge
    from teeter.scene.tower import scene_from_dict

    if open_source(data).kind != "folder":
        return {"note": "tar shards carry no per-block record; score fall masks on a dataset folder"}
    rows = select_rows(load_index(data), groups, split)
    rows = rows[~rows["stable"].astype(bool)].reset_index(drop=True)
    if "mask" not in rows.columns or rows["mask"].isna().any():
        return {"note": f"{data} has no block masks; re-render it with block masks to score fall masks"}
    images = load_images(data, rows, size)
    probs = predict_masks(model, images, device)
    scenes = []
    for row, prob in zip(rows.itertuples(index=False), probs, strict=True):
        scene = scene_from_dict(json.loads(row.scene), check=False)
        stored = getattr(row, "critical_stack", None)
        critical: tuple[int, ...] | None = None if stored is None else tuple(int(k) for k in stored)
        if critical is None:
            try:
                critical = tuple(analytic_judge(scene).critical_stack)
            except BaselineError:
                pass
        scenes.append(
            MaskScene(
                prob=prob,
                block_mask=read_block_mask(Path(data) / row.mask, size),
                moved=tuple(int(k) for k in row.moved),
                first_exceeded=tuple(math.nan if t is None else float(t) for t in row.first_exceeded),
                heights=tuple(float(b.position[2]) for b in scene.blocks),
                critical=critical,
            )
        )
    scores = mask_scores(scenes)
    if run is not None and scenes:
        shown = sorted({round(k * (len(scenes) - 1) / max(1, GALLERY - 1)) for k in range(GALLERY)})
        figure = plot_fall_masks(
            [images[k].permute(1, 2, 0).numpy() for k in shown],
            [scenes[k].falling() for k in shown],
            [scenes[k].prob for k in shown],
            [f"{rows['scene_id'][k]}" for k in shown],
            run / "fall-masks.png",
        )
        title = f"Fall masks of {run.name}"
        blocks = [report.Heading(title), *mask_blocks(scores, figure, run)]
        report.write(blocks, run / "report.md", run / "report.html", title=title)
    return scores


def train_and_evaluate(
    config: TrainConfig,
    *,
    resume: bool = False,
    progress: bool = True,
    label: str | None = None,
    verify: str | None = DEFAULT_LEVEL,
) -> dict[str, Any]:
    """Train (or finish training), then evaluate on the test halves of ``test_groups``; {} on every
    process but the first under torchrun. ``label`` names the progress bar; ``verify`` is
    :func:`train`'s."""
    cfg = config.resolved()
    result = train(cfg, resume=resume, progress=progress, label=label, verify=verify)
    if not result.dist.main:
        return {}
    ev = evaluate(
        cfg.out, cfg.data, cfg.test_groups or cfg.train_groups, device=cfg.device, threads=cfg.threads
    )
    ev["train_seconds"] = round(result.seconds, 2)
    ev["best_val_accuracy"] = result.best_val_accuracy
    return write_results(Path(cfg.out) / "eval.json", ev, MadeBy.of(ev))


__all__ = [
    "DatasetError",
    "Dist",
    "ShardStream",
    "SizeWarning",
    "TrainConfig",
    "TrainError",
    "TrainResult",
    "TrainedModel",
    "carve_validation",
    "decode_image",
    "end_distributed",
    "evaluate",
    "in_validation",
    "labels_fall",
    "load_images",
    "load_model",
    "metrics",
    "mirror",
    "predict",
    "predict_images",
    "predict_with_model",
    "refuse_other_run",
    "select_rows",
    "train",
    "train_and_evaluate",
    "roc_auc",
    "wilson",
]
"""``ShardStream``, ``load_images``, ``decode_image``, ``carve_validation`` ... live in
:mod:`~teeter.learn.feeds`
and are named here too, where the docs have long shown them."""
