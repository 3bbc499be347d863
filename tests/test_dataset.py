"""The dataset on disk: balance, split, determinism across worker counts, resume, bad input."""

import hashlib
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from PIL import Image

from conftest import one_line_error
from teeter.data.dataset import DatasetError, GenerateConfig, generate, get_scene, load_card, load_index

GROUPS = ("4B-2D-Uni", "6B-3D-NonUni")
SMALL = GenerateConfig(groups=GROUPS, per_group=6, size=32, seed=11, nudges=0, sampler="calibrated")


def digest(folder: Path) -> dict[str, str]:
    """Hash of every image and of the index content."""
    out = {
        str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted((folder / "images").rglob("*.png"))
    }
    out["index"] = hashlib.sha256(pd.read_parquet(folder / "index.parquet").to_json().encode()).hexdigest()
    return out


@pytest.fixture(scope="module")
def one_worker(tmp_path_factory):
    out = tmp_path_factory.mktemp("w1")
    generate(out, SMALL, workers=1, progress=False)
    return out


@pytest.mark.slow
def test_groups_are_balanced_and_split_half_half_within_each_label(one_worker):
    df = load_index(one_worker)
    assert len(df) == 12 and set(df["group"]) == set(GROUPS)
    for _, g in df.groupby("group"):
        assert g["stable"].sum() == 3
        for _, lab in g.groupby("stable"):
            counts = lab["split"].value_counts()
            assert abs(counts.get("train", 0) - counts.get("test", 0)) <= 1
    assert df["scene_id"].is_unique
    for column in ["scene_id", "group", "n_blocks", "depth", "sizes", "split", "stable", "image", "scene"]:
        assert column in df.columns
    assert df["n_blocks"].dtype.kind == "i"
    assert all((one_worker / p).exists() for p in df["image"])


@pytest.mark.slow
def test_datasets_of_one_seed_put_every_scene_they_share_on_the_same_side(one_worker, tmp_path):
    # the smaller dataset's scenes are the larger's first of each label; none may change sides,
    # so a small dataset's test scenes are never a larger one's training scenes
    big = tmp_path / "big"
    generate(big, replace(SMALL, per_group=16), workers=1, progress=False)
    small, large = load_index(one_worker).set_index("scene_id"), load_index(big).set_index("scene_id")
    assert set(small.index) < set(large.index)
    assert (large.loc[small.index, "split"] == small["split"]).all()
    for _, g in large.groupby(["group", "stable"]):
        counts = g["split"].value_counts()
        assert abs(counts.get("train", 0) - counts.get("test", 0)) <= 1
    assert load_card(big)["parameters"]["split"] == "pairs"


@pytest.mark.slow
def test_an_older_dataset_keeps_its_split_rule_when_resumed(tmp_path):
    # a dataset recorded without `split` was dealt by the legacy permutation; extending it must
    # not move its scenes between sides
    out = tmp_path / "old"
    generate(out, replace(SMALL, split="legacy"), workers=1, progress=False)
    before = load_index(out).set_index("scene_id")["split"]
    for rel in ("work/config.json", "dataset.json"):
        record = json.loads((out / rel).read_text())
        (record if rel.startswith("work") else record["parameters"]).pop("split")
        (out / rel).write_text(json.dumps(record))
    generate(out, replace(SMALL, groups=(*GROUPS, "10B-2D-Uni")), workers=1, progress=False)
    after = load_index(out).set_index("scene_id")["split"]
    assert (after.loc[before.index] == before).all()
    assert load_card(out)["parameters"]["split"] == "legacy"


def test_a_reserved_seed_is_refused_unless_allowed(tmp_path):
    with pytest.raises(DatasetError, match="seed 0 is reserved"):
        generate(tmp_path / "r", replace(SMALL, seed=0), workers=1, progress=False)
    assert not (tmp_path / "r").exists()
    generate(
        tmp_path / "r",
        replace(SMALL, seed=0, per_group=2),
        workers=1,
        progress=False,
        allow_reserved_seed=True,
    )
    assert "--allow-reserved-seed" in load_card(tmp_path / "r")["command"]


def test_index_is_written_one_group_at_a_time(one_worker):
    import pyarrow.parquet as pq

    meta = pq.ParquetFile(one_worker / "index.parquet")
    groups = [
        set(meta.read_row_group(k, columns=["group"]).column(0).to_pylist())
        for k in range(meta.num_row_groups)
    ]
    assert groups == [{g} for g in GROUPS]


