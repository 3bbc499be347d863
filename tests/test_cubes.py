"""The cube family (2C, 3C, 4C) and domain randomization: towers, labels, looks, datasets, CLI."""

import json
import subprocess
import sys
from dataclasses import fields

import numpy as np
import pybullet as pb
import pytest

from teeter.data.dataset import DatasetError, GenerateConfig, generate, load_card, load_index, with_look
from teeter.physics.simulation import DENSITY, FRICTION, TAU, simulate
from teeter.rendering.renderer import render
from teeter.scene.camera import Camera
from teeter.scene.randomize import FACTORS, FULL, NEUTRAL, NONE, Randomize, RandomizeError, draw, parse
from teeter.scene.samplers import CUBE_OFFSET, PALETTE, CubeParams, get_sampler, sample_cubes
from teeter.scene.tower import (
    CUBE_GROUPS,
    GROUPS,
    Block,
    Scene,
    block_rng,
    look_rng,
    parse_group,
    parse_groups,
    scene_from_dict,
    validate,
)


def cubes(name: str, n: int, seed: int = 0) -> list[Scene]:
    g = parse_group(name)
    return [sample_cubes(g, block_rng(seed, g, k)) for k in range(n)]


def run_cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "teeter.cli", *args], capture_output=True, text=True)


# --- the family ------------------------------------------------------------------------------


def test_the_family_is_named_beside_the_paper_groups():
    assert [g.name for g in parse_groups("cubes")] == ["2C", "3C", "4C"]
    assert parse_groups("all") == list(GROUPS) and parse_groups(None) == list(GROUPS)
    assert [g.name for g in parse_groups("2C,4C")] == ["2C", "4C"]
    assert GenerateConfig(groups=("2C", "3C")).sampler == "cubes"
    assert GenerateConfig().sampler == "paper" and GenerateConfig().randomize == NONE
    cfg = GenerateConfig(groups=("3C",))
    assert cfg.balanced is True and cfg.randomize == FULL and cfg.camera.framing == "ground"
    with pytest.raises(
        ValueError, match="unknown scene group 'cube'; valid groups: .*2C, 3C, 4C, or a family: all, cubes"
    ):
        parse_groups("cube")


@pytest.mark.parametrize("group", CUBE_GROUPS, ids=[g.name for g in CUBE_GROUPS])
def test_cube_towers_are_columns_of_equal_painted_cubes_with_bounded_offsets(group):
    side, offset = CubeParams().side, CUBE_OFFSET[group.n_blocks]
    towers = cubes(group.name, 40)
    loose = 0
    for scene in towers:
        validate(scene)
        assert len(scene.blocks) in (group.n_blocks, group.n_blocks + 1)
        tower, extra = scene.blocks[: group.n_blocks], scene.blocks[group.n_blocks :]
        assert {b.size for b in scene.blocks} == {(side, side, side)}
        assert all(b.orientation == (0.0, 0.0, 0.0, 1.0) for b in scene.blocks)
        assert all(b.color in PALETTE.values() for b in scene.blocks)
        assert len({b.color for b in tower}) == group.n_blocks  # no paint twice in a tower
        for i, b in enumerate(tower):
            assert b.position[2] == pytest.approx(side / 2 + i * side)
            if i:
                shift = np.subtract(b.position[:2], tower[i - 1].position[:2])
                assert np.all(np.abs(shift) <= offset * side + 1e-12)
        for b in extra:  # a loose cube on the floor, clear of the tower's foot
            loose += 1
            assert b.position[2] == pytest.approx(side / 2)
            assert 1.6 * side - 1e-12 <= abs(b.position[0] - tower[0].position[0]) <= 3 * side + 1e-12
    assert 3 <= loose <= 20  # p_loose 0.25 of 40


def test_same_seed_same_cube_tower_and_the_paint_survives_the_scene_file():
    a, b = cubes("4C", 3, seed=9)[2], cubes("4C", 3, seed=9)[2]
    assert a.to_json() == b.to_json() != cubes("4C", 4, seed=9)[3].to_json()
    back = scene_from_dict(json.loads(a.to_json()))
    assert back.blocks == a.blocks and back.blocks[0].color is not None
    plain = Scene([Block((0.2, 0.2, 0.6), (0, 0, 0.3))])
    assert "color" not in plain.to_json()  # old scene files keep their form
    with pytest.raises(ValueError, match="block 0: color .* must be 3 numbers from 0 to 1"):
        scene_from_dict({"blocks": [{"size": [1, 1, 1], "position": [0, 0, 0.5], "color": [2, 0, 0]}]})


