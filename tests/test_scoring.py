"""The one set of metrics, pinned on a case worked out by hand, and reading prediction files."""

from __future__ import annotations

import json
import math

import pandas as pd
import pytest

from teeter.base.errors import TeeterError
from teeter.judge.scoring import (
    ScoringError,
    first_block_accuracy,
    load_scores,
    metrics,
    read_predictions,
    roc_auc,
    score_predictions,
    top_block,
    wilson,
)
from teeter.scene.tower import Block, Scene

# 8 towers: 3 stand, 5 fall (falls are the positive class); judged to fall when p_fall >= 0.5.
STABLE = [True, True, True, False, False, False, False, False]
P_FALL = [0.1, 0.4, 0.6, 0.7, 0.9, 0.3, 0.5, 0.8]
# judged:  s    s    F    F    F    s    F    F   -> tp 4 (0.7 0.9 0.5 0.8), fn 1 (0.3), tn 2, fp 1 (0.6)


def test_metrics_of_a_hand_worked_case() -> None:
    m = metrics(STABLE, P_FALL)
    assert m["confusion"] == {"tp": 4, "fp": 1, "tn": 2, "fn": 1}
    assert m["n"] == 8 and m["accuracy"] == 6 / 8
    assert m["balanced_accuracy"] == pytest.approx((4 / 5 + 2 / 3) / 2)  # recall of falls, of stands
    # fall scores beat stand scores in 3 + 3 + 1 + 2 + 3 = 12 of the 5 x 3 pairs
    assert m["roc_auc"] == pytest.approx(12 / 15)
    assert m["base_rate_stable"] == 3 / 8 and m["majority_accuracy"] == 5 / 8
    # Wilson, z = 1.96, d = 1 + z^2/n: centre (p + z^2/2n) / d, half-width z sqrt(p(1-p)/n + z^2/4n^2) / d
    z, p, n = 1.959963984540054, 0.75, 8
    d = 1 + z * z / n
    centre, half = (p + z * z / (2 * n)) / d, z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / d
    assert m["ci95"] == pytest.approx([centre - half, centre + half])
    assert m["ci95"] == pytest.approx([0.409275, 0.928521], abs=1e-6)


def test_edge_cases_stay_defined() -> None:
    assert wilson(0, 0) == (0.0, 1.0)
    assert wilson(0, 5)[0] == 0.0 and wilson(5, 5)[1] == 1.0
    assert roc_auc([True, True], [0.2, 0.9]) is None
    assert roc_auc([True, False, True, False], [0.5, 0.5, 0.9, 0.1]) == pytest.approx(
        7 / 8
    )  # a tie counts half
    empty = metrics([], [])
    assert empty["n"] == 0 and empty["accuracy"] is None and empty["ci95"] == [0.0, 1.0]
    one_class = metrics([True, True], [0.1, 0.7])
    assert one_class["balanced_accuracy"] == 0.5 and one_class["roc_auc"] is None


def test_per_group_scores_in_the_paper_order_and_from_files(tmp_path) -> None:
    groups = ["6B-2D-Uni"] * 4 + ["4B-2D-Uni"] * 4
    df = pd.DataFrame(
        {"scene_id": [f"s{i}" for i in range(8)], "group": groups, "stable": STABLE, "p_fall": P_FALL}
    )
    s = score_predictions(df)
    assert list(s["groups"]) == ["4B-2D-Uni", "6B-2D-Uni"]
    assert s["pooled"] == metrics(STABLE, P_FALL)
    six, four = s["groups"]["6B-2D-Uni"], s["groups"]["4B-2D-Uni"]
    assert six["confusion"] == {"tp": 1, "fp": 1, "tn": 2, "fn": 0}  # the first four towers
    assert four["confusion"] == {"tp": 3, "fp": 0, "tn": 0, "fn": 1}
    run = tmp_path / "run"
    run.mkdir()
    df.to_csv(run / "predictions.csv", index=False)
    assert load_scores(run) == s
    (tmp_path / "b.json").write_text(json.dumps({"predictions": df.to_dict("records")}))
    assert load_scores(tmp_path / "b.json") == s
    df.assign(p_fall=[1.5] * 8).to_csv(tmp_path / "bad.csv", index=False)
    with pytest.raises(ScoringError, match="between 0 and 1") as e:
        read_predictions(tmp_path / "bad.csv")
    assert isinstance(e.value, TeeterError)
    with pytest.raises(ScoringError, match="lack the column"):
        score_predictions(df.drop(columns="group"))


