"""`teeter reproduce --preset photo` at a tiny size: cube data, a towernet from scratch, scored on a
folder of cube renders standing in for photos (labels: their Bullet labels); shipping the run with its
photo score. The shared photos (../shared/real/lerer-photos) are not needed here."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import pandas as pd
import pytest

from teeter import cli
from teeter.data.dataset import GenerateConfig, generate, load_index
from teeter.experiments import PhotoPreset, reproduce_photo
from teeter.learn.checkpoints import ship, shipped
from teeter.learn.training import SizeWarning, predict_images

TINY = PhotoPreset(per_group=4, render_size=32, size=32, epochs=1, notes="tiny")


@pytest.fixture(scope="module")
def photos(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Six cube renders of another seed as a photo folder, labelled by what Bullet said."""
    data = tmp_path_factory.mktemp("photo-src") / "d"
    generate(
        data,
        GenerateConfig(groups=("2C", "4C"), per_group=3, size=48, seed=5, nudges=0),
        workers=1,
        progress=False,
    )
    df = load_index(data)
    folder = tmp_path_factory.mktemp("photos")
    (folder / "images").mkdir()
    for row in df.itertuples():
        shutil.copy(data / row.image, folder / "images" / f"{row.scene_id}.png")
    names = [f"{s}.png" for s in df["scene_id"]]
    pd.DataFrame({"image": names, "falls": (~df["stable"]).astype(int)}).to_csv(
        folder / "labels.csv", index=False
    )
    return folder


@pytest.fixture(scope="module")
def reproduced(photos: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[dict, Path]:
    out = tmp_path_factory.mktemp("repro") / "o"
    return reproduce_photo(out, photos, preset=TINY, device="cpu", workers=1, progress=False), out


def test_the_photo_preset_generates_trains_and_scores_once(reproduced, photos) -> None:
    res, out = reproduced
    assert (out / "data-cubes-32px" / "index.parquet").exists() and (out / "photo" / "best.pt").exists()
    saved = json.loads((out / "results.json").read_text())
    assert (
        saved["n"] == 6
        and saved["parameters"]["preset"]["per_group"] == 4
        and saved["rendered_test"]["n"] == 6
    )
    assert saved["parameters"]["photos"] == str(Path(photos).resolve())
    assert saved["runs"][-1]["command"].startswith("teeter reproduce --preset photo")
    assert (out / "report.md").exists() and "Lerer, Gross and Fergus" in (out / "report.md").read_text()
    files = sorted(str(x) for x in (photos / "images").iterdir())
    with pytest.warns(SizeWarning, match="6 of 6 pictures are not 32x32"):  # 48 px "photos", resized
        p = [r["p_fall"] for r in predict_images(out / "photo", files)]
    by_name = {r["image"]: r["p_fall"] for r in res["photos"]}
    assert [by_name[n] for n in sorted(by_name)] == pytest.approx(p, abs=1e-6)
    labels = pd.read_csv(photos / "labels.csv").set_index("image")["falls"]
    right = sum((by_name[n] >= 0.5) == bool(labels[n]) for n in by_name)
    assert res["accuracy"] == right / 6
    card = json.loads((out / "data-cubes-32px" / "dataset.json").read_text())
    assert card["parameters"]["sampler"] == "cubes" and card["parameters"]["randomize"]["crop"] == 1.0


def test_the_commands_a_preset_records_make_its_data_and_run() -> None:
    gen, train = PhotoPreset().commands()
    assert gen == (
        "teeter generate --out DATA --groups cubes --per-group 700 --size 96 --nudges 0 "
        "--seed 0 --allow-reserved-seed --split legacy"
    )
    assert train == "teeter train --data DATA --out RUN --epochs 20 --size 64 --mirror flip"
    assert replace(PhotoPreset(), lr=0.001).commands()[1].endswith("--lr 0.001")


def test_a_shipped_photo_model_lists_its_photo_score_and_predicts_as_its_run(
    reproduced, photos, tmp_path, capsys
) -> None:
    res, out = reproduced
    score = {k: res[k] for k in ("accuracy", "n", "ci95")} | {"measured": "test"}
    entry = ship(
        out / "photo",
        "photo",
        trained_on="tiny cubes",
        commands=TINY.commands(),
        registry=tmp_path,
        photos=score,
    )
    assert (
        shipped(tmp_path)["photo"].accuracy["photos"]["accuracy"]
        == res["accuracy"]
        == entry.accuracy["photos"]["accuracy"]
    )
    import os

    os.environ["TEETER_CHECKPOINTS"] = str(tmp_path)
    files = sorted(str(x) for x in (photos / "images").iterdir())
    try:
        assert cli.main(["models"]) == 0
        with pytest.warns(SizeWarning):
            by_name = predict_images("photo", files)
    finally:
        del os.environ["TEETER_CHECKPOINTS"]
    with pytest.warns(SizeWarning):
        assert [r["p_fall"] for r in by_name] == [r["p_fall"] for r in predict_images(out / "photo", files)]
    printed = capsys.readouterr().out
    assert f"photos {100 * res['accuracy']:.1f}%" in printed and "n=6" in printed


def run_cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "teeter.cli", *args], capture_output=True, text=True)


@pytest.mark.parametrize(
    "args, message",
    [
        (["--preset", "photo", "--photos", "/nonexistent/photos"], "/nonexistent/photos"),
        (
            ["--preset", "photo", "--photos", "PHOTOS", "--sampler", "paper"],
            "--preset photo trains from scratch",
        ),
        (["--preset", "photo", "--photos", "PHOTOS", "--pretrained"], "--preset photo trains from scratch"),
        (["--preset", "quick", "--photos", "PHOTOS"], "--photos is for --preset photo"),
    ],
)
@pytest.mark.slow
def test_bad_photo_preset_arguments_exit_2_with_one_line(photos, tmp_path, args, message) -> None:
    args = [str(photos) if a == "PHOTOS" else a for a in args]
    result = run_cli("reproduce", "--out", str(tmp_path / "x"), *args)
    assert result.returncode == 2, result.stderr
    assert message in result.stderr and len(result.stderr.strip().splitlines()) == 1, result.stderr
    assert not (tmp_path / "x").exists()
