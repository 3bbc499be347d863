"""A run folder (the layout :mod:`teeter.learn.training` describes): the files it holds
(:data:`RUN_FILES`), the checks before a run writes into one (:func:`refuse_foreign`,
:func:`refuse_other_run`, :func:`resume_or_refuse`), and what a run writes there: its record
(:func:`write_record`: config.json, splits.json) and, every epoch, its checkpoints and metrics
(:func:`write_checkpoint`: best.pt, last.pt, metrics.csv).
"""

from __future__ import annotations

import csv
import json
import math
import pickle
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import torch

from teeter import versions
from teeter.base.files import atomic_path, atomic_torch_save
from teeter.base.identity import differ, differing
from teeter.base.json_files import write_json
from teeter.data.dataset import DatasetError
from teeter.learn.networks import StabilityNet
from teeter.learn.trainconfig import ModelError, TrainConfig, TrainError

if TYPE_CHECKING:
    from teeter.learn.devices import Dist
    from teeter.learn.feeds import Feed


RUN_FILES = (
    "config.json",
    "splits.json",
    "metrics.csv",
    "last.pt",
    "best.pt",
    "predictions.csv",
    "eval.json",
)
"""The files a run folder holds (:mod:`teeter.learn.training`'s docstring lists them); a folder holding
any of them that is not a run of the same settings is never written into."""


WRITTEN = (*RUN_FILES, "fall-masks.png", "report.md", "report.html")
"""Every file training and evaluation write into a run folder: the temp files of these that a
killed run left are removed when the run is continued (:func:`teeter.base.files.sweep_temp`)."""


def refuse_other_run(run: Path, recorded: dict[str, Any], config: TrainConfig, done: int = 0) -> None:
    """TrainError unless ``config`` may continue the run recorded in ``run`` as ``recorded`` with
    ``done`` epochs finished: the same :meth:`TrainConfig.identity`, and at least ``done`` epochs.

    Epochs may grow, so a finished run can be trained on; the learning-rate schedule then follows
    the old length up to the epoch it was grown at (docs/learning.md).
    """
    had, now = TrainConfig.from_record(recorded).identity(), config.identity()
    diff = differing(had, now)
    if diff:
        raise TrainError(f"{run} was trained with other settings ({differ(diff)}); use another `out`")
    if config.epochs < done:
        raise TrainError(
            f"{run} has trained {done} epochs already; `epochs` must be at least {done} to continue it"
        )


def refuse_foreign(run: Path, cfg: TrainConfig) -> None:
    """TrainError, before any work, unless ``run`` can hold this run: a folder (or a path one can
    be made at) that holds no files named like a run's, or this run's own (a run killed before its
    first epoch ended holds config.json alone, and is started again)."""
    from teeter.base.files import writable_folder

    writable_folder(run)
    if (run / "last.pt").exists():
        return
    named = [n for n in RUN_FILES if (run / n).exists()]
    if not named:
        return
    try:
        recorded = json.loads((run / "config.json").read_text())["config"]
        TrainConfig.from_record(recorded).identity()
    except (OSError, ValueError, KeyError, TypeError, ModelError):
        raise TrainError(
            f"{run} holds {', '.join(named)} but no teeter run that can be continued; choose another `out` "
            "(nothing there is overwritten)"
        ) from None
    refuse_other_run(run, recorded, cfg)


@dataclass
class Learner:
    """The model and what changes with it step by step, and how far the run has got."""

    model: StabilityNet
    info: dict[str, Any]
    opt: torch.optim.Optimizer
    scaler: torch.amp.GradScaler
    start_epoch: int = 0
    history: list[dict[str, Any]] = field(default_factory=list)
    best: dict[str, Any] = field(
        default_factory=lambda: {"epoch": -1, "val_accuracy": -1.0, "val_loss": math.inf}
    )


