"""Re-rendering a dataset from its stored geometry, and the analytic margin in the index."""

import json
import subprocess
import sys

import pytest

from teeter.data.dataset import DatasetError, GenerateConfig, generate, load_card, load_index
from teeter.data.rerender import rerender
from teeter.data.verify import verify
from teeter.judge.baselines import evaluate
from teeter.scene.camera import Camera

GROUPS = ("4B-3D-Uni", "6B-2D-NonUni")
SOURCE = GenerateConfig(groups=GROUPS, per_group=4, size=32, seed=2, nudges=0, mask=True)


@pytest.fixture(scope="module")
def source(tmp_path_factory):
    out = tmp_path_factory.mktemp("src")
    generate(out, SOURCE, workers=1, progress=False)
    return out


def test_rerendering_equals_direct_rendering_byte_for_byte(source, tmp_path):
    camera = Camera(pitch=20, yaw=10, framing="metric")
    direct = tmp_path / "direct"
    generate(
        direct, GenerateConfig(**{**SOURCE.__dict__, "size": 48, "camera": camera}), workers=1, progress=False
    )
    again = tmp_path / "again"
    rerender(source, again, size=48, camera=camera, workers=2, progress=False)
    assert load_index(again).equals(load_index(direct))
    digests = [f"{kind}_{part}" for kind in ("image", "mask", "fall_mask") for part in ("sha256", "bytes")]
    same = load_index(source).drop(columns=digests)
    assert load_index(again).drop(columns=digests).equals(same)  # only the pictures' digests changed
    assert verify(again, full=True) == []
    for rel in [rel for kind in ("image", "mask", "fall_mask") for rel in load_index(direct)[kind]]:
        assert (again / rel).read_bytes() == (direct / rel).read_bytes(), rel
    card = load_card(again)
    assert card["parameters"]["size"] == 48 and card["parameters"]["camera"]["framing"] == "metric"
    assert card["rerendered_from"]["source"] == str(source) and card["rerendered_from"]["size"] == 32


def test_a_rerun_resumes_and_another_target_is_refused(source, tmp_path):
    out = tmp_path / "big"
    rerender(source, out, size=40, workers=1, progress=False)
    first = load_index(out)["image"].iloc[0]
    (out / first).unlink()
    rerender(source, out, size=40, workers=1, progress=False)
    assert (out / first).exists()
    with pytest.raises(DatasetError, match="holds another re-render"):
        rerender(source, out, size=64, workers=1, progress=False)
    with pytest.raises(DatasetError, match="is the source dataset"):
        rerender(source, source, size=64, progress=False)


