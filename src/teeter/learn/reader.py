"""The block reader: a picture in, the tower's blocks out, then physics judges them.

The paper's model-based route ("recover the 3D scene, then simulate") joined from parts teeter has:
a CNN reads each block out of the picture in the camera's terms (:mod:`teeter.scene.readout`: where
its centre lies in the frame, its depth relative to the tower's centre, how large it looks along
each world axis), one of :attr:`ReaderConfig.slots` slots per block with a presence logit, plus the
camera's distance; the slots are matched to the true blocks by the Hungarian algorithm (the set has
no order) and trained on the dataset's stored geometry, from scratch. A reading is lifted to world
boxes through the picture's camera, set down as the samplers build towers (:func:`settle`), and
judged by the noisy observer of Battaglia et al. 2013 with the reader's own error as its noise
(:func:`teeter.judge.readings.judge_reading`): p_fall is the share of perceptual samples the analytic
statics judge (or an engine) finds falling.

The network (:class:`ReaderNet`): the picture with two position planes (CoordConv: where a block
is decides whether it overhangs), a stride-1 stem and four stride-2 stages of two 3x3 convolutions
each, a 1x1 squeeze and two dense layers to the slots. Training (:func:`train_reader`) is seeded and
deterministic on CPU: AdamW with cosine decay, every epoch checkpointed (last.pt, with the
optimiser's and the shuffle's state, so ``resume`` ends with the weights of an unbroken run), the
epoch kept (best.pt) the one with the lowest validation loss on a share of the training split.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import torch
from torch import nn

from teeter import versions
from teeter.base.files import atomic_torch_save
from teeter.base.identity import differing
from teeter.base.json_files import write_json
from teeter.data.datafolder import load_card, load_index
from teeter.judge.visibility import scene_camera
from teeter.learn.foldercache import carve_validation, load_images, select_rows
from teeter.learn.reader_config import READER, ReaderConfig
from teeter.learn.trainconfig import TrainError
from teeter.scene.camera import Camera
from teeter.scene.readout import FIELDS, decode, encode, reader_camera, scene_view, settle
from teeter.scene.tower import Block, Scene

N_FIELDS = len(FIELDS)
OUTPUTS = 1 + N_FIELDS
"""Per slot: a presence logit and the :data:`teeter.scene.readout.FIELDS`, normalised."""


def scene_of(text: str) -> Scene:
    """A scene from the index's ``scene`` column (JSON text)."""
    d = json.loads(text)
    return Scene([Block(**b) for b in d["blocks"]], d.get("meta", {}))


@dataclass(frozen=True)
class Targets:
    """What the reader is trained to say about N pictures, in the camera's terms."""

    fields: np.ndarray
    """N x slots x 6 (:data:`FIELDS`), zero where no block is."""
    present: np.ndarray
    """N x slots bool: slot k holds a block (blocks fill the first slots, lowest first)."""
    log_distance: np.ndarray
    """N: log of the eye-to-target distance (m) the picture was drawn from."""


def tower_targets(rows: pd.DataFrame, camera: dict[str, Any], slots: int) -> Targets:
    """:class:`Targets` of index rows (``scene``, and ``look`` where pictures were randomized)
    drawn with the dataset card's ``camera``; a TrainError for a tower of more blocks than slots."""
    n = len(rows)
    fields = np.zeros((n, slots, N_FIELDS), dtype=np.float32)
    present = np.zeros((n, slots), dtype=bool)
    log_distance = np.zeros(n, dtype=np.float32)
    for i, text in enumerate(rows["scene"]):
        scene = scene_of(text)
        if len(scene.blocks) > slots:
            raise TrainError(
                f"block reader: a tower of {len(scene.blocks)} blocks needs `slots` >= {len(scene.blocks)}"
            )
        view = scene_view(scene, scene_camera(scene, camera))
        enc = encode(scene.blocks, view)
        enc = enc[np.lexsort((enc[:, 0], -enc[:, 1]))]
        fields[i, : len(enc)] = enc
        present[i, : len(enc)] = True
        log_distance[i] = math.log(view.distance)
    return Targets(fields, present, log_distance)