def resume_or_refuse(run: Path, cfg: TrainConfig, resume: bool, learner: Learner) -> None:
    """Continue from RUN/last.pt when asked and it is the same run (:func:`refuse_other_run`);
    refuse a folder holding a run when not asked."""
    last = run / "last.pt"
    if not last.exists():
        return
    if not resume:
        raise TrainError(
            f"{run} already holds a run; pass `resume=True` to continue it or choose another `out`"
        )
    try:
        ckpt = torch.load(last, map_location="cpu", weights_only=True)
        recorded, done = ckpt["config"], ckpt["epoch"] + 1
    except (RuntimeError, KeyError, EOFError, OSError, TypeError, ValueError, pickle.UnpicklingError) as e:
        raise TrainError(
            f"{last} is not a teeter checkpoint ({type(e).__name__}); choose another `out`"
        ) from None
    refuse_other_run(run, recorded, cfg, done=done)
    learner.model.load_state_dict(ckpt["model_state"])
    learner.opt.load_state_dict(ckpt["optimizer"])
    learner.scaler.load_state_dict(ckpt["scaler"])
    learner.start_epoch, learner.history, learner.best = done, ckpt["history"], ckpt["best"]


def write_record(
    run: Path,
    cfg: TrainConfig,
    kind: str,
    feed: Feed,
    info: dict[str, Any],
    device: torch.device,
    use_amp: bool,
    dist: Dist,
) -> None:
    """RUN/config.json (what made the run) and RUN/splits.json (which scenes fit and validate)."""
    meta = {
        "config": json.loads(json.dumps(asdict(cfg))),
        "data_kind": kind,
        "model_info": info,
        "pretrained": bool(cfg.pretrained),
        "device": str(device),
        "amp": use_amp,
        "world_size": dist.world,
        "seeds": {"torch": cfg.seed, "split": feed.split_seed, "epoch": "seed * 1000 + epoch"},
        "counts": feed.counts,
        "data_seed": _data_seed(cfg.data),
        "steps_per_epoch": feed.steps,
        "versions": versions("torch", "torchvision", "numpy"),
        "threads": torch.get_num_threads(),
    }
    run.mkdir(parents=True, exist_ok=True)
    write_json(run / "config.json", meta)
    write_json(run / "splits.json", feed.splits, indent=None)


def _data_seed(data: str) -> int | None:
    """The seed the training data was generated with (its card's), None where none is recorded."""
    from teeter.data.dataset import load_card

    try:
        return load_card(data)["parameters"]["seed"]
    except (OSError, ValueError, KeyError, TypeError, DatasetError):
        return None


def write_checkpoint(run: Path, cfg: TrainConfig, learner: Learner, row: dict[str, Any]) -> None:
    """Record the epoch: best.pt when validation improved, last.pt and metrics.csv always."""
    learner.history.append(row)
    ckpt_model = {
        "model_state": learner.model.state_dict(),
        "model_info": learner.info,
        "size": cfg.size,
        "epoch": row["epoch"],
    }
    best = learner.best
    improved = row["val_accuracy"] > best["val_accuracy"] or (
        row["val_accuracy"] == best["val_accuracy"] and row["val_loss"] < best["val_loss"]
    )
    if improved:
        learner.best = {
            "epoch": row["epoch"],
            "val_accuracy": row["val_accuracy"],
            "val_loss": row["val_loss"],
        }
        atomic_torch_save(ckpt_model, run / "best.pt")
    atomic_torch_save(
        {
            **ckpt_model,
            "optimizer": learner.opt.state_dict(),
            "scaler": learner.scaler.state_dict(),
            "config": json.loads(json.dumps(asdict(cfg))),
            "history": learner.history,
            "best": learner.best,
        },
        run / "last.pt",
    )
    _write_metrics(run / "metrics.csv", learner.history)


def _write_metrics(path: Path, history: list[dict[str, Any]]) -> None:
    cols = ["epoch", "train_loss", "train_accuracy", "val_loss", "val_accuracy", "seconds"]
    with atomic_path(path) as tmp, tmp.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=cols)
        w.writeheader()
        for r in history:
            w.writerow({c: r.get(c) for c in cols})
