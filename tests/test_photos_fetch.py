"""`teeter photos fetch`: the 100 real photos downloaded from a copy of the upstream repository's
layout, checked against the shipped manifest, and laid out byte for byte as the shared folder.

Offline: the upstream layout is rebuilt in a temporary folder from the shared photo folder
(../shared/real/lerer-photos from the project root, or $TEETER_REAL_PHOTOS; the tests that need
it skip where it is absent). Its photos are upstream's bytes; its answer files are written here in
upstream's format but cannot be upstream's bytes (upstream's hold two other experiments), so
those tests use the shipped manifest with the digests of these three inputs (the two answer files
and the licence) replaced: the photos' digests and those of labels.csv, humans.csv and vlms.csv
stay the shipped ones. With a checkout of lsbuschoff/multimodal at the pinned commit in
$TEETER_PHOTOS_UPSTREAM, the last test fetches from it with the shipped manifest unchanged."""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest

from teeter.experiments.photo_folder import load_photos
from teeter.experiments.photos import MANIFEST, VLM_NAMES
from teeter.learn.checkpoints import shipped

SHARED = Path(
    os.environ.get("TEETER_REAL_PHOTOS")
    or Path(__file__).resolve().parents[1] / ".." / "shared" / "real" / "lerer-photos"
)
needs_shared = pytest.mark.skipif(
    not (SHARED / "labels.csv").exists(),
    reason=f"needs the shared photo folder {SHARED} (../shared/real/lerer-photos from the project root, "
    "or set TEETER_REAL_PHOTOS)",
)
READ = ("labels.csv", "humans.csv", "vlms.csv")
"""The CSV files teeter reads (the pictures besides)."""


def digest(path: Path) -> dict[str, int | str]:
    data = path.read_bytes()
    return {"sha256": hashlib.sha256(data).hexdigest(), "bytes": len(data)}


def fetch(*args: str | Path, cwd: Path | None = None) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "teeter", "photos", "fetch", *map(str, args), "--quiet"],
        capture_output=True,
        text=True,
        cwd=cwd,
    )


def refused(done: subprocess.CompletedProcess[str]) -> str:
    """The one error line of a run that must have failed with exit status 2."""
    assert done.returncode == 2, (done.returncode, done.stderr)
    assert done.stderr.count("\n") == 1 and "Traceback" not in done.stderr, done.stderr
    return done.stderr


def upstream_layout(folder: Path) -> Path:
    """The shared folder's files laid out and formatted as upstream's: the photos under
    eval/images/lerer100, labels and VLM answers as experiment 3 of data/LERER_RESULTS_NEW.csv
    (with an experiment 1 of colour answers before it, to be left out), the people's answers as
    data/tower_human_data.csv (0.0/1.0, one row per photo in experiment 3's order)."""
    images = folder / "eval" / "images" / "lerer100"
    shutil.copytree(SHARED / "images", images)
    labels = pd.read_csv(SHARED / "labels.csv")
    vlms = pd.read_csv(SHARED / "vlms.csv", dtype=str, keep_default_na=False)
    ids = labels["image"].str.removesuffix(".png")
    stability = pd.DataFrame({"Image": ids, "Experiment": 3, "GT": labels["falls"]})
    for up, ours in VLM_NAMES.items():
        stability[up] = vlms[ours]
    colour = stability.assign(Experiment=1, **{c: "White" for c in ["GT", *VLM_NAMES]})
    (folder / "data").mkdir()
    pd.concat([colour, stability]).to_csv(folder / "data" / "LERER_RESULTS_NEW.csv", index=False)
    people = pd.read_csv(SHARED / "humans.csv").drop(columns="image").astype(float)
    people.columns = [str(int(c[1:])) for c in people.columns]
    people.to_csv(folder / "data" / "tower_human_data.csv")
    (folder / "LICENSE").write_text("MIT License (a stand-in for upstream's)\n")
    return folder


