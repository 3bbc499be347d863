"""Issue 15's last points: every command checks its output path and input before any work, the
dataset is verified before training, experiments and studies start, and the image cache and the
shard stream never use what does not match."""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import os
import shutil
import subprocess
import tarfile
from collections.abc import Iterator
from pathlib import Path

import pandas as pd
import pytest
import torch

from teeter import cli
from teeter.base.files import checksum
from teeter.data.dataset import load_card, load_index
from teeter.data.shards import write_shards

# --- every subcommand, a bad --out and a bad input ------------------------------------------

CASES: dict[str, list[str]] = {
    "generate": ["--out", "{OUT}", "--groups", "4B-2D-Uni", "--per-group", "2", "--size", "32", "--quiet"],
    "simulate": ["{SCENE}"],
    "baseline": ["analytic", "--data", "{DATA}", "--out", "{OUT}", "--quiet"],
    "scene": ["{DATA}", "{SCENE_ID}"],
    "render": ["{SCENE}", "--out", "{OUT}", "--size", "32"],
    "show": ["{DATA}", "{SCENE_ID}", "--out", "{OUT}"],
    "sheet": ["{DATA}", "--out", "{OUT}"],
    "verify": ["{DATA}"],
    "shards": ["{DATA}", "--out", "{OUT}", "--quiet"],
    "export": ["{DATA}", "--format", "hf", "--out", "{OUT}"],
    "trajectories": ["{DATA}", "--out", "{OUT}", "--quiet"],
    "video": ["{DATA}", "--out", "{OUT}", "--quiet"],
    "train": ["--data", "{DATA}", "--out", "{OUT}", "--epochs", "1", "--quiet"],
    "predict": ["--model", "paper", "{PICTURE}"],
    **{
        f"experiment {which}": ["--data", "{DATA}", "--out", "{OUT}", "--quiet"]
        for which in ("intra", "cross", "general", "pilot", "all")
    },
    "experiment real": ["--model", "paper", "--photos", "{PHOTOS}", "--out", "{OUT}"],
    "experiment ceiling": ["--data", "{DATA}", "--out", "{OUT}", "--epochs", "1", "--quiet"],
    "reproduce": ["--out", "{OUT}", "--quiet"],
    "score": ["--predictions", "{PREDICTIONS}", "--data", "{DATA}", "--out", "{OUT}", "--quiet"],
    "study create": ["--data", "{DATA}", "--db", "{OUT}", "--picture-size", "32", "--per-group", "2"],
    "study serve": ["--db", "{DB}", "--port", "0", "--quiet"],
    "study status": ["--db", "{DB}"],
    "study export": ["--db", "{DB}", "--out", "{OUT}"],
    "study add-model": ["--ratings", "{RATINGS}", "--db", "{DB}"],
    "study analyze": ["--db", "{DB}", "--out", "{OUT}"],
    "photos fetch": ["--out", "{OUT}", "--url", "{UPSTREAM}", "--quiet"],
}
"""Each subcommand with valid arguments; {OUT} is the output path, the first of :data:`INPUTS` the
input the bad-input check replaces by a missing path."""

NO_INPUT = {
    "generate": "makes a dataset from parameters alone; it reads no file",
    "reproduce": "makes its own dataset; it reads no file",
    "models": "lists the checkpoints shipped in the package; no input, no output",
}
NO_OUT = {
    "simulate": "prints to stdout",
    "scene": "prints to stdout",
    "verify": "prints to stdout",
    "predict": "prints to stdout",
    "models": "prints to stdout",
    "study serve": "serves; writes only answers into the study it is given",
    "study status": "prints to stdout",
    "study add-model": "adds rows to the study it is given (--db is an input)",
}
INPUTS = ("{DATA}", "{SCENE}", "{PICTURE}", "{PREDICTIONS}", "{DB}", "{RATINGS}", "{PHOTOS}", "{UPSTREAM}")


def subcommands() -> list[str]:
    """Every subcommand, from the parser itself ("study create" for nested ones)."""

    def walk(parser: argparse.ArgumentParser, prefix: str) -> list[str]:
        subs = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
        if not subs:
            return [prefix]
        return [name for key, sub in subs[0].choices.items() for name in walk(sub, f"{prefix} {key}".strip())]

    return walk(cli.build_parser(), "")


def test_every_subcommand_is_covered_or_exempt_with_a_reason() -> None:
    names = subcommands()
    assert len(names) >= 20 and "study export" in names
    for name in names:
        assert name in CASES or name in NO_INPUT and name in NO_OUT, (
            f"add {name!r} to CASES or the exemptions"
        )
        if name in CASES:
            args = CASES[name]
            assert ("{OUT}" in args) != (name in NO_OUT), name
            assert any(i in args for i in INPUTS) != (name in NO_INPUT), name