# --- statistics that cannot flatter: McNemar against the constant, the count-the-blocks judge --


def _binom_two_sided(b: int, c: int) -> float:
    """The exact two-sided binomial p of b in b + c at 1/2, summed by hand: every outcome no more
    likely than the one seen."""
    n = b + c
    probs = [math.comb(n, k) / 2**n for k in range(n + 1)]
    return min(1.0, sum(q for q in probs if q <= probs[b] * (1 + 1e-9)))


def test_mcnemar_against_the_constant_on_a_hand_made_table() -> None:
    from scipy.stats import binomtest

    from teeter.judge.scoring import against_constant, mcnemar, mcnemar_p

    # 14 towers, 10 stand: the constant says "stands". The model judges 3 of the 4 falls to fall
    # (tp 3, fn 1) and 1 of the 10 stands to fall (fp 1, tn 9): it alone is right on the 3 falls it
    # caught (b), the constant alone on the 1 stand the model got wrong (c).
    counts = {"tp": 3, "fn": 1, "fp": 1, "tn": 9}
    got = against_constant(counts)
    assert (got["constant"], got["b"], got["c"]) == ("stands", 3, 1)
    assert got["p"] == pytest.approx(binomtest(3, 4, 0.5).pvalue) == pytest.approx(10 / 16)  # (1+4+4+1)/16
    assert got["verdict"] == "n.s."
    # 9 falls caught, none of the 20 stands lost: p = 2 / 2^9, significantly above
    above = against_constant({"tp": 9, "fn": 0, "fp": 0, "tn": 20})
    assert above["p"] == pytest.approx(2 / 512) and above["verdict"] == "above"
    # mostly falls: the constant says "falls"; b = stands right (tn), c = falls missed (fn)
    below = against_constant({"tp": 20, "fn": 10, "fp": 8, "tn": 2})
    assert (below["constant"], below["b"], below["c"]) == ("falls", 2, 10)
    assert below["p"] == pytest.approx(binomtest(2, 12, 0.5).pvalue) == pytest.approx(_binom_two_sided(2, 10))
    assert below["p"] < 0.05 and below["verdict"] == "below"
    assert (
        mcnemar_p(0, 0) == 1.0 and against_constant({"tp": 0, "fn": 0, "fp": 0, "tn": 5})["verdict"] == "n.s."
    )
    for b, c in [(5, 17), (40, 25), (1, 0)]:
        assert mcnemar_p(b, c) == pytest.approx(_binom_two_sided(b, c))
    with pytest.raises(ValueError, match="same items"):
        mcnemar([True], [True, False])


@pytest.mark.parametrize(
    "stable_count", [3, 5, 8]
)  # mostly falls, a tie (the constant says stands), mostly stands
def test_mcnemar_from_confusion_counts_equals_the_paired_per_scene_test(stable_count: int) -> None:
    """The constant's correctness follows from the label, so the paired test needs only the counts."""
    import numpy as np

    from teeter.experiments.results import cell, constant_predictions
    from teeter.judge.scoring import judged_to_fall, mcnemar

    rng = np.random.default_rng(stable_count)
    stable = np.array([True] * stable_count + [False] * (10 - stable_count))
    p_fall = rng.random(10)
    frame = pd.DataFrame({"group": "4B-2D-Uni", "stable": stable, "p_fall": p_fall})
    constant = constant_predictions(frame)["p_fall"].to_numpy()
    falls = ~stable
    paired = mcnemar(judged_to_fall(p_fall) == falls, judged_to_fall(constant) == falls)
    from_counts = cell(metrics(stable, p_fall))["vs_constant"]
    assert {k: from_counts[k] for k in paired} == paired
    assert from_counts["b"] - from_counts["c"] == round(
        10 * (cell(metrics(stable, p_fall))["accuracy"] - cell(metrics(stable, p_fall))["majority_accuracy"])
    )


