"""The ``teeter`` command: a thin layer over the Python API.

Every user error ends in one line on stderr and exit status 2.

Each command is a module of this package with ``add_parser(sub)`` (its arguments, help and
defaults) and ``run(args) -> int``; a new command is a new module listed in :data:`COMMANDS`.
"""

from __future__ import annotations

import argparse
import sys
from typing import Any

from teeter import __version__
from teeter.base.errors import TeeterError
from teeter.cli import (
    baseline,
    experiment,
    export,
    generate,
    models,
    photos,
    predict,
    render,
    reproduce,
    scene,
    score,
    shards,
    sheet,
    show,
    simulate,
    study,
    train,
    trajectories,
    verify,
    video,
)
from teeter.cli.common import Choices as Choices
from teeter.cli.common import Default as Default
from teeter.cli.common import Parser
from teeter.cli.common import UsageError as UsageError
from teeter.cli.common import given as given
from teeter.cli.options import DEVICE_HELP as DEVICE_HELP
from teeter.cli.options import PRETRAINED_HELP as PRETRAINED_HELP
from teeter.cli.output import command_parser, one_line_warnings, quiet_stdout, stdout_gone
from teeter.cli.output import flagged as flagged
from teeter.cli.scheduler import SCHEDULER_TIMEOUT as SCHEDULER_TIMEOUT

COMMANDS: tuple[Any, ...] = (
    generate,
    simulate,
    baseline,
    scene,
    render,
    show,
    sheet,
    verify,
    shards,
    export,
    trajectories,
    video,
    train,
    predict,
    models,
    experiment,
    reproduce,
    photos,
    score,
    study,
)
"""The command modules, in the order ``teeter --help`` lists them."""

cmd_generate = generate.run
cmd_simulate = simulate.run
cmd_baseline = baseline.run
cmd_scene = scene.run
cmd_render = render.run
cmd_show = show.run
cmd_sheet = sheet.run
cmd_verify = verify.run
cmd_shards = shards.run
cmd_export = export.run
cmd_trajectories = trajectories.run
cmd_video = video.run
cmd_train = train.run
cmd_predict = predict.run
cmd_models = models.run
cmd_experiment = experiment.run
cmd_experiment_real = experiment.run_real
cmd_reproduce = reproduce.run
cmd_photos_fetch = photos.run_fetch
cmd_score = score.run
cmd_study_create = study.run_create
cmd_study_serve = study.run_serve
cmd_study_status = study.run_status
cmd_study_export = study.run_export
cmd_study_add_model = study.run_add_model
cmd_study_analyze = study.run_analyze


def build_parser() -> argparse.ArgumentParser:
    """The ``teeter`` parser, every command's own ``add_parser`` in turn."""
    p = Parser(prog="teeter", description="Visual physical-stability prediction for block towers.")
    p.add_argument("--version", action="version", version=f"teeter {__version__}")
    sub = p.add_subparsers(dest="command", required=True, parser_class=Parser)
    for command in COMMANDS:
        command.add_parser(sub)
    return p


def main(argv: list[str] | None = None) -> int:
    """Run one command; a user error (TeeterError, a missing file) or a failed read or write (a full
    disk, a permission) is one line and exit status 2. Output piped into a reader that stops early
    (``teeter models --json | head -3``) ends quietly with status 0."""
    parser = build_parser()
    args = parser.parse_args(argv)
    args.argv = list(sys.argv[1:] if argv is None else argv)
    with one_line_warnings(args.command):
        try:
            code = int(args.func(args) or 0)
            sys.stdout.flush()  # here, not at exit, so that a full disk or a closed pipe is seen below
            return code
        except (TeeterError, FileNotFoundError) as e:
            message = flagged(str(e), command_parser(parser, args))
            sys.stderr.write(f"teeter {args.command}: error: {message}\n")
            return 2
        except OSError as e:
            if isinstance(e, BrokenPipeError) and stdout_gone():
                quiet_stdout()
                return 0
            from teeter.base.files import os_error_text

            sys.stderr.write(
                f"teeter {args.command}: error: {os_error_text(e)}; every file written before it is whole "
                "(rerun the same command once it is fixed)\n"
            )
            return 2
        except KeyboardInterrupt:
            sys.stderr.write("teeter: interrupted; rerun the same command to resume\n")
            return 130
