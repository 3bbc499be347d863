"""A reading of a tower matched to the truth and judged (statics, Bullet, MuJoCo), and drawn over
its picture by ``teeter show --estimate``: real datasets, real engines, real subprocess runs."""

from __future__ import annotations

import io
import json
import math
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from conftest import one_line_error, run_cli
from teeter.data.datafolder import read_file
from teeter.data.dataset import GenerateConfig, generate, get_sim, load_card, load_index
from teeter.judge.baselines import jitter, sample_rng
from teeter.judge.reading_figure import box_pixels
from teeter.judge.readings import (
    JUDGES,
    ReadingError,
    judge_reading,
    match_blocks,
    reading_errors,
)
from teeter.judge.visibility import scene_camera
from teeter.physics.statics import analytic_judge
from teeter.scene.readout import decode, encode, scene_view, settle
from teeter.scene.tower import Block, Scene

LONG = (0.6, 0.2, 0.2)
"""A Uni block lying along x."""


def column(shift: float = 0.0) -> Scene:
    """Three long blocks stacked in the plane y = 0, the top one moved ``shift`` (m) along x."""
    return Scene([Block(LONG, (0.0, 0.0, 0.1)), Block(LONG, (0.0, 0.0, 0.3)), Block(LONG, (shift, 0.0, 0.5))])


# --- matching ---------------------------------------------------------------------------------


def test_matching_pairs_blocks_read_out_of_order_and_measures_the_one_moved():
    truth = column()
    move = np.array([0.03, -0.04, 0.0])
    grown = 0.02
    b0, b1, b2 = truth.blocks
    read = Scene(
        [
            b2,
            Block(b0.size, tuple(np.add(b0.position, move))),  # type: ignore[arg-type]
            Block((LONG[0] + grown, *LONG[1:]), b1.position),
        ]
    )
    m = match_blocks(truth, read)
    assert m.pairs == ((0, 1), (1, 2), (2, 0))
    assert m.centre_error == pytest.approx([np.linalg.norm(move), 0.0, 0.0])
    assert m.size_error == pytest.approx([0.0, grown, 0.0])
    assert m.near == pytest.approx(min(LONG) / 2)
    assert (m.true_count, m.read_count, m.found) == (3, 3, 3) and m.recall == m.precision == 1.0
    far = match_blocks(truth, read, near=np.linalg.norm(move) / 2)
    assert far.found == 2 and far.recall == pytest.approx(2 / 3) and far.precision == pytest.approx(2 / 3)


def test_a_block_read_turned_a_quarter_about_the_vertical_is_the_same_box_turned():
    truth = column()
    b = truth.blocks[1]
    quarter = (0.0, 0.0, math.sin(math.pi / 4), math.cos(math.pi / 4))
    turned = Block((LONG[1], LONG[0], LONG[2]), b.position, quarter)
    read = Scene([truth.blocks[0], turned, truth.blocks[2]])
    assert match_blocks(truth, read).size_error == pytest.approx([0.0, 0.0, 0.0], abs=1e-12)
    sideways = Block(LONG, b.position, quarter)  # the long side now along y
    off = match_blocks(truth, Scene([truth.blocks[0], sideways, truth.blocks[2]]))
    assert off.size_error[1] == pytest.approx(LONG[0] - LONG[1])


def test_a_block_missed_and_one_invented_cost_recall_and_precision():
    truth = column()
    extra = Block(LONG, (3.0, 0.0, 0.1))
    read = Scene([truth.blocks[2], truth.blocks[0], extra])
    m = match_blocks(truth, read)
    assert (m.true_count, m.read_count, m.found) == (3, 3, 2)
    assert m.recall == pytest.approx(2 / 3) and m.precision == pytest.approx(2 / 3)
    missed = match_blocks(truth, Scene(truth.blocks[:2]))
    assert missed.recall == pytest.approx(2 / 3) and missed.precision == 1.0
    assert len(missed.pairs) == 2 and missed.centre_error == pytest.approx([0.0, 0.0])
    nothing = match_blocks(truth, Scene([]))
    assert nothing.found == 0 and nothing.recall == 0.0 and math.isnan(nothing.precision)