@pytest.fixture(scope="module")
def inputs(data: Path, tmp_path_factory: pytest.TempPathFactory) -> dict[str, str]:
    """Valid inputs for every command: the tiny dataset, a scene file, a picture, predictions, a
    study, a photo folder."""
    from teeter.study import create_study

    root = tmp_path_factory.mktemp("inputs")
    index = load_index(data)
    sid = index["scene_id"].iloc[0]
    scene = root / "scene.json"
    from teeter.data.dataset import get_scene

    scene.write_text(get_scene(data, sid).to_json())
    test = index[index["split"] == "test"]
    (root / "p.csv").write_text(
        pd.DataFrame({"scene_id": test["scene_id"], "p_fall": 0.5}).to_csv(index=False)
    )
    db = root / "study.sqlite"
    create_study(data, db, subjects=1, per_group=2, picture_size=32)
    (root / "ratings.json").write_text("{}")
    photos = root / "photos"
    (photos / "images").mkdir(parents=True)
    shutil.copy(data / index["image"].iloc[0], photos / "images" / "a.png")
    (photos / "labels.csv").write_text("image,falls\na.png,1\n")
    # photos fetch checks --out and that a local --url folder exists before it downloads anything,
    # so these checks need no copy of upstream's files (tests/test_photos_fetch.py makes one)
    (root / "upstream").mkdir()
    return {
        "{DATA}": str(data),
        "{SCENE}": str(scene),
        "{SCENE_ID}": sid,
        "{PICTURE}": str(data / index["image"].iloc[0]),
        "{PREDICTIONS}": str(root / "p.csv"),
        "{DB}": str(db),
        "{RATINGS}": str(root / "ratings.json"),
        "{PHOTOS}": str(photos),
        "{UPSTREAM}": str(root / "upstream"),
    }


def tree(folder: Path) -> list[str]:
    return sorted(str(p.relative_to(folder)) for p in folder.rglob("*"))


def run_main(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str]:
    """(exit status, stderr) of ``teeter ARGV`` in this process; any other exception (a traceback)
    fails the test."""
    capsys.readouterr()
    try:
        code = cli.main(argv)
    except SystemExit as e:
        code = e.code
    return code, capsys.readouterr().err


def one_line(code: int, err: str, what: str) -> None:
    assert code == 2, f"{what}: exit {code}, stderr {err!r}"
    assert err.count("\n") == 1 and err.endswith("\n") and "Traceback" not in err, f"{what}: {err!r}"


@pytest.mark.parametrize("name", [n for n in CASES if n not in NO_OUT])
def test_a_bad_out_is_one_line_exit_2_and_nothing_is_made(
    name: str, inputs: dict[str, str], tmp_path: Path, monkeypatch, capsys
) -> None:
    monkeypatch.chdir(tmp_path)
    (tmp_path / "afile").write_text("")
    values = {**inputs, "{OUT}": str(tmp_path / "afile" / "out")}
    argv = [*name.split(), *(values.get(a, a) for a in CASES[name])]
    before = tree(tmp_path)
    code, err = run_main(argv, capsys)
    one_line(code, err, " ".join(argv))
    assert "afile" in err
    assert tree(tmp_path) == before


@pytest.mark.parametrize("name", [n for n in CASES if n not in NO_INPUT])
def test_a_missing_input_is_one_line_exit_2_and_nothing_is_made(
    name: str, inputs: dict[str, str], tmp_path: Path, monkeypatch, capsys
) -> None:
    monkeypatch.chdir(tmp_path)
    first = next(a for a in CASES[name] if a in INPUTS)
    missing = str(tmp_path / "missing" / Path(inputs[first]).name)
    values = {**inputs, first: missing, "{OUT}": str(tmp_path / "made" / "out")}
    argv = [*name.split(), *(values.get(a, a) for a in CASES[name])]
    code, err = run_main(argv, capsys)
    one_line(code, err, " ".join(argv))
    assert "missing" in err
    assert tree(tmp_path) == []


