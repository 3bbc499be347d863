"""The paper's numbers as data, the experiment tables, and ``reproduce``'s results.json and report."""

from __future__ import annotations

import json
import re
import shutil
import subprocess
from dataclasses import replace
from pathlib import Path

import pytest

import teeter
from conftest import TINY_GROUPS as GROUPS
from teeter.base.report import Table, latex_table
from teeter.data.dataset import load_index
from teeter.experiments import SETUPS, ExperimentConfig, Preset, reproduce, reuse_or_run
from teeter.experiments.results import (
    PAPER_SIZE_RUNS,
    SHOWN,
    cell,
    grid_frame,
    headline,
    headline_rows,
    overview,
    tables,
)
from teeter.judge import paper
from teeter.judge.scoring import metrics
from teeter.learn.training import TrainConfig, TrainError, train, train_and_evaluate
from teeter.scene.tower import GROUP_NAMES

ROOT = Path(teeter.__file__).resolve().parents[2]

PAPER_TEX = Path(__file__).resolve().parents[2] / "shared" / "paper" / "to-fall-or-not-to-fall.tex"


# --- the paper's numbers --------------------------------------------------------------------


def _tex_rows(label: str) -> list[list[str]]:
    """Body rows of the paper table with this label, cells stripped of TeX markup."""
    tex = PAPER_TEX.read_text()
    end = tex.index(f"\\label{{{label}}}")
    start = tex.rindex("\\begin{table", 0, end)
    body = tex[start:end].split("\\midrule")[-1] if "\\midrule" in tex[start:end] else tex[start:end]
    rows = []
    for line in body.split("\\\\"):
        cells = [re.sub(r"\\bf|[{}$ ]|\\hline", "", c) for c in line.split("&")]
        cells = [c.strip() for c in cells if c.strip()]
        if cells and re.match(r"^(\d+B|Accuracy.*|Corr.*)$", cells[0].split("\n")[-1].strip()):
            rows.append([cells[0].split("\n")[-1].strip(), *cells[1:]])
    return rows


@pytest.mark.skipif(not PAPER_TEX.exists(), reason="the paper source is not beside the repository")
def test_paper_numbers_match_the_tex_source() -> None:
    cols4 = ("2D-Uni", "3D-Uni", "2D-NonUni", "3D-NonUni")
    for row in _tex_rows("tab:general"):
        assert [paper.GENERAL.cells[f"{row[0]}-{c}"] for c in cols4] == [float(v) for v in row[1:]]
    for row in _tex_rows("tab:intra_group"):
        assert [paper.INTRA.cells[f"{row[0]}-{c}"] for c in cols4[:3]] == [float(v) for v in row[1:]]
    for row in _tex_rows("tab:human_test"):
        pairs = [v.split("/") for v in row[1:]]
        for c, (h, m) in zip(cols4, pairs, strict=True):
            assert paper.HUMAN.cells[f"{row[0]}-{c}"] == float(h)
            assert paper.HUMAN_MODEL.cells[f"{row[0]}-{c}"] == float(m)
    (cross,) = _tex_rows("tab:cross_group")
    assert [float(v) for v in cross[1:]] == [69.9, 86.9] == list(paper.CROSS.cells.values())
    (corr,) = _tex_rows("tab:corr_blks")
    assert [float(v) for v in corr[1:]] == list(paper.CORR_BLOCKS.cells.values())


def test_paper_tables_cover_the_groups_they_should() -> None:
    assert set(paper.GENERAL.cells) == set(GROUP_NAMES)
    assert len(paper.INTRA.cells) == 12 and not any(g.endswith("3D-NonUni") for g in paper.INTRA.cells)
    assert round(paper.mean_over(paper.GENERAL), 1) == 84.9
    for table in paper.TABLES.values():
        assert table.source and table.label.startswith("tab:")


# --- tables ---------------------------------------------------------------------------------


