"""The model-based baselines against real Bullet: the IPE observer, the analytic judge, the CLI."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from teeter import cli
from teeter.data.dataset import GenerateConfig, generate, load_index
from teeter.judge.baselines import (
    AGREEMENT_TOL,
    BaselineError,
    IPEParams,
    analytic_judge,
    evaluate,
    ipe_judge,
    ipe_ratings,
    perceive,
    sample_rng,
    signed_distance,
    write_results,
)
from teeter.judge.scoring import load_scores
from teeter.physics.simulation import simulate
from teeter.scene.samplers import sample_calibrated as sample_tower
from teeter.scene.tower import Block, Scene, block_rng, parse_group, scene_from_dict, validate
from teeter.study.ratings import rating_from_p_fall

LONG = (0.6, 0.2, 0.2)
"""A Uni block lying along x."""


@pytest.fixture(scope="module")
def data(tmp_path_factory: pytest.TempPathFactory):
    out = tmp_path_factory.mktemp("bl") / "data"
    cfg = GenerateConfig(
        groups=("4B-2D-Uni", "4B-3D-NonUni"), per_group=4, size=32, nudges=0, sampler="calibrated"
    )
    generate(out, cfg, workers=1, progress=False)
    return out


def _scenes(data) -> list[tuple[str, Scene, bool]]:
    df = load_index(data)
    return [(r.scene_id, scene_from_dict(json.loads(r.scene)), bool(r.stable)) for r in df.itertuples()]


def two_blocks(offset: float) -> Scene:
    """A long block on the ground and another on it, shifted right by ``offset``."""
    return Scene([Block(LONG, (0.0, 0.0, 0.1)), Block(LONG, (offset, 0.0, 0.3))])


def harmonic(n: int, f: float) -> Scene:
    """n long blocks over the right edge (x = 0) of a wide table block, each sub-stack's centre of mass
    at ``f`` times the half length from the centre of the block below (f = 1: the harmonic limit)."""
    half = LONG[0] / 2
    centres = [0.0]
    for k in range(1, n + 1):
        centres.append(float(np.mean(centres[:k])) - f * half)
    edge = centres[n] + half
    blocks = [Block((2.0, 0.2, 0.2), (-1.0, 0.0, 0.1))]
    for level, c in enumerate(reversed(centres[:n])):
        blocks.append(Block(LONG, (c - edge, 0.0, 0.3 + 0.2 * level)))
    return Scene(blocks)


def cantilever(counterweight: bool) -> Scene:
    """A plank on a pillar, its own centre of mass 0.2 m beyond the pillar; a standing block on its
    short end brings the plank's load back over the pillar."""
    blocks = [Block((0.2, 0.2, 0.6), (0.0, 0.0, 0.3)), Block((1.0, 0.2, 0.1), (0.3, 0.0, 0.65))]
    if counterweight:
        blocks.append(Block((0.2, 0.2, 0.6), (-0.1, 0.0, 1.0)))
    return Scene(blocks)


# --- the noisy-simulation observer ----------------------------------------------------------


@pytest.mark.slow
def test_sigma_zero_reproduces_every_label(data):
    for sid, scene, stable in _scenes(data):
        r = ipe_judge(scene, IPEParams(sigma=0.0, samples=3), key=sid, label_only=True)
        assert r.p_fall == (0.0 if stable else 1.0), sid
    scene = _scenes(data)[0][1]
    same, redraws, resets = perceive(scene, 0.0, sample_rng(0, "x", 0))
    assert same.blocks == scene.blocks and redraws == resets == 0


@pytest.mark.slow
def test_noise_moves_near_threshold_towers_toward_half():
    # The top block falls when its shift relative to the base, sigma * (z_top - z_base), pushes its
    # centre of mass past the edge; the same normals are drawn at every sigma, so p_fall moves
    # monotonically from the label toward the share of samples shifted outwards (0.5 as K grows).
    sigmas = (0.0, 0.01, 0.1)
    for offset, start in ((0.29, 0.0), (0.31, 1.0)):  # centre of mass 1 cm inside / beyond the edge
        scene = two_blocks(offset)
        p = [
            ipe_judge(scene, IPEParams(sigma=s, samples=20), key="edge", label_only=True).p_fall
            for s in sigmas
        ]
        assert p[0] == start
        steps = np.diff(p) * (1 if start == 0 else -1)
        assert np.all(steps >= 0) and p[-1] != start, p
        assert 0.25 <= p[-1] <= 0.75, p


