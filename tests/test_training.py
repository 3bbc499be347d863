"""Training, checkpoints, resume, the train/test wall, mirror augmentation, metrics, predict."""

from __future__ import annotations

import io
import json
import shutil
from dataclasses import replace
from itertools import product
from pathlib import Path

import numpy as np
import pytest
import torch

from conftest import TINY_GROUPS as GROUPS
from teeter import cli
from teeter.base.errors import TeeterError
from teeter.data.dataset import load_index
from teeter.learn.feeds import load_mirrored
from teeter.learn.training import (
    TrainConfig,
    TrainError,
    carve_validation,
    evaluate,
    labels_fall,
    load_images,
    load_model,
    metrics,
    mirror,
    predict_tensor,
    roc_auc,
    train,
    wilson,
)
from teeter.physics.simulation import simulate
from teeter.rendering.pictures import decode
from teeter.rendering.renderer import render
from teeter.scene.tower import Block, Scene, scene_from_dict


def _config(data: Path, out: Path, **over: object) -> TrainConfig:
    base = TrainConfig(
        data=str(data), out=str(out), model="towernet-s", epochs=3, size=32, batch_size=4, val_fraction=0.25
    )
    return replace(base, **over)


def _bce(model: torch.nn.Module, x: torch.Tensor, y: torch.Tensor) -> float:
    p = torch.as_tensor(predict_tensor(model, x, torch.device("cpu"))).clamp(1e-7, 1 - 1e-7)
    return float(-(y * p.log() + (1 - y) * (1 - p).log()).mean())


# --- metrics --------------------------------------------------------------------------------


def test_wilson_matches_the_closed_form_and_stays_in_range() -> None:
    lo, hi = wilson(8, 10)
    assert lo == pytest.approx(0.4902, abs=1e-4) and hi == pytest.approx(0.9433, abs=1e-4)
    assert wilson(0, 5)[0] == 0.0 and wilson(5, 5)[1] == 1.0
    a, b = wilson(50, 100), wilson(500, 1000)
    assert b[1] - b[0] < a[1] - a[0]


def test_metrics_count_falls_as_positive_and_auc_matches_pairs() -> None:
    rng = np.random.default_rng(1)
    stable = rng.random(60) < 0.4
    p = np.clip(np.where(stable, 0.35, 0.65) + rng.normal(0, 0.25, 60), 0, 1)
    m = metrics(stable, p)
    c = m["confusion"]
    assert c["tp"] + c["fn"] == int((~stable).sum()) and c["tn"] + c["fp"] == int(stable.sum())
    assert m["accuracy"] == pytest.approx(np.mean((p >= 0.5) == ~stable))
    recall_fall, recall_stand = c["tp"] / (c["tp"] + c["fn"]), c["tn"] / (c["tn"] + c["fp"])
    assert m["balanced_accuracy"] == pytest.approx((recall_fall + recall_stand) / 2)
    pos, neg = p[~stable], p[stable]
    pairs = np.mean([(a > b) + 0.5 * (a == b) for a, b in product(pos, neg)])
    assert m["roc_auc"] == pytest.approx(pairs)
    assert m["base_rate_stable"] == pytest.approx(stable.mean())
    assert roc_auc(np.ones(4), np.linspace(0, 1, 4)) is None


# --- splits and the test half ---------------------------------------------------------------


def test_validation_is_carved_from_the_training_half_stratified(data: Path) -> None:
    rows = load_index(data)
    train_rows = rows[rows["split"] == "train"].reset_index(drop=True)
    fit, val = carve_validation(train_rows, 0.25, seed=3)
    assert set(fit["scene_id"]).isdisjoint(val["scene_id"])
    assert set(fit["scene_id"]) | set(val["scene_id"]) == set(train_rows["scene_id"])
    for (_, _), stratum in val.groupby(["group", "stable"]):
        assert len(stratum) == 1
    again, _ = carve_validation(train_rows, 0.25, seed=3)
    assert list(again["scene_id"]) == list(fit["scene_id"])


