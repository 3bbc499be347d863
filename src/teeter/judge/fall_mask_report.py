"""Which blocks fall, in a report: a model's fall-mask metrics beside its baselines (table), how
to read them, and a gallery of pictures, true and predicted fall masks. Torch-free; matplotlib is
imported only when the gallery is drawn.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from teeter.base import report
from teeter.base.files import atomic_path
from teeter.base.report import Figure, Heading, Paragraph, Table, percent, percent_range


def plot_fall_masks(
    pictures: Sequence[np.ndarray],
    true: Sequence[np.ndarray],
    predicted: Sequence[np.ndarray],
    titles: Sequence[str],
    path: Path,
) -> Path:
    """A gallery, one row per scene: the picture (H x W x 3 uint8), the true fall mask and the
    predicted fall probability (H x W in [0, 1]), side by side; written to ``path``."""
    from matplotlib.figure import Figure as _Figure

    n = len(pictures)
    fig = _Figure(figsize=(6.3, 2.1 * n + 0.3))
    axes = fig.subplots(n, 3, squeeze=False)
    for row, (pic, t, p, title) in enumerate(zip(pictures, true, predicted, titles, strict=True)):
        for ax, image, name in zip(
            axes[row], (pic, t, p), ("picture", "true fall mask", "predicted p(falls)"), strict=True
        ):
            ax.imshow(
                image, cmap=None if image.ndim == 3 else "gray", vmin=0, vmax=1 if image.ndim == 2 else None
            )
            ax.set_xticks([])
            ax.set_yticks([])
            if row == 0:
                ax.set_title(name, fontsize=9)
        axes[row][0].set_ylabel(title, fontsize=7)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=100, format="png")
    return path


def mask_table(scores: dict[str, Any]) -> Table:
    """The fall-mask metrics of a model beside its baselines (:func:`teeter.judge.scoring.mask_scores`)."""

    def row(name: str, judge: dict[str, Any], scenes: int) -> list[str]:
        iou, block, first = judge["mask_iou"], judge["block_accuracy"], judge["first_block_accuracy"]
        return [
            name,
            str(scenes),
            f"{percent(iou['mean'])} ({percent_range(iou['ci95'])})",
            f"{percent(block['accuracy'])} ({percent_range(block['ci95'])}, n={block['n']})",
            f"{percent(first['accuracy'])} ({percent_range(first['ci95'])}, n={first['n']})",
        ]

    crit = scores["critical_stack"]
    rows = [
        row("model", scores["model"], scores["scenes"]),
        row("top block falls", scores["top_block"], scores["scenes"]),
        row("analytic critical sub-stack falls", crit["baseline"], crit["scenes"]),
        row("model, on the same scenes", crit["model"], crit["scenes"]),
    ]
    return Table(
        ["judge", "scenes", "mask IoU, 95% CI", "per-block accuracy", "first block to fall"],
        rows,
        "lrrrr",
        "Fall masks on the unstable test scenes: mask IoU (p >= 0.5), per-block accuracy and first-block "
        "accuracy (in %), beside the top-block and analytic critical sub-stack baselines.",
    )


def mask_blocks(
    scores: dict[str, Any], figure: Path | None, base: Path, title: str = "Which blocks fall"
) -> list[report.Block]:
    """A report section on fall masks: the table, how to read it and the gallery (``figure``, a
    path under ``base``, the report's folder)."""
    blocks: list[report.Block] = [Heading(title, 2), mask_table(scores)]
    blocks.append(
        Paragraph(
            "Mask IoU: per unstable test scene, the intersection over union of the pixels predicted to "
            "fall (p >= 0.5) with the pixels of the blocks that moved in Bullet, averaged over scenes. "
            "Per-block: each block seen in the picture is judged to fall when its pixels' mean "
            "probability is above 0.5. First block: of the blocks judged to fall, the one seen highest in "
            "the picture (else the most probable), against the block(s) whose displacement first exceeded "
            "tau. Baselines: the highest "
            "block(s) fall (the highest first); the analytic judge's critical block and all it carries "
            "fall (the highest of them first), on the scenes it can judge."
        )
    )
    if figure is not None:
        rel = figure.relative_to(base).as_posix() if figure.is_relative_to(base) else str(figure)
        blocks.append(Figure(rel, "Unstable test scenes: picture, true fall mask, predicted", figure))
    return blocks
