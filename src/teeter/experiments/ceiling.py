"""The ceiling ladder (``teeter experiment ceiling``): how far up any picture learner can get on a
dataset's test cells, rung by rung, each beside the constant predictor.

On the same test scenes (the dataset's test split, one cell per group, and all of them pooled):

1. the **analytic statics judge** on the true geometry (:mod:`teeter.physics.statics`: the index's margin);
2. the **geometry learner** (:mod:`teeter.learn.geometry_net`): the true block boxes as a set in, trained
   from scratch on the training split, the epoch chosen on a validation share of it;
3. the **visibility bound** at each picture size (:mod:`teeter.judge.visibility`): the share of towers
   whose deciding overhang spans under one pixel, and the oracle that is right on every other
   tower and gives the constant predictor's answer on those;
4. the **picture models** given (a run folder, a .pt file or a shipped name), or "not given"; one
   that trained on some of the test towers is warned about (its rung's ``trained_on_test_scenes``).

Each rung's cells are :func:`teeter.experiments.cells.cell` records (accuracy and its Wilson CI, balanced
accuracy, ROC-AUC, the stable rate, the constant predictor's accuracy and the exact McNemar test
against it); pooled, the constant is the one giving each group's majority answer
(:func:`teeter.judge.scoring.against_group_constants`). Everything is computed before anything is
written; then ceiling.json, ceiling.md, ceiling.html, predictions.csv and visibility.csv are each
written atomically. Torch is imported only to train the geometry learner and run picture models.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from teeter.base import report
from teeter.base.files import atomic_path
from teeter.base.json_files import MadeBy, write_results
from teeter.base.report import MISSING, Heading, Paragraph, Table, percent
from teeter.data.datafolder import DatasetError, load_card, load_index
from teeter.experiments.cells import cell, significance
from teeter.judge.scoring import against_group_constants, metrics
from teeter.judge.visibility import (
    PICTURE_SIZES,
    check_sizes,
    constant_falls,
    oracle_p_fall,
    visibility_frame,
)
from teeter.learn.geometry_config import GeometryConfig
from teeter.physics.statics import analytic_p_fall
from teeter.scene.tower import scene_digest

NOT_GIVEN = "not given"
"""What the ladder says on the picture-model rung when no picture model was given."""
WRITTEN = ("ceiling.json", "ceiling.md", "ceiling.html", "predictions.csv", "visibility.csv")
"""The files a ladder writes in its folder."""


@dataclass(frozen=True)
class CeilingConfig:
    """One ladder: the dataset, the output folder, the picture sizes of the visibility bound, the
    picture models to score and how the geometry learner is trained."""

    data: str
    out: str
    sizes: tuple[int, ...] = PICTURE_SIZES
    picture_models: tuple[str, ...] = ()
    """Run folders, .pt files or shipped names (``teeter models``) drawn at the dataset's picture size."""
    geometry: GeometryConfig = field(default_factory=GeometryConfig)
    device: str = "cpu"
    """Where the picture models run (the geometry learner always trains on the CPU)."""
    command: str | None = None
    progress: bool = True
    """A progress bar over the geometry learner's epochs."""


def _scored(frame: pd.DataFrame, p_fall: np.ndarray) -> dict[str, Any]:
    """Per-group cells and the pooled record of one judge's ``p_fall`` on the test rows ``frame``."""
    per_group = {}
    for g, part in frame.groupby("group", sort=False):
        per_group[str(g)] = metrics(part["stable"].to_numpy(), p_fall[part.index.to_numpy()])
    cells = {g: cell(m) for g, m in per_group.items()}
    pooled = cell(metrics(frame["stable"].to_numpy(), p_fall))
    pooled["vs_group_constants"] = against_group_constants(per_group)
    sig = significance(cells)
    balanced = [c["balanced_accuracy"] for c in cells.values() if c["balanced_accuracy"] is not None]
    return {
        "pooled": pooled,
        "mean": {
            "accuracy": float(np.mean([c["accuracy"] for c in cells.values()])),
            "balanced_accuracy": float(np.mean(balanced)) if balanced else None,
            "constant": float(np.mean([c["majority_accuracy"] for c in cells.values()])),
            "cells": sig.cells,
            "above_constant": sig.above,
            "significantly_above": sig.significantly_above,
            "significantly_below": sig.significantly_below,
        },
        "cells": cells,
    }


def _picture_models(config: CeilingConfig, size: int) -> list[Any]:
    """Every picture model given, loaded, checked to be drawn at the dataset's ``size`` px, so a bad
    one is refused before any work."""
    if not config.picture_models:
        return []
    from teeter.learn.checkpoints import resolve_model

    for spec in config.picture_models:
        resolve_model(spec)
    from teeter.learn.inference import load_model
    from teeter.learn.trainconfig import TrainError

    loaded = []
    for spec in config.picture_models:
        m = load_model(spec, config.device)
        if m.size != size:
            raise TrainError(
                f"picture model {spec} takes {m.size} px pictures and this dataset's are {size} px; "
                f"re-render it with: teeter render {config.data} --size {m.size} --out DIR"
            )
        loaded.append(m)
    return loaded


