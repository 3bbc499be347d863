"""A learner on the true geometry: the tower's blocks as a set in, p_fall out (the ceiling ladder).

No picture: each block is a row of features, the network is permutation-invariant over the rows,
and it is trained from scratch on a dataset's stored block boxes and labels. It says how much data
the *reasoning* needs when the geometry is given exactly, so the ladder can tell what a picture
learner lacks in data from what it lacks in sight.

Features of a block (:func:`block_features`), every length divided by the tower's median block
height so that a tower and its scaled copy (which stand or fall alike) look the same: the centre
(x, y relative to the mean of the ground blocks' centres, z above the ground), the extents of the
block's box along the world axes (exact for the axis-aligned blocks every sampler makes), and its
yaw about the vertical as cos and sin of twice the angle (a box turned half a turn is the same box).

The network (:class:`GeometryNet`): a per-block MLP, two self-attention layers over the blocks (so
each block sees what rests on it and what it rests on), mean and max pooled, an MLP to one logit.
Training (:func:`train_geometry`) is seeded and deterministic on CPU: AdamW with cosine decay,
binary cross-entropy, each batch turned by a random quarter turn about the vertical and mirrored
at random (moves that keep every tower's verdict); the epoch kept is the one with the lowest loss
on a validation share carved from the training split (never the test split).
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Iterable
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
import pandas as pd
import torch
from torch import nn

from teeter.learn.foldercache import carve_validation
from teeter.learn.geometry_config import GeometryConfig
from teeter.learn.trainconfig import TrainError

N_FEATURES = 9
"""Centre (3), world extents (3), cos and sin of twice the yaw, and 1 (a block is present)."""


def block_features(scene: dict[str, Any]) -> np.ndarray:
    """The k x :data:`N_FEATURES` rows of a scene in its stored form (``{"blocks": [...]}``)."""
    blocks = scene["blocks"]
    centre = np.array([b["position"] for b in blocks], dtype=float)
    size = np.array([b["size"] for b in blocks], dtype=float)
    quat = np.array([b.get("orientation", (0.0, 0.0, 0.0, 1.0)) for b in blocks], dtype=float)
    x, y, z, w = quat.T
    rot = np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
            np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
            np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1),
        ],
        1,
    )
    extents = np.einsum("kij,kj->ki", np.abs(rot), size)
    yaw = np.arctan2(rot[:, 1, 0], rot[:, 0, 0])
    bottom = centre[:, 2] - extents[:, 2] / 2
    ground = bottom <= 1e-6
    base = centre[ground, :2].mean(axis=0) if ground.any() else centre[:, :2].mean(axis=0)
    scale = float(np.median(extents[:, 2])) or 1.0
    rel = np.column_stack([centre[:, :2] - base, centre[:, 2:]]) / scale
    return np.column_stack(
        [rel, extents / scale, np.cos(2 * yaw), np.sin(2 * yaw), np.ones(len(blocks))]
    ).astype(np.float32)


def tower_features(scenes: Iterable[str]) -> torch.Tensor:
    """Features N x K x F of scenes in the index's ``scene`` form (JSON text), zero-padded to the
    most blocks K; the last feature is 1 on real blocks and 0 on padding."""
    rows = [block_features(json.loads(s)) for s in scenes]
    k = max((len(r) for r in rows), default=1)
    x = np.zeros((len(rows), k, N_FEATURES), dtype=np.float32)
    for i, r in enumerate(rows):
        x[i, : len(r)] = r
    return torch.from_numpy(x)


def tower_tensors(index: pd.DataFrame) -> tuple[torch.Tensor, torch.Tensor]:
    """(:func:`tower_features`, fall labels N) for the rows of a dataset index (``scene``, ``stable``)."""
    falls = (~index["stable"].astype(bool)).to_numpy(dtype=np.float32)
    return tower_features(index["scene"]), torch.from_numpy(falls)


class GeometryNet(nn.Module):
    """Blocks in, one fall logit out, the same for any order of the blocks."""

    def __init__(self, width: int = GeometryConfig.width, layers: int = 2, heads: int = 4) -> None:
        super().__init__()
        self.embed = nn.Sequential(
            nn.Linear(N_FEATURES, width), nn.ReLU(), nn.Linear(width, width), nn.ReLU()
        )
        layer = nn.TransformerEncoderLayer(
            width, heads, dim_feedforward=2 * width, dropout=0.0, batch_first=True, norm_first=True
        )
        self.mix = nn.TransformerEncoder(layer, layers, enable_nested_tensor=False)
        self.head = nn.Sequential(nn.Linear(2 * width, width), nn.ReLU(), nn.Linear(width, 1))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Fall logits (N) for features N x K x F (rows whose last feature is 0 are padding)."""
        present = x[..., -1] > 0.5
        h = self.mix(self.embed(x), src_key_padding_mask=~present)
        keep = present.unsqueeze(-1)
        mean = (h * keep).sum(1) / keep.sum(1).clamp(min=1)
        peak = h.masked_fill(~keep, -1e4).max(1).values
        return self.head(torch.cat([mean, peak], -1)).squeeze(-1)