def test_outputs_at_a_folder_where_a_file_is_wanted_and_the_reverse(
    inputs: dict[str, str], tmp_path: Path, monkeypatch, capsys
) -> None:
    monkeypatch.chdir(tmp_path)
    (tmp_path / "adir").mkdir()
    (tmp_path / "afile").write_text("mine")
    data, db = inputs["{DATA}"], inputs["{DB}"]
    for argv in (
        ["show", data, inputs["{SCENE_ID}"], "--out", "adir"],
        ["study", "export", "--db", db, "--out", "adir"],
        ["baseline", "analytic", "--data", data, "--out", "adir", "--quiet"],
        ["study", "create", "--data", data, "--db", "adir", "--picture-size", "32"],
    ):
        code, err = run_main(argv, capsys)
        one_line(code, err, " ".join(argv))
        assert "adir is a folder" in err
    for argv in (
        ["train", "--data", data, "--out", "afile", "--epochs", "1", "--quiet"],
        ["experiment", "intra", "--data", data, "--out", "afile", "--quiet"],
        ["score", "--predictions", inputs["{PREDICTIONS}"], "--data", data, "--out", "afile", "--quiet"],
        ["sheet", data, "--out", "afile"],
        ["study", "analyze", "--db", db, "--out", "afile"],
    ):
        code, err = run_main(argv, capsys)
        one_line(code, err, " ".join(argv))
        assert "afile is a file" in err
    assert tree(tmp_path) == ["adir", "afile"] and (tmp_path / "afile").read_text() == "mine"


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into read-only folders")
def test_a_read_only_out_is_one_line(inputs: dict[str, str], tmp_path: Path, capsys) -> None:
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    try:
        for argv in (
            ["train", "--data", inputs["{DATA}"], "--out", str(ro / "run"), "--quiet"],
            ["study", "export", "--db", inputs["{DB}"], "--out", str(ro / "x.csv")],
            ["show", inputs["{DATA}"], inputs["{SCENE_ID}"], "--out", str(ro / "x.png")],
        ):
            code, err = run_main(argv, capsys)
            one_line(code, err, " ".join(argv))
            assert "not writable" in err
        assert list(ro.iterdir()) == []
    finally:
        ro.chmod(0o755)


def test_a_failed_study_export_leaves_no_temp_file(inputs: dict[str, str], tmp_path: Path, capsys) -> None:
    """The export's rename onto a folder that appears after the check fails; its temp file goes."""
    from teeter.study import export_csv

    target = tmp_path / "answers.csv"
    target.mkdir()
    from teeter.base.errors import TeeterError

    with pytest.raises((OSError, TeeterError)):
        export_csv(inputs["{DB}"], target)
    assert tree(tmp_path) == ["answers.csv"]


# --- the device and the run folder ----------------------------------------------------------


@pytest.mark.parametrize("device", ["tpu", "cuda:x", "mps", "cuda"])
def test_a_device_that_is_not_there_is_one_line(device: str, data: Path, tmp_path: Path, capsys) -> None:
    if device == "cuda" and torch.cuda.is_available():
        pytest.skip("a CUDA GPU is visible")
    if device == "mps" and torch.backends.mps.is_available():
        pytest.skip("MPS is available")
    argv = ["train", "--data", str(data), "--out", str(tmp_path / "run"), "--device", device, "--quiet"]
    code, err = run_main(argv, capsys)
    one_line(code, err, device)
    assert "--device" in err and not (tmp_path / "run").exists()


def test_train_never_writes_into_a_folder_holding_files_named_like_a_run_s(
    data: Path, tmp_path: Path, capsys
) -> None:
    run = tmp_path / "run"
    run.mkdir()
    (run / "config.json").write_text('{"mine": true}')
    (run / "metrics.csv").write_text("my numbers\n")
    argv = ["train", "--data", str(data), "--out", str(run), "--epochs", "1", "--size", "16", "--quiet"]
    code, err = run_main(argv, capsys)
    one_line(code, err, "foreign files")
    assert "holds config.json, metrics.csv but no teeter run" in err
    assert tree(run) == ["config.json", "metrics.csv"] and (run / "metrics.csv").read_text() == "my numbers\n"
    (run / "config.json").unlink()
    (run / "last.pt").write_bytes(b"not a checkpoint")
    code, err = run_main([*argv, "--resume"], capsys)
    one_line(code, err, "garbage last.pt")
    assert "last.pt is not a teeter checkpoint" in err


def test_a_run_killed_before_its_first_epoch_ended_starts_again(data: Path, tmp_path: Path, capsys) -> None:
    """config.json alone (written before the first epoch) is this run's own: trained, not refused;
    the same folder then refuses other settings."""
    from teeter.learn.training import TrainConfig, train

    cfg = TrainConfig(data=str(data), out=str(tmp_path / "run"), model="towernet-s", epochs=1, size=16)
    train(cfg, progress=False)
    for name in ("last.pt", "best.pt", "metrics.csv"):
        (tmp_path / "run" / name).unlink()
    assert train(cfg, progress=False).best_epoch == 0
    (tmp_path / "run" / "last.pt").unlink()
    code, err = run_main(
        ["train", "--data", str(data), "--out", str(tmp_path / "run"), "--size", "24", "--quiet"], capsys
    )
    one_line(code, err, "other settings")
    assert "trained with other settings" in err


# --- verified before starting ---------------------------------------------------------------


