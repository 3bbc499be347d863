"""The block reader: a picture in, the tower's blocks out, then physics judges them.

The paper's model-based route ("recover the 3D scene, then simulate") joined from parts teeter has:
a CNN reads each block out of the picture in the camera's terms (:mod:`teeter.scene.readout`: where
its centre lies in the frame, its depth relative to the tower's centre, how large it looks along
each world axis), trained from scratch on the dataset's stored geometry. It reads as CenterNet
(Zhou et al. 2019, "Objects as Points") detects: on a grid of cells half the picture's size, a
heat map peaks at each block's centre and the peak's cell says where in it the centre lies and the
block's depth and extents, so blocks are read in any number and order, each where it is seen.
A reading is lifted to world boxes through the picture's camera, set down as the samplers build
towers (:func:`teeter.scene.readout.settle`), and judged by the noisy observer of Battaglia et al.
2013 with the reader's own error as its noise (:func:`teeter.judge.readings.judge_reading`): p_fall
is the share of perceptual samples the analytic statics judge (or an engine) finds falling.

The network (:class:`ReaderNet`): the picture with two position planes (CoordConv: where a block
is decides whether it overhangs), a stride-1 stem, four stride-2 stages and a feature pyramid back
up to the grid, a head of :data:`OUTPUTS` maps, and the camera's distance from the coarsest stage.
Training (:func:`train_reader`) is seeded and deterministic on CPU: AdamW with cosine decay, every
epoch checkpointed (last.pt, with the optimiser's and the shuffle's state, so ``resume`` ends with
the weights of an unbroken run), the epoch kept (best.pt) the one with the lowest validation loss
on a share of the training split, whose readings then also choose the heat threshold and the
observer's noise.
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
from teeter.scene.tower import Scene, scene_from_dict

N_FIELDS = len(FIELDS)
OUTPUTS = 1 + N_FIELDS
"""Per cell: the logit of holding a block's centre, the centre's offset in the cell (2) and the
block's log depth and apparent extents (:data:`teeter.scene.readout.FIELDS` but u and v), normalised."""
THRESHOLD = 0.3
"""A cell whose heat is a local peak at least this high holds a block; training replaces it with
the threshold that reads the right block count most often on its validation share."""


def scene_of(text: str) -> Scene:
    """A scene from the index's ``scene`` column (JSON text, written by teeter, so not re-checked)."""
    return scene_from_dict(json.loads(text), check=False)


def lifted(text: str, reading: Reading, card_camera: dict[str, Any]) -> tuple[Scene, Scene]:
    """(the true tower of an index ``scene`` text, ``reading`` of its picture lifted through the
    camera that drew it and set down): what a reading is measured against in metres."""
    truth = scene_of(text)
    cam = scene_camera(truth, card_camera)
    return truth, reading.scene(cam, scene_view(truth, cam))