def _picture_p_fall(model: Any, data: str, test: pd.DataFrame) -> np.ndarray:
    from teeter.learn.feeds import open_source
    from teeter.learn.inference import predict_tensor

    got: dict[str, float] = {}
    for x, rows in open_source(data).scenes(None, "test", model.size):
        got.update(zip(rows["scene_id"], predict_tensor(model.net, x, model.device).tolist(), strict=True))
    return test["scene_id"].map(got).to_numpy(dtype=float)


def _timed(f: Callable[[], Any]) -> tuple[Any, float]:
    t0 = time.perf_counter()
    out = f()
    return out, time.perf_counter() - t0


def run_ceiling(config: CeilingConfig) -> dict[str, Any]:
    """Climb the ladder on ``config.data``'s test split; write the ladder's files to ``config.out``
    and return ceiling.json's contents."""
    sizes = check_sizes(config.sizes)
    config.geometry.check()
    index, card = load_index(config.data), load_card(config.data)
    train = index[index["split"] == "train"].reset_index(drop=True)
    test = index[index["split"] == "test"].reset_index(drop=True)
    if test.empty or train.empty:
        raise DatasetError(
            f"{config.data} needs both a train and a test split (it has {len(train)} and {len(test)})"
        )
    params = card.get("parameters", {})
    size = int(params.get("size", 0))
    pictures = _picture_models(config, size)

    stable = test["stable"].astype(bool)
    falls_answer = test.groupby("group")["stable"].transform(constant_falls).to_numpy(dtype=float)
    margin = test["margin"].to_numpy(dtype=float)
    analytic = np.array([analytic_p_fall(m / 1000 if math.isfinite(m) else -math.inf) for m in margin])
    (vis, vis_s) = _timed(lambda: visibility_frame(test, card, sizes))

    from teeter.learn.checkpoints import warn_if_trained
    from teeter.learn.devices import set_cpu_threads
    from teeter.learn.geometry_net import predict_geometry, train_geometry

    set_cpu_threads(None)
    run, geo_s = _timed(lambda: train_geometry(train, config.geometry, progress=config.progress))
    geometry = predict_geometry(run.net, test)

    rungs: dict[str, dict[str, Any]] = {
        "constant": {"title": "constant predictor (each test group's majority)", "p_fall": falls_answer},
        "analytic": {"title": "analytic statics judge, true geometry", "p_fall": analytic},
        "geometry": {"title": "geometry learner, true block boxes (from scratch)", "p_fall": geometry},
    }
    for s in sizes:
        rungs[f"visibility_{s}"] = {
            "title": f"visibility oracle at {s} px",
            "p_fall": oracle_p_fall(vis, s),
            "size": s,
            "under_one_pixel": float((vis[f"px_{s}"] < 1).mean()),
            "under_one_pixel_by_group": {
                str(g): float((part[f"px_{s}"] < 1).mean()) for g, part in vis.groupby("group", sort=False)
            },
        }
    digests = {sid: scene_digest(sc) for sid, sc in zip(test["scene_id"], test["scene"], strict=True)}
    for m in pictures:
        rungs[f"picture:{m.spec}"] = {
            "trained_on_test_scenes": warn_if_trained(m.spec, digests, "ladder test scenes"),
            "title": f"picture model {m.spec} ({m.info['model_info']['model']}, {m.size} px)",
            "p_fall": _picture_p_fall(m, config.data, test),
            "model": {"spec": m.spec, "path": m.info["path"], "epoch": m.info["epoch"], "size": m.size},
        }

    ladder = {}
    for key, rung in rungs.items():
        ladder[key] = {k: v for k, v in rung.items() if k != "p_fall"} | _scored(test, rung["p_fall"])
    ladder["geometry"]["training"] = run.record()
    result = {
        "kind": "ceiling",
        "data": str(config.data),
        "dataset": {
            "name": card.get("name"),
            "command": card.get("command"),
            "sampler": params.get("sampler"),
            "balance": params.get("balance"),
            "camera": params.get("camera"),
            "size": size,
            "seed": params.get("seed"),
            "engine": params.get("engine"),
            "train": len(train),
            "test": len(test),
            "groups": list(dict.fromkeys(test["group"])),
            "test_stable_rate": float(stable.mean()),
        },
        "sizes": list(sizes),
        "picture_models": [m.spec for m in pictures] or NOT_GIVEN,
        "ladder": ladder,
        "seconds": {"visibility": round(vis_s, 1), "geometry": round(geo_s, 1)},
    }
    asked = {k: v for k, v in asdict(config).items() if k != "progress"}  # the bar decides nothing
    made = MadeBy.now(config.command, {**asked, "sizes": list(sizes)}, "torch", "numpy")
    result = made.stamp(result)
    _write(config, result, test, rungs, vis, made)
    return result


