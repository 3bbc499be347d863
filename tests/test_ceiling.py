"""The ceiling ladder: the geometry learner, the visibility bound and ``teeter experiment ceiling``."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from teeter.data.dataset import load_index
from teeter.judge.visibility import VisibilityError, check_sizes, deciding_point, margin_pixels
from teeter.physics.statics import analytic_judge
from teeter.scene.camera import Camera, matrices, to_pixels
from teeter.scene.tower import Block, Scene

SRC = Path(__file__).resolve().parents[1] / "src"


def teeter(*argv: str) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "PYTHONPATH": f"{SRC}{os.pathsep}{os.environ.get('PYTHONPATH', '')}"}
    return subprocess.run(
        [sys.executable, "-m", "teeter", *argv], capture_output=True, text=True, env=env, timeout=600
    )


def test_the_geometry_learner_lowers_its_loss_in_one_epoch_and_repeats_itself(data: Path) -> None:
    from teeter.learn.geometry_config import GeometryConfig
    from teeter.learn.geometry_net import predict_geometry, train_geometry

    index = load_index(data)
    train, test = index[index["split"] == "train"], index[index["split"] == "test"]
    config = GeometryConfig(epochs=1, batch_size=2, augment=False, seed=3)
    run = train_geometry(train, config)
    before, after = run.history[0]["fit_loss"], run.history[1]["fit_loss"]
    assert after < before, run.history
    assert run.best_epoch == 1 and run.n_fit + run.n_val == len(train) and run.n_val > 0
    again = train_geometry(train, config)
    p, q = predict_geometry(run.net, test), predict_geometry(again.net, test)
    assert np.array_equal(p, q) and ((p > 0) & (p < 1)).all()


def test_the_geometry_learner_gives_one_answer_for_any_order_of_the_blocks(data: Path) -> None:
    from teeter.learn.geometry_config import GeometryConfig
    from teeter.learn.geometry_net import predict_geometry, train_geometry

    index = load_index(data)
    run = train_geometry(index[index["split"] == "train"], GeometryConfig(epochs=1, seed=1))
    rows = index[index["split"] == "test"].head(4)

    def reversed_blocks(text: str) -> str:
        scene = json.loads(text)
        return json.dumps({**scene, "blocks": scene["blocks"][::-1]})

    shuffled = rows.assign(scene=rows["scene"].map(reversed_blocks))
    assert np.allclose(predict_geometry(run.net, rows), predict_geometry(run.net, shuffled), atol=1e-6)


def _overhang(d: float) -> Scene:
    """A block on a block, its centre ``d`` m in from the lower block's right edge."""
    base = Block((0.4, 0.4, 0.2), (0.0, 0.0, 0.1))
    top = Block((0.4, 0.4, 0.2), (0.2 - d, 0.0, 0.3))
    return Scene([base, top])


def test_the_margin_in_pixels_is_the_margin_drawn_at_the_deciding_point() -> None:
    scene, camera = _overhang(0.03), Camera()
    point, margin = deciding_point(scene)
    assert margin == pytest.approx(analytic_judge(scene).margin) == pytest.approx(0.03)
    assert point == pytest.approx([0.2 - 0.03, 0.0, 0.2])
    got = margin_pixels(scene, {"pitch": 35.0, "yaw": 0.0, "fov": 30.0, "framing": "auto"}, (64, 256))
    view, proj = matrices(scene, camera)
    ends = to_pixels(np.array([point, point + margin * camera.right]), 256, view, proj)
    drawn = float(np.linalg.norm(ends[1] - ends[0]))
    assert got["px_256"] == pytest.approx(drawn, rel=0.02)
    assert got["px_256"] == pytest.approx(4 * got["px_64"])
    assert got["margin_mm"] == pytest.approx(30.0)


def test_bad_picture_sizes_are_refused() -> None:
    assert check_sizes((64, 128, 64)) == (64, 128)
    for bad in ((8,), (64, 4096), (), (64.5,), (True,)):
        with pytest.raises(VisibilityError):
            check_sizes(bad)  # type: ignore[arg-type]


