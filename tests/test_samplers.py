"""The two tower samplers: what each builds, per group, and that calibrated is unchanged."""

import hashlib
import json
import statistics

import numpy as np
import pytest

from teeter.data.dataset import GenerateConfig
from teeter.judge.baselines import analytic_judge
from teeter.physics.simulation import simulate
from teeter.scene.samplers import (
    SAMPLERS,
    PaperParams,
    SamplerError,
    TowerParams,
    get_sampler,
    sample_calibrated,
    sample_paper,
    tower_structure,
)
from teeter.scene.tower import (
    BLOCK_COUNTS,
    GROUP_NAMES,
    GROUPS,
    Scene,
    block_rng,
    parse_group,
    scene_from_dict,
    validate,
)

PAPER_FAMILY = [name for name, s in SAMPLERS.items() if s.family == "paper"]
"""The samplers of the paper's 16 groups (the cube family's is tested in test_cubes.py)."""
CASES = [(s, g) for s in PAPER_FAMILY for g in GROUPS]


def towers(sampler: str, group_name: str, n: int, seed: int = 3) -> list[Scene]:
    s, g = get_sampler(sampler), parse_group(group_name)
    return [s.sample(g, block_rng(seed, g, k), s.params()) for k in range(n)]


@pytest.mark.parametrize(("sampler", "group"), CASES, ids=[f"{s}-{g.name}" for s, g in CASES])
def test_towers_rest_without_interpenetration(sampler, group):
    for scene in towers(sampler, group.name, 6):
        assert len(scene.blocks) == group.n_blocks
        validate(scene)
        tops = {(round(b.corners()[:, 2].max(), 9)) for b in scene.blocks}
        for i, b in enumerate(scene.blocks):
            bottom = round(b.corners()[:, 2].min(), 9)
            assert bottom == 0 or bottom in tops, f"block {i} floats"
        if group.depth == "2D":
            assert {round(b.position[1], 9) for b in scene.blocks} == {0.0}
        if group.sizes == "Uni":
            assert {tuple(round(s, 9) for s in b.size) for b in scene.blocks} == {(0.2, 0.2, 0.6)}


@pytest.mark.parametrize("sampler", PAPER_FAMILY)
def test_nonuni_scales_two_dimensions_within_the_truncation(sampler):
    group = parse_group("14B-2D-NonUni")
    params = get_sampler(sampler).params(size_sigma=0.1, size_delta=0.15)
    for k in range(5):
        for b in get_sampler(sampler).sample(group, block_rng(0, group, k), params).blocks:
            ratio = np.asarray(b.size) / np.array([0.2, 0.2, 0.6])
            assert np.sum(~np.isclose(ratio, 1.0)) == 2
            assert np.all(np.abs(ratio - 1) <= 0.15 + 1e-12)


@pytest.mark.parametrize("sampler", PAPER_FAMILY)
def test_same_seed_same_tower_and_scene_file_round_trip(sampler):
    a, b = towers(sampler, "10B-3D-NonUni", 3, seed=5)[2], towers(sampler, "10B-3D-NonUni", 3, seed=5)[2]
    c = towers(sampler, "10B-3D-NonUni", 4, seed=5)[3]
    assert a.to_json() == b.to_json() != c.to_json()
    assert scene_from_dict(json.loads(a.to_json())).blocks == a.blocks


def test_calibrated_makes_the_same_scenes_as_before_the_paper_sampler():
    """The digest of 5 towers per group (seed 0) as sample_tower made them before the move."""
    h = hashlib.sha256()
    for g in GROUPS:
        for k in range(5):
            h.update(json.dumps(sample_calibrated(g, block_rng(0, g, k)).to_dict(), sort_keys=True).encode())
    assert h.hexdigest() == "d17e7574020458d413ecf1e8c887df553ec2ae5b3ab13c2b50ea138b7e9a3f6b"


@pytest.mark.parametrize("group", GROUPS, ids=GROUP_NAMES)
def test_each_paper_block_alone_rests_on_its_support_when_placed(group):
    """When block i is placed, nothing rests on it yet: its own margin in the tower of blocks
    0..i must be positive (Battaglia et al.: no single block would fall off its support)."""
    for scene in towers("paper", group.name, 4):
        for i in range(1, len(scene.blocks)):
            assert analytic_judge(Scene(scene.blocks[: i + 1])).block_margins[i] > 0, i


@pytest.mark.parametrize("n", BLOCK_COUNTS)
def test_paper_3d_towers_are_multi_layer_and_lower_than_2d_ones(n):
    seen = {
        d: [tower_structure(t) for s in ("Uni", "NonUni") for t in towers("paper", f"{n}B-{d}-{s}", 15)]
        for d in ("2D", "3D")
    }
    assert all(t["single_layer"] and not t["behind"] for t in seen["2D"])
    assert not any(t["single_layer"] for t in seen["3D"])
    assert sum(t["multi_layer"] for t in seen["3D"]) > 0.75 * len(seen["3D"])
    assert sum(t["behind"] for t in seen["3D"]) > 0.5 * len(seen["3D"])
    median = {d: statistics.median(t["height"] for t in seen[d]) for d in seen}
    assert median["3D"] < median["2D"]


@pytest.mark.slow
def test_paper_stable_rate_falls_with_block_count():
    def rate(n: int) -> float:
        scenes = [t for d in ("2D", "3D") for t in towers("paper", f"{n}B-{d}-Uni", 12, seed=1)]
        return sum(simulate(s, label_only=True).stable for s in scenes) / len(scenes)

    assert rate(4) > 0.7 > 0.3 > rate(14)


def test_samplers_choose_their_own_balance_and_parameters():
    assert GenerateConfig().sampler == "paper"
    assert GenerateConfig().balanced is False and isinstance(GenerateConfig().tower, PaperParams)
    cal = GenerateConfig(sampler="calibrated")
    assert cal.balanced is True and isinstance(cal.tower, TowerParams)
    assert GenerateConfig(sampler="paper", balanced=True).balanced is True
    with pytest.raises(SamplerError, match="unknown sampler 'tall'; valid: paper, calibrated, cubes"):
        GenerateConfig(sampler="tall")
    with pytest.raises(SamplerError, match="the paper sampler takes PaperParams, not TowerParams"):
        GenerateConfig(sampler="paper", tower=TowerParams())


def test_the_paper_sampler_uses_no_group_tuning():
    """Its parameters hold nothing per group: the same record draws every group."""
    g4, g14 = parse_group("4B-3D-Uni"), parse_group("14B-3D-Uni")
    assert sample_paper(g4, block_rng(0, g4, 0)).blocks[0].size == (0.2, 0.2, 0.6)
    assert set(PaperParams.__dataclass_fields__) == {"size_sigma", "size_delta", "column", "max_tries"}
    assert len(sample_paper(g14, block_rng(0, g14, 0)).blocks) == 14