def test_count_the_blocks_judge_is_the_per_block_count_majority() -> None:
    from teeter.experiments.results import cell_labels
    from teeter.judge.scoring import blocks_judge, blocks_of, count_the_blocks

    assert list(blocks_of(["10B-3D-Uni", "4B-2D-Uni", "10B-3D-Uni"])) == [10, 4, 10]
    # training side: 4 blocks 1 of 4 fall, 10 blocks 3 of 4 fall
    train = ([4] * 4 + [10] * 4, [True, True, True, False, True, False, False, False])
    # test: 4 blocks, stands stands falls; 10 blocks, stands falls falls
    blocks, stable = [4, 4, 4, 10, 10, 10], [True, True, False, True, False, False]
    p, source = count_the_blocks(blocks, stable, train)
    assert source == "training side" and list(p) == [0.25] * 3 + [0.75] * 3
    got = blocks_judge(blocks, stable, train)
    # by hand: 4 blocks judged to stand (2 of 3 right), 10 blocks judged to fall (2 of 3 right)
    assert got["accuracy"] == pytest.approx(4 / 6) and got["n"] == 6
    assert got["balanced_accuracy"] == pytest.approx((2 / 3 + 2 / 3) / 2)  # falls 2 of 3, stands 2 of 3
    # falls score (0.25, 0.75, 0.75), stands (0.25, 0.25, 0.75): wins 0 + 2 + 2, ties 2 + 1 + 1 -> 6 / 9
    assert got["roc_auc"] == pytest.approx(6 / 9)
    # no training side, or one without 10-block towers: the test pool's own rates, 1/3 and 2/3
    for side in (None, ([4, 4], [True, False])):
        p, source = count_the_blocks(blocks, stable, side)
        assert source == "test pool" and list(p) == pytest.approx([1 / 3] * 3 + [2 / 3] * 3)
    assert blocks_judge(blocks, stable)["source"] == "test pool"
    # the judge from per-group confusion counts alone (what a results file stores) is the same judge
    cells = {
        "4B-2D-Uni": {"confusion": {"tp": 1, "fn": 0, "fp": 1, "tn": 1}},
        "10B-3D-Uni": {"confusion": {"tp": 0, "fn": 2, "fp": 0, "tn": 1}},
    }
    from_cells = cell_labels(cells)
    assert sorted(zip(*from_cells, strict=True)) == sorted(zip(blocks, stable, strict=True))
    assert blocks_judge(*from_cells) == blocks_judge(blocks, stable)


def test_significance_counts_cells_above_and_significantly_above() -> None:
    from teeter.experiments.results import cell, significance

    stands = [True] * 20 + [False] * 10
    cells = {  # constant says stands (20 of 30 right)
        "far above": cell(metrics(stands, [0.0] * 20 + [1.0] * 10)),  # b 10, c 0
        "a little above": cell(metrics(stands, [0.0] * 20 + [1.0] * 2 + [0.0] * 8)),  # b 2, c 0
        "the constant": cell(metrics(stands, [0.0] * 30)),  # b 0, c 0
        "far below": cell(metrics(stands, [1.0] * 12 + [0.0] * 8 + [0.0] * 10)),  # b 0, c 12
    }
    sig = significance(cells)
    assert (sig.cells, sig.above, sig.significantly_above, sig.significantly_below) == (4, 2, 1, 1)
    assert sig.same_as_constant == 1
    assert (
        "significantly above (p < 0.05, exact McNemar against the constant predictor) in 1 of 4" in sig.text()
    )
    bare = {k: {f: v for f, v in c.items() if f != "vs_constant"} for k, c in cells.items()}
    assert significance(bare) == sig  # computed from the confusion counts of an older file
    assert significance([{"accuracy": 0.8, "n": 10}]).significantly_above is None


# --- teeter score: a prediction file in the paper's tables -----------------------------------


def _split(data, split: str = "test") -> pd.DataFrame:
    from teeter.data.dataset import load_index

    return load_index(data).query(f"split == '{split}'").reset_index(drop=True)


def _score(file, data, out, *more: str) -> int:
    from teeter import cli

    return cli.main(["score", "--predictions", str(file), "--data", str(data), "--out", str(out), *more])


