"""JSON out: a frame's rows as JSON-ready records and every JSON file written atomically.
It imports nothing of teeter but :mod:`teeter.base.files`, so any module can use it."""

from __future__ import annotations

import json
import math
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
