"""Shipped checkpoints: the registry, `teeter models`, `predict --model NAME`, and predict's bad input."""

from __future__ import annotations

import json
import os
import re
import shutil
import struct
import subprocess
import sys
import zlib
from fnmatch import fnmatch
from pathlib import Path

import pandas as pd
import pytest
import torch
from PIL import Image

import teeter
from conftest import TINY_GROUPS
from teeter import cli
from teeter.base.errors import TeeterError
from teeter.data.dataset import load_card, load_index
from teeter.experiments.results import constant_predictions
from teeter.learn.checkpoints import (
    ENV,
    CheckpointError,
    OutsideGroupsWarning,
    registry_folder,
    resolve_model,
    ship,
    shipped,
    trained_groups,
    trained_scenes,
)
from teeter.learn.training import load_model, predict_images
from teeter.rendering.pictures import picture_record
from teeter.scene.tower import GROUP_NAMES, scene_digest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture
def registry(paper_registry: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    monkeypatch.setenv(ENV, str(paper_registry))
    return paper_registry


def _one_line_exit_2(argv: list[str], capsys: pytest.CaptureFixture) -> str:
    assert cli.main(argv) == 2
    out = capsys.readouterr()
    assert out.out == "" and len(out.err.strip().splitlines()) == 1, out.err
    return out.err


@pytest.mark.slow
def test_ship_lists_the_run_with_its_measured_accuracy_and_commands(registry: Path) -> None:
    entry = shipped()["paper"]
    ev = json.loads((registry / "run" / "eval.json").read_text())
    assert entry.path == registry / "paper.pt" and entry.path.stat().st_size < 300_000
    assert entry.model == "towernet-s" and entry.size == 32 and entry.pretrained is False
    assert entry.accuracy["accuracy"] == ev["pooled"]["accuracy"] and entry.accuracy["n"] == ev["pooled"]["n"]
    assert entry.accuracy["ci95"] == ev["pooled"]["ci95"] and "Wilson" in entry.accuracy["measured"]
    assert entry.commands == ("tests/conftest.py",) and entry.record["config"]["epochs"] == 2
    assert resolve_model("paper") == entry.path
    assert resolve_model(registry / "run") == registry / "run"  # a path that exists wins


def test_a_shipped_name_predicts_what_its_run_predicted(registry: Path, data: Path) -> None:
    saved = pd.read_csv(registry / "run" / "predictions.csv")
    index = load_index(data).set_index("scene_id")
    images = [str(data / index.loc[sid, "image"]) for sid in saved["scene_id"]]
    by_name = predict_images("paper", images)
    by_run = predict_images(registry / "run", images)
    assert [r["p_fall"] for r in by_name] == [r["p_fall"] for r in by_run]
    assert [r["p_fall"] for r in by_name] == pytest.approx(list(saved["p_fall"]), abs=2e-6)


def _constant_accuracy(test: pd.DataFrame) -> float:
    """The accuracy of each group's majority answer on ``test``, by teeter.experiments.results' own judge."""
    judged = constant_predictions(test)
    return float(((judged["p_fall"] >= 0.5) == ~judged["stable"].astype(bool)).mean())


def test_teeter_models_prints_each_accuracy_beside_its_constant_and_groups(
    registry: Path, data: Path, capsys: pytest.CaptureFixture
) -> None:
    entry = shipped()["paper"]
    assert cli.main(["models"]) == 0
    block = capsys.readouterr().out
    assert block.startswith("paper ")
    assert "towernet-s" in block and "from scratch" in block and f"n={entry.accuracy['n']}" in block
    assert f"{100 * entry.accuracy['accuracy']:.1f}%" in block and "the tiny test dataset" in block
    test = load_index(data).query("split == 'test'")
    constant = _constant_accuracy(test)
    assert f"constant predictor {100 * constant:.1f}% on the same scenes" in block
    assert "trained for: 4B-2D-Uni, 10B-3D-Uni: towers of 4 or 10 wooden blocks" in block
    assert cli.main(["models", "--json"]) == 0
    listed = json.loads(capsys.readouterr().out)["checkpoints"]
    assert [e["name"] for e in listed] == ["paper"] and listed[0]["commands"] == ["tests/conftest.py"]
    assert listed[0]["groups"] == list(TINY_GROUPS) and listed[0]["accuracy"]["constant"]["n"] == len(test)


def test_ship_records_the_constant_the_groups_and_every_epochs_seconds(registry: Path, data: Path) -> None:
    entry = shipped()["paper"]
    test = load_index(data).query("split == 'test'")
    c = entry.accuracy["constant"]
    assert c["accuracy"] == pytest.approx(_constant_accuracy(test))
    assert c["n"] == entry.accuracy["n"] == len(test)
    assert set(c["groups"]) == set(TINY_GROUPS) and "majority" in c["measured"]
    assert entry.groups == TINY_GROUPS == trained_groups(registry / "run") == trained_groups("paper")
    epochs = pd.read_csv(registry / "run" / "metrics.csv")["seconds"]
    assert entry.train_seconds == round(float(epochs.sum()), 2) > 0


def test_a_training_time_not_recorded_is_listed_as_not_recorded(
    paper_registry: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture
) -> None:
    listing = json.loads((paper_registry / "checkpoints.json").read_text())
    listing["checkpoints"][0]["train_seconds"] = None
    (tmp_path / "checkpoints.json").write_text(json.dumps(listing))
    monkeypatch.setenv(ENV, str(tmp_path))
    assert cli.main(["models"]) == 0
    first = capsys.readouterr().out.splitlines()[0]
    assert first.startswith("paper ") and "training time not recorded" in first and " 0 s" not in first


def test_predict_by_shipped_name_on_the_command_line(
    registry: Path, data: Path, capsys: pytest.CaptureFixture
) -> None:
    img = str(data / load_index(data).query("split == 'test'")["image"].iloc[0])
    assert cli.main(["predict", "--model", "paper", img]) == 0
    out = capsys.readouterr()
    assert json.loads(out.out)["image"] == img and out.err == ""  # 32 px picture, 32 px model: no warning


def test_a_shipped_model_records_the_scenes_it_trained_on_and_predict_names_them(
    registry: Path, data: Path, capsys: pytest.CaptureFixture
) -> None:
    index = load_index(data)
    train_half = index[index["split"] == "train"]
    entry = shipped()["paper"]
    assert entry.trained_scenes["seed"] == load_card(data)["parameters"]["seed"]
    assert sorted(entry.trained_scenes["digests"]) == sorted(scene_digest(s) for s in train_half["scene"])
    assert trained_scenes("paper") == trained_scenes(registry / "run") == set(entry.trained_scenes["digests"])
    seen = [str(data / p) for p in train_half["image"][:3]]
    fresh = [str(data / p) for p in index[index["split"] == "test"]["image"][:2]]
    assert cli.main(["predict", "--model", "paper", *seen, *fresh]) == 0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "3 of the 5 dataset pictures given are scenes the model 'paper'" in err[0]
    assert cli.main(["predict", "--model", "paper", *fresh]) == 0
    assert capsys.readouterr().err == ""


def test_score_names_scored_scenes_that_a_shipped_model_trained_on(
    paper_registry: Path, data: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys
) -> None:
    # a registry whose model lists two of the dataset's test scenes among its training scenes
    folder = tmp_path / "registry"
    folder.mkdir()
    listing = json.loads((paper_registry / "checkpoints.json").read_text())
    test = load_index(data).query("split == 'test'")
    listing["checkpoints"][0]["trained_scenes"]["digests"] = [scene_digest(s) for s in test["scene"][:2]]
    (folder / "checkpoints.json").write_text(json.dumps(listing))
    (folder / "paper.pt").write_bytes((paper_registry / "paper.pt").read_bytes())
    monkeypatch.setenv(ENV, str(folder))
    preds = tmp_path / "p.csv"
    test.assign(p_fall=0.5)[["scene_id", "p_fall"]].to_csv(preds, index=False)
    assert (
        cli.main(["score", "--predictions", str(preds), "--data", str(data), "--out", str(tmp_path / "s")])
        == 0
    )
    err = capsys.readouterr().err
    assert f"2 of the {len(test)} scored test scenes are scenes the model 'paper' trained on" in err
    record = json.loads((tmp_path / "s" / "results.json").read_text())
    assert len(record["trained_scene_warnings"]) == 1


def _teeter(*args: str) -> subprocess.CompletedProcess:
    """A real ``python3 -m teeter`` run with the package's own shipped models."""
    env = {k: v for k, v in os.environ.items() if k != ENV}
    return subprocess.run([sys.executable, "-m", "teeter", *args], capture_output=True, text=True, env=env)


@pytest.mark.slow
def _render_readme_tower(tmp_path: Path) -> Path:
    """The README's example tower (2 blocks) rendered by `teeter render` at 64 px: tmp_path/two.png."""
    readme = (ROOT / "README.md").read_text()
    (tmp_path / "two.json").write_text(
        re.search(r"## The scene file.*?```json\n(.*?)```", readme, re.S).group(1)
    )
    done = _teeter("render", str(tmp_path / "two.json"), "--out", str(tmp_path / "two.png"), "--size", "64")
    assert done.returncode == 0, done.stderr
    return tmp_path / "two.png"


def test_predict_warns_once_when_a_render_shows_a_tower_outside_the_models_groups(
    data: Path, tmp_path: Path
) -> None:
    _render_readme_tower(tmp_path)
    assert picture_record(tmp_path / "two.png") == {"blocks": 2, "family": "paper"}
    done = _teeter("predict", "--model", "paper", str(tmp_path / "two.png"))
    assert done.returncode == 0 and json.loads(done.stdout)["image"] == str(tmp_path / "two.png")
    (line,) = done.stderr.strip().splitlines()
    assert line.startswith("teeter predict: warning: ") and "2 wooden blocks" in line
    assert "the paper's 16 groups: towers of 4, 6, 10 or 14 wooden blocks" in line
    # a tower of one of the paper's groups (4B-2D-Uni), from its stored scene: inside, no warning
    sid = load_index(data).query("group == '4B-2D-Uni'")["scene_id"].iloc[0]
    (tmp_path / "four.json").write_text(_teeter("scene", str(data), sid).stdout)
    assert (
        _teeter(
            "render", str(tmp_path / "four.json"), "--out", str(tmp_path / "four.png"), "--size", "64"
        ).returncode
        == 0
    )
    assert picture_record(tmp_path / "four.png") == {"blocks": 4, "family": "paper", "group": "4B-2D-Uni"}
    done = _teeter("predict", "--model", "paper", str(tmp_path / "four.png"))
    assert done.returncode == 0 and done.stderr == "" and len(done.stdout.splitlines()) == 1


def test_the_outside_groups_warning_counts_each_picture_given_and_points_at_the_callers_line(
    tmp_path: Path,
) -> None:
    _render_readme_tower(tmp_path)
    two = str(tmp_path / "two.png")
    with pytest.warns(OutsideGroupsWarning) as caught:
        teeter.predict("paper", [two, two, two])
    (w,) = [w for w in caught if issubclass(w.category, OutsideGroupsWarning)]
    assert "3 of the 3 teeter pictures given" in str(w.message)
    assert Path(w.filename).resolve() == Path(__file__).resolve()  # the user's line, not teeter's


def test_a_dataset_picture_without_a_record_is_placed_by_its_index_and_a_photo_is_not_judged(
    data: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture
) -> None:
    monkeypatch.delenv(ENV, raising=False)
    copy = tmp_path / "d"
    shutil.copytree(data, copy, ignore=shutil.ignore_patterns("cache"))
    img = copy / load_index(copy).query("group == '4B-2D-Uni'")["image"].iloc[0]
    Image.open(img).save(img)  # saved again by another program: its record is gone
    plain = tmp_path / "photo.png"
    Image.open(img).save(plain)  # the same pixels outside any dataset, as a photograph would be
    assert picture_record(img) is None and picture_record(plain) is None
    assert cli.main(["predict", "--model", "photo", str(img), str(plain)]) == 0
    (line,) = [w for w in capsys.readouterr().err.splitlines() if "trained on (the first" in w]
    assert "1 of the 1 teeter pictures" in line and f"{img}, 4 wooden blocks, group 4B-2D-Uni" in line
    assert "2C, 3C, 4C: towers of 2, 3 or 4 painted cubes" in line
    assert trained_groups("photo") == ("2C", "3C", "4C") and trained_groups(data) == ()


def test_a_picture_of_another_size_is_resized_with_one_warning(
    registry: Path, data: Path, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    img = data / load_index(data)["image"].iloc[0]
    big = tmp_path / "big.png"
    Image.open(img).resize((96, 96), Image.BILINEAR).save(big)
    assert cli.main(["predict", "--model", "paper", str(img), str(big)]) == 0
    out = capsys.readouterr()
    assert len(out.out.splitlines()) == 2
    warning = out.err.strip().splitlines()
    assert len(warning) == 1 and "warning" in warning[0] and "1 of 2" in warning[0] and "96x96" in warning[0]
    assert "--size 32" in warning[0]


def test_unknown_model_name_lists_the_shipped_ones(
    registry: Path, data: Path, capsys: pytest.CaptureFixture
) -> None:
    img = str(data / load_index(data)["image"].iloc[0])
    err = _one_line_exit_2(["predict", "--model", "papr", img], capsys)
    assert "'papr'" in err and "shipped models: paper" in err


@pytest.mark.parametrize("kind", ["random-bytes", "other-pickle", "empty"])
def test_a_garbage_model_file_is_one_line(
    kind: str, registry: Path, data: Path, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    bad = tmp_path / "model.pt"
    if kind == "random-bytes":
        bad.write_bytes(bytes(range(256)) * 40)
    elif kind == "other-pickle":
        torch.save({"weights": [1, 2, 3]}, bad)
    else:
        bad.write_bytes(b"")
    img = str(data / load_index(data)["image"].iloc[0])
    assert "not a teeter checkpoint" in _one_line_exit_2(["predict", "--model", str(bad), img], capsys)


def test_a_damaged_shipped_file_is_refused(paper_registry: Path, tmp_path: Path) -> None:
    copy = tmp_path / "reg"
    copy.mkdir()
    (copy / "checkpoints.json").write_text((paper_registry / "checkpoints.json").read_text())
    (copy / "paper.pt").write_bytes((paper_registry / "paper.pt").read_bytes()[:-10])
    with pytest.raises(CheckpointError, match="damaged"):
        resolve_model("paper", registry=copy)
    (copy / "checkpoints.json").write_text("{not json")
    with pytest.raises(CheckpointError, match="not a checkpoint listing"):
        shipped(copy)


def test_ship_refuses_an_unfinished_run_and_a_bad_name(paper_registry: Path, tmp_path: Path) -> None:
    with pytest.raises(CheckpointError, match="best.pt"):
        ship(tmp_path, "x", trained_on="", commands=[], registry=tmp_path)
    with pytest.raises(CheckpointError, match="letters"):
        ship(paper_registry / "run", "../x", trained_on="", commands=[], registry=tmp_path)
    assert not list(tmp_path.iterdir())


def _png_declaring(path: Path, width: int, height: int) -> None:
    """A valid 1x1 PNG whose header then claims ``width`` x ``height``: what a bomb shows Pillow."""
    Image.new("RGB", (1, 1)).save(path)
    raw = bytearray(path.read_bytes())
    ihdr = struct.pack(">II", width, height) + bytes(raw[24:29])
    raw[16:29] = ihdr
    raw[29:33] = struct.pack(">I", zlib.crc32(b"IHDR" + ihdr))
    path.write_bytes(bytes(raw))


@pytest.mark.parametrize("kind", ["20000x20000", "bomb"])
def test_huge_pictures_are_one_line_errors(
    kind: str, registry: Path, data: Path, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    bad = tmp_path / f"{kind}.png"
    if kind == "bomb":  # 90 M pixels of zeros in a 90 kB file, over Pillow's 89.5 M limit
        Image.new("1", (10_000, 9_000)).save(bad)
        assert bad.stat().st_size < 200_000
    else:
        _png_declaring(bad, 20_000, 20_000)
    good = str(data / load_index(data)["image"].iloc[0])
    err = _one_line_exit_2(["predict", "--model", "paper", good, str(bad)], capsys)
    assert "too large" in err and "pixels" in err and str(bad) in err


def test_listing_the_models_loads_no_torch(registry: Path) -> None:
    code = (
        "import sys\nfrom teeter import cli\ncli.main(['models'])\n"
        "print(sorted(m for m in sys.modules if m == 'torch' or m.startswith('torch.')))\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert done.stdout.strip().splitlines()[-1] == "[]" and "paper" in done.stdout
    assert issubclass(CheckpointError, TeeterError) and issubclass(CheckpointError, ValueError)


def test_the_package_ships_its_listed_checkpoints_small_and_loadable() -> None:
    tomllib = pytest.importorskip("tomllib")
    table = shipped(registry_folder(Path(teeter.__file__).parent / "learn" / "checkpoints"))
    assert "paper" in table and "photo" in table
    photos = table["photo"].accuracy["photos"]
    assert photos["n"] == 100 and photos["ci95"][0] < photos["accuracy"] < photos["ci95"][1]
    assert photos["constant"]["n"] == 100 and photos["constant"]["answer"] == "stands"
    labels = (
        Path(os.environ.get("TEETER_REAL_PHOTOS", ROOT.parent / "shared/real/lerer-photos")) / "labels.csv"
    )
    if labels.is_file():  # the shared photos, where this checkout has them
        assert photos["constant"]["accuracy"] == 1 - pd.read_csv(labels)["falls"].mean()
    assert set(table["paper"].groups) == set(GROUP_NAMES) and table["photo"].groups == ("2C", "3C", "4C")
    total = 0
    for name, entry in table.items():
        assert resolve_model(name, registry=entry.folder) == entry.path  # sha256 matches
        total += entry.path.stat().st_size
        model, meta = load_model(entry.path)
        assert meta["size"] == entry.size and meta["model_info"]["model"] == entry.model
        assert entry.commands and all(c.startswith(("teeter ", "nice teeter ")) for c in entry.commands)
        assert 0.5 < entry.accuracy["accuracy"] <= 1 and entry.accuracy["n"] > 0
        constant = entry.accuracy["constant"]
        assert constant["n"] == entry.accuracy["n"] and 0.5 <= constant["accuracy"] <= 1
        assert constant["accuracy"] == pytest.approx(
            sum(constant["groups"].values()) / len(constant["groups"])  # equal groups: pooled = mean
        )
        assert entry.groups and set(constant["groups"]) == set(entry.groups)
        assert entry.train_seconds is None or entry.train_seconds > 0
    assert total < 3_000_000
    data = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["package-data"]
    for f in Path(teeter.__file__).parent.joinpath("learn", "checkpoints").iterdir():
        if f.suffix in (".pt", ".json"):
            assert any(fnmatch(f.name, g) for g in data["teeter.learn.checkpoints"]), f
