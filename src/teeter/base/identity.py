"""Whether a folder holds the same run: a recorded identity (the settings that decide a dataset's
or a training run's bytes) compared with the one a new run would record.

:func:`differing` names the settings that differ and :func:`differ` puts them in the words every
refusal uses, so ``generate``, ``train --resume`` and ``render DIR`` refuse a folder made otherwise
by one rule. Torch-free; it reads and writes nothing.
"""

from __future__ import annotations

from typing import Any


def differing(
    recorded: dict[str, Any], wanted: dict[str, Any], defaults: dict[str, Any] | None = None
) -> list[str]:
    """The keys whose values differ between ``recorded`` and ``wanted``, sorted, nested ones
    dotted (``tower.size_sigma``). A key that ``recorded`` lacks (written by an older teeter)
    counts as holding its value in ``defaults`` (None where that lacks it too)."""
    defaults = defaults or {}
    out = []
    for key in sorted(set(recorded) | set(wanted)):
        a, b = recorded.get(key, defaults.get(key)), wanted.get(key)
        if isinstance(a, dict) and isinstance(b, dict):
            inner = defaults.get(key)
            out += [f"{key}.{k}" for k in differing(a, b, inner if isinstance(inner, dict) else None)]
        elif a != b:
            out.append(key)
    return out


def differ(keys: list[str]) -> str:
    """The differing settings in a refusal's words: ``seed, size differ``."""
    return f"{', '.join(keys)} differ"