# Two made-up test cells. 4B-2D-Uni: 10 towers, 8 stand; the judge says "stands" to all but one
# stable tower and to one of the two that fall -> 8 of 10 right, constant predictor 80%.
# 4B-3D-NonUni: 10 towers, 3 stand; every answer right but one falling tower judged to stand.
KNOWN = {
    "4B-2D-Uni": cell(metrics([True] * 8 + [False] * 2, [0.1] * 7 + [0.7] + [0.9, 0.2])),
    "4B-3D-NonUni": cell(metrics([True] * 3 + [False] * 7, [0.2] * 3 + [0.8] * 6 + [0.3])),
}


def test_every_cell_carries_its_trivial_judge() -> None:
    a, b = KNOWN["4B-2D-Uni"], KNOWN["4B-3D-NonUni"]
    assert (a["n"], a["accuracy"], a["stable_rate"], a["majority_accuracy"]) == (10, 0.8, 0.8, 0.8)
    assert a["balanced_accuracy"] == pytest.approx((1 / 2 + 7 / 8) / 2)  # recall of falls, of stands
    assert a["confusion"] == {"tp": 1, "fp": 1, "tn": 7, "fn": 1}
    assert (b["accuracy"], b["stable_rate"], b["majority_accuracy"]) == (0.9, 0.3, 0.7)
    assert b["balanced_accuracy"] == pytest.approx((6 / 7 + 1) / 2)
    frame = grid_frame(KNOWN, paper.GENERAL).set_index("group")
    assert list(frame.loc["4B-2D-Uni", ["stable_rate", "majority_accuracy", "above_majority"]]) == [
        80.0,
        80.0,
        0.0,
    ]
    assert frame.loc["4B-3D-NonUni", "above_majority"] == 20.0
    assert frame.loc["4B-3D-NonUni", "balanced_accuracy"] == round(100 * (6 / 7 + 1) / 2, 1) == 92.9
    grid, per_group = tables(SHOWN["general"], {"cells": KNOWN})[0]
    assert grid.rows[0][1] == "80.0 / 93.2 (-13.2)"
    assert per_group.header[6:9] == ["Stable", "Constant", "Ours - constant"]
    assert per_group.rows[0][6:10] == ["80.0", "80.0", "+0.0", "68.8"]
    assert per_group.rows[1][6:10] == ["30.0", "70.0", "+20.0", "92.9"]
    (cross,) = tables(SHOWN["cross"], {"cells": {"simple_to_complex": a, "complex_to_simple": b}})[0]
    rows = {r[0]: r[1:] for r in cross.rows}
    assert rows["Constant (%)"] == ["80.0", "70.0"] and rows["Stable (test, %)"] == ["80.0", "30.0"]
    assert rows["Ours - constant"] == ["+0.0", "+20.0"] and rows["n (test scenes)"] == ["10", "10"]