@pytest.mark.slow
def test_the_ladder_scores_every_rung_on_the_same_test_cells(data: Path, tmp_path: Path) -> None:
    out = tmp_path / "ladder"
    done = teeter("experiment", "ceiling", "--data", str(data), "--out", str(out), "--epochs", "2")
    assert done.returncode == 0, done.stderr
    result = json.loads((out / "ceiling.json").read_text())
    index = load_index(data)
    test = index[index["split"] == "test"]
    ladder = result["ladder"]
    visibility = [f"visibility_{s}" for s in (64, 128, 256)]
    assert list(ladder) == ["constant", "analytic", "geometry", *visibility]
    assert result["picture_models"] == "not given" and "not given" in (out / "ceiling.md").read_text()
    for g, part in test.groupby("group"):
        stable = part["stable"].to_numpy()
        share = stable.mean()
        for rung in ladder.values():
            assert rung["cells"][g]["n"] == len(part)
            assert rung["cells"][g]["stable_rate"] == pytest.approx(share)
        assert ladder["constant"]["cells"][g]["accuracy"] == pytest.approx(max(share, 1 - share))
        judged = part["margin"].fillna(-math.inf).to_numpy() > 0
        assert ladder["analytic"]["cells"][g]["accuracy"] == pytest.approx((judged == stable).mean())
    vis = pd.read_csv(out / "visibility.csv")
    assert sorted(vis["scene_id"]) == sorted(test["scene_id"])
    for s in (64, 128, 256):
        rung = ladder[f"visibility_{s}"]
        assert rung["under_one_pixel"] == pytest.approx((vis[f"px_{s}"] < 1).mean())
        for g, c in rung["cells"].items():
            assert c["accuracy"] >= ladder["constant"]["cells"][g]["accuracy"]
    assert ladder["visibility_64"]["under_one_pixel"] >= ladder["visibility_256"]["under_one_pixel"]
    preds = pd.read_csv(out / "predictions.csv")
    right = (preds["p_fall_geometry"] >= 0.5) != preds["stable"]
    assert ladder["geometry"]["pooled"]["accuracy"] == pytest.approx(right.mean())
    assert ladder["geometry"]["training"]["best_epoch"] in (1, 2)
    assert "The ceiling ladder" in (out / "ceiling.html").read_text()


@pytest.mark.parametrize(
    ("argv", "says"),
    [
        (["--picture-model", "no-such-model"], "no shipped model of that name"),
        pytest.param(
            ["--picture-model", "paper"],
            "takes 64 px pictures and this dataset's are 32 px",
            marks=pytest.mark.slow,
        ),
        (["--sizes", "64,big"], "--sizes must be comma-separated whole numbers"),
        (["--sizes", "8"], "picture sizes must be whole numbers of pixels, 16 to 2048"),
        (["--epochs", "0"], "--epochs must be at least 1"),
    ],
)
def test_bad_model_or_size_arguments_are_one_line_and_write_nothing(
    data: Path, tmp_path: Path, argv: list[str], says: str
) -> None:
    out = tmp_path / "ladder"
    done = teeter("experiment", "ceiling", "--data", str(data), "--out", str(out), *argv)
    assert done.returncode == 2
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and says in lines[0] and lines[0].startswith("teeter experiment"), done.stderr
    assert not out.exists() or not any(out.iterdir())


@pytest.mark.slow
def test_a_picture_model_is_scored_on_the_same_cells_and_warned_about_test_towers_it_trained_on(
    tmp_path: Path,
) -> None:
    import shutil

    from teeter.data.dataset import GenerateConfig, generate
    from teeter.learn.checkpoints import shipped
    from teeter.scene.tower import scene_digest

    data = tmp_path / "data64"
    config = GenerateConfig(groups=("4B-2D-Uni",), per_group=8, size=64, nudges=0, sampler="calibrated")
    generate(data, config, workers=1, progress=False)
    test = load_index(data).query("split == 'test'")
    run = tmp_path / "run"
    run.mkdir()
    shutil.copy(shipped()["paper"].path, run / "best.pt")
    seen = test["scene_id"].iloc[0]
    (run / "splits.json").write_text(json.dumps({"digests": [scene_digest(test["scene"].iloc[0])]}))
    out = tmp_path / "ladder"
    done = teeter(
        "experiment",
        "ceiling",
        "--data",
        str(data),
        "--out",
        str(out),
        "--epochs",
        "1",
        "--picture-model",
        str(run),
    )
    assert done.returncode == 0, done.stderr
    assert (
        f"1 of the {len(test)} ladder test scenes are scenes the model" in done.stderr and seen in done.stderr
    )
    rung = json.loads((out / "ceiling.json").read_text())["ladder"][f"picture:{run}"]
    assert seen in rung["trained_on_test_scenes"]
    preds = pd.read_csv(out / "predictions.csv")
    right = (preds[f"p_fall_picture:{run}"] >= 0.5) != preds["stable"]
    assert rung["cells"]["4B-2D-Uni"]["n"] == len(test)
    assert rung["pooled"]["accuracy"] == pytest.approx(right.mean())
