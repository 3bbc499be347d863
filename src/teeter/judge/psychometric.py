"""Psychometric curves: a judge's p_fall against the tower's signed analytic margin (mm).

The margin (``margin`` in the dataset index, :func:`teeter.data.index.statics_columns`) says how far
the worst sub-stack's centre of mass lies inside (positive) or outside (negative) its support. A
judge that learnt statics answers "falls" below 0 and "stands" above, steeply near 0; one that
learnt shortcuts (height, block count) gives a flat or shifted curve. Each curve bins the towers
by margin and shows, per bin, the judge's mean p_fall with a 95% interval, beside the share of
those towers that fell in Bullet. Torch-free: the CNN's, the baselines' and people's answers
all come in as ``scene_id, p_fall`` joined to the index by scene id.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from teeter.base.errors import TeeterError
from teeter.judge.scoring import wilson

EDGES_MM = (-math.inf, -50.0, -20.0, -10.0, -5.0, -2.0, 0.0, 2.0, 5.0, 10.0, 20.0, 50.0, math.inf)
"""Bin edges (mm) of the signed margin; a bin holds lo < margin <= hi, so margin 0 (the edge,
which statics counts as failing) is in the bin below 0. Finer near 0, where judges differ."""
HUMAN_P_FALL = {1: 1.0, 2: 0.75, 3: 0.5, 4: 0.25, 5: 0.0}
"""A study answer as a fall probability: the 1-5 scale (1 definitely unstable) spaced evenly."""
COLUMNS = ("lo", "hi", "n", "margin", "p_fall", "ci_low", "ci_high", "fell")


class PsychometricError(TeeterError, ValueError):
    """Predictions that cannot be put on a psychometric curve (no margins, no common scenes)."""


def curve(
    margin_mm: Sequence[float | None],
    p_fall: Sequence[float],
    fell: Sequence[bool] | None = None,
    edges: Sequence[float] = EDGES_MM,
) -> pd.DataFrame:
    """One row per non-empty margin bin, ascending (:data:`COLUMNS`): its edges (mm), the number
    of towers, their median margin (mm, where the bin is drawn), the mean p_fall and its 95%
    Wilson score interval, and the share that fell (``fell``; NaN without it).

    The interval treats the bin's summed p_fall as the successes of n trials: exact (Wilson) for
    yes/no answers and conservative for graded ones, since a [0, 1] value of mean p has variance
    at most p(1 - p). Towers without a margin (a floating block: None or NaN) are left out."""
    m = np.asarray([np.nan if v is None else v for v in margin_mm], dtype=float)
    p = np.asarray(p_fall, dtype=float)
    if len(m) != len(p) or (fell is not None and len(fell) != len(p)):
        raise PsychometricError(f"margins, p_fall and outcomes differ in length ({len(m)}, {len(p)})")
    if np.any((p < 0) | (p > 1) | np.isnan(p)):
        raise PsychometricError("p_fall must be a number from 0 to 1 for every tower")
    edges = [float(e) for e in edges]
    if len(edges) < 2 or any(b <= a for a, b in zip(edges, edges[1:])):
        raise PsychometricError(f"bin edges must rise strictly, at least two of them (got {edges})")
    f = np.full(len(p), np.nan) if fell is None else np.asarray(fell, dtype=float)
    keep = ~np.isnan(m)
    m, p, f = m[keep], p[keep], f[keep]
    which = np.searchsorted(edges, m, side="left") - 1
    rows = []
    for k in range(len(edges) - 1):
        sel = which == k
        n = int(sel.sum())
        if not n:
            continue
        mean = float(p[sel].mean())
        low, high = wilson(float(p[sel].sum()), n)
        rows.append(
            {
                "lo": edges[k],
                "hi": edges[k + 1],
                "n": n,
                "margin": float(np.median(m[sel])),
                "p_fall": mean,
                "ci_low": min(low, mean),  # the interval holds the mean; min/max undo rounding at 0 and 1
                "ci_high": max(high, mean),
                "fell": float(f[sel].mean()),
            }
        )
    return pd.DataFrame(rows, columns=list(COLUMNS))


def join(predictions: pd.DataFrame, index: pd.DataFrame, what: str = "predictions") -> pd.DataFrame:
    """``predictions`` (``scene_id``, ``p_fall``, one row per answer) with each scene's ``margin``
    (mm) and ``stable`` label from the dataset ``index``; PsychometricError when the index has no
    margins (a dataset made before them: re-render it, docs/dataset.md) or no scene in common."""
    if "margin" not in index.columns:
        raise PsychometricError(
            "the dataset index has no margin column (made before margins); "
            "teeter render DIR --out DIR2 adds it from the stored geometry"
        )
    joined = predictions[["scene_id", "p_fall"]].merge(
        index[["scene_id", "margin", "stable"]], on="scene_id", how="inner"
    )
    if joined.empty:
        first = predictions["scene_id"].iloc[0] if len(predictions) else "none"
        raise PsychometricError(f"no scene of the {what} is in the dataset (ids like {first})")
    return joined


def curve_of(joined: pd.DataFrame, edges: Sequence[float] = EDGES_MM) -> pd.DataFrame:
    """:func:`curve` of a frame made by :func:`join`."""
    return curve(list(joined["margin"]), list(joined["p_fall"]), list(~joined["stable"].astype(bool)), edges)


def records(table: pd.DataFrame) -> list[dict[str, Any]]:
    """A curve as JSON-ready rows (infinite edges as None), for results files."""
    from teeter.base.json_files import json_records

    return json_records(table)


def from_records(rows: Sequence[dict[str, Any]]) -> pd.DataFrame:
    """A curve back from :func:`records` (None as NaN)."""
    return pd.DataFrame(list(rows), columns=list(COLUMNS)).astype(float)


def plot(curves: Mapping[str, pd.DataFrame], out: str | Path, title: str) -> Path:
    """Draw ``curves`` (label -> :func:`curve` table) on one axis, margin on a symmetric log
    scale, with the share that fell in Bullet from the first curve's towers (dashed) and the edge
    at 0; write the PNG ``out`` atomically."""
    from matplotlib.figure import Figure

    from teeter.base.files import atomic_path

    fig = Figure(figsize=(6.2, 3.8))  # no pyplot: a notebook's own backend stays as it was
    ax = fig.subplots()
    first = next(iter(curves.values()), None)
    if first is not None and len(first) and first["fell"].notna().any():
        ax.plot(first["margin"], first["fell"], "--", color="0.45", lw=1.2, label="fell in Bullet (share)")
    for label, table in curves.items():
        err = [table["p_fall"] - table["ci_low"], table["ci_high"] - table["p_fall"]]
        ax.errorbar(table["margin"], table["p_fall"], yerr=err, fmt="o-", ms=4, capsize=2.5, label=label)
    ax.axvline(0.0, color="k", lw=0.7)
    ax.axhline(0.5, color="k", lw=0.5, ls=":")
    ax.set_xscale("symlog", linthresh=2.0)
    ax.set_ylim(-0.03, 1.03)
    ax.set_xlabel("analytic margin (mm): < 0 a sub-stack overhangs its support, > 0 inside")
    ax.set_ylabel("mean p_fall (95% CI)")
    ax.set_title(title, fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="upper right")
    fig.tight_layout()
    out = Path(out)
    with atomic_path(out) as tmp:
        fig.savefig(tmp, dpi=110, format="png", metadata={"Software": None})
    return out


def caption(family: str, tables: Mapping[str, pd.DataFrame]) -> str:
    """The sentence under a psychometric figure: what is drawn and on how many towers."""
    sizes = ", ".join(f"{label}: {int(t['n'].sum())} towers" for label, t in tables.items())
    return (
        f"Psychometric curve, {family}: mean p_fall per bin of the signed analytic margin (mm; bins "
        f"{', '.join(f'{e:g}' for e in EDGES_MM[1:-1])}), 95% Wilson intervals, beside the share of "
        f"the same towers that fell in Bullet ({sizes})."
    )
