"""The experiments as one table of set-ups: every reader (runs, tables, report, ``teeter score``)
takes what it shows from a set-up's layout, never from the experiment's name."""

from __future__ import annotations

import re
from dataclasses import replace
from pathlib import Path

import pandas as pd

import teeter.experiments
import teeter.experiments.results
from teeter.base.report import Paragraph
from teeter.experiments.cells import cell
from teeter.experiments.report import experiment_sections
from teeter.experiments.setups import (
    CROSS,
    GRID,
    LAYOUTS,
    MODELS,
    SETUPS,
    Setup,
    headline,
    summary,
    tables,
    write_tables,
)
from teeter.judge import paper
from teeter.judge.scoring import metrics

CELLS = {
    "4B-2D-Uni": cell(metrics([True] * 8 + [False] * 2, [0.1] * 7 + [0.7] + [0.9, 0.2])),
    "10B-3D-Uni": cell(metrics([True] * 3 + [False] * 7, [0.2] * 3 + [0.8] * 6 + [0.3])),
}


def test_the_old_names_are_the_one_table() -> None:
    assert teeter.experiments.results.SHOWN is SETUPS is teeter.experiments.SETUPS
    assert teeter.experiments.results.Shown is Setup is teeter.experiments.Setup
    assert {s.layout for s in SETUPS.values()} == {GRID, CROSS, MODELS} == set(LAYOUTS.values())
    assert [s.name for s in SETUPS.values()] == list(teeter.experiments.EXPERIMENTS)
    for s in SETUPS.values():
        assert s.table is None or s.table in paper.TABLES
        assert LAYOUTS[s.layout.name] is s.layout


def test_a_set_up_is_shown_by_its_layout_not_its_name(tmp_path: Path) -> None:
    general = SETUPS["general"]
    other = replace(general, name="other", title="Another grid", figures=False)
    result = {"cells": CELLS, "groups": tuple(CELLS)}
    made, frame = tables(other, result)
    theirs, their_frame = tables(general, result)
    assert [(t.header, t.rows, t.caption) for t in made] == [(t.header, t.rows, t.caption) for t in theirs]
    pd.testing.assert_frame_equal(frame, their_frame)
    assert headline(other, CELLS)["mean"].mean == (0.8 + 0.9) / 2
    assert write_tables(other, result, tmp_path / "other", tmp_path) == []  # no figures asked for
    labels = re.findall(r"\\label\{([^}]+)\}", (tmp_path / "other" / "table.tex").read_text())
    assert labels == ["tab:teeter_other", "tab:teeter_other_1"]
    # under the cross-group layout the same entry gets the cross-group table
    crossed = replace(other, layout=CROSS, table="cross")
    (table,) = tables(crossed, {"cells": {"simple_to_complex": CELLS["4B-2D-Uni"]}})[0]
    assert table.header == ["Setting", "Simple → Complex"]
    assert headline(replace(other, layout=MODELS), CELLS) == {}


def test_the_report_notes_come_from_the_layout() -> None:
    result = {"cells": CELLS, "groups": tuple(CELLS)}
    (note,) = GRID.notes(SETUPS["general"], result)
    assert isinstance(note, Paragraph) and note.text.startswith("Mean over all 2 groups: 85.0")
    assert CROSS.notes(SETUPS["cross"], result) == MODELS.notes(SETUPS["pilot"], result) == []
    sections = experiment_sections({"intra": result, "cross": {"cells": {}}}, Path("."))
    notes = [b for b in sections if isinstance(b, Paragraph) and b.text.startswith("Mean over all")]
    assert len(notes) == 1  # the grid's, none for the cross-group layout


def test_the_summary_keeps_only_set_ups_beside_a_paper_table() -> None:
    pilot = {"lenet": {**CELLS["4B-2D-Uni"], "groups": {}}}
    out = summary({"general": {"cells": CELLS}, "pilot": {"cells": pilot}})
    assert set(out) == {"general", "significance"} and set(out["significance"]) == {"general"}
    assert out["general"]["4B-2D-Uni"] == CELLS["4B-2D-Uni"]


def test_a_prediction_file_fills_each_layout_its_own_way() -> None:
    scored = pd.DataFrame(
        {
            "group": ["4B-2D-Uni"] * 4 + ["10B-3D-Uni"] * 4,
            "stable": [True, True, False, False] * 2,
            "p_fall": [0.1, 0.6, 0.9, 0.8, 0.2, 0.3, 0.7, 0.4],
        }
    )
    per_group = {
        g: metrics(part["stable"].to_numpy(), part["p_fall"].to_numpy())
        for g, part in scored.groupby("group")
    }
    assert GRID.score_cells(SETUPS["general"], scored, per_group) == {
        g: cell(m) for g, m in per_group.items()
    }
    crossed = CROSS.score_cells(SETUPS["cross"], scored, per_group)
    assert crossed["simple_to_complex"]["accuracy"] == per_group["10B-3D-Uni"]["accuracy"] == 0.75
    assert crossed["complex_to_simple"]["accuracy"] == per_group["4B-2D-Uni"]["accuracy"] == 0.75
    assert crossed["simple_to_complex"]["count_blocks"]["n"] == 4
    assert MODELS.score_cells(SETUPS["pilot"], scored, per_group) == {}
