"""The experiments as one table of named set-ups (PHYRE-style), read by the runs, the tables, the
figures, the report and ``teeter score`` alike.

Each :class:`Setup` holds its name and title, the key of the paper's table in
:data:`teeter.judge.paper.TABLES`, its train/test split rule (which runs train on which groups and test
on which), how a run's evaluation becomes cells, and its :class:`Layout`: how its cells are shown
("grid": one cell per group in the paper's 4 x 4 layout; "cross": one cell per cross-group setting;
"models": one cell per architecture). The tables and the report read only the layout, the table
key and the title, never an experiment's name.

Torch-free, so ``teeter score`` and the report code load no torch.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import pandas as pd

from teeter.base import report
from teeter.base.files import atomic_path, atomic_write
from teeter.base.report import Paragraph, Table, percent
from teeter.experiments.cells import Aggregate, aggregate, cell, significance
from teeter.experiments.config import PRETRAINABLE, ExperimentConfig
from teeter.experiments.figures import plot_parameters
from teeter.experiments.paper_tables import (
    blocks_judge_text,
    cross_tables,
    grid_frame,
    grid_tables,
    model_tables,
)
from teeter.judge import paper
from teeter.judge.scoring import against_group_constants, blocks_judge, blocks_of, metrics
from teeter.learn.trainconfig import TrainConfig, TrainError
from teeter.scene.tower import parse_group

# --- layouts: how a set-up's cells are shown --------------------------------------------------


@dataclass(frozen=True)
class Layout:
    """How a set-up's cells are laid out and shown; each layout below fills in what it has."""

    name: str
    per_group: bool = False
    """One cell per scene group (so a cell's CI width says how wide a group's is)."""

    def tables(self, setup: Setup, result: dict[str, Any]) -> tuple[list[Table], pd.DataFrame]:
        """The set-up's tables (each with its caption) and the same numbers as a long CSV frame."""
        raise NotImplementedError

    def headline(self, setup: Setup, cells: dict[str, Any]) -> dict[str, Aggregate]:
        """The numbers a reader looks for first, by headline key."""
        return {}

    def notes(self, setup: Setup, result: dict[str, Any]) -> list[report.Block]:
        """What the report says under the set-up's tables."""
        return []

    def score_cells(self, setup: Setup, scored: pd.DataFrame, per_group: dict[str, Any]) -> dict[str, Any]:
        """One prediction file's cells (``scored``: its test scenes with p_fall; ``per_group``: their
        metrics by group); empty where a file cannot fill this layout."""
        return {}


@dataclass(frozen=True)
class Grid(Layout):
    """One cell per group, in the paper's 4 x 4 layout (blocks x depth/sizes)."""

    name: str = "grid"
    per_group: bool = True

    def tables(self, setup: Setup, result: dict[str, Any]) -> tuple[list[Table], pd.DataFrame]:
        reference = paper.TABLES[setup.table]
        return grid_tables(result["cells"], reference), grid_frame(result["cells"], reference)

    def headline(self, setup: Setup, cells: dict[str, Any]) -> dict[str, Aggregate]:
        """The mean over the groups ("mean") and, where some of them are groups the paper's table
        does not report, the mean over the groups both report ("paper_groups"), the one to read
        beside the paper's."""
        if not cells:
            return {}
        out = {"mean": aggregate(list(cells.values()))}
        common = [g for g in paper.TABLES[setup.table].cells if g in cells] if setup.table else []
        if common and set(common) != set(cells):
            out["paper_groups"] = aggregate([cells[g] for g in common])
        return out

    def notes(self, setup: Setup, result: dict[str, Any]) -> list[report.Block]:
        """The means over all groups, over the paper's and over the 4-block ones, the test against
        the constant predictor and the pooled numbers beside the "count the blocks" judge."""
        cells, ref = result["cells"], paper.TABLES[setup.table]
        common = [g for g in ref.cells if g in cells]
        four = [cells[g] for g in cells if parse_group(g).n_blocks == 4]
        text = (
            f"Mean over all {len(cells)} groups: {percent(aggregate(list(cells.values())).mean)}, "
            f"constant predictor {percent(aggregate(list(cells.values())).majority)}."
        )
        if common:
            both = aggregate([cells[g] for g in common])
            text += (
                f" Over the {len(common)} groups the paper reports: ours {percent(both.mean)}, constant "
                f"predictor {percent(both.majority)}, "
                f"paper {percent(paper.mean_over(ref, tuple(common)), scale=1)}."
            )
        if four:
            text += (
                f" Over the 4-block groups: {percent(aggregate(four).mean)}, constant predictor "
                f"{percent(aggregate(four).majority)}."
            )
        sig = significance(cells)
        text += f" Ours is {sig.text()}."
        if result.get("pooled"):
            text += " " + blocks_judge_text(result["pooled"])
        return [Paragraph(text)]

    def score_cells(self, setup: Setup, scored: pd.DataFrame, per_group: dict[str, Any]) -> dict[str, Any]:
        """Every group's test cell."""
        return {g: cell(m) for g, m in per_group.items()}


