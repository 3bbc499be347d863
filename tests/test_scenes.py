"""Scene groups, the exact box test and the scene file (the samplers: test_samplers.py)."""

import json
import math
import re

import numpy as np
import pytest

from teeter.scene.tower import (
    GROUP_NAMES,
    GROUPS,
    Block,
    Scene,
    SceneError,
    boxes_overlap,
    parse_group,
    parse_groups,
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
    ('{"blocks": [{"size": [0.2, "a", 0.6], "position": [0, 0, 0.3]}]}', "block 0: size must be a list of 3"),
    # issue 15, point 6: strict types, physical bounds, one line for what json cannot hold
    (
        '{"blocks": [{"size": "123", "position": [0, 0, 0.3]}]}',
        'block 0: size must be a list of 3 numbers (got "123")',
    ),
    (
        '{"blocks": [{"size": ["0.2", 0.2, 0.6], "position": [0, 0, 0.3]}]}',
        "block 0: size must be a list of 3",
    ),
    ('{"blocks": [{"size": [0.2, 0.2, 0.6], "position": [0, 0, true]}]}', "block 0: position must be a list"),
    (
        '{"blocks": [{"size": [0.2, 0.2, 0.6], "position": [0, 0, 0.3], "orientation": [0, 0, 0]}]}',
        "orientation must",
    ),
    ('{"blocks": [{"size": [1e308, 0.2, 0.6], "position": [0, 0, 0.3]}]}', "must be 0.001 to 100 m in every"),
    (
        '{"blocks": [{"size": [0.0005, 0.2, 0.6], "position": [0, 0, 0.3]}]}',
        "must be 0.001 to 100 m in every",
    ),
    ('{"blocks": [{"size": [0.2, 0.2, 0.6], "position": [1001, 0, 0.3]}]}', "within 1000 m of the origin"),
    (
        '{"blocks": [{"size": [0.2, 0.2, 0.6], "position": [0, 0, 1e400]}]}',
        "block 0: every number must be finite",
    ),
    (
        '{"blocks": [{"size": [0.2, 0.2, 0.6], "position": [0, 0, %s]}]}' % ("1" * 400),
        "block 0: position holds a number too large",
    ),
    (
        '{"blocks": [{"size": [0.2, 0.2, %s], "position": [0, 0, 1]}]}' % ("1" * 5000),
        "number too long to read",
    ),
    ("[" * 100_000 + "]" * 100_000, "nested too deeply"),
    (
        json.dumps({"blocks": [{"size": [0.2, 0.2, 0.6], "position": [0, 0, 0.3]}] * 1001}),
        "1001 blocks; the limit is 1000",
    ),
]


@pytest.mark.parametrize("text, message", BAD)
def test_bad_scene_files_get_a_reason_naming_the_block(tmp_path, text, message):
    from teeter.scene.tower import load_scene

    path = tmp_path / "s.json"
    path.write_text(text)
    with pytest.raises(SceneError, match=re.escape(message)):
        load_scene(path)


def test_a_fifo_or_a_folder_is_refused_without_blocking(tmp_path):
    import os

    from teeter.scene.tower import load_scene

    os.mkfifo(tmp_path / "fifo")
    with pytest.raises(SceneError, match="is not a regular file"):
        load_scene(tmp_path / "fifo")  # opened without a writer: it would block if read
    with pytest.raises(SceneError, match="is not a regular file"):
        load_scene(tmp_path)


@pytest.mark.slow
def test_the_box_pairs_checked_are_near_linear_and_miss_no_interpenetration():
    from teeter.scene.tower import candidate_pairs

    # 1000 blocks: 100 stacks of 10 in a row, every block touching its neighbours above/below
    stacks = [Block((0.2, 0.2, 0.6), (k * 0.3, 0.0, 0.3 + 0.6 * h)) for k in range(100) for h in range(10)]
    validate(Scene(stacks))
    pairs = candidate_pairs(stacks)
    assert len(pairs) <= 2 * len(stacks)  # all pairs would be 499,500
    assert (0, 1) in pairs and (0, 10) not in pairs
    # random rotated boxes: every interpenetrating pair is among the candidates
    rng = np.random.default_rng(0)
    boxes = []
    for _ in range(120):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        size = tuple(rng.uniform(0.05, 0.6, 3))
        boxes.append(Block(size, tuple(rng.uniform(-1, 1, 3) + [0, 0, 2]), tuple(q)))
    found = set(candidate_pairs(boxes))
    truth = {
        (i, j)
        for i in range(len(boxes))
        for j in range(i + 1, len(boxes))
        if boxes_overlap(boxes[i], boxes[j])
    }
    assert truth and truth <= found


def test_a_simulation_that_goes_non_finite_is_an_error_not_a_label():
    from teeter.physics.simulation import PhysicsParams, SimulationError, simulate

    scene = Scene([Block((0.2, 0.2, 0.6), (0.0, 0.0, 0.3))])
    with pytest.raises(SimulationError, match="non-finite"):
        simulate(scene, PhysicsParams(density=float("nan")))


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


@pytest.mark.slow
def test_cli_bad_scene_files_of_issue_15_exit_2_with_one_line(tmp_path):
    import os
    import subprocess
    import sys

    os.mkfifo(tmp_path / "fifo")
    (tmp_path / "deep.json").write_text("[" * 100_000 + "]" * 100_000)
    (tmp_path / "digits.json").write_text(
        '{"blocks": [{"size": [0.2, 0.2, 0.6], "position": [0, 0, 1%s]}]}' % ("0" * 400)
    )
    (tmp_path / "huge.json").write_text('{"blocks": [{"size": [1e308, 0.2, 0.6], "position": [0, 0, 0.3]}]}')
    for name in ("fifo", "deep.json", "digits.json", "huge.json"):
        args = [sys.executable, "-m", "teeter.cli", "simulate", str(tmp_path / name), "--json"]
        result = subprocess.run(args, capture_output=True, text=True, timeout=60)
        assert result.returncode == 2 and result.stdout == "", (name, result.stderr)
        assert len(result.stderr.strip().splitlines()) == 1, result.stderr


def test_simulate_json_is_strict_json(tmp_path):
    import subprocess
    import sys

    path = tmp_path / "s.json"
    path.write_text('{"blocks": [{"size": [0.2, 0.2, 0.6], "position": [0, 0, 0.3]}]}')
    result = subprocess.run(
        [sys.executable, "-m", "teeter.cli", "simulate", str(path), "--json"], capture_output=True, text=True
    )
    assert result.returncode == 0, result.stderr
    out = json.loads(result.stdout, parse_constant=lambda c: pytest.fail(f"{c} is not JSON"))
    assert out["stable"] is True


def test_a_scenes_record_lists_every_set_field_of_its_blocks_as_floats():
    from dataclasses import asdict

    scene = Scene(
        [Block((0.2, 0.2, 0.6), (0, 0, 0.3)), Block((1, 1, 1), (0, 0, 1.1), (0, 0, 0, 1), (0.5, 0.25, 1))],
        {"group": "x"},
    )
    blocks = [
        {k: [float(v) for v in vals] for k, vals in asdict(b).items() if vals is not None}
        for b in scene.blocks
    ]
    assert scene.to_dict() == {"blocks": blocks, "meta": {"group": "x"}}
    assert list(scene.to_dict()["blocks"][1]) == ["size", "position", "orientation", "color"]
    assert all(type(v) is float for b in scene.to_dict()["blocks"] for vals in b.values() for v in vals)