def test_card_records_parameters_versions_counts_and_acceptance(one_worker):
    card = load_card(one_worker)
    assert card["parameters"]["seed"] == 11 and card["parameters"]["per_group"] == 6
    assert card["versions"]["pybullet"] and card["versions"]["teeter"]
    sides = load_index(one_worker)["split"].value_counts()
    assert card["counts"] == {"scenes": 12, "stable": 6, "train": sides["train"], "test": sides["test"]}
    g = card["groups"]["4B-2D-Uni"]
    assert 0 < g["acceptance_rate"] <= 1 and g["candidates"] >= 6
    assert card["command"].startswith("teeter generate --out")


def test_stored_label_matches_a_fresh_simulation_of_the_stored_geometry(one_worker):
    from teeter.physics.simulation import simulate

    df = load_index(one_worker)
    for _, row in df.head(4).iterrows():
        assert simulate(get_scene(one_worker, row["scene_id"])).stable == row["stable"]


@pytest.mark.slow
def test_same_seed_same_bytes_whatever_the_worker_count(one_worker, tmp_path):
    generate(tmp_path / "w2", SMALL, workers=2, progress=False)
    assert digest(tmp_path / "w2") == digest(one_worker)


@pytest.mark.slow
def test_another_seed_gives_another_dataset(one_worker, tmp_path):
    other = GenerateConfig(groups=GROUPS, per_group=6, size=32, seed=12, nudges=0, sampler="calibrated")
    generate(tmp_path / "s12", other, workers=1, progress=False)
    assert digest(tmp_path / "s12")["index"] != digest(one_worker)["index"]


@pytest.mark.slow
def test_a_killed_run_resumes_to_the_same_dataset(one_worker, tmp_path):
    out = tmp_path / "killed"
    cmd = [sys.executable, "-m", "teeter.cli", "generate", "--out", str(out), "--groups", ",".join(GROUPS)]
    cmd += ["--per-group", "6", "--size", "32", "--seed", "11", "--nudges", "0", "--workers", "2", "--quiet"]
    cmd += ["--sampler", "calibrated"]
    proc = subprocess.Popen(cmd, start_new_session=True)
    ledger = out / "work" / f"{GROUPS[0]}.jsonl"
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and proc.poll() is None:
        if ledger.exists() and ledger.read_bytes().count(b"\n") >= 3:
            break
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    assert not (out / "index.parquet").exists(), "the run finished before it could be killed"
    with ledger.open("ab") as f:
        f.write(b'{"index": 99, "torn')  # a line cut off mid-write must not count
    done = subprocess.run(cmd, capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    assert digest(out) == digest(one_worker)
    assert not list(out.rglob("*.tmp"))


def test_resuming_with_other_parameters_is_refused(one_worker, tmp_path):
    out = tmp_path / "d"
    generate(
        out, GenerateConfig(groups=("4B-2D-Uni",), per_group=2, size=32, nudges=0), workers=1, progress=False
    )
    with pytest.raises(DatasetError, match="size differ"):
        generate(out, GenerateConfig(groups=("4B-2D-Uni",), per_group=2, size=48, nudges=0), workers=1)


def test_a_new_dataset_has_block_and_fall_masks_and_says_so(one_worker):
    df = load_index(one_worker)
    card = load_card(one_worker)
    assert card["parameters"]["mask"] is True and "--no-mask" not in card["command"]
    assert df["mask"].notna().all() and df["fall_mask"].notna().all()
    for row in df.itertuples():
        ids = np.asarray(Image.open(one_worker / row.mask))
        falls = np.asarray(Image.open(one_worker / row.fall_mask))
        assert ids.shape == falls.shape == (32, 32)
        assert (falls > 0).any() == (not row.stable)


def test_a_dataset_made_without_masks_resumes_without_them_and_refuses_mask(tmp_path):
    out, cfg = tmp_path / "plain", replace(SMALL, groups=GROUPS[:1], per_group=2, mask=False)
    generate(out, cfg, workers=1, progress=False)
    assert "--no-mask" in load_card(out)["command"]
    for path in (out / "work" / "config.json", out / "dataset.json"):  # as an older teeter wrote it
        record = json.loads(path.read_text())
        (record.get("parameters") or record).pop("mask")
        path.write_text(json.dumps(record))
    generate(out, replace(cfg, mask=None), workers=1, progress=False)  # the default: as recorded
    assert load_index(out)["mask"].isna().all() and not (out / "masks").exists()
    generate(out, replace(cfg, mask=None, groups=GROUPS), workers=1, progress=False)
    assert len(load_index(out)) == 4 and not (out / "fall_masks").exists()
    with pytest.raises(DatasetError, match="mask differ"):
        generate(out, replace(cfg, mask=True), workers=1, progress=False)
    assert len(load_index(out)) == 4


def test_natural_mode_keeps_the_first_candidates_whatever_their_label(tmp_path):
    cfg = GenerateConfig(groups=("4B-2D-Uni",), per_group=6, size=32, seed=3, balanced=False, nudges=0)
    generate(tmp_path / "n", cfg, workers=1, progress=False)
    df = load_index(tmp_path / "n")
    assert sorted(df["candidate"]) == list(range(6))


def run_cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "teeter.cli", *args], capture_output=True, text=True)


