"""Results beside the paper's tables, the summary that opens a report, and ``teeter score``: the
names of the modules that hold them, in one place.

An experiment's result is ``{"cells": {key: cell}, "groups": (...)}``; a cell is one test set's
numbers (:func:`teeter.experiments.cells.cell`). How a result is shown is the set-up's entry in
:data:`teeter.experiments.setups.SETUPS` (its title, the key of the paper's table in
:data:`teeter.judge.paper.TABLES` and its layout). Every table puts beside each accuracy what a trivial
judge scores on the same test cell: the cell's stable rate and a constant predictor that always
gives the cell's majority answer.

- :mod:`teeter.experiments.cells`: a cell's numbers, its test against the constant predictor, aggregates
- :mod:`teeter.experiments.paper_tables`: the tables beside the paper's
- :mod:`teeter.experiments.figures`: accuracy by scene parameter, psychometric curves
- :mod:`teeter.experiments.setups`: the set-ups, their layouts, ``tables``, ``headline``, ``summary``
- :mod:`teeter.experiments.reference_runs`: teeter's paper-size runs a report quotes
- :mod:`teeter.experiments.report`: a report's opening and each experiment's section
- :mod:`teeter.judge.fall_mask_report`: which blocks fall, in a report
- :mod:`teeter.experiments.file_scores`: ``teeter score``

Torch-free, so ``teeter score`` (any model's predictions in the paper's tables) loads no torch.
"""

from __future__ import annotations

from teeter.base.json_files import json_records as json_records
from teeter.base.json_files import write_json as write_json
from teeter.experiments.cells import Aggregate as Aggregate
from teeter.experiments.cells import Significance as Significance
from teeter.experiments.cells import aggregate as aggregate
from teeter.experiments.cells import cell as cell
from teeter.experiments.cells import cell_labels as cell_labels
from teeter.experiments.cells import p_text as p_text
from teeter.experiments.cells import significance as significance
from teeter.experiments.cells import vs_constant as vs_constant
from teeter.experiments.figures import MAX_CURVES as MAX_CURVES
from teeter.experiments.figures import plot_parameters as plot_parameters
from teeter.experiments.figures import plot_psychometric as plot_psychometric
from teeter.experiments.figures import psychometric_curves as psychometric_curves
from teeter.experiments.file_scores import ONE_FILE as ONE_FILE
from teeter.experiments.file_scores import check_coverage as check_coverage
from teeter.experiments.file_scores import constant_predictions as constant_predictions
from teeter.experiments.file_scores import score_file as score_file
from teeter.experiments.file_scores import trained_warnings as trained_warnings
from teeter.experiments.paper_tables import TRIVIAL_NOTE as TRIVIAL_NOTE
from teeter.experiments.paper_tables import blocks_judge_text as blocks_judge_text
from teeter.experiments.paper_tables import grid_frame as grid_frame
from teeter.experiments.reference_runs import PAPER_SIZE_RUNS as PAPER_SIZE_RUNS
from teeter.experiments.reference_runs import PAPER_TRAIN_PER_GROUP as PAPER_TRAIN_PER_GROUP
from teeter.experiments.reference_runs import ReferenceRun as ReferenceRun
from teeter.experiments.reference_runs import paper_size_run as paper_size_run
from teeter.experiments.report import READING as READING
from teeter.experiments.report import code_text as code_text
from teeter.experiments.report import describe_data as describe_data
from teeter.experiments.report import experiment_sections as experiment_sections
from teeter.experiments.report import headline_lines as headline_lines
from teeter.experiments.report import headline_rows as headline_rows
from teeter.experiments.report import headline_table as headline_table
from teeter.experiments.report import made_text as made_text
from teeter.experiments.report import overview as overview
from teeter.experiments.report import source_link as source_link
from teeter.experiments.report import write_report as write_report
from teeter.experiments.setups import SETUPS
from teeter.experiments.setups import Setup as Setup
from teeter.experiments.setups import headline as headline
from teeter.experiments.setups import summary as summary
from teeter.experiments.setups import tables as tables
from teeter.experiments.setups import write_tables as write_tables
from teeter.judge.fall_mask_report import mask_blocks as mask_blocks
from teeter.judge.fall_mask_report import mask_table as mask_table
from teeter.judge.fall_mask_report import plot_fall_masks as plot_fall_masks

Shown = Setup
"""The old name of :class:`teeter.experiments.setups.Setup` (kept for one release)."""

SHOWN = SETUPS
"""The old name of :data:`teeter.experiments.setups.SETUPS` (kept for one release)."""
