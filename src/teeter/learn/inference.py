"""A trained model put to use: forward passes over image tensors in batches (:func:`predict_tensor`,
:func:`predict_masks`), a checkpoint loaded as a :class:`TrainedModel` (:func:`load_model`: a run
folder, a .pt file or a shipped name), and p_fall for picture files (:func:`predict`, which
``teeter predict`` and ``teeter.predict`` run), with the warnings on its answers: pictures of
another size (:class:`SizeWarning`), scenes the model trained on and towers outside its groups.
"""

from __future__ import annotations

import json
import pickle
import warnings
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from teeter.base.errors import TeeterWarning, user_stacklevel
from teeter.base.files import atomic_write
from teeter.data.dataset import DatasetError, load_index
from teeter.learn.checkpoints import resolve_model
from teeter.learn.devices import autocast, pick_device, set_cpu_threads
from teeter.learn.foldercache import read_picture
from teeter.learn.networks import StabilityNet, build_model
from teeter.learn.reader import ReaderNet
from teeter.learn.reader_config import READER
from teeter.learn.trainconfig import TrainError


@torch.no_grad()
def predict_tensor(
    model: nn.Module, images: torch.Tensor, device: torch.device, batch: int = 256
) -> np.ndarray:
    """p_fall for a uint8 image tensor, in batches."""
    was = model.training
    model.eval()
    out = []
    for i in range(0, len(images), batch):
        x = images[i : i + batch].to(device, non_blocking=True)
        with autocast(device):
            out.append(torch.sigmoid(model(x).float()).cpu())
    model.train(was)
    return torch.cat(out).numpy() if out else np.zeros(0)


@torch.no_grad()
def predict_masks(
    model: StabilityNet, images: torch.Tensor, device: torch.device, batch: int = 256
) -> np.ndarray:
    """Per-pixel fall probabilities (N x size x size float32) for a uint8 image tensor, in batches."""
    model.eval()
    out = []
    for i in range(0, len(images), batch):
        with autocast(device):
            out.append(model.fall_map(images[i : i + batch].to(device)).float().cpu())
    return torch.cat(out).numpy() if out else np.zeros((0, 0, 0), dtype=np.float32)


@dataclass(frozen=True, eq=False)
class TrainedModel:
    """A trained model as :func:`load_model` gives it: the network, its record and its input size.

    ``net, info = load_model(...)`` still unpacks it as the (network, record) pair it once was.
    """

    net: StabilityNet | EnsembleNet | ReaderNet
    """The network (an ensemble's members as one; a block reader), in eval mode on :attr:`device`."""
    info: dict[str, Any]
    """The checkpoint's record: ``model_info``, ``size``, ``epoch``, ``path`` and, for a shipped
    model, ``card`` (its ``checkpoints.json`` entry: accuracy beside the constant predictor, the
    groups it trained on, the commands that remake it)."""
    size: int
    """Input size in px: pictures are resized to it as training resized its own."""
    spec: str
    """What it was loaded as (a shipped name or a path), as warnings name it."""
    device: torch.device = torch.device("cpu")

    def __iter__(self) -> Iterator[Any]:
        return iter((self.net, self.info))

    def __repr__(self) -> str:
        model, epoch = self.info.get("model_info", {}).get("model"), self.info.get("epoch")
        return f"TrainedModel({self.spec!r}: {model}, {self.size} px, epoch {epoch}, {self.device})"

    def predict(self, images: str | Path | Sequence[str | Path] | torch.Tensor) -> np.ndarray:
        """p_fall (float, one per picture) for picture files (one or a list; prepared as training
        prepared its own, with :func:`predict_images`' warnings) or an image tensor N x 3 x H x W
        (uint8 as :func:`teeter.learn.feeds.decode_image` gives, or float in [0, 1] as
        :class:`teeter.TowerDataset` gives), at :attr:`size` px."""
        if isinstance(images, torch.Tensor):
            x = images if images.dim() == 4 else images.unsqueeze(0)
            if x.shape[1:] != (3, self.size, self.size):
                raise TrainError(
                    f"images must be N x 3 x {self.size} x {self.size} (this model's size), got "
                    f"{tuple(images.shape)}; resize them, or give picture files"
                )
            if x.is_floating_point():
                x = x.clamp(0, 1).mul(255).round().to(torch.uint8)
            if isinstance(self.net, ReaderNet):
                from teeter.learn.reader_judge import judge_pictures

                rows = judge_pictures(
                    self.net, self.info["model_info"], x, [f"image-{i}" for i in range(len(x))]
                )
                return np.array([r["p_fall"] for r in rows], dtype=np.float64)
            return predict_tensor(self.net, x, self.device)
        rows, _ = predict_with_model(self, [images] if isinstance(images, (str, Path)) else list(images))
        return np.array([r["p_fall"] for r in rows], dtype=np.float64)