def test_score_puts_a_prediction_file_into_the_paper_s_tables(data, tmp_path, capsys) -> None:
    test = _split(data)
    # right on every test scene but the first of each group, answers as falls 0/1
    falls = (~test["stable"].astype(bool)).astype(int)
    wrong = test.groupby("group").head(1).index
    falls[wrong] = 1 - falls[wrong]
    train = _split(data, "train").head(3).assign(falls=1)  # rows for training scenes are left out
    file, out = tmp_path / "preds.csv", tmp_path / "scored"
    pd.concat([test.assign(falls=falls), train])[["scene_id", "falls"]].to_csv(file, index=False)
    assert _score(file, data, out, "--quiet") == 0
    printed = capsys.readouterr().out
    res = json.loads((out / "results.json").read_text())
    per_group = test.groupby("group").size()
    for g, c in res["general"].items():
        assert c["n"] == per_group[g] and c["accuracy"] == (per_group[g] - 1) / per_group[g]
        assert res["intra"][g] == c  # one file: the same cells beside the intra-group table
    assert res["pooled"]["accuracy"] == 1 - 2 / len(test) and res["scored"] == len(test)
    assert res["ignored_train_rows"] == 3
    # cross: simple -> complex is the accuracy on the 10B test scenes, complex -> simple on the 4B ones
    cross = {k: {f: v for f, v in c.items() if f != "count_blocks"} for k, c in res["cross"].items()}
    assert cross["simple_to_complex"] == res["general"]["10B-3D-Uni"]
    assert cross["complex_to_simple"] == res["general"]["4B-2D-Uni"]
    assert res["judges"]["constant"]["pooled"]["accuracy"] == 0.5  # the fixture is balanced
    assert res["judges"]["analytic"]["pooled"]["n"] == len(test)
    # McNemar against the constant, per cell, by hand: the fixture is balanced, so the constant
    # says "stands"; b = falls judged to fall, c = stands judged to fall
    from scipy.stats import binomtest

    for g, part in test.assign(falls=falls).groupby("group"):
        fell = ~part["stable"].astype(bool)
        b, c = int((fell & (part["falls"] == 1)).sum()), int((~fell & (part["falls"] == 1)).sum())
        got = res["general"][g]["vs_constant"]
        assert (got["b"], got["c"]) == (b, c) and got["p"] == pytest.approx(binomtest(b, b + c, 0.5).pvalue)
    # the count-the-blocks judge: the test pool's fall rate per block count (no training side known)
    blocks = test["group"].str.split("B").str[0].astype(int)
    majority = test.groupby(blocks)["stable"].agg(lambda s: max(s.mean(), 1 - s.mean()) * len(s)).sum()
    judge = res["pooled"]["count_blocks"]
    assert judge["source"] == "test pool" and judge["accuracy"] == pytest.approx(majority / len(test))
    assert res["judges"]["count the blocks"]["pooled"]["accuracy"] == pytest.approx(majority / len(test))
    assert res["significance"]["general"]["cells"] == 2
    report = (out / "report.md").read_text()
    assert "| preds.csv | constant | count the blocks | analytic |" in report and "**75.0**" in report
    assert "| p | vs constant |" in report and "exact McNemar against the constant predictor) in" in report
    assert "a judge that only counts the blocks (p_fall = the test pool's fall rate" in report
    page = (out / "report.html").read_text()
    assert "<th>vs constant</th>" in page and "only counts the blocks" in page
    assert "Generalization experiment, mean over 2 groups: 75.0%" in printed
    assert "significantly above the constant (p < 0.05, exact McNemar):" in printed
    for part in ("intra", "cross", "general"):
        assert (out / part / "table.md").stat().st_size > 0


def test_score_refuses_unknown_and_missing_scenes_in_one_line(data, tmp_path, capsys) -> None:
    test = _split(data)
    rows = test.iloc[2:][["scene_id"]].assign(p_fall=0.5)
    extra = pd.DataFrame({"scene_id": ["nope-1", "nope-2", "nope-3"], "p_fall": [0.1, 0.2, 0.3]})
    file, out = tmp_path / "bad.csv", tmp_path / "never"
    pd.concat([rows, extra]).to_csv(file, index=False)
    assert _score(file, data, out) == 2
    err = capsys.readouterr().err
    first_missing = sorted(test["scene_id"].iloc[:2])[0]
    assert err.count("\n") == 1 and err.startswith("teeter score: error: 3 scene ids not in ")
    assert "(first: nope-1)" in err
    assert f"2 test scenes of {data} have no prediction (first: {first_missing})" in err
    bad = {
        "p_fall must be numbers between 0 and 1": test[["scene_id"]].assign(p_fall="x"),
        "falls must be 0 or 1": test[["scene_id"]].assign(falls=2),
        "it needs scene_id and p_fall (or falls, 0/1)": test[["scene_id"]],
    }
    for message, frame in bad.items():
        frame.to_csv(file, index=False)
        assert _score(file, data, out) == 2 and message in capsys.readouterr().err
    assert not out.exists()  # nothing written


