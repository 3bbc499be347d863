"""One test set's numbers (a results cell), how they compare with a constant predictor, and cells
pooled together; the small formats every table and report writes them in, and results.json's writer.

Torch-free: ``teeter score`` and the report code read these.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from teeter.base.report import MISSING
from teeter.judge.scoring import against_constant, blocks_of, wilson


def cell(m: dict[str, Any]) -> dict[str, Any]:
    """A results cell from :func:`teeter.judge.scoring.metrics`: n, accuracy and its Wilson ci95,
    balanced_accuracy, roc_auc, the test cell's ``stable_rate``, ``majority_accuracy`` (a constant
    predictor giving the cell's majority answer), the confusion counts (falls positive) and
    ``vs_constant``, the exact McNemar test of the model against that constant predictor on the
    same scenes (:func:`teeter.judge.scoring.against_constant`: its answer, b, c, p and the verdict
    "above", "below" or "n.s." at p < 0.05)."""
    rate = m["base_rate_stable"]
    return {
        "n": m["n"],
        "accuracy": m["accuracy"],
        "ci95": m["ci95"],
        "balanced_accuracy": m["balanced_accuracy"],
        "roc_auc": m["roc_auc"],
        "stable_rate": rate,
        "majority_accuracy": None if rate is None else max(rate, 1 - rate),
        "confusion": m["confusion"],
        "vs_constant": against_constant(m["confusion"]),
    }


def vs_constant(c: dict[str, Any]) -> dict[str, Any] | None:
    """A cell's McNemar test against its constant predictor: the one it carries, else computed from
    its confusion counts (a results file written before cells carried it); None without them."""
    if c.get("vs_constant"):
        return c["vs_constant"]
    return against_constant(c["confusion"]) if c.get("confusion") else None


@dataclass(frozen=True)
class Significance:
    """How many of an experiment's cells score above their constant predictor, and how many
    significantly above or below it (p < 0.05, exact McNemar against the constant predictor);
    the significant counts are None where a cell carries no confusion counts."""

    cells: int
    above: int | None
    significantly_above: int | None
    significantly_below: int | None
    same_as_constant: int | None
    """Cells whose model gives the constant's answer on every scene (b = c = 0)."""

    def text(self) -> str:
        """ "above the constant predictor in 11 of 16 cells, significantly above (...) in 7, ..."."""
        if self.significantly_above is None:
            return "no constant predictor or confusion counts stored, so no test against the constant"
        out = f"above the constant predictor in {self.above} of {self.cells} cells"
        out += (
            f"; significantly above (p < 0.05, exact McNemar against the constant predictor) in "
            f"{self.significantly_above} of {self.cells}, significantly below in {self.significantly_below}"
        )
        if self.same_as_constant:
            out += f"; {self.same_as_constant} give the constant's answer on every scene"
        return out


def significance(cells: dict[str, Any] | Sequence[dict[str, Any]]) -> Significance:
    """:class:`Significance` of a set of cells (a results file's ``{key: cell}`` or a list)."""
    cs = list(cells.values()) if isinstance(cells, dict) else list(cells)
    tests = [vs_constant(c) for c in cs]
    known = None not in tests

    def count(f: Any) -> int | None:
        return sum(bool(f(t)) for t in tests) if known else None

    return Significance(
        cells=len(cs),
        above=count(lambda t: t["b"] > t["c"]),  # b - c = n (accuracy - the constant's accuracy)
        significantly_above=count(lambda t: t["verdict"] == "above"),
        significantly_below=count(lambda t: t["verdict"] == "below"),
        same_as_constant=count(lambda t: t["b"] + t["c"] == 0),
    )


# --- aggregates -----------------------------------------------------------------------------


@dataclass(frozen=True)
class Aggregate:
    """Several cells together: the mean of their accuracies, the pooled accuracy's Wilson CI over
    all their test scenes, and the mean accuracy of each cell's constant predictor."""

    k: int
    """Cells."""
    n: int
    mean: float
    ci95: tuple[float, float]
    majority: float | None


def aggregate(cells: Sequence[dict[str, Any]]) -> Aggregate:
    """:class:`Aggregate` of ``cells`` (at least one)."""
    n = sum(c["n"] for c in cells)
    correct = round(sum(c["accuracy"] * c["n"] for c in cells))
    majorities = [c.get("majority_accuracy") for c in cells]
    return Aggregate(
        k=len(cells),
        n=n,
        mean=sum(c["accuracy"] for c in cells) / len(cells),
        ci95=wilson(correct, n),
        majority=None if None in majorities else sum(majorities) / len(majorities),
    )


# --- formats ------------------------------------------------------------------------------


def _pct_diff(a: float | None, b: float | None) -> str:
    return MISSING if a is None or b is None else f"{a - b:+.1f}"


def _auc(x: float | None) -> str:
    return MISSING if x is None else f"{x:.3f}"


def _r(x: float | None, digits: int = 1, scale: float = 100.0) -> float | None:
    return None if x is None else round(scale * x, digits)


def p_text(p: float | None) -> str:
    """A p-value for a table: three decimals, "<0.001" below that."""
    if p is None:
        return MISSING
    return "<0.001" if p < 0.001 else f"{p:.3f}"


def _test(c: dict[str, Any]) -> dict[str, Any]:
    return vs_constant(c) or {"p": None, "verdict": MISSING}


def cell_labels(cells: dict[str, Any]) -> tuple[np.ndarray, np.ndarray]:
    """The block count and stable label of every test scene of per-group cells (``{group: cell}``),
    from their confusion counts: all a judge that sees only the block count needs."""
    blocks, stable = [], []
    for g, c in cells.items():
        k = c["confusion"]
        stands, falls = k["tn"] + k["fp"], k["tp"] + k["fn"]
        blocks += [int(blocks_of([g])[0])] * (stands + falls)
        stable += [True] * stands + [False] * falls
    return np.asarray(blocks, dtype=int), np.asarray(stable, dtype=bool)