ENSEMBLE = "ensemble.json"
"""An ensemble folder's listing: ``{"members": [...]}``, each a .pt file or run folder, relative
to the folder (or absolute)."""


class EnsembleNet(nn.Module):
    """Several trained networks as one: the mean of the members' p_fall, returned as its logit so
    that every caller's sigmoid gives that mean back. Gives no fall masks."""

    has_masks = False

    def __init__(self, members: Sequence[nn.Module]) -> None:
        super().__init__()
        self.members = nn.ModuleList(members)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        p = torch.stack([torch.sigmoid(m(x).float()) for m in self.members]).mean(0)
        return torch.logit(p, eps=1e-7)


def write_ensemble(folder: str | Path, members: Sequence[str | Path]) -> Path:
    """Make ``folder`` an ensemble of ``members`` (run folders or .pt files, two or more, stored
    relative to the folder where they lie inside it): ``--model folder`` then answers with the
    members' mean p_fall. Each member is loaded first, so a bad one writes nothing."""
    from teeter.base.json_files import write_json

    folder = Path(folder)
    if len(members) < 2:
        raise TrainError(f"an ensemble needs two or more members, got {len(members)}")
    for m in members:
        load_model(m)
    folder.mkdir(parents=True, exist_ok=True)
    home = folder.resolve()
    listed = [str(_relative(Path(m).resolve(), home)) for m in members]
    write_json(folder / ENSEMBLE, {"members": listed})
    return folder / ENSEMBLE


def _relative(path: Path, home: Path) -> Path:
    return path.relative_to(home) if path.is_relative_to(home) else path


def _ensemble_members(listing: Path) -> list[Path]:
    """The members an ensemble.json lists, as paths; TrainError when it lists none or is not one."""
    try:
        members = json.loads(listing.read_text())["members"]
        if not isinstance(members, list) or len(members) < 2 or not all(isinstance(m, str) for m in members):
            raise ValueError("members")
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise TrainError(
            f"{listing} is not an ensemble listing ({type(e).__name__}); it holds "
            '{"members": [RUN_OR_PT, ...]}, two or more'
        ) from None
    return [listing.parent / m for m in members]


def _load_ensemble(folder: Path, spec: str, device: str | torch.device) -> TrainedModel:
    loaded = [load_model(m, device) for m in _ensemble_members(folder / ENSEMBLE)]
    sizes = {m.size for m in loaded}
    if len(sizes) > 1:
        raise TrainError(f"the members of the ensemble {folder} take different sizes ({sorted(sizes)} px)")
    net = EnsembleNet([m.net for m in loaded]).eval()
    meta = {
        "model_info": _ensemble_info(loaded),
        "size": loaded[0].size,
        "epoch": [m.info["epoch"] for m in loaded],
        "path": str(folder / ENSEMBLE),
        "members": [m.info["path"] for m in loaded],
    }
    return TrainedModel(net, meta, loaded[0].size, spec, torch.device(device))