def test_reading_errors_pool_towers_and_split_them_by_group():
    truth = column()
    moves = [0.004, 0.010, 0.030]
    readings = [
        Scene([*truth.blocks[:2], Block(LONG, (dx, 0.0, 0.5))]) for dx in moves
    ]  # the top block read dx off
    matches = [match_blocks(truth, r) for r in readings]
    matches.append(match_blocks(truth, Scene(truth.blocks[:2])))  # one tower read a block short
    groups = ["a", "a", "b", "b"]
    out = reading_errors(matches, groups)
    errors_mm = np.array([0.0, 0.0, moves[0], 0.0, 0.0, moves[1], 0.0, 0.0, moves[2], 0.0, 0.0]) * 1000
    pooled = out["pooled"]
    assert pooled["towers"] == 4 and pooled["true_blocks"] == 12 and pooled["read_blocks"] == 11
    assert pooled["centre_error_median_mm"] == pytest.approx(np.median(errors_mm))
    assert pooled["centre_error_p90_mm"] == pytest.approx(np.quantile(errors_mm, 0.9))
    assert pooled["size_error_p90_mm"] == pytest.approx(0.0)
    assert pooled["count_accuracy"] == pytest.approx(3 / 4)
    assert pooled["recall"] == pytest.approx((1 + 1 + 1 + 2 / 3) / 4)
    assert list(out["groups"]) == ["a", "b"]
    b = out["groups"]["b"]
    assert b["towers"] == 2 and b["count_accuracy"] == pytest.approx(1 / 2)
    assert b["centre_error_median_mm"] == pytest.approx(np.median([0.0, 0.0, moves[2] * 1000, 0.0, 0.0]))
    assert out["groups"]["a"]["centre_error_p90_mm"] == pytest.approx(
        np.quantile([0.0, 0.0, moves[0] * 1000, 0.0, 0.0, moves[1] * 1000], 0.9)
    )
    json.dumps(out, allow_nan=False)
    assert reading_errors(matches)["groups"] == {}


# --- judging a reading --------------------------------------------------------------------------


@pytest.fixture(scope="module")
def paper_data(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("readings") / "data"
    groups = ("4B-2D-Uni", "6B-2D-NonUni", "10B-3D-Uni", "14B-3D-NonUni")
    generate(
        out, GenerateConfig(groups=groups, per_group=2, size=32, sampler="paper"), workers=1, progress=False
    )
    return out


def perfect_reading(data: Path, scene_id: str) -> tuple[Scene, Scene]:
    """A dataset scene and its reading read perfectly: encoded through the camera that drew its
    picture, decoded and set down, as a reader's output is."""
    truth = get_sim(data, scene_id)["scene"]
    view = scene_view(truth, scene_camera(truth, load_card(data)["parameters"]["camera"]))
    return truth, settle(decode(encode(truth.blocks, view), view))


def test_the_judge_on_a_perfectly_read_tower_equals_the_judge_on_the_truth(paper_data):
    index = load_index(paper_data)
    assert index["stable"].any() and not index["stable"].all(), "the sample should hold both labels"
    for _, row in index.iterrows():
        truth, read = perfect_reading(paper_data, row["scene_id"])
        m = match_blocks(truth, read)
        assert m.recall == 1.0 and max(m.centre_error) < 1e-9 and max(m.size_error) < 1e-9
        statics = judge_reading(read)
        assert statics.p_fall == float(not analytic_judge(truth).stable), row["scene_id"]
        assert (statics.samples, statics.judge) == (1, "statics")
        assert judge_reading(read, judge="bullet").p_fall == float(not row["stable"]), row["scene_id"]


def overhang(share: float) -> Scene:
    """Two long blocks, the top one moved ``share`` of its length off the bottom's centre."""
    return Scene([Block(LONG, (0.0, 0.0, 0.1)), Block(LONG, (share * LONG[0], 0.0, 0.3))])


@pytest.mark.parametrize("judge", JUDGES)
def test_every_judge_tells_a_tower_that_stands_from_one_that_falls(judge):
    assert JUDGES == ("statics", "bullet", "mujoco")
    assert judge_reading(overhang(0.2), judge=judge).p_fall == 0.0
    assert judge_reading(overhang(0.8), judge=judge).p_fall == 1.0


def test_a_reading_read_a_little_high_or_low_is_set_down_before_it_is_judged():
    lifted = Scene([Block(LONG, (0.0, 0.0, 0.104)), Block(LONG, (0.2 * LONG[0], 0.0, 0.297))])
    for judge in ("statics", "bullet"):
        assert judge_reading(lifted, judge=judge).p_fall == 0.0


def sample_falls(read: Scene, sigma: float, seed: int, k: int) -> list[bool]:
    """Each perceptual sample's statics verdict, drawn by hand from the observer's streams."""
    seen = settle(read.blocks)
    out = []
    for i in range(k):
        noisy = Scene(jitter(seen, sigma, sample_rng(seed, "edge", i)))
        out.append(not analytic_judge(settle(noisy.blocks)).stable)
    return out


def test_seeded_samples_are_reproducible_and_k_samples_are_a_prefix_of_k_plus_one():
    edge = overhang(0.47)  # the top block's centre 3% of its length inside the edge
    sigma, k = 0.02, 12
    first = judge_reading(edge, sigma=sigma, samples=k, seed=3, key="edge")
    again = judge_reading(edge, sigma=sigma, samples=k, seed=3, key="edge")
    assert first == again and first.samples == k
    assert 0.0 < first.p_fall < 1.0, "the edge tower should fall in some samples and not others"
    falls = sample_falls(edge, sigma, 3, k)
    for n in range(1, k + 1):
        verdict = judge_reading(edge, sigma=sigma, samples=n, seed=3, key="edge")
        assert verdict.p_fall == pytest.approx(sum(falls[:n]) / n)
    assert sample_falls(edge, sigma, 4, k) != falls
    assert judge_reading(edge, sigma=0.0, samples=k).samples == 1


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"judge": "ode"}, "valid judges: statics, bullet, mujoco"),
        ({"sigma": -0.01}, "sigma must be a number >= 0"),
        ({"sigma": math.nan}, "sigma must be a number >= 0"),
        ({"sigma": "0.01"}, "sigma must be a number >= 0"),
        ({"samples": 0}, "samples must be a whole number >= 1"),
        ({"samples": 2.5}, "samples must be a whole number >= 1"),
        ({"samples": True}, "samples must be a whole number >= 1"),
    ],
)
def test_bad_judging_parameters_are_one_line_naming_what_is_valid(kwargs, message):
    with pytest.raises(ReadingError) as e:
        judge_reading(overhang(0.2), **kwargs)
    assert message in str(e.value) and "\n" not in str(e.value)


