"""Running the experiments: every run of a set-up trained (or reused when finished) and its folder
written. Layout of an experiment folder OUT (docs/learning.md):

    OUT/<exp>/runs/<name>/        one training run folder per model trained (see teeter.learn.training)
    OUT/<exp>/results.json        every metric of every cell
    OUT/<exp>/table.md|csv|tex    laid out like the paper's table: ours, the paper's, the difference,
                                  and each test cell's stable rate and constant predictor
    OUT/<exp>/by_parameter.png    average accuracy against each scene parameter alone (intra, general)

Which runs an experiment has and how its cells are shown is its entry in
:data:`~teeter.experiments.setups.SETUPS`.
Torch is imported only when a run trains.
"""

from __future__ import annotations

import json
from dataclasses import asdict
from pathlib import Path
from typing import Any

from teeter.base.json_files import MadeBy, write_results
from teeter.data.dataset import load_index
from teeter.experiments.cells import cell
from teeter.experiments.config import ExperimentConfig
from teeter.experiments.figures import plot_psychometric, psychometric_curves
from teeter.experiments.setups import EXPERIMENTS, SETUPS, RunSpec, Setup, summary, write_tables
from teeter.judge import psychometric
from teeter.learn.trainconfig import TrainConfig, TrainError
from teeter.scene.tower import GROUP_NAMES


def _groups_in(data: str) -> tuple[str, ...]:
    have = set(load_index(data)["group"])
    return tuple(g for g in GROUP_NAMES if g in have)


def finished_run(cfg: TrainConfig) -> dict[str, Any] | None:
    """The evaluation of the run ``cfg`` describes when its folder holds it finished, else None.

    A folder holding another run is refused by the rule ``teeter train --resume`` uses
    (:func:`teeter.learn.training.refuse_other_run`): the same identity, and epochs may only grow.
    """
    from teeter.learn.training import refuse_other_run

    run = Path(cfg.out)
    if (run / "config.json").exists():
        recorded = json.loads((run / "config.json").read_text())["config"]
        refuse_other_run(run, recorded, cfg)
        done = run / "eval.json"
        if done.exists() and TrainConfig.from_record(recorded).epochs == cfg.resolved().epochs:
            ev = json.loads(done.read_text())
            tested = cfg.test_groups or cfg.train_groups
            if "train_seconds" in ev and (not tested or set(ev["groups"]) == set(tested)):
                return ev
    return None


def reuse_or_run(cfg: TrainConfig, progress: bool = True, label: str | None = None) -> dict[str, Any]:
    """The evaluation of the run ``cfg`` describes: reused when finished (:func:`finished_run`),
    else trained (resuming what an earlier, killed or shorter call left) and evaluated."""
    from teeter.learn.training import train_and_evaluate

    return finished_run(cfg) or train_and_evaluate(cfg, resume=True, progress=progress, label=label)


class Progress:
    """One bar over every run of the experiments asked for, naming the stage ("intra 5/16:
    6B-3D-Uni"), with an ETA from the training work left: each run counts its epochs times its
    training scenes, and a run reused as finished is taken off the total, not counted as done."""

    def __init__(self, ec: ExperimentConfig, plan: list[tuple[Setup, list[RunSpec]]]) -> None:
        from tqdm.auto import tqdm

        index = load_index(ec.data)
        self.train_scenes = index[index["split"] == "train"].groupby("group").size().to_dict()
        total = sum(
            self.work(ec.train_config(Path(), s.train, s.test, **s.over)) for _, ss in plan for s in ss
        )
        self.bar = tqdm(
            total=total,
            desc="experiments",
            disable=not ec.progress,
            dynamic_ncols=True,
            bar_format="{desc} |{bar}| {percentage:3.0f}% [{elapsed}<{remaining}]",
        )

    def work(self, cfg: TrainConfig) -> int:
        """Scene-epochs of training of one run (its training halves, capped per group as it is)."""
        cap = cfg.max_train_per_group
        scenes = sum(min(self.train_scenes.get(g, 0), cap or 10**12) for g in cfg.train_groups or ())
        return max(1, scenes * cfg.epochs)

    def stage(self, text: str) -> None:
        self.bar.set_description_str(text)

    def done(self, cfg: TrainConfig, reused: bool) -> None:
        if reused:
            self.bar.total -= self.work(cfg)
            self.bar.refresh()
        else:
            self.bar.update(self.work(cfg))

    def close(self) -> None:
        self.bar.close()


def check_settings(ec: ExperimentConfig, names: tuple[str, ...] = EXPERIMENTS) -> None:
    """Every run's settings in the experiments ``names`` checked as training checks them
    (:func:`teeter.learn.training.check_config`: model, target, size, device, pretrained weights ...),
    before any data is read or made; a run's settings do not depend on its groups."""
    from teeter.learn.training import check_config

    seen = set()
    for n in names:
        for spec in SETUPS[n].runs(ec, GROUP_NAMES):
            cfg = ec.train_config(Path(ec.out), (), (), **spec.over)
            key = json.dumps(asdict(cfg), sort_keys=True, default=str)
            if key not in seen:
                seen.add(key)
                check_config(cfg)


def _before_start(ec: ExperimentConfig, names: tuple[str, ...]) -> None:
    """The checks before any run: every run's settings, ``out`` a folder that can be written, the
    dataset matching its checksums (each run then trains without checking again)."""
    from teeter.base.files import writable_folder
    from teeter.data.verify import require_verified

    check_settings(ec, names)
    writable_folder(ec.out)
    require_verified(ec.data, full=ec.verify)


