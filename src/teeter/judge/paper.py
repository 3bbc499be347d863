"""The numbers Li et al. report in "To Fall Or Not To Fall", as data.

Every table gives its source (label and caption in ../shared/paper/to-fall-or-not-to-fall.tex) so
that our results can be printed beside the paper's and the difference read off. Accuracies are
in percent as printed; a cell the paper leaves out is absent from its dict (never guessed).
Group names follow :data:`teeter.scene.tower.GROUP_NAMES`, e.g. ``"10B-2D-NonUni"``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

from teeter.base.report import MISSING, Table
from teeter.scene.tower import GROUP_NAMES, parse_group

BLOCKS = ("4B", "6B", "10B", "14B")
COLUMNS = ("2D-Uni", "3D-Uni", "2D-NonUni", "3D-NonUni")
"""The paper's 4 x 4 layout of the 16 groups: rows by number of blocks, columns by stacking
depth and block sizes; group ``f"{block}-{column}"``."""
GRID_HEADER = ("Blocks", *(c.replace("-", " ") for c in COLUMNS))


@dataclass(frozen=True)
class PaperTable:
    """One table of the paper: its cells and where they come from."""

    label: str
    caption: str
    source: str
    cells: dict[str, float]
    note: str = ""
    extra: dict[str, float] = field(default_factory=dict)

    def get(self, key: str) -> float | None:
        return self.cells.get(key)


def _grid(rows: dict[str, tuple[float | None, ...]], columns: tuple[str, ...]) -> dict[str, float]:
    cells: dict[str, float] = {}
    for blocks, values in rows.items():
        for column, value in zip(columns, values, strict=True):
            if value is not None:
                cells[f"{blocks}-{column}"] = value
    return cells


INTRA = PaperTable(
    label="tab:intra_group",
    caption="Intra-group experiment by varying scene parameters.",
    source="Section 'Intra-Group Experiment', Table tab:intra_group "
    "(VGG fine-tuned, 500 train / 500 test per group)",
    cells=_grid(
        {
            "4B": (93.0, 99.2, 93.2, None),
            "6B": (88.8, 91.6, 88.0, None),
            "10B": (76.4, 68.4, 69.8, None),
            "14B": (71.2, 57.0, 74.8, None),
        },
        COLUMNS,
    ),
    note="The paper reports 12 groups: no NonUni-3D column. We run all 16 and leave those 4 cells blank.",
)

SIMPLE_BLOCKS = (4, 6)
COMPLEX_BLOCKS = (10, 14)
"""The paper's cross-group split: simple scenes have 4 or 6 blocks, complex ones 10 or 14."""


def cross_settings(groups: tuple[str, ...]) -> dict[str, tuple[tuple[str, ...], tuple[str, ...]]]:
    """The two cross-group settings of ``groups``, named as :data:`CROSS` names its cells:
    ``{setting: (train groups, test groups)}``."""
    simple = tuple(g for g in groups if parse_group(g).n_blocks in SIMPLE_BLOCKS)
    complex_ = tuple(g for g in groups if parse_group(g).n_blocks in COMPLEX_BLOCKS)
    return {"simple_to_complex": (simple, complex_), "complex_to_simple": (complex_, simple)}


CROSS = PaperTable(
    label="tab:cross_group",
    caption="Cross-group experiment results.",
    source="Section 'Cross-Group Experiment', Table tab:cross_group and its text ('it gets 69.9%')",
    cells={"simple_to_complex": 69.9, "complex_to_simple": 86.9},
    note="simple = 4B and 6B groups, complex = 10B and 14B groups.",
)

GENERAL = PaperTable(
    label="tab:general",
    caption="Results for generalization experiments.",
    source="Section 'Generalization Experiment', Table tab:general "
    "(one model trained on all 16 training halves)",
    cells=_grid(
        {
            "4B": (93.2, 99.0, 95.4, 99.8),
            "6B": (89.0, 94.8, 87.8, 93.0),
            "10B": (83.4, 76.0, 77.2, 74.8),
            "14B": (82.4, 67.2, 78.4, 66.2),
        },
        COLUMNS,
    ),
)