def _plain_bullet_stable(scene: Scene) -> bool:
    """The physics protocol written out directly in pybullet (docs/physics.md): 2 s at 1000 Hz,
    wood density, friction 0.5, restitution 0; unstable when a centre moved more than tau."""
    cid = pb.connect(pb.DIRECT)
    try:
        pb.setGravity(0, 0, -9.81, physicsClientId=cid)
        pb.setTimeStep(1 / 1000, physicsClientId=cid)
        ground = pb.createMultiBody(
            0, pb.createCollisionShape(pb.GEOM_PLANE, physicsClientId=cid), physicsClientId=cid
        )
        pb.changeDynamics(ground, -1, lateralFriction=FRICTION, restitution=0, physicsClientId=cid)
        ids = []
        for b in scene.blocks:
            shape = pb.createCollisionShape(
                pb.GEOM_BOX, halfExtents=[s / 2 for s in b.size], physicsClientId=cid
            )
            body = pb.createMultiBody(DENSITY * b.volume, shape, basePosition=b.position, physicsClientId=cid)
            pb.changeDynamics(body, -1, lateralFriction=FRICTION, restitution=0, physicsClientId=cid)
            ids.append(body)
        for _ in range(2000):
            pb.stepSimulation(physicsClientId=cid)
        end = np.array([pb.getBasePositionAndOrientation(i, physicsClientId=cid)[0] for i in ids])
    finally:
        pb.disconnect(cid)
    start = np.array([b.position for b in scene.blocks])
    return bool(np.all(np.linalg.norm(end - start, axis=1) <= TAU))


@pytest.mark.slow
def test_cube_labels_agree_with_a_plain_pybullet_loop():
    from teeter.judge.baselines import analytic_judge

    scenes = [s for name in ("2C", "3C", "4C") for s in cubes(name, 6, seed=2)]
    labels = [simulate(s).stable for s in scenes]
    plain = [_plain_bullet_stable(s) for s in scenes]
    clear = [abs(analytic_judge(s).margin) > 0.008 for s in scenes]
    assert 0 < sum(labels) < len(labels)  # both outcomes occur
    assert all(a == b for a, b, c in zip(labels, plain, clear) if c)
    assert sum(a == b for a, b in zip(labels, plain)) >= len(scenes) - 1


def test_a_loose_cube_does_not_move_and_does_not_decide_the_label():
    scene = next(s for s in cubes("2C", 40) if len(s.blocks) == 3)
    result = simulate(scene)
    assert 2 not in result.moved and result.displacement[2] < 1e-3
    assert result.stable == simulate(Scene(scene.blocks[:2])).stable


# --- randomization ----------------------------------------------------------------------------


def test_randomize_specs_round_trip_and_bad_ones_are_refused():
    assert parse("all") == FULL and parse("none") == NONE
    assert parse("camera,blur=0.5") == Randomize(camera=1.0, blur=0.5)
    assert parse("all,-colour,-light") == Randomize(
        **{f: 0.0 if f in ("colour", "light") else 1.0 for f in FACTORS}
    )
    for r in (FULL, NONE, Randomize(camera=1.0, blur=0.5), parse("all,-colour")):
        assert parse(r.spec()) == r
    for bad, message in [
        ("sparkle", "unknown randomization factor 'sparkle'"),
        ("blur=5", "blur=5.0 must be a number from 0 to 2"),
        ("blur=-1", "must be a number from 0 to 2"),
        ("blur=x", "strength 'x' of blur is not a number"),
        ("-blur=1", "a factor left out takes no strength"),
        (",", "empty randomization"),
    ]:
        with pytest.raises(RandomizeError, match=message):
            parse(bad)
    with pytest.raises(RandomizeError, match="nan"):
        Randomize(noise=float("nan"))


def test_each_factor_is_drawn_whatever_the_others_are():
    g = CUBE_GROUPS[1]
    full = draw(FULL, look_rng(4, g, 7))
    for factor in FACTORS:
        alone = draw(Randomize(**{factor: 1.0}), look_rng(4, g, 7))
        changed = {k for k in NEUTRAL if alone[k] != NEUTRAL[k]}
        assert changed and all(alone[k] == full[k] for k in changed), factor
    assert draw(NONE, look_rng(4, g, 7)) == NEUTRAL


def test_a_neutral_look_draws_the_paper_picture_byte_for_byte():
    g = GROUPS[5]
    scene = get_sampler("paper").sample(g, block_rng(0, g, 3), get_sampler("paper").params())
    looked = with_look(scene, draw(NONE, look_rng(0, g, 3)), Camera(), "wood")
    assert looked.blocks == scene.blocks
    assert render(looked, 48).png() == render(scene, 48).png()


def test_every_factor_changes_the_cube_picture_and_only_size_changes_the_tower():
    g = CUBE_GROUPS[1]
    scene = sample_cubes(g, block_rng(0, g, 1))
    camera = get_sampler("cubes").camera
    base = with_look(scene, draw(NONE, look_rng(0, g, 1)), camera, "cloth")
    png = render(base, 48).png()
    for factor in FACTORS:
        varied = with_look(scene, draw(Randomize(**{factor: 1.0}), look_rng(0, g, 1)), camera, "cloth")
        assert render(varied, 48).png() != png, factor
        assert (varied.blocks == base.blocks) is (factor != "size"), factor


# --- datasets and the command line ---------------------------------------------------------


