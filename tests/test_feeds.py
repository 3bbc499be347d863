"""The pictures a model sees: TowerDataset, load_images on any selection, ShardStream's labels and errors."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from PIL import Image

from conftest import TINY_GROUPS as GROUPS
from teeter.base.errors import TeeterError
from teeter.data.dataset import GenerateConfig, generate, load_index
from teeter.data.shards import shard_paths, write_shards
from teeter.learn.feeds import ShardStream, TowerDataset, decode_image, load_images

DOCS = Path(__file__).resolve().parents[1] / "docs"


def test_tower_dataset_gives_training_pixels_and_falls_as_one(data: Path) -> None:
    index = load_index(data)
    ds = TowerDataset(data, split="test", size=24)
    test = index[index["split"] == "test"].reset_index(drop=True)
    assert len(ds) == len(test) and list(ds.rows["scene_id"]) == list(test["scene_id"])
    for i in range(len(ds)):
        x, y = ds[i]
        assert x.dtype == torch.float32 and x.shape == (3, 24, 24) and 0 <= x.min() and x.max() <= 1
        assert torch.equal((x * 255).round().to(torch.uint8), decode_image(data / test["image"][i], 24))
        assert y == int(not test["stable"][i])
    assert ds.labels().tolist() == [int(not s) for s in test["stable"]]
    assert 0 < sum(ds.labels().tolist()) < len(ds)  # both classes, so the convention is tested
    with pytest.raises(IndexError):
        ds[len(ds)]


def test_tower_dataset_selects_splits_groups_targets_and_transforms(data: Path) -> None:
    index = load_index(data)
    assert len(TowerDataset(data, split=None)) == len(index)
    assert len(TowerDataset(data, split="train")) == int((index["split"] == "train").sum())
    one = TowerDataset(data, split=None, groups=GROUPS[0])
    assert set(one.rows["group"]) == {GROUPS[0]} and len(one) == int((index["group"] == GROUPS[0]).sum())
    native = TowerDataset(data, split="test", target="scene_id")
    x, sid = native[0]
    assert x.shape == (3, 32, 32) and sid == native.rows["scene_id"][0]  # size None: as stored
    flipped = TowerDataset(data, split="test", size=16, transform=lambda t: t.flip(-1))
    assert torch.equal(flipped[0][0], TowerDataset(data, split="test", size=16)[0][0].flip(-1))


def test_tower_dataset_gives_the_fall_mask_or_the_per_block_labels_as_the_target(data: Path) -> None:
    index = load_index(data)
    test = index[index["split"] == "test"].reset_index(drop=True)
    masks = TowerDataset(data, split="test", size=16, target="fall_mask")
    blocks = TowerDataset(data, split="test", target="blocks")
    falling = 0
    for i in range(len(test)):
        x, mask = masks[i]
        stored = np.asarray(Image.open(data / test["fall_mask"][i]).resize((16, 16), Image.NEAREST))
        assert x.shape == (3, 16, 16) and mask.dtype == torch.uint8 and mask.shape == (16, 16)
        assert torch.equal(mask, torch.from_numpy((stored > 0).astype(np.uint8)))
        _, per_block = blocks[i]
        moved = sorted(int(k) for k in test["moved"][i])
        assert per_block.dtype == torch.int64 and len(per_block) == test["n_blocks"][i]
        assert torch.nonzero(per_block).flatten().tolist() == moved
        assert bool(per_block.any()) == (not test["stable"][i]) and bool(mask.any()) <= bool(per_block.any())
        falling += int(mask.any())
    assert 0 < falling < len(test)  # masks with and without falling pixels, so both are tested


def test_tower_dataset_applies_target_transform_to_the_target_and_transform_to_the_image(data: Path) -> None:
    plain = TowerDataset(data, split="test", size=16, target="blocks")
    both = TowerDataset(
        data,
        split="test",
        size=16,
        target="blocks",
        transform=lambda t: t.flip(-1),
        target_transform=lambda y: int(y.sum()),
    )
    for i in range(len(plain)):
        (x, y), (fx, fy) = plain[i], both[i]
        assert torch.equal(fx, x.flip(-1)) and fy == int(y.sum()) == len(plain.rows["moved"][i])
    labels = TowerDataset(data, split="test", target_transform=lambda y: 1 - y)
    assert [labels[i][1] for i in range(len(labels))] == [1 - y for y in plain.labels().tolist()]


def test_tower_dataset_without_masks_refuses_the_fall_mask_in_one_line_naming_the_flag(
    tmp_path: Path,
) -> None:
    bare = tmp_path / "bare"
    config = GenerateConfig(
        groups=("4B-2D-Uni",), per_group=2, size=16, nudges=0, sampler="calibrated", mask=False
    )
    generate(bare, config, workers=1, progress=False)
    assert load_index(bare)["fall_mask"].isna().all()
    with pytest.raises(TeeterError, match="--no-mask") as e:
        TowerDataset(bare, split=None, target="fall_mask")
    assert "\n" not in str(e.value) and "teeter render" in str(e.value)
    assert TowerDataset(bare, split=None, target="blocks")[0][1].shape == (4,)  # moved is stored anyway


def test_tower_dataset_batches_through_a_dataloader_with_workers(data: Path) -> None:
    ds = TowerDataset(data, split="train", size=16)
    loader = torch.utils.data.DataLoader(ds, batch_size=5, num_workers=2)
    xs, ys = zip(*loader, strict=True)
    assert torch.cat(ys).tolist() == ds.labels().tolist() and torch.cat(xs).shape == (len(ds), 3, 16, 16)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"split": "val"}, "split"),
        ({"size": 0}, "size"),
        ({"target": "colour"}, "target"),
        ({"groups": ("14B-3D-NonUni",)}, "not in this dataset"),
    ],
)
def test_tower_dataset_bad_arguments_are_one_line_errors(data: Path, kwargs: dict, match: str) -> None:
    with pytest.raises(TeeterError, match=match) as e:
        TowerDataset(data, **kwargs)
    assert "\n" not in str(e.value)


def test_tower_dataset_refuses_shards_and_non_datasets(data: Path, tmp_path: Path) -> None:
    write_shards(data, tmp_path / "s", per_shard=8, masks=False)
    with pytest.raises(TeeterError, match="ShardStream"):
        TowerDataset(tmp_path / "s")
    with pytest.raises(TeeterError, match="index.parquet"):
        TowerDataset(tmp_path)


def test_load_images_takes_any_selection_of_the_index(data: Path) -> None:
    df = load_index(data)
    test = df[(df.split == "test") & (df.index > 0)]  # not re-indexed: the labels start past 0
    assert test.index[0] != 0 and len(test) > 1
    x = load_images(data, test, 24)
    assert x.shape == (len(test), 3, 24, 24)
    for i, image in enumerate(test["image"]):
        assert torch.equal(x[i], decode_image(data / image, 24))


def test_shard_stream_labels_falls_as_one_and_refuses_a_dataset_folder(data: Path, tmp_path: Path) -> None:
    write_shards(data, tmp_path / "s", per_shard=5, masks=False)
    stable = load_index(data).set_index("scene_id")["stable"]
    seen = {sid: y for _, y, sid, _ in ShardStream(tmp_path / "s", size=16, ids=True)}
    assert seen == {sid: int(not s) for sid, s in stable.items()}
    assert ShardStream(tmp_path / "s").paths == shard_paths(tmp_path / "s")
    for wrong in (data, [str(data)], tmp_path):
        with pytest.raises(TeeterError, match="TowerDataset") as e:
            ShardStream(wrong)
        assert "\n" not in str(e.value)
    assert "a dataset folder" in str(pytest.raises(TeeterError, ShardStream, data).value)


@pytest.mark.slow
def test_the_learning_docs_dataloader_example_runs(data: Path, tmp_path: Path, paper_registry: Path) -> None:
    """The six-line block in docs/learning.md, on the tiny dataset, with a tiny 'paper' checkpoint."""
    text = (DOCS / "learning.md").read_text()
    block = re.search(r"## A dataset folder as a PyTorch Dataset.*?```python\n(.*?)```", text, re.S).group(1)
    assert len(block.strip().splitlines()) == 6
    code = (
        block.replace('"data/demo"', repr(str(data)))
        + "\nassert x.shape[1:] == (3, 32, 32) == (3, model.size, model.size)\n"
    )
    code += "assert ((p_fall >= 0) & (p_fall <= 1)).all() and len(p_fall) == len(y)\n"
    env = {
        "PYTHONPATH": ":".join(sys.path),
        "TEETER_CHECKPOINTS": str(paper_registry),
        "PATH": "/usr/bin:/bin",
    }
    done = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
