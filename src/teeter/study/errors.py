"""The study's user errors."""

from __future__ import annotations

from teeter.base.errors import TeeterError


class StudyError(TeeterError, ValueError):
    """Bad arguments or a file that is not a study."""


class AnswerRejected(StudyError):
    """A participant's request that must change nothing; ``status`` is the HTTP status to answer."""

    def __init__(self, status: int, message: str) -> None:
        super().__init__(message)
        self.status = status
