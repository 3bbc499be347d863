"""Videos of stored trajectories: drawn by the dataset's renderer and camera, so frame 0 is the
dataset's picture byte for byte; H.264 MP4s that PyAV decodes, with their contact strips."""

import json
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from teeter.data.dataset import GenerateConfig, generate, load_card, load_index
from teeter.data.trajectories import by_scene, load_trajectories, trajectories_for
from teeter.data.video import scene_frames
from teeter.scene.camera import Camera
from teeter.scene.tower import scene_from_dict

av = pytest.importorskip("av")
pytestmark = pytest.mark.slow  # a generated dataset or study shared by the module: 3-5 s to make

CONFIG = GenerateConfig(
    groups=("4B-2D-Uni", "10B-3D-Uni"),
    per_group=2,
    size=32,
    nudges=0,
    sampler="calibrated",
    trajectory_rate=30.0,
)


def teeter(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "teeter", *args], capture_output=True, text=True)


@pytest.fixture(scope="module")
def data(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("video") / "data"
    generate(out, CONFIG, workers=1, progress=False)
    return out


@pytest.fixture(scope="module")
def videos(data: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("videos") / "out"
    done = teeter("video", str(data), "--out", str(out), "--quiet")
    assert done.returncode == 0, done.stderr
    assert done.stdout.split() == [str(out / f"{s}.mp4") for s in load_index(data)["scene_id"]]
    return out


def decoded(path: Path) -> tuple[list[np.ndarray], object]:
    with av.open(str(path)) as container:
        stream = container.streams.video[0]
        frames = [f.to_ndarray(format="rgb24") for f in container.decode(stream)]
        return frames, stream.average_rate


def test_each_video_has_one_frame_per_sample_at_the_dataset_size_and_decodes_with_pyav(data, videos):
    trajs = by_scene(load_trajectories(data))
    for sid, traj in trajs.items():
        frames, rate = decoded(videos / f"{sid}.mp4")
        assert len(frames) == len(traj) == 61
        assert all(f.shape == (CONFIG.size, CONFIG.size, 3) for f in frames)
        assert rate == 30
        with Image.open(videos / f"{sid}-strip.png") as strip:
            assert strip.size == (3 * CONFIG.size, CONFIG.size)


def _scene(data: Path, sid: str):
    row = load_index(data).set_index("scene_id").loc[sid]
    return scene_from_dict(json.loads(row["scene"]), check=False), row


def test_frame_0_is_the_datasets_picture_byte_for_byte(data, videos):
    trajs = by_scene(load_trajectories(data))
    camera = Camera(**load_card(data)["parameters"]["camera"])
    for sid, traj in trajs.items():
        scene, row = _scene(data, sid)
        first = next(scene_frames(scene, traj, CONFIG.size, camera))
        picture = (data / row["image"]).read_bytes()
        assert first.png() == picture
        with Image.open(videos / f"{sid}-strip.png") as strip:
            assert np.array_equal(np.asarray(strip)[:, : CONFIG.size], first.rgb)
        frames, _ = decoded(videos / f"{sid}.mp4")
        assert np.abs(frames[0].astype(int) - first.rgb.astype(int)).mean() < 8  # H.264 is lossy


def test_a_falling_towers_video_changes_and_a_standing_ones_does_not(data, videos):
    index = load_index(data)
    change = {}
    for _, row in index.iterrows():
        frames, _ = decoded(videos / f"{row['scene_id']}.mp4")
        change[row["scene_id"]] = (
            np.abs(frames[-1].astype(int) - frames[0].astype(int)).mean(),
            row["stable"],
        )
    still = max(c for c, stable in change.values() if stable)
    fell = min(c for c, stable in change.values() if not stable)
    assert fell > 3 * still


def test_size_fps_and_scenes_pick_what_is_made(data, tmp_path):
    sid = load_index(data)["scene_id"].iloc[0]
    done = teeter(
        "video", str(data), "--out", str(tmp_path / "o"), "--scenes", sid, "--size", "48", "--fps", "15"
    )
    assert done.returncode == 0, done.stderr
    assert sorted(p.name for p in (tmp_path / "o").iterdir()) == [f"{sid}-strip.png", f"{sid}.mp4"]
    frames, rate = decoded(tmp_path / "o" / f"{sid}.mp4")
    assert len(frames) == 61 and frames[0].shape == (48, 48, 3) and rate == 15


@pytest.mark.parametrize(
    "extra, words",
    [
        (("--size", "33"), "even number of px"),
        (("--size", "8"), "even number of px"),
        (("--fps", "0"), "frame rate must be above 0"),
        (("--scenes", "4B-2D-Uni-999999"), "has no trajectory"),
    ],
)
def test_bad_input_is_one_line_exit_2_and_writes_nothing(data, tmp_path, extra, words):
    out = tmp_path / "o"
    done = teeter("video", str(data), "--out", str(out), *extra)
    assert done.returncode == 2, done.stderr
    assert done.stderr.startswith("teeter video: error: ") and words in done.stderr
    assert done.stderr.count("\n") == 1
    assert not out.exists()


@pytest.fixture(scope="module")
def plain(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The same dataset made without trajectories."""
    out = tmp_path_factory.mktemp("plain") / "data"
    generate(out, replace(CONFIG, trajectory_rate=None), workers=1, progress=False)
    return out


def test_a_dataset_without_trajectories_says_how_to_add_them(plain, tmp_path):
    done = teeter("video", str(plain), "--out", str(tmp_path / "o"))
    assert done.returncode == 2 and f"teeter trajectories {plain}" in done.stderr
    assert not (tmp_path / "o").exists()


def test_show_writes_a_scenes_video_simulating_again_where_the_dataset_has_no_trajectories(
    data, plain, tmp_path
):
    index = load_index(plain)
    sid = index[~index["stable"]]["scene_id"].iloc[0]
    again = trajectories_for(plain, [sid])[sid]
    assert np.array_equal(again.poses, by_scene(load_trajectories(data))[sid].poses)
    png, mp4 = tmp_path / "s.png", tmp_path / "s.mp4"
    done = teeter("show", str(plain), sid, "--out", str(png), "--video", str(mp4))
    assert done.returncode == 0, done.stderr
    assert done.stdout.split() == [str(png), str(mp4)]
    frames, rate = decoded(mp4)
    assert len(frames) == 61 and frames[0].shape == (CONFIG.size, CONFIG.size, 3) and rate == 30
    assert not (plain / "trajectories.parquet").exists()


def test_frame_0_is_the_picture_under_domain_randomization_too(tmp_path):
    """The cube family's pictures carry a drawn look (light, backdrop, camera, blur, noise, JPEG)."""
    from teeter.data.video import dataset_camera

    out = tmp_path / "cubes"
    config = GenerateConfig(groups=("2C", "4C"), per_group=2, size=32, nudges=0, trajectory_rate=30.0)
    generate(out, config, workers=1, progress=False)
    trajs = by_scene(load_trajectories(out))
    camera = dataset_camera(load_card(out)["parameters"])
    for _, row in load_index(out).iterrows():
        scene = scene_from_dict(json.loads(row["scene"]), check=False)
        assert "look" in scene.meta
        first = next(scene_frames(scene, trajs[row["scene_id"]], 32, camera))
        assert first.png() == (out / row["image"]).read_bytes()
