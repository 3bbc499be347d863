"""Classic statics through real Bullet and real MuJoCo: what must stand stands, what must fall falls."""

import math
from dataclasses import replace

import numpy as np
import pytest

from teeter.physics.simulation import (
    ENGINES,
    PhysicsParams,
    SimResult,
    is_fragile,
    nudged,
    open_world,
    run_world,
    simulate,
)
from teeter.scene.samplers import SAMPLERS, PaperParams, get_sampler
from teeter.scene.tower import Block, Scene, block_rng, boxes_overlap, parse_group

LYING = (0.0, math.sqrt(0.5), 0.0, math.sqrt(0.5))
"""Long axis along x: a 0.6 m wide, 0.2 m tall plank across the image."""
UNI = (0.2, 0.2, 0.6)


def plank(x: float, level: int, y: float = 0.0) -> Block:
    return Block(UNI, (x, y, 0.1 + 0.2 * level), LYING)


def stack(xs: list[float]) -> Scene:
    return Scene([plank(x, i) for i, x in enumerate(xs)])


def harmonic(n: int, scale: float) -> Scene:
    """n planks whose overhangs L/2, L/4, L/6, ... (from the top) are scaled by ``scale``."""
    xs = [0.0]
    for i in range(n - 1, 0, -1):
        xs.append(xs[-1] + scale * 0.6 / (2 * i))
    return stack(xs)


@pytest.fixture(params=ENGINES)
def engine(request):
    return request.param


def test_single_block_stands(engine):
    result = simulate(Scene([Block(UNI, (0, 0, 0.3))]), engine=engine)
    assert result.stable
    assert result.moved == []
    assert result.max_displacement < 1e-3


def test_aligned_column_of_ten_lying_blocks_stands(engine):
    result = simulate(stack([0.0] * 10), engine=engine)
    assert result.stable, result.max_displacement


@pytest.mark.parametrize("offset, stands", [(0.25, True), (0.35, False)])
def test_top_block_falls_exactly_when_its_centre_is_beyond_the_edge(offset, stands, engine):
    result = simulate(stack([0.0, offset]), engine=engine)
    assert result.stable is stands
    if not stands:
        assert result.moved == [1]
        assert result.first_exceeded[1] is not None and result.first_exceeded[0] is None


def plain_bullet(
    scene: Scene, params: PhysicsParams = PhysicsParams()
) -> tuple[np.ndarray, list[float | None]]:
    """Per-block displacement at T and first time beyond tau, from a plain pybullet loop: one
    1 ms step at a time, every step checked (teeter steps 10 ms in 1 ms substeps, checks each 10 ms)."""
    import pybullet as pb

    cid = pb.connect(pb.DIRECT)
    try:
        pb.setGravity(0, 0, -9.81, physicsClientId=cid)
        pb.setTimeStep(1.0 / params.hz, physicsClientId=cid)
        plane = pb.createMultiBody(
            0, pb.createCollisionShape(pb.GEOM_PLANE, physicsClientId=cid), physicsClientId=cid
        )
        bodies = [plane]
        for b in scene.blocks:
            shape = pb.createCollisionShape(
                pb.GEOM_BOX, halfExtents=[s / 2 for s in b.size], physicsClientId=cid
            )
            bodies.append(
                pb.createMultiBody(
                    params.density * b.volume,
                    shape,
                    basePosition=b.position,
                    baseOrientation=b.orientation,
                    useMaximalCoordinates=True,
                    physicsClientId=cid,
                )
            )
        for body in bodies:
            pb.changeDynamics(
                body, -1, lateralFriction=params.friction, restitution=params.restitution, physicsClientId=cid
            )
        start = np.array([b.position for b in scene.blocks])
        first: list[float | None] = [None] * len(scene.blocks)
        for step in range(1, round(params.duration * params.hz) + 1):
            pb.stepSimulation(physicsClientId=cid)
            pos = np.array([pb.getBasePositionAndOrientation(b, physicsClientId=cid)[0] for b in bodies[1:]])
            for k in np.nonzero(np.linalg.norm(pos - start, axis=1) > params.tau)[0]:
                first[k] = step / params.hz if first[k] is None else first[k]
        return np.linalg.norm(pos - start, axis=1), first
    finally:
        pb.disconnect(cid)