def _write(
    config: CeilingConfig,
    result: dict[str, Any],
    test: pd.DataFrame,
    rungs: dict[str, Any],
    vis: pd.DataFrame,
    made: MadeBy,
) -> None:
    out = Path(config.out)
    out.mkdir(parents=True, exist_ok=True)
    preds = test[["scene_id", "group", "stable", "margin"]].copy()
    for key, rung in rungs.items():
        preds[f"p_fall_{key}"] = rung["p_fall"]
    with atomic_path(out / "predictions.csv") as tmp:
        preds.to_csv(tmp, index=False, float_format="%.6g")
    with atomic_path(out / "visibility.csv") as tmp:
        vis.to_csv(tmp, index=False, float_format="%.6g")
    blocks = ladder_report(result)
    report.write(blocks, out / "ceiling.md", out / "ceiling.html", title="The ceiling ladder")
    write_results(out / "ceiling.json", result, made)


def _count(x: int | None, k: int) -> str:
    return MISSING if x is None else f"{x} of {k}"


def ladder_report(result: dict[str, Any]) -> list[report.Block]:
    """The ladder as report blocks: what was run, the pooled table and the per-cell tables."""
    d, ladder = result["dataset"], result["ladder"]
    cam = d.get("camera") or {}
    given = result["picture_models"]
    pictures = (
        ", ".join(f"`{p}`" for p in given)
        if isinstance(given, list)
        else f"{NOT_GIVEN} (`--picture-model RUN_OR_NAME` adds them)"
    )
    what = (
        f"Dataset `{result['data']}`: sampler {d['sampler']}, {d['train']} training and {d['test']} "
        f"test towers over {len(d['groups'])} groups (test stable rate {percent(d['test_stable_rate'])}%), "
        f"{d['size']} px pictures, camera pitch {cam.get('pitch', MISSING)}, yaw "
        f"{cam.get('yaw', MISSING)}, fov {cam.get('fov', MISSING)}, {cam.get('framing', MISSING)} "
        "framing. Every rung is scored on the same test towers, beside the constant predictor (each "
        f"test group's majority answer). Picture models: {pictures}."
    )
    return [
        Heading("The ceiling ladder"),
        Paragraph(what),
        pooled_table(ladder),
        Paragraph(
            "Under 1 px: the share of test towers whose deciding overhang (the analytic margin, projected "
            "through the dataset's camera) spans under one pixel at that size; the oracle is right on every "
            "other tower and gives the constant's answer on those. Cells above: cells whose accuracy beats "
            "their constant predictor; significant: exact McNemar against it, p < 0.05."
        ),
        Heading("Accuracy per cell", 2),
        cell_table(ladder, "accuracy"),
        Heading("Balanced accuracy per cell", 2),
        cell_table(ladder, "balanced_accuracy"),
    ]


def pooled_table(ladder: dict[str, Any]) -> Table:
    """One row per rung: pooled accuracy beside the group constants, mean over cells, balanced accuracy."""
    rows = []
    for rung in ladder.values():
        p, m = rung["pooled"], rung["mean"]
        rows.append(
            [
                rung["title"],
                percent(p["accuracy"]),
                percent(p["vs_group_constants"]["accuracy"]),
                percent(m["accuracy"]),
                percent(m["constant"]),
                percent(p["balanced_accuracy"]),
                percent(m["balanced_accuracy"]),
                _count(m["above_constant"], m["cells"]),
                f"{_count(m['significantly_above'], m['cells'])} / {m['significantly_below']}",
                percent(rung["under_one_pixel"]) if "under_one_pixel" in rung else MISSING,
            ]
        )
    return Table(
        [
            "rung",
            "pooled accuracy",
            "constant (pooled)",
            "mean over cells",
            "constant (mean)",
            "balanced (pooled)",
            "balanced (mean)",
            "cells above constant",
            "cells significantly above / below",
            "under 1 px",
        ],
        rows,
        align="lrrrrrrrrr",
    )


def _short(key: str) -> str:
    return {"constant": "constant", "analytic": "analytic", "geometry": "geometry"}.get(
        key, key.replace("visibility_", "oracle ").replace("picture:", "")
    )


def cell_table(ladder: dict[str, Any], metric: str) -> Table:
    """One row per test cell (then pooled): n, stable rate and every rung's ``metric``."""
    keys = list(ladder)
    groups = list(ladder["constant"]["cells"])
    rows = []
    for g in [*groups, "pooled"]:
        first = ladder["constant"]["pooled"] if g == "pooled" else ladder["constant"]["cells"][g]
        row = [g, str(first["n"]), percent(first["stable_rate"])]
        for k in keys:
            c = ladder[k]["pooled"] if g == "pooled" else ladder[k]["cells"][g]
            row.append(percent(c[metric]))
        rows.append(row)
    return Table(["cell", "n", "stable %", *(_short(k) for k in keys)], rows, align="lrr" + "r" * len(keys))
