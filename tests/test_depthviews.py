"""Depth maps and extra views (``teeter generate --depth --views N``, issue 24.3): the depth at a
block's pixel is the distance the scene's geometry gives, every view's camera is recorded, view 0 is
the dataset's own picture, a dataset made without them is unchanged, and bad views are refused.
The tests that generate a dataset (the module's shared one, 5-10 s, or their own) are marked slow."""

from __future__ import annotations

import io
import json
import re
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from PIL import Image

from teeter.data.dataset import generate
from teeter.data.depthviews import (
    DEPTH_FAR,
    ViewsError,
    camera_record,
    depth_png,
    even_turns,
    load_views,
    parse_views,
    read_depth,
)
from teeter.data.genconfig import GenerateConfig, command_for
from teeter.rendering.renderer import render
from teeter.scene.camera import Camera
from teeter.scene.tower import load_scene

ROOT = Path(__file__).resolve().parents[1]
TOLERANCE = 0.001
"""1 mm: the issue's bound on a depth value against the geometry."""


def teeter(*args: str) -> subprocess.CompletedProcess:
    cmd = [sys.executable, "-m", "teeter", *args]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=300)


def docs_command() -> list[str]:
    """The ``teeter generate ... --depth --views`` command docs/dataset.md shows, as arguments."""
    text = (ROOT / "docs" / "dataset.md").read_text()
    (line,) = [m for m in re.findall(r"^\s*\$? ?(teeter generate .*--views.*)$", text, re.M)]
    return shlex.split(line)[1:]


def with_out(args: list[str], out: Path) -> list[str]:
    k = args.index("--out")
    return [*args[:k], "--out", str(out), *args[k + 2 :]]


