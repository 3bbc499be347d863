"""Scoring real photos (teeter.experiments.real, `teeter experiment real`) on a tiny folder of teeter's own
pictures with made-up labels and made-up people's and VLMs' answers, through the shipped `paper`
model; the one picture preprocessing (teeter.rendering.pictures); and every bad photo folder.

The shared photos (../shared/real/lerer-photos) are not needed here; docs/real.md reports them."""

from __future__ import annotations

import json
import os
import shutil
import warnings
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from PIL import Image

from teeter import cli
from teeter.data.dataset import GenerateConfig, generate, load_index
from teeter.experiments.photo_folder import PhotoError, load_photos
from teeter.experiments.real import evaluate_photos
from teeter.learn.training import SizeWarning, predict_images
from teeter.rendering.pictures import decode

NAMES = [f"t{i}.png" for i in range(1, 9)]
FALLS = [1, 1, 1, 0, 0, 0, 0, 1]
"""Made-up labels. The model says falls, falls, falls, falls, stands x 4 (the fixture picks the
pictures so), so it is right on 1-3 and 5-7 and wrong on t4 and t8: 6 of 8."""
NAN = float("nan")
PEOPLE = {
    "p0": [1, 1, 1, 0, 0, 0, 0, 0],
    "p1": [1, 1, 0, 0, 0, 1, 0, 1],
    "p2": [1, 0, 1, 1, 0, 0, NAN, 0],
}
"""Fractions who said falls: 1, 2/3, 2/3, 1/3, 0, 1/3, 0 (of 2), 1/3; majority 1,1,1,0,0,0,0,0.
Right: p0 7/8, p1 6/8, p2 4/8 (its blank on t7 is not correct; 4 of its 7 answers)."""
VLMS = {"always-falls": [1] * 8, "gappy": [1, NAN, 1, 0, 1, 0, 0, 1]}