def test_bad_matching_input_is_one_line():
    with pytest.raises(ReadingError, match="near must be a distance above 0"):
        match_blocks(column(), column(), near=0.0)
    with pytest.raises(ReadingError, match="the true tower has no blocks"):
        match_blocks(Scene([]), column())
    with pytest.raises(ReadingError, match="3 groups given for 1 towers"):
        reading_errors([match_blocks(column(), column())], ["a", "b", "c"])
    with pytest.raises(ReadingError, match="no readings"):
        reading_errors([])
    with pytest.raises(ReadingError, match="no blocks cannot be judged"):
        judge_reading(Scene([]))


# --- teeter show --estimate --------------------------------------------------------------------


def mask_box(data: Path, scene_id: str) -> np.ndarray:
    """The block pixels' bounding box in the dataset's block-id mask: left, top, right, bottom
    edges (px)."""
    row = load_index(data).set_index("scene_id").loc[scene_id]
    rows, cols = np.nonzero(np.asarray(Image.open(io.BytesIO(read_file(data, row["mask"])))) > 0)
    return np.array([cols.min(), rows.min(), cols.max() + 1, rows.max() + 1])


def wireframe_box(data: Path, scene_id: str, size: int) -> np.ndarray:
    truth = get_sim(data, scene_id)["scene"]
    camera = scene_camera(truth, load_card(data)["parameters"]["camera"])
    px = np.clip(box_pixels(truth, truth, camera, size).reshape(-1, 2), 0, size)
    return np.array([px[:, 0].min(), px[:, 1].min(), px[:, 0].max(), px[:, 1].max()])


def test_show_estimate_draws_the_true_boxes_on_the_block_pixels(paper_data, tmp_path):
    index = load_index(paper_data)
    for scene_id in index["scene_id"]:
        assert np.abs(wireframe_box(paper_data, scene_id, 32) - mask_box(paper_data, scene_id)).max() <= 1.5
    scene_id = index["scene_id"].iloc[-1]
    estimate = tmp_path / "estimate.json"
    estimate.write_text(run_cli("scene", str(paper_data), scene_id).stdout)
    out = tmp_path / "reading.png"
    shown = run_cli("show", str(paper_data), scene_id, "--estimate", str(estimate), "--out", str(out))
    assert shown.returncode == 0, shown.stderr
    assert shown.stdout.strip() == str(out)
    with Image.open(out) as png:
        png.load()
        width, height = png.size
    assert png.format == "PNG" and width > 1.5 * height


def test_show_estimate_follows_a_randomized_look_roll_and_crop_included(tmp_path):
    data = tmp_path / "cubes"
    generate(data, GenerateConfig(groups=("2C", "4C"), per_group=2, size=64), workers=1, progress=False)
    index = load_index(data)
    looks = [get_sim(data, s)["scene"].meta["look"] for s in index["scene_id"]]
    assert any(abs(look["roll"]) > 1 for look in looks) and any(look["crop"] < 0.9 for look in looks)
    for scene_id in index["scene_id"]:
        assert np.abs(wireframe_box(data, scene_id, 64) - mask_box(data, scene_id)).max() <= 2.0, scene_id


def test_a_missing_or_malformed_estimate_is_one_line_and_writes_nothing(paper_data, tmp_path):
    scene_id = load_index(paper_data)["scene_id"].iloc[0]
    out = tmp_path / "reading.png"
    (tmp_path / "bad.json").write_text('{"blocks": [{"size": [0.2, 0.2], "position": [0, 0, 0.1]}]}')
    (tmp_path / "broken.json").write_text('{"blocks": [')
    for estimate, message in (
        (tmp_path / "none.json", "cannot read scene file"),
        (tmp_path / "bad.json", "block 0"),
        (tmp_path / "broken.json", "is not valid JSON"),
    ):
        shown = run_cli("show", str(paper_data), scene_id, "--estimate", str(estimate), "--out", str(out))
        one_line_error(shown, "teeter show: error:", message)
        assert not out.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.json", "broken.json"]