@pytest.fixture(scope="module")
def upstream(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """(the rebuilt upstream folder, the shipped manifest with its three rebuilt inputs' digests)."""
    if not (SHARED / "labels.csv").exists():
        pytest.skip(f"needs the shared photo folder {SHARED}")
    root = tmp_path_factory.mktemp("upstream")
    folder = upstream_layout(root / "multimodal")
    manifest = json.loads(MANIFEST.read_text())
    for rel in manifest["layout"]["answers"], manifest["layout"]["humans"], manifest["layout"]["licence"]:
        manifest["inputs"][rel] = digest(folder / rel)
    manifest["outputs"]["LICENSE"] = digest(folder / "LICENSE")
    (root / "manifest.json").write_text(json.dumps(manifest))
    return folder, root / "manifest.json"


@pytest.fixture(scope="module")
def fetched(upstream: tuple[Path, Path], tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder, manifest = upstream
    out = tmp_path_factory.mktemp("fetched") / "photos"
    done = fetch("--out", out, "--url", folder.as_uri(), "--manifest", manifest)
    assert done.returncode == 0, done.stderr
    assert done.stdout.startswith("100 photos") and str(out) in done.stdout
    return out


def test_the_shipped_manifest_pins_a_commit_and_copies_each_photo_unchanged() -> None:
    m = json.loads(MANIFEST.read_text())
    assert len(m["commit"]) == 40 and m["url"].endswith(f"/{m['repository']}/{m['commit']}")
    images = m["layout"]["images"] + "/"
    photos = {p.removeprefix(images): d for p, d in m["inputs"].items() if p.startswith(images)}
    assert len(photos) == 100
    assert photos == {
        p.removeprefix("images/"): d for p, d in m["outputs"].items() if p.startswith("images/")
    }
    assert set(m["outputs"]) == {"LICENSE", *READ, *(f"images/{name}" for name in photos)}


@needs_shared
def test_the_shipped_manifest_holds_the_shared_folders_bytes() -> None:
    """Every file teeter reads in the shared folder is the one the manifest pins."""
    m = json.loads(MANIFEST.read_text())
    names = pd.read_csv(SHARED / "labels.csv")["image"]
    for rel in [*READ, *(f"images/{n}" for n in names)]:
        assert digest(SHARED / rel) == m["outputs"][rel], rel


def test_the_folder_made_is_the_shared_folder_byte_for_byte(fetched: Path) -> None:
    names = sorted(p.name for p in (SHARED / "images").iterdir())
    assert sorted(p.name for p in (fetched / "images").iterdir()) == names
    for rel in [*READ, *(f"images/{n}" for n in names)]:
        assert (fetched / rel).read_bytes() == (SHARED / rel).read_bytes(), rel
    assert (fetched / "LICENSE").is_file()
    assert [p.name for p in fetched.parent.iterdir()] == ["photos"]  # no temporary folder left


@pytest.mark.slow
def test_experiment_real_scores_the_fetched_folder_as_the_photo_model_was_measured(
    fetched: Path, tmp_path: Path
) -> None:
    photos = load_photos(fetched)
    assert photos.humans.shape == (100, 107) and list(photos.vlms.columns) == list(VLM_NAMES.values())
    out = tmp_path / "real"
    done = subprocess.run(
        [sys.executable, "-m", "teeter", "experiment", "real", "--model", "photo", "--photos", str(fetched)]
        + ["--out", str(out), "--device", "cpu", "--gallery", "0"],
        capture_output=True,
        text=True,
    )
    assert done.returncode == 0, done.stderr
    res = json.loads((out / "results.json").read_text())
    measured = shipped()["photo"].accuracy["photos"]
    assert (res["n"], res["accuracy"]) == (measured["n"], measured["accuracy"])


def test_a_rerun_over_the_complete_folder_downloads_nothing(
    fetched: Path, upstream: tuple[Path, Path], tmp_path: Path
) -> None:
    before = {p: p.stat().st_mtime_ns for p in fetched.rglob("*")}
    done = fetch(
        "--out", fetched, "--url", tmp_path / "no-such-source", "--manifest", upstream[1]
    )  # never read
    assert done.returncode == 0, done.stderr
    assert "already holds the 100 verified photos" in done.stdout
    assert {p: p.stat().st_mtime_ns for p in fetched.rglob("*")} == before


def copy_of(upstream: Path, where: Path) -> Path:
    return Path(shutil.copytree(upstream, where / "copy"))


@pytest.mark.parametrize("rel", ["eval/images/lerer100/42.png", "data/LERER_RESULTS_NEW.csv"])
def test_a_tampered_file_is_refused_in_one_line_and_nothing_is_made(
    rel: str, upstream: tuple[Path, Path], tmp_path: Path
) -> None:
    folder, manifest = upstream
    bad = copy_of(folder, tmp_path)
    data = bytearray((bad / rel).read_bytes())
    data[len(data) // 2] ^= 1
    (bad / rel).write_bytes(bytes(data))
    out = tmp_path / "new" / "photos"
    err = refused(fetch("--out", out, "--url", bad.as_uri(), "--manifest", manifest))
    assert f"{rel} is not the pinned file" in err and "refused, nothing written" in err
    assert not (tmp_path / "new").exists()


def test_a_missing_file_is_refused_in_one_line_and_nothing_is_made(
    upstream: tuple[Path, Path], tmp_path: Path
) -> None:
    folder, manifest = upstream
    bad = copy_of(folder, tmp_path)
    (bad / "eval" / "images" / "lerer100" / "7.png").unlink()
    out = tmp_path / "new"
    err = refused(fetch("--out", out, "--url", bad, "--manifest", manifest))
    assert "cannot download" in err and "lerer100/7.png" in err
    assert not out.exists()


def test_an_empty_folder_is_filled_and_a_folder_holding_other_files_is_left_alone(
    upstream: tuple[Path, Path], tmp_path: Path
) -> None:
    folder, manifest = upstream
    empty = tmp_path / "empty"
    empty.mkdir()
    assert fetch("--out", empty, "--url", folder, "--manifest", manifest).returncode == 0
    assert load_photos(empty).labels.shape == (100, 2)
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "notes.txt").write_text("mine")
    err = refused(fetch("--out", mine, "--url", folder, "--manifest", manifest))
    assert "is not empty and does not hold the verified photos" in err
    assert [p.name for p in mine.iterdir()] == ["notes.txt"]


def test_a_temporary_folder_a_killed_fetch_left_is_removed_by_the_next(
    upstream: tuple[Path, Path], tmp_path: Path
) -> None:
    folder, manifest = upstream
    gone = subprocess.Popen(["true"])
    gone.wait()
    left = tmp_path / f".photos.{gone.pid}.tmp"
    (left / "images").mkdir(parents=True)
    (left / "images" / "1.png").write_bytes(b"half")
    other = tmp_path / f".notes.{gone.pid}.tmp"  # not the folder being made
    other.mkdir()
    assert fetch("--out", tmp_path / "photos", "--url", folder, "--manifest", manifest).returncode == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == [other.name, "photos"]


@pytest.mark.slow
def test_without_the_default_folder_the_photo_commands_say_how_to_get_it(tmp_path: Path) -> None:
    """Run where ../shared/real/lerer-photos is not: one line naming the fetch and --photos."""
    cwd = tmp_path / "clone"
    cwd.mkdir()
    for argv in (
        ["reproduce", "--preset", "photo", "--out", "out", "--quiet"],
        ["experiment", "real", "--model", "photo", "--photos", "../shared/real/lerer-photos", "--out", "out"],
    ):
        done = subprocess.run(
            [sys.executable, "-m", "teeter", *argv], capture_output=True, text=True, cwd=cwd
        )
        err = refused(done)
        assert "../shared/real/lerer-photos does not exist" in err
        assert "teeter photos fetch --out DIR" in err and "--photos DIR" in err
    assert list(cwd.iterdir()) == []


@pytest.mark.skipif(
    not os.environ.get("TEETER_PHOTOS_UPSTREAM"),
    reason="set TEETER_PHOTOS_UPSTREAM to a checkout of lsbuschoff/multimodal at the manifest's commit",
)
@needs_shared
def test_a_checkout_of_the_pinned_commit_gives_the_shared_folder(tmp_path: Path) -> None:
    out = tmp_path / "photos"
    done = fetch("--out", out, "--url", os.environ["TEETER_PHOTOS_UPSTREAM"])
    assert done.returncode == 0, done.stderr
    for rel in [*READ, *(f"images/{p.name}" for p in (SHARED / "images").iterdir())]:
        assert (out / rel).read_bytes() == (SHARED / rel).read_bytes(), rel


def test_fetching_loads_no_torch() -> None:
    code = "import sys, teeter.experiments.photos, teeter.cli\nprint('torch' in sys.modules)\n"
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert done.stdout.strip() == "False"
