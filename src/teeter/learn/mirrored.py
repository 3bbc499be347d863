"""The mirrored towers of a dataset folder's scenes, drawn by the renderer (``mirror="render"``,
:attr:`teeter.learn.trainconfig.TrainConfig.mirror`) and cached beside the folder's own pictures."""

from __future__ import annotations

import io
import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pandas as pd
import torch

from teeter.data.dataset import load_index
from teeter.learn.foldercache import cache_key, read_cache, write_cache
from teeter.learn.trainconfig import TrainError
from teeter.rendering.pictures import decode


def load_mirrored(
    data: str | Path, rows: pd.DataFrame, size: int, progress: bool = False
) -> tuple[torch.Tensor, torch.Tensor]:
    """The renderer's pictures (N x 3 x size x size uint8) and fall masks (N x size x size) of the
    mirrored towers of ``rows`` (:meth:`teeter.scene.tower.Scene.mirrored`), drawn as the dataset drew
    its own (its camera, picture size and light), prepared as training prepares pictures, and
    cached beside them (DATA/cache/<size>px/<group>-<split>.mirror.pt). TrainError for scenes drawn
    with a look (randomized or cube pictures), whose mirror would need a mirrored look."""
    from tqdm.auto import tqdm

    from teeter.data.dataset import load_card
    from teeter.rendering.renderer import fall_mask, render
    from teeter.scene.camera import Camera
    from teeter.scene.tower import scene_from_dict

    data = Path(data)
    rows = rows.reset_index(drop=True)
    if "look" in rows.columns and rows["look"].notna().any():
        raise TrainError(
            f"mirror='render' draws the mirrored towers the paper's way, but {data} has pictures drawn "
            "with a look (randomized or cube pictures); use mirror 'flip' or 'off'"
        )
    params = load_card(data)["parameters"]
    camera = Camera(**params["camera"])
    camera = replace(camera, yaw=-camera.yaw)
    images = torch.empty((len(rows), 3, size, size), dtype=torch.uint8)
    masks = torch.empty((len(rows), size, size), dtype=torch.uint8)
    index = load_index(data)
    for (group, split), block in rows.groupby(["group", "split"], sort=False):
        full = index[(index["group"] == group) & (index["split"] == split)]
        path = data / "cache" / f"{size}px" / f"{group}-{split}.mirror.pt"
        key = cache_key(data, full, size) + f"/mirror-1/{params['size']}/{camera}"
        saved = read_cache(path, key)
        if saved is None:
            pics, falls = [], []
            bar = tqdm(
                list(full.itertuples()),
                desc=f"mirror {group} {split}",
                unit="img",
                disable=not progress,
                leave=False,
            )
            for row in bar:
                pic = render(
                    scene_from_dict(json.loads(row.scene), check=False).mirrored(),
                    params["size"],
                    camera=camera,
                )
                pics.append(torch.from_numpy(decode(io.BytesIO(pic.png()), size)[0].copy()))
                fall = fall_mask(pic.mask + 1, [int(k) for k in row.moved])
                falls.append(torch.from_numpy(_resized_mask(fall, size)))
            saved = {"images": torch.stack(pics), "falls": torch.stack(falls)}
            write_cache(path, {"key": key, "ids": list(full["scene_id"]), **saved})
        pos = {sid: i for i, sid in enumerate(full["scene_id"])}
        where = torch.tensor([pos[sid] for sid in block["scene_id"]])
        at = torch.tensor(block.index.to_numpy())
        images[at], masks[at] = saved["images"][where], saved["falls"][where]
    return images, masks


def _resized_mask(pixels: np.ndarray, size: int) -> np.ndarray:
    from PIL import Image

    im = Image.fromarray((pixels > 0).astype(np.uint8))
    if im.size != (size, size):
        im = im.resize((size, size), Image.NEAREST)
    return np.array(im, dtype=np.uint8)
