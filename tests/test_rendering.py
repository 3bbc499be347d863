"""Headless pictures: framing, the block-id mask, same scene same bytes, the paper's 800 px."""

import io
import math

import numpy as np
import pytest
from PIL import Image

from teeter.rendering.pictures import picture_record
from teeter.rendering.renderer import BACKGROUND_RGBA, render
from teeter.scene.camera import Camera, CameraError, matrices, to_pixels
from teeter.scene.tower import Block, Scene

LYING = (0.0, math.sqrt(0.5), 0.0, math.sqrt(0.5))


def tower(x0: float = 0.0) -> Scene:
    return Scene(
        [
            Block((0.2, 0.2, 0.6), (x0, 0, 0.1), LYING),
            Block((0.2, 0.2, 0.6), (x0 + 0.1, 0, 0.3), LYING),
            Block((0.2, 0.2, 0.6), (x0 + 0.1, 0, 0.7)),
        ]
    )


def test_the_tower_is_centred_fills_the_frame_and_the_mask_names_its_blocks():
    pic = render(tower(), 96)
    assert pic.rgb.shape == (96, 96, 3) and pic.rgb.dtype == np.uint8
    seen = np.argwhere(pic.mask >= 0)
    assert set(np.unique(pic.mask)) == {-1, 0, 1, 2}
    (r0, c0), (r1, c1) = seen.min(axis=0), seen.max(axis=0)
    assert max(r1 - r0, c1 - c0) >= 0.75 * 96
    assert abs((r0 + r1) / 2 - 47.5) < 6 and abs((c0 + c1) / 2 - 47.5) < 6
    # the upright block is on top: the topmost block pixels belong to it
    assert pic.mask[r0, seen[seen[:, 0] == r0][0, 1]] == 2


def test_framing_follows_the_tower_wherever_it_stands():
    here, there = render(tower(0.0), 64), render(tower(5.0), 64)
    assert np.array_equal(here.mask, there.mask)


def test_blocks_share_one_wood_texture_not_colours():
    pic = render(tower(), 128)
    means = [pic.rgb[pic.mask == k].mean(axis=0) for k in range(3)]
    for m in means:
        assert m[0] > m[1] > m[2]  # warm wood tone on every block
    assert np.ptp([m[0] for m in means]) < 40


def test_same_scene_same_png_bytes_and_the_papers_size_works():
    a, b = render(tower(), 64).png(), render(tower(), 64).png()
    assert a == b
    big = Image.open(io.BytesIO(render(tower(), 800).png()))
    assert big.size == (800, 800) and big.mode == "RGB"


def test_a_render_records_what_it_shows_in_its_png_and_its_masks_record_nothing():
    wooden = render(tower(), 32)
    assert picture_record(io.BytesIO(wooden.png())) == {"blocks": 3, "family": "paper"}
    assert picture_record(io.BytesIO(wooden.mask_png())) is None
    assert picture_record(io.BytesIO(wooden.fall_mask_png([0]))) is None
    painted = Scene([Block(b.size, b.position, b.orientation, (0.8, 0.1, 0.1)) for b in tower().blocks])
    assert picture_record(io.BytesIO(render(painted, 32).png()))["family"] == "cubes"
    grouped = Scene(tower().blocks, {"group": "4B-3D-NonUni"})
    assert picture_record(io.BytesIO(render(grouped, 32).png())) == {
        "blocks": 3,
        "family": "paper",
        "group": "4B-3D-NonUni",
    }
    again = io.BytesIO()
    Image.open(io.BytesIO(wooden.png())).save(again, format="PNG")  # saved by another program
    assert picture_record(again) is None
    assert np.array_equal(np.asarray(Image.open(io.BytesIO(wooden.png()))), wooden.rgb)


def test_out_of_range_size_is_refused():
    with pytest.raises(ValueError, match="16 to 2048"):
        render(tower(), 8)


def tall_tower() -> Scene:
    from teeter.scene.samplers import sample_paper
    from teeter.scene.tower import block_rng, parse_group

    g = parse_group("14B-2D-Uni")
    return max((sample_paper(g, block_rng(0, g, k)) for k in range(6)), key=lambda s: s.bounds()[1][2])