_HUMAN_MODEL: dict[str, tuple[float, float]] = {
    "4B-2D-Uni": (79.1, 91.7),
    "4B-3D-Uni": (93.8, 100.0),
    "4B-2D-NonUni": (72.9, 93.8),
    "4B-3D-NonUni": (92.7, 100.0),
    "6B-2D-Uni": (78.1, 91.7),
    "6B-3D-Uni": (83.3, 93.8),
    "6B-2D-NonUni": (71.9, 87.5),
    "6B-3D-NonUni": (89.6, 93.8),
    "10B-2D-Uni": (67.7, 87.5),
    "10B-3D-Uni": (72.9, 72.9),
    "10B-2D-NonUni": (66.7, 72.9),
    "10B-3D-NonUni": (71.9, 68.8),
    "14B-2D-Uni": (71.9, 79.2),
    "14B-3D-Uni": (68.8, 66.7),
    "14B-2D-NonUni": (71.9, 81.3),
    "14B-3D-NonUni": (59.3, 60.4),
}

HUMAN = PaperTable(
    label="tab:human_test",
    caption="Results from human subject test a and corresponded accuracies from image-based model b "
    "in format a/b for the sampled data.",
    source="Section 'Human Judgment on Synthetic Data', Table tab:human_test, the 'a' of each a/b cell "
    "(8 subjects x 96 images, 6 per group; ratings 1-2 unstable, 4-5 stable)",
    cells={g: h for g, (h, _) in _HUMAN_MODEL.items()},
)

HUMAN_MODEL = PaperTable(
    label="tab:human_test",
    caption=HUMAN.caption,
    source="Section 'Human Judgment on Synthetic Data', Table tab:human_test, the 'b' of each a/b cell "
    "(the image-based model on the same sampled images)",
    cells={g: m for g, (_, m) in _HUMAN_MODEL.items()},
)

CORR_BLOCKS = PaperTable(
    label="tab:corr_blks",
    caption="Correlation coefficients against number of blocks.",
    source="Table tab:corr_blks: Pearson r between human and CNN predictions per number of blocks",
    cells={"4B": 0.479, "6B": 0.656, "10B": 0.437, "14B": 0.485},
    note="Printed under a 'Corr. (%)' header but the values are coefficients in [0, 1], not percent.",
)

CORR_DEPTH = PaperTable(
    label="tab:corr_depth",
    caption="Correlation coefficients against stacking depth.",
    source="Table tab:corr_depth: Pearson r between human and CNN predictions per stacking depth",
    cells={"2D": 0.596, "3D": 0.575},
    note=CORR_BLOCKS.note,
)

CORR_SIZE = PaperTable(
    label="tab:corr_size",
    caption="Correlation coefficients against different block size conditions.",
    source="Table tab:corr_size: Pearson r between human and CNN predictions per block-size condition",
    cells={"Uni": 0.667, "NonUni": 0.587},
    note=CORR_BLOCKS.note,
)

PILOT_NOTE = (
    "Section 'Stability Prediction from Still Images': a pilot on a subset compared LeNet (from scratch), "
    "AlexNet and VGG (fine-tuned from ImageNet); 'VGG Net consistently outperforms the other two'. "
    "No numbers are given."
)

TABLES: dict[str, PaperTable] = {
    "intra": INTRA,
    "cross": CROSS,
    "general": GENERAL,
    "human": HUMAN,
    "human_model": HUMAN_MODEL,
    "corr_blocks": CORR_BLOCKS,
    "corr_depth": CORR_DEPTH,
    "corr_size": CORR_SIZE,
}


def grid(cell: Callable[[str], str | None], *, caption: str = "", skip_empty: bool = False) -> Table:
    """A table in the paper's layout whose cell for each group is ``cell(group)`` (None: "–");
    ``skip_empty`` leaves out rows without any cell."""
    rows = []
    for b in BLOCKS:
        cells = [cell(f"{b}-{c}") for c in COLUMNS]
        if skip_empty and all(c is None for c in cells):
            continue
        rows.append([b, *(MISSING if c is None else c for c in cells)])
    return Table(GRID_HEADER, rows, caption=caption)


def mean_over(table: PaperTable, groups: tuple[str, ...] | None = None) -> float:
    """The paper's mean over ``groups`` (default: every cell it reports)."""
    keys = [g for g in (groups or tuple(table.cells)) if g in table.cells]
    return sum(table.cells[k] for k in keys) / len(keys)


assert set(GENERAL.cells) == set(GROUP_NAMES) and set(HUMAN.cells) == set(GROUP_NAMES)
assert set(cross_settings(GROUP_NAMES)) == set(CROSS.cells)
