"""An experiment's figures: accuracy against each scene parameter alone (beside the paper's and
the constant predictor's) and the psychometric curves of its runs. Torch-free; matplotlib is
imported only when a figure is drawn.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any, Protocol

import pandas as pd

from teeter.base.files import atomic_path
from teeter.judge import paper
from teeter.judge.scoring import read_predictions
from teeter.scene.tower import parse_group


class Titled(Protocol):
    """What a figure reads of a set-up (:class:`teeter.experiments.setups.Setup`)."""

    @property
    def title(self) -> str: ...

    @property
    def table(self) -> str | None: ...


def plot_parameters(shown: Titled, cells: dict[str, Any], out: Path) -> list[Path]:
    """Average accuracy against each scene parameter alone (number of blocks, depth, block sizes),
    ours, the paper's and the constant predictor's; written to ``out/by_parameter.png``."""
    from matplotlib.figure import Figure

    ref = paper.TABLES[shown.table]
    params = {
        "Blocks number": ("n_blocks", paper.BLOCKS),
        "Stacking depth": ("depth", ("2D", "3D")),
        "Block sizes": ("sizes", ("Uni", "NonUni")),
    }
    fig = Figure(figsize=(11, 3.4))
    axes = fig.subplots(1, 3, gridspec_kw={"width_ratios": [2, 1.2, 1.2]})
    for ax, (title, (attr, levels)) in zip(axes, params.items(), strict=True):
        lines: dict[str, list[float]] = {"ours": [], "paper": [], "constant predictor": []}
        for lv in levels:
            gs = [g for g in cells if _attr(g, attr) == lv]
            rs = [ref.cells[g] for g in gs if g in ref.cells]
            lines["ours"].append(_mean([100 * cells[g]["accuracy"] for g in gs]))
            lines["paper"].append(_mean(rs))
            lines["constant predictor"].append(_mean([100 * cells[g]["majority_accuracy"] for g in gs]))
        ax.plot(levels, lines["ours"], "o-", label="ours")
        ax.plot(levels, lines["paper"], "s--", label="paper", color="gray")
        ax.plot(levels, lines["constant predictor"], ":", label="constant predictor", color="k", lw=0.9)
        ax.set_title(title)
        ax.set_ylim(40, 102)
        ax.set_ylabel("mean accuracy (%)")
    axes[0].legend(loc="lower left")
    fig.suptitle(f"{shown.title}: average accuracy for each scene parameter alone")
    fig.tight_layout()
    path = out / "by_parameter.png"
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    return [path]


MAX_CURVES = 6
"""An experiment with more runs than this is drawn as one psychometric curve, its runs pooled."""


def psychometric_curves(folders: dict[str, Path], index: pd.DataFrame) -> dict[str, pd.DataFrame]:
    """The psychometric curve of each run's test predictions (``folders``: run name -> run folder),
    joined to the dataset ``index`` by scene id; one curve of all runs pooled when there are more
    than :data:`MAX_CURVES`. Empty when the index has no margins (a dataset made before them)."""
    from teeter.judge import psychometric

    if "margin" not in index.columns or not folders:
        return {}
    joined = {
        name: psychometric.join(read_predictions(f)[0], index, f"{name} predictions")
        for name, f in folders.items()
    }
    if len(joined) > MAX_CURVES:
        joined = {f"{len(joined)} runs pooled": pd.concat(list(joined.values()), ignore_index=True)}
    return {f"CNN {name}": psychometric.curve_of(j) for name, j in joined.items()}


def plot_psychometric(shown: Titled, curves: dict[str, pd.DataFrame], out: Path, base: Path) -> str:
    """``out/psychometric.png`` of ``curves`` (:func:`psychometric_curves`); its path relative to ``base``."""
    from teeter.judge import psychometric

    path = psychometric.plot(curves, out / "psychometric.png", f"{shown.title}: p_fall by analytic margin")
    return str(path.relative_to(base))


def _mean(xs: Sequence[float]) -> float:
    return sum(xs) / len(xs) if xs else float("nan")


def _attr(group: str, attr: str) -> str:
    g = parse_group(group)
    return f"{g.n_blocks}B" if attr == "n_blocks" else getattr(g, attr)
