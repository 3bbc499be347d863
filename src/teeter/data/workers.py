"""Running candidates on workers: in order, a bounded number in flight (:func:`ordered_results`),
on any executor (a process pool, a dask Client) or inline (:class:`Inline`), with pool workers that
end when the process that made the pool dies (:func:`end_with`).
"""

from __future__ import annotations

import os
import sys
import threading
import time
from collections import deque
from collections.abc import Callable, Iterator
from typing import Any, TypeVar

from teeter.base.files import process_alive

T = TypeVar("T")


def ordered_results(submit: Callable[[T], Any], tasks: Iterator[T], window: int) -> Iterator[Any]:
    """Yield outcomes in task order, keeping ``window`` tasks in flight.

    ``submit`` returns a future with ``.result()`` (concurrent.futures and dask alike), so the
    consumer can stop the stream at any point and at most ``window`` results wait in memory.
    """
    pending: deque[Any] = deque()
    try:
        for task in tasks:
            pending.append(submit(task))
            if len(pending) >= window:
                yield pending.popleft().result()
        while pending:
            yield pending.popleft().result()
    finally:
        for future in pending:
            future.cancel()


class Inline:
    """A stand-in for an executor that runs each task at once, in this process."""

    class _Done:
        def __init__(self, value: Any) -> None:
            self.value = value

        def result(self) -> Any:
            return self.value

        def cancel(self) -> bool:
            return False

    def submit(self, fn: Callable[..., Any], *args: Any) -> Any:
        return self._Done(fn(*args))


def end_with(parent: int) -> None:
    """Start-up of a pool worker: end it when the process that made the pool dies, so a
    ``kill -9`` of ``generate`` leaves no worker running. Linux delivers SIGKILL at once
    (PR_SET_PDEATHSIG); elsewhere, and as a back-up, a thread polls the parent process id."""
    if sys.platform.startswith("linux"):
        import ctypes
        import signal

        try:
            ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGKILL)  # 1: PR_SET_PDEATHSIG
        except (OSError, AttributeError):
            pass
    ppid = os.getppid()

    def watch() -> None:
        while os.getppid() == ppid:
            time.sleep(0.5)
        os._exit(1)

    if ppid == 1 or not process_alive(parent):  # the parent died before prctl took hold
        os._exit(1)
    threading.Thread(target=watch, daemon=True, name="teeter-parent-watch").start()