def plan_runs(ec: ExperimentConfig, names: tuple[str, ...]) -> list[tuple[Setup, list[RunSpec]]]:
    """Each of the experiments ``names`` with its runs on the groups of the dataset ``ec.data``."""
    groups = _groups_in(ec.data)
    return [(SETUPS[n], SETUPS[n].runs(ec, groups)) for n in names]


def run_setup(setup: Setup, ec: ExperimentConfig, progress: Progress | None = None) -> dict[str, Any]:
    """Train (or reuse) every run of one experiment, then write its folder: results.json and the
    tables (and figures) beside the paper's. ``progress`` is the overall bar (default: its own,
    after checking the dataset and ``out``)."""
    from teeter.learn.training import train_and_evaluate

    if progress is None:
        _before_start(ec, (setup.name,))
    specs = setup.runs(ec, _groups_in(ec.data))
    bar = progress or Progress(ec, [(setup, specs)])
    out = Path(ec.out) / setup.name
    result: dict[str, Any] = {"cells": {}, "runs": {}}
    folders: dict[str, Path] = {}
    index = load_index(ec.data)
    for i, spec in enumerate(specs, start=1):
        cfg = ec.train_config(out / "runs" / spec.name, spec.train, spec.test, **spec.over)
        folders[spec.name] = Path(cfg.out)
        bar.stage(f"{setup.name} {i}/{len(specs)}: {spec.name}")
        ev = finished_run(cfg)
        reused = ev is not None
        if ev is None:
            label = f"{setup.name} {spec.name}"
            ev = train_and_evaluate(cfg, resume=True, progress=ec.progress, label=label, verify=None)
        bar.done(cfg, reused)
        made = setup.cells(spec, cfg, ev)
        if setup.pooled_cells:
            made[spec.name]["count_blocks"] = blocks_judge_of(index, spec)
        result["cells"].update(made)
        result["runs"][spec.name] = {
            "seconds": ev["train_seconds"],
            "best_epoch": ev["best_epoch"],
            "train": spec.train,
            "test": spec.test,
        }
        if setup.pooled:
            result["pooled"] = {**cell(ev["pooled"]), "count_blocks": blocks_judge_of(index, spec)}
        if "masks" in ev and "model" in ev["masks"]:
            gallery = Path(cfg.out) / "fall-masks.png"
            shown = gallery.relative_to(ec.out).as_posix() if gallery.exists() else None
            result.setdefault("masks", {})[spec.name] = {**ev["masks"], "gallery": shown}
    result["groups"] = tuple(dict.fromkeys(g for s in specs for g in (*s.train, *s.test)))
    if progress is None:
        bar.close()
    return _finish(setup, ec, result, folders)


def blocks_judge_of(index: Any, spec: RunSpec) -> dict[str, Any]:
    """The "count the blocks" judge on a run's test scenes (the test halves of its test groups in the
    dataset ``index``), its rates from the run's training side (the training halves of its train
    groups) where that has every test block count, else from the test pool
    (:func:`teeter.judge.scoring.blocks_judge`)."""
    from teeter.judge.scoring import blocks_judge, blocks_of

    test = index[(index["split"] == "test") & index["group"].isin(spec.test)]
    train = index[(index["split"] == "train") & index["group"].isin(spec.train)]
    side = (blocks_of(train["group"]), train["stable"].astype(bool).to_numpy())
    return blocks_judge(blocks_of(test["group"]), test["stable"].astype(bool).to_numpy(), side)


def run_experiments(ec: ExperimentConfig, which: str = "all") -> dict[str, dict[str, Any]]:
    """Run one experiment or all of them; each writes its folder under ``ec.out``.

    With all of them, ``ec.out/results.json`` gets the shape :func:`teeter.experiments.results.summary`
    documents, with the model and whether it was pretrained.
    """
    names = EXPERIMENTS if which == "all" else (which,)
    for n in names:
        if n not in SETUPS:
            raise TrainError(f"unknown experiment {n!r}; choose {', '.join(EXPERIMENTS)} or all")
    _before_start(ec, names)
    progress = Progress(ec, plan_runs(ec, names))
    try:
        done = {n: run_setup(SETUPS[n], ec, progress) for n in names}
    finally:
        progress.close()
    if set(done) == set(EXPERIMENTS):
        write_results(Path(ec.out) / "results.json", experiments_summary(done, ec), made_by(ec))
    return done


def experiments_summary(done: dict[str, dict[str, Any]], ec: ExperimentConfig) -> dict[str, Any]:
    """results.json of all the experiments: :func:`~teeter.experiments.setups.summary`, the model,
    pretrained."""
    return {**summary(done), "model": ec.model, "pretrained": bool(ec.pretrained)}


# --- writing an experiment's folder -------------------------------------------------------


def _finish(
    setup: Setup, ec: ExperimentConfig, result: dict[str, Any], folders: dict[str, Path]
) -> dict[str, Any]:
    from teeter.base.files import sweep_temp

    out = Path(ec.out) / setup.name
    sweep_temp(out)
    result["figures"] = write_tables(setup, result, out, Path(ec.out))
    curves = psychometric_curves(folders, load_index(ec.data))
    if curves:
        result["psychometric"] = {label: psychometric.records(t) for label, t in curves.items()}
        result["figures"].append(plot_psychometric(setup, curves, out, Path(ec.out)))
    return write_results(out / "results.json", result, made_by(ec))


def made_by(ec: ExperimentConfig) -> MadeBy:
    """What made an experiment's results: its :class:`ExperimentConfig` and the versions."""
    return MadeBy.now(None, asdict(ec), "torch", "numpy")