@dataclass(frozen=True)
class Cross(Layout):
    """One cell per cross-group setting (simple -> complex, complex -> simple)."""

    name: str = "cross"

    def tables(self, setup: Setup, result: dict[str, Any]) -> tuple[list[Table], pd.DataFrame]:
        return cross_tables(result["cells"], paper.TABLES[setup.table])

    def headline(self, setup: Setup, cells: dict[str, Any]) -> dict[str, Aggregate]:
        """Each setting alone."""
        return {k: aggregate([cells[k]]) for k in paper.TABLES[setup.table].cells if k in cells}

    def score_cells(self, setup: Setup, scored: pd.DataFrame, per_group: dict[str, Any]) -> dict[str, Any]:
        """Each setting takes all the test scenes of its test groups (4B/6B or 10B/14B)."""
        out = {}
        for key, (_, test) in paper.cross_settings(tuple(per_group)).items():
            part = scored[scored["group"].isin(test)]
            if test:
                stable = part["stable"].astype(bool).to_numpy()
                out[key] = {
                    **cell(metrics(stable, part["p_fall"].to_numpy())),
                    "count_blocks": blocks_judge(blocks_of(part["group"]), stable),
                }
        return out


@dataclass(frozen=True)
class Models(Layout):
    """One cell per architecture (the pilot): no paper table, no headline."""

    name: str = "models"

    def tables(self, setup: Setup, result: dict[str, Any]) -> tuple[list[Table], pd.DataFrame]:
        return model_tables(result)


GRID, CROSS, MODELS = Grid(), Cross(), Models()
LAYOUTS: dict[str, Layout] = {x.name: x for x in (GRID, CROSS, MODELS)}


# --- runs: which runs train on which groups and test on which ---------------------------------


@dataclass(frozen=True)
class RunSpec:
    """One training run of an experiment: its folder name, its train and test groups, and the
    settings it changes from the experiment's (as TrainConfig fields)."""

    name: str
    train: tuple[str, ...]
    test: tuple[str, ...]
    over: dict[str, Any] = field(default_factory=dict)


def _each_group(ec: ExperimentConfig, groups: tuple[str, ...]) -> list[RunSpec]:
    """Train and test within each group (all 16, not only the paper's 12)."""
    return [RunSpec(g, (g,), (g,), {"epochs": ec.intra_epochs or ec.epochs}) for g in groups]


def _across(ec: ExperimentConfig, groups: tuple[str, ...]) -> list[RunSpec]:
    """Train on simple scenes (4B, 6B) and test on complex ones (10B, 14B), and the reverse."""
    settings = paper.cross_settings(groups)
    if not all(train and test for train, test in settings.values()):
        raise TrainError("the cross-group experiment needs 4B/6B groups and 10B/14B groups in the dataset")
    return [RunSpec(name, train, test) for name, (train, test) in settings.items()]


def _all_groups(ec: ExperimentConfig, groups: tuple[str, ...]) -> list[RunSpec]:
    """One model on the training halves of all groups, tested on every group."""
    return [RunSpec("all", groups, groups)]


def _each_model(ec: ExperimentConfig, groups: tuple[str, ...]) -> list[RunSpec]:
    """The architectures on the pilot groups, as the paper compared them before choosing VGG."""
    pilot = tuple(g for g in ec.pilot_groups if g in groups) or tuple(sorted(groups))
    over = {
        "size": ec.pilot_size or ec.size,
        "epochs": ec.pilot_epochs or ec.epochs,
        "max_train_per_group": ec.pilot_max_train_per_group or ec.max_train_per_group,
    }
    return [
        RunSpec(
            m,
            pilot,
            pilot,
            {
                "model": m,
                "pretrained": ec.pretrained if m in PRETRAINABLE else False,
                "target": ec.target if m.startswith("towernet") else "label",
                **over,
            },
        )
        for m in ec.pilot_models
    ]


# --- cells: how a run's evaluation becomes cells ---------------------------------------------


def _per_test_group(spec: RunSpec, cfg: TrainConfig, ev: dict[str, Any]) -> dict[str, Any]:
    """One cell per group the run was tested on."""
    return {g: cell(ev["groups"][g]) for g in spec.test}


def _pooled_and_groups(spec: RunSpec, cfg: TrainConfig, ev: dict[str, Any]) -> dict[str, Any]:
    """One cell per run: its pooled test metrics, with each test group's inside."""
    return {spec.name: {**cell(ev["pooled"]), "groups": {g: cell(m) for g, m in ev["groups"].items()}}}