@pytest.fixture(scope="module")
def made(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """The docs' dataset with depth and views, and the same dataset made without them."""
    base = tmp_path_factory.mktemp("depthviews")
    args = docs_command()
    out = {"views": base / "views", "plain": base / "plain"}
    done = teeter(*with_out(args, out["views"]), "--workers", "1", "--quiet")
    assert done.returncode == 0, done.stderr
    plain = [a for a in with_out(args, out["plain"]) if a != "--depth"]
    k = plain.index("--views")
    done = teeter(*plain[:k], *plain[k + 2 :], "--workers", "1", "--quiet")
    assert done.returncode == 0, done.stderr
    return out


def quaternion_matrix(q: list[float]) -> np.ndarray:
    x, y, z, w = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def pixel_rays(view: pd.Series) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The eye, each pixel's unit ray (size x size x 3) and the optical axis of a recorded camera,
    from its eye, target, up and field of view alone (a pinhole camera), each ray through its
    pixel's sample point (the renderer samples a pixel at its bottom-left corner, docs)."""
    eye, target, up = (np.asarray(view[k], dtype=float) for k in ("eye", "target", "up"))
    forward = (target - eye) / np.linalg.norm(target - eye)
    right = np.cross(forward, up)
    right /= np.linalg.norm(right)
    upward = np.cross(right, forward)
    size, tan = int(view["size"]), np.tan(np.radians(view["fov"]) / 2)
    rows, cols = np.mgrid[0:size, 0:size].astype(float)
    x = (cols / size * 2 - 1) * tan
    y = (1 - (rows + 1) / size * 2) * tan
    rays = forward + x[..., None] * right + y[..., None] * upward
    return eye, rays / np.linalg.norm(rays, axis=-1, keepdims=True), forward


def box_hit(eye: np.ndarray, ray: np.ndarray, block: dict) -> float:
    """The distance along ``ray`` from ``eye`` to where it enters the block's box (inf: it misses)."""
    rot = quaternion_matrix(block.get("orientation", [0, 0, 0, 1]))
    o = rot.T @ (eye - np.asarray(block["position"]))
    d = rot.T @ ray
    half = np.asarray(block["size"]) / 2
    with np.errstate(divide="ignore"):
        t1, t2 = (-half - o) / d, (half - o) / d
    near, far = np.minimum(t1, t2).max(), np.maximum(t1, t2).min()
    return float(near) if near <= far and far > 0 else np.inf


@pytest.mark.slow
def test_depth_at_every_visible_pixel_is_the_geometry_within_1mm(made: dict[str, Path]) -> None:
    """Each view of each scene: at every pixel the mask gives to block k, the stored depth equals
    the z-depth where the pixel's ray through the recorded camera enters block k's box; at ground
    pixels, where it meets the plane z = 0; 0 where the ray meets nothing."""
    data = made["views"]
    index = pd.read_parquet(data / "index.parquet").set_index("scene_id")
    checked = {"block": 0, "ground": 0, "sky": 0}
    for _, view in load_views(data).iterrows():
        blocks = json.loads(index.loc[view["scene_id"], "scene"])["blocks"]
        depth = read_depth((data / view["depth_map"]).read_bytes())
        mask = np.asarray(Image.open(data / view["mask"]))
        eye, rays, forward = pixel_rays(view)
        for (r, c), k in np.ndenumerate(mask):
            ray, z = rays[r, c], depth[r, c]
            if k:
                t = box_hit(eye, ray, blocks[k - 1])
                assert abs(t * (ray @ forward) - z) <= TOLERANCE, (view["scene_id"], view["view"], r, c)
                checked["block"] += 1
            elif ray[2] < 0 and np.isfinite(z):
                t = -eye[2] / ray[2]
                assert abs(t * (ray @ forward) - z) <= TOLERANCE, (view["scene_id"], view["view"], r, c)
                checked["ground"] += 1
            else:
                assert np.isnan(z) and ray[2] >= 0, (view["scene_id"], view["view"], r, c)
                checked["sky"] += 1
    assert checked["block"] and checked["ground"], checked


@pytest.mark.slow
def test_each_view_records_its_camera_around_the_tower(made: dict[str, Path]) -> None:
    """--views N gives N rows per scene, turned by 360/N about the vertical, their yaws as the
    eyes' bearings from their targets say, each with its own pictures."""
    views = load_views(made["views"])
    n = int(docs_command()[docs_command().index("--views") + 1])
    index = pd.read_parquet(made["views"] / "index.parquet")
    assert len(views) == n * len(index)
    for _, rows in views.groupby("scene_id"):
        assert list(rows["view"]) == list(range(n))
        assert np.allclose(np.diff(rows["turn"]), 360 / n)
        back = np.stack(rows["eye"].map(np.asarray)) - np.stack(rows["target"].map(np.asarray))
        bearing = np.degrees(np.arctan2(back[:, 0], -back[:, 1]))
        assert np.allclose((bearing - rows["yaw"] + 180) % 360 - 180, 0, atol=1e-4)
        assert np.allclose((rows["yaw"] - rows["yaw"].iloc[0] - rows["turn"] + 180) % 360 - 180, 0, atol=1e-4)
        assert rows["image_sha256"].nunique() == n
        assert (rows["size"] == made_size(made["views"])).all()


def made_size(data: Path) -> int:
    return int(json.loads((data / "dataset.json").read_text())["parameters"]["size"])


@pytest.mark.slow
def test_view_0_is_the_dataset_picture_and_a_plain_dataset_is_unchanged(made: dict[str, Path]) -> None:
    """The index and every picture and mask are the bytes of the dataset made without depth and
    views, whose record, claim and card hold neither setting, and which has no views table."""
    views, plain = made["views"], made["plain"]
    assert (views / "index.parquet").read_bytes() == (plain / "index.parquet").read_bytes()
    for sub in ("images", "masks", "fall_masks"):
        files = sorted(p.relative_to(plain) for p in (plain / sub).rglob("*.png"))
        assert files and all((views / f).read_bytes() == (plain / f).read_bytes() for f in files)
    first = load_views(views).query("view == 0")
    index = pd.read_parquet(plain / "index.parquet").set_index("scene_id")
    assert list(first["image"]) == list(index.loc[first["scene_id"], "image"])
    assert list(first["image_sha256"]) == list(index.loc[first["scene_id"], "image_sha256"])
    card = json.loads((plain / "dataset.json").read_text())
    claim = json.loads((plain / "work" / "config.json").read_text())
    for key in ("depth", "views"):
        assert key not in card["parameters"] and key not in claim
        assert key not in GenerateConfig().identity()
    assert list(card["checksums"]) == ["index.parquet"] and not (plain / "views.parquet").exists()
    card = json.loads((views / "dataset.json").read_text())
    assert card["parameters"]["depth"] is True and "--depth --views" in card["command"]


def test_depth_png_is_16_bit_mm_with_0_for_nothing() -> None:
    z = np.array([[np.nan, 1.2344, 1.2346], [DEPTH_FAR + 0.001, 0.0004, 3.0]])
    png = depth_png(z)
    assert Image.open(io.BytesIO(png)).mode.startswith("I;16")
    back = read_depth(png)
    assert np.isnan(back[0, 0]) and np.isnan(back[1, 0]) and np.isnan(back[1, 1])
    finite = np.isfinite(back)
    assert np.all(np.abs(back[finite] - z[finite]) <= 0.0005)


def test_background_is_0_in_a_level_view(tmp_path: Path) -> None:
    """Through a level camera the sky shows: its pixels store 0, and every pixel below the horizon
    stores its ground or block depth."""
    tower = tmp_path / "tower.json"
    blocks = [{"size": [0.2, 0.2, 0.6], "position": [0.0, 0.0, 0.3]}]
    tower.write_text(json.dumps({"blocks": blocks}))
    pic = render(load_scene(tower), 32, camera=Camera(pitch=0))
    depth = read_depth(depth_png(pic.depth))
    eye, rays, forward = pixel_rays(pd.Series(camera_record(pic, 0.0)))
    sky = (rays[..., 2] >= 0) & (pic.mask < 0)
    with np.errstate(divide="ignore"):
        ground = np.where(rays[..., 2] < 0, -eye[2] / rays[..., 2], np.inf) * (rays @ forward)
    near = (pic.mask >= 0) | (ground < 5)
    assert sky.any() and np.isnan(depth[sky]).all()
    assert near.any() and np.isfinite(depth[near]).all()


@pytest.mark.parametrize(
    "args, needle",
    [
        (["--views", "0"], "--views must be 1 to"),
        (["--views", "37"], "--views must be 1 to"),
        (["--views", "three"], "whole number"),
        (["--yaws", "0,ninety"], "comma-separated degrees"),
        (["--yaws", "0,90,90"], "same camera"),
        (["--yaws", "0,360"], "above -360 and below 360"),
        (["--yaws", "0,-270,90"], "same camera"),
        (["--yaws", "90,180"], "the first view"),
        (["--yaws", "0,nan"], "finite"),
        (["--views", "2", "--yaws", "0,90"], "not allowed with"),
    ],
)
def test_bad_views_are_one_line_exit_2_nothing_written(tmp_path: Path, args: list[str], needle: str) -> None:
    out = tmp_path / "data"
    done = teeter("generate", "--out", str(out), "--groups", "4B-2D-Uni", "--per-group", "2", *args)
    assert done.returncode == 2
    assert done.stderr.startswith("teeter generate: error: ") and done.stderr.count("\n") == 1
    assert needle in done.stderr and not out.exists()


@pytest.mark.parametrize(
    "views, needle",
    [
        ([0, 90], "a tuple of turns"),
        ((0, "90"), "a tuple of turns"),
        ((), r"1 to \d+ views"),
        ((0, 90, 450), "below 360"),
    ],
)
def test_bad_views_from_python_are_refused_before_anything_is_written(
    tmp_path: Path, views: object, needle: str
) -> None:
    out = tmp_path / "data"
    with pytest.raises(ViewsError, match=needle):
        generate(out, GenerateConfig(groups=("4B-2D-Uni",), per_group=2, views=views), progress=False)
    assert not out.exists()


@pytest.mark.parametrize("views", [(0.0, 123.4567, 250.125), even_turns(7), None])
def test_the_recorded_command_asks_for_the_same_views(views: tuple[float, ...] | None) -> None:
    parts = shlex.split(command_for(GenerateConfig(groups=("4B-2D-Uni",), views=views), "X"))
    given = {flag: parts[parts.index(flag) + 1] for flag in ("--views", "--yaws") if flag in parts}
    assert parse_views(given.get("--views"), given.get("--yaws")) == views


@pytest.mark.slow
def test_resume_refuses_to_mix_views_or_depth(made: dict[str, Path]) -> None:
    """A folder made without depth and views refuses a run that asks for them, and the reverse,
    naming the setting and touching nothing."""
    args = docs_command()
    before = {p: p.read_bytes() for folder in made.values() for p in folder.rglob("*") if p.is_file()}
    plain = with_out(args, made["plain"])
    done = teeter(*plain, "--quiet")
    assert done.returncode == 2 and "depth, views differ" in done.stderr
    k = args.index("--views")
    done = teeter(*with_out([*args[:k], "--views", "2", *args[k + 2 :]], made["views"]), "--quiet")
    assert done.returncode == 2 and "views differ" in done.stderr
    after = {p: p.read_bytes() for folder in made.values() for p in folder.rglob("*") if p.is_file()}
    assert after == before


@pytest.mark.slow
def test_verify_names_a_damaged_view_and_a_rerun_makes_missing_ones_again(
    made: dict[str, Path], tmp_path: Path
) -> None:
    """teeter verify checks every picture views.parquet lists; a rerun of the same command remakes
    the depth maps and views deleted since, byte for byte."""
    data = tmp_path / "copy"
    shutil.copytree(made["views"], data)
    views = load_views(data)
    gone = [views.query("view == 1")["image"].iloc[0], views.query("view == 0")["depth_map"].iloc[-1]]
    damaged = views.query("view == 2")["mask"].iloc[0]
    for rel in gone:
        (data / rel).unlink()
    (data / damaged).write_bytes((data / damaged).read_bytes() + b"x")
    done = teeter("verify", str(data))
    assert done.returncode == 2
    assert sorted(done.stderr.splitlines()) == sorted(
        [f"teeter verify: {rel}: missing" for rel in gone]
        + [
            f"teeter verify: {damaged}: {(data / damaged).stat().st_size} bytes, views.parquet says "
            f"{(made['views'] / damaged).stat().st_size}"
        ]
    )
    (data / damaged).write_bytes((made["views"] / damaged).read_bytes())
    done = teeter(*with_out(docs_command(), data), "--workers", "1", "--quiet")
    assert done.returncode == 0, done.stderr
    assert teeter("verify", str(data)).returncode == 0
    for rel in [*gone, "views.parquet", "index.parquet"]:
        assert (data / rel).read_bytes() == (made["views"] / rel).read_bytes()


@pytest.mark.slow
def test_a_rerender_records_no_depth_or_views(made: dict[str, Path], tmp_path: Path) -> None:
    """A re-render draws the dataset's own pictures only, so its card claims neither setting."""
    out = tmp_path / "again"
    done = teeter("render", str(made["views"]), "--out", str(out), "--size", "32", "--workers", "1")
    assert done.returncode == 0, done.stderr
    card = json.loads((out / "dataset.json").read_text())
    assert "depth" not in card["parameters"] and "views" not in card["parameters"]
    assert list(card["checksums"]) == ["index.parquet"] and not (out / "views.parquet").exists()


@pytest.mark.slow
def test_export_hf_carries_every_view_and_depth_map(made: dict[str, Path], tmp_path: Path) -> None:
    """teeter export --format hf puts each scene's depth map, other views' pictures and every
    view's camera beside its index row; datasets loads them as the stored PNGs, Croissant reads it."""
    datasets = pytest.importorskip("datasets", reason="the hf extra (datasets) is not installed")
    mlc = pytest.importorskip("mlcroissant", reason="the hf extra (mlcroissant) is not installed")
    data, out = made["views"], tmp_path / "hf"
    done = teeter("export", str(data), "--format", "hf", "--out", str(out))
    assert done.returncode == 0, done.stderr
    views = load_views(data).set_index(["scene_id", "view"])
    n = views.index.get_level_values("view").max() + 1
    ds = datasets.load_dataset(str(out))
    seen = 0
    for split in ds.values():
        for row in split:
            for k in range(n):
                stored = views.loc[(row["scene_id"], k)]
                prefix = "" if k == 0 else f"view_{k}_"
                depth = np.asarray(row[f"{prefix}depth_map"])
                assert np.array_equal(depth, np.asarray(Image.open(data / stored["depth_map"])))
                if k:
                    stored_image = Image.open(data / stored["image"]).convert("RGB")
                    assert np.array_equal(np.asarray(row[f"{prefix}image"]), np.asarray(stored_image))
                assert json.loads(row[f"view_{k}_camera"])["eye"] == list(stored["eye"])
            seen += 1
    assert seen == len(pd.read_parquet(data / "index.parquet"))
    records = list(mlc.Dataset(jsonld=out / "croissant.json").records("scenes"))
    assert len(records) == seen and "scenes/view_1_camera" in records[0]


@pytest.mark.slow
def test_a_cropped_look_keeps_depth_on_its_blocks(tmp_path: Path) -> None:
    """The cube family's randomized looks crop the picture; the depth map is cropped with the mask,
    so at every pixel the mask gives to block k the depth lies within block k's corners' z-depths."""
    out = tmp_path / "cubes"
    done = teeter(
        *("generate --groups 2C --per-group 4 --size 32 --depth --workers 1 --quiet".split()),
        "--out",
        str(out),
    )
    assert done.returncode == 0, done.stderr
    index = pd.read_parquet(out / "index.parquet").set_index("scene_id")
    assert any(json.loads(look)["crop"] < 1 for look in index["look"])
    for _, view in load_views(out).iterrows():
        scene = json.loads(index.loc[view["scene_id"], "scene"])
        mask = np.asarray(Image.open(out / view["mask"]))
        depth = read_depth((out / view["depth_map"]).read_bytes())
        eye, _, forward = pixel_rays(view)
        for k, block in enumerate(scene["blocks"]):
            half = np.asarray(block["size"]) / 2
            signs = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)])
            corners = (
                np.asarray(block["position"]) + (signs * half) @ quaternion_matrix(block["orientation"]).T
            )
            z = (corners - eye) @ forward
            seen = depth[mask == k + 1]
            assert seen.size and np.all((seen >= z.min() - TOLERANCE) & (seen <= z.max() + TOLERANCE))


@pytest.mark.slow
def test_a_url_dataset_gets_the_same_views_and_depth_maps(made: dict[str, Path], tmp_path: Path) -> None:
    """Written to an fsspec URL, the dataset has the local one's views.parquet and every depth map
    and view picture, and verifies there."""
    import fsspec

    from teeter.data.verify import verify

    args = docs_command()
    url = "memory://teeter-depthviews/data"
    flags = with_out(args, Path("unused"))
    groups = tuple(flags[flags.index("--groups") + 1].split(","))
    config = GenerateConfig(
        groups=groups,
        per_group=int(flags[flags.index("--per-group") + 1]),
        size=int(flags[flags.index("--size") + 1]),
        depth=True,
        views=even_turns(int(flags[flags.index("--views") + 1])),
    )
    generate(url, config, workers=1, progress=False, staging=tmp_path / "staging")
    fs = fsspec.filesystem("memory")
    theirs = {p.split("/data/", 1)[1]: p for p in fs.find(url)}
    local = made["views"]
    ours = [p.relative_to(local).as_posix() for p in local.rglob("*.png")] + ["views.parquet"]
    assert all(fs.cat_file(theirs[rel]) == (local / rel).read_bytes() for rel in ours)
    assert verify(url) == []
