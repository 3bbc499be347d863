"""The block reader (issue 25): a tower read out of its picture in the camera's terms and lifted back
to boxes, trained on a real tiny dataset, resumed, and put to use through `teeter train --model
reader` and `teeter predict`, judged by statics."""

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from conftest import one_line_error as one_line
from conftest import run_cli as cli
from teeter.data.datafolder import load_card, load_index
from teeter.judge.visibility import scene_camera
from teeter.physics.statics import analytic_judge
from teeter.scene.camera import Camera
from teeter.scene.readout import ReadoutError, decode, encode, reader_camera, scene_view, settle
from teeter.scene.tower import scene_from_dict

torch = pytest.importorskip("torch")

from teeter.learn.reader import ReaderNet, read, reader_loss, tower_targets, train_reader  # noqa: E402
from teeter.learn.reader_config import ReaderConfig  # noqa: E402

SIZE = 32


def scenes(data: Path) -> tuple[pd.DataFrame, dict]:
    return load_index(data), load_card(data)["parameters"]["camera"]


def test_perfect_targets_lift_back_to_the_true_boxes_within_a_millimetre(data):
    """What the reader is trained to say, decoded through the picture's view, is the tower itself;
    through a bare camera at the estimated distance it is the same tower up to where it stands."""
    index, camera = scenes(data)
    targets = tower_targets(index, camera, slots=14)
    for i, text in enumerate(index["scene"]):
        truth = scene_from_dict(json.loads(text), check=False)
        cam = scene_camera(truth, camera)
        view = scene_view(truth, cam)
        back = decode(targets.fields[i][targets.present[i]], view)
        want = sorted(tuple(np.round(b.position, 6)) for b in truth.blocks)
        got = np.array(sorted(tuple(b.position) for b in back))
        assert np.abs(got - np.array(want)).max() < 1e-3
        bare = decode(
            targets.fields[i][targets.present[i]], reader_camera(cam, float(np.exp(targets.log_distance[i])))
        )
        shift = np.array(bare[0].position) - np.array(back[0].position)
        assert np.allclose(
            [np.subtract(a.position, b.position) for a, b in zip(bare, back)], shift, atol=1e-6
        )
        assert analytic_judge(settle(back)).stable == analytic_judge(truth).stable


def test_a_reading_that_is_not_boxes_is_refused():
    view = scene_view(
        scene_from_dict({"blocks": [{"size": [0.2, 0.2, 0.6], "position": [0, 0, 0.3]}]}), Camera()
    )
    with pytest.raises(ReadoutError, match="6 fields"):
        decode(np.zeros((2, 5)), view)
    with pytest.raises(ReadoutError, match="above 0"):
        decode(np.array([[0, 0, 0, 0.1, -0.1, 0.1]]), view)
    with pytest.raises(ReadoutError, match="finite"):
        decode(np.array([[np.nan, 0, 0, 0.1, 0.1, 0.1]]), view)
    assert len(encode([], view)) == 0


def test_the_set_loss_ignores_the_order_of_the_blocks(data):
    """The Hungarian matching pairs slots with blocks, so shuffling the true blocks leaves the loss."""
    index, camera = scenes(data)
    t = tower_targets(index.iloc[:4], camera, slots=14)
    torch.manual_seed(0)
    net = ReaderNet(SIZE, 8, 14).eval()
    images = torch.randint(0, 255, (4, 3, SIZE, SIZE), dtype=torch.uint8)
    fields, present = torch.from_numpy(t.fields), torch.from_numpy(t.present)
    shuffled = fields.clone()
    for i in range(4):
        k = int(present[i].sum())
        shuffled[i, :k] = fields[i, torch.randperm(k)]
    d = torch.from_numpy(t.log_distance)
    with torch.no_grad():
        assert reader_loss(net, images, fields, present, d).item() == pytest.approx(
            reader_loss(net, images, shuffled, present, d).item(), rel=1e-6
        )


def config(data: Path, out: Path, **kw) -> ReaderConfig:
    return ReaderConfig(data=str(data), out=str(out), size=SIZE, width=8, batch_size=4, **{"epochs": 3, **kw})


@pytest.mark.slow
def test_the_reader_learns_and_a_resumed_run_ends_with_the_weights_of_an_unbroken_one(data, tmp_path):
    whole = train_reader(config(data, tmp_path / "whole"), progress=False)
    losses = [h["train_loss"] for h in whole.history]
    assert len(losses) == 3 and losses[-1] < losses[0]
    part = train_reader(config(data, tmp_path / "resumed"), progress=False, stop_after=1)
    assert len(part.history) == 1
    with pytest.raises(Exception, match="already holds a run"):
        train_reader(config(data, tmp_path / "resumed"), progress=False)
    with pytest.raises(Exception, match="another reader run"):
        train_reader(config(data, tmp_path / "resumed", lr=1e-3), progress=False, resume=True)
    train_reader(config(data, tmp_path / "resumed"), progress=False, resume=True)
    a, b = (torch.load(tmp_path / n / "last.pt", weights_only=True) for n in ("whole", "resumed"))
    assert a["epoch"] == b["epoch"] == 3
    assert all(torch.equal(a["model_state"][k], b["model_state"][k]) for k in a["model_state"])
    drop = [{k: v for k, v in h.items() if k != "seconds"} for h in a["history"]]
    assert drop == [{k: v for k, v in h.items() if k != "seconds"} for h in b["history"]]


