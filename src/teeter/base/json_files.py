"""JSON out: a frame's rows as JSON-ready records, every JSON file written atomically, and the record
every results file carries of what made it (:class:`MadeBy`, :func:`write_results`). It imports
nothing of teeter but :mod:`teeter.base.files` (and ``teeter.versions`` when asked), so any module can
use it."""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pandas as pd

from teeter.base.files import atomic_write


def json_records(frame: pd.DataFrame) -> list[dict[str, Any]]:
    """Rows of ``frame`` as JSON-ready records: Python values, NaN and infinities as None."""
    return [
        {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in row.items()}
        for row in frame.astype(object).to_dict("records")
    ]


def write_json(path: str | Path, data: Any, *, indent: int | None = 2) -> None:
    """``data`` as JSON at ``path`` (``indent`` spaces a level, None: one line) and a newline,
    atomically: the one writer of every JSON file teeter makes whole (cards, run records,
    results), so each is written the same way and never half."""
    atomic_write(path, (json.dumps(data, indent=indent, default=str) + "\n").encode())


MADE_BY = ("parameters", "command", "versions")
"""The keys a results file holds beside its numbers (:class:`MadeBy`)."""


@dataclass(frozen=True)
class MadeBy:
    """What made a results file (results.json, eval.json), recorded in it beside the numbers: the
    command (None where Python called), the parameters that decide the numbers, and the versions of
    teeter (with its git commit) and of the libraries that computed them."""

    command: str | None
    parameters: Mapping[str, Any]
    versions: Mapping[str, Any]

    def __post_init__(self) -> None:
        # held as JSON holds them (tuples as lists), so what a writer returns equals what a reader reads
        for name in ("parameters", "versions"):
            object.__setattr__(self, name, json.loads(json.dumps(dict(getattr(self, name)), default=str)))

    @classmethod
    def now(cls, command: str | None, parameters: Mapping[str, Any], *packages: str) -> MadeBy:
        """This run's record: ``parameters``, the versions of ``packages``."""
        from teeter import versions

        return cls(command, parameters, versions(*packages))

    @classmethod
    def of(cls, record: Mapping[str, Any]) -> MadeBy:
        """The record a results file already holds."""
        return cls(record.get("command"), record.get("parameters") or {}, record.get("versions") or {})

    def stamp(self, numbers: Mapping[str, Any]) -> dict[str, Any]:
        """``numbers`` with this record beside them, as every results file holds them."""
        kept = {k: v for k, v in numbers.items() if k not in MADE_BY}
        made = {"parameters": dict(self.parameters), "command": self.command, "versions": dict(self.versions)}
        return {**kept, **made}


def write_results(
    path: str | Path, numbers: Mapping[str, Any], made: MadeBy, *, indent: int | None = 2
) -> dict[str, Any]:
    """The one writer of results files: ``numbers`` stamped with ``made`` (:meth:`MadeBy.stamp`),
    written whole by :func:`write_json`; returns what it wrote."""
    record = made.stamp(numbers)
    write_json(path, record, indent=indent)
    return record
