"""Scene groups, the exact box test, the scene file and the tower generator."""

import json
import math

import numpy as np
import pytest

from teeter.scenes import (
    GROUP_NAMES,
    GROUPS,
    Block,
    SceneError,
    TowerParams,
    block_rng,
    boxes_overlap,
    parse_group,
    parse_groups,
    sample_tower,
    scene_from_dict,
    validate,
)


def yaw(deg: float) -> tuple[float, float, float, float]:
    a = math.radians(deg) / 2
    return (0.0, 0.0, math.sin(a), math.cos(a))


def test_the_sixteen_groups_are_named_like_the_paper():
    assert len(GROUPS) == 16 and len(set(GROUP_NAMES)) == 16
    assert "10B-2D-Uni" in GROUP_NAMES and "14B-3D-NonUni" in GROUP_NAMES
    g = parse_group("6B-3D-NonUni")
    assert (g.n_blocks, g.depth, g.sizes) == (6, "3D", "NonUni")
    assert [x.name for x in parse_groups("4B-2D-Uni,4B-2D-Uni,6B-2D-Uni")] == ["4B-2D-Uni", "6B-2D-Uni"]
    with pytest.raises(ValueError, match="valid groups: 4B-2D-Uni"):
        parse_group("5B-2D-Uni")


def test_box_test_is_exact_where_bounding_spheres_are_not():
    a = Block((1.0, 0.1, 0.1), (0, 0, 0))
    # a crossing rod 1 cm clear of ``a``: their bounding spheres overlap, the boxes do not
    assert not boxes_overlap(a, Block((1.0, 0.1, 0.1), (0.0, 0.56, 0.0), yaw(90)))
    assert boxes_overlap(a, Block((1.0, 0.1, 0.1), (0.0, 0.54, 0.0), yaw(90)))
    # rotated about z by 45 degrees: corners reach 0.0707 m from the centre along x
    c = Block((0.1, 0.1, 0.1), (0.5 + 0.065, 0, 0), yaw(45))
    assert boxes_overlap(a, c)
    assert not boxes_overlap(a, Block((0.1, 0.1, 0.1), (0.5 + 0.075, 0, 0), yaw(45)))


def test_touching_faces_do_not_count_as_interpenetration():
    low = Block((0.6, 0.2, 0.2), (0, 0, 0.1))
    assert not boxes_overlap(low, Block((0.6, 0.2, 0.2), (0.3, 0, 0.3)))
    assert boxes_overlap(low, Block((0.6, 0.2, 0.2), (0.3, 0, 0.29)))


BAD = [
    ("not json", "is not valid JSON"),
    ('{"cubes": []}', 'list "blocks"'),
    ('{"blocks": [{"position": [0, 0, 1]}]}', "block 0: missing 'size'"),
    ('{"blocks": [{"size": [0.2, 0.2, 0], "position": [0, 0, 1]}]}', "block 0: size"),
    (
        '{"blocks": [{"size": [0.2, 0.2, 0.6], "position": [0, 0, 0.3], "orientation": [0, 0, 0, 2]}]}',
        "unit quaternion",
    ),
    (
        '{"blocks": [{"size": [0.2, 0.2, 0.6], "position": [0, 0, 0.2]}]}',
        "block 0: lies 0.1 m below the ground",
    ),
    (
        '{"blocks": [{"size": [0.2, 0.2, 0.6], "position": [0, 0, 0.3]},'
        ' {"size": [0.2, 0.2, 0.6], "position": [0.1, 0, 0.3]}]}',
        "block 1: interpenetrates block 0",
    ),
    ('{"blocks": [{"size": [0.2, "a", 0.6], "position": [0, 0, 0.3]}]}', "block 0: size, position"),
]


@pytest.mark.parametrize("text, message", BAD)
def test_bad_scene_files_get_a_reason_naming_the_block(tmp_path, text, message):
    from teeter.scenes import load_scene

    path = tmp_path / "s.json"
    path.write_text(text)
    with pytest.raises(SceneError, match=message.replace("(", r"\(").replace("[", r"\[")):
        load_scene(path)


@pytest.mark.parametrize("group", GROUPS, ids=GROUP_NAMES)
def test_generated_towers_rest_without_interpenetration(group):
    for k in range(6):
        scene = sample_tower(group, block_rng(3, group, k))
        assert len(scene.blocks) == group.n_blocks
        validate(scene)
        tops = {(round(b.corners()[:, 2].max(), 9)) for b in scene.blocks}
        for i, b in enumerate(scene.blocks):
            bottom = round(b.corners()[:, 2].min(), 9)
            assert bottom == 0 or bottom in tops, f"block {i} floats"
        ys = {round(b.position[1], 9) for b in scene.blocks}
        if group.depth == "2D":
            assert ys == {0.0}
        sizes = {tuple(round(s, 9) for s in b.size) for b in scene.blocks}
        if group.sizes == "Uni":
            assert sizes == {(0.2, 0.2, 0.6)}


def test_nonuni_scales_two_dimensions_within_the_truncation():
    group = parse_group("14B-2D-NonUni")
    params = TowerParams(size_sigma=0.1, size_delta=0.15)
    for k in range(5):
        for b in sample_tower(group, block_rng(0, group, k), params).blocks:
            ratio = np.asarray(b.size) / np.array([0.2, 0.2, 0.6])
            assert np.sum(~np.isclose(ratio, 1.0)) == 2
            assert np.all(np.abs(ratio - 1) <= 0.15 + 1e-12)


def test_same_seed_same_tower_and_scene_file_round_trip():
    group = parse_group("10B-3D-NonUni")
    a = sample_tower(group, block_rng(5, group, 2))
    b = sample_tower(group, block_rng(5, group, 2))
    c = sample_tower(group, block_rng(5, group, 3))
    assert a.to_json() == b.to_json() != c.to_json()
    again = scene_from_dict(json.loads(a.to_json()))
    assert again.blocks == a.blocks


@pytest.mark.parametrize("command", ["simulate", "render"])
def test_cli_refuses_a_bad_scene_file_with_one_line_and_status_2(tmp_path, command):
    import subprocess
    import sys

    path = tmp_path / "s.json"
    path.write_text(BAD[6][0])
    args = [sys.executable, "-m", "teeter.cli", command, str(path)]
    if command == "render":
        args += ["--out", str(tmp_path / "x.png")]
    result = subprocess.run(args, capture_output=True, text=True)
    assert result.returncode == 2
    assert result.stderr.strip() == f"teeter {command}: error: block 1: interpenetrates block 0"
    assert result.stdout == "" and not (tmp_path / "x.png").exists()