CAMERAS = [
    Camera(),
    Camera(pitch=0),
    Camera(pitch=12),
    Camera(pitch=60, yaw=-20),
    Camera(framing="metric"),
    Camera(framing="metric", pitch=45, yaw=20),
    Camera(framing="metric", span=1.0),
]


@pytest.mark.parametrize(
    "camera", CAMERAS, ids=[f"{c.framing}-p{c.pitch:g}-y{c.yaw:g}-s{c.span:g}" for c in CAMERAS]
)
@pytest.mark.parametrize("make", [tower, tall_tower], ids=["small", "tall"])
def test_every_framing_shows_the_tower_whole_and_centred(camera, make):
    scene = make()
    pic = render(scene, 64, camera=camera)
    seen = np.argwhere(pic.mask >= 0)
    (r0, c0), (r1, c1) = seen.min(axis=0), seen.max(axis=0)
    assert r0 > 0 and c0 > 0 and r1 < 63 and c1 < 63, "the tower touches the border"
    # centred: the projected bounding box's middle is the picture's middle
    lo, hi = scene.bounds()
    lo[2] = max(lo[2], 0.0)
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    px = to_pixels(corners, 64, *matrices(scene, camera))
    assert np.allclose((px.min(axis=0) + px.max(axis=0)) / 2, 32, atol=0.05)


def test_metric_framing_keeps_one_scale_auto_fits_each_tower():
    one = Scene([Block((0.2, 0.2, 0.6), (0, 0, 0.1), LYING)])

    def width(scene: Scene, camera: Camera) -> int:
        cols = np.argwhere(render(scene, 128, camera=camera).mask == 0)[:, 1]
        return int(cols.max() - cols.min())

    metric, auto = Camera(framing="metric", pitch=0), Camera(pitch=0)
    assert abs(width(one, metric) - width(tower(), metric)) <= 1
    assert width(one, auto) > 1.3 * width(tower(), auto)


def test_the_key_light_casts_a_shadow_on_the_ground_away_from_it():
    pillar = Scene([Block((0.2, 0.2, 0.6), (0, 0, 0.3))])
    pic = render(pillar, 96, camera=Camera(pitch=35))
    sky = np.all(pic.rgb == (np.array(BACKGROUND_RGBA[:3]) * 255).astype(np.uint8), axis=2)
    ground = (pic.mask < 0) & ~sky
    cols = np.argwhere(pic.mask >= 0)[:, 1]
    bottom = slice(int(np.argwhere(pic.mask >= 0)[:, 0].max()) - 6, 96)
    lum = pic.rgb.sum(axis=2).astype(float)
    right = lum[bottom, cols.max() + 1 :][ground[bottom, cols.max() + 1 :]]
    left = lum[bottom, : cols.min()][ground[bottom, : cols.min()]]
    assert right.min() < 0.8 * left.min(), "no shadow on the side away from the light"


def test_faces_further_away_are_drawn_darker():
    pair = Scene([Block((0.2, 0.2, 0.6), (-0.4, 0, 0.3)), Block((0.2, 0.2, 0.6), (0.4, 1.5, 0.3))])
    pic = render(pair, 128, camera=Camera(pitch=0))
    front, back = (pic.rgb[pic.mask == k].astype(float).mean() for k in (0, 1))
    assert back < 0.85 * front


def test_shadow_and_shading_keep_same_scene_same_bytes():
    scene = tall_tower()
    assert (
        render(scene, 48, camera=Camera(framing="metric")).png()
        == render(scene, 48, camera=Camera(framing="metric")).png()
    )


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"pitch": 90}, "pitch must be 0 to 89 degrees, got 90"),
        ({"pitch": -1}, "pitch must be 0 to 89 degrees, got -1"),
        ({"yaw": 50}, "yaw must be -45 to 45 degrees"),
        ({"fov": 1}, "fov must be 5 to 90 degrees"),
        ({"framing": "fisheye"}, "unknown framing 'fisheye'; valid: auto, metric"),
        ({"span": 0}, "span must be 0.5 to 50 m"),
    ],
)
def test_bad_camera_values_are_refused(kwargs, message):
    with pytest.raises(CameraError, match=message):
        Camera(**kwargs)


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--pitch", "95"], "pitch must be 0 to 89 degrees, got 95"),
        (["--framing", "fisheye"], "argument --framing: invalid choice: 'fisheye' (choose from 'auto'"),
        (["--size", "8"], "16 to 2048"),
    ],
)
@pytest.mark.parametrize("command", ["render", "generate"])
def test_cli_refuses_bad_camera_values_with_one_line_and_status_2(tmp_path, command, args, message):
    import subprocess
    import sys

    scene = tmp_path / "s.json"
    scene.write_text(tower().to_json())
    out = tmp_path / "out"
    head = (
        ["render", str(scene), "--out", str(out)] if command == "render" else ["generate", "--out", str(out)]
    )
    result = subprocess.run(
        [sys.executable, "-m", "teeter.cli", *head, *args], capture_output=True, text=True
    )
    assert result.returncode == 2
    assert message in result.stderr and len(result.stderr.strip().splitlines()) == 1
    assert not out.exists() or not (out / "index.parquet").exists() and not out.is_file()