def _network(info: dict[str, Any]) -> StabilityNet | EnsembleNet | ReaderNet:
    """An untrained network of the kind a checkpoint's ``model_info`` records (an ensemble's
    ``members`` each built so), for its saved weights to be loaded into."""
    if info["model"] == "ensemble":
        return EnsembleNet([_network(m) for m in info["members"]])
    if info["model"] == READER:
        return ReaderNet(info["size"], info["width"], info["slots"])
    return build_model(info["model"], pretrained=False, target=info.get("target", "label"))[0]


def save_ensemble(members: Sequence[str | Path], path: str | Path) -> Path:
    """One checkpoint file holding every member's weights (two or more run folders or .pt files
    of one input size), which :func:`load_model` loads as their :class:`EnsembleNet`: how an
    ensemble ships as a single file under one name."""
    from teeter.base.files import atomic_torch_save

    if len(members) < 2:
        raise TrainError(f"an ensemble needs two or more members, got {len(members)}")
    loaded = [load_model(m) for m in members]
    sizes = {m.size for m in loaded}
    if len(sizes) > 1:
        raise TrainError(f"the members take different sizes ({sorted(sizes)} px); give members of one size")
    net = EnsembleNet([m.net for m in loaded])
    state = {
        "model_state": net.state_dict(),
        "model_info": _ensemble_info(loaded),
        "size": loaded[0].size,
        "epoch": [m.info["epoch"] for m in loaded],
    }
    atomic_torch_save(state, Path(path))
    return Path(path)


def _ensemble_info(loaded: Sequence[TrainedModel]) -> dict[str, Any]:
    infos = [m.info["model_info"] for m in loaded]
    return {
        "model": "ensemble",
        "pretrained": any(bool(i.get("pretrained")) for i in infos),
        "members": infos,
    }


def load_model(path: str | Path, device: str | torch.device = "cpu") -> TrainedModel:
    """A trained model and its record from a run folder (its best.pt), a checkpoint file (an
    ensemble's too, :func:`save_ensemble`), the name of a shipped checkpoint (``teeter models``;
    :func:`teeter.learn.checkpoints.resolve_model`), or an ensemble folder (its :data:`ENSEMBLE`
    listing; :func:`write_ensemble`)."""
    from teeter.learn.checkpoints import shipped

    p = resolve_model(path)
    if p.is_dir() and (p / ENSEMBLE).is_file():
        return _load_ensemble(p, str(path), device)
    if p.is_dir():
        p = p / "best.pt"
    if not p.exists():
        raise TrainError(f"no checkpoint at {p}; give a run folder made by 'teeter train' or a .pt file")
    try:
        ckpt = torch.load(p, map_location="cpu", weights_only=True)
        model = _network(ckpt["model_info"])
        model.load_state_dict(ckpt["model_state"])
    except (
        RuntimeError,
        KeyError,
        EOFError,
        OSError,
        TypeError,
        ValueError,
        AttributeError,
        IndexError,
        pickle.UnpicklingError,
    ) as e:
        raise TrainError(f"{p} is not a teeter checkpoint ({type(e).__name__})") from None
    dev = torch.device(device)
    model.to(dev).eval()
    meta = {"model_info": ckpt["model_info"], "size": ckpt["size"], "epoch": ckpt["epoch"], "path": str(p)}
    card = shipped().get(str(path)) if not Path(path).exists() else None
    if card is not None:
        meta["card"] = card.listing()
    return TrainedModel(model, meta, int(ckpt["size"]), str(path), dev)


class SizeWarning(TeeterWarning):
    """Pictures of another size than the model's: resized as training did, but a tower rendered at
    another size looks different to the model (thinner edges, other shading), so p_fall shifts."""