def test_samples_never_interpenetrate_and_keep_heights():
    # three blocks side by side on the ground, touching: jitter makes them collide often
    row = Scene([Block(LONG, (x, 0.0, 0.1)) for x in (-0.6, 0.0, 0.6)] + [Block(LONG, (0.0, 0.0, 0.3))])
    total = 0
    for k in range(20):
        noisy, redraws, _ = perceive(row, 0.05, sample_rng(1, "row", k))
        validate(noisy)
        assert [b.position[2] for b in noisy.blocks] == [b.position[2] for b in row.blocks]
        total += redraws
    assert total > 0
    noisy, _, resets = perceive(row, 0.2, sample_rng(1, "row", 0), max_redraws=0)
    validate(noisy)
    assert resets > 0
    tower = sample_tower(parse_group("6B-3D-Uni"), block_rng(0, parse_group("6B-3D-Uni"), 3))
    turned, _, _ = perceive(tower, 0.02, sample_rng(0, "t", 0), orientation_sigma=0.1)
    validate(turned)
    assert any(b.position[1] != o.position[1] for b, o in zip(turned.blocks, tower.blocks, strict=True))


def test_same_seed_same_samples_and_prefix_property():
    scene = two_blocks(0.29)
    a = ipe_judge(scene, IPEParams(sigma=0.02, samples=4, seed=5), key="k", label_only=True)
    b = ipe_judge(scene, IPEParams(sigma=0.02, samples=4, seed=5), key="k", label_only=True)
    assert a == b
    s1 = perceive(scene, 0.02, sample_rng(5, "k", 0))[0]
    s2 = perceive(scene, 0.02, sample_rng(5, "other", 0))[0]
    assert s1.blocks != s2.blocks


# --- analytic statics -----------------------------------------------------------------------


def test_signed_distance_inside_and_outside():
    square = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], dtype=float)
    assert signed_distance(np.array([0.5, 0.25]), square) == pytest.approx(0.25)
    assert signed_distance(np.array([2.0, 0.5]), square) == pytest.approx(-1.0)
    assert signed_distance(np.array([2.0, 2.0]), square) == pytest.approx(-math.sqrt(2))


def test_centre_of_mass_inside_and_beyond_the_edge():
    inside, beyond = analytic_judge(two_blocks(0.25)), analytic_judge(two_blocks(0.35))
    assert inside.stable and inside.margin == pytest.approx(0.05) and inside.tree
    assert not beyond.stable and beyond.margin == pytest.approx(-0.05) and beyond.critical == 1
    assert beyond.supports == [[-1], [0]]


def column(xs: list[float]) -> Scene:
    """Long blocks stacked one on another, block i's centre at x = xs[i]."""
    return Scene([Block(LONG, (x, 0.0, 0.1 + 0.2 * i)) for i, x in enumerate(xs)])


def test_the_critical_block_is_the_lowest_whose_load_leaves_its_support():
    top = analytic_judge(column([0.0, 0.0, 0.35]))  # only the top block is beyond its edge
    assert top.critical_block == top.critical == 2 and top.critical_stack == [2]
    # the middle block carries the top: {1, 2} has its centre 12.5 cm beyond the bottom block's
    # edge, the top alone 15 cm beyond the middle's: the furthest out is the top, the tower fails at 1
    both = analytic_judge(column([0.0, 0.2, 0.65]))
    assert both.block_margins == pytest.approx([0.3 - 0.85 / 3, -0.125, -0.15])
    assert both.critical == 2 and both.critical_block == 1 and both.critical_stack == [1, 2]
    standing = analytic_judge(column([0.0, 0.0, 0.25]))  # stands; nearest to failing: the top, 5 cm in
    assert standing.stable and standing.critical_block == standing.critical == 2
    assert standing.critical_stack == [2] and standing.margin == pytest.approx(0.05)
    side = Scene([*column([0.0, 0.35]).blocks, Block(LONG, (2.0, 0.0, 0.1)), Block(LONG, (2.0, 0.0, 0.3))])
    assert analytic_judge(side).critical_stack == [1]  # a second column that stands changes nothing


