"""The training loop: :func:`train` fits a model on the training half of a dataset folder or of
tar shards, one epoch at a time (learning-rate warm-up and cosine decay, mirror augmentation,
the fall-mask loss), validates it after each epoch with batch-norm statistics recomputed on the
training pictures, and writes the run folder (:mod:`teeter.learn.runfolder`). Under ``torchrun`` it runs
DistributedDataParallel (gloo on CPU, nccl on GPU); rank 0 alone writes.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from teeter.base.files import sweep_temp
from teeter.data.verify import DEFAULT_LEVEL
from teeter.learn.devices import Dist, autocast, init_distributed, pick_device, set_cpu_threads
from teeter.learn.feeds import Feed, open_source
from teeter.learn.foldercache import check_fraction
from teeter.learn.inference import predict_tensor
from teeter.learn.networks import StabilityNet, build_model, check_pretrained
from teeter.learn.runfolder import (
    WRITTEN,
    Learner,
    refuse_foreign,
    resume_or_refuse,
    write_checkpoint,
    write_record,
)
from teeter.learn.trainconfig import TrainConfig, TrainError


@dataclass
class TrainResult:
    """What :func:`train` did: the run folder, its best epoch by validation accuracy, every
    epoch's row and the seconds it took."""

    run: Path
    best_epoch: int
    best_val_accuracy: float
    history: list[dict[str, Any]] = field(default_factory=list)
    seconds: float = 0.0
    dist: Dist = Dist()
    """The process this was (rank 0 alone wrote the run folder)."""


def mirror(images: torch.Tensor, flip: torch.Tensor) -> torch.Tensor:
    """Left-right mirror the images where ``flip`` is true (``mirror="flip"``).

    The flipped picture shifted one pixel right (the renderer's pixel-centre convention) has the
    mirrored tower's (x -> -x) silhouette exactly, but its light comes from the mirrored side: it
    is the picture of the mirrored tower lit from the right, not the renderer's picture of it
    (``mirror="render"`` is that). The label is kept: the mirrored tower has the same fate under
    ideal physics, and under Bullet on all but a few towers within millimetres of the edge.
    """
    return torch.where(flip.view(-1, 1, 1, 1), images.flip(-1).roll(1, dims=-1), images)


def mask_loss(pixels: torch.Tensor, fall: torch.Tensor) -> torch.Tensor:
    """The fall-mask loss: mean per-pixel BCE plus the soft Dice loss over the whole batch.

    Falling pixels are a few percent of a picture, so BCE alone learns to say "nothing falls";
    Dice over the batch (not per picture, so standing towers with empty masks need no special
    case) weighs the falling pixels as a set, whatever their number.
    """
    t = fall.float()
    bce = nn.functional.binary_cross_entropy_with_logits(pixels, t)
    p = torch.sigmoid(pixels)
    dice = 1 - (2 * (p * t).sum() + 1) / (p.sum() + t.sum() + 1)
    return bce + dice


def _lr_at(step: int, total: int, base: float) -> float:
    """Linear warm-up over the first 5% of steps, then cosine down to 5% of the base rate."""
    warm = max(1, int(0.05 * total))
    if step < warm:
        return base * (step + 1) / warm
    t = (step - warm) / max(1, total - warm)
    return base * (0.05 + 0.95 * 0.5 * (1 + math.cos(math.pi * min(1.0, t))))


def _check(cfg: TrainConfig) -> None:
    if cfg.epochs < 1 or cfg.batch_size < 1:
        raise TrainError(
            f"`epochs` and `batch_size` must be at least 1 (got {cfg.epochs} and {cfg.batch_size})"
        )
    if not 16 <= cfg.size <= 1024:
        raise TrainError(f"`size` must be 16 to 1024 px, got {cfg.size}")
    if cfg.loader_workers < 0:
        raise TrainError(f"`loader_workers` must be 0 or more, got {cfg.loader_workers}")


def check_config(config: TrainConfig) -> TrainConfig:
    """``config`` resolved, with every setting that needs no data checked before any work: model,
    target, size, epochs, batch size, validation fraction, pretrained weights and device
    (ModelError or TrainError naming the first that cannot be used)."""
    cfg = config.resolved()
    _check(cfg)
    check_fraction(cfg.val_fraction)
    check_pretrained(cfg.model, cfg.pretrained)
    pick_device(cfg.device)
    return cfg