def test_the_overview_says_what_ran_the_headline_and_the_chance_level() -> None:
    results = {"general": {"cells": KNOWN}, "cross": {"cells": {"simple_to_complex": KNOWN["4B-2D-Uni"]}}}
    (mean,) = headline(SHOWN["general"], KNOWN).values()  # the paper reports both groups
    assert (mean.k, mean.n) == (2, 20) and (mean.mean, mean.majority) == pytest.approx((0.85, 0.75))
    card = {
        "parameters": {"size": 64, "balanced": False, "sampler": "paper", "camera": _camera()},
        "counts": {"scenes": 40},
        "groups": {g: {"train": 10, "test": 10} for g in KNOWN},
    }
    blocks, lines = overview(results, what="A test.", card=card, train_per_group=10)
    text = "\n".join(str(b.text) if hasattr(b, "text") else str(b) for b in blocks)
    assert "Generalization experiment, mean over 2 groups | **85.0** |" in text
    run_p = 100 * PAPER_SIZE_RUNS["paper"].accuracy["general"]["mean"]
    # n, constant, ours - constant, significance, paper, Run P
    both = paper.mean_over(paper.GENERAL, tuple(KNOWN))  # the paper's mean over the same two groups
    assert (
        f"| 20 | 75.0 | +10.0 | 0 of 2 (0 below) | {both:.1f} (these 2; all 16: 84.9) | {run_p:.1f} |" in text
    )
    assert "Cross-group experiment, simple → complex | **80.0** |" in text
    intra = {g: KNOWN["4B-2D-Uni"] for g in ("4B-2D-Uni", "4B-3D-NonUni")}  # the paper lacks 3D-NonUni
    rows = {r["what"]: r for r in headline_rows({"intra": {"cells": intra}}, PAPER_SIZE_RUNS["paper"])}
    only = rows["Intra-group experiment, mean over the 1 groups the paper also reports"]
    assert only["paper"] == paper.INTRA.cells["4B-2D-Uni"] and only["agg"].k == 1
    assert rows["Intra-group experiment, mean over 2 groups"]["paper_note"] == " (12 groups)"
    assert "the `paper` sampler" in text and "natural stable rates" in text and "pitch 35 degrees" in text
    assert "chance is 50%" not in text and "so a constant judge scores 50%" not in text
    assert (
        "training scenes per group (10 here, 500 there)" in text and PAPER_SIZE_RUNS["paper"].source in text
    )
    assert "85.4" not in text  # never the old set-up's learning curve beside this one's numbers
    calibrated = {**card, "parameters": {**card["parameters"], "sampler": "calibrated"}}
    text = "\n".join(str(getattr(b, "text", b)) for b in overview(results, what="", card=calibrated)[0])
    assert "all 16: 84.9) | 82.5 |" in text and PAPER_SIZE_RUNS["calibrated"].source in text
    assert any(
        line.startswith("Generalization experiment, mean over 2 groups: 85.0% (95% CI") for line in lines
    )
    balanced = {**card, "parameters": {"size": 64, "balanced": True}}
    text = str(overview(results, what="A test.", card=balanced, train_per_group=500)[0][0].text)
    assert "so a constant judge scores 50%" in text and "sampler not recorded" in text
    assert "camera not recorded" in text
    assert not any(
        "Why lower" in str(getattr(b, "text", ""))
        for b in overview(results, what="", card=balanced, train_per_group=500)[0]
    )


def _cross_cell(falls: int, called_falls: int, n: int = 100) -> dict:
    """A cross-group cell of ``n`` test towers, ``falls`` of them falling, where the model calls
    ``called_falls`` falling (every call of 'falls' on a falling tower first)."""
    tp = min(falls, called_falls)
    fp = called_falls - tp
    return {
        "n": n,
        "accuracy": (tp + (n - falls - fp)) / n,
        "stable_rate": (n - falls) / n,
        "majority_accuracy": max(falls, n - falls) / n,
        "confusion": {"tp": tp, "fp": fp, "tn": n - falls - fp, "fn": falls - tp},
    }


def test_the_reading_names_the_base_rate_effect_only_where_the_model_carries_its_training_rate() -> None:
    from teeter.experiments.explain import base_rate

    # simple groups: 80 of 100 stand (20% fall); complex: 20 of 100 stand (80% fall)
    card = {
        "groups": {
            "4B-2D-Uni": {"scenes": 100, "stable": 80},
            "10B-2D-Uni": {"scenes": 100, "stable": 20},
        }
    }
    carried = base_rate({"simple_to_complex": _cross_cell(falls=80, called_falls=30)}, card)
    (said,) = carried
    assert said.startswith("Simple → complex: trained on groups where 20.0% of the towers fall")
    assert "tested on groups where 80.0% fall" in said and "calls 30.0% of the test towers" in said
    assert "below the constant (50.0 against 80.0)" in said and "base-rate effect" in said
    # a model that calls the test side near its own rate carries nothing across
    assert base_rate({"simple_to_complex": _cross_cell(falls=80, called_falls=75)}, card) == []
    assert base_rate({"complex_to_simple": _cross_cell(falls=20, called_falls=70)}, card)[0].startswith(
        "Complex → simple: trained on groups where 80.0%"
    )


