"""Choices made on photos scored out of fold (teeter.experiments.photo_folds, `teeter experiment real
--folds`), a fine-tune on photos that never sees its test fold, and an ensemble folder as a model.

A tiny folder of teeter's own renders with made-up labels stands in for the photos, scored by the
two shipped models, so no photos are needed."""

from __future__ import annotations

import json
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from teeter.data.dataset import GenerateConfig, generate, load_index
from teeter.experiments.photo_folds import (
    best_threshold,
    cross_validate,
    finetune_out_of_fold,
    photo_folds,
)
from teeter.experiments.real import evaluate_photos
from teeter.learn.checkpoints import TrainedSceneWarning
from teeter.learn.inference import save_ensemble, write_ensemble
from teeter.learn.training import predict_images
from teeter.rendering.pictures import decode

FALLS = [1, 0, 1, 1, 0, 0, 1, 0, 1, 0, 0, 1]
"""Made-up labels of the 12 pictures, 6 of each."""


@pytest.fixture(scope="module")
def photos(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """12 of teeter's 64 px renders as a photo folder (images/, labels.csv), made-up labels."""
    data = tmp_path_factory.mktemp("folds-data")
    config = GenerateConfig(groups=("4B-2D-Uni", "14B-3D-Uni"), per_group=6, size=64, nudges=0)
    generate(data, config, workers=1, progress=False)
    folder = tmp_path_factory.mktemp("folds-photos")
    (folder / "images").mkdir()
    names = []
    for i, rel in enumerate(load_index(data)["image"]):
        names.append(f"r{i:02d}.png")
        (folder / "images" / names[-1]).write_bytes((data / rel).read_bytes())
    pd.DataFrame({"image": names, "falls": FALLS}).to_csv(folder / "labels.csv", index=False)
    return folder


def test_folds_are_disjoint_cover_every_photo_once_stratified_and_ignore_the_order() -> None:
    labels = pd.DataFrame(
        {"image": [f"p{i}.png" for i in range(23)], "falls": [i % 3 == 0 for i in range(23)]}
    )
    labels["falls"] = labels["falls"].astype(int)
    fold = photo_folds(labels, 5, seed=3)
    assert sorted(np.unique(fold)) == [0, 1, 2, 3, 4]
    members = [set(labels["image"][fold == f]) for f in range(5)]
    assert sum(len(m) for m in members) == 23 and set().union(*members) == set(labels["image"])
    assert all(a.isdisjoint(b) for i, a in enumerate(members) for b in members[i + 1 :])
    sizes = np.bincount(fold)
    assert sizes.max() - sizes.min() <= 1
    for label in (0, 1):
        per = np.bincount(fold[labels["falls"] == label], minlength=5)
        assert per.max() - per.min() <= 1
    shuffled = labels.sample(frac=1, random_state=7).reset_index(drop=True)
    again = dict(zip(shuffled["image"], photo_folds(shuffled, 5, seed=3)))
    assert again == dict(zip(labels["image"], fold))
    assert not np.array_equal(photo_folds(labels, 5, seed=4), fold)


def test_the_threshold_is_the_best_on_the_photos_it_is_chosen_on() -> None:
    p = np.array([0.1, 0.2, 0.35, 0.4, 0.6, 0.7])
    y = np.array([0, 0, 1, 1, 0, 1])
    t = best_threshold(p, y)
    grid = np.linspace(-0.01, 1.01, 10201)
    best = max(((p >= g) == (y == 1)).sum() for g in grid)
    assert ((p >= t) == (y == 1)).sum() == best == 5
    assert best_threshold([0.2, 0.8], [0, 1]) == 0.5  # every cut between them ties: the nearest 0.5


def _by_hand_threshold(p: np.ndarray, y: np.ndarray, fold: np.ndarray, rec: dict) -> list[float]:
    """Each fold's accuracy, checking the recorded threshold is a best one on the other folds."""
    grid = np.concatenate([np.linspace(-0.01, 1.01, 20401), p])
    accuracies = []
    for f in rec["folds"]:
        fit, test = fold != f["fold"], fold == f["fold"]
        best = max(((p[fit] >= g) == (y[fit] == 1)).mean() for g in grid)
        assert ((p[fit] >= f["threshold"]) == (y[fit] == 1)).mean() == pytest.approx(best)
        right = (p[test] >= f["threshold"]) == (y[test] == 1)
        assert f["correct"] == right.sum() and f["n"] == test.sum()
        accuracies.append(right.mean())
    return accuracies


@pytest.mark.slow
def test_out_of_fold_scores_are_the_means_over_folds_worked_by_hand(photos: Path, tmp_path: Path) -> None:
    res = cross_validate(["paper", "photo"], photos, tmp_path / "out", folds=4, seed=1, gallery=0)
    table = pd.read_csv(tmp_path / "out" / "folds.csv")
    y = table["falls"].to_numpy()
    fold = table["fold"].to_numpy()
    assert res["folds"]["sizes"] == [3, 3, 3, 3] and list(res["models"]) == ["1-paper", "2-photo"]
    p = {m: table[f"p_fall {m}"].to_numpy() for m in res["models"]}
    for name, m in res["models"].items():
        own = json.loads((tmp_path / "out" / m["report"]).with_name("results.json").read_text())
        assert [r["p_fall"] for r in own["photos"]] == pytest.approx(p[name])
        assert m["plain"]["accuracy"] == own["accuracy"]
        per = _by_hand_threshold(p[name], y, fold, m["threshold"])
        assert m["threshold"]["accuracy"] == pytest.approx(np.mean(per))  # equal folds: pooled = mean
        assert m["threshold"]["mean_over_folds"] == pytest.approx(np.mean(per))
    right = {m: (q >= 0.5) == (y == 1) for m, q in p.items()}
    per = []
    for f in res["pick"]["folds"]:
        fit, test = fold != f["fold"], fold == f["fold"]
        counts = {m: r[fit].sum() for m, r in right.items()}
        picked = "1-paper" if counts["1-paper"] >= counts["2-photo"] else "2-photo"
        assert f["picked"] == picked
        per.append(right[picked][test].mean())
    assert res["pick"]["accuracy"] == pytest.approx(np.mean(per))
    assert json.loads((tmp_path / "out" / "results.json").read_text()) == res
    assert "out of fold" in (tmp_path / "out" / "report.md").read_text()


@pytest.mark.slow
@pytest.mark.parametrize("model", ["paper", "photo"])  # one network; an ensemble, member by member
def test_a_fine_tune_never_sees_its_test_fold(photos: Path, tmp_path: Path, model: str) -> None:
    res = finetune_out_of_fold(model, photos, tmp_path / "ft", folds=3, epochs=1)
    names = set(pd.read_csv(photos / "labels.csv")["image"])
    tested = [set(f["test"]) for f in res["folds"]]
    assert set().union(*tested) == names and sum(map(len, tested)) == len(names)
    for f in res["folds"]:
        assert set(f["fit"]).isdisjoint(f["test"]) and set(f["fit"]) | set(f["test"]) == names
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            evaluate_photos(tmp_path / "ft" / f"fold-{f['fold']}", photos, tmp_path / f"score-{f['fold']}")
        said = [str(w.message) for w in caught if issubclass(w.category, TrainedSceneWarning)]
        assert len(said) == 1 and said[0].startswith(f"{len(f['fit'])} of the {len(names)} photos")
    assert res["correct"] == sum(f["correct"] for f in res["folds"]) and res["n"] == len(names)
    before = np.array([r["p_fall_before"] for r in res["photos"]])
    assert not np.allclose(before, [r["p_fall"] for r in res["photos"]])  # the fine-tune changed it


def _teeter(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "teeter", *args], capture_output=True, text=True, timeout=300
    )