def flipped_copy(data: Path, where: Path) -> Path:
    copy = where / "flipped"
    shutil.copytree(data, copy, ignore=shutil.ignore_patterns("cache"))
    raw = bytearray((copy / "index.parquet").read_bytes())
    raw[len(raw) // 2] ^= 0x04
    (copy / "index.parquet").write_bytes(bytes(raw))
    return copy


def test_one_flipped_bit_in_the_index_stops_train_experiment_and_study_create(
    data: Path, tmp_path: Path, capsys
) -> None:
    copy = flipped_copy(data, tmp_path)
    out = tmp_path / "out"
    for argv in (
        ["train", "--data", str(copy), "--out", str(out), "--quiet"],
        ["experiment", "general", "--data", str(copy), "--out", str(out), "--quiet"],
        ["study", "create", "--data", str(copy), "--db", str(out / "s.sqlite"), "--picture-size", "32"],
    ):
        code, err = run_main(argv, capsys)
        one_line(code, err, argv[0])
        assert "index.parquet: contents differ from the SHA-256 in dataset.json" in err
    assert not out.exists() and not (copy / "cache").exists()


def test_every_reader_of_a_truncated_or_replaced_index_refuses_it_in_one_line(
    inputs: dict[str, str], data: Path, tmp_path: Path, capsys
) -> None:
    copy = tmp_path / "ds"
    shutil.copytree(data, copy, ignore=shutil.ignore_patterns("cache"))
    whole = (copy / "index.parquet").read_bytes()
    out = tmp_path / "out"
    sid = inputs["{SCENE_ID}"]
    readers = [
        [
            "score",
            "--predictions",
            inputs["{PREDICTIONS}"],
            "--data",
            str(copy),
            "--out",
            str(out),
            "--quiet",
        ],
        ["baseline", "analytic", "--data", str(copy), "--out", str(out / "b.json"), "--quiet"],
        ["sheet", str(copy), "--out", str(out)],
        ["show", str(copy), sid, "--out", str(out / "s.png")],
        ["scene", str(copy), sid],
    ]
    (copy / "index.parquet").write_bytes(whole[: len(whole) // 2])
    for argv in readers:
        code, err = run_main(argv, capsys)
        one_line(code, err, f"{argv[0]} truncated")
        assert f"index.parquet: {len(whole) // 2} bytes, dataset.json says {len(whole)}" in err, err
    card = load_card(copy)
    del card["checksums"]  # a card from before checksums: only reading the index can tell
    (copy / "dataset.json").write_text(json.dumps(card))
    for argv in readers:
        code, err = run_main(argv, capsys)
        one_line(code, err, f"{argv[0]} unreadable")
        assert "index.parquet cannot be read as a dataset index" in err, err
    (copy / "dataset.json").write_text(json.dumps(load_card(data)))
    load_index(data).head(4).to_parquet(copy / "index.parquet", index=False)  # readable, not the one recorded
    for argv in readers:
        code, err = run_main(argv, capsys)
        one_line(code, err, f"{argv[0]} replaced")
        assert "index.parquet: " in err and "dataset.json says" in err, err
    assert not out.exists()


def test_no_command_writes_over_a_file_of_a_dataset_or_shard_folder(
    inputs: dict[str, str], data: Path, tmp_path: Path, capsys
) -> None:
    copy = tmp_path / "ds"
    shutil.copytree(data, copy, ignore=shutil.ignore_patterns("cache"))
    shards = tmp_path / "shards"
    shard = Path(write_shards(copy, shards, per_shard=8, masks=False)[0])
    picture = copy / load_index(copy)["image"].iloc[0]
    scene, db, sid = inputs["{SCENE}"], inputs["{DB}"], inputs["{SCENE_ID}"]

    def contents() -> dict[str, bytes]:
        return {str(p): p.read_bytes() for p in sorted([*copy.rglob("*"), *shards.rglob("*")]) if p.is_file()}

    before = contents()
    for argv, target in [
        (["render", scene, "--out", str(copy / "index.parquet")], "index.parquet"),
        (
            ["render", scene, "--out", str(tmp_path / "a.png"), "--mask", str(copy / "dataset.json")],
            "dataset.json",
        ),
        (["show", str(copy), sid, "--out", str(picture)], str(picture.relative_to(copy))),
        (["baseline", "analytic", "--data", str(copy), "--out", str(copy / "dataset.json")], "dataset.json"),
        (["study", "export", "--db", db, "--out", str(copy / "index.parquet")], "index.parquet"),
        (["study", "create", "--data", str(copy), "--db", str(copy / "index.parquet")], "index.parquet"),
        (["render", scene, "--out", str(shards / "shards.json")], "shards.json"),
        (["render", scene, "--out", str(shard)], shard.name),
    ]:
        code, err = run_main(argv, capsys)
        one_line(code, err, " ".join(argv[:2]))
        assert f"would write over {target} of the " in err, err
    for argv in (
        ["sheet", str(copy), "--out", str(copy / "images" / "sheets")],
        ["train", "--data", str(copy), "--out", str(copy / "cache" / "run"), "--epochs", "1"],
    ):  # nor writes a folder of its own into the dataset's picture or cache folders
        code, err = run_main(argv, capsys)
        one_line(code, err, argv[0])
        assert "of the dataset" in err and "give a folder outside it" in err, err
    assert contents() == before and not (tmp_path / "a.png").exists()
    code, _ = run_main(["render", scene, "--out", str(copy / "beside.png"), "--size", "32"], capsys)
    assert code == 0 and (copy / "beside.png").is_file()  # a new file beside the dataset's own


def test_a_same_size_change_in_a_test_picture_stops_train_before_it_writes_anything(
    data: Path, tmp_path: Path, capsys
) -> None:
    """The fast check (the default) reads every picture's bytes against its SHA-256, so a picture
    training would read only after its last epoch (the test half's) stops it before the first."""
    from teeter.data.verify import verify

    copy = tmp_path / "changed"
    shutil.copytree(data, copy, ignore=shutil.ignore_patterns("cache"))
    index = load_index(copy)
    picture = copy / index[index["split"] == "test"]["image"].iloc[2]
    raw = bytearray(picture.read_bytes())
    raw[-20] ^= 0xFF
    picture.write_bytes(bytes(raw))
    problem = f"{picture.relative_to(copy)}: contents differ from the SHA-256 in the index"
    assert verify(copy) == verify(copy, full=True) == [problem]
    out = tmp_path / "run"
    code, err = run_main(["train", "--data", str(copy), "--out", str(out), "--size", "16", "--quiet"], capsys)
    one_line(code, err, "fast")
    assert problem in err
    assert not out.exists() and not (copy / "cache").exists()


def test_verify_full_finds_a_picture_that_matches_its_digest_but_does_not_decode(
    data: Path, tmp_path: Path, capsys
) -> None:
    """A picture replaced by bytes that are no PNG, with the index and card given their digests."""
    import hashlib

    from teeter.base.files import checksum
    from teeter.data.verify import verify

    copy = tmp_path / "replaced"
    shutil.copytree(data, copy, ignore=shutil.ignore_patterns("cache"))
    index = load_index(copy)
    rel = index["image"].iloc[5]
    (copy / rel).write_bytes(b"\x89PNG\r\n\x1a\n but no picture")
    index.loc[5, "image_sha256"] = hashlib.sha256((copy / rel).read_bytes()).hexdigest()
    index.loc[5, "image_bytes"] = (copy / rel).stat().st_size
    index.to_parquet(copy / "index.parquet", index=False)
    card = load_card(copy)
    card["checksums"]["index.parquet"] = checksum(copy / "index.parquet")
    (copy / "dataset.json").write_text(json.dumps(card))
    assert verify(copy) == []
    assert verify(copy, full=True) == [f"{rel}: matches its SHA-256 but does not decode as a PNG"]
    out = tmp_path / "run"
    argv = ["train", "--data", str(copy), "--out", str(out), "--verify", "full", "--quiet"]
    code, err = run_main(argv, capsys)
    one_line(code, err, "full")
    assert f"{rel}: matches its SHA-256 but does not decode" in err
    assert not out.exists()


def test_a_teeter_0_1_dataset_is_refused_with_how_to_make_it_anew(data: Path, tmp_path: Path, capsys) -> None:
    old = tmp_path / "old"
    shutil.copytree(data, old, ignore=shutil.ignore_patterns("cache"))
    card = load_card(old)
    del card["checksums"]
    del card["parameters"]["camera"]
    (old / "dataset.json").write_text(json.dumps(card))
    code, err = run_main(["train", "--data", str(old), "--out", str(tmp_path / "run"), "--quiet"], capsys)
    one_line(code, err, "0.1")
    assert "made by teeter 0.1" in err and "make it anew into another folder" in err
    assert not (tmp_path / "run").exists()


# --- the image cache ------------------------------------------------------------------------


def test_the_cache_decodes_a_replaced_picture_again(data: Path, tmp_path: Path) -> None:
    """A picture replaced by another valid one, with the index given its digest: the cache, keyed
    by the index's digests, serves the new pixels, not the stale ones."""
    import hashlib

    from teeter.learn.feeds import decode_image, load_images

    copy = tmp_path / "ds"
    shutil.copytree(data, copy, ignore=shutil.ignore_patterns("cache"))
    index = load_index(copy)
    rows = index[index["split"] == "train"]
    first = load_images(copy, rows, 16)
    assert list((copy / "cache" / "16px").iterdir())
    a, b = rows["image"].iloc[0], rows["image"].iloc[1]
    shutil.copyfile(copy / b, copy / a)  # another valid PNG in a's place
    index.loc[index["image"] == a, "image_sha256"] = hashlib.sha256((copy / a).read_bytes()).hexdigest()
    index.to_parquet(copy / "index.parquet", index=False)
    card = load_card(copy)
    card["checksums"]["index.parquet"] = checksum(copy / "index.parquet")
    (copy / "dataset.json").write_text(json.dumps(card))
    again = load_images(copy, load_index(copy).loc[rows.index], 16)
    assert torch.equal(again[0], decode_image(copy / b, 16)) and not torch.equal(again[0], first[0])
    assert torch.equal(again[1:], first[1:])


# --- shards checked as they stream ----------------------------------------------------------


def test_a_truncated_shard_or_a_broken_member_is_one_line_naming_it(
    data: Path, tmp_path: Path, capsys
) -> None:
    shards = tmp_path / "shards"
    paths = write_shards(data, shards, per_shard=8, masks=False)
    argv = ["train", "--data", str(shards), "--out", str(tmp_path / "run"), "--size", "16", "--quiet"]
    shard = Path(paths[1])
    whole = shard.read_bytes()
    shard.write_bytes(whole[: len(whole) // 2])
    code, err = run_main(argv, capsys)
    one_line(code, err, "truncated")
    assert f"shard {shard} cannot be read" in err
    with tarfile.open(fileobj=io.BytesIO(whole)) as tar:
        members = [(m, tar.extractfile(m).read()) for m in tar.getmembers()]
    train_half = {
        m.name[:-5] for m, body in members if m.name.endswith(".json") and b'"split": "train"' in body
    }
    broken = next(m.name for m, _ in members if m.name.endswith(".png") and m.name[:-4] in train_half)
    with tarfile.open(shard, "w", format=tarfile.USTAR_FORMAT) as tar:
        for m, body in members:
            body = b"\x89PNG not a picture" if m.name == broken else body
            m.size = len(body)
            tar.addfile(m, io.BytesIO(body))
    code, err = run_main(argv, capsys)
    one_line(code, err, "broken member")
    assert f"shard {shard}, member {broken}: contents differ from the image_sha256" in err  # before epoch 1
    assert not (tmp_path / "run" / "last.pt").exists()


def flip_a_byte_that_still_decodes(shard: Path, split: str = "train") -> str:
    """Flip one bit inside the first ``split`` scene's PNG member of ``shard``, in place, where the
    picture still decodes (to other pixels); the member's name."""
    import numpy as np
    from PIL import Image

    with tarfile.open(shard) as tar:
        members = tar.getmembers()
        splits = {m.name[:-5]: json.loads(tar.extractfile(m).read())["split"] for m in members
                  if m.name.endswith(".json")}  # fmt: skip
        member = next(m for m in members if m.name.endswith(".png") and splits.get(m.name[:-4]) == split)
        png = tar.extractfile(member).read()
    pixels = np.asarray(Image.open(io.BytesIO(png)).convert("RGB"))
    for at in range(8, len(png)):
        flipped = bytearray(png)
        flipped[at] ^= 0x01
        try:
            other = np.asarray(Image.open(io.BytesIO(bytes(flipped))).convert("RGB"))
        except (OSError, SyntaxError, ValueError):
            continue
        if other.shape == pixels.shape and (other != pixels).any():
            raw = bytearray(shard.read_bytes())
            raw[member.offset_data + at] ^= 0x01
            shard.write_bytes(bytes(raw))
            return member.name
    raise AssertionError("no one-bit change of this PNG decodes")


def test_a_flipped_byte_in_a_shard_picture_stops_training_and_verify_names_it(
    data: Path, tmp_path: Path, capsys
) -> None:
    from teeter.data.shards import iter_shards
    from teeter.data.verify import VerifyError

    shards = tmp_path / "shards"
    paths = write_shards(data, shards, per_shard=8, masks=True)
    code, err = run_main(["verify", str(shards)], capsys)
    assert code == 0 and err == ""
    shard = Path(paths[1])
    member = flip_a_byte_that_still_decodes(shard)
    said = f"member {member}: contents differ from the image_sha256 in {member[:-4]}.json"
    code, err = run_main(["verify", str(shards)], capsys)
    one_line(code, err, "verify")
    assert f"shard {shard}, {said}" in err
    code, err = run_main(["verify", str(shards), "--full"], capsys)
    one_line(code, err, "verify --full")
    argv = ["train", "--data", str(shards), "--out", str(tmp_path / "run"), "--size", "16", "--quiet"]
    code, err = run_main(argv, capsys)
    one_line(code, err, "train")
    assert f"shard {shard}, {said}" in err and "teeter shards DIR --out SHARDS" in err
    assert not (tmp_path / "run" / "last.pt").exists()
    with pytest.raises(VerifyError, match=said):
        list(iter_shards(shards, decode=False))


def test_sheet_with_a_broken_picture_is_one_line_and_writes_nothing(
    data: Path, tmp_path: Path, capsys
) -> None:
    copy = tmp_path / "ds"
    shutil.copytree(data, copy, ignore=shutil.ignore_patterns("cache"))
    index = load_index(copy)
    victim = copy / index[index["group"] == index["group"].iloc[-1]].sort_values("candidate")["image"].iloc[0]
    victim.write_bytes(b"not a png")
    code, err = run_main(["sheet", str(copy), "--out", str(tmp_path / "sheets")], capsys)
    one_line(code, err, "sheet")
    assert f"{victim} does not decode as a picture" in err and not (tmp_path / "sheets").exists()


def test_serve_on_a_port_that_cannot_exist_is_one_line(inputs: dict[str, str], capsys) -> None:
    code, err = run_main(["study", "serve", "--db", inputs["{DB}"], "--port", "99999", "--quiet"], capsys)
    one_line(code, err, "port")
    assert "--port must be 0 to 65535, got 99999" in err


# --- a full disk, a kill --------------------------------------------------------------------


@contextlib.contextmanager
def small_disk(where: Path, pages: int) -> Iterator[Path]:
    """``where`` on a real file system of ``pages`` 4 KiB pages: a tmpfs (needs root and mount(2);
    the test is skipped where the sandbox has neither)."""
    where.mkdir()
    mounted = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", f"size={4 * pages}k", "tmpfs", str(where)], capture_output=True
    )
    if mounted.returncode:
        pytest.skip(f"cannot mount a tmpfs here: {mounted.stderr.decode().strip()}")
    try:
        yield where
    finally:
        subprocess.run(["umount", "--lazy", str(where)], check=True)  # a failure's traceback holds files open


@pytest.fixture
def full_disk(tmp_path: Path) -> Iterator[Path]:
    """A real folder on a full file system: a one-page tmpfs whose page a hidden file holds."""
    with small_disk(tmp_path / "full", 1) as where:
        (where / ".filler").write_bytes(b"x" * 4096)
        yield where


FULL_DISK = {
    "generate": ["generate", "--out", "{OUT}", "--groups", "4B-2D-Uni", "--per-group", "2", "--quiet"],
    "render": ["render", "{DATA}", "--out", "{OUT}", "--quiet"],
    "sheet": ["sheet", "{DATA}", "--out", "{OUT}"],
    "shards": ["shards", "{DATA}", "--out", "{OUT}", "--quiet"],
    "train": [
        "train",
        "--data",
        "{DATA}",
        "--out",
        "{OUT}",
        "--model",
        "towernet-s",
        "--size",
        "16",
        "--quiet",
    ],
    "experiment": ["experiment", "general", "--data", "{DATA}", "--out", "{OUT}", "--size", "16", "--quiet"],
    "score": ["score", "--predictions", "{PREDICTIONS}", "--data", "{DATA}", "--out", "{OUT}", "--quiet"],
}


@pytest.mark.parametrize("name", FULL_DISK)
def test_a_full_disk_is_one_line_naming_the_path_and_leaves_no_temp_file(
    name: str, inputs: dict[str, str], full_disk: Path, capsys
) -> None:
    values = {**inputs, "{OUT}": str(full_disk / "out")}
    argv = [values.get(a, a) for a in FULL_DISK[name]]
    code, err = run_main(argv, capsys)
    one_line(code, err, name)
    assert f"error: {full_disk / 'out'}" in err and "No space left on device" in err
    left = [p for p in tree(full_disk) if p != ".filler"]
    assert not [p for p in left if p.endswith(".tmp")], left


def test_temp_files_a_kill_left_in_a_run_folder_are_swept_on_resume(
    data: Path, tmp_path: Path, capsys
) -> None:
    run = tmp_path / "run"
    argv = ["train", "--data", str(data), "--out", str(run), "--model", "towernet-s", "--size", "16"]
    code, err = run_main([*argv, "--epochs", "1", "--quiet"], capsys)
    assert code == 0, err
    gone = subprocess.Popen(["true"])
    gone.wait()
    live = subprocess.Popen(["cat"], stdin=subprocess.PIPE)
    try:
        for name in ("predictions.csv", "last.pt", "fall-masks.png"):
            (run / f".{name}.{gone.pid}.tmp").write_bytes(b"half")
        (run / f".metrics.csv.{live.pid}.tmp").write_bytes(b"being written")
        (run / f".mine.{gone.pid}.tmp").write_bytes(b"not teeter's")
        code, err = run_main([*argv, "--epochs", "2", "--resume", "--quiet"], capsys)
        assert code == 0, err
        assert [p for p in tree(run) if p.endswith(".tmp")] == [
            f".metrics.csv.{live.pid}.tmp",
            f".mine.{gone.pid}.tmp",
        ]
    finally:
        live.stdin.close()
        live.wait()


def test_a_temp_shard_a_kill_left_is_swept_by_the_next_run(data: Path, tmp_path: Path, capsys) -> None:
    out = tmp_path / "shards"
    out.mkdir()
    (out / ".shard-000007.tar.tmp").write_bytes(b"")
    code, err = run_main(["shards", str(data), "--out", str(out), "--per-shard", "8", "--quiet"], capsys)
    assert code == 0, err
    assert tree(out) == ["shard-000000.tar", "shard-000001.tar", "shards.json"]


# --- every setting checked before any work --------------------------------------------------


@pytest.mark.parametrize(
    ("command", "extra", "named"),
    [
        ("experiment intra", ["--size", "3"], "--size must be 16 to 1024 px, got 3"),
        ("experiment general", ["--model", "nosuch"], "argument --model: invalid choice: 'nosuch'"),
        ("experiment cross", ["--model", "lenet", "--target", "mask"], "--target mask needs a fall-mask"),
        ("experiment all", ["--device", "tpu"], "--device must be auto, cpu, cuda"),
        ("experiment pilot", ["--pilot-models", "towernet-s,nosuch"], "unknown model 'nosuch'"),
        ("experiment intra", ["--pretrained", "{FILE}"], "towernet has no ImageNet weights"),
        ("train", ["--pretrained", "{FILE}"], "towernet has no ImageNet weights; --pretrained works with"),
    ],
)
def test_settings_are_refused_before_the_dataset_is_read(
    command: str, extra: list[str], named: str, data: Path, tmp_path: Path, capsys
) -> None:
    """The dataset here fails its checksums: a refusal naming the setting, not the data, shows the
    setting was checked before any work."""
    copy = flipped_copy(data, tmp_path)
    weights = tmp_path / "weights.pth"
    torch.save({}, weights)
    out = tmp_path / "out"
    argv = [*command.split(), "--data", str(copy), "--out", str(out), "--quiet"]
    code, err = run_main([*argv, *(str(weights) if a == "{FILE}" else a for a in extra)], capsys)
    one_line(code, err, " ".join(extra))
    assert named in err
    assert not out.exists()


NO_GPU = pytest.mark.skipif(torch.cuda.is_available(), reason="a CUDA GPU is visible")


@pytest.mark.parametrize(
    ("extra", "named"),
    [
        pytest.param(
            ["--device", "cuda"], "--device cuda asked for but no CUDA GPU is visible", marks=NO_GPU
        ),
        (["--pretrained", "{FILE}"], "towernet has no ImageNet weights"),
        (["--device", "tpu"], "--device must be auto, cpu, cuda"),
        pytest.param(
            ["--preset", "photo", "--device", "cuda", "--photos", "{PHOTOS}"],
            "no CUDA GPU is visible",
            marks=NO_GPU,
        ),
    ],
)
def test_reproduce_refuses_a_setting_before_generating_any_data(
    extra: list[str], named: str, inputs: dict[str, str], tmp_path: Path, capsys
) -> None:
    weights = tmp_path / "weights.pth"
    torch.save({}, weights)
    values = {"{FILE}": str(weights), "{PHOTOS}": inputs["{PHOTOS}"]}
    out = tmp_path / "out"
    code, err = run_main(
        ["reproduce", "--out", str(out), "--quiet", *(values.get(a, a) for a in extra)], capsys
    )
    one_line(code, err, " ".join(extra))
    assert named in err
    assert not out.exists()


def test_temp_files_a_kill_left_in_a_dataset_are_swept_by_the_rerun(tmp_path: Path, capsys) -> None:
    out = tmp_path / "ds"
    argv = ["generate", "--out", str(out), "--groups", "4B-2D-Uni", "--per-group", "2", "--size", "32"]
    code, err = run_main([*argv, "--nudges", "0", "--quiet"], capsys)
    assert code == 0, err
    before, index = tree(out), (out / "index.parquet").read_bytes()
    gone = subprocess.Popen(["true"])
    gone.wait()
    left = [
        f".index.parquet.{gone.pid}.tmp",
        f"work/.4B-2D-Uni.jsonl.{gone.pid}.tmp",
        f"images/4B-2D-Uni/.4B-2D-Uni-000001.png.{gone.pid}.tmp",
        f"fall_masks/4B-2D-Uni/.4B-2D-Uni-000000.png.{gone.pid}.tmp",
    ]
    for rel in left:
        (out / rel).write_bytes(b"half")
    code, err = run_main([*argv, "--nudges", "0", "--quiet"], capsys)
    assert code == 0, err
    assert tree(out) == before and (out / "index.parquet").read_bytes() == index


def test_a_disk_that_fills_while_a_checkpoint_is_saved_is_one_line_naming_it(
    data: Path, tmp_path: Path, capsys
) -> None:
    """Three pages: config.json and splits.json take two, the first checkpoint outgrows the third
    (torch reports that as a RuntimeError; the OSError behind it is what is named)."""
    with small_disk(tmp_path / "small", 3) as where:
        run = where / "run"
        argv = ["train", "--data", str(data), "--out", str(run), "--model", "towernet-s", "--size", "16"]
        code, err = run_main([*argv, "--epochs", "1", "--quiet"], capsys)
        one_line(code, err, "checkpoint")
        assert f"error: {run / 'best.pt'}: No space left on device" in err
        assert tree(run) == ["config.json", "splits.json"]