@pytest.mark.slow
def test_the_render_command_rerenders_a_folder_and_refuses_bad_values(source, tmp_path):
    out = tmp_path / "cli"
    cmd = [sys.executable, "-m", "teeter.cli", "render", str(source), "--out", str(out), "--quiet"]
    done = subprocess.run([*cmd, "--size", "24", "--pitch", "40"], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    card = load_card(out)
    assert card["parameters"]["camera"]["pitch"] == 40 and card["parameters"]["size"] == 24
    assert card["parameters"]["camera"]["yaw"] == SOURCE.camera.yaw
    assert "teeter render" in card["command"]
    bad = subprocess.run(
        [*cmd[:-2], str(tmp_path / "x"), "--framing", "wide"], capture_output=True, text=True
    )
    assert (
        bad.returncode == 2
        and len(bad.stderr.strip().splitlines()) == 1
        and "argument --framing: invalid choice: 'wide'" in bad.stderr
    )
    assert not (tmp_path / "x").exists()


def test_render_of_a_folder_names_its_flags_and_refuses_a_file_as_out(source, tmp_path, capsys):
    from teeter import cli

    a_file = tmp_path / "taken.png"
    a_file.write_bytes(b"mine")
    assert cli.main(["render", str(source), "--out", str(a_file), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err == f"teeter render: error: --out {a_file} is a file; a re-render goes to a new folder\n"
    assert a_file.read_bytes() == b"mine"
    assert cli.main(["render", str(source), "--out", str(tmp_path / "y"), "--size", "8", "--quiet"]) == 2
    assert capsys.readouterr().err == "teeter render: error: --size must be 16 to 2048 px (got 8)\n"
    assert cli.main(["render", str(source), "--out", str(source), "--quiet"]) == 2
    assert f"--out {source} is the source dataset" in capsys.readouterr().err


def test_index_margins_equal_the_analytic_baseline(source, tmp_path):
    df = load_index(source).set_index("scene_id")
    result = evaluate(source, "analytic", split="test", progress=False)
    assert result["predictions"]
    for p in result["predictions"]:
        assert df.loc[p["scene_id"], "margin"] == 1000 * p["margin"]
        assert df.loc[p["scene_id"], "near_edge"] == (abs(p["margin"]) < 0.005)
    assert set(df["sampler"]) == {"paper"}
    assert json.loads(df["scene"].iloc[0])["blocks"]


def test_masks_added_to_a_dataset_made_without_them_equal_generated_ones_byte_for_byte(source, tmp_path):
    plain = tmp_path / "plain"
    generate(plain, GenerateConfig(**{**SOURCE.__dict__, "mask": False}), workers=1, progress=False)
    assert load_index(plain)["fall_mask"].isna().all()
    again = tmp_path / "masked"
    rerender(plain, again, masks=True, workers=1, progress=False)
    assert load_index(again).equals(load_index(source))
    assert load_card(again)["parameters"]["mask"] is True
    assert verify(again, full=True) == []
    df = load_index(source)
    assert (df["n_moved"] > 0).any()
    for rel in list(df["mask"]) + list(df["fall_mask"]):
        assert (again / rel).read_bytes() == (source / rel).read_bytes(), rel


def test_an_index_made_before_fall_masks_still_verifies_and_gains_them(source, tmp_path):
    import shutil

    import pyarrow.parquet as pq

    from teeter.base.files import checksum

    old = tmp_path / "old"
    shutil.copytree(source, old)
    shutil.rmtree(old / "fall_masks")
    table = pq.read_table(old / "index.parquet")
    later = ["fall_mask", "fall_mask_sha256", "fall_mask_bytes"]
    later += ["critical_block", "critical_stack", "first_moved"]
    table = table.drop_columns(later)
    pq.write_table(table, old / "index.parquet")
    card = load_card(old)
    card["checksums"] = {"index.parquet": checksum(old / "index.parquet")}
    (old / "dataset.json").write_text(json.dumps(card))
    assert verify(old, full=True) == []
    assert "fall_mask" not in load_index(old).columns
    again = tmp_path / "again"
    rerender(old, again, workers=1, progress=False)  # the source has block masks: fall masks too
    assert load_index(again).equals(load_index(source))


def test_each_fall_mask_is_its_block_mask_restricted_to_the_moved_blocks(source):
    import io

    import numpy as np
    from PIL import Image

    from teeter.judge.baselines import analytic_judge
    from teeter.scene.tower import scene_from_dict

    df = load_index(source)
    assert {0} < set(df["n_moved"])
    for _, row in df.iterrows():
        block = np.asarray(Image.open(source / row["mask"]))
        fall = np.asarray(Image.open(io.BytesIO((source / row["fall_mask"]).read_bytes())))
        assert fall.shape == block.shape == (SOURCE.size, SOURCE.size) and fall.dtype == np.uint8
        assert np.array_equal(fall, np.where(np.isin(block - 1, list(row["moved"])) & (block > 0), 255, 0))
        a = analytic_judge(scene_from_dict(json.loads(row["scene"])))
        assert row["critical_block"] == a.critical_block and list(row["critical_stack"]) == a.critical_stack
        exceeded = [t for t in row["first_exceeded"] if not np.isnan(t)]
        want = [k for k, t in enumerate(row["first_exceeded"]) if exceeded and t == min(exceeded)]
        assert list(row["first_moved"]) == want and bool(want) == (not row["stable"])


def test_render_mask_flag_on_a_folder_and_on_a_scene_file(source, tmp_path, capsys):
    from teeter import cli

    out = tmp_path / "m"
    assert cli.main(["render", str(source), "--out", str(out), "--mask", "x.png", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert len(err.splitlines()) == 1 and "--mask takes no path for a dataset" in err and not out.exists()
    scene = tmp_path / "s.json"
    scene.write_text(json.dumps({"blocks": [{"size": [0.2, 0.2, 0.2], "position": [0, 0, 0.1]}]}))
    assert cli.main(["render", str(scene), "--out", str(tmp_path / "s.png"), "--mask"]) == 2
    err = capsys.readouterr().err
    assert len(err.splitlines()) == 1 and "--mask needs a PNG path" in err
    assert not (tmp_path / "s.png").exists()


def test_a_missing_fall_mask_is_named_by_verify_and_made_again_by_a_rerun(source, tmp_path):
    import shutil

    copy = tmp_path / "copy"
    shutil.copytree(source, copy)
    rel = load_index(copy)["fall_mask"].iloc[-1]
    want = (copy / rel).read_bytes()
    (copy / rel).unlink()
    assert verify(copy) == [f"{rel}: missing"]
    generate(copy, SOURCE, workers=1, progress=False)
    assert (copy / rel).read_bytes() == want
    assert (copy / "index.parquet").read_bytes() == (source / "index.parquet").read_bytes()
    (copy / rel).write_bytes(want[:-1] + bytes([want[-1] ^ 1]))
    assert (
        verify(copy) == verify(copy, full=True) == [f"{rel}: contents differ from the SHA-256 in the index"]
    )