class ReaderNet(nn.Module):
    """Pictures (uint8 N x 3 x S x S) in; per slot a presence logit and the normalised fields,
    and the log camera distance, out (:meth:`forward` -> (N x slots x 7, N))."""

    has_masks = False

    def __init__(self, size: int, width: int, slots: int) -> None:
        super().__init__()
        self.size, self.width, self.slots = size, width, slots
        chans = [width, 2 * width, 4 * width, 8 * width, 8 * width]
        layers: list[nn.Module] = [*_conv(5, chans[0], 1)]
        for a, b in zip(chans, chans[1:], strict=False):
            layers += [*_conv(a, b, 2), *_conv(b, b, 1)]
        layers += [nn.Conv2d(chans[-1], 32, 1), nn.ReLU()]
        self.features = nn.Sequential(*layers)
        cells = (size // 16) ** 2
        self.head = nn.Sequential(
            nn.Flatten(), nn.Linear(32 * cells, 512), nn.ReLU(), nn.Linear(512, slots * OUTPUTS + 1)
        )
        self.register_buffer("mean", torch.zeros(N_FIELDS))
        self.register_buffer("std", torch.ones(N_FIELDS))
        self.register_buffer("distance", torch.zeros(2))
        """Mean and spread of the log camera distance over the training pictures."""
        ramp = torch.linspace(-1, 1, size)
        self.register_buffer(
            "planes", torch.stack([ramp.expand(size, size), ramp[:, None].expand(size, size)])
        )

    def forward(self, images: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        x = (images.float() / 255 - 0.5) / 0.25
        x = torch.cat([x, self.planes.expand(len(x), -1, -1, -1)], 1)
        out = self.head(self.features(x))
        return out[:, :-1].reshape(len(x), self.slots, OUTPUTS), out[:, -1]


def _conv(a: int, b: int, stride: int) -> list[nn.Module]:
    return [nn.Conv2d(a, b, 3, stride, 1, bias=False), nn.BatchNorm2d(b), nn.ReLU()]


def match(pred: np.ndarray, fields: np.ndarray, present: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
    """For each picture, (slot indices, block indices) pairing the predicted slots (N x slots x 6,
    normalised) with the true blocks (the present rows of ``fields``) at the least total L1 cost."""
    from scipy.optimize import linear_sum_assignment

    out = []
    for p, f, m in zip(pred, fields, present, strict=True):
        true = f[m]
        cost = np.abs(p[:, None, :] - true[None, :, :]).sum(-1)
        slots, blocks = linear_sum_assignment(cost)
        out.append((slots, blocks))
    return out


def reader_loss(
    net: ReaderNet, images: torch.Tensor, fields: torch.Tensor, present: torch.Tensor, log_d: torch.Tensor
) -> torch.Tensor:
    """The set loss: L1 of the matched slots' fields, presence cross-entropy, L1 of the distance."""
    slots, dist = net(images)
    norm = (fields - net.mean) / net.std
    pairs = match(slots[..., 1:].detach().numpy(), norm.numpy(), present.numpy())
    target_present = torch.zeros(slots.shape[:2])
    field_loss = slots.new_zeros(())
    count = 0
    for i, (s, b) in enumerate(pairs):
        real = norm[i][present[i]]
        field_loss = field_loss + (slots[i, s, 1:] - real[b]).abs().sum()
        target_present[i, s] = 1.0
        count += len(s)
    field_loss = field_loss / max(count, 1) / N_FIELDS
    presence = nn.functional.binary_cross_entropy_with_logits(slots[..., 0], target_present)
    d_norm = (log_d - net.distance[0]) / net.distance[1]
    return field_loss + presence + (dist - d_norm).abs().mean()


def mirror_batch(images: torch.Tensor, fields: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The pictures mirrored left-right and their readings with them (u -> -u)."""
    out = fields.clone()
    out[..., 0] = -out[..., 0]
    return images.flip(-1), out


@dataclass
class ReaderRun:
    """A trained reader and how training went."""

    net: ReaderNet
    config: ReaderConfig
    best_epoch: int
    history: list[dict[str, float]]
    sigma: float
    """The noisy observer's noise (m): the RMS horizontal centre error on the validation share."""


def _tensors(
    data: str, rows: pd.DataFrame, camera: dict[str, Any], cfg: ReaderConfig
) -> tuple[torch.Tensor, ...]:
    t = tower_targets(rows, camera, cfg.slots)
    images = load_images(data, rows, cfg.size)
    return images, torch.from_numpy(t.fields), torch.from_numpy(t.present), torch.from_numpy(t.log_distance)


def _val_loss(net: ReaderNet, tensors: tuple[torch.Tensor, ...], batch: int) -> float:
    net.eval()
    total, n = 0.0, len(tensors[0])
    with torch.no_grad():
        for i in range(0, n, batch):
            part = [t[i : i + batch] for t in tensors]
            total += reader_loss(net, *part).item() * len(part[0])
    return total / max(n, 1)


def _state(
    net: ReaderNet, opt: Any, sched: Any, gen: torch.Generator, epoch: int, history: list, best: dict
) -> dict:
    return {
        "kind": READER,
        "model_state": net.state_dict(),
        "optimizer": opt.state_dict(),
        "scheduler": sched.state_dict(),
        "generator": gen.get_state(),
        "epoch": epoch,
        "history": history,
        "best": best,
    }


def train_reader(
    config: ReaderConfig, *, resume: bool = False, progress: bool = True, stop_after: int | None = None
) -> ReaderRun:
    """Train the block reader on ``config.data``'s training split (groups ``train_groups``) into the
    run folder ``config.out``: config.json, last.pt each epoch, best.pt (the epoch of least
    validation loss, with the observer's noise). ``resume`` continues the run there from last.pt;
    ``stop_after`` stops after that many epochs of this call (as a killed run would)."""
    from tqdm.auto import tqdm

    from teeter.learn.devices import set_cpu_threads

    cfg = config.check()
    set_cpu_threads(cfg.threads)
    run = Path(cfg.out)
    card = load_card(cfg.data)
    camera = card["parameters"]["camera"]
    index = load_index(cfg.data)
    rows = select_rows(index, cfg.train_groups, "train")
    if rows.empty:
        raise TrainError(f"block reader: {cfg.data} has no training towers in the groups asked for")
    fit, val = carve_validation(rows.reset_index(drop=True), cfg.val_fraction, cfg.seed)
    if fit.empty or val.empty:
        raise TrainError(
            f"block reader: {len(rows)} training towers are too few to hold out a validation share"
        )
    record = {"config": cfg.identity(), "model": READER, "versions": versions(), "camera": camera}
    last = run / "last.pt"
    if last.exists() and not resume:
        raise TrainError(f"{run} already holds a run; pass --resume to continue it or choose another --out")
    if resume and (run / "config.json").exists():
        had = json.loads((run / "config.json").read_text())["config"]
        if diff := differing(had, cfg.identity()):
            raise TrainError(f"{run} holds another reader run ({diff}); choose another --out")
    mirror = cfg.mirror and float(camera.get("yaw", 0.0)) == 0.0
    torch.manual_seed(cfg.seed)
    gen = torch.Generator().manual_seed(cfg.seed)
    fit_t = _tensors(cfg.data, fit, camera, cfg)
    val_t = _tensors(cfg.data, val, camera, cfg)
    net = ReaderNet(cfg.size, cfg.width, cfg.slots)
    real = fit_t[1][fit_t[2]]
    net.mean.copy_(real.mean(0))
    net.std.copy_(real.std(0).clamp(min=1e-4))
    net.distance.copy_(torch.stack([fit_t[3].mean(), fit_t[3].std().clamp(min=1e-3)]))
    opt = torch.optim.AdamW(net.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    steps = cfg.epochs * math.ceil(len(fit) / cfg.batch_size)
    sched = torch.optim.lr_scheduler.LambdaLR(
        opt, lambda k: 0.5 * (1 + math.cos(math.pi * min(k, steps) / steps))
    )
    history: list[dict[str, float]] = []
    best: dict[str, Any] = {"epoch": 0, "val_loss": math.inf}
    start = 0
    if resume and last.exists():
        state = torch.load(last, map_location="cpu", weights_only=True)
        net.load_state_dict(state["model_state"])
        opt.load_state_dict(state["optimizer"])
        sched.load_state_dict(state["scheduler"])
        gen.set_state(state["generator"])
        start, history, best = state["epoch"], state["history"], state["best"]
    run.mkdir(parents=True, exist_ok=True)
    write_json(run / "config.json", record)
    bar = tqdm(range(start, cfg.epochs), desc="block reader", unit="epoch", disable=not progress)
    for epoch in bar:
        t0 = time.perf_counter()
        net.train()
        order = torch.randperm(len(fit), generator=gen)
        losses = []
        for i in range(0, len(fit), cfg.batch_size):
            take = order[i : i + cfg.batch_size]
            images, fields, present, log_d = (t[take] for t in fit_t)
            if mirror:
                half = torch.rand(len(take), generator=gen) < 0.5
                flipped, moved = mirror_batch(images[half], fields[half])
                images, fields = images.clone(), fields.clone()
                images[half], fields[half] = flipped, moved
            loss = reader_loss(net, images, fields, present, log_d)
            opt.zero_grad()
            loss.backward()
            opt.step()
            sched.step()
            losses.append(loss.item())
        val_loss = _val_loss(net, val_t, 4 * cfg.batch_size)
        row = {"epoch": epoch + 1, "train_loss": float(np.mean(losses)), "val_loss": val_loss}
        row["seconds"] = round(time.perf_counter() - t0, 3)
        history.append(row)
        if val_loss < best["val_loss"]:
            best = {"epoch": epoch + 1, "val_loss": val_loss}
            atomic_torch_save(_best(net, cfg, camera, epoch + 1), run / "best.pt")
        atomic_torch_save(_state(net, opt, sched, gen, epoch + 1, history, best), last)
        bar.set_postfix(val_loss=f"{val_loss:.3f}", best_epoch=best["epoch"])
        if stop_after is not None and epoch + 1 - start >= stop_after:
            break
    best_ckpt = torch.load(run / "best.pt", map_location="cpu", weights_only=True)
    net.load_state_dict(best_ckpt["model_state"])
    sigma = horizontal_error(net, val, camera, val_t[0])
    best_ckpt["model_info"]["sigma"] = sigma
    atomic_torch_save(best_ckpt, run / "best.pt")
    write_json(run / "config.json", {**record, "best": best, "sigma": sigma, "history": history})
    return ReaderRun(net.eval(), cfg, best["epoch"], history, sigma)


def _best(net: ReaderNet, cfg: ReaderConfig, camera: dict[str, Any], epoch: int) -> dict[str, Any]:
    info = {
        "model": READER,
        "size": cfg.size,
        "width": cfg.width,
        "slots": cfg.slots,
        "camera": camera,
        "samples": cfg.samples,
        "seed": cfg.seed,
        "sigma": None,
        "train_groups": list(cfg.train_groups) if cfg.train_groups else None,
    }
    return {
        "kind": READER,
        "model_info": info,
        "model_state": net.state_dict(),
        "size": cfg.size,
        "epoch": epoch,
    }


@dataclass(frozen=True)
class Reading:
    """What the reader read in one picture, in the camera's terms."""

    fields: np.ndarray
    """k x 6 (:data:`FIELDS`) of the slots judged present, lowest in the picture first."""
    presence: np.ndarray
    """k: each kept slot's presence probability."""
    distance: float
    """The camera distance the reader estimates (m)."""

    def scene(self, camera: Camera, view: Any = None) -> Scene:
        """The read tower as a scene physics accepts: lifted through ``view`` (the picture's own,
        :func:`teeter.scene.readout.scene_view`) or, without one, a camera at ``camera``'s angles
        and the estimated distance, then set down (:func:`teeter.scene.readout.settle`)."""
        if not len(self.fields):
            return Scene([], {})
        return settle(decode(self.fields, view or reader_camera(camera, self.distance)))


@torch.no_grad()
def read(net: ReaderNet, images: torch.Tensor, batch: int = 256, threshold: float = 0.5) -> list[Reading]:
    """The :class:`Reading` of each picture (uint8 N x 3 x S x S at the net's size)."""
    net.eval()
    out: list[Reading] = []
    for i in range(0, len(images), batch):
        slots, dist = net(images[i : i + batch])
        prob = torch.sigmoid(slots[..., 0]).numpy()
        fields = (slots[..., 1:] * net.std + net.mean).numpy()
        fields[..., 3:] = np.maximum(fields[..., 3:], 1e-3)
        metres = torch.exp(dist * net.distance[1] + net.distance[0]).numpy()
        for p, f, d in zip(prob, fields, metres, strict=True):
            keep = p >= threshold
            order = np.argsort(-f[keep][:, 1], kind="stable")
            out.append(Reading(f[keep][order], p[keep][order], float(d)))
    return out


def horizontal_error(
    net: ReaderNet, rows: pd.DataFrame, camera: dict[str, Any], images: torch.Tensor
) -> float:
    """The RMS horizontal centre error (m) of ``rows``' readings against their towers, blocks matched
    by the Hungarian algorithm on centre distance, each reading lifted through its picture's view."""
    from scipy.optimize import linear_sum_assignment

    errors: list[np.ndarray] = []
    for text, reading in zip(rows["scene"], read(net, images), strict=True):
        truth = scene_of(text)
        cam = scene_camera(truth, camera)
        got = reading.scene(cam, scene_view(truth, cam))
        if not got.blocks:
            continue
        a = np.array([b.position for b in truth.blocks])
        b = np.array([b.position for b in got.blocks])
        i, j = linear_sum_assignment(np.linalg.norm(a[:, None] - b[None], axis=-1))
        errors.append((a[i] - b[j])[:, :2])
    if not errors:
        return 0.0
    return float(np.sqrt(np.mean(np.concatenate(errors) ** 2)))


def load_reader(path: str | Path) -> tuple[ReaderNet, dict[str, Any]]:
    """A reader and its record from a run folder (its best.pt) or a checkpoint file."""
    p = Path(path)
    p = p / "best.pt" if p.is_dir() else p
    ckpt = torch.load(p, map_location="cpu", weights_only=True)
    if ckpt.get("kind") != READER:
        raise TrainError(f"{p} is not a block reader's checkpoint")
    info = ckpt["model_info"]
    net = ReaderNet(info["size"], info["width"], info["slots"])
    net.load_state_dict(ckpt["model_state"])
    return net.eval(), {**info, "epoch": ckpt["epoch"], "path": str(p)}