@dataclass(frozen=True)
class Targets:
    """What the reader is trained to say about N pictures, in the camera's terms."""

    fields: np.ndarray
    """N x slots x 6 (:data:`FIELDS`), zero where no block is."""
    present: np.ndarray
    """N x slots bool: slot k holds a block (blocks fill the first slots, the top of the picture first)."""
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
    """Pictures (uint8 N x 3 x S x S) in; on a grid of S/2 x S/2 cells, each cell's logit of holding
    a block's centre and that block's offset in the cell, log depth and apparent extents
    (normalised), plus the log camera distance, out (:meth:`forward` -> (N x 7 x G x G, N))."""

    has_masks = False

    def __init__(self, size: int, width: int, slots: int) -> None:
        super().__init__()
        self.size, self.width, self.slots = size, width, slots
        w = width
        self.stem = nn.Sequential(*_conv(5, w, 1))
        self.down = nn.ModuleList(
            nn.Sequential(*_conv(a, b, 2), *_conv(b, b, 1))
            for a, b in ((w, 2 * w), (2 * w, 4 * w), (4 * w, 8 * w), (8 * w, 8 * w))
        )
        self.lateral = nn.ModuleList(nn.Conv2d(c, 2 * w, 1) for c in (2 * w, 4 * w, 8 * w, 8 * w))
        self.smooth = nn.ModuleList(nn.Sequential(*_conv(2 * w, 2 * w, 1)) for _ in range(3))
        self.head = nn.Sequential(*_conv(2 * w, 2 * w, 1), nn.Conv2d(2 * w, OUTPUTS, 1))
        self.far = nn.Linear(8 * w, 1)
        nn.init.constant_(self.head[-1].bias[0], -2.0)
        self.register_buffer("mean", torch.zeros(N_FIELDS))
        self.register_buffer("std", torch.ones(N_FIELDS))
        self.register_buffer("distance", torch.zeros(2))
        self.register_buffer("threshold", torch.tensor(THRESHOLD))
        ramp = torch.linspace(-1, 1, size)
        self.register_buffer(
            "planes", torch.stack([ramp.expand(size, size), ramp[:, None].expand(size, size)])
        )

    @property
    def grid(self) -> int:
        return self.size // 2

    def forward(self, images: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        x = (images.float() / 255 - 0.5) / 0.25
        x = self.stem(torch.cat([x, self.planes.expand(len(x), -1, -1, -1)], 1))
        levels = []
        for stage in self.down:
            x = stage(x)
            levels.append(x)
        top = self.lateral[-1](levels[-1])
        for k in (2, 1, 0):
            up = nn.functional.interpolate(top, size=levels[k].shape[-2:], mode="nearest")
            top = self.smooth[k](up + self.lateral[k](levels[k]))
        return self.head(top), self.far(levels[-1].mean((2, 3))).squeeze(-1)


def _conv(a: int, b: int, stride: int) -> list[nn.Module]:
    return [nn.Conv2d(a, b, 3, stride, 1, bias=False), nn.BatchNorm2d(b), nn.ReLU()]


SPLAT = 1.0
"""Spread (cells) of the Gaussian each block centre is splatted with in the target heat map."""


def dense_targets(fields: torch.Tensor, present: torch.Tensor, grid: int) -> dict[str, torch.Tensor]:
    """The heat map a reader is trained to draw (N x G x G: 1 at each block centre's cell, a
    Gaussian around it) and, per block kept, its cell, in-cell offset and fields. Of two blocks whose
    centres fall in one cell the nearer (the one seen) is kept."""
    n, k, _ = fields.shape
    col = (fields[..., 0] + 1) / 2 * grid
    row = (1 - fields[..., 1]) / 2 * grid
    cx = col.floor().clamp(0, grid - 1)
    cy = row.floor().clamp(0, grid - 1)
    cell = (cy * grid + cx).long()
    keep = present.clone()
    depth = fields[..., 2]
    for b in range(n):
        seen: dict[int, int] = {}
        for j in torch.nonzero(present[b]).flatten().tolist():
            c = int(cell[b, j])
            if c in seen:
                other = seen[c]
                loser = j if depth[b, j] > depth[b, other] else other
                keep[b, loser] = False
                seen[c] = other if loser == j else j
            else:
                seen[c] = j
    centres = torch.arange(grid, dtype=fields.dtype) + 0.5
    dx = centres.view(1, 1, 1, grid) - col.view(n, k, 1, 1)
    dy = centres.view(1, 1, grid, 1) - row.view(n, k, 1, 1)
    splat = torch.exp(-(dx**2 + dy**2) / (2 * SPLAT**2)) * keep.view(n, k, 1, 1)
    heat = splat.amax(1) if k else torch.zeros((n, grid, grid))
    b, j = torch.nonzero(keep, as_tuple=True)
    heat.view(n, -1)[b, cell[b, j]] = 1.0
    offset = torch.stack([col - cx, row - cy], -1)
    return {"heat": heat, "keep": keep, "cell": cell, "offset": offset}


def reader_loss(
    net: ReaderNet, images: torch.Tensor, fields: torch.Tensor, present: torch.Tensor, log_d: torch.Tensor
) -> torch.Tensor:
    """CenterNet's loss: the penalty-reduced focal loss of the heat map, L1 of each kept block's
    offset and normalised fields at its centre's cell, L1 of the normalised camera distance."""
    maps, dist = net(images)
    t = dense_targets(fields, present, net.grid)
    p = torch.sigmoid(maps[:, 0]).clamp(1e-4, 1 - 1e-4)
    pos = t["heat"] >= 1.0
    focal = torch.where(
        pos, -torch.log(p) * (1 - p) ** 2, -torch.log(1 - p) * p**2 * (1 - t["heat"]) ** 4
    ).sum()
    count = max(int(t["keep"].sum()), 1)
    b, j = torch.nonzero(t["keep"], as_tuple=True)
    cells = t["cell"][b, j]
    at = maps[:, 1:].flatten(2)[b, :, cells]
    want = torch.cat([t["offset"][b, j], ((fields - net.mean) / net.std)[b, j][:, 2:]], -1)
    regress = (at - want).abs().sum() / count / want.shape[-1] if len(b) else maps.new_zeros(())
    d_norm = (log_d - net.distance[0]) / net.distance[1]
    return focal / count + regress + (dist - d_norm).abs().mean()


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
    """The noisy observer's noise (m): the robust spread of its validation share's horizontal errors."""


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
    net.threshold.fill_(choose_threshold(net, val_t[0], val_t[2]))
    sigma = horizontal_error(net, val, camera, val_t[0])
    best_ckpt["model_state"] = net.state_dict()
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
    """k x 6 (:data:`FIELDS`) of the blocks read, the top of the picture first."""
    presence: np.ndarray
    """k: each block's heat at its peak (how sure the reader is it is there)."""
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
def read(
    net: ReaderNet, images: torch.Tensor, batch: int = 256, threshold: float | None = None
) -> list[Reading]:
    """The :class:`Reading` of each picture (uint8 N x 3 x S x S at the net's size): the peaks of its
    heat map (3 x 3 local maxima at least ``threshold``, None: the net's own), at most ``slots``."""
    net.eval()
    cut = float(net.threshold) if threshold is None else threshold
    g = net.grid
    out: list[Reading] = []
    for i in range(0, len(images), batch):
        maps, dist = net(images[i : i + batch])
        heat = torch.sigmoid(maps[:, 0])
        peak = (heat == nn.functional.max_pool2d(heat[:, None], 3, 1, 1)[:, 0]) & (heat >= cut)
        metres = torch.exp(dist * net.distance[1] + net.distance[0]).numpy()
        for m, h, pk, d in zip(maps, heat, peak, metres, strict=True):
            cells = torch.nonzero(pk.flatten()).flatten()
            cells = cells[torch.argsort(-h.flatten()[cells], stable=True)][: net.slots]
            cy, cx = cells // g, cells % g
            reg = m[1:].flatten(1)[:, cells].T
            col, row = cx + reg[:, 0], cy + reg[:, 1]
            rest = reg[:, 2:] * net.std[2:] + net.mean[2:]
            fields = torch.cat([(col / g * 2 - 1)[:, None], (1 - row / g * 2)[:, None], rest], 1).numpy()
            fields[:, 3:] = np.maximum(fields[:, 3:], 1e-3)
            prob = h.flatten()[cells].numpy()
            order = np.argsort(-fields[:, 1], kind="stable")
            out.append(Reading(fields[order].astype(float), prob[order].astype(float), float(d)))
    return out


CUTS = tuple(round(0.1 + 0.05 * k, 2) for k in range(13))
"""The heat thresholds :func:`choose_threshold` tries (0.1 to 0.7)."""


def choose_threshold(net: ReaderNet, images: torch.Tensor, present: torch.Tensor) -> float:
    """The threshold of :data:`CUTS` whose readings of validation pictures most often count their
    towers' blocks right (the lowest of those tied)."""
    want = present.sum(1).numpy()
    right = [np.mean(np.array([len(r.fields) for r in read(net, images, threshold=c)]) == want) for c in CUTS]
    return CUTS[int(np.argmax(right))]


def horizontal_error(
    net: ReaderNet, rows: pd.DataFrame, camera: dict[str, Any], images: torch.Tensor
) -> float:
    """The reader's horizontal position error (m) on ``rows``, as a normal spread robust to blocks it
    missed: 1.4826 times the median absolute x and y error of its blocks matched to the true ones by
    the Hungarian algorithm on centre distance, each reading lifted through its picture's view. (The
    RMS, 6.8 cm at the paper's size, is ruled by the missed blocks matched far away, and as the
    observer's noise it made nearly every tower fall; the robust spread was 3.0 cm.)"""
    from teeter.judge.readings import match_blocks

    errors: list[np.ndarray] = []
    for text, reading in zip(rows["scene"], read(net, images), strict=True):
        truth, got = lifted(text, reading, camera)
        if not got.blocks:
            continue
        m = match_blocks(truth, got)
        a = np.array([truth.blocks[t].position for t, _ in m.pairs])
        b = np.array([got.blocks[r].position for _, r in m.pairs])
        errors.append((a - b)[:, :2])
    if not errors:
        return 0.0
    return float(1.4826 * np.median(np.abs(np.concatenate(errors))))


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