def predict(
    model: str | Path | TrainedModel,
    images: str | Path | Sequence[str | Path],
    *,
    device: str = "cpu",
    masks: str | Path | None = None,
    blocks: str | Path | None = None,
) -> list[dict[str, Any]]:
    """p_fall for picture files (``teeter.predict``): one row per picture, ``{"image", "p_fall",
    "falls"}``, as ``teeter predict`` prints them, after checking every one can be read (so
    nothing is half-printed).

    ``model`` is a shipped name (``teeter models``), a run folder, a .pt file or a model
    :func:`load_model` gave; ``images`` one picture file or a list. Each picture is prepared
    exactly as the training pictures were (:func:`teeter.rendering.pictures.prepare`: upright, RGB, centre
    square, resized to the model's size); a :class:`SizeWarning` names those that were not already
    that size, a :class:`teeter.learn.checkpoints.TrainedSceneWarning` dataset pictures of scenes it
    trained on, and a :class:`teeter.learn.checkpoints.OutsideGroupsWarning` towers outside the groups
    it trained on (where the picture says: a teeter render's record, or a dataset picture's index
    row; a photograph gets none).
    With ``masks`` (a folder), a model trained with a fall mask (``target`` mask or both) also
    writes ``masks/<image stem>.fall.png``: the fall probability of each pixel as grey 0-255,
    resized bilinearly to the picture's own size; each row then names its ``mask``.
    A block reader (``teeter train --model reader``) answers from the blocks it reads, judged by
    physics (:mod:`teeter.learn.reader_judge`); each row also gives ``n_blocks``, and with
    ``blocks`` (a folder) names ``blocks``, the read tower written as ``<image stem>.scene.json``.
    """
    paths = [str(images)] if isinstance(images, (str, Path)) else [str(i) for i in images]
    return predict_with_model(model, paths, device, masks, blocks)[0]


def predict_images(
    model: str | Path | TrainedModel, images: list[str], device: str = "cpu", masks: str | Path | None = None
) -> list[dict[str, Any]]:
    """:func:`predict` under its older name, ``device`` and ``masks`` also by position."""
    return predict(model, images, device=device, masks=masks)


def predict_with_model(
    model: str | Path | TrainedModel,
    images: list[str],
    device: str = "cpu",
    masks: str | Path | None = None,
    blocks: str | Path | None = None,
) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    """(:func:`predict_images`' rows, the model's record from :func:`load_model`: model_info, size,
    epoch and the checkpoint's path), for outputs that record which model answered."""
    set_cpu_threads(None)
    loaded = model if isinstance(model, TrainedModel) else load_model(model, pick_device(device))
    net, meta, dev, spec = loaded.net, loaded.info, loaded.device, loaded.spec
    reader = isinstance(net, ReaderNet)
    if blocks is not None and not reader:
        raise TrainError(f"`blocks` needs a block reader (teeter train --model reader); {spec} is not one")
    if blocks is not None:
        from teeter.base.files import writable_folder

        writable_folder(blocks, "blocks")
        _distinct_stems(images, blocks, ".scene.json")
    if masks is not None:
        _check_masks_out(net, spec, images, masks)
    size = loaded.size
    read = [read_picture(p, size) for p in images]
    other = [(path, own) for path, (_, own) in zip(images, read, strict=True) if own != (size, size)]
    if other:
        path, (w, h) = other[0]
        warnings.warn(
            f"{len(other)} of {len(images)} pictures are not {size}x{size} px (the first: {path}, {w}x{h}); "
            f"cropped to their centred square and resized to {size} px as training did, but predictions "
            f"are most reliable on towers rendered at {size} px (teeter render --size {size})",
            SizeWarning,
            stacklevel=user_stacklevel(),
        )
    _warn_about_pictures(spec, images)
    tensors = [x for x, _ in read]
    if reader:
        from teeter.learn.reader_judge import judge_pictures

        stack = torch.stack(tensors) if tensors else torch.zeros((0, 3, size, size), dtype=torch.uint8)
        return judge_pictures(net, meta["model_info"], stack, images, blocks=blocks), meta
    p = predict_tensor(net, torch.stack(tensors), dev) if tensors else np.zeros(0)
    rows = [
        {"image": str(path), "p_fall": round(float(q), 6), "falls": bool(q >= 0.5)}
        for path, q in zip(images, p, strict=True)
    ]
    if masks is not None:
        maps = predict_masks(net, torch.stack(tensors), dev)
        for row, path, (_, own), prob in zip(rows, images, read, maps, strict=True):
            row["mask"] = str(write_fall_png(prob, own, Path(masks) / f"{Path(path).stem}.fall.png"))
    return rows, meta


