"""The one base class of the errors a user can cause: bad input, a folder that cannot be used.

The command line prints a ``TeeterError`` as one line and exits with status 2; anything else is
a bug and keeps its traceback.
"""


class TeeterError(Exception):
    """A user error whose message says what is wrong and what would be valid."""


class TeeterWarning(UserWarning):
    """Something the user should know that does not stop the work; the command line prints it as
    one line, ``teeter COMMAND: warning: ...``."""


def user_stacklevel() -> int:
    """The ``stacklevel`` for a ``warnings.warn`` in the calling function that names the first
    frame outside teeter: the user's own line, however deep inside teeter the warning is raised."""
    import sys
    from pathlib import Path

    here = Path(__file__).resolve().parents[1]
    frame, level = sys._getframe(1), 1
    while frame is not None and Path(frame.f_code.co_filename).resolve().is_relative_to(here):
        frame, level = frame.f_back, level + 1
    return level
