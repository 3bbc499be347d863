"""Psychometric curves: p_fall against the analytic margin, binned, on hand-worked numbers."""

import math

import numpy as np
import pandas as pd
import pytest
from PIL import Image

from teeter.judge.psychometric import PsychometricError, curve, curve_of, from_records, join, plot, records

Z2 = 1.959963984540054**2


def test_binning_and_intervals_on_a_hand_worked_case():
    margins = [-30.0, -3.0, -1.0, 0.0, 1.0, 4.0, 60.0, None]
    p_fall = [1.0, 0.5, 1.0, 0.8, 0.0, 0.5, 0.0, 1.0]
    fell = [True, True, True, False, False, True, False, True]
    t = curve(margins, p_fall, fell, edges=(-math.inf, -2, 0, 2, math.inf))
    assert list(t["lo"]) == [-math.inf, -2, 0, 2] and list(t["hi"]) == [-2, 0, 2, math.inf]
    assert list(t["n"]) == [2, 2, 1, 2]  # margin 0 sits in (-2, 0]; the floating tower is left out
    assert list(t["margin"]) == [-16.5, -0.5, 1.0, 32.0]
    assert list(t["p_fall"]) == pytest.approx([0.75, 0.9, 0.0, 0.25])
    assert list(t["fell"]) == [1.0, 0.5, 0.0, 0.5]
    # one tower judged 0: Wilson's interval for 0 of 1 is [0, z^2 / (1 + z^2)]
    assert t["ci_low"][2] == 0.0 and t["ci_high"][2] == pytest.approx(Z2 / (1 + Z2))
    # two towers, p_fall summing to 1.5: the Wilson interval of 1.5 "successes" in 2
    centre = (0.75 + Z2 / 4) / (1 + Z2 / 2)
    half = math.sqrt(Z2) * math.sqrt(0.75 * 0.25 / 2 + Z2 / 16) / (1 + Z2 / 2)
    assert (t["ci_low"][0], t["ci_high"][0]) == pytest.approx((centre - half, centre + half))
    assert all(lo <= p <= hi for lo, p, hi in zip(t["ci_low"], t["p_fall"], t["ci_high"]))
    assert records(t)[0]["lo"] is None and records(t)[-1]["hi"] is None
    back = from_records(records(t))
    assert back.drop(columns=["lo", "hi"]).equals(t.drop(columns=["lo", "hi"]).astype(float))
    ones = curve([-9.0] * 7, [1.0] * 7)  # all sure: the interval still holds the mean
    assert ones["ci_high"][0] == 1.0 and ones["ci_low"][0] < 1.0


def test_the_default_bins_and_bad_input():
    t = curve([-100.0, -7.0, 3.0, 3.5, 500.0], [1, 1, 0, 1, 0])
    assert list(zip(t["lo"], t["hi"], t["n"])) == [
        (-math.inf, -50, 1),
        (-10, -5, 1),
        (2, 5, 2),
        (50, math.inf, 1),
    ]
    assert t["fell"].isna().all()
    with pytest.raises(PsychometricError, match="from 0 to 1"):
        curve([1.0], [1.5])
    with pytest.raises(PsychometricError, match="differ in length"):
        curve([1.0, 2.0], [0.5])
    with pytest.raises(PsychometricError, match="rise strictly"):
        curve([1.0], [0.5], edges=(0, 0))


def test_join_brings_the_margin_by_scene_id_and_plot_writes_a_picture(tmp_path):
    index = pd.DataFrame(
        {"scene_id": ["a", "b", "c"], "margin": [-12.0, 3.0, 40.0], "stable": [False, True, True]}
    )
    preds = pd.DataFrame({"scene_id": ["c", "a", "zz"], "p_fall": [0.1, 0.9, 0.5]})
    joined = join(preds, index)
    assert sorted(joined["scene_id"]) == ["a", "c"]
    t = curve_of(joined)
    assert list(t["n"]) == [1, 1] and list(t["fell"]) == [1.0, 0.0] and list(t["p_fall"]) == [0.9, 0.1]
    with pytest.raises(PsychometricError, match="no margin column"):
        join(preds, index.drop(columns=["margin"]))
    with pytest.raises(PsychometricError, match="ids like zz"):
        join(preds[preds["scene_id"] == "zz"], index)
    out = plot({"CNN": t}, tmp_path / "curve.png", "CNN")
    assert Image.open(out).size[0] > 400 and np.asarray(Image.open(out)).std() > 0
    assert plot({"CNN": t}, tmp_path / "again.png", "CNN").read_bytes() == out.read_bytes()