@pytest.fixture(scope="module")
def pictures(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """teeter's own 64 px pictures: four the shipped `paper` model judges to fall (14 blocks) and
    four it judges to stand (4 blocks), as t1..t8 in that order."""
    data = tmp_path_factory.mktemp("real-data")
    config = GenerateConfig(groups=("4B-2D-Uni", "14B-3D-Uni"), per_group=4, size=64, nudges=0)
    generate(data, config, workers=1, progress=False)
    paths = [data / p for p in load_index(data)["image"]]
    p = np.array([r["p_fall"] for r in predict_images("paper", [str(x) for x in paths])])
    falls = [x for x, q in zip(paths, p) if q >= 0.5]
    stands = [x for x, q in zip(paths, p) if q < 0.5]
    assert len(falls) >= 4 and len(stands) >= 4, f"paper's p_fall on the fixture: {p}"
    return dict(zip(NAMES, falls[:4] + stands[:4]))


def make_folder(root: Path, pictures: dict[str, Path], *, sub: bool = True, refs: bool = True) -> Path:
    root.mkdir(parents=True, exist_ok=True)
    where = root / "images" if sub else root
    where.mkdir(exist_ok=True)
    for name, src in pictures.items():
        shutil.copy(src, where / name)
    pd.DataFrame({"image": NAMES, "falls": FALLS}).to_csv(root / "labels.csv", index=False)
    if refs:
        pd.DataFrame({"image": NAMES, **PEOPLE}).to_csv(root / "humans.csv", index=False)
        pd.DataFrame({"image": NAMES, **VLMS}).to_csv(root / "vlms.csv", index=False)
    return root


@pytest.fixture(scope="module")
def scored(pictures: dict[str, Path], tmp_path_factory: pytest.TempPathFactory) -> tuple[dict, Path]:
    root = tmp_path_factory.mktemp("real")
    folder = make_folder(root / "photos", pictures)
    return evaluate_photos("paper", folder, root / "out", command="test"), root / "out"


@pytest.mark.slow
def test_the_model_s_accuracy_ci_and_kappa_are_the_hand_worked_ones(scored) -> None:
    res, _ = scored
    assert res["n"] == 8 and res["accuracy"] == 0.75
    # Wilson, 6 of 8, z = 1.95996: centre (0.75 + z^2/16) / (1 + z^2/8) = 0.66890, half 0.25963
    assert res["ci95"] == pytest.approx([0.40928, 0.92852], abs=1e-5)
    assert res["balanced_accuracy"] == 0.75  # 3 of 4 falls, 3 of 4 stands
    assert res["confusion"] == {"tp": 3, "fp": 1, "tn": 3, "fn": 1}
    # model 1,1,1,1,0,0,0,0 against majority 1,1,1,0,0,0,0,0: p_o 7/8, p_e 1/2 -> 0.75
    assert res["kappa_human_majority"] == pytest.approx(0.75)
    p = np.array([r["p_fall"] for r in res["photos"]])
    assert [r["image"] for r in res["photos"]] == NAMES and (p[:4] >= 0.5).all() and (p[4:] < 0.5).all()
    falls = np.array([1, 1, 1, 0, 0, 1, 0, 1]) + np.array([1, 1, 0, 0, 0, 0, 0, 0])  # p0 + p1 said falls
    fraction = (falls + np.array([1, 0, 1, 1, 0, 0, 0, 0])) / np.array([3, 3, 3, 3, 3, 3, 2, 3])
    assert [r["human_fraction"] for r in res["photos"]] == pytest.approx(fraction)
    corr = res["human_fraction_correlation"]
    assert corr["n"] == 8 and corr["pearson_r"] == pytest.approx(np.corrcoef(p, fraction)[0, 1])


def test_every_reference_judge_is_scored_over_every_photo(scored) -> None:
    judges = scored[0]["judges"]
    assert list(judges) == ["model", "average person", "human majority", "always-falls", "gappy"]
    avg = judges["average person"]
    assert avg["accuracy"] == pytest.approx(17 / 24) and avg["range"] == [0.5, 0.875] and avg["people"] == 3
    assert avg["answered"] == 23
    majority = judges["human majority"]
    assert majority["accuracy"] == 0.875 and majority["kappa_human_majority"] == 1.0
    always = judges["always-falls"]
    assert always["accuracy"] == 0.5 and always["kappa_human_majority"] == 0.0
    gappy = judges["gappy"]
    assert (gappy["correct"], gappy["answered"], gappy["n"]) == (6, 7, 8)
    assert gappy["accuracy"] == 0.75 and gappy["accuracy_answered"] == pytest.approx(6 / 7)
    assert gappy["ci95"] == pytest.approx([0.40928, 0.92852], abs=1e-5)


def test_the_report_results_and_gallery_are_written(scored) -> None:
    res, out = scored
    assert sorted(p.name for p in out.iterdir()) == [
        "gallery_right.png",
        "gallery_wrong.png",
        "predictions.csv",
        "report.html",
        "report.md",
        "results.json",
    ]
    assert json.loads((out / "results.json").read_text())["accuracy"] == 0.75
    assert {g["image"] for g in res["gallery"]["wrong"]} == {"t4.png", "t8.png"}
    assert len(res["gallery"]["right"]) == 6
    wrong = res["gallery"]["wrong"]
    assert abs(wrong[0]["p_fall"] - 0.5) >= abs(wrong[1]["p_fall"] - 0.5)  # most confident first
    md = (out / "report.md").read_text()
    assert "| **model** | 75.0 | 40.9–92.9 | 8 | 8 | 0.75 |" in md
    assert "| average person | 70.8 (per person 50.0–87.5, 3 people) |" in md
    assert "| gappy | 75.0 | 40.9–92.9 | 8 | 7 |" in md
    assert "Lerer, Gross and Fergus" in md and "Schulze Buschoff" in md
    assert "centred square" in md and res["model_record"]["sha256"] in md
    page = (out / "report.html").read_text()
    assert page.count("data:image/png;base64,") == 2 and "<td><b>model</b></td>" in page
    rec = res["model_record"]
    assert rec["name"] == "paper" and rec["shipped"] and rec["size"] == 64 and len(rec["sha256"]) == 64
    assert res["preprocessing"]["own_sizes"] == {"64x64": 8} and res["versions"]["teeter"]
    assert res["parameters"]["model"] == "paper" and res["parameters"]["size"] == 64
    csv = pd.read_csv(out / "predictions.csv")
    assert list(csv["correct"]) == [1, 1, 1, 0, 1, 1, 1, 0]


def test_images_beside_the_labels_and_no_reference_answers(pictures, tmp_path: Path) -> None:
    folder = make_folder(tmp_path / "flat", pictures, sub=False, refs=False)
    res = evaluate_photos("paper", folder, tmp_path / "out", gallery=1)
    assert res["accuracy"] == 0.75 and list(res["judges"]) == ["model"]
    assert res["kappa_human_majority"] is None and res["human_fraction_correlation"] is None
    assert len(res["gallery"]["wrong"]) == 1 and len(res["gallery"]["right"]) == 1
    assert "average person" not in (tmp_path / "out" / "report.md").read_text()
    assert (tmp_path / "out" / "gallery_wrong.png").exists()
    evaluate_photos("paper", folder, tmp_path / "out", gallery=0)  # again, into the same folder
    assert (
        not (tmp_path / "out" / "gallery_wrong.png").exists()
        and not (tmp_path / "out" / "gallery_right.png").exists()
    )
    assert "## Gallery" not in (tmp_path / "out" / "report.md").read_text()


def test_the_command_line_prints_the_accuracy_and_the_files(pictures, tmp_path: Path, capsys) -> None:
    folder = make_folder(tmp_path / "photos", pictures)
    argv = ["experiment", "real", "--model", "paper", "--photos", str(folder), "--out", str(tmp_path / "o")]
    assert cli.main(argv) == 0
    printed = capsys.readouterr().out
    assert "paper: 75.0% of 8 photos (95% CI 40.9-92.9)" in printed and "human majority: 87.5%" in printed
    saved = json.loads((tmp_path / "o" / "results.json").read_text())
    assert saved["command"] == "teeter " + " ".join(argv)


# --- any size, any aspect, any colour mode ------------------------------------------------------


def test_photos_of_any_shape_and_mode_reach_the_model_as_predict_prepares_them(
    pictures, tmp_path: Path
) -> None:
    src = Image.open(pictures["t1.png"]).convert("RGB")
    wide = Image.new("RGB", (96, 64), (0, 0, 0))
    wide.paste(src, (16, 0))  # centred: the crop gives back the original
    tall = Image.new("RGB", (64, 80), (255, 0, 0))
    tall.paste(src, (0, 8))
    for name, im in (("wide.png", wide), ("tall.png", tall), ("rgba.png", src.convert("RGBA"))):
        im.save(tmp_path / name)
    src.convert("L").save(tmp_path / "grey.png")
    names = ["wide.png", "tall.png", "rgba.png", "grey.png"]
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", SizeWarning)
        rows = predict_images("paper", [str(pictures["t1.png"]), *(str(tmp_path / n) for n in names)])
    assert sum(issubclass(w.category, SizeWarning) for w in caught) == 1
    assert rows[1]["p_fall"] == rows[2]["p_fall"] == rows[3]["p_fall"] == rows[0]["p_fall"]
    assert 0 <= rows[4]["p_fall"] <= 1
    assert (decode(tmp_path / "wide.png", None)[0] == np.asarray(src).transpose(2, 0, 1)).all()
    grey = decode(tmp_path / "grey.png", 32)[0]
    assert grey.shape == (3, 32, 32) and (grey[0] == grey[1]).all() and (grey[1] == grey[2]).all()
    clear = Image.new("RGBA", (10, 20), (0, 0, 0, 0))
    clear.save(tmp_path / "clear.png")
    array, own = decode(tmp_path / "clear.png", None)
    assert own == (10, 20) and array.shape == (3, 10, 10) and (array == 255).all()  # over white


# --- bad photo folders ----------------------------------------------------------------------------


def _bad(folder: Path, out: Path, capsys, *extra: str) -> str:
    argv = ["experiment", "real", "--model", "paper", "--photos", str(folder), "--out", str(out), *extra]
    assert cli.main(argv) == 2
    captured = capsys.readouterr()
    assert captured.out == "" and captured.err.count("\n") == 1 and "Traceback" not in captured.err
    assert not out.exists() or out.is_file()
    return captured.err


def test_every_bad_photo_folder_is_one_line_exit_2_and_writes_nothing(
    pictures, tmp_path: Path, capsys
) -> None:
    def fresh(name: str) -> Path:
        return make_folder(tmp_path / name, pictures)

    out = tmp_path / "out"
    assert "does not exist" in _bad(tmp_path / "nowhere", out, capsys)
    (tmp_path / "empty").mkdir()
    assert "is empty" in _bad(tmp_path / "empty", out, capsys)
    f = fresh("nolabels")
    (f / "labels.csv").unlink()
    assert "has no labels.csv" in _bad(f, out, capsys)
    f = fresh("missing")
    (f / "images" / "t3.png").unlink()
    err = _bad(f, out, capsys)
    assert "1 of the 8 photos named in" in err and "(the first: t3.png)" in err
    labels = {
        "image,falls\nt1.png,1\nt2.png,2\n": "falls must be 0 or 1 (1 = the tower fell), got '2' for t2.png",
        "image,falls\nt1.png,1\nt2.png,\n": "falls must be 0 or 1",
        "image,stable\nt1.png,1\n": "needs the columns image,falls",
        "image,falls\n": "lists no photos",
        "image,falls\nt1.png,1\nt1.png,0\n": "t1.png appears more than once",
    }
    for i, (text, expected) in enumerate(labels.items()):
        f = fresh(f"labels{i}")
        (f / "labels.csv").write_text(text)
        assert expected in _bad(f, out, capsys), text
    f = fresh("unknown")
    pd.DataFrame({"image": [*NAMES, "t9.png"], "p0": [1] * 9}).to_csv(f / "humans.csv", index=False)
    assert "humans.csv names 1 photos that labels.csv does not (the first: t9.png)" in _bad(f, out, capsys)
    f = fresh("short")
    pd.DataFrame({"image": NAMES[:7], "gpt": [1] * 7}).to_csv(f / "vlms.csv", index=False)
    assert "vlms.csv has no row for 1 photos" in _bad(f, out, capsys)
    f = fresh("yes")
    pd.DataFrame({"image": NAMES, "p0": ["yes"] + ["1"] * 7}).to_csv(f / "humans.csv", index=False)
    assert "the answer of p0 for t1.png is 'yes'" in _bad(f, out, capsys)
    f = fresh("broken")
    (f / "images" / "t2.png").write_bytes(b"not a picture")
    assert "cannot read image" in _bad(f, out, capsys)
    (tmp_path / "afile").write_text("mine")
    err = _bad(fresh("good"), tmp_path / "afile", capsys)
    assert "--out" in err and "is a file" in err and (tmp_path / "afile").read_text() == "mine"
    assert "--gallery" in _bad(fresh("g"), out, capsys, "--gallery", "-1")
    assert "--device must be auto, cpu" in _bad(fresh("d"), out, capsys, "--device", "tpu")
    assert "no shipped model of that name" in _bad(fresh("m"), out, capsys, "--model", "papr")


def test_a_folder_is_checked_before_the_model_is_loaded(pictures, tmp_path: Path) -> None:
    """load_photos alone (torch-free) finds the problem and names what is valid."""
    folder = make_folder(tmp_path / "p", pictures)
    assert load_photos(folder).humans.shape == (8, 3)
    (folder / "labels.csv").write_text("image,falls\nt1.png,true\n")
    with pytest.raises(PhotoError, match="falls must be 0 or 1"):
        load_photos(folder)


SHARED = Path(
    os.environ.get("TEETER_REAL_PHOTOS")
    or Path(__file__).resolve().parents[1] / ".." / "shared" / "real" / "lerer-photos"
)
"""The shared photo folder: ../shared/real/lerer-photos from the project root, or $TEETER_REAL_PHOTOS."""


@pytest.mark.skipif(
    not (SHARED / "labels.csv").exists(),
    reason=f"needs the shared photo folder {SHARED} (../shared/real/lerer-photos from the project root, "
    "or set TEETER_REAL_PHOTOS)",
)
def test_the_shared_photos_give_the_figures_of_their_readme(tmp_path: Path) -> None:
    """The reference rows equal the table in the shared folder's README.md, to its precision."""
    judges = evaluate_photos("paper", SHARED, tmp_path / "out", gallery=0)["judges"]
    assert round(100 * judges["average person"]["accuracy"], 1) == 65.6
    assert [round(100 * x) for x in judges["average person"]["range"]] == [54, 75]
    expected = {"human majority": 73, "gpt-4v": 60, "claude-3-opus": 58, "llama-adapter-v2": 49}
    expected |= {"otter": 50, "fuyu-8b": 45}
    assert {k: round(100 * judges[k]["accuracy"], 1) for k in expected} == expected
    assert judges["fuyu-8b"]["answered"] == 99 and judges["average person"]["people"] == 107