@pytest.mark.parametrize(
    "xs, moving",
    [
        ([0.0, 0.0, 0.35], [2]),  # the top block beyond its edge falls alone
        ([0.0, 0.0, 0.4, 0.4], [2, 3]),  # the top two beyond the edge of the two under them
        ([0.0, 0.1, 0.15], []),
    ],
)
def test_per_block_labels_match_a_plain_pybullet_loop(xs, moving):
    ours, (disp, first) = simulate(stack(xs)), plain_bullet(stack(xs))
    assert ours.moved == moving == [int(k) for k in np.nonzero(disp > PhysicsParams().tau)[0]]
    for k in range(len(xs)):
        if k in moving:
            assert ours.displacement[k] > 0.1 and disp[k] > 0.1  # where a fallen block lands is chaotic
            # teeter checks every 10 ms, the plain loop every 1 ms: the times agree within a check
            assert abs(ours.first_exceeded[k] - first[k]) <= 0.01 + 1e-9
        else:
            assert ours.displacement[k] < 1e-3 and disp[k] < 1e-3
            assert ours.first_exceeded[k] is None and first[k] is None
    assert set(ours.first_moved) <= set(moving) and bool(ours.first_moved) == bool(moving)


def test_first_moved_is_every_block_at_the_earliest_time():
    from teeter.physics.simulation import first_moved

    assert first_moved([None, 0.31, 0.12, 0.12, float("nan")]) == [2, 3]
    assert first_moved([None, None]) == [] and first_moved([]) == []
    assert first_moved([0.5]) == [0]


@pytest.mark.parametrize("scale, stands", [(0.9, True), (1.1, False)])
def test_harmonic_overhang_inside_stands_and_beyond_falls(scale, stands, engine):
    assert simulate(harmonic(4, scale), engine=engine).stable is stands


def test_counterweight_saves_a_cantilever(engine):
    # a plank on a 0.2 m wide post, its centre 5 cm past the post's edge, tips over; an upright
    # block on its far end brings the joint centre of mass 5 cm inside the edge and holds it
    support = Block(UNI, (0.0, 0.0, 0.3))
    beam = Block(UNI, (0.15, 0.0, 0.7), LYING)
    weight = Block(UNI, (-0.05, 0.0, 1.1))
    assert not simulate(Scene([support, beam]), engine=engine).stable
    assert simulate(Scene([support, beam, weight]), engine=engine).stable


def mujoco_itself(scene: Scene) -> SimResult:
    """MuJoCo's own record of ``scene``, with no tower left to the Bullet referee."""
    pytest.importorskip("mujoco")
    world = open_world("mujoco", scene)
    try:
        return run_world(world, scene, PhysicsParams(), engine="mujoco")
    finally:
        world.close()


@pytest.mark.parametrize("inside, stands", [(0.0005, True), (-0.0001, False)])
def test_a_top_plank_half_a_millimetre_inside_the_edge_stands_and_just_beyond_falls(inside, stands, engine):
    scene = stack([0.0, 0.3 - inside])
    assert simulate(scene, engine=engine).stable is stands
    if engine == "mujoco":
        assert mujoco_itself(scene).stable is stands


def test_mujocos_support_edges_sit_a_quarter_millimetre_inside_bullets():
    # MujocoSettings.edge_inset: a plank 0.1 mm inside the edge stands in statics and in Bullet,
    # and falls in MuJoCo itself, whose collision boxes are 0.25 mm narrower on each side
    knife = stack([0.0, 0.2999])
    assert simulate(knife, engine="bullet").stable
    assert not mujoco_itself(knife).stable


def test_the_mujoco_engine_leaves_towers_near_the_edge_to_bullet_and_labels_the_rest_itself():
    from teeter.physics.simulation import MUJOCO, refereed

    pytest.importorskip("mujoco")
    knife, far = stack([0.0, 0.3 - MUJOCO.referee / 2]), stack([0.0, 0.3 - 2 * MUJOCO.referee])
    assert refereed(knife) and not refereed(far) and not refereed(stack([0.0, 0.3 + 0.1]))
    assert simulate(knife, engine="mujoco").to_dict() == simulate(knife, engine="bullet").to_dict()
    assert simulate(far, engine="mujoco").to_dict() == mujoco_itself(far).to_dict()
    assert mujoco_itself(far).final_positions != simulate(far, engine="bullet").final_positions
    assert simulate(knife, engine="mujoco", early_exit=True).stable
    assert not refereed(knife, replace(MUJOCO, referee=0.0))


