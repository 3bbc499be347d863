"""How a command's failures and warnings reach the terminal: a library message written with the
command's own flags, TeeterWarnings as one line each, and stdout's reader having gone away
(``teeter ... | head``) told from a failed write."""

from __future__ import annotations

import argparse
import contextlib
import os
import re
import select
import sys
import warnings
from collections.abc import Iterator
from typing import Any

from teeter.base.errors import TeeterWarning


def command_parser(parser: argparse.ArgumentParser, args: argparse.Namespace) -> argparse.ArgumentParser:
    """The (sub)parser of the command that ``args`` came from."""
    for attr in ("command", "study_command", "photos_command", "which"):
        subs = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
        if not subs:
            break
        if hasattr(args, attr) and getattr(args, attr) in subs[0].choices:
            parser = subs[0].choices[getattr(args, attr)]
    return parser


_PARAM = re.compile(r"`([a-z_]+)(?:=([^`]*))?`")


def flagged(message: str, parser: argparse.ArgumentParser) -> str:
    """A library message with the parameters it names in backticks (`per_group`, `resume=True`,
    `device=cuda`) written as this command's flags (--per-group, --resume, --device cuda);
    a parameter the command has no flag for is left as it is, without its backticks."""
    flags = {a.dest: a.option_strings[-1] for a in parser._actions if a.option_strings}

    def one(m: re.Match[str]) -> str:
        name, value = m.group(1), m.group(2)
        if name not in flags:
            return m.group(0)[1:-1]
        if value is None or value == "True":
            return flags[name]
        return f"{flags[name]} {value}"

    return _PARAM.sub(one, message)


@contextlib.contextmanager
def one_line_warnings(command: str) -> Iterator[None]:
    """While inside, each TeeterWarning is one line ``teeter COMMAND: warning: ...`` on stderr;
    other warnings are shown as Python shows them."""
    shown = warnings.showwarning

    def one_line(message: Any, category: type[Warning], *rest: Any, **kw: Any) -> None:
        if issubclass(category, TeeterWarning):
            sys.stderr.write(f"teeter {command}: warning: {message}\n")
        else:
            shown(message, category, *rest, **kw)

    warnings.showwarning = one_line
    try:
        yield
    finally:
        warnings.showwarning = shown


def stdout_gone() -> bool:
    """Whether stdout is a pipe or socket whose reader has closed it (``teeter ... | head``)."""
    try:
        poll = select.poll()
        poll.register(sys.stdout.fileno(), select.POLLOUT)
        return any(events & (select.POLLERR | select.POLLHUP) for _, events in poll.poll(0))
    except (AttributeError, OSError, ValueError):  # no poll (Windows), or stdout closed or replaced
        return False


def quiet_stdout() -> None:
    """Point stdout at os.devnull, so that the flush at exit finds no closed pipe to complain of."""
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, sys.stdout.fileno())
    os.close(devnull)