def test_the_fall_mask_is_the_block_mask_restricted_to_the_moving_blocks():
    from teeter.rendering.renderer import fall_mask

    scene = Scene(
        [
            Block((0.2, 0.2, 0.2), (0.0, 0.0, 0.1)),
            Block((0.2, 0.2, 0.2), (0.0, 0.0, 0.3)),
            Block((0.2, 0.2, 0.2), (0.15, 0.0, 0.5)),
        ]
    )
    pic = render(scene, 48)
    for moved in ([], [2], [1, 2], [0, 1, 2]):
        fall = np.asarray(Image.open(io.BytesIO(pic.fall_mask_png(moved))))
        assert fall.dtype == np.uint8 and fall.shape == (48, 48)
        assert set(np.unique(fall)) <= {0, 255}
        assert np.array_equal(fall == 255, np.isin(pic.mask, moved))
        stored = np.asarray(Image.open(io.BytesIO(pic.mask_png())))
        assert np.array_equal(fall_mask(stored, moved), fall)
    assert (np.asarray(Image.open(io.BytesIO(pic.fall_mask_png([2])))) == 255).sum() > 20


def test_show_puts_the_fall_mask_beside_the_picture_and_the_final_state(tmp_path):
    from teeter.data.views import FALL_RGB, outcome_panels, show_scene
    from teeter.physics.simulation import final_scene, simulate

    scene = Scene([Block((0.6, 0.2, 0.2), (0.0, 0.0, 0.1)), Block((0.6, 0.2, 0.2), (0.35, 0.0, 0.3))])
    sim = simulate(scene)
    assert sim.moved == [1]
    camera = Camera()
    titles, pictures = zip(*outcome_panels(scene, final_scene(scene, sim), sim.moved, size=64, camera=camera))
    assert titles == ("t = 0", "fall mask: 1 block", "t = 2 s")
    red = np.all(pictures[1] == FALL_RGB, axis=2)
    assert np.array_equal(red, render(scene, 64, camera=camera).mask == 1) and red.sum() > 20
    assert [t for t, _ in outcome_panels(scene, None, [], size=64, camera=camera)] == ["t = 0"]
    assert Image.open(show_scene(scene, tmp_path / "s.png", sim=sim, size=64)).size[0] > 600


# --- the kept render client ------------------------------------------------------------------


def looked_scenes() -> list[Scene]:
    """Pictures that differ in every way the renderer does: plain wood, a tall tower, painted
    cubes on cloth with a full random look, and wood towers with a random look."""
    from teeter.data.dataset import with_look
    from teeter.scene.randomize import FULL, draw
    from teeter.scene.samplers import get_sampler, sample_cubes
    from teeter.scene.tower import CUBE_GROUPS, block_rng, look_rng, parse_group

    cube, wood = CUBE_GROUPS[2], parse_group("6B-3D-NonUni")
    cloth = with_look(
        sample_cubes(cube, block_rng(0, cube, 3)),
        draw(FULL, look_rng(0, cube, 3)),
        get_sampler("cubes").camera,
        "cloth",
    )
    from teeter.scene.samplers import sample_paper

    looked = with_look(
        sample_paper(wood, block_rng(0, wood, 2)), draw(FULL, look_rng(0, wood, 2)), Camera(), "wood"
    )
    return [tower(), tall_tower(), cloth, looked, tower(2.0)]


def pictures(scenes: list[Scene], size: int = 64) -> list[bytes]:
    return [(lambda r: r.png() + r.mask_png())(render(s, size)) for s in scenes]


