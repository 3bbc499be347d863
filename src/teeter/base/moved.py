"""teeter's old flat module paths (``teeter.dataset``, ``teeter.scoring``, ...), kept working for one
release: importing one warns (:class:`DeprecationWarning`) and gives the module at its new home."""

from __future__ import annotations

import importlib.abc
import importlib.util
import sys
import warnings
from importlib import import_module
from types import ModuleType
from typing import Any

MOVED = {
    "errors": "base.errors",
    "files": "base.files",
    "report": "base.report",
    "json_files": "base.json_files",
    "identity": "base.identity",
    "storage": "base.storage",
    "scenes": "scene.tower",
    "samplers": "scene.samplers",
    "randomize": "scene.randomize",
    "camera": "scene.camera",
    "engines": "physics.engines",
    "_bullet": "physics.bullet_world",
    "_mujoco": "physics.mujoco_world",
    "protocol": "physics.protocol",
    "statics": "physics.statics",
    "pictures": "rendering.pictures",
    "dataset": "data.dataset",
    "genconfig": "data.genconfig",
    "datafolder": "data.datafolder",
    "ledger": "data.ledger",
    "workers": "data.workers",
    "shards": "data.shards",
    "export": "data.export",
    "verify": "data.verify",
    "rerender": "data.rerender",
    "views": "data.views",
    "scoring": "judge.scoring",
    "paper": "judge.paper",
    "ratings": "judge.ratings",
    "baselines": "judge.baselines",
    "baseline_report": "judge.baseline_report",
    "psychometric": "judge.psychometric",
    "fall_mask_report": "judge.fall_mask_report",
    "training": "learn.training",
    "trainloop": "learn.trainloop",
    "runfolder": "learn.runfolder",
    "inference": "learn.inference",
    "models": "learn.models",
    "feeds": "learn.feeds",
    "towerdataset": "learn.towerdataset",
    "shardstream": "learn.shardstream",
    "mirrored": "learn.mirrored",
    "foldercache": "learn.foldercache",
    "networks": "learn.networks",
    "devices": "learn.devices",
    "checkpoints": "learn.checkpoints",
    "trainconfig": "learn.trainconfig",
    "experiment_runs": "experiments.runs",
    "reproduction": "experiments.reproduction",
    "presets": "experiments.presets",
    "real": "experiments.real",
    "photos": "experiments.photos",
    "results": "experiments.results",
    "file_scores": "experiments.file_scores",
    "experiment_config": "experiments.config",
    "setups": "experiments.setups",
    "cells": "experiments.cells",
    "paper_tables": "experiments.paper_tables",
    "figures": "experiments.figures",
    "experiment_report": "experiments.report",
    "reference_runs": "experiments.reference_runs",
    "explain": "experiments.explain",
}
"""Old module name (``teeter.<old>``) -> its home (``teeter.<new>``); docs/architecture.md has the map.
``teeter.physics``, ``teeter.rendering`` and ``teeter.experiments`` kept their names (now packages
naming the same API)."""


def moved_module(old: str) -> ModuleType:
    """The module ``teeter.<old>`` now is, with a warning that names its new path."""
    new = f"teeter.{MOVED[old]}"
    warnings.warn(
        f"teeter.{old} moved to {new}; import it from there (the old path goes in the next release)",
        DeprecationWarning,
        stacklevel=3,
    )
    return import_module(new)


class OldPaths(importlib.abc.MetaPathFinder, importlib.abc.Loader):
    """Finds ``teeter.<old>`` (and ``teeter.<old>.<sub>``) for the import system."""

    def find_spec(self, name: str, path: Any = None, target: Any = None) -> Any:
        head, _, rest = name.partition(".")
        old = rest.split(".", 1)[0]
        if head == "teeter" and old in MOVED:
            return importlib.util.spec_from_loader(name, self)
        return None

    def create_module(self, spec: Any) -> None:
        return None

    def exec_module(self, module: ModuleType) -> None:
        rest = module.__name__.split(".", 1)[1]
        old, _, sub = rest.partition(".")
        real = moved_module(old)
        if sub:
            real = import_module(f"{real.__name__}.{sub}")
        sys.modules[module.__name__] = real


def install() -> None:
    """Puts :class:`OldPaths` on ``sys.meta_path`` once."""
    if not any(isinstance(f, OldPaths) for f in sys.meta_path):
        sys.meta_path.append(OldPaths())
