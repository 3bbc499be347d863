"""What several commands share: the parser class, the one-line UsageError, library defaults and
choices read lazily (:class:`Default`, :class:`Choices`), and the small converters from flags to
the library's arguments. Nothing here imports a heavy module until a command runs."""

from __future__ import annotations

import argparse
import dataclasses
import functools
import importlib
import inspect
import shlex
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, NoReturn, TypeAlias

from teeter.base.errors import TeeterError


class UsageError(TeeterError, ValueError):
    """Bad command-line input the library does not see: printed as one line, exit status 2."""


class Parser(argparse.ArgumentParser):
    """An ArgumentParser whose error is one line pointing at ``--help``, exit status 2."""

    def error(self, message: str) -> NoReturn:
        sys.stderr.write(f"{self.prog}: error: {message} (see {self.prog} --help)\n")
        raise SystemExit(2)


Subparsers: TypeAlias = "argparse._SubParsersAction[argparse.ArgumentParser]"
"""What a command's ``add_parser`` is given: the ``add_subparsers()`` of its parent."""


class Default:
    """The default of a library parameter (a dataclass field, a function's keyword, or with no
    ``name`` the module constant ``owner`` that a keyword defaults to), shown by ``--help`` and never
    restated here. An option left out keeps a Default, which :func:`given` drops, so the library
    applies its own; nothing is imported until help is printed."""

    def __init__(self, module: str, owner: str, name: str | None = None) -> None:
        self.module, self.owner, self.name = module, owner, name

    def value(self) -> Any:
        obj = getattr(importlib.import_module(f"teeter.{self.module}"), self.owner)
        if self.name is None:
            return obj
        if dataclasses.is_dataclass(obj):
            return {f.name: f.default for f in dataclasses.fields(obj)}[self.name]
        return inspect.signature(obj).parameters[self.name].default

    def __str__(self) -> str:
        return str(self.value())


class Choices(Sequence[str]):
    """The values an option takes: the library's own tuple ``module.name``, the one it validates
    with, read when argparse first needs it (parsing that option, printing help or an error), so
    that building the parser imports none of the heavy modules that hold such tuples. An option
    with Choices needs a metavar, or argparse reads them as the parser is built."""

    def __init__(self, module: str, name: str) -> None:
        self.module, self.name = module, name

    @functools.cached_property
    def values(self) -> tuple[str, ...]:
        return tuple(getattr(importlib.import_module(f"teeter.{self.module}"), self.name))

    def __getitem__(self, i: Any) -> Any:
        return self.values[i]

    def __len__(self) -> int:
        return len(self.values)


def given(args: argparse.Namespace, *names: str) -> dict[str, Any]:
    """The options among ``names`` given on the command line (left-out ones keep a :class:`Default`)."""
    return {n: getattr(args, n) for n in names if not isinstance(getattr(args, n), Default)}


def positive(name: str) -> Callable[[str], int]:
    """An argparse ``type`` for a whole number >= 1, whose errors name the flag ``name``."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} must be a whole number, got {text!r}") from None
        if value < 1:
            raise argparse.ArgumentTypeError(f"{name} must be at least 1, got {value}")
        return value

    return parse


def command_line(args: argparse.Namespace) -> str:
    """The command as typed, for the record an output keeps (``main(argv)`` passes its own argv)."""
    return " ".join(["teeter", *(shlex.quote(a) for a in args.argv)])


def first_line(e: BaseException) -> str:
    """The first line of an exception's message, or its type's name when it has none."""
    text = str(e).strip()
    return text.splitlines()[0] if text else type(e).__name__


def out_file(path: str, flag: str) -> Path:
    """``path`` as a file to write (:func:`teeter.base.files.writable_file`), checked before any work so
    that a bad path writes nothing."""
    from teeter.base.files import writable_file

    return writable_file(path, flag.lstrip("-").replace("-", "_"))


def out_folder(path: str, flag: str = "--out") -> Path:
    """``path`` as a folder to write in (:func:`teeter.base.files.writable_folder`), checked before any
    work; a URL is left to the library."""
    from teeter.base.files import writable_folder

    return Path(path) if "://" in path else writable_folder(path, flag.lstrip("-").replace("-", "_"))


def cannot_write(e: OSError, out: Path) -> UsageError:
    """The one-line error for an OSError met while writing ``out``."""
    from teeter.base.files import target_of

    return UsageError(
        f"cannot write {target_of(getattr(e, 'filename2', None) or e.filename or out)}: {e.strerror}"
    )


def load_scene_arg(path: str) -> Any:
    """The scene file a command was given."""
    from teeter.scene.tower import load_scene

    return load_scene(path)


def camera_arg(args: argparse.Namespace, base: Any = None) -> Any:
    """The Camera asked for by --pitch/--yaw/--fov/--framing/--span: the flags given, over ``base``
    (default: Camera's defaults)."""
    from dataclasses import replace

    from teeter.scene.camera import Camera

    given = {k: getattr(args, k) for k in ("pitch", "yaw", "fov", "framing", "span")}
    return replace(base or Camera(), **{k: v for k, v in given.items() if v is not None})


def groups_arg(spec: str | None) -> tuple[str, ...] | None:
    """The group names of a --train-groups/--test-groups spec (None when left out)."""
    from teeter.scene.tower import parse_groups

    if not spec:
        return None
    try:
        return tuple(g.name for g in parse_groups(spec))
    except ValueError as e:
        raise UsageError(str(e)) from None


def pretrained_arg(value: str | None) -> bool | str:
    """--pretrained as the library takes it: False, True (ImageNet) or a state_dict file."""
    return False if value is None else (True if value == "imagenet" else value)