def test_the_reading_compares_only_recorded_settings_and_says_why_only_when_lower() -> None:
    from teeter.experiments.explain import differences, reading, setup_of

    card = {"parameters": {"sampler": "paper", "balanced": False, "size": 64, "camera": _camera()}}
    run_p = PAPER_SIZE_RUNS["paper"]
    same = setup_of(card, **{k: run_p.setup[k] for k in ("train_per_group", "size", "model", "epochs")})
    assert differences(same, run_p.setup) == []
    other = setup_of({**card, "parameters": {**card["parameters"], "camera": {**_camera(), "pitch": 12.0}}})
    assert differences(other, run_p.setup) == ["camera pitch (degrees) (12 here, 35 there)"]
    results = {"general": {"cells": KNOWN}}  # 85.0 against the constant's 75.0 and Run P's 78.3
    above = reading(headline_rows(results, run_p), results, card, run_p, "Run P", same)
    assert above is not None and above.title == "How it compares"
    assert "share every compared setting" in above.text and "Not recorded" in above.text  # batch size
    assert "balance (natural stable rates)" in above.text and "sampler (paper)" in above.text  # with values
    low = {"general": {"cells": {g: {**c, "accuracy": 0.5} for g, c in KNOWN.items()}}}
    below = reading(headline_rows(low, run_p), low, card, run_p, "Run P", other)
    assert below is not None and below.title == "Why lower"
    assert below.sentences[0].startswith("The headline number is below the constant predictor (")
    assert (
        "50.0 against 75.0" in below.sentences[0]
        and "the gap is what this one difference costs" in below.text
    )
    assert "Not recorded for this run: training scenes per group" in below.text


def _camera() -> dict:
    return {"pitch": 35.0, "yaw": 0.0, "fov": 30.0, "framing": "auto", "span": 4.0}


@pytest.mark.parametrize("sampler", sorted(PAPER_SIZE_RUNS))
def test_the_paper_size_numbers_quoted_are_those_of_its_results_json(sampler: str) -> None:
    quoted = PAPER_SIZE_RUNS[sampler]
    run = json.loads((Path(__file__).resolve().parents[1] / quoted.source).read_text())
    for name, keys in quoted.accuracy.items():
        numbers = {k: a.mean for k, a in headline(SHOWN[name], run[name]).items()}
        assert numbers == pytest.approx(keys, abs=1e-9)
    assert sampler in quoted.description


def test_grid_frame_puts_the_paper_beside_ours_with_the_difference() -> None:
    cells = {
        "4B-2D-Uni": {**KNOWN["4B-2D-Uni"], "accuracy": 0.9},
        "4B-3D-NonUni": {**KNOWN["4B-3D-NonUni"], "accuracy": 0.5, "roc_auc": None},
    }
    intra = grid_frame(cells, paper.INTRA).set_index("group")
    assert intra.loc["4B-2D-Uni", "paper"] == 93.0
    assert intra.loc["4B-2D-Uni", "difference"] == pytest.approx(90.0 - 93.0)
    assert intra.loc["4B-3D-NonUni"].isna()["paper"]
    general = grid_frame(cells, paper.GENERAL).set_index("group")
    assert general.loc["4B-3D-NonUni", "difference"] == pytest.approx(50.0 - 99.8)
    tex = latex_table(Table(["Setting", "a_b"], [["x", "50%"]], caption="cap"), "tab:x")
    assert "a\\_b" in tex and "50\\%" in tex and tex.count("\\\\") == 2


# --- reproduce ------------------------------------------------------------------------------


TINY = Preset(
    "tiny",
    per_group=8,
    render_size=32,
    model="towernet-s",
    size=32,
    epochs=1,
    intra_epochs=1,
    batch_size=4,
    pilot_models=("lenet", "towernet-s"),
    pilot_epochs=1,
    pilot_size=32,
    pilot_max_train_per_group=None,
    groups=GROUPS,
)