@pytest.mark.parametrize("k", ["0", "1", "13"])
def test_bad_folds_are_one_line_exit_2_and_nothing_written(photos: Path, tmp_path: Path, k: str) -> None:
    out = tmp_path / "out"
    done = _teeter(
        "experiment", "real", "--model", "paper", "--photos", str(photos), "--out", str(out), "--folds", k
    )
    assert done.returncode == 2 and done.stdout == ""
    assert done.stderr.count("\n") == 1 and "folds must be a whole number from 2 to" in done.stderr
    assert done.stderr.startswith("teeter experiment: error: folds must be")
    assert not out.exists()


@pytest.mark.slow
def test_several_models_as_a_comma_list_are_picked_out_of_fold_over_the_default_folds(
    photos: Path, tmp_path: Path
) -> None:
    from teeter.experiments.photo_folds import FOLDS

    out = tmp_path / "out"
    done = _teeter("experiment", "real", "--model", "paper,photo", "--photos", str(photos), "--out", str(out))
    assert done.returncode == 0, done.stderr
    res = json.loads((out / "results.json").read_text())
    assert res["folds"]["k"] == FOLDS and len(res["pick"]["folds"]) == FOLDS
    assert sorted(p.name for p in (out / "models").iterdir()) == ["1-paper", "2-photo"]
    picked = f"model picked out of fold: {100 * res['pick']['accuracy']:.1f}%"
    assert picked in done.stdout and str(out / "report.md") in done.stdout
    nowhere = tmp_path / "x"
    empty = _teeter("experiment", "real", "--model", ",", "--photos", str(photos), "--out", str(nowhere))
    assert empty.returncode == 2 and empty.stderr.count("\n") == 1 and not nowhere.exists()


