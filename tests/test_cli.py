"""The command line as a thin layer: library defaults, user errors as one line, bugs as tracebacks."""

from __future__ import annotations

import argparse
import inspect
import subprocess
import sys
from pathlib import Path

import pytest

from teeter import cli
from teeter.dataset import DatasetError, GenerateConfig
from teeter.errors import TeeterError
from teeter.views import contact_sheets


def _options(parser: argparse.ArgumentParser) -> list[argparse.Action]:
    out = []
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for sub in action.choices.values():
                out += _options(sub)
        elif action.option_strings:
            out.append(action)
    return out


def test_every_library_default_the_cli_shows_exists_and_none_is_restated() -> None:
    defaults = [a.default for a in _options(cli.build_parser()) if isinstance(a.default, cli.Default)]
    assert len(defaults) >= 30
    for d in defaults:
        d.value()  # a misspelt field or keyword raises here
    args = cli.build_parser().parse_args(["sheet", "data", "--out", "o"])
    assert cli.given(args, "per_group") == {}
    assert (
        str(args.per_group) == str(inspect.signature(contact_sheets).parameters["per_group"].default) == "8"
    )
    args = cli.build_parser().parse_args(["generate", "--out", "o", "--per-group", "3"])
    assert cli.given(args, "per_group", "size", "seed") == {"per_group": 3}
    assert str(args.size) == str(GenerateConfig.__dataclass_fields__["size"].default)
    args = cli.build_parser().parse_args(["reproduce", "--out", "o"])
    assert cli.given(args, "sampler") == {} and args.balanced is None
    from teeter.experiments import Preset
    from teeter.samplers import DEFAULT_SAMPLER

    assert str(args.sampler) == Preset.__dataclass_fields__["sampler"].default == DEFAULT_SAMPLER
    assert GenerateConfig().sampler == DEFAULT_SAMPLER  # the paper's groups' own (None: by the groups)
    args = cli.build_parser().parse_args(["reproduce", "--out", "o", "--sampler", "calibrated", "--natural"])
    assert cli.given(args, "sampler") == {"sampler": "calibrated"} and args.balanced is False


def test_sheet_cli_makes_as_many_towers_per_group_as_the_function(data: Path, tmp_path: Path) -> None:
    from PIL import Image

    assert cli.main(["sheet", str(data), "--out", str(tmp_path / "cli")]) == 0
    made = contact_sheets(data, tmp_path / "py")
    for path in made:
        assert Image.open(path).size == Image.open(tmp_path / "cli" / path.name).size


def test_flag_names_are_the_cli_s_the_library_names_parameters(data: Path, tmp_path: Path, capsys) -> None:
    from teeter.dataset import generate

    with pytest.raises(
        DatasetError, match=r"^`per_group` must be a whole number from 1 to 10000000 \(got 0\)$"
    ):
        generate(tmp_path / "x", GenerateConfig(per_group=0))
    with pytest.raises(DatasetError, match=r"^`nudges` must be a whole number from 0 to 100 \(got -1\)$"):
        generate(tmp_path / "x", GenerateConfig(nudges=-1))
    assert cli.main(["generate", "--out", str(tmp_path / "x"), "--nudges", "-1", "--quiet"]) == 2
    assert (
        capsys.readouterr().err
        == "teeter generate: error: --nudges must be a whole number from 0 to 100 (got -1)\n"
    )
    parser = cli.build_parser()
    train = parser._subparsers._group_actions[0].choices["train"]
    assert cli.flagged("`device=cuda` asked for; `resume=True` or another `out`", train) == (
        "--device cuda asked for; --resume or another --out"
    )
    assert cli.flagged("`per_shard` and `size` must", train) == "per_shard and --size must"


def test_every_user_error_class_is_a_teeter_error() -> None:
    from teeter.baselines import BaselineError
    from teeter.models import ModelError
    from teeter.rendering import RenderError
    from teeter.scenes import SceneError, parse_group
    from teeter.study import StudyError
    from teeter.training import TrainError

    for cls in (BaselineError, DatasetError, ModelError, RenderError, SceneError, StudyError, TrainError):
        assert issubclass(cls, TeeterError) and issubclass(cls, ValueError), cls
    assert issubclass(cli.UsageError, TeeterError)
    with pytest.raises(SceneError, match="valid groups"):
        parse_group("5B-2D-Uni")


def test_a_bug_is_not_a_user_error_it_keeps_its_traceback(data: Path, tmp_path: Path, monkeypatch) -> None:
    """A ValueError that is no TeeterError (a numpy or pandas bug) escapes cli.main instead of
    printing as one line with exit status 2."""
    import teeter.views

    def broken(*args: object, **kw: object) -> list[Path]:
        return [Path(str(int("not a number")))]

    monkeypatch.setattr(teeter.views, "contact_sheets", broken)
    with pytest.raises(ValueError, match="invalid literal"):
        cli.main(["sheet", str(data), "--out", str(tmp_path / "s")])


def test_the_non_learning_modules_load_no_torch() -> None:
    code = (
        "import sys\n"
        "import teeter.dataset, teeter.baselines, teeter.study, teeter.views, teeter.cli\n"
        "import teeter.results, teeter.scoring, teeter.real, teeter.pictures\n"
        "teeter.cli.build_parser()\n"
        "print(sorted(m for m in sys.modules if m == 'torch' or m.startswith('torch.')))\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert done.stdout.strip() == "[]", done.stdout


def test_an_unknown_device_is_one_line_before_anything_is_written(data: Path, tmp_path: Path, capsys) -> None:
    out = tmp_path / "run"
    argv = ["train", "--data", str(data), "--out", str(out), "--device", "tpu", "--epochs", "1", "--quiet"]
    assert cli.main(argv) == 2
    assert capsys.readouterr().err == (
        "teeter train: error: --device must be auto, cpu, cuda, cuda:N or mps, got 'tpu'\n"
    )
    assert not out.exists()