@pytest.mark.slow
def test_reproduce_writes_results_json_with_the_documented_shape(data: Path, tmp_path: Path, capsys) -> None:
    out = tmp_path / "repro"
    res = reproduce(out, TINY, device="cpu", workers=1, progress=False)
    on_disk = json.loads((out / "results.json").read_text())
    assert on_disk == res
    keys = {"intra", "cross", "general", "model", "pretrained", "data", "runs", "overview"}
    assert set(res) == keys | {"significance", "parameters", "command", "versions"}
    assert res["command"] == res["runs"][-1]["command"] and res["versions"] == res["runs"][0]["versions"]
    assert (
        res["model"] == "towernet-s"
        and res["pretrained"] is False
        and res["parameters"]["preset"]["name"] == "tiny"
    )
    assert (
        res["parameters"]["preset"]["sampler"] == res["data"]["sampler"] == "paper"
        and res["data"]["balanced"] is False
    )
    assert set(res["intra"]) == set(GROUPS) and set(res["general"]) == set(GROUPS)
    assert set(res["cross"]) == {"simple_to_complex", "complex_to_simple"}
    made = out / "data-32px"  # reproduce generated it, with the default (paper) sampler
    assert set(load_index(made)["sampler"]) == {"paper"}
    index = load_index(made).query("split == 'test'")
    tests = index["group"].value_counts()
    stable = index.groupby("group")["stable"].mean()
    keys = {"accuracy", "n", "ci95", "stable_rate", "majority_accuracy", "balanced_accuracy", "roc_auc"}
    for part in ("intra", "general"):
        for g, c in res[part].items():
            assert set(c) == keys | {"confusion", "vs_constant"} and 0.0 <= c["accuracy"] <= 1.0
            assert c["n"] == tests[g] == sum(c["confusion"].values())
            assert c["stable_rate"] == stable[g] and c["majority_accuracy"] == max(stable[g], 1 - stable[g])
    assert res["cross"]["simple_to_complex"]["n"] == tests["10B-3D-Uni"]
    assert res["cross"]["complex_to_simple"]["n"] == tests["4B-2D-Uni"]
    assert res["significance"]["general"]["cells"] == len(GROUPS)
    # the count-the-blocks judge beside each pooled cell: a cross-group run's training side has none
    # of its test block counts, so it takes the test pool's rates; the general run its training side's
    for key, test_group in (("simple_to_complex", "10B-3D-Uni"), ("complex_to_simple", "4B-2D-Uni")):
        judge = res["cross"][key]["count_blocks"]
        rate = stable[test_group]
        assert judge["source"] == "test pool" and judge["accuracy"] == pytest.approx(max(rate, 1 - rate))
    pooled = json.loads((out / "general" / "results.json").read_text())["pooled"]
    train = load_index(made).query("split == 'train'").groupby("group")["stable"].mean()
    by_hand = sum(tests[g] * (stable[g] if train[g] > 0.5 else 1 - stable[g]) for g in GROUPS) / tests.sum()
    assert pooled["count_blocks"]["source"] == "training side"
    assert pooled["count_blocks"]["accuracy"] == pytest.approx(by_hand)
    (first,) = res["runs"]
    assert first["seconds"] >= first["data_seconds"] and first["command"].startswith("teeter reproduce")

    report = (out / "report.md").read_text()
    general = res["general"]
    mean = 100 * sum(c["accuracy"] for c in general.values()) / len(general)
    top = report.split("## ")[0]
    assert f"Generalization experiment, mean over 2 groups | **{mean:.1f}** |" in top
    assert "towernet-s trained from scratch at 32 px" in top and "4 train / 4 test per group" in top
    assert (
        "training scenes per group (4 here, 500 there)" in top and f"Made in {first['seconds']:.0f} s" in top
    )
    assert "batch size (4 here, 64 there)" in top  # every setting that differs from Run P is named
    (href,) = {h for h in re.findall(r"\]\(([^)]+)\)", top) if h.endswith(".json")}
    assert (out / href).resolve() == ROOT / PAPER_SIZE_RUNS["paper"].source  # a link from the report's folder
    assert "What the network sees" in top and (out / "examples.png").is_file()
    (glossary,) = {h for h in re.findall(r"\]\(([^)]+)\)", top) if h.endswith("glossary.md")}
    assert (out / glossary).resolve() == ROOT / "docs" / "glossary.md"
    assert "resumed" not in top
    assert any(
        line.startswith(f"Generalization experiment, mean over 2 groups: {mean:.1f}%")
        for line in res["overview"]
    )
    for heading in ("Intra-group experiment", "Cross-group experiment", "Generalization experiment", "Pilot"):
        assert heading in report
    assert "69.9" in report and "86.9" in report and "93.2" in report
    page = (out / "report.html").read_text()
    # the headline; intra and general: the paper's grid and the per-group table; cross; pilot
    # figures: by_parameter for intra and general, a psychometric curve for each of the four
    # and one example picture per group and label
    assert page.count("<table>") == 1 + 2 + 1 + 2 + 1 and page.count("data:image/png;base64,") == 2 + 4 + 1
    assert f'<a href="{href}">' in page
    assert report.count("Psychometric curve, CNN") == 4
    general_json = json.loads((out / "general" / "results.json").read_text())
    (curve,) = general_json["psychometric"].values()
    assert sum(b["n"] for b in curve) == int(tests.sum()) - int(index["margin"].isna().sum())
    assert set(json.loads((out / "intra" / "results.json").read_text())["psychometric"]) == {
        f"CNN {g}" for g in GROUPS
    }
    for part in ("intra", "cross", "general", "pilot"):
        for ext in ("md", "csv", "tex"):
            assert (out / part / f"table.{ext}").stat().st_size > 0
    # the pilot pools groups of different block counts: its constant answers each group's majority
    pilot = json.loads((out / "pilot" / "results.json").read_text())["cells"]["towernet-s"]
    groups = json.loads((out / "pilot" / "runs" / "towernet-s" / "eval.json").read_text())["groups"]
    each = sum(g["majority_accuracy"] * g["n"] for g in groups.values()) / sum(
        g["n"] for g in groups.values()
    )
    assert pilot["majority_accuracy"] == pytest.approx(each) and pilot["vs_constant"]["constant"].startswith(
        "each"
    )
    preds = (out / "general" / "runs" / "all" / "predictions.csv").read_text().splitlines()
    assert preds[0] == "scene_id,group,stable,p_fall" and len(preds) == 1 + int(tests.sum())

    capsys.readouterr()
    again = reproduce(out, TINY, device="cpu", workers=1, progress=True)
    said = capsys.readouterr()
    bars = said.err
    assert bars.count("experiments |") == 1 and "pilot 2/2: towernet-s |" in bars  # one bar over all four
    stages = [line.split(" ")[0] for line in said.out.splitlines() if line.startswith("[")]
    assert stages == ["[1/3]", "[2/3]", "[3/3]"]
    assert f"[2/3] experiments: {len(GROUPS) + 2 + 1 + 2} trainings of towernet-s" in said.out
    assert {k: v for k, v in again.items() if k not in ("runs", "overview")} == {
        k: v for k, v in res.items() if k not in ("runs", "overview")
    }
    assert again["runs"][0] == first and len(again["runs"]) == 2  # the real run's timing is kept
    top = (out / "report.md").read_text().split("## ")[0]
    assert (
        f"Made in {first['seconds']:.0f} s" in top
        and f"resumed in {again['runs'][1]['seconds']:.0f} s" in top
    )
    with pytest.raises(TrainError, match=r"other settings \(batch_size differ\)"):
        reproduce(out, replace(TINY, batch_size=2), device="cpu", workers=1, progress=False)