def test_an_ensemble_folder_answers_with_its_members_mean(photos: Path, tmp_path: Path) -> None:
    pictures = sorted(str(p) for p in (photos / "images").iterdir())[:4]
    ens = tmp_path / "ens"
    from teeter.learn.checkpoints import resolve_model

    write_ensemble(ens, [resolve_model("paper"), resolve_model("photo")])
    alone = [np.array([r["p_fall"] for r in predict_images(m, pictures)]) for m in ("paper", "photo")]
    done = _teeter("predict", "--model", str(ens), *pictures)
    assert done.returncode == 0, done.stderr
    got = np.array([json.loads(line)["p_fall"] for line in done.stdout.splitlines()])
    assert got == pytest.approx((alone[0] + alone[1]) / 2, abs=2e-6)
    one_file = save_ensemble([resolve_model("paper"), resolve_model("photo")], tmp_path / "ens.pt")
    again = _teeter("predict", "--model", str(one_file), *pictures)
    assert again.returncode == 0, again.stderr
    assert [json.loads(line)["p_fall"] for line in again.stdout.splitlines()] == pytest.approx(got, abs=1e-6)
    (ens / "ensemble.json").write_text('{"members": ["only-one.pt"]}')
    bad = _teeter("predict", "--model", str(ens), *pictures)
    assert bad.returncode == 2 and bad.stdout == "" and bad.stderr.count("\n") == 1
    assert "is not an ensemble listing" in bad.stderr


def test_the_shipped_photo_model_answers_with_the_mean_of_its_five_members(photos: Path) -> None:
    import torch

    from teeter.learn.inference import load_model

    model = load_model("photo")
    assert model.info["model_info"]["model"] == "ensemble" and len(model.net.members) == 5
    pictures = sorted(str(p) for p in (photos / "images").iterdir())[:3]
    x = torch.stack([torch.from_numpy(decode(p, model.size)[0].copy()) for p in pictures])
    with torch.no_grad():
        each = torch.stack([torch.sigmoid(m(x)) for m in model.net.members]).numpy()
    assert model.predict(pictures) == pytest.approx(each.mean(axis=0), abs=1e-6)
    assert each.std(axis=0).max() > 1e-3  # the members differ, so the mean is not any one of them
