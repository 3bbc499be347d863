"""Fall masks: the target drawn from the block mask, the decoder, `predict --masks`, the metrics."""

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch
from PIL import Image

from teeter.base.files import checksum
from teeter.cli import main
from teeter.data.dataset import GenerateConfig, generate, load_index
from teeter.judge.scoring import MaskScene, block_means, iou, mask_scores, top_blocks
from teeter.learn.feeds import load_fall_masks
from teeter.learn.models import TARGETS, ModelError, build_model
from teeter.learn.training import TrainConfig, TrainError, load_model, refuse_other_run, train_and_evaluate

GROUPS = ("4B-2D-Uni", "10B-2D-Uni")
TINY_RUN = dict(model="towernet-s", epochs=1, size=32, batch_size=4, val_fraction=0.25, target="both")
"""A real run in seconds: 1 epoch of the small towernet on label and fall mask together."""


@pytest.fixture(scope="module")
def masked(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """2 groups x 8 scenes at 32 px with block masks (calibrated, so about half fall)."""
    out = tmp_path_factory.mktemp("masked") / "data"
    config = GenerateConfig(groups=GROUPS, per_group=8, size=32, nudges=0, sampler="calibrated", mask=True)
    generate(out, config, workers=1, progress=False)
    return out


@pytest.fixture(scope="module")
def both_run(masked: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict]:
    """A real 1-epoch towernet-s trained on label and fall mask together."""
    run = tmp_path_factory.mktemp("runs") / "both"
    cfg = TrainConfig(data=str(masked), out=str(run), **TINY_RUN)
    return run, train_and_evaluate(cfg, progress=False)


# --- the target -----------------------------------------------------------------------------


@pytest.mark.slow
def test_fall_mask_is_the_block_mask_restricted_to_moved_blocks(masked: Path) -> None:
    index = load_index(masked)
    got = load_fall_masks(masked, index, 32).numpy()
    assert got.shape == (len(index), 32, 32)
    falling_seen = 0
    for k, row in index.iterrows():
        ids = np.asarray(Image.open(masked / row["mask"]))
        moved = {int(b) for b in row["moved"]}
        expected = np.vectorize(lambda v, moved=moved: v > 0 and (v - 1) in moved)(ids)
        assert np.array_equal(got[k].astype(bool), expected), row["scene_id"]
        if row["stable"]:
            assert not got[k].any()
        falling_seen += int(got[k].any())
    assert falling_seen > 0
    # cached: the second load reads DATA/cache and gives the same masks
    assert (masked / "cache" / "32px" / f"{GROUPS[0]}-train.fall.pt").exists()
    assert np.array_equal(load_fall_masks(masked, index, 32).numpy(), got)


def test_fall_masks_from_stored_fall_masks_or_block_masks_agree(masked: Path, tmp_path: Path) -> None:
    """generate --mask stores fall masks; an index without them (a dataset re-rendered before they
    existed) gets them drawn from the block masks, the same pixels."""
    import shutil

    index = load_index(masked)
    assert index["fall_mask"].notna().all()
    stored = load_fall_masks(masked, index, 32).numpy()
    copy = tmp_path / "no-fall-masks"
    shutil.copytree(masked, copy, ignore=shutil.ignore_patterns("cache", "fall_masks"))
    index.drop(columns=["fall_mask", "fall_mask_sha256", "fall_mask_bytes"]).to_parquet(
        copy / "index.parquet"
    )
    card = json.loads((copy / "dataset.json").read_text())
    card["checksums"]["index.parquet"] = checksum(copy / "index.parquet")
    (copy / "dataset.json").write_text(json.dumps(card))
    drawn = load_fall_masks(copy, load_index(copy), 32).numpy()
    assert np.array_equal(drawn, stored) and drawn.any()


def test_a_scenes_fall_mask_by_hand() -> None:
    ids = np.array([[0, 1, 1], [2, 2, 0], [3, 0, 3]])  # blocks 0, 1, 2
    scene = MaskScene(np.zeros(ids.shape), ids, (1, 2), (float("nan"), 0.1, 0.2), (0.1, 0.3, 0.5))
    assert scene.falling().tolist() == [[0, 0, 0], [1, 1, 0], [1, 0, 1]]
    assert scene.falling([0]).tolist() == [[0, 1, 1], [0, 0, 0], [0, 0, 0]] and not scene.falling([]).any()


def test_fall_mask_target_needs_block_masks(tmp_path: Path, capsys) -> None:
    plain, out = tmp_path / "plain", tmp_path / "run"
    config = GenerateConfig(
        groups=GROUPS[:1], per_group=4, size=32, nudges=0, sampler="calibrated", mask=False
    )
    generate(plain, config, workers=1, progress=False)
    args = ["train", "--data", str(plain), "--out", str(out), "--target", "both", "--epochs", "1"]
    assert main([*args, "--size", "32", "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "no block mask" in err and "--mask" in err
    assert not (out / "last.pt").exists()


# --- the model ------------------------------------------------------------------------------


@pytest.mark.parametrize("size", [32, 64, 48])
def test_decoder_gives_one_logit_and_a_map_the_input_size(size: int) -> None:
    torch.manual_seed(0)
    net, info = build_model("towernet", target="both")
    net.eval()
    x = torch.randint(0, 256, (3, 3, size, size), dtype=torch.uint8)
    logit, pixels = net(x, masks=True)
    assert logit.shape == (3,) and pixels.shape == (3, size, size)
    assert torch.allclose(net(x), logit)  # the label path is the same network
    assert info["target"] == "both" and info["parameters"] > build_model("towernet")[1]["parameters"]
    fall = net.fall_map(x)
    assert fall.shape == (3, size, size) and float(fall.min()) >= 0 and float(fall.max()) <= 1


def test_batchnorm_recalibration_reaches_the_decoder() -> None:
    """Validation recomputes batch-norm statistics with a plain forward pass; the decoder's too."""
    from teeter.learn.training import recalibrate_batchnorm

    torch.manual_seed(0)
    net, _ = build_model("towernet-s", target="both")
    recalibrate_batchnorm(net, torch.randint(0, 256, (8, 3, 32, 32), dtype=torch.uint8), torch.device("cpu"))
    norm = net.body.decoder.up_half[1]
    assert float(norm.running_mean.abs().sum()) > 0 and int(norm.num_batches_tracked) == 1


def test_mask_only_model_answers_falls_from_its_pixels() -> None:
    torch.manual_seed(0)
    net, _ = build_model("towernet-s", target="mask")
    net.eval()
    x = torch.randint(0, 256, (2, 3, 32, 32), dtype=torch.uint8)
    logit, pixels = net(x, masks=True)
    assert torch.allclose(logit, pixels.flatten(1).amax(dim=1))


def test_label_model_is_unchanged_and_gives_no_masks() -> None:
    net, info = build_model("towernet")
    assert "target" not in info and not net.has_masks
    assert not any(k.startswith("body.decoder") for k in net.state_dict())
    with pytest.raises(ModelError, match="label only"):
        net(torch.zeros(1, 3, 64, 64), masks=True)
    with pytest.raises(ModelError, match="towernet"):
        build_model("lenet", target="mask")
    with pytest.raises(ModelError, match="label, mask, both"):
        build_model("towernet", target="pixels")


def test_identity_of_label_runs_is_kept(tmp_path: Path) -> None:
    """A run recorded before `target` existed is still the same run as a label run of its settings."""
    old = {k: v for k, v in TrainConfig(data="D", out="O").resolved().__dict__.items()}
    old = json.loads(json.dumps({k: v for k, v in old.items() if k not in ("target", "mask_weight")}))
    refuse_other_run(tmp_path, old, TrainConfig(data="D", out="O"))
    with pytest.raises(TrainError, match="target"):
        refuse_other_run(tmp_path, old, TrainConfig(data="D", out="O", target="both"))


def test_trained_run_records_its_masks(both_run: tuple[Path, dict]) -> None:
    run, ev = both_run
    net, meta = load_model(run)
    assert net.has_masks and meta["model_info"]["target"] == "both"
    assert (
        ev["target"] == "both" and json.loads((run / "config.json").read_text())["config"]["target"] == "both"
    )
    masks = json.loads((run / "eval.json").read_text())["masks"]
    unstable = int((~pd.read_csv(run / "predictions.csv")["stable"]).sum())
    assert masks["scenes"] == unstable > 0
    for judge in (masks["model"], masks["top_block"], masks["critical_stack"]["baseline"]):
        assert 0 <= judge["mask_iou"]["mean"] <= 1 and judge["mask_iou"]["n"] == unstable
        assert judge["block_accuracy"]["n"] > unstable  # several blocks per scene
    figure = Image.open(run / "fall-masks.png")
    assert figure.width > 300
    report = (run / "report.md").read_text()
    assert "top block falls" in report and "fall-masks.png" in report
    assert "data:image/png;base64," in (run / "report.html").read_text()


# --- predict --masks ------------------------------------------------------------------------


def test_predict_masks_writes_a_probability_picture_the_size_of_each_input(
    both_run: tuple[Path, dict], masked: Path, tmp_path: Path, capsys
) -> None:
    run, _ = both_run
    index = load_index(masked)
    same = masked / index["image"].iloc[0]
    other = tmp_path / "wide.png"
    Image.open(masked / index["image"].iloc[-1]).resize((50, 40)).save(other)
    out = tmp_path / "masks"
    assert main(["predict", "--model", str(run), str(same), str(other), "--masks", str(out)]) == 0
    lines = [json.loads(x) for x in capsys.readouterr().out.splitlines()]
    assert [Path(r["mask"]).name for r in lines] == [f"{same.stem}.fall.png", "wide.fall.png"]
    first, second = Image.open(out / f"{same.stem}.fall.png"), Image.open(out / "wide.fall.png")
    assert (first.mode, first.size) == ("L", (32, 32)) and (second.mode, second.size) == ("L", (50, 40))
    net, _ = load_model(run)
    x = torch.from_numpy(np.asarray(Image.open(same).convert("RGB")).transpose(2, 0, 1).copy())
    expected = np.round(net.fall_map(x[None])[0].numpy() * 255)
    grey = np.asarray(first, dtype=float)
    assert np.abs(grey - expected).max() <= 1  # grey = 255 x p(pixel falls)
    assert grey.min() >= 0 and grey.max() <= 255 and grey.std() > 0


def test_predict_masks_refuses_a_label_model(
    paper_registry: Path, masked: Path, tmp_path: Path, capsys, monkeypatch
) -> None:
    monkeypatch.setenv("TEETER_CHECKPOINTS", str(paper_registry))
    image = masked / load_index(masked)["image"].iloc[0]
    out = tmp_path / "masks"
    assert main(["predict", "--model", "paper", str(image), "--masks", str(out)]) == 2
    captured = capsys.readouterr()
    assert captured.out == "" and len(captured.err.strip().splitlines()) == 1
    assert "label only" in captured.err and "--target both" in captured.err
    assert not out.exists()


def test_train_refuses_an_unknown_target(masked: Path, tmp_path: Path, capsys) -> None:
    out = tmp_path / "run"
    with pytest.raises(SystemExit) as exit:
        main(["train", "--data", str(masked), "--out", str(out), "--target", "pixels"])
    err = capsys.readouterr().err
    assert exit.value.code == 2 and err.count("\n") == 1
    assert err.startswith("teeter train: error: argument --target: invalid choice: 'pixels'")
    assert all(f"'{t}'" in err for t in TARGETS)
    assert not out.exists()
    with pytest.raises(ModelError, match=r"^unknown `target` 'pixels'; choose one of: label, mask, both$"):
        TrainConfig(data=str(masked), out=str(out), target="pixels").resolved()


# --- metrics on hand-worked arrays ----------------------------------------------------------


def test_iou_and_block_means_by_hand() -> None:
    a = np.array([[1, 1, 0], [0, 0, 0]], dtype=bool)
    b = np.array([[0, 1, 1], [0, 0, 0]], dtype=bool)
    assert iou(a, b) == pytest.approx(1 / 3)
    assert iou(np.zeros((2, 2)), np.zeros((2, 2))) == 1.0
    ids = np.array([[1, 1, 2], [0, 2, 2]])  # block 0: two pixels, block 1: three, block 2: none
    prob = np.array([[0.2, 0.4, 1.0], [0.9, 0.5, 0.6]])
    means = block_means(prob, ids, 3)
    assert means[:2] == pytest.approx([0.3, 0.7]) and np.isnan(means[2])
    assert top_blocks([0.1, 0.5, 0.5005, 0.3]) == [1, 2]


def _scene() -> MaskScene:
    """Three blocks stacked 0 (bottom), 1, 2 (top), rows 4-5, 2-3, 0-1 of a 6 x 2 picture; blocks 1
    and 2 moved, 2 first. The model sees block 2 fall (0.9), block 1 half (0.6 and 0.2) and block 0
    stand (0.1)."""
    ids = np.array([[3, 3], [3, 3], [2, 2], [2, 2], [1, 1], [1, 1]])
    prob = np.array([[0.9, 0.9], [0.9, 0.9], [0.6, 0.6], [0.2, 0.2], [0.1, 0.1], [0.1, 0.1]])
    return MaskScene(prob, ids, (1, 2), (float("nan"), 0.3, 0.1), (0.1, 0.3, 0.5), critical=(1, 2))


def test_mask_scores_by_hand() -> None:
    s = mask_scores([_scene()])
    model, top = s["model"], s["top_block"]
    # model: predicted pixels rows 0-2 (6 px), true rows 0-3 (8 px): IoU 6/8
    assert model["mask_iou"]["mean"] == pytest.approx(0.75)
    # block means: 0.1, 0.4, 0.9 -> judged: block 2 falls only; right on blocks 0 and 2
    assert (model["block_accuracy"]["n"], model["block_accuracy"]["accuracy"]) == (3, pytest.approx(2 / 3))
    assert model["first_block_accuracy"]["accuracy"] == 1.0
    # top block: block 2's 4 px of the 8 true px
    assert top["mask_iou"]["mean"] == pytest.approx(0.5)
    assert top["block_accuracy"]["accuracy"] == pytest.approx(2 / 3)
    assert top["first_block_accuracy"]["accuracy"] == 1.0
    crit = s["critical_stack"]
    assert crit["scenes"] == 1 and crit["baseline"]["mask_iou"]["mean"] == 1.0
    assert crit["baseline"]["block_accuracy"]["accuracy"] == 1.0


def test_mask_scores_first_block_and_missing_baseline() -> None:
    base = _scene()
    # block 1 first: the top-block answer (block 2) is wrong; the model judges only block 2 to fall
    late = MaskScene(base.prob, base.block_mask, (1, 2), (float("nan"), 0.1, 0.3), base.heights, None)
    s = mask_scores([late])
    assert s["model"]["first_block_accuracy"]["accuracy"] == 0.0
    assert s["top_block"]["first_block_accuracy"]["accuracy"] == 0.0
    assert s["critical_stack"]["scenes"] == 0
    assert s["critical_stack"]["baseline"]["mask_iou"]["mean"] is None


def test_experiment_report_shows_the_fall_masks(masked: Path, tmp_path: Path) -> None:
    from teeter.experiments import SETUPS, ExperimentConfig, run_setup
    from teeter.experiments.results import write_report

    out = tmp_path / "exp"
    ec = ExperimentConfig(data=str(masked), out=str(out), progress=False, **TINY_RUN)
    result = run_setup(SETUPS["general"], ec)
    masks = result["masks"]["all"]
    assert masks["gallery"] == "general/runs/all/fall-masks.png"
    assert json.loads((out / "general" / "results.json").read_text())["masks"]["all"]["scenes"] > 0
    write_report(out, "t", [], {"general": result})
    md = (out / "report.md").read_text()
    assert "## Which blocks fall: " in md and "(general/runs/all/fall-masks.png)" in md
    assert "| top block falls |" in md