def test_the_test_half_never_reaches_training(data: Path, tmp_path: Path) -> None:
    """Delete every test image from a copy of the dataset: training must not notice at all."""
    cut = tmp_path / "no-test-images"
    shutil.copytree(data, cut, ignore=shutil.ignore_patterns("cache"))
    index = load_index(cut)
    for rel in index.loc[index["split"] == "test", "image"]:
        (cut / rel).write_bytes(b"this was a test image")
    a = train(_config(data, tmp_path / "a", epochs=1), progress=False)
    with pytest.raises(TeeterError, match="does not match its checksums"):  # checked before it starts
        train(_config(cut, tmp_path / "b", epochs=1), progress=False)
    b = train(_config(cut, tmp_path / "b", epochs=1), progress=False, verify=None)
    sa = torch.load(a.run / "last.pt", weights_only=True)["model_state"]
    sb = torch.load(b.run / "last.pt", weights_only=True)["model_state"]
    for k in sa:
        assert torch.equal(sa[k], sb[k]), k
    used = json.loads((b.run / "splits.json").read_text())
    train_ids = set(index.loc[index["split"] == "train", "scene_id"])
    assert set(used["fit"]) | set(used["validation"]) <= train_ids
    with pytest.raises(ValueError, match="cannot|identify|image"):
        evaluate(b.run, cut)


# --- training -------------------------------------------------------------------------------


def test_a_few_steps_lower_the_loss(data: Path, tmp_path: Path) -> None:
    from teeter.learn.models import build_model

    # LeNet has no batch norm, so its eval-mode loss on 8 images tracks what training did
    cfg = _config(data, tmp_path / "run", model="lenet", epochs=12, val_fraction=0.0, mirror=False, lr=5e-3)
    rows = load_index(data)
    rows = rows[rows["split"] == "train"].reset_index(drop=True)
    x, y = load_images(data, rows, 32), labels_fall(rows)
    torch.manual_seed(0)
    before = _bce(build_model("lenet")[0], x, y)
    result = train(cfg, progress=False)
    model, _ = load_model(result.run / "last.pt")
    after = _bce(model, x, y)
    assert after < 0.8 * before, (before, after)
    assert result.history[-1]["train_loss"] < result.history[0]["train_loss"]
    header = (result.run / "metrics.csv").read_text().splitlines()[0]
    assert header.startswith("epoch,train_loss,train_accuracy,val_loss,val_accuracy")
    cfg_rec = json.loads((result.run / "config.json").read_text())
    assert cfg_rec["pretrained"] is False and cfg_rec["config"]["seed"] == 0 and cfg_rec["device"] == "cpu"


def test_checkpoint_round_trip_gives_the_same_predictions(data: Path, tmp_path: Path) -> None:
    result = train(_config(data, tmp_path / "run", epochs=2), progress=False)
    ev = evaluate(result.run, data)
    rows = load_index(data)
    rows = rows[rows["split"] == "test"].reset_index(drop=True)
    x = load_images(data, rows, 32)
    m1, meta = load_model(result.run)
    m2, _ = load_model(result.run / "best.pt")
    p1, p2 = predict_tensor(m1, x, torch.device("cpu")), predict_tensor(m2, x, torch.device("cpu"))
    assert np.array_equal(p1, p2)
    saved = __import__("pandas").read_csv(result.run / "predictions.csv")
    assert list(saved.columns) == ["scene_id", "group", "stable", "p_fall"]
    assert list(saved["scene_id"]) == list(rows["scene_id"])
    assert np.allclose(saved["p_fall"], p1, atol=1e-6)
    assert meta["size"] == 32 and ev["pooled"]["n"] == len(rows)
    assert set(ev["groups"]) == set(GROUPS)