def fresh_pictures(scenes: list[Scene], size: int = 64) -> list[bytes]:
    """Each picture from a client made for it alone, as every picture was before clients were kept."""
    from teeter.rendering import renderer as rendering

    out = []
    for s in scenes:
        rendering._client().drop()
        out.append(pictures([s], size)[0])
        rendering._client().drop()
    return out


def test_the_kept_render_client_draws_the_bytes_of_a_fresh_client_in_any_order():
    from teeter.rendering import renderer as rendering

    scenes = looked_scenes()
    fresh = fresh_pictures(scenes)
    client = rendering._client()
    kept = pictures(scenes) + pictures(scenes[::-1])
    assert rendering._client() is client, "the client was not kept"
    assert kept == fresh + fresh[::-1]
    assert len(set(fresh)) == len(fresh)


def test_the_kept_render_client_resets_without_changing_a_byte(monkeypatch):
    from teeter.rendering import renderer as rendering

    scenes = looked_scenes()
    fresh = fresh_pictures(scenes)
    monkeypatch.setattr(rendering, "RESET_EVERY", 2)
    assert pictures(scenes * 2) == fresh * 2


def _child_picture(scene: Scene) -> tuple[int, int, bytes]:
    import os

    from teeter.rendering import renderer as rendering

    data = pictures([scene])[0]
    return os.getpid(), rendering._client().pid, data


def test_a_forked_process_makes_its_own_render_client_and_the_same_bytes():
    import multiprocessing
    import os

    from teeter.rendering import renderer as rendering

    scene = looked_scenes()[2]
    here = pictures([scene])[0]
    parent = rendering._client()
    with multiprocessing.get_context("fork").Pool(1) as pool:
        pid, client_pid, there = pool.apply(_child_picture, (scene,))
    assert pid != os.getpid() and client_pid == pid, "the child used its parent's client"
    assert there == here
    assert rendering._client() is parent and pictures([scene])[0] == here


def test_threads_draw_with_their_own_clients_at_once():
    import threading
    from concurrent.futures import ThreadPoolExecutor

    from teeter.rendering import renderer as rendering

    scenes = looked_scenes()
    fresh = fresh_pictures(scenes)

    together = threading.Barrier(3)

    def draw_all(_: int) -> tuple[int, list[bytes]]:
        together.wait()
        return id(rendering._client()), [pictures([s])[0] for s in scenes * 3]

    with ThreadPoolExecutor(3) as pool:
        runs = list(pool.map(draw_all, range(3)))
    assert len({client for client, _ in runs}) == 3
    assert all(out == fresh * 3 for _, out in runs)


def test_a_render_client_disconnects_when_it_goes_and_only_in_its_own_process():
    import pybullet as pb

    from teeter.rendering import renderer as rendering

    client = rendering._RenderClient()
    cid = client.cid
    assert pb.isConnected(cid)
    del client
    assert not pb.isConnected(cid)
    inherited = rendering._RenderClient()
    inherited.pid = -1  # as a forked child sees its parent's client
    inherited.close()
    assert pb.isConnected(inherited.cid)
    pb.disconnect(inherited.cid)


def test_the_camera_matrices_are_pybullets_bit_for_bit_without_pybullet():
    """camera computes the view and projection matrices itself (so framing needs no engine); they
    are the very values pybullet's helpers give, on random cameras and on the framing's own."""
    import subprocess
    import sys

    from teeter.physics.bullet_world import pb
    from teeter.scene.camera import projection_matrix, view_matrix

    rng = np.random.default_rng(11)
    for _ in range(3000):
        eye, target = rng.normal(size=3) * rng.choice([0.1, 1, 30]), rng.normal(size=3) * rng.choice([0.1, 2])
        assert view_matrix(eye, target, [0, 0, 1]) == pb.computeViewMatrix(eye, target, [0, 0, 1])
    for fov in [5.0, 30.0, 90.0, *rng.uniform(5, 90, 500)]:
        assert projection_matrix(fov, 1.0, 0.05, 100.0) == pb.computeProjectionMatrixFOV(
            fov, 1.0, 0.05, 100.0
        )
    code = (
        "import sys, teeter.scene.camera, teeter.physics.statics\n"
        "print(sorted(m for m in sys.modules if 'bullet' in m))\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert done.stdout.strip() == "[]"