@pytest.fixture(scope="module")
def cube_data(tmp_path_factory):
    out = tmp_path_factory.mktemp("cubes") / "d"
    generate(
        out,
        GenerateConfig(groups=("2C", "3C", "4C"), per_group=2, size=32, nudges=0),
        workers=1,
        progress=False,
    )
    return out


def test_a_cube_dataset_records_its_looks_and_randomization(cube_data):
    df = load_index(cube_data)
    card = load_card(cube_data)
    assert list(df["group"].unique()) == ["2C", "3C", "4C"] and df["stable"].sum() == 3
    assert card["parameters"]["sampler"] == "cubes"
    assert card["parameters"]["randomize"] == {f.name: 1.0 for f in fields(Randomize)}
    assert "--groups cubes --per-group 2 --size 32" in card["command"]
    for row in df.itertuples():
        look = json.loads(row.look)
        assert look == json.loads(row.scene)["meta"]["look"]
        assert look["style"] == "cloth" and set(NEUTRAL) <= set(look)


@pytest.mark.slow
def test_scene_render_simulate_and_show_work_on_cube_scenes(cube_data, tmp_path):
    row = load_index(cube_data).iloc[-1]
    printed = run_cli("scene", str(cube_data), row["scene_id"])
    path = tmp_path / "scene.json"
    path.write_text(printed.stdout)
    made = run_cli("render", str(path), "--out", str(tmp_path / "x.png"), "--size", "32")
    assert made.returncode == 0, made.stderr
    assert (tmp_path / "x.png").read_bytes() == (cube_data / row["image"]).read_bytes()
    sim = run_cli("simulate", str(path), "--json")
    assert json.loads(sim.stdout)["stable"] == bool(row["stable"])
    shown = run_cli("show", str(cube_data), row["scene_id"], "--out", str(tmp_path / "show.png"))
    assert shown.returncode == 0, shown.stderr and (tmp_path / "show.png").stat().st_size > 0


@pytest.mark.slow
def test_a_rerender_under_no_randomization_keeps_towers_and_labels(cube_data, tmp_path):
    made = run_cli("render", str(cube_data), "--out", str(tmp_path / "n"), "--randomize", "none", "--quiet")
    assert made.returncode == 0, made.stderr
    a, b = load_index(cube_data), load_index(tmp_path / "n")
    assert (a["stable"] == b["stable"]).all() and (a["scene_id"] == b["scene_id"]).all()
    for sa, sb in zip(a["scene"], b["scene"]):
        assert json.loads(sa)["blocks"] == json.loads(sb)["blocks"]
        look_a, look_b = json.loads(sa)["meta"]["look"], json.loads(sb)["meta"]["look"]
        assert look_b["scale"] == look_a["scale"] and look_b["pitch"] == 0.0 and look_b["crop"] == 1.0
    assert (a["image_sha256"] != b["image_sha256"]).all()
    assert load_card(tmp_path / "n")["parameters"]["randomize"]["size"] == 1.0  # kept: it shaped the towers
    assert run_cli("verify", str(tmp_path / "n"), "--full").returncode == 0


@pytest.mark.parametrize(
    "args, message",
    [
        (["--groups", "cube"], "unknown scene group 'cube'"),
        (
            ["--groups", "cubes", "--sampler", "paper"],
            "group 2C is of the cubes family, which the cubes sampler",
        ),
        (
            ["--groups", "cubes,4B-2D-Uni"],
            "a dataset holds groups of one family, not several (2C, 3C, 4C: cubes",
        ),
        (["--groups", "4B-2D-Uni", "--sampler", "cubes"], "group 4B-2D-Uni is of the paper family"),
        (["--groups", "cubes", "--randomize", "sparkle"], "unknown randomization factor 'sparkle'"),
        (["--groups", "cubes", "--randomize", "crop=3"], "crop=3.0 must be a number from 0 to 2"),
        (["--groups", "cubes", "--size-sigma", "0.2"], "the cubes are equal"),
    ],
)
def test_bad_cube_and_randomize_arguments_exit_2_with_one_line(tmp_path, args, message):
    result = run_cli("generate", "--out", str(tmp_path / "x"), "--per-group", "2", *args)
    assert result.returncode == 2
    assert message in result.stderr and len(result.stderr.strip().splitlines()) == 1, result.stderr
    assert not (tmp_path / "x").exists()


def test_randomize_on_a_scene_file_is_refused(tmp_path):
    path = tmp_path / "s.json"
    path.write_text(json.dumps({"blocks": [{"size": [0.1, 0.1, 0.1], "position": [0, 0, 0.05]}]}))
    result = run_cli("render", str(path), "--out", str(tmp_path / "s.png"), "--randomize", "all")
    assert result.returncode == 2 and "--randomize is for a dataset folder" in result.stderr
    assert not (tmp_path / "s.png").exists()


def test_check_config_refuses_a_family_mismatch_before_writing(tmp_path):
    with pytest.raises(DatasetError, match="of the cubes family"):
        generate(
            tmp_path / "m", GenerateConfig(groups=("2C",), sampler="calibrated"), workers=1, progress=False
        )
    assert not (tmp_path / "m").exists()
