"""The command line as a thin layer: library defaults, user errors as one line, bugs as tracebacks."""

from __future__ import annotations

import argparse
import inspect
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from teeter import cli
from teeter.base.errors import TeeterError
from teeter.data.dataset import DatasetError, GenerateConfig, load_index
from teeter.data.views import contact_sheets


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
    from teeter.scene.samplers import DEFAULT_SAMPLER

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
    from teeter.data.dataset import generate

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
    from teeter.judge.baselines import BaselineError
    from teeter.learn.models import ModelError
    from teeter.learn.training import TrainError
    from teeter.rendering.renderer import RenderError
    from teeter.scene.tower import SceneError, parse_group
    from teeter.study import StudyError

    for cls in (BaselineError, DatasetError, ModelError, RenderError, SceneError, StudyError, TrainError):
        assert issubclass(cls, TeeterError) and issubclass(cls, ValueError), cls
    assert issubclass(cli.UsageError, TeeterError)
    with pytest.raises(SceneError, match="valid groups"):
        parse_group("5B-2D-Uni")


def test_a_bug_is_not_a_user_error_it_keeps_its_traceback(data: Path, tmp_path: Path, monkeypatch) -> None:
    """A ValueError that is no TeeterError (a numpy or pandas bug) escapes cli.main instead of
    printing as one line with exit status 2."""
    import teeter.data.views

    def broken(*args: object, **kw: object) -> list[Path]:
        return [Path(str(int("not a number")))]

    monkeypatch.setattr(teeter.data.views, "contact_sheets", broken)
    with pytest.raises(ValueError, match="invalid literal"):
        cli.main(["sheet", str(data), "--out", str(tmp_path / "s")])


