"""The paper's three experiments (plus the pilot), their tables beside the paper's, and ``reproduce``:
the names of the modules that hold them, in one place.

- :mod:`teeter.experiments.setups`: the experiments as one table of named set-ups (:data:`SETUPS`)
- :mod:`teeter.experiments.config`: :class:`ExperimentConfig`, what every run shares
- :mod:`teeter.experiments.runs`: :func:`run_setup`, :func:`run_experiments` and each experiment's folder
- :mod:`teeter.experiments.presets`: :class:`Preset`, :func:`preset`, :class:`PhotoPreset`
- :mod:`teeter.experiments.reproduction`: :func:`reproduce`, :func:`reproduce_photo`

The package's other modules: the numbers shown (:mod:`~teeter.experiments.cells`, the tables beside
the paper's :mod:`~teeter.experiments.paper_tables`, :mod:`~teeter.experiments.figures`,
:mod:`~teeter.experiments.report`, :mod:`~teeter.experiments.explain`,
:mod:`~teeter.experiments.reference_runs`), ``teeter score`` (:mod:`~teeter.experiments.file_scores`)
and real photographs (:mod:`~teeter.experiments.real`, :mod:`~teeter.experiments.photos`).
How results are shown (tables, report, results.json's shape) is :mod:`teeter.experiments.results`.
"""

from teeter.base.exports import lazy_exports

__getattr__, __dir__, __all__ = lazy_exports(
    __name__,
    {
        "PILOT_GROUPS": "config",
        "PILOT_MODELS": "config",
        "PRETRAINABLE": "config",
        "ExperimentConfig": "config",
        "Progress": "runs",
        "blocks_judge_of": "runs",
        "check_settings": "runs",
        "finished_run": "runs",
        "reuse_or_run": "runs",
        "run_experiments": "runs",
        "run_setup": "runs",
        "PRESETS": "presets",
        "QUICK_EPOCHS": "presets",
        "QUICK_INTRA_EPOCHS": "presets",
        "QUICK_PER_GROUP": "presets",
        "QUICK_PILOT_EPOCHS": "presets",
        "SHARED_PHOTOS": "presets",
        "PhotoPreset": "presets",
        "Preset": "presets",
        "preset": "presets",
        "example_figure": "reproduction",
        "reproduce": "reproduction",
        "reproduce_photo": "reproduction",
        "EXPERIMENTS": "setups",
        "SETUPS": "setups",
        "RunSpec": "setups",
        "Setup": "setups",
    },
)
