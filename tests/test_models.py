"""The model zoo: every model runs, pretrained weights load from a file or the torch cache or fail clearly;
the Python API around trained models (load_model, teeter.learn.models.get, teeter.predict, dir(teeter))."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
import torch
import torchvision

import teeter
from conftest import TINY_GROUPS
from teeter import cli
from teeter.base.errors import TeeterError
from teeter.data.dataset import load_index
from teeter.learn.checkpoints import ENV, CheckpointError
from teeter.learn.feeds import TowerDataset, decode_image
from teeter.learn.models import MODEL_NAMES, ModelError, StabilityNet, build_model, weights_file
from teeter.learn.training import TrainedModel, predict_images


@pytest.mark.parametrize("name", MODEL_NAMES)
def test_every_model_maps_pictures_to_one_logit(name: str) -> None:
    torch.manual_seed(0)
    model, info = build_model(name)
    model.eval()
    x = torch.randint(0, 256, (2, 3, 64, 64), dtype=torch.uint8)
    out = model(x)
    assert out.shape == (2,) and torch.isfinite(out).all()
    assert info["model"] == name and info["pretrained"] is False and info["parameters"] > 1000
    p = model.p_fall(x)
    assert ((p > 0) & (p < 1)).all()
    assert torch.allclose(model(x.float() / 255.0), out, atol=1e-5)


def test_unknown_model_names_the_valid_ones() -> None:
    with pytest.raises(ModelError, match="towernet.*vgg16"):
        build_model("vgg99")


def _random_torchvision_weights(name: str, path: Path) -> dict[str, torch.Tensor]:
    torch.manual_seed(1)
    state = torchvision.models.get_model(name, weights=None).state_dict()
    torch.save(state, path)
    return state


def test_pretrained_weights_load_from_a_file_and_the_head_is_replaced(tmp_path: Path) -> None:
    f = tmp_path / "resnet18-imagenet.pth"
    state = _random_torchvision_weights("resnet18", f)
    model, info = build_model("resnet18", pretrained=str(f))
    assert isinstance(model, StabilityNet)
    assert torch.equal(model.body.conv1.weight, state["conv1.weight"])
    assert torch.equal(model.body.layer4[1].bn2.running_var, state["layer4.1.bn2.running_var"])
    assert model.body.fc.out_features == 1
    assert info == {**info, "pretrained": True, "weights": str(f)}
    assert torch.allclose(model.mean.flatten(), torch.tensor([0.485, 0.456, 0.406]))


def test_pretrained_weights_come_from_the_torch_cache(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("TORCH_HOME", str(tmp_path))
    with pytest.raises(ModelError, match="no ImageNet weights for mobilenet_v3_small.*`pretrained=FILE`"):
        build_model("mobilenet_v3_small", pretrained=True)
    target = weights_file("mobilenet_v3_small")
    assert target.parent == tmp_path / "hub" / "checkpoints"
    target.parent.mkdir(parents=True)
    state = _random_torchvision_weights("mobilenet_v3_small", target)
    model, info = build_model("mobilenet_v3_small", pretrained=True)
    assert torch.equal(model.body.features[0][0].weight, state["features.0.0.weight"])
    assert info["weights"] == str(target)


@pytest.mark.slow
def test_wrong_or_missing_weight_files_are_one_line_errors(tmp_path: Path) -> None:
    f = tmp_path / "mobilenet.pth"
    _random_torchvision_weights("mobilenet_v3_small", f)
    with pytest.raises(ModelError, match="does not hold resnet18"):
        build_model("resnet18", pretrained=str(f))
    with pytest.raises(ModelError, match="does not exist"):
        build_model("vgg16", pretrained=str(tmp_path / "none.pth"))
    junk = tmp_path / "junk.pth"
    junk.write_bytes(b"not a checkpoint")
    with pytest.raises(ModelError, match="cannot read"):
        build_model("vgg16", pretrained=str(junk))
    with pytest.raises(ModelError, match="no ImageNet weights"):
        build_model("towernet", pretrained=True)


def test_cli_rejects_a_bad_model_with_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    with pytest.raises(SystemExit) as exit:
        cli.main(["train", "--data", str(tmp_path), "--out", str(tmp_path / "r"), "--model", "vgg99"])
    assert exit.value.code == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "invalid choice: 'vgg99'" in err
    assert all(f"'{name}'" in err for name in MODEL_NAMES)


# --- the Python API: loaded models, teeter.learn.models.get, teeter.predict, dir(teeter) ----------


@pytest.fixture
def registry(paper_registry: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    monkeypatch.setenv(ENV, str(paper_registry))
    return paper_registry


def test_a_loaded_model_is_a_named_object_that_still_unpacks_as_net_and_record(
    registry: Path, data: Path
) -> None:
    model = teeter.load_model("paper")
    net, info = teeter.load_model("paper")
    assert (
        isinstance(model, TrainedModel)
        and isinstance(net, StabilityNet)
        and isinstance(model.net, StabilityNet)
    )
    assert info == model.info and model.size == info["size"] == 32 and model.spec == "paper"
    assert info["card"]["name"] == "paper" and info["card"]["groups"] == list(TINY_GROUPS)
    assert "card" not in teeter.load_model(registry / "run").info  # a run folder has no card
    test = load_index(data).query("split == 'test'")
    images = [str(data / p) for p in test["image"]]
    rows = teeter.predict("paper", images)
    assert [r["image"] for r in rows] == images and rows == predict_images(registry / "run", images)
    by_files = model.predict(images)
    assert (
        by_files.tolist() == [r["p_fall"] for r in rows]
        and model.predict(images[0]).tolist() == by_files[:1].tolist()
    )
    by_uint8 = model.predict(torch.stack([decode_image(p, 32) for p in images]))
    floats = torch.stack([x for x, _ in TowerDataset(data, split="test", size=32)])
    assert by_uint8 == pytest.approx(by_files, abs=2e-6) and model.predict(floats) == pytest.approx(
        by_uint8, abs=1e-6
    )
    assert teeter.predict(model, images[0]) == rows[:1]
    with pytest.raises(TeeterError, match="N x 3 x 32 x 32"):
        model.predict(torch.zeros(1, 3, 16, 16))


def test_models_get_loads_a_shipped_model_by_name_and_lists_them_for_another(registry: Path) -> None:
    got = teeter.learn.models.get("paper")
    assert isinstance(got, TrainedModel) and got.info["path"] == str(registry / "paper.pt")
    for wrong in ("papr", str(registry / "run")):  # a run folder is teeter.load_model's
        with pytest.raises(CheckpointError, match="shipped models: paper") as e:
            teeter.learn.models.get(wrong)
        assert "\n" not in str(e.value)


def test_dir_teeter_lists_the_public_api_without_importing_torch() -> None:
    code = (
        "import sys, teeter\nprint(' '.join(dir(teeter)))\nprint(' '.join(teeter.__all__))\n"
        "print(teeter.learn.checkpoints.shipped()['paper'].name)\n"  # a module reached as an attribute
        "print(any(m == 'torch' or m.startswith('torch.') for m in sys.modules))\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    listed, public, name, torch_loaded = done.stdout.splitlines()
    assert name == "paper"
    names = set(listed.split())
    wanted = {
        "generate",
        "simulate",
        "render",
        "load_scene",
        "load_index",
        "TowerDataset",
        "load_model",
        "predict",
    }
    stages = {"scene", "physics", "rendering", "data", "learn", "judge"}
    assert wanted | {"versions", "__version__"} | stages <= names
    assert wanted <= set(public.split()) and {"Any", "import_module", "lru_cache"}.isdisjoint(names)
    assert torch_loaded == "False"
    for name in public.split():
        assert getattr(teeter, name) is not None


def test_the_package_declares_its_type_hints_and_ships_the_marker() -> None:
    tomllib = pytest.importorskip("tomllib")
    root = Path(__file__).resolve().parents[1]
    assert (Path(teeter.__file__).parent / "py.typed").is_file()
    data = tomllib.loads((root / "pyproject.toml").read_text())["tool"]["setuptools"]["package-data"]
    assert "py.typed" in data["teeter"]