@pytest.mark.parametrize(
    "args, message",
    [
        (["--groups", "5B-2D-Uni"], "valid groups: 4B-2D-Uni"),
        (["--per-group", "0"], "--per-group must be at least 1"),
        (["--size", "4"], "--size must be 16 to 2048"),
    ],
)
def test_bad_generate_arguments_exit_2_with_one_line(tmp_path, args, message):
    result = run_cli("generate", "--out", str(tmp_path / "x"), *args)
    assert result.returncode == 2
    assert message in result.stderr and len(result.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "x" / "index.parquet").exists()


def test_an_unwritable_folder_exits_2(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("")
    result = run_cli("generate", "--out", str(blocker / "sub"), "--per-group", "2")
    assert result.returncode == 2 and "cannot write to" in result.stderr


@pytest.mark.slow
def test_scene_and_render_commands_reproduce_the_dataset_image(one_worker, tmp_path):
    row = load_index(one_worker).iloc[0]
    printed = run_cli("scene", str(one_worker), row["scene_id"])
    assert printed.returncode == 0
    path = tmp_path / "scene.json"
    path.write_text(printed.stdout)
    assert len(json.loads(printed.stdout)["blocks"]) == row["n_blocks"]
    made = run_cli("render", str(path), "--out", str(tmp_path / "x.png"), "--size", "32")
    assert made.returncode == 0, made.stderr
    assert (tmp_path / "x.png").read_bytes() == (one_worker / row["image"]).read_bytes()
    sim = run_cli("simulate", str(path), "--json")
    assert json.loads(sim.stdout)["stable"] == bool(row["stable"])
    missing = run_cli("scene", str(one_worker), "nope")
    assert missing.returncode == 2 and "no scene 'nope'" in missing.stderr


@pytest.mark.slow
def test_show_and_sheet_write_pictures_people_can_open(one_worker, tmp_path):
    df = load_index(one_worker)
    falls = df[~df["stable"]].iloc[0]["scene_id"]
    shown = run_cli("show", str(one_worker), falls, "--out", str(tmp_path / "falls.png"))
    assert shown.returncode == 0, shown.stderr
    wide = Image.open(tmp_path / "falls.png")
    stands = df[df["stable"]].iloc[0]["scene_id"]
    run_cli("show", str(one_worker), stands, "--out", str(tmp_path / "stands.png"))
    assert wide.size[0] > Image.open(tmp_path / "stands.png").size[0]  # falls: before and after
    sheets = run_cli("sheet", str(one_worker), "--out", str(tmp_path / "sheets"))
    assert sheets.returncode == 0, sheets.stderr
    assert sorted(p.name for p in (tmp_path / "sheets").glob("*.png")) == sorted(f"{g}.png" for g in GROUPS)


def test_a_candidate_whose_label_is_no_longer_wanted_is_not_rendered(one_worker):
    from teeter.data.dataset import SceneTask, make_scene

    row = load_index(one_worker).query("not stable").iloc[0]
    task = SceneTask(
        row["group"],
        int(row["candidate"]),
        SMALL.seed,
        SMALL.size,
        False,
        0,
        SMALL.tower,
        SMALL.physics,
        SMALL.sampler,
        SMALL.camera,
    )
    full = make_scene(task)
    assert full.png == (one_worker / row["image"]).read_bytes()
    skipped = make_scene(SceneTask(**{**task.__dict__, "want_unstable": False}))
    assert not skipped.sim.stable and skipped.png == b"" and skipped.sim.early_exit


# --- issue 15: a dataset is only ever resumed or extended; bad parameters write nothing --------


def tree(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


@pytest.mark.parametrize(
    "args, message",
    [
        (["--size-delta", "0"], "--size-delta must be a number greater than 0 and less than 1 (got 0.0)"),
        (["--size-delta", "-1"], "--size-delta must be a number greater than 0 and less than 1"),
        (["--size-delta", "nan"], "--size-delta must be a number greater than 0 and less than 1 (got nan)"),
        (["--size-sigma", "inf"], "--size-sigma must be a number from 0 to 10 (got inf)"),
        (
            ["--size-sigma", "1", "--size-delta", "5"],
            "--size-delta must be a number greater than 0 and less than 1",
        ),
        (["--size-sigma", "-1"], "--size-sigma must be a number from 0 to 10"),
        (["--size-sigma", "1", "--size-delta", "0.001"], "--size-delta must be at least --size-sigma / 100"),
        (["--seed", "-1"], "--seed must be a whole number from 0 to"),
        (["--nudges", "-1"], "--nudges must be a whole number from 0 to 100"),
    ],
)
@pytest.mark.slow
def test_generator_settings_that_hung_or_made_bad_data_exit_2_before_writing(tmp_path, args, message):
    out = tmp_path / "x"
    base = ["generate", "--out", str(out), "--groups", "4B-2D-NonUni", "--per-group", "2", "--size", "32"]
    cmd = [sys.executable, "-m", "teeter.cli", *base, "--nudges", "0", "--workers", "1", "--quiet"]
    result = subprocess.run([*cmd, *args], capture_output=True, text=True, timeout=120)
    one_line_error(result, message)
    assert not out.exists()
    if args == ["--size-sigma", "-1"]:  # the corrected rerun is not refused for a config saved before
        fixed = subprocess.run([*cmd, "--size-sigma", "0.1"], capture_output=True, text=True, timeout=120)
        assert fixed.returncode == 0, fixed.stderr


def test_python_configs_are_checked_as_strictly():
    from dataclasses import replace

    from teeter.data.dataset import check_config
    from teeter.physics.simulation import PhysicsParams
    from teeter.scene.samplers import PaperParams, TowerParams

    bad = [
        (replace(SMALL, per_group=2.5), "`per_group` must be a whole number from 1 to"),
        (replace(SMALL, groups=GROUPS + GROUPS[:1]), "groups must not repeat"),
        (replace(SMALL, seed=True), "`seed` must be a whole number"),
        (
            replace(SMALL, sampler="calibrated", tower=TowerParams(p_stand=0.7, p_across=0.5)),
            "p_stand + p_across must be at most 1",
        ),
        (
            replace(SMALL, sampler="calibrated", tower=TowerParams(reach=float("nan"))),
            "reach must be a number from 0 to 10",
        ),
        (replace(SMALL, sampler="paper", tower=PaperParams(column=0.0)), "column must be a number from 0.01"),
        (replace(SMALL, physics=PhysicsParams(density=float("nan"))), "physics.density must be a number"),
        (replace(SMALL, physics=PhysicsParams(hz=0)), "physics.hz must be a whole number from 10 to 100000"),
    ]
    for config, message in bad:
        with pytest.raises(DatasetError, match=re.escape(message)):
            check_config(config)
    check_config(SMALL)


def test_generate_into_a_copy_with_other_parameters_is_refused_and_shrinks_nothing(one_worker, tmp_path):
    copy = tmp_path / "X"
    shutil.copytree(one_worker, copy)
    before = tree(copy)
    args = ["--groups", "4B-2D-Uni", "--per-group", "8", "--size", "32", "--seed", "3", "--quiet"]
    one_line_error(run_cli("generate", "--out", str(copy), *args), "other parameters", "per_group", "seed")
    assert tree(copy) == before


@pytest.mark.slow
def test_adding_a_group_keeps_every_group_in_the_index_as_if_made_at_once(one_worker, tmp_path):
    copy = tmp_path / "more"
    shutil.copytree(one_worker, copy)
    old = load_index(copy)
    more = replace_groups(SMALL, ("4B-3D-Uni",))
    generate(copy, more, workers=1, progress=False)
    df = load_index(copy)
    assert list(dict.fromkeys(df["group"])) == [*GROUPS, "4B-3D-Uni"]
    pd.testing.assert_frame_equal(df[df["group"].isin(GROUPS)].reset_index(drop=True), old)
    card = load_card(copy)
    assert card["counts"]["scenes"] == 18 and sorted(card["groups"]) == sorted([*GROUPS, "4B-3D-Uni"])
    assert f"--groups {','.join(GROUPS)},4B-3D-Uni" in card["command"]
    at_once = replace_groups(SMALL, (*GROUPS, "4B-3D-Uni"))
    generate(tmp_path / "once", at_once, workers=1, progress=False)
    assert (copy / "index.parquet").read_bytes() == (tmp_path / "once" / "index.parquet").read_bytes()
    # asking for one group again neither shrinks the index nor changes a byte of it
    index = (copy / "index.parquet").read_bytes()
    generate(copy, replace_groups(SMALL, GROUPS[:1]), workers=1, progress=False)
    assert (copy / "index.parquet").read_bytes() == index and len(load_index(copy)) == 18


def replace_groups(config: GenerateConfig, groups: tuple[str, ...]) -> GenerateConfig:
    from dataclasses import replace

    return replace(config, groups=groups)


def test_a_teeter_0_1_dataset_is_never_extended(one_worker, tmp_path):
    old = tmp_path / "old"
    shutil.copytree(one_worker, old)
    claim = json.loads((old / "work" / "config.json").read_text())
    for key in ("sampler", "camera"):
        claim.pop(key)
    (old / "work" / "config.json").write_text(json.dumps(claim))
    before = digest(old)
    with pytest.raises(DatasetError, match="made by teeter 0.1"):
        generate(old, replace_groups(SMALL, ("4B-3D-Uni",)), workers=1, progress=False)
    assert digest(old) == before


def test_a_folder_that_is_not_a_teeter_dataset_is_refused_untouched(tmp_path):
    mine = tmp_path / "mine"
    (mine / "images" / "4B-2D-Uni").mkdir(parents=True)
    (mine / "index.parquet").write_bytes(b"my own index")
    (mine / "images" / "4B-2D-Uni" / "4B-2D-Uni-000000.png").write_bytes(b"my picture")
    before = tree(mine)
    args = ["--groups", "4B-2D-Uni", "--per-group", "2", "--size", "32", "--quiet"]
    one_line_error(run_cli("generate", "--out", str(mine), *args), "is not empty and holds no teeter dataset")
    (mine / "dataset.json").write_text('{"name": "my notes"}')
    before = tree(mine)
    one_line_error(
        run_cli("generate", "--out", str(mine), *args), "dataset.json is not a teeter dataset card"
    )
    assert tree(mine) == before


@pytest.mark.slow
def test_a_copy_without_work_is_checked_against_its_card(one_worker, tmp_path):
    copy = tmp_path / "nowork"
    shutil.copytree(one_worker, copy, ignore=shutil.ignore_patterns("work"))
    before = tree(copy)
    args = [
        "--groups",
        ",".join(GROUPS),
        "--sampler",
        "calibrated",
        "--per-group",
        "6",
        "--size",
        "32",
        "--nudges",
        "0",
        "--quiet",
    ]
    one_line_error(
        run_cli("generate", "--out", str(copy), *args, "--seed", "12"), "seed differ, says dataset.json"
    )
    assert tree(copy) == before
    again = run_cli("generate", "--out", str(copy), *args, "--seed", "11", "--workers", "1")
    assert again.returncode == 0, again.stderr
    assert digest(copy) == digest(one_worker)


def test_ledgers_without_picture_digests_get_them_from_the_pictures(one_worker, tmp_path):
    copy = tmp_path / "old"
    shutil.copytree(one_worker, copy)
    for ledger in (copy / "work").glob("*.jsonl"):
        rows = [json.loads(line) for line in ledger.read_text().splitlines()]
        drop = [f"{kind}_{part}" for kind in ("image", "mask", "fall_mask") for part in ("sha256", "bytes")]
        ledger.write_text(
            "".join(json.dumps({k: v for k, v in r.items() if k not in drop}) + "\n" for r in rows)
        )
    generate(copy, SMALL, workers=1, progress=False)
    assert (copy / "index.parquet").read_bytes() == (one_worker / "index.parquet").read_bytes()


def test_a_deleted_picture_is_made_again_on_rerun(one_worker, tmp_path):
    copy = tmp_path / "holes"
    shutil.copytree(one_worker, copy)
    row = load_index(copy).iloc[8]
    (copy / row["image"]).unlink()
    generate(copy, SMALL, workers=1, progress=False)
    assert digest(copy) == digest(one_worker)


# --- issue 15: checksums and teeter verify ----------------------------------------------------


def test_the_card_and_index_record_checksums_that_verify(one_worker):
    from teeter.data.verify import verify

    card = load_card(one_worker)
    index = (one_worker / "index.parquet").read_bytes()
    assert card["checksums"]["index.parquet"] == {
        "sha256": hashlib.sha256(index).hexdigest(),
        "bytes": len(index),
    }
    for _, row in load_index(one_worker).iterrows():
        png = (one_worker / row["image"]).read_bytes()
        assert row["image_sha256"] == hashlib.sha256(png).hexdigest() and row["image_bytes"] == len(png)
    assert verify(one_worker) == [] and verify(one_worker, full=True) == []
    ok = run_cli("verify", str(one_worker), "--full")
    assert (
        ok.returncode == 0 and "match the checksums (sizes and contents; every picture decodes)" in ok.stdout
    )


@pytest.mark.parametrize("offset", [8, 1000, -200, -9])
def test_a_flipped_bit_in_the_index_is_named(one_worker, tmp_path, offset):
    copy = tmp_path / "flip"
    shutil.copytree(one_worker, copy)
    data = bytearray((copy / "index.parquet").read_bytes())
    data[offset] ^= 0x10
    (copy / "index.parquet").write_bytes(bytes(data))
    one_line_error(
        run_cli("verify", str(copy)), "index.parquet: contents differ from the SHA-256 in dataset.json"
    )


@pytest.mark.slow
def test_verify_names_every_picture_that_differs_one_line_each(one_worker, tmp_path):
    from teeter.data.verify import VerifyError, require_verified

    copy = tmp_path / "damaged"
    shutil.copytree(one_worker, copy)
    df = load_index(copy)
    truncated, flipped, gone, emptied = (copy / df["image"].iloc[k] for k in (0, 3, 7, 11))
    truncated.write_bytes(truncated.read_bytes()[:-10])
    data = bytearray(flipped.read_bytes())
    data[60] ^= 1
    flipped.write_bytes(bytes(data))
    gone.unlink()
    emptied.write_bytes(b"")
    fast = run_cli("verify", str(copy))
    assert fast.returncode == 2
    lines = fast.stderr.strip().splitlines()
    assert len(lines) == 4 and all(line.startswith("teeter verify: images/") for line in lines)
    assert f"{truncated.relative_to(copy)}: {truncated.stat().st_size} bytes, the index says" in lines[0]
    assert f"{flipped.relative_to(copy)}: contents differ" in lines[1]
    assert lines[2].endswith(f"{gone.relative_to(copy)}: missing") and "0 bytes" in lines[3]
    full_run = run_cli("verify", str(copy), "--full")
    assert full_run.returncode == 2 and full_run.stderr == fast.stderr
    with pytest.raises(VerifyError, match=r"does not match its checksums: .* \(and 3 more: teeter verify"):
        require_verified(copy)


@pytest.mark.slow
def test_a_dataset_without_checksums_is_named_with_the_fix(one_worker, tmp_path):
    copy = tmp_path / "older"
    shutil.copytree(one_worker, copy)
    card = load_card(copy)
    del card["checksums"]
    (copy / "dataset.json").write_text(json.dumps(card))
    one_line_error(run_cli("verify", str(copy)), "records no checksums", "rerun teeter generate --out")
    one_line_error(run_cli("verify", str(tmp_path / "nothing")), "has no index.parquet; make one with")
    (copy / "dataset.json").unlink()
    one_line_error(run_cli("verify", str(copy)), "has no dataset.json")


# --- issue 15: render/show --out, pool workers ------------------------------------------------


@pytest.mark.slow
def test_render_and_show_write_nothing_when_a_path_is_bad(one_worker, tmp_path):
    scene_id = load_index(one_worker)["scene_id"].iloc[0]
    scene = tmp_path / "s.json"
    scene.write_text(run_cli("scene", str(one_worker), scene_id).stdout)
    (tmp_path / "afile").write_text("")
    (tmp_path / "adir").mkdir()
    ok = str(tmp_path / "ok.png")
    for bad in ("--mask", str(tmp_path / "adir")), ("--mask", str(tmp_path / "afile" / "m.png")):
        one_line_error(run_cli("render", str(scene), "--out", ok, "--size", "32", *bad), bad[0])
        assert not Path(ok).exists()
    for out, message in (
        (tmp_path / "adir", "is a folder"),
        (tmp_path / "afile" / "x.png", "is a file, not a folder"),
    ):
        one_line_error(run_cli("render", str(scene), "--out", str(out), "--size", "32"), message)
        one_line_error(run_cli("show", str(one_worker), scene_id, "--out", str(out)), message)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["adir", "afile", "s.json"]
    assert not list((tmp_path / "adir").iterdir())


def descendants(pid: int) -> set[int]:
    """Every live process below ``pid`` (zombies count as ended)."""
    parent: dict[int, int] = {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if fields[0] != "Z":
            parent[int(stat.parent.name)] = int(fields[1])
    found, frontier = set(), {pid}
    while frontier:
        frontier = {p for p, pp in parent.items() if pp in frontier} - found
        found |= frontier
    return found


def alive(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="reads /proc")
@pytest.mark.slow
def test_pool_workers_end_when_the_main_generate_process_is_killed(tmp_path):
    out = tmp_path / "orphans"
    cmd = [sys.executable, "-m", "teeter.cli", "generate", "--out", str(out), "--groups", "14B-3D-NonUni"]
    cmd += ["--per-group", "400", "--size", "32", "--workers", "2", "--quiet"]
    proc = subprocess.Popen(cmd, start_new_session=True)
    ledger = out / "work" / "14B-3D-NonUni.jsonl"
    workers: set[int] = set()
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and not (ledger.exists() and ledger.read_bytes().count(b"\n") >= 2):
            time.sleep(0.05)
        workers = descendants(proc.pid)
        assert workers, "the pool never started"
        os.kill(proc.pid, signal.SIGKILL)  # the main process only, not its process group
        proc.wait()
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and any(alive(w) for w in workers):
            time.sleep(0.1)
        assert not [w for w in workers if alive(w)], "pool workers outlived generate"
    finally:
        for w in workers:
            if alive(w):
                os.kill(w, signal.SIGKILL)
        if proc.poll() is None:
            proc.kill()


def test_show_draws_a_stored_scene_through_the_dataset_s_own_camera(tmp_path):
    from teeter.data.dataset import get_scene
    from teeter.data.views import show_dataset_scene, show_scene
    from teeter.physics.simulation import simulate
    from teeter.scene.camera import Camera

    data = tmp_path / "pitch12"
    low = Camera(pitch=12.0)
    config = GenerateConfig(groups=("6B-2D-Uni",), per_group=2, size=32, nudges=0, camera=low)
    generate(data, config, workers=1, progress=False)
    sid = load_index(data)["scene_id"].iloc[0]
    scene = get_scene(data, sid)
    shown = show_dataset_scene(data, sid, tmp_path / "shown.png", size=64).read_bytes()
    sim = simulate(scene)
    same = show_scene(scene, tmp_path / "same.png", sim=sim, size=64, title=sid, camera=low).read_bytes()
    other = show_scene(scene, tmp_path / "other.png", sim=sim, size=64, title=sid).read_bytes()
    assert shown == same != other


def test_a_corrupt_card_is_one_line(one_worker, tmp_path):
    copy = tmp_path / "bad-card"
    shutil.copytree(one_worker, copy)
    (copy / "dataset.json").write_text("{not json")
    with pytest.raises(DatasetError, match="dataset.json is not a dataset card"):
        load_card(copy)
    one_line_error(run_cli("render", str(copy), "--out", str(tmp_path / "again")), "is not a dataset card")
    assert not (tmp_path / "again").exists()


# --- the physics engine ---------------------------------------------------------------------

MUJOCO = GenerateConfig(
    groups=("4B-2D-Uni", "10B-3D-NonUni"),
    per_group=3,
    size=32,
    seed=4,
    nudges=1,
    engine="mujoco",
    early_exit=True,
)


def test_a_mujoco_dataset_is_the_same_bytes_from_the_same_seed_and_records_its_engine(tmp_path):
    generate(tmp_path / "a", MUJOCO, workers=1, progress=False)
    generate(tmp_path / "b", MUJOCO, workers=2, progress=False)
    assert digest(tmp_path / "a") == digest(tmp_path / "b")
    assert (tmp_path / "a" / "index.parquet").read_bytes() == (tmp_path / "b" / "index.parquet").read_bytes()
    card = load_card(tmp_path / "a")
    assert card["engine"]["name"] == "mujoco" and card["engine"]["version"] == card["versions"]["mujoco"]
    assert card["engine"]["settings"]["cone"] == "pyramidal" and card["parameters"]["early_exit"] is True
    assert "--engine mujoco --early-exit" in card["command"]
    index = load_index(tmp_path / "a")
    scene = get_scene(tmp_path / "a", index["scene_id"][0])
    from teeter.physics.simulation import simulate

    again = simulate(scene, engine="mujoco", early_exit=True)
    assert again.stable == index["stable"][0] and list(index["displacement"][0]) == again.displacement


def test_the_engine_and_the_early_exit_are_refused_on_resume_if_they_differ(tmp_path):
    base = GenerateConfig(groups=("4B-2D-Uni",), per_group=2, size=32, nudges=0)
    generate(tmp_path / "d", base, workers=1, progress=False)
    assert load_card(tmp_path / "d")["engine"]["name"] == "bullet"
    index = (tmp_path / "d" / "index.parquet").read_bytes()
    with pytest.raises(DatasetError, match=r"\(engine, engine_settings differ"):
        generate(tmp_path / "d", replace(base, engine="mujoco"), workers=1)
    result = run_cli(
        "generate",
        "--out",
        str(tmp_path / "d"),
        "--groups",
        "4B-2D-Uni",
        "--per-group",
        "2",
        "--size",
        "32",
        "--nudges",
        "0",
        "--early-exit",
    )
    assert result.returncode == 2 and "early_exit differ" in result.stderr
    assert (tmp_path / "d" / "index.parquet").read_bytes() == index


def test_a_mujoco_dataset_made_at_other_mujoco_settings_is_refused_on_resume(tmp_path):
    pytest.importorskip("mujoco")
    out, cfg = (
        tmp_path / "m",
        GenerateConfig(groups=("4B-2D-Uni",), per_group=2, size=32, nudges=0, engine="mujoco"),
    )
    generate(out, cfg, workers=1, progress=False)
    card = load_card(out)
    assert card["parameters"]["engine_settings"]["referee"] == card["engine"]["settings"]["referee"]
    generate(out, cfg, workers=1, progress=False)  # the same settings resume
    claim = out / "work" / "config.json"
    record = json.loads(claim.read_text())
    record["engine_settings"]["stable_window"] = 1.0
    claim.write_text(json.dumps(record))
    with pytest.raises(DatasetError, match="engine_settings.stable_window differ"):
        generate(out, cfg, workers=1, progress=False)
    record.pop("engine_settings")  # as a teeter before the settings were recorded wrote it
    claim.write_text(json.dumps(record))
    with pytest.raises(DatasetError, match="engine_settings differ"):
        generate(out, cfg, workers=1, progress=False)


def test_a_bad_engine_name_exits_2_with_one_line(tmp_path):
    for command in (["generate", "--out", str(tmp_path / "x")], ["simulate", str(tmp_path / "t.json")]):
        result = run_cli(*command, "--engine", "physx")
        assert result.returncode == 2 and len(result.stderr.strip().splitlines()) == 1
        assert "invalid choice: 'physx' (choose from 'bullet', 'mujoco')" in result.stderr
    from teeter.physics.simulation import EngineError

    with pytest.raises(EngineError, match="valid engines: bullet, mujoco"):
        generate(tmp_path / "y", GenerateConfig(engine="physx"), workers=1)
    assert not (tmp_path / "x").exists() and not (tmp_path / "y").exists()


@pytest.mark.slow
def test_without_mujoco_its_engine_is_one_line_naming_the_install_command(tmp_path):
    scene = tmp_path / "t.json"
    scene.write_text(json.dumps({"blocks": [{"size": [0.2, 0.2, 0.6], "position": [0, 0, 0.3]}]}))
    # the interpreter as it is where MuJoCo is not installed: importing it raises ImportError
    hide = (
        "import sys; sys.modules['mujoco'] = None; from teeter.cli import main; sys.exit(main(sys.argv[1:]))"
    )
    for command in (["generate", "--out", str(tmp_path / "x"), "--per-group", "2"], ["simulate", str(scene)]):
        result = subprocess.run(
            [sys.executable, "-c", hide, *command, "--engine", "mujoco"], capture_output=True, text=True
        )
        assert result.returncode == 2 and len(result.stderr.strip().splitlines()) == 1, result.stderr
        assert "needs MuJoCo, which is not installed: python3 -m pip install 'mujoco>=3.1'" in result.stderr
    assert not (tmp_path / "x").exists()