@pytest.mark.slow
def test_the_same_command_twice_gives_the_same_predictions_and_records_its_commit(tmp_path: Path) -> None:
    a, b = (reproduce(tmp_path / n, TINY, device="cpu", workers=1, progress=False) for n in ("a", "b"))
    made = sorted(p.relative_to(tmp_path / "a") for p in (tmp_path / "a").rglob("predictions.csv"))
    assert len(made) >= 1 + 2 + len(GROUPS)  # general, both cross directions, every intra group
    for rel in made:
        assert (tmp_path / "a" / rel).read_bytes() == (tmp_path / "b" / rel).read_bytes(), rel
    assert {k: v for k, v in a.items() if k not in ("runs", "overview", "command")} == {
        k: v for k, v in b.items() if k not in ("runs", "overview", "command")
    }  # the command names its own --out
    here = Path(teeter.__file__).resolve().parents[2]
    git = subprocess.run(["git", "-C", str(here), "rev-parse", "HEAD"], capture_output=True, text=True)
    if git.returncode == 0:  # a checkout (CI clones one); a wheel records no commit
        assert a["versions"]["git"]["commit"] == git.stdout.strip()
        assert f"at commit {git.stdout.strip()[:10]}" in (tmp_path / "a" / "report.md").read_text()
        general = json.loads((tmp_path / "a" / "general" / "results.json").read_text())
        assert general["versions"]["git"] == a["versions"]["git"]