def test_the_non_learning_modules_load_no_torch() -> None:
    code = (
        "import sys\n"
        "import teeter.data.dataset, teeter.judge.baselines, teeter.study, teeter.data.views, teeter.cli\n"
        "import teeter.experiments.results, teeter.judge.scoring, teeter.experiments.real\n"
        "import teeter.rendering.pictures\n"
        "import teeter.learn.trainconfig, teeter.experiments, teeter.learn.checkpoints\n"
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


def test_train_prints_its_accuracy_beside_each_test_groups_majority_answer(
    data: Path, tmp_path: Path, capsys
) -> None:
    out = tmp_path / "run"
    argv = ["train", "--data", str(data), "--out", str(out), "--model", "towernet-s", "--size", "32"]
    assert cli.main([*argv, "--epochs", "1", "--quiet"]) == 0
    said = capsys.readouterr().out
    groups = json.loads((out / "eval.json").read_text())["groups"]
    constant = sum(g["majority_accuracy"] * g["n"] for g in groups.values()) / sum(
        g["n"] for g in groups.values()
    )
    assert f"constant predictor (each test group's majority) {100 * constant:.1f}%" in said
    assert re.search(
        r"(significantly (above|below) it|not significantly different from it) \(exact McNemar p", said
    )


# --- --help: true, complete and without torch -----------------------------------------------


def _parsers(
    parser: argparse.ArgumentParser, path: tuple[str, ...] = ()
) -> list[tuple[tuple[str, ...], argparse.ArgumentParser]]:
    """Every (sub)parser under ``parser`` with the words that reach it, nested ones included."""
    out = [(path, parser)]
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                out += _parsers(sub, (*path, name))
    return out


@pytest.mark.slow
def test_no_command_s_help_imports_torch() -> None:
    """`teeter ... --help` for every command and subcommand, in one fresh process, in walk order:
    torch is still not loaded after the last."""
    code = (
        "import argparse, contextlib, io, sys\n"
        "from teeter import cli\n"
        "def walk(parser, path):\n"
        "    yield path\n"
        "    for a in parser._actions:\n"
        "        if isinstance(a, argparse._SubParsersAction):\n"
        "            for name, sub in a.choices.items():\n"
        "                yield from walk(sub, [*path, name])\n"
        "for path in walk(cli.build_parser(), []):\n"
        "    with contextlib.redirect_stdout(io.StringIO()) as out, contextlib.suppress(SystemExit):\n"
        "        cli.main([*path, '--help'])\n"
        "    assert out.getvalue().startswith('usage: teeter'), path\n"
        "    print(' '.join(['teeter', *path]), 'torch' in sys.modules)\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    lines = done.stdout.splitlines()
    assert len(lines) == len(_parsers(cli.build_parser())) >= 25 and "teeter study create False" in lines
    assert [line for line in lines if not line.endswith(" False")] == [], "the first imports torch"


def _code_choices() -> dict[str, tuple[str, ...]]:
    """The tuple the library validates each option with, by dest ("command dest" where commands differ)."""
    from teeter.data.dataset import SPLITS
    from teeter.data.export import FORMATS
    from teeter.data.verify import LEVELS
    from teeter.experiments import PRESETS
    from teeter.judge.baselines import METHODS
    from teeter.judge.baselines import SPLITS as HALVES
    from teeter.learn.models import MODEL_NAMES, TARGETS
    from teeter.learn.reader_config import TRAIN_MODELS
    from teeter.learn.training import MIRRORS
    from teeter.physics.simulation import ENGINES
    from teeter.scene.camera import FRAMINGS
    from teeter.scene.samplers import SAMPLERS
    from teeter.study.feedback import FEEDBACK
    from teeter.study.ratings import CANNOT_TELL_CHOICES

    return {
        "model": MODEL_NAMES,
        "target": TARGETS,
        "mirror": MIRRORS,
        "framing": FRAMINGS,
        "engine": ENGINES,
        "sampler": tuple(SAMPLERS),
        "verify": LEVELS,
        "preset": PRESETS,
        "cannot_tell": CANNOT_TELL_CHOICES,
        "method": METHODS,
        "generate split": SPLITS,
        "baseline split": HALVES,
        "format": FORMATS,
        "feedback": FEEDBACK,
        "train model": TRAIN_MODELS,
    }


def test_every_choice_is_the_code_s_own_and_the_help_sentence_names_each() -> None:
    """For every option with choices, in every command: the choices are the tuple the library checks
    with (a model added to models but not to the CLI fails here), and the option's help sentence,
    as printed, names every one of them (not only the {a,b,c} metavar)."""
    code = _code_choices()
    seen = set()
    for path, parser in _parsers(cli.build_parser()):
        printed = re.sub(r"\s", "", parser.format_help())
        for action in parser._actions:
            if action.choices is None or isinstance(action, argparse._SubParsersAction):
                continue
            key = f"{' '.join(path)} {action.dest}"
            name = key if key in code else action.dest
            assert name in code, f"{key}: add the tuple the library validates it with to _code_choices"
            assert tuple(action.choices) == tuple(code[name]), key
            assert "%(choices)" not in action.help, f"{key}: say what each choice does"
            sentence = argparse.HelpFormatter(parser.prog)._expand_help(action)
            assert re.sub(r"\s", "", sentence) in printed, key
            for choice in code[name]:
                assert re.search(rf"(?<![\w-]){re.escape(choice)}(?![\w-])", sentence), (key, choice)
            seen.add(name)
    assert seen == set(code)


def test_every_option_has_help_and_every_command_one_line_in_its_parent_s(monkeypatch) -> None:
    monkeypatch.setenv("COLUMNS", "80")
    for path, parser in _parsers(cli.build_parser()):
        printed = parser.format_help().splitlines()
        for action in parser._actions:
            if not isinstance(action, argparse._SubParsersAction):
                assert action.help and action.help != argparse.SUPPRESS, (path, action.dest)
                continue
            for command in action._choices_actions:
                lines = [line.split() for line in printed if line.split()[:1] == [command.dest]]
                assert command.help and [" ".join(w[1:]) for w in lines] == [command.help], (
                    f"teeter {' '.join(path)} --help: {command.dest}'s description, on its line"
                )
    top = cli.build_parser().format_help()
    assert all(f"    {name} " in top for name in cli.build_parser()._subparsers._group_actions[0].choices)


def test_train_help_reads_its_defaults_from_the_config_and_its_flags_work() -> None:
    from teeter.data.verify import DEFAULT_LEVEL
    from teeter.learn.trainconfig import TrainConfig
    from teeter.learn.training import train

    args = cli.build_parser().parse_args(["train", "--data", "d", "--out", "o"])
    assert cli.given(args, "model", "mirror", "target", "verify", "max_train_per_group") == {}
    assert str(args.model) == TrainConfig.model and str(args.mirror) == TrainConfig.mirror
    assert str(args.verify) == DEFAULT_LEVEL == inspect.signature(train).parameters["verify"].default
    argv = ["train", "--data", "d", "--out", "o", "--model", "mobilenet_v3_small", "--mirror", "flip"]
    args = cli.build_parser().parse_args([*argv, "--target", "both", "--max-train-per-group", "5"])
    assert cli.given(args, "model", "mirror", "target", "max_train_per_group") == {
        "model": "mobilenet_v3_small",
        "mirror": "flip",
        "target": "both",
        "max_train_per_group": 5,
    }


@pytest.mark.parametrize(
    ("argv", "named"),
    [
        (
            ["train", "--data", "d", "--out", "o", "--model", "nosuch"],
            "argument --model: invalid choice: 'nosuch'",
        ),
        (["reproduce", "--out", "o", "--preset", "huge"], "argument --preset: invalid choice: 'huge'"),
        (["baseline", "guess", "--data", "d", "--out", "o.json"], "argument METHOD: invalid choice: 'guess'"),
        (
            ["study", "analyze", "--db", "d", "--out", "o", "--cannot-tell", "maybe"],
            "invalid choice: 'maybe'",
        ),
    ],
)
def test_a_value_outside_the_choices_is_one_line_naming_them(argv: list[str], named: str, capsys) -> None:
    with pytest.raises(SystemExit) as exit:
        cli.main(argv)
    err = capsys.readouterr().err
    assert exit.value.code == 2 and err.count("\n") == 1 and named in err, err


# --- output into a pipe whose reader stops early --------------------------------------------


def _into_closed_pipe(argv: list[str]) -> subprocess.CompletedProcess[str]:
    """``python3 -m teeter ARGV`` writing into a pipe whose reader has closed it already, so that its
    first write to stdout fails, as ``teeter ... | head`` does once head has its lines."""
    read, write = os.pipe()
    os.close(read)
    try:
        return subprocess.run(
            [sys.executable, "-m", "teeter", *argv], stdout=write, stderr=subprocess.PIPE, text=True
        )
    finally:
        os.close(write)


@pytest.mark.parametrize(
    "argv",
    [["models", "--json"], ["models"], ["scene", "{DATA}", "{SCENE_ID}"], ["--help"], ["train", "--help"]],
)
def test_output_into_a_pipe_closed_by_its_reader_ends_quietly_with_status_0(
    argv: list[str], data: Path
) -> None:
    sid = str(load_index(data)["scene_id"].iloc[0])
    done = _into_closed_pipe([{"{DATA}": str(data), "{SCENE_ID}": sid}.get(a, a) for a in argv])
    assert (done.returncode, done.stderr) == (0, "")


def test_only_a_stdout_whose_reader_has_gone_counts_as_gone(tmp_path: Path) -> None:
    """The test main makes before it takes a broken pipe for ``| head``: true for a pipe closed by
    its reader, false for a pipe still read and for a file (whose failures are one-line errors)."""
    ask = [
        sys.executable,
        "-c",
        "import sys; from teeter.cli import output; sys.stderr.write(str(output.stdout_gone()))",
    ]

    def gone(stdout: int) -> str:
        return subprocess.run(ask, stdout=stdout, stderr=subprocess.PIPE, text=True, check=True).stderr

    read, write = os.pipe()
    try:
        assert gone(write) == "False"
        os.close(read)
        assert gone(write) == "True"
    finally:
        os.close(write)
    with open(tmp_path / "out.txt", "w") as file:
        assert gone(file.fileno()) == "False"


@pytest.mark.slow
def test_predict_into_head_ends_quietly_with_status_0(data: Path, tmp_path: Path) -> None:
    """``set -o pipefail; teeter predict ... | head -1`` with far more output than a pipe holds, so
    that head is gone while predict still writes; the status is predict's own."""
    from teeter.data.dataset import get_scene
    from teeter.learn.checkpoints import shipped
    from teeter.rendering.renderer import render

    picture = tmp_path / f"tower-{'x' * 200}.png"
    scene = get_scene(data, str(load_index(data)["scene_id"].iloc[0]))
    picture.write_bytes(render(scene, shipped()["paper"].size).png())
    n = 1200
    script = 'set -o pipefail; "$0" -m teeter predict --model paper "$@" | head -1'
    done = subprocess.run(
        ["bash", "-c", script, sys.executable, *[str(picture)] * n], capture_output=True, text=True
    )
    assert (done.returncode, done.stderr) == (0, "")
    line = done.stdout.splitlines()
    assert len(line) == 1 and json.loads(line[0])["image"] == str(picture)
    assert n * (len(line[0]) + 1) > 4 * 65536, "the output must outgrow the pipe for the test to test"


@pytest.mark.skipif(not Path("/dev/full").exists(), reason="no /dev/full to fill")
@pytest.mark.parametrize("argv", [["models", "--json"], ["scene", "{DATA}", "{SCENE_ID}"]])
def test_stdout_on_a_full_disk_is_still_one_line_and_status_2(argv: list[str], data: Path) -> None:
    sid = str(load_index(data)["scene_id"].iloc[0])
    with open("/dev/full", "w") as full:
        done = subprocess.run(
            [
                sys.executable,
                "-m",
                "teeter",
                *({"{DATA}": str(data), "{SCENE_ID}": sid}.get(a, a) for a in argv),
            ],
            stdout=full,
            stderr=subprocess.PIPE,
            text=True,
        )
    assert done.returncode == 2, done.stderr
    assert (
        done.stderr.startswith(f"teeter {argv[0]}: error: No space left on device")
        and done.stderr.count("\n") == 1
    )
