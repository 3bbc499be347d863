"""``teeter export --format hf``: a dataset folder that ``datasets`` loads and ``mlcroissant`` checks."""

from __future__ import annotations

import hashlib
import json
import shutil
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest

from teeter.data.dataset import load_card, load_index

pytestmark = pytest.mark.slow  # every test reads a dataset generated once for the module (9 s)


def teeter(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "teeter", *args], capture_output=True, text=True)


@pytest.fixture(scope="module")
def exported(data: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("export") / "hf"
    done = teeter("export", str(data), "--format", "hf", "--out", str(out))
    assert done.returncode == 0, done.stderr
    assert str(out) in done.stdout
    return out


def tree(folder: Path) -> list[str]:
    return sorted(str(p.relative_to(folder)) for p in folder.rglob("*"))


def test_load_dataset_gives_the_index_rows_labels_and_pictures_by_split(data: Path, exported: Path) -> None:
    datasets = pytest.importorskip("datasets", reason="the hf extra (datasets) is not installed")
    index = load_index(data)
    loaded = datasets.load_dataset(str(exported))
    assert sorted(loaded) == sorted(index["split"].unique())
    for split, ds in loaded.items():
        want = index[index["split"] == split].set_index("scene_id")
        got = ds.to_pandas().set_index("scene_id")
        assert len(ds) == len(want)
        assert sorted(got.index) == sorted(want.index)
        assert (got["stable"] == want.loc[got.index, "stable"]).all()
        assert (got["group"] == want.loc[got.index, "group"]).all()
        assert list(ds.features) == list(index.columns)
    features = loaded["train"].features
    assert isinstance(features["image"], datasets.Image)
    assert features["stable"].dtype == "bool" and features["n_blocks"].dtype == "int64"
    assert features["margin"].dtype == "float64"
    assert features["critical_stack"].feature.dtype == "int64"
    row = loaded["test"][0]
    picture = (data / index.set_index("scene_id").loc[row["scene_id"], "image"]).read_bytes()
    assert row["image"].size == (load_card(data)["parameters"]["size"],) * 2
    raw = loaded["test"].cast_column("image", datasets.Image(decode=False))[0]["image"]
    assert raw["bytes"] == picture
    assert json.loads(row["scene"]) == json.loads(index.set_index("scene_id").loc[row["scene_id"], "scene"])


def test_the_parquet_files_alone_load_with_the_image_feature(data: Path, exported: Path) -> None:
    datasets = pytest.importorskip("datasets", reason="the hf extra (datasets) is not installed")
    files = {s: str(exported / "data" / f"{s}-00000-of-00001.parquet") for s in ("train", "test")}
    loaded = datasets.load_dataset("parquet", data_files=files)
    assert isinstance(loaded["train"].features["image"], datasets.Image)
    counts = load_index(data)["split"].value_counts()
    assert {s: len(d) for s, d in loaded.items()} == {s: int(counts[s]) for s in files}


def test_the_card_states_licence_task_size_citation_and_the_command(data: Path, exported: Path) -> None:
    text = (exported / "README.md").read_text()
    assert text.startswith("---\n")
    yaml = pytest.importorskip("yaml", reason="PyYAML (a dependency of datasets) is not installed")
    meta = yaml.safe_load(text.split("---\n")[1])
    assert meta["license"] == "cc-by-4.0"
    assert meta["task_categories"] == ["image-classification"]
    assert meta["size_categories"] == ["n<1K"]
    splits = {s["name"]: s["num_examples"] for s in meta["dataset_info"]["splits"]}
    assert splits == load_index(data)["split"].value_counts().to_dict()
    assert load_card(data)["command"] in text
    assert "arXiv:1604.00066" in text and "Leonardis" in text


def test_the_croissant_file_validates_and_reads_every_scene(data: Path, exported: Path) -> None:
    mlc = pytest.importorskip("mlcroissant", reason="the hf extra (mlcroissant) is not installed")
    path = exported / "croissant.json"
    dataset = mlc.Dataset(jsonld=path)  # raises ValidationError on any error
    assert dataset.metadata.name == load_card(data)["name"]
    records = pd.DataFrame(list(dataset.records("scenes")))
    index = load_index(data)
    assert len(records) == len(index)
    ids = records["scenes/scene_id"].map(bytes.decode)
    assert sorted(ids) == sorted(index["scene_id"])
    stable = dict(zip(ids, records["scenes/stable"]))
    assert all(stable[s] == v for s, v in zip(index["scene_id"], index["stable"]))
    for entry in json.loads(path.read_text())["distribution"]:
        if entry["@type"] == "cr:FileObject":
            digest = hashlib.sha256((exported / entry["contentUrl"]).read_bytes()).hexdigest()
            assert digest == entry["sha256"]


def test_license_and_name_reach_the_card(data: Path, tmp_path: Path) -> None:
    out = tmp_path / "hf"
    argv = ["export", str(data), "--format", "hf", "--out", str(out), "--license", "mit", "--name", "towers"]
    done = teeter(*argv)
    assert done.returncode == 0, done.stderr
    assert '\nlicense: "mit"\n' in (out / "README.md").read_text()
    croissant = json.loads((out / "croissant.json").read_text())
    assert croissant["name"] == "towers" and croissant["license"].endswith("/mit.html")


@pytest.mark.parametrize("case", ["non-empty out", "unknown format", "not a dataset", "out inside data"])
def test_bad_input_is_one_line_exit_2_and_nothing_is_written(data: Path, tmp_path: Path, case: str) -> None:
    (tmp_path / "full").mkdir()
    (tmp_path / "full" / "mine.txt").write_text("mine")
    (tmp_path / "plain").mkdir()
    source, fmt, out = str(data), "hf", str(tmp_path / "new")
    if case == "non-empty out":
        out = str(tmp_path / "full")
    elif case == "unknown format":
        fmt = "csv"
    elif case == "not a dataset":
        source = str(tmp_path / "plain")
    before = tree(tmp_path), tree(data)
    if case == "out inside data":
        copy = tmp_path / "copy"
        shutil.copytree(data, copy)
        source, out = str(copy), str(copy / "hf")
        before = tree(tmp_path), tree(data)
    done = teeter("export", source, "--format", fmt, "--out", out)
    assert done.returncode == 2, done.stderr
    assert done.stderr.count("\n") == 1 and done.stderr.startswith("teeter export: error: ")
    assert "Traceback" not in done.stderr
    assert (tree(tmp_path), tree(data)) == before
    assert (tmp_path / "full" / "mine.txt").read_text() == "mine"


def test_a_picture_that_fails_its_digest_leaves_no_export_and_no_temp(data: Path, tmp_path: Path) -> None:
    copy = tmp_path / "copy"
    shutil.copytree(data, copy)
    first = load_index(copy)["image"].iloc[0]
    picture = copy / first
    picture.write_bytes(picture.read_bytes()[:-1] + b"\0")  # same size, other bytes: only the digest tells
    before = tree(tmp_path)
    done = teeter("export", str(copy), "--format", "hf", "--out", str(tmp_path / "hf"))
    assert done.returncode == 2, done.stderr
    assert first in done.stderr and done.stderr.count("\n") == 1
    assert tree(tmp_path) == before