def _learner(cfg: TrainConfig, device: torch.device, use_amp: bool) -> Learner:
    torch.manual_seed(cfg.seed)
    model, info = build_model(cfg.model, cfg.pretrained, cfg.target)
    model.to(device)
    if device.type == "cuda":
        torch.backends.cudnn.benchmark = True
    opt = torch.optim.AdamW(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    scaler = torch.amp.GradScaler("cuda", enabled=use_amp and not torch.cuda.is_bf16_supported())
    return Learner(model, info, opt, scaler)


def train(
    config: TrainConfig,
    *,
    resume: bool = False,
    progress: bool = True,
    stop_after: int | None = None,
    label: str | None = None,
    verify: str | None = DEFAULT_LEVEL,
) -> TrainResult:
    """Train on the training half of ``config.train_groups``; write the run folder; return its summary.

    ``config.data`` is a dataset folder (images decoded once into memory) or tar shards (streamed
    each epoch, each process reading its own shards). ``stop_after`` ends the call after that
    many epochs of this call, as a kill would (for tests and time-boxed runs); ``resume=True``
    continues from RUN/last.pt. ``label`` names the progress bar (default "train MODEL"); a bar
    under another bar (an experiment's) is cleared when done.

    Before any work a dataset folder is checked against its checksums (``verify`` "fast": the index
    digest, every picture's size and SHA-256, "full": every picture decoded too, None: checked
    already by the caller) and
    ``out`` is checked to be a folder that holds no other run; shards are checked as they stream.
    """
    from tqdm.auto import tqdm

    cfg = check_config(config)
    device = pick_device(cfg.device)
    set_cpu_threads(cfg.threads)
    dist = init_distributed(device)
    use_amp = device.type == "cuda" if cfg.amp is None else bool(cfg.amp and device.type == "cuda")
    run = Path(cfg.out)
    source = open_source(cfg.data)
    if verify is not None:
        source.check(verify)
    refuse_foreign(run, cfg)
    if dist.main:
        sweep_temp(run, WRITTEN)

    learner = _learner(cfg, device, use_amp)
    resume_or_refuse(run, cfg, resume, learner)
    feed = source.feed(cfg, dist, device, progress)
    if dist.main:
        write_record(run, cfg, source.kind, feed, learner.info, device, use_amp, dist)

    net: nn.Module = learner.model
    if dist.world > 1:
        from torch.nn.parallel import DistributedDataParallel

        net = DistributedDataParallel(
            learner.model,
            device_ids=[device.index] if device.type == "cuda" else None,
            find_unused_parameters=cfg.target == "mask",  # its label head is never used
        )
    bar = tqdm(
        total=cfg.epochs * feed.steps,
        initial=learner.start_epoch * feed.steps,
        desc=label or f"train {cfg.model}",
        unit="step",
        disable=not (progress and dist.main),
        dynamic_ncols=True,
        leave=None,
    )
    t_start = time.time()
    for done_now, epoch in enumerate(range(learner.start_epoch, cfg.epochs), start=1):
        t0 = time.time()
        row = _train_epoch(net, learner, feed, cfg, epoch, dist, device, bar)
        _validate(learner.model, feed, dist, device, row)
        if dist.main:
            row["seconds"] = round(time.time() - t0, 3)
            bar.set_postfix(
                epoch=f"{epoch + 1}/{cfg.epochs}",
                loss=f"{row['train_loss']:.3f}",
                val_acc=f"{row['val_accuracy']:.3f}",
            )
            write_checkpoint(run, cfg, learner, row)
        if stop_after is not None and done_now >= stop_after:
            break
    bar.close()
    if dist.world > 1:
        import gc

        import torch.distributed as tdist

        del net
        gc.collect()
        tdist.barrier()
    best = learner.best
    return TrainResult(run, best["epoch"], best["val_accuracy"], learner.history, time.time() - t_start, dist)


def _train_epoch(
    net: nn.Module,
    learner: Learner,
    feed: Feed,
    cfg: TrainConfig,
    epoch: int,
    dist: Dist,
    device: torch.device,
    bar: Any,
) -> dict[str, Any]:
    """One pass of optimizer steps; the epoch's row with its training loss and accuracy."""
    total = cfg.epochs * feed.steps
    loss_fn = nn.BCEWithLogitsLoss()
    torch.manual_seed(cfg.seed * 1000 + epoch)
    gen = torch.Generator().manual_seed(cfg.seed * 1000 + epoch)
    net.train()
    sum_loss = sum_correct = seen = 0.0
    for s, (x, y, *fall) in enumerate(feed.batches(epoch)):
        if cfg.mirror != "off":
            flip = (torch.rand(len(x), generator=gen) < 0.5).to(device)
            if cfg.mirror == "flip":
                x = mirror(x, flip)
                fall = [mirror(m.unsqueeze(1), flip).squeeze(1) for m in fall]
            else:  # the feed holds each picture's rendered twin beside it (Feed.batches)
                x = torch.where(flip.view(-1, 1, 1, 1), x[:, 3:], x[:, :3])
                fall = [torch.where(flip.view(-1, 1, 1), m[:, 1], m[:, 0]) for m in fall]
        for g in learner.opt.param_groups:
            g["lr"] = _lr_at(epoch * feed.steps + s, total, cfg.lr)
        with autocast(device):
            if cfg.target == "label":
                logits = net(x)
                loss = loss_fn(logits.float(), y)
            else:
                logits, pixels = net(x, masks=True)
                loss = cfg.mask_weight * mask_loss(pixels.float(), fall[0])
                if cfg.target == "both":
                    loss = loss + loss_fn(logits.float(), y)
        learner.opt.zero_grad(set_to_none=True)
        learner.scaler.scale(loss).backward()
        learner.scaler.step(learner.opt)
        learner.scaler.update()
        sum_loss += float(loss.detach()) * len(x)
        sum_correct += float(((logits.detach() >= 0).float() == y).sum())
        seen += len(x)
        bar.update(1)
        bar.set_postfix(
            epoch=f"{epoch + 1}/{cfg.epochs}", loss=f"{sum_loss / seen:.3f}", acc=f"{sum_correct / seen:.3f}"
        )
    if feed.shared and dist.world > 1:
        sum_loss, sum_correct, seen = _all_reduce([sum_loss, sum_correct, seen], device)
    return {
        "epoch": epoch,
        "train_loss": sum_loss / max(seen, 1),
        "train_accuracy": sum_correct / max(seen, 1),
    }


def _validate(model: StabilityNet, feed: Feed, dist: Dist, device: torch.device, row: dict[str, Any]) -> None:
    """Add validation loss and accuracy to the epoch's row, after setting the batch-norm statistics
    (with shards every process measures its part and the sums are pooled; else rank 0 alone)."""
    if not (feed.shared or dist.main):
        return
    recalibrate_batchnorm(model, feed.calibration, device)
    together = feed.shared and dist.world > 1
    if together:
        _pool_batchnorm(model, len(feed.calibration))
    sums = _val_sums(model, feed.x_val, feed.y_val, device)
    if together:
        import torch.distributed as tdist

        tdist.all_reduce(sums)
    loss_sum, correct, n_val = sums.tolist()
    if n_val:
        row["val_loss"], row["val_accuracy"] = loss_sum / n_val, correct / n_val
    else:
        row["val_loss"], row["val_accuracy"] = row["train_loss"], row["train_accuracy"]


@torch.no_grad()
def recalibrate_batchnorm(
    model: nn.Module, images: torch.Tensor, device: torch.device, batch: int = 256
) -> None:
    """Set every batch-norm layer's running statistics to the exact mean and variance over ``images``.

    The running averages lag behind weights that change quickly, so on small data the eval-mode
    network differs from the one being trained and validation accuracy jumps by 20 points from
    epoch to epoch; one forward pass over the training pictures fixes that (and costs a third of an epoch).
    """
    norms = [m for m in model.modules() if isinstance(m, nn.modules.batchnorm._BatchNorm)]
    if not norms or len(images) == 0:
        return
    was = model.training
    saved = [m.momentum for m in norms]
    for m in norms:
        m.reset_running_stats()
        m.momentum = None
    model.train()
    for i in range(0, len(images), batch):
        with autocast(device):
            model(images[i : i + batch])
    for m, mom in zip(norms, saved, strict=True):
        m.momentum = mom
    model.train(was)


def _val_sums(model: nn.Module, x: torch.Tensor, y: torch.Tensor, device: torch.device) -> torch.Tensor:
    """[summed log loss, correct, n] of the model on validation images."""
    p = predict_tensor(model, x, device)
    yv = y.numpy()
    pc = np.clip(p, 1e-7, 1 - 1e-7)
    loss = float(-np.sum(yv * np.log(pc) + (1 - yv) * np.log(1 - pc)))
    correct = float(np.sum((p >= 0.5) == (yv == 1)))
    return torch.tensor([loss, correct, float(len(yv))], dtype=torch.float64, device=device)


def _pool_batchnorm(model: nn.Module, n: int) -> None:
    """Pool the batch-norm statistics of all processes, weighted by the ``n`` pictures each
    measured them on, so that every rank holds one model."""
    import torch.distributed as tdist

    for m in model.modules():
        if isinstance(m, nn.modules.batchnorm._BatchNorm) and m.running_mean is not None:
            mean, var = m.running_mean, m.running_var
            moments = torch.stack([torch.full_like(mean, n), n * mean, n * (var + mean * mean)])
            tdist.all_reduce(moments)
            total = moments[0].clamp(min=1)
            mean.copy_(moments[1] / total)
            var.copy_((moments[2] / total - mean * mean).clamp(min=0))


def _all_reduce(values: list[float], device: torch.device) -> list[float]:
    """``values`` summed over all processes."""
    import torch.distributed as tdist

    sums = torch.tensor(values, dtype=torch.float64, device=device)
    tdist.all_reduce(sums)
    return sums.tolist()