def test_harmonic_overhang_just_inside_and_just_beyond():
    n = 4
    inside, beyond = analytic_judge(harmonic(n, 0.99)), analytic_judge(harmonic(n, 1.01))
    assert inside.stable and inside.margin == pytest.approx(0.003, abs=1e-9)
    assert not beyond.stable and beyond.margin == pytest.approx(-0.003, abs=1e-9)
    # the top block reaches (L/2) H_n beyond the table edge at the limit
    top = harmonic(n, 1.0).blocks[-1]
    assert top.position[0] + LONG[0] / 2 == pytest.approx(0.3 * sum(1 / k for k in range(1, n + 1)))
    for f in (0.95, 1.05):  # 15 mm inside / beyond: Bullet agrees
        assert analytic_judge(harmonic(n, f)).stable == simulate(harmonic(n, f), label_only=True).stable


def test_counterweighted_cantilever():
    alone, weighted = analytic_judge(cantilever(False)), analytic_judge(cantilever(True))
    assert not alone.stable and alone.margin == pytest.approx(-0.2)
    assert weighted.stable and weighted.margin > AGREEMENT_TOL
    assert simulate(cantilever(False), label_only=True).stable is False
    assert simulate(cantilever(True), label_only=True).stable is True


@pytest.mark.slow
def test_analytic_agrees_with_bullet_on_generated_2d_uni_towers():
    compared, labels = 0, set()
    for name in ("4B-2D-Uni", "6B-2D-Uni", "10B-2D-Uni"):
        g = parse_group(name)
        for k in range(10):
            scene = sample_tower(g, block_rng(11, g, k))
            a = analytic_judge(scene)
            if abs(a.margin) <= AGREEMENT_TOL:
                continue
            stable = simulate(scene, label_only=True).stable
            assert a.stable == stable, (name, k, a.margin)
            compared += 1
            labels.add(stable)
    assert compared >= 20 and labels == {True, False}


def test_analytic_refuses_tilted_blocks():
    tilted = Scene([Block(LONG, (0.0, 0.0, 0.5), (0.0, math.sin(0.1), 0.0, math.cos(0.1)))])
    with pytest.raises(BaselineError, match="axis-aligned"):
        analytic_judge(tilted)


# --- the study participant ------------------------------------------------------------------


def test_ratings_cut_points_and_model_label():
    assert [rating_from_p_fall(p) for p in (0.0, 0.1, 0.2, 0.5, 0.65, 0.89, 0.9, 1.0)] == [
        5,
        5,
        4,
        3,
        2,
        2,
        1,
        1,
    ]
    recs = ipe_ratings({"a": two_blocks(0.2), "b": two_blocks(0.4)}, 0.0, samples=2)
    assert [(r["scene_id"], r["rating"]) for r in recs] == [("a", 5), ("b", 1)]
    assert all(r["rater"] == "model:ipe(sigma=0)" for r in recs)
    recs = ipe_ratings([{"scene_id": "x", "p_fall": 0.7}], 0.01)
    assert recs == [{"scene_id": "x", "rating": 2, "rater": "model:ipe(sigma=0.01)"}]


# --- evaluation and the command line --------------------------------------------------------


@pytest.mark.slow
def test_evaluate_fits_sigma_and_is_deterministic(data, tmp_path):
    kw = dict(grid=(0.005, 0.04), samples=2, progress=False)
    a = evaluate(data, "ipe", workers=1, **kw)
    b = evaluate(data, "ipe", workers=2, **kw)
    assert a["predictions"] == b["predictions"] and a["fit"] == b["fit"]
    best = max(a["fit"]["grid"], key=lambda c: c["log_likelihood"])
    assert a["parameters"]["sigma"] == best["sigma"] and a["parameters"]["fitted"]
    test_ids = set(load_index(data).query("split == 'test'")["scene_id"])
    assert {p["scene_id"] for p in a["predictions"]} == test_ids
    assert set(a["groups"]) == {"4B-2D-Uni", "4B-3D-NonUni"}
    for m in a["groups"].values():
        assert set(m) >= {"accuracy", "n"} and m["n"] == 2
    out, md = write_results(tmp_path / "ipe.json", a)
    assert load_scores(out)["pooled"] == a["pooled"]
    text = md.read_text()
    assert "| Blocks | 2D Uni | 3D Uni | 2D NonUni | 3D NonUni |" in text and "| 4B-3D-NonUni | 2 |" in text