@pytest.mark.slow
def test_reproduce_with_the_calibrated_sampler_names_it_in_card_results_and_report(tmp_path: Path) -> None:
    out = tmp_path / "repro"
    res = reproduce(out, TINY, sampler="calibrated", device="cpu", workers=1, progress=False)
    card = json.loads((out / "data-32px" / "dataset.json").read_text())
    assert card["parameters"]["sampler"] == "calibrated" and card["parameters"]["balanced"] is True
    assert set(load_index(out / "data-32px")["sampler"]) == {"calibrated"}
    assert (
        res["parameters"]["preset"]["sampler"] == res["data"]["sampler"] == "calibrated"
        and res["data"]["balanced"]
    )
    assert {c["stable_rate"] for c in res["general"].values()} == {0.5}  # calibrated balances
    assert "--sampler calibrated" in res["runs"][0]["command"]
    top = (out / "report.md").read_text().split("## ")[0]
    assert "the `calibrated` sampler" in top and "so a constant judge scores 50%" in top
    assert "the `paper` sampler" not in top


# --- the experiments' runs ------------------------------------------------------------------


def test_experiment_settings_reach_every_run_and_presets_fill_them() -> None:
    ec = ExperimentConfig(
        data="d",
        out="o",
        model="lenet",
        epochs=3,
        intra_epochs=7,
        size=48,
        batch_size=5,
        max_train_per_group=9,
        val_fraction=0.2,
        seed=4,
        device="cpu",
        pilot_epochs=2,
    )
    by_name = {name: setup.runs(ec, GROUPS) for name, setup in SETUPS.items()}
    assert [s.name for s in by_name["intra"]] == list(GROUPS)
    assert [(s.train, s.test) for s in by_name["cross"]] == [
        (GROUPS[:1], GROUPS[1:]),
        (GROUPS[1:], GROUPS[:1]),
    ]
    for spec in (*by_name["intra"], *by_name["cross"], *by_name["pilot"]):
        cfg = ec.train_config(Path("o") / spec.name, spec.train, spec.test, **spec.over)
        assert (cfg.data, cfg.seed, cfg.batch_size, cfg.val_fraction, cfg.device) == ("d", 4, 5, 0.2, "cpu")
        assert cfg.train_groups == spec.train and cfg.test_groups == spec.test
    intra = ec.train_config(Path("o"), GROUPS[:1], GROUPS[:1], **by_name["intra"][0].over)
    assert (intra.model, intra.epochs, intra.size, intra.max_train_per_group) == ("lenet", 7, 48, 9)
    pilot = {s.name: ec.train_config(Path("o"), s.train, s.test, **s.over) for s in by_name["pilot"]}
    assert pilot["vgg16"].model == "vgg16" and pilot["vgg16"].epochs == 2
    tiny = Preset(
        "t",
        per_group=2,
        render_size=32,
        model="lenet",
        size=40,
        epochs=6,
        intra_epochs=8,
        batch_size=3,
        pilot_models=("lenet",),
        pilot_epochs=1,
        pilot_size=24,
        pilot_max_train_per_group=5,
    )
    made = ExperimentConfig(data="d", out="o", **tiny.experiment_settings())
    assert (made.model, made.size, made.epochs, made.intra_epochs, made.batch_size) == ("lenet", 40, 6, 8, 3)
    assert (made.pilot_models, made.pilot_epochs, made.pilot_size, made.pilot_max_train_per_group) == (
        ("lenet",),
        1,
        24,
        5,
    )


