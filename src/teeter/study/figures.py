"""The study report's figures: accuracy per scene parameter, rating histograms, human-versus-model
scatter plots and the failure galleries, each saved as a PNG under the report's figures/."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from teeter import __version__
from teeter.base.files import atomic_path
from teeter.study.agreement import PARAMETERS, _by
from teeter.study.answers import Pictures
from teeter.study.ratings import RATINGS


def _figures(
    per_param: dict[str, list[dict[str, Any]]],
    hist_h: list[int],
    hist_m: list[int] | None,
    with_p: pd.DataFrame,
    galleries: dict[str, pd.DataFrame],
    pictures: Pictures,
    figs: Path,
    gallery: int,
) -> dict[str, str]:
    from matplotlib.figure import Figure

    made: dict[str, str] = {}
    fig = Figure(figsize=(11, 3.4))
    axes = fig.subplots(1, 3, gridspec_kw={"width_ratios": [4, 2, 2]})
    for ax, (col, title) in zip(axes, PARAMETERS, strict=True):
        rows = per_param[col]
        labels = [f"{r['value']}B" if col == "n_blocks" else str(r["value"]) for r in rows]
        x = np.arange(len(rows))
        ax.plot(x, [r["human"] for r in rows], "o-", label="human")
        if any(r["model"] is not None for r in rows):
            ax.plot(x, [np.nan if r["model"] is None else r["model"] for r in rows], "s--", label="model")
        ax.set_xticks(x, labels)
        ax.set_ylim(0, 105)
        ax.set_title(title)
        ax.set_ylabel("accuracy (%)")
        ax.grid(alpha=0.3)
    axes[0].legend(loc="lower left")
    fig.suptitle("Average accuracy for each scene parameter")
    fig.tight_layout()
    made["parameters"] = _save(fig, figs / "parameters_alone.png")

    fig = Figure(figsize=(9 if hist_m else 4.5, 3.4))
    axes = fig.subplots(1, 2 if hist_m else 1, squeeze=False)
    names = [f"{n}\n{name.replace(' ', chr(10), 1)}" for n, name, _ in RATINGS]
    axes[0][0].bar(range(1, 6), hist_h, color="#4a7ab8")
    axes[0][0].set_title("Human ratings")
    axes[0][0].set_xticks(range(1, 6), names, fontsize=7)
    if hist_m:
        axes[0][1].bar(range(1, 6), hist_m, color="#c0703a")
        axes[0][1].set_title("Model confidence P(stable), 5 bins")
        axes[0][1].set_xticks(range(1, 6), ["[0,.2)", "[.2,.4)", "[.4,.6)", "[.6,.8)", "[.8,1]"], fontsize=8)
    for ax in axes[0]:
        ax.set_ylabel("answers")
    fig.tight_layout()
    made["histograms"] = _save(fig, figs / "histograms.png")

    if len(with_p):
        rng = np.random.default_rng(0)
        for col, title in PARAMETERS:
            values = [v for v, _ in _by(with_p, col)]
            fig = Figure(figsize=(3 * len(values), 3))
            axes = fig.subplots(1, len(values), squeeze=False, sharey=True)
            for ax, v in zip(axes[0], values, strict=True):
                f = with_p[with_p[col] == v]
                ax.scatter(f["rating"] + rng.uniform(-0.15, 0.15, len(f)), f["p_stable"], s=12, alpha=0.6)
                ax.set_title(f"{v}B" if col == "n_blocks" else str(v))
                ax.set_xticks(range(1, 6))
                ax.set_xlim(0.5, 5.5)
                ax.set_ylim(-0.05, 1.05)
                ax.set_xlabel("human rating")
                ax.grid(alpha=0.3)
            axes[0][0].set_ylabel("model P(stable)")
            fig.suptitle(f"Human vs model by {title.lower()}")
            fig.tight_layout()
            made[f"scatter_{col}"] = _save(fig, figs / f"scatter_{col}.png")

    from PIL import Image

    for kind, frame in galleries.items():
        shown = frame.head(gallery)
        if shown.empty:
            continue
        fig = Figure(figsize=(2.2 * len(shown), 2.6))
        axes = fig.subplots(1, len(shown), squeeze=False)
        for ax, (_, r) in zip(axes[0], shown.iterrows(), strict=True):
            path = pictures.path(r["scene_id"])
            if path is not None:
                ax.imshow(np.asarray(Image.open(path).convert("RGB")))
            else:
                ax.text(0.5, 0.5, "image not found", ha="center", va="center")
            ax.set_title(
                f"{r['scene_id']}\nhuman {r['mean_rating']:.1f}, p_fall {r['p_fall']:.2f}", fontsize=7
            )
            ax.axis("off")
        fig.tight_layout()
        made[f"gallery_{kind}"] = _save(fig, figs / f"gallery_{kind}.png")
    return made


def _save(fig: Any, path: Path) -> str:
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110, format="png", metadata={"Software": f"teeter {__version__}"})
    return f"figures/{path.name}"