def test_cli_baseline_and_simulate_noise(data, tmp_path, capsys):
    out = tmp_path / "r" / "ipe0.json"
    assert (
        cli.main(
            [
                "baseline",
                "ipe",
                "--data",
                str(data),
                "--noise",
                "0",
                "--samples",
                "1",
                "--quiet",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    res = json.loads(out.read_text())
    assert res["pooled"]["accuracy"] == 1.0 and res["parameters"]["sigma"] == 0
    assert out.with_suffix(".md").exists()
    an = tmp_path / "an.json"
    assert cli.main(["baseline", "analytic", "--data", str(data), "--quiet", "--out", str(an)]) == 0
    done = json.loads(an.read_text())
    assert all(0 <= p["p_fall"] <= 1 and "margin" in p for p in done["predictions"])
    # the psychometric curve: the analytic judge's p_fall by margin bin, beside what fell
    index = load_index(data).set_index("scene_id")
    curve = done["psychometric"]
    assert sum(b["n"] for b in curve) == len(done["predictions"])
    for b in curve:
        lo = -math.inf if b["lo"] is None else b["lo"]
        hi = math.inf if b["hi"] is None else b["hi"]
        inside = [p for p in done["predictions"] if lo < 1000 * p["margin"] <= hi]
        assert b["n"] == len(inside) and b["p_fall"] == pytest.approx(np.mean([p["p_fall"] for p in inside]))
        assert b["fell"] == pytest.approx(np.mean([not index.loc[p["scene_id"], "stable"] for p in inside]))
    assert (tmp_path / "an-psychometric.png").stat().st_size > 1000
    assert "an-psychometric.png" in an.with_suffix(".md").read_text()
    scene = tmp_path / "s.json"
    scene.write_text(two_blocks(0.4).to_json())
    capsys.readouterr()
    assert cli.main(["simulate", str(scene), "--json", "--noise", "0", "--samples", "2"]) == 0
    printed = json.loads(capsys.readouterr().out)
    assert printed["p_fall"] == 1.0 and printed["frac_fall"] == 0.5 and printed["stable"] is False


@pytest.mark.parametrize(
    "argv",
    [
        ["simulate", "{scene}", "--noise", "-0.01"],
        ["simulate", "{scene}", "--samples", "3"],
        ["baseline", "ipe", "--data", "{data}", "--noise", "-1", "--out", "{out}"],
        ["baseline", "ipe", "--data", "{data}", "--grid", "0,0.01", "--out", "{out}"],
        ["baseline", "analytic", "--data", "{data}", "--noise", "0.01", "--out", "{out}"],
        ["simulate", "{scene}", "--noise", "0.01", "--samples", "0"],
        ["baseline", "ipe", "--data", "{data}", "--samples", "0", "--out", "{out}"],
        ["baseline", "magic", "--data", "{data}", "--out", "{out}"],
    ],
)
def test_bad_arguments_exit_2_with_one_line(argv, data, tmp_path, capsys):
    scene = tmp_path / "s.json"
    scene.write_text(two_blocks(0.2).to_json())
    out = tmp_path / "never.json"
    argv = [a.format(scene=scene, data=data, out=out) for a in argv]
    try:
        code = cli.main(argv)
    except SystemExit as e:
        code = e.code
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and "error" in err, err
    assert not out.exists()


def test_api_rejects_bad_parameters(data):
    with pytest.raises(BaselineError, match=">= 0"):
        IPEParams(sigma=-0.1)
    with pytest.raises(BaselineError, match=">= 1"):
        IPEParams(samples=0)
    with pytest.raises(BaselineError, match="valid: train, test"):
        evaluate(data, "analytic", split="val", progress=False)