def test_the_edge_inset_narrows_only_the_horizontal_sides_and_keeps_mass_and_inertia():
    mujoco = pytest.importorskip("mujoco")
    from dataclasses import replace

    from teeter.physics.mujoco_world import mjcf
    from teeter.physics.simulation import GRAVITY, MUJOCO

    lying, upright = plank(0.0, 0), Block(UNI, (0.0, 0.0, 0.5))
    plain, inset = (
        mujoco.MjModel.from_xml_string(
            mjcf(Scene([lying, upright]), PhysicsParams(), replace(MUJOCO, edge_inset=i), GRAVITY)
        )
        for i in (0.0, 0.001)
    )
    assert np.allclose(inset.body_mass, plain.body_mass)
    assert np.allclose(inset.body_inertia, plain.body_inertia)
    assert plain.body_mass[1] == pytest.approx(600 * 0.2 * 0.2 * 0.6)
    # the lying plank's local x axis is vertical, the upright block's local z
    assert np.allclose(plain.geom_size[1:], [[0.1, 0.1, 0.3], [0.1, 0.1, 0.3]])
    assert np.allclose(inset.geom_size[1:], [[0.1, 0.099, 0.299], [0.099, 0.099, 0.3]])


def test_label_only_run_gives_the_full_runs_label_and_stops_early_on_falls():
    falls = stack([0.0, 0.4, 0.7])
    full, quick = simulate(falls), simulate(falls, label_only=True)
    assert quick.stable == full.stable is False
    assert quick.early_exit and quick.simulated_time < full.simulated_time
    stands = stack([0.0, 0.1])
    assert simulate(stands, label_only=True).stable == simulate(stands).stable is True


def test_a_tower_that_wobbles_back_gets_one_label_from_every_path():
    # 14B-2D-Uni, seed 1, candidate 17 of the paper sampler: block 13 passes tau at 0.68 s and
    # ends 3 mm from its start. Under "beyond tau at T" the full run called it stable while the
    # label-only run (which stops at 0.68 s) called it unstable; the one rule says unstable.
    group = parse_group("14B-2D-Uni")
    scene = get_sampler("paper").sample(group, block_rng(1, group, 17), PaperParams())
    full, quick, early = simulate(scene), simulate(scene, label_only=True), simulate(scene, early_exit=True)
    assert full.first_exceeded[13] is not None and full.displacement[13] < PhysicsParams().tau
    assert full.stable is quick.stable is early.stable is False
    assert 13 in full.moved and full.moved == quick.moved


def test_same_scene_same_result_whatever_ran_before(engine):
    scene = harmonic(5, 1.0)
    first = simulate(scene, engine=engine)
    simulate(stack([0.0, 0.5, 0.9]), engine=engine)
    again = simulate(scene, engine=engine)
    assert again.final_positions == first.final_positions
    assert again.to_dict() == first.to_dict()


def test_a_block_slides_at_the_effective_friction_of_a_quarter_in_both_engines(engine):
    # a plank pushed to 2 m/s slides x(t) = 2 t - mu g t^2 / 2: 0.604 m by 0.4 s at mu = 0.25
    # (what pybullet's product of the two 0.5s gives), 0.408 m at mu = 0.5
    from teeter.physics.simulation import open_world

    world = open_world(engine, Scene([plank(0.0, 0)]))
    if engine == "bullet":
        from teeter.physics.bullet_world import pb

        pb.resetBaseVelocity(world.ids[0], [2.0, 0, 0], [0, 0, 0], physicsClientId=world.cid)
    else:
        world.data.qvel[0] = 2.0
    for _ in range(40):
        world.advance()
    slid = world.positions()[0, 0]
    world.close()
    assert slid == pytest.approx(2.0 * 0.4 - 0.25 * 9.81 * 0.4**2 / 2, abs=0.01)


def real_towers(per_group: int = 1) -> list[Scene]:
    """Candidates of four groups from each sampler, as generate samples them."""
    out = []
    for sampler in SAMPLERS:
        s = get_sampler(sampler)
        for name in ("4B-2D-Uni", "6B-3D-NonUni", "10B-2D-NonUni", "14B-3D-Uni"):
            g = parse_group(name)
            out += [s.sample(g, block_rng(5, g, k), s.params()) for k in range(per_group)]
    return out


@pytest.mark.slow
def test_early_exit_gives_the_full_runs_label_on_real_towers_and_stops_stable_ones_early(engine):
    stopped_stable = 0
    labels = set()
    for scene in real_towers(2):
        full, quick = simulate(scene, engine=engine), simulate(scene, engine=engine, early_exit=True)
        assert quick.stable == full.stable
        labels.add(full.stable)
        stopped_stable += quick.stable and quick.early_exit and quick.simulated_time < full.simulated_time
    assert labels == {True, False} and stopped_stable >= 2


def test_the_stable_exit_waits_for_its_whole_window(engine):
    column = stack([0.0, 0.0, 0.0])
    short = simulate(column, PhysicsParams(stable_window=0.2), engine=engine, early_exit=True)
    long = simulate(column, PhysicsParams(stable_window=0.8), engine=engine, early_exit=True)
    assert short.stable and long.stable and short.early_exit and long.early_exit
    assert 0.2 <= short.simulated_time < long.simulated_time and long.simulated_time >= 0.8