def _dataset_rows(images: list[str]) -> dict[str, tuple[str, str, str]]:
    """picture path -> (scene id, scene JSON, group) for those of ``images`` that are dataset
    pictures (DATA/images/GROUP/ID.png beside DATA/index.parquet), each index read once."""
    found: dict[str, tuple[str, str, str]] = {}
    indexes: dict[Path, dict[str, tuple[str, str, str]]] = {}
    for path in images:
        p = Path(path).resolve()
        root = p.parents[2] if len(p.parents) > 2 else p.parent
        if root not in indexes:
            try:
                index = load_index(root) if (root / "index.parquet").is_file() else None
            except (DatasetError, OSError):
                index = None
            indexes[root] = (
                {}
                if index is None
                else {
                    str((root / rel).resolve()): (sid, sc, g)
                    for rel, sid, sc, g in zip(
                        index["image"], index["scene_id"], index["scene"], index["group"]
                    )
                }
            )
        if str(p) in indexes[root]:
            found[path] = indexes[root][str(p)]
    return found


def _warn_about_pictures(model: str | Path, images: list[str]) -> None:
    """A :class:`teeter.learn.checkpoints.TrainedSceneWarning` when some of ``images`` are dataset
    pictures of scenes ``model`` trained on, and a :class:`teeter.learn.checkpoints.OutsideGroupsWarning`
    when some show towers outside its training groups, by the picture's own record
    (:func:`teeter.rendering.pictures.picture_record`) or else its dataset's index."""
    from teeter.learn.checkpoints import warn_if_outside, warn_if_trained
    from teeter.rendering.pictures import picture_record
    from teeter.scene.tower import parse_group, scene_digest

    rows = _dataset_rows(images)
    if rows:
        warn_if_trained(
            model, {sid: scene_digest(sc) for sid, sc, _ in rows.values()}, "dataset pictures given"
        )
    records: list[tuple[str, dict[str, Any]]] = []
    for path in images:
        record = picture_record(path)
        if record is None and path in rows:
            group = parse_group(rows[path][2])
            record = {"blocks": group.n_blocks, "family": group.family, "group": group.name}
        if record is not None:
            records.append((path, record))
    if records:
        warn_if_outside(model, records)


def _check_masks_out(net: StabilityNet, model: str | Path, images: list[str], masks: str | Path) -> None:
    """TrainError, before anything is read or written, unless ``net`` gives fall masks, ``masks``
    is a folder that can be written, and no two pictures would write the same mask file."""
    from teeter.base.files import writable_folder

    if not net.has_masks:
        raise TrainError(
            f"{model} was trained on the fall label only and gives no fall masks; `masks` needs a run "
            "trained with teeter train --target both (or mask)"
        )
    writable_folder(masks, "masks")
    _distinct_stems(images, masks, ".fall.png")


def _distinct_stems(images: list[str], folder: str | Path, suffix: str) -> None:
    """TrainError if two pictures would write the same ``<stem><suffix>`` file in ``folder``."""
    stems: dict[str, str] = {}
    for path in images:
        stem = Path(path).stem
        if stem in stems:
            raise TrainError(
                f"{stems[stem]} and {path} would both write {stem}{suffix} in {folder}; give pictures "
                "distinct names"
            )
        stems[stem] = path


def write_fall_png(prob: np.ndarray, own: tuple[int, int], path: Path) -> Path:
    """A probability map as a greyscale PNG (0-255) of ``own`` (width, height), written atomically."""
    import io

    from PIL import Image

    grey = Image.fromarray(np.round(np.clip(prob, 0, 1) * 255).astype(np.uint8))
    if grey.size != own:
        grey = grey.resize(own, Image.BILINEAR)
    buf = io.BytesIO()
    grey.save(buf, format="PNG")
    atomic_write(path, buf.getvalue())
    return path