@pytest.fixture(scope="module")
def trained(data, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("reader") / "run"
    done = cli(
        "train", "--model", "reader", "--data", str(data), "--out", str(out), "--epochs", "2",
        "--size", str(SIZE), "--batch-size", "4", "--quiet",
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert "test accuracy" in done.stdout and "constant predictor" in done.stdout
    return out


@pytest.mark.slow
def test_train_writes_a_run_scored_beside_what_it_read(trained, data):
    ev = json.loads((trained / "eval.json").read_text())
    test = load_index(data).query("split == 'test'")
    assert ev["pooled"]["n"] == len(test) and ev["model"] == "reader"
    assert ev["reading"]["pooled"]["towers"] == len(test)
    assert ev["reading"]["pooled"]["true_blocks"] == int(test["n_blocks"].sum())
    preds = pd.read_csv(trained / "predictions.csv")
    assert set(preds["scene_id"]) == set(test["scene_id"])
    assert preds["p_fall"].between(0, 1).all()
    record = json.loads((trained / "config.json").read_text())
    assert record["model"] == "reader" and record["config"]["size"] == SIZE and "versions" in record


@pytest.mark.slow
def test_predict_answers_in_the_shape_every_model_answers_in_and_writes_the_blocks(trained, data, tmp_path):
    pictures = [str(data / p) for p in load_index(data)["image"][:3]]
    theirs = cli("predict", "--model", "paper", *pictures)
    ours = cli("predict", "--model", str(trained), "--blocks", str(tmp_path / "b"), *pictures)
    assert theirs.returncode == 0 and ours.returncode == 0, ours.stderr
    theirs_rows = [json.loads(x) for x in theirs.stdout.splitlines()]
    ours_rows = [json.loads(x) for x in ours.stdout.splitlines()]
    assert [r["image"] for r in ours_rows] == pictures
    for a, b in zip(theirs_rows, ours_rows):
        assert set(a) <= set(b) and {type(a[k]) for k in a} == {type(b[k]) for k in a}
        assert 0 <= b["p_fall"] <= 1 and b["falls"] == (b["p_fall"] >= 0.5)
        scene_file = Path(b["blocks"])
        assert scene_file.name == Path(b["image"]).stem + ".scene.json"
        assert len(json.loads(scene_file.read_text())["blocks"]) == b["n_blocks"]
    first = Path(ours_rows[0]["blocks"])
    if ours_rows[0]["n_blocks"]:
        sim = cli("simulate", str(first))
        assert sim.returncode == 0, sim.stderr


@pytest.mark.slow
def test_the_readings_python_gives_are_what_predict_prints(trained, data):
    from teeter.learn.inference import load_model

    model = load_model(trained)
    pictures = [str(data / p) for p in load_index(data)["image"][:4]]
    printed = [
        json.loads(x)["p_fall"]
        for x in cli("predict", "--model", str(trained), *pictures).stdout.splitlines()
    ]
    assert model.predict(pictures) == pytest.approx(printed, abs=1e-6)
    from teeter.learn.foldercache import load_images

    rows = load_index(data).iloc[:4]
    assert len(read(model.net, load_images(data, rows, SIZE))) == 4


@pytest.mark.slow
def test_bad_reader_arguments_get_one_line_and_exit_2(data, trained, tmp_path):
    out = str(tmp_path / "x")
    one_line(
        cli("train", "--model", "reader", "--data", str(data), "--out", out, "--pretrained"), "--pretrained"
    )
    one_line(
        cli("train", "--model", "reader", "--data", str(data), "--out", out, "--size", "40"), "multiple of 16"
    )
    one_line(
        cli("train", "--model", "reader", "--data", str(data), "--out", out, "--mirror", "render"), "flip"
    )
    one_line(
        cli("train", "--model", "reader", "--data", str(data), "--out", str(trained)), "already holds a run"
    )
    assert not Path(out).exists()
    picture = str(data / load_index(data)["image"][0])
    one_line(cli("predict", "--model", "paper", "--blocks", str(tmp_path / "b"), picture), "block reader")
    one_line(cli("predict", "--model", str(trained), "--masks", str(tmp_path / "m"), picture), "fall masks")
    assert not (tmp_path / "b").exists() and not (tmp_path / "m").exists()