def test_resume_continues_where_it_stopped(data: Path, tmp_path: Path) -> None:
    whole = train(_config(data, tmp_path / "whole", epochs=2), progress=False)
    cfg = _config(data, tmp_path / "cut", epochs=2)
    first = train(cfg, progress=False, stop_after=1)
    assert [h["epoch"] for h in first.history] == [0]
    with pytest.raises(TrainError, match="resume=True"):
        train(cfg, progress=False)
    with pytest.raises(TrainError, match=r"other settings \(lr differ\)"):
        train(replace(cfg, lr=0.1), progress=False, resume=True)
    # a checkpoint written before the shard settings existed still resumes
    ckpt = torch.load(first.run / "last.pt", weights_only=True)
    for key in ("loader_workers", "shuffle_buffer"):
        del ckpt["config"][key]
    torch.save(ckpt, first.run / "last.pt")
    rest = train(cfg, progress=False, resume=True)
    assert [h["epoch"] for h in rest.history] == [0, 1]
    a = torch.load(whole.run / "last.pt", weights_only=True)["model_state"]
    b = torch.load(rest.run / "last.pt", weights_only=True)["model_state"]
    for k in a:
        assert torch.allclose(a[k].float(), b[k].float(), atol=1e-5), k


class _Payload:
    """A pickle that runs code when loaded: what a crafted last.pt in a shared run folder holds."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):
        return (Path.touch, (self.marker,))


def test_a_crafted_last_pt_is_refused_without_running_its_code(data: Path, tmp_path: Path) -> None:
    cfg = _config(data, tmp_path / "run", epochs=2)
    first = train(cfg, progress=False, stop_after=1)
    marker = tmp_path / "payload-ran"
    ckpt = torch.load(first.run / "last.pt", weights_only=True)
    torch.save({**ckpt, "history": _Payload(marker)}, first.run / "last.pt")
    with pytest.raises(TrainError, match="is not a teeter checkpoint"):
        train(cfg, progress=False, resume=True)
    assert not marker.exists()
    torch.save(_Payload(marker), first.run / "best.pt")
    with pytest.raises(TeeterError):
        load_model(first.run)
    assert not marker.exists()


@pytest.mark.cluster
@pytest.mark.slow
def test_torchrun_two_processes_train_on_cpu(data: Path, tmp_path: Path) -> None:
    """DistributedDataParallel with gloo: two ranks, one writer, a usable checkpoint."""
    import subprocess
    import sys

    run = tmp_path / "ddp"
    cmd = [sys.executable, "-m", "torch.distributed.run", "--nproc-per-node", "2", "-m", "teeter", "train"]
    cmd += ["--data", str(data), "--out", str(run), "--model", "towernet-s", "--epochs", "1", "--size", "32"]
    cmd += ["--batch-size", "4", "--quiet", "--device", "cpu"]
    env = {**__import__("os").environ, "OMP_NUM_THREADS": "1"}
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=240, env=env)
    assert done.returncode == 0, done.stderr[-2000:]
    rec = json.loads((run / "config.json").read_text())
    assert rec["world_size"] == 2
    assert (run / "best.pt").exists() and (run / "predictions.csv").exists()


# --- mirror augmentation --------------------------------------------------------------------


def test_mirror_keeps_labels_and_matches_the_mirrored_tower(data: Path) -> None:
    index = load_index(data)
    for _, row in index.iloc[::3].iterrows():
        scene = scene_from_dict(json.loads(row["scene"]))
        twin = scene.mirrored()
        assert simulate(twin, label_only=True).stable == bool(row["stable"]), row["scene_id"]
        seen = torch.from_numpy((render(scene, 32).mask >= 0).astype(np.uint8)).view(1, 1, 32, 32)
        flipped = mirror(seen, torch.tensor([True]))[0, 0].numpy().astype(bool)
        assert np.array_equal(flipped, render(twin, 32).mask >= 0), row["scene_id"]


def _shadow_side(picture: np.ndarray, silhouette: np.ndarray) -> float:
    """Ground brightness left of the tower's foot minus right of it: positive when the cast shadow
    falls to the right, as it does under the key light from the left."""
    grey = picture.astype(float).mean(axis=-1)
    cols, rows = np.flatnonzero(silhouette.any(axis=0)), np.flatnonzero(silhouette.any(axis=1))
    band, ground = slice(rows[-1] - 10, None), ~silhouette
    left = grey[band, : cols[0]][ground[band, : cols[0]]]
    right = grey[band, cols[-1] + 1 :][ground[band, cols[-1] + 1 :]]
    return float(left.mean() - right.mean())


def test_the_rendered_mirror_is_lit_from_the_datasets_side_and_the_flip_is_not(data: Path) -> None:
    block = Scene([Block((0.2, 0.2, 0.6), (0.05, 0.0, 0.3))])
    seen, twin = render(block, 64), render(block.mirrored(), 64)
    assert _shadow_side(seen.rgb, seen.mask >= 0) > 10
    assert _shadow_side(twin.rgb, twin.mask >= 0) > 10
    assert _shadow_side(seen.rgb[:, ::-1], (seen.mask >= 0)[:, ::-1]) < -10
    rows = load_index(data)
    rows = rows[rows["split"] == "train"].reset_index(drop=True)
    images, falls = load_mirrored(data, rows, 32)
    for i in (0, len(rows) - 1):
        scene = scene_from_dict(json.loads(rows["scene"][i]))
        want = decode(io.BytesIO(render(scene.mirrored(), 32).png()), 32)[0]
        assert torch.equal(images[i], torch.from_numpy(want.copy()))
        assert bool(falls[i].any()) == (not rows["stable"][i]), rows["scene_id"][i]
    assert len(list((data / "cache" / "32px").glob("*-train.mirror.pt"))) == len(set(rows["group"]))
    again, _ = load_mirrored(data, rows, 32)
    assert torch.equal(again, images)


def test_training_with_rendered_mirrors_runs_and_records_its_choice(data: Path, tmp_path: Path) -> None:
    run = train(_config(data, tmp_path / "run", epochs=1, mirror="render", target="both"), progress=False)
    assert torch.load(run.run / "last.pt", weights_only=True)["config"]["mirror"] == "render"
    with pytest.raises(TrainError, match="unknown `mirror` 'sideways'"):
        train(_config(data, tmp_path / "bad", mirror="sideways"), progress=False)
    assert TrainConfig.from_record({"data": "d", "out": "o", "mirror": True}).resolved().mirror == "flip"


def test_mirror_flips_exactly_the_chosen_images() -> None:
    x = torch.arange(2 * 3 * 4 * 4, dtype=torch.float32).view(2, 3, 4, 4)
    out = mirror(x, torch.tensor([True, False]))
    assert torch.equal(out[1], x[1]) and not torch.equal(out[0], x[0])
    assert torch.equal(out[0, :, :, 1:], x[0].flip(-1)[:, :, :3])


# --- predict --------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def trained(data: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    return train(_config(data, tmp_path_factory.mktemp("predict") / "run", epochs=1), progress=False).run


def test_predict_prints_one_json_line_per_image(
    trained: Path, data: Path, capsys: pytest.CaptureFixture
) -> None:
    imgs = [str(data / p) for p in load_index(data)["image"].head(3)]
    assert cli.main(["predict", "--model", str(trained), *imgs]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert len(lines) == 3
    for line, img in zip(lines, imgs, strict=True):
        row = json.loads(line)
        assert row["image"] == img and 0.0 <= row["p_fall"] <= 1.0 and row["falls"] == (row["p_fall"] >= 0.5)


@pytest.mark.parametrize("kind", ["missing", "corrupt", "no-model"])
def test_predict_bad_input_exits_2_with_one_line(
    kind: str, trained: Path, data: Path, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    good = str(data / load_index(data)["image"].iloc[0])
    model = str(trained)
    if kind == "missing":
        images = [good, str(tmp_path / "nope.png")]
    elif kind == "corrupt":
        bad = tmp_path / "bad.png"
        bad.write_bytes(b"\x89PNG\r\n\x1a\n garbage")
        images = [good, str(bad)]
    else:
        images, model = [good], str(tmp_path / "no-run")
    assert cli.main(["predict", "--model", model, *images]) == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    assert len(captured.err.strip().splitlines()) == 1 and "error" in captured.err