def test_train_resume_and_experiments_agree_on_what_is_the_same_run(data: Path, tmp_path: Path) -> None:
    """One rule in both paths: the same identity continues (epochs may grow), anything else is refused."""
    one = TrainConfig(
        data=str(data),
        out=str(tmp_path / "a"),
        model="towernet-s",
        epochs=1,
        size=32,
        batch_size=4,
        val_fraction=0.25,
        device="cpu",
    )
    first = train_and_evaluate(one, progress=False)
    assert reuse_or_run(one, progress=False) == first  # finished: reused, not trained again
    shutil.copytree(tmp_path / "a", tmp_path / "b")
    via_experiment = reuse_or_run(replace(one, epochs=2), progress=False)
    via_resume = train(replace(one, epochs=2, out=str(tmp_path / "b")), resume=True, progress=False)
    assert len(via_resume.history) == 2 and via_experiment["best_epoch"] in (0, 1)
    a, b = (torch_load(tmp_path / n / "last.pt") for n in ("a", "b"))
    assert [h["epoch"] for h in a["history"]] == [0, 1] == [h["epoch"] for h in b["history"]]
    assert all(a["model_state"][k].equal(b["model_state"][k]) for k in a["model_state"])
    for other in (replace(one, lr=0.1), replace(one, batch_size=2), replace(one, mirror="flip")):
        with pytest.raises(TrainError, match="other settings"):
            reuse_or_run(other, progress=False)
        with pytest.raises(TrainError, match="other settings"):
            train(replace(other, out=str(tmp_path / "b")), resume=True, progress=False)
    for shorter in (replace(one, epochs=1), replace(one, epochs=1, out=str(tmp_path / "b"))):
        with pytest.raises(TrainError, match="has trained 2 epochs already"):
            reuse_or_run(shorter, progress=False)
    # what only says where, on what, or how it is tested is the same run
    same = replace(one, epochs=2, device="auto", threads=1, test_groups=GROUPS[:1])
    assert same.identity() == one.identity()
    assert set(reuse_or_run(same, progress=False)["groups"]) == set(GROUPS[:1])


def torch_load(path: Path) -> dict:
    import torch

    return torch.load(path, weights_only=True)


def test_progress_names_the_stage_and_each_run(data: Path, tmp_path: Path, capsys) -> None:
    """One overall bar naming "intra 1/2: GROUP" with an ETA, one bar per run named by it; a rerun
    takes reused runs off the work left instead of counting them as done."""
    from teeter.experiments import run_experiments

    ec = ExperimentConfig(
        data=str(data), out=str(tmp_path), model="towernet-s", epochs=1, size=32, batch_size=4, device="cpu"
    )
    run_experiments(ec, "intra")
    err = capsys.readouterr().err
    for i, g in enumerate(GROUPS, start=1):
        assert f"intra {i}/2: {g} |" in err and f"intra {g}:" in err  # the stage, then the run's own bar
    assert "train towernet-s" not in err
    final = err.replace("\r", "\n").strip().splitlines()[-1]
    assert final.startswith(f"intra 2/2: {GROUPS[1]} |") and "100%" in final and "<00:00]" in final
    run_experiments(ec, "intra")
    again = capsys.readouterr().err
    assert f"intra 2/2: {GROUPS[1]} |" in again and f"intra {GROUPS[0]}:" not in again  # nothing trained