def test_first_block_to_move_ties_and_accuracy() -> None:
    from teeter.physics.simulation import first_moved

    assert first_moved([math.nan, 0.27, 0.17, 0.14]) == [3]
    assert first_moved([None, 0.1, 0.1, 0.3]) == [1, 2], "blocks crossing at the same time all count"
    assert first_moved([math.nan, None]) == [] and first_moved([]) == []
    # items: first blocks [3], [1, 2], [0], [2]; picks 3 (right), 2 (right, a tie), -1 (background), None
    got = first_block_accuracy([3, 2, -1, None], [[3], [1, 2], [0], [2]])
    assert (got["n"], got["correct"], got["accuracy"]) == (4, 2, 0.5)
    assert got["ci95"] == list(wilson(2, 4))
    assert first_block_accuracy([1], [[0]])["accuracy"] == 0.0
    with pytest.raises(ScoringError, match="3 predicted blocks for 2 items"):
        first_block_accuracy([0, 1, 2], [[0], [1]])
    with pytest.raises(ScoringError, match="no first block"):
        first_block_accuracy([0], [[]])


def test_top_block_is_the_highest_corner_not_the_last_block() -> None:
    post = Block((0.2, 0.2, 0.6), (0.0, 0.0, 0.3))
    lying = Block((0.6, 0.2, 0.2), (0.0, 0.0, 0.7))  # across the post's top, reaches z = 0.8
    tilted = Block((0.2, 0.2, 0.6), (0.5, 0.0, 0.3), (0.0, 0.3826834, 0.0, 0.9238795))  # 45 degrees, lower
    assert top_block(Scene([post, lying, tilted])) == 1
    assert top_block(Scene([lying, post])) == 0


def test_kappa_judge_accuracy_and_correlation_by_hand() -> None:
    from teeter.judge.scoring import answers_accuracy, cohen_kappa, correlation

    # p_o 7/8; both say falls half and 3/8 of the time: p_e = 1/2 * 3/8 + 1/2 * 5/8 = 1/2
    assert cohen_kappa([1, 1, 1, 1, 0, 0, 0, 0], [1, 1, 1, 0, 0, 0, 0, 0]) == pytest.approx(0.75)
    assert cohen_kappa([1, 0, 1, 0], [0, 1, 0, 1]) == pytest.approx(-1.0)
    assert cohen_kappa([1, 1], [1, 1]) is None and cohen_kappa([], []) is None
    with pytest.raises(ValueError, match="same items"):
        cohen_kappa([1, 0], [1])
    row = answers_accuracy([1, 0, 1, 0], [1, float("nan"), 0, 0])
    assert (row["n"], row["answered"], row["correct"], row["accuracy"]) == (4, 3, 2, 0.5)
    assert row["accuracy_answered"] == pytest.approx(2 / 3)
    assert correlation([1, 2, 3, 4], [2, 4, 6, 9])["spearman_rho"] == pytest.approx(1.0)
    assert correlation([1, 1, 1], [1, 2, 3])["pearson_r"] is None


def test_a_model_on_several_groups_is_tested_against_each_groups_majority_answer() -> None:
    from teeter.judge.scoring import against_group_constants

    # A: 8 of 10 stand (constant "stands", right 8); the model is right on 1 fall the constant
    # misses and wrong on 1 stand it gets. B: 3 of 10 stand (constant "falls", right 7); the model
    # is right on all 3 stands the constant misses and wrong on 1 fall it gets.
    groups = {
        "A": {"n": 10, "majority_accuracy": 0.8, "confusion": {"tp": 1, "fp": 1, "tn": 7, "fn": 1}},
        "B": {"n": 10, "majority_accuracy": 0.7, "confusion": {"tp": 6, "fp": 0, "tn": 3, "fn": 1}},
    }
    test = against_group_constants(groups)
    assert test["accuracy"] == pytest.approx(0.75) and (test["b"], test["c"]) == (1 + 3, 1 + 1)
    assert test["p"] == pytest.approx(0.6875) and test["verdict"] == "n.s."  # 2 * P(X <= 2), X ~ B(6, 1/2)