def _pooled_and_model(spec: RunSpec, cfg: TrainConfig, ev: dict[str, Any]) -> dict[str, Any]:
    """One cell per run: its pooled test metrics and what the model was (size, epochs, parameters)."""
    info = json.loads((Path(cfg.out) / "config.json").read_text())
    k = against_group_constants(ev["groups"])
    return {
        spec.name: {
            **cell(ev["pooled"]),
            # the groups differ in block count: the trivial judge to beat answers each one's majority
            "majority_accuracy": k["accuracy"],
            "vs_constant": {
                "constant": "each test group's majority",
                **{f: k[f] for f in ("b", "c", "p", "verdict")},
            },
            "pretrained": ev["pretrained"],
            "size": ev["size"],
            "epochs": cfg.epochs,
            "train_seconds": ev["train_seconds"],
            "parameters": info["model_info"]["parameters"],
        }
    }


# --- the table --------------------------------------------------------------------------------


@dataclass(frozen=True, kw_only=True)
class Setup:
    """One named experiment: how it is run and how its cells are shown."""

    name: str
    title: str
    table: str | None
    """Key of the paper's table in :data:`teeter.judge.paper.TABLES` (None: the paper has only text)."""
    layout: Layout
    """How its cells are shown: :data:`GRID`, :data:`CROSS` or :data:`MODELS`."""
    runs: Callable[[ExperimentConfig, tuple[str, ...]], list[RunSpec]]
    """(settings, groups in the dataset) -> the runs: its train/test split rule."""
    cells: Callable[[RunSpec, TrainConfig, dict[str, Any]], dict[str, Any]]
    """(run, its config, its evaluation) -> the cells it fills."""
    figures: bool = False
    """Also plot average accuracy against each scene parameter alone."""
    pooled: bool = False
    """Also keep the pooled metrics of the (single) run."""
    pooled_cells: bool = False
    """Its cells are pooled over several test groups (one per run), so each carries the "count the
    blocks" judge beside it."""


SETUPS: dict[str, Setup] = {
    s.name: s
    for s in (
        Setup(
            name="intra",
            title="Intra-group experiment",
            table="intra",
            layout=GRID,
            runs=_each_group,
            cells=_per_test_group,
            figures=True,
        ),
        Setup(
            name="cross",
            title="Cross-group experiment",
            table="cross",
            layout=CROSS,
            runs=_across,
            cells=_pooled_and_groups,
            pooled_cells=True,
        ),
        Setup(
            name="general",
            title="Generalization experiment",
            table="general",
            layout=GRID,
            runs=_all_groups,
            cells=_per_test_group,
            figures=True,
            pooled=True,
        ),
        Setup(
            name="pilot",
            title="Pilot: what each architecture buys",
            table=None,
            layout=MODELS,
            runs=_each_model,
            cells=_pooled_and_model,
            pooled_cells=True,
        ),
    )
}
"""The experiments in the paper's order."""
EXPERIMENTS = tuple(SETUPS)


# --- what every reader of the table shares ---------------------------------------------------


def tables(setup: Setup, result: dict[str, Any]) -> tuple[list[Table], pd.DataFrame]:
    """One experiment's tables (each with its caption) and the same numbers as a long CSV frame."""
    return setup.layout.tables(setup, result)


def headline(setup: Setup, cells: dict[str, Any]) -> dict[str, Aggregate]:
    """The numbers a reader looks for first: a grid's mean over its groups ("mean"), each
    cross-group setting alone; nothing for the pilot."""
    return setup.layout.headline(setup, cells)


def write_tables(setup: Setup, result: dict[str, Any], out: Path, base: Path) -> list[str]:
    """Write ``out``/table.md|csv|tex (and the figures, whose paths relative to ``base`` it returns)."""
    made, frame = tables(setup, result)
    report.write([b for t in made for b in (Paragraph(t.caption), t)], out / "table.md")
    with atomic_path(out / "table.csv") as tmp:
        frame.to_csv(tmp, index=False)
    labels = [f"tab:teeter_{setup.name}" + (f"_{i}" if i else "") for i in range(len(made))]
    tex = "\n".join(report.latex_table(t, label) for t, label in zip(made, labels, strict=True))
    atomic_write(out / "table.tex", tex.encode())
    if not setup.figures:
        return []
    return [str(p.relative_to(base)) for p in plot_parameters(setup, result["cells"], out)]


def summary(results: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """The part of results.json other tools read: for every experiment beside a paper table, its
    cells as :func:`teeter.experiments.cells.cell` makes them (accuracy a fraction in [0, 1], n test scenes,
    stable_rate, majority_accuracy, balanced_accuracy, ci95, roc_auc, confusion, vs_constant), and
    under ``significance`` each experiment's :class:`teeter.experiments.cells.Significance` (cells above the
    constant predictor, significantly above and below it)."""
    shown = {name: res for name, res in results.items() if SETUPS[name].table is not None}
    out: dict[str, Any] = {
        name: {k: {f: v for f, v in c.items() if f != "groups"} for k, c in res["cells"].items()}
        for name, res in shown.items()
    }
    out["significance"] = {name: asdict(significance(res["cells"])) for name, res in shown.items()}
    return out