def test_tau_decides_what_counts_as_moving():
    tilt = stack([0.0, 0.35])
    assert simulate(tilt, PhysicsParams(tau=0.01)).moved == [1]
    assert simulate(tilt, PhysicsParams(tau=100.0)).stable


def test_nudges_stay_free_of_interpenetration_and_flag_a_knife_edge_tower():
    rng = np.random.default_rng(0)
    side_by_side = Scene([Block(UNI, (0, 0, 0.3)), Block(UNI, (0.2, 0, 0.3))])
    moved = nudged(side_by_side, rng)
    assert not boxes_overlap(*moved.blocks)
    assert moved.blocks != side_by_side.blocks
    # the top plank's centre sits 0.5 mm inside the edge: a 1 mm nudge may tip it either way
    edge = stack([0.0, 0.2995])
    robust = stack([0.0, 0.05])
    assert is_fragile(edge, simulate(edge).stable, np.random.default_rng(1), nudges=12)
    assert not is_fragile(robust, True, np.random.default_rng(1), nudges=2)


@pytest.mark.parametrize(
    "params, message",
    [
        (PhysicsParams(restitution=0.3), "restitution must be 0 for the mujoco engine"),
        (PhysicsParams(solver_iterations=50), "solver_iterations is a Bullet setting"),
    ],
)
def test_mujoco_refuses_settings_it_cannot_honour_wherever_it_is_called(params, message):
    pytest.importorskip("mujoco")
    from teeter.data.dataset import GenerateConfig, check_config
    from teeter.physics.simulation import EngineError

    with pytest.raises(EngineError, match=message):
        simulate(stack([0.0]), params, engine="mujoco")
    with pytest.raises(EngineError, match=message):
        check_config(GenerateConfig(engine="mujoco", physics=params))
    assert simulate(stack([0.0]), params).stable, "Bullet honours both"


def test_row_norms_are_numpys_norms_bit_for_bit():
    from teeter.physics.simulation import row_norms

    rng = np.random.default_rng(3)
    for a in (rng.normal(size=(14, 3)), rng.normal(size=(10, 6))[:, 3:], 1e-9 * rng.normal(size=(4, 3))):
        assert np.array_equal(row_norms(a), np.linalg.norm(a, axis=1))


def test_the_record_is_asdict_and_shares_no_list_with_the_result(engine):
    from dataclasses import asdict

    result = simulate(stack([0.0, 0.45]), engine=engine)
    record = result.to_dict()
    assert not result.stable and record == {**asdict(result), "n_moved": result.n_moved}
    record["final_positions"][0][0] = record["first_exceeded"][1] = 99.0
    assert result.final_positions[0][0] != 99.0 and result.first_exceeded[1] != 99.0


def test_the_engine_table_is_read_without_loading_an_engine_and_each_module_builds_on_the_protocol():
    """Checking an engine, its label settings and its card need no engine module but the one that
    opens a world; the engine modules and physics import no other way round (teeter.physics.protocol)."""
    import ast
    import subprocess
    import sys
    from pathlib import Path

    code = (
        "import sys\n"
        "from teeter.physics.simulation import ENGINES, PhysicsParams, check_engine, engine_settings\n"
        "check_engine('bullet', PhysicsParams()); print(engine_settings('bullet'), sorted(ENGINES))\n"
        "engines = ('pybullet', 'mujoco', 'teeter.physics.bullet_world', 'teeter.physics.mujoco_world')\n"
        "print(sorted(m for m in sys.modules if m in engines))\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert done.stdout.splitlines() == ["None ['bullet', 'mujoco']", "[]"], done.stdout
    import teeter

    for module in ("bullet_world", "mujoco_world"):
        tree = ast.parse((Path(teeter.__file__).parent / "physics" / f"{module}.py").read_text())
        imported = {
            n.module
            for n in ast.walk(tree)
            if isinstance(n, ast.ImportFrom) and n.module.startswith("teeter")
        }
        assert imported <= {"teeter.base.errors", "teeter.physics.protocol", "teeter.scene.tower"}, (
            module,
            imported,
        )


def test_every_engine_opens_its_world_through_the_table(engine):
    from teeter.physics.engines import ENGINES as TABLE

    world = TABLE[engine].module().open_world(stack([0.0, 0.35]), PhysicsParams())
    try:
        assert run_world(world, stack([0.0, 0.35]), PhysicsParams(), engine=engine).moved == [1]
    finally:
        world.close()
    assert TABLE[engine].module().version() is not None