def augment(x: torch.Tensor, gen: torch.Generator) -> torch.Tensor:
    """A random quarter turn about the vertical and a random mirror image (x -> -x) of each tower."""
    n = len(x)
    turns = torch.randint(0, 4, (n,), generator=gen)
    mirror = torch.randint(0, 2, (n,), generator=gen).bool()
    out = x.clone()
    cx, cy, ex, ey = x[..., 0], x[..., 1], x[..., 3], x[..., 4]
    c2, s2 = x[..., 6], x[..., 7]
    for t in range(1, 4):
        sel = turns == t
        c, s = round(math.cos(t * math.pi / 2)), round(math.sin(t * math.pi / 2))
        out[sel, :, 0] = c * cx[sel] - s * cy[sel]
        out[sel, :, 1] = s * cx[sel] + c * cy[sel]
        if t % 2:
            out[sel, :, 3], out[sel, :, 4] = ey[sel], ex[sel]
            out[sel, :, 6], out[sel, :, 7] = -c2[sel], -s2[sel]
    out[mirror, :, 0] = -out[mirror, :, 0]
    out[mirror, :, 7] = -out[mirror, :, 7]
    return out


@dataclass
class GeometryRun:
    """A trained geometry learner and how its training went."""

    net: GeometryNet
    config: GeometryConfig
    best_epoch: int
    history: list[dict[str, float]]
    """Per epoch: ``epoch`` (0: before training), ``train_loss`` (the mean over its batches, as
    augmented), ``fit_loss`` (on the fit towers as they are, after the epoch), ``val_loss``,
    ``val_accuracy``."""
    n_fit: int
    n_val: int
    seconds: float
    parameters: int

    def record(self) -> dict[str, Any]:
        """What the ladder stores about the run (JSON values)."""
        return {
            "config": asdict(self.config),
            "best_epoch": self.best_epoch,
            "n_fit": self.n_fit,
            "n_val": self.n_val,
            "parameters": self.parameters,
            "seconds": round(self.seconds, 1),
            "towers_per_second": round(self.n_fit * self.config.epochs / max(self.seconds, 1e-9)),
            "history": self.history,
        }


def _loss_and_accuracy(net: GeometryNet, x: torch.Tensor, y: torch.Tensor) -> tuple[float, float]:
    with torch.no_grad():
        logits = net(x)
        loss = nn.functional.binary_cross_entropy_with_logits(logits, y).item()
        return loss, ((logits >= 0) == (y > 0.5)).float().mean().item()


def train_geometry(
    train_rows: pd.DataFrame, config: GeometryConfig = GeometryConfig(), *, progress: bool = False
) -> GeometryRun:
    """Train the geometry learner on the rows of a dataset's training split (``scene``,
    ``stable``, ``group``), choosing the epoch on the validation share carved from them; a
    progress bar over the epochs with ``progress``."""
    from tqdm.auto import tqdm

    config.check()
    if train_rows.empty:
        raise TrainError("geometry learner: no training towers")
    fit, val = carve_validation(train_rows.reset_index(drop=True), config.val_fraction, config.seed)
    if fit.empty or val.empty:
        raise TrainError(
            f"geometry learner: {len(train_rows)} training towers are too few to hold out a validation share"
        )
    torch.manual_seed(config.seed)
    gen = torch.Generator().manual_seed(config.seed)
    x_fit, y_fit = tower_tensors(fit)
    x_val, y_val = tower_tensors(val)
    net = GeometryNet(config.width)
    opt = torch.optim.AdamW(net.parameters(), lr=config.lr, weight_decay=config.weight_decay)
    steps = config.epochs * math.ceil(len(fit) / config.batch_size)
    sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda k: 0.5 * (1 + math.cos(math.pi * k / steps)))
    best: tuple[float, int, dict[str, torch.Tensor]] | None = None
    fit_loss, _ = _loss_and_accuracy(net, x_fit, y_fit)
    val_loss, val_acc = _loss_and_accuracy(net, x_val, y_val)
    history = [
        {
            "epoch": 0,
            "train_loss": fit_loss,
            "fit_loss": fit_loss,
            "val_loss": val_loss,
            "val_accuracy": val_acc,
        }
    ]
    t0 = time.perf_counter()
    bar = tqdm(range(1, config.epochs + 1), desc="geometry learner", unit="epoch", disable=not progress)
    for epoch in bar:
        net.train()
        order = torch.randperm(len(fit), generator=gen)
        losses = []
        for i in range(0, len(fit), config.batch_size):
            take = order[i : i + config.batch_size]
            xb = augment(x_fit[take], gen) if config.augment else x_fit[take]
            loss = nn.functional.binary_cross_entropy_with_logits(net(xb), y_fit[take])
            opt.zero_grad()
            loss.backward()
            opt.step()
            sched.step()
            losses.append(loss.item())
        net.eval()
        fit_loss, _ = _loss_and_accuracy(net, x_fit, y_fit)
        val_loss, val_acc = _loss_and_accuracy(net, x_val, y_val)
        history.append(
            {
                "epoch": epoch,
                "train_loss": float(np.mean(losses)),
                "fit_loss": fit_loss,
                "val_loss": val_loss,
                "val_accuracy": val_acc,
            }
        )
        if best is None or val_loss < best[0]:
            best = (val_loss, epoch, {k: v.clone() for k, v in net.state_dict().items()})
        bar.set_postfix(val_loss=f"{val_loss:.3f}", best_epoch=best[1])
    assert best is not None
    net.load_state_dict(best[2])
    net.eval()
    return GeometryRun(
        net=net,
        config=config,
        best_epoch=best[1],
        history=history,
        n_fit=len(fit),
        n_val=len(val),
        seconds=time.perf_counter() - t0,
        parameters=sum(p.numel() for p in net.parameters()),
    )


def predict_geometry(net: GeometryNet, rows: pd.DataFrame, batch: int = 1024) -> np.ndarray:
    """p_fall of the towers of index rows (column ``scene``)."""
    x = tower_features(rows["scene"])
    net.eval()
    with torch.no_grad():
        out = [torch.sigmoid(net(x[i : i + batch])) for i in range(0, len(x), batch)]
    return torch.cat(out).numpy().astype(float) if out else np.zeros(0)
