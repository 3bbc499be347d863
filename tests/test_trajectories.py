"""Trajectories: each block's pose over the run that labelled its tower, stored by ``generate
--trajectories`` or ``teeter trajectories DIR``, without changing a byte of the dataset."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from teeter.data.dataset import load_card, load_index
from teeter.data.trajectories import by_scene, load_trajectories
from teeter.physics.simulation import PhysicsParams

GROUPS = "4B-2D-Uni,10B-3D-Uni"
BASE = ("--groups", GROUPS, "--per-group", "2", "--size", "32", "--nudges", "0", "--sampler", "calibrated")

pytestmark = pytest.mark.slow


def teeter(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "teeter", *args], capture_output=True, text=True)


def make(out: Path, *extra: str) -> Path:
    done = teeter("generate", "--out", str(out), *BASE, "--workers", "1", "--quiet", *extra)
    assert done.returncode == 0, done.stderr
    return out


@pytest.fixture(scope="module")
def made(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """Bullet's full runs and MuJoCo's early exits, each with and without trajectories."""
    root = tmp_path_factory.mktemp("traj")
    early = ("--engine", "mujoco", "--early-exit")
    return {
        "plain": make(root / "plain"),
        "traj": make(root / "traj", "--trajectories"),
        "early": make(root / "early", *early),
        "early-traj": make(root / "early-traj", *early, "--trajectories", "25"),
    }


@pytest.mark.parametrize("pair", [("plain", "traj"), ("early", "early-traj")])
def test_trajectories_leave_the_index_and_pictures_byte_for_byte_as_they_were(made, pair):
    without, with_ = (made[k] for k in pair)
    assert (with_ / "index.parquet").read_bytes() == (without / "index.parquet").read_bytes()
    for rel in load_index(without)["image"]:
        assert (with_ / rel).read_bytes() == (without / rel).read_bytes()
    assert not (without / "trajectories.parquet").exists()
    table = load_trajectories(with_)
    assert sorted(table["scene_id"].unique()) == sorted(load_index(with_)["scene_id"])


def _final(row) -> np.ndarray:
    return np.hstack([json.loads(row["final_positions"]), json.loads(row["final_orientations"])])


def test_a_falling_towers_trajectory_ends_at_the_poses_that_decided_its_label(made):
    index = load_index(made["traj"])
    trajs = by_scene(load_trajectories(made["traj"]))
    falling = index[~index["stable"]]
    assert len(falling) >= 2
    for _, row in falling.iterrows():
        traj = trajs[row["scene_id"]]
        assert traj.times[-1] == row_duration(made["traj"])
        assert np.array_equal(traj.poses[-1], _final(row))  # the very state the label was read from
        moved = np.linalg.norm(traj.poses[:, :, :3] - traj.poses[0, :, :3], axis=2).max(axis=0)
        assert set(np.flatnonzero(moved > PhysicsParams().tau)) >= set(row["moved"])


def row_duration(data: Path) -> float:
    return float(load_card(data)["parameters"]["physics"]["duration"])


@pytest.mark.parametrize("name", ["traj", "early-traj"])
def test_a_stable_tower_barely_moves_and_every_trajectory_covers_the_whole_run(made, name):
    index = load_index(made[name])
    trajs = by_scene(load_trajectories(made[name]))
    rate = load_trajectories(made[name]).attrs["teeter"]["rate"]
    assert rate == (30.0 if name == "traj" else 25.0)
    for _, row in index.iterrows():
        traj = trajs[row["scene_id"]]
        assert len(traj) == int(row_duration(made[name]) * rate) + 1
        assert traj.times[0] == 0 and traj.times[-1] == row_duration(made[name])
        scene = json.loads(row["scene"])["blocks"]
        assert np.array_equal(traj.poses[0, :, :3], [b["position"] for b in scene])
        if row["stable"]:
            drift = np.linalg.norm(traj.poses[:, :, :3] - traj.poses[0, :, :3], axis=2)
            assert drift.max() < PhysicsParams().tau


def test_resimulating_a_dataset_gives_the_table_generate_stored(made, tmp_path):
    out = tmp_path / "again.parquet"
    done = teeter("trajectories", str(made["plain"]), "--out", str(out), "--workers", "2", "--quiet")
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == str(out)
    again, stored = load_trajectories(out), load_trajectories(made["traj"])
    assert again.equals(stored)
    done = teeter("trajectories", str(made["early"]), "--rate", "25", "--quiet")
    assert done.returncode == 0, done.stderr
    assert load_trajectories(made["early"]).equals(load_trajectories(made["early-traj"]))


@pytest.mark.parametrize("rate", ["0", "101", "1000", "-5", "nan"])
def test_a_rate_of_0_or_above_the_check_rate_is_one_line_exit_2_nothing_written(made, tmp_path, rate):
    out = tmp_path / "new"
    done = teeter("generate", "--out", str(out), *BASE, "--trajectories", rate)
    assert done.returncode == 2
    assert done.stderr.count("\n") == 1 and "teeter generate: error: the trajectory rate" in done.stderr
    assert not out.exists()
    table = tmp_path / "t.parquet"
    done = teeter("trajectories", str(made["plain"]), "--rate", rate, "--out", str(table))
    assert done.returncode == 2 and done.stderr.startswith("teeter trajectories: error: the trajectory rate")
    assert list(tmp_path.iterdir()) == []


def test_a_resumed_dataset_cannot_mix_rates(made):
    done = teeter("generate", "--out", str(made["traj"]), *BASE, "--trajectories", "10", "--per-group", "3")
    assert done.returncode == 2 and "trajectory_rate" in done.stderr
    done = teeter("generate", "--out", str(made["traj"]), *BASE, "--per-group", "3")
    assert done.returncode == 2 and "trajectory_rate" in done.stderr
    done = teeter("trajectories", str(made["traj"]), "--rate", "10")
    assert done.returncode == 2 and "made with trajectories at 30 Hz" in done.stderr
    assert load_trajectories(made["traj"]).attrs["teeter"]["rate"] == 30.0
    card = load_card(made["traj"])
    assert card["parameters"]["trajectory_rate"] == 30.0
    assert "--trajectories" in card["command"]


def test_a_dataset_recorded_before_trajectories_existed_resumes_as_one_without_them(made):
    config = made["plain"] / "work" / "config.json"
    recorded = json.loads(config.read_text())
    assert recorded.pop("trajectory_rate") is None
    config.write_text(json.dumps(recorded))
    before = (made["plain"] / "index.parquet").read_bytes()
    make(made["plain"])
    assert (made["plain"] / "index.parquet").read_bytes() == before


def test_trajectories_go_to_a_local_folder_only():
    done = teeter("generate", "--out", "memory://teeter-traj", *BASE, "--trajectories")
    assert done.returncode == 2 and "trajectories are written to a local dataset folder" in done.stderr
