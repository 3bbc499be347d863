"""A reading of a tower judged and measured: the model-based route's second half, torch-free.

A block reader (:mod:`teeter.learn.reader`) turns a picture into a list of axis-aligned blocks in
the world frame (through :mod:`teeter.scene.readout`). This module measures such a reading against
the true tower and judges it:

- :func:`match_blocks` pairs read blocks with true ones (Hungarian matching on centre distance,
  :func:`scipy.optimize.linear_sum_assignment`) and reports each pair's centre and size error and
  how many true blocks were found; :func:`reading_errors` pools those over many towers, per group
  too, as the reader's results report them;
- :func:`judge_reading` is the noisy-simulation observer of Battaglia et al. 2013 on the reading:
  perceptual samples of the read blocks (:func:`teeter.judge.baselines.jitter`, the IPE's first
  draw from its seeded streams :func:`~teeter.judge.baselines.sample_rng`), each set down into a valid scene
  (:func:`teeter.scene.readout.settle`) and judged by analytic statics or simulated in an engine.

Every sampler teeter has makes axis-aligned blocks, so sizes are compared as world extents
(:func:`teeter.scene.readout.world_extents`), whatever the quaternion says.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd
from scipy.optimize import linear_sum_assignment

from teeter.base.errors import TeeterError
from teeter.judge.baselines import jitter, sample_rng
from teeter.physics.engines import ENGINES
from teeter.physics.simulation import PhysicsParams, simulate
from teeter.physics.statics import analytic_judge
from teeter.scene.readout import settle, world_extents
from teeter.scene.tower import Scene

JUDGES = ("statics", *ENGINES)
"""How a reading is judged: analytic statics, or simulated in one of the engines."""
SUMMARY_KEYS = (
    "towers",
    "true_blocks",
    "read_blocks",
    "centre_error_median_mm",
    "centre_error_p90_mm",
    "size_error_median_mm",
    "size_error_p90_mm",
    "recall",
    "precision",
    "count_accuracy",
)
"""The fields of each summary :func:`reading_errors` returns."""


class ReadingError(TeeterError, ValueError):
    """Bad parameters for judging or matching a reading; the message says what is valid."""


@dataclass(frozen=True)
class BlockMatch:
    """Read blocks matched to true ones. ``pairs`` holds (true index, read index) in true order;
    ``centre_error`` and ``size_error`` (m) are per pair: the distance between centres and the
    largest absolute difference of world extents. A true block is ``found`` when its pair's centre
    error is under ``near`` (m)."""

    true_count: int
    read_count: int
    pairs: tuple[tuple[int, int], ...]
    centre_error: tuple[float, ...]
    size_error: tuple[float, ...]
    near: float
    found: int

    @property
    def recall(self) -> float:
        """Share of true blocks found."""
        return self.found / self.true_count if self.true_count else math.nan

    @property
    def precision(self) -> float:
        """Share of read blocks that found a true one (NaN when nothing was read)."""
        return self.found / self.read_count if self.read_count else math.nan


def match_blocks(truth: Scene, read: Scene, near: float | None = None) -> BlockMatch:
    """Match ``read``'s blocks to ``truth``'s by least total centre distance; ``near`` (m)
    defaults to half the smallest extent of any true block, the distance within which a read
    block cannot be mistaken for a neighbour."""
    if not truth.blocks:
        raise ReadingError("the true tower has no blocks to match a reading to")
    true_ext = np.array([world_extents(b) for b in truth.blocks])
    if near is None:
        near = float(true_ext.min()) / 2
    if not (isinstance(near, int | float) and math.isfinite(near) and near > 0):
        raise ReadingError(f"near must be a distance above 0 (metres), got {near!r}")
    if not read.blocks:
        return BlockMatch(len(truth.blocks), 0, (), (), (), float(near), 0)
    true_c = np.array([b.position for b in truth.blocks], dtype=float)
    read_c = np.array([b.position for b in read.blocks], dtype=float)
    read_ext = np.array([world_extents(b) for b in read.blocks])
    distance = np.linalg.norm(true_c[:, None, :] - read_c[None, :, :], axis=2)
    rows, cols = linear_sum_assignment(distance)
    centre = distance[rows, cols]
    size = np.abs(true_ext[rows] - read_ext[cols]).max(axis=1)
    return BlockMatch(
        true_count=len(truth.blocks),
        read_count=len(read.blocks),
        pairs=tuple((int(i), int(j)) for i, j in zip(rows, cols)),
        centre_error=tuple(float(e) for e in centre),
        size_error=tuple(float(e) for e in size),
        near=float(near),
        found=int((centre < near).sum()),
    )


def reading_frame(matches: Sequence[BlockMatch], groups: Sequence[str] | None = None) -> pd.DataFrame:
    """One row per tower: its group (``all`` when none are given), block counts, found, recall,
    precision, whether the count was read right, and its pairs' errors (lists, m)."""
    if groups is not None and len(groups) != len(matches):
        raise ReadingError(f"{len(groups)} groups given for {len(matches)} towers; give one per tower")
    return pd.DataFrame(
        {
            "group": list(groups) if groups is not None else ["all"] * len(matches),
            "true_count": [m.true_count for m in matches],
            "read_count": [m.read_count for m in matches],
            "found": [m.found for m in matches],
            "recall": [m.recall for m in matches],
            "precision": [m.precision for m in matches],
            "count_right": [m.read_count == m.true_count for m in matches],
            "centre_error": [list(m.centre_error) for m in matches],
            "size_error": [list(m.size_error) for m in matches],
        }
    )


def _mm(errors: pd.Series, q: float) -> float | None:
    pooled = np.concatenate([np.asarray(e, dtype=float) for e in errors]) if len(errors) else np.array([])
    return float(np.quantile(pooled, q) * 1000) if pooled.size else None


def _mean(values: pd.Series) -> float | None:
    mean = values.astype(float).mean()
    return None if pd.isna(mean) else float(mean)


def _summary(towers: pd.DataFrame) -> dict[str, Any]:
    return {
        "towers": len(towers),
        "true_blocks": int(towers["true_count"].sum()),
        "read_blocks": int(towers["read_count"].sum()),
        "centre_error_median_mm": _mm(towers["centre_error"], 0.5),
        "centre_error_p90_mm": _mm(towers["centre_error"], 0.9),
        "size_error_median_mm": _mm(towers["size_error"], 0.5),
        "size_error_p90_mm": _mm(towers["size_error"], 0.9),
        "recall": _mean(towers["recall"]),
        "precision": _mean(towers["precision"]),
        "count_accuracy": _mean(towers["count_right"]),
    }


def reading_errors(matches: Sequence[BlockMatch], groups: Sequence[str] | None = None) -> dict[str, Any]:
    """Pooled errors of many readings (:data:`SUMMARY_KEYS`): the median and 90th percentile of
    every matched pair's centre and size error (mm), mean recall and precision over towers (a tower
    with nothing read counts in recall, not in precision) and the share of towers whose block count
    was read right. ``{"pooled": summary, "groups": {group: summary}}``, the groups given one per
    tower (in first-seen order); None (no pairs) where there is nothing to pool. JSON as it is."""
    towers = reading_frame(matches, groups)
    if towers.empty:
        raise ReadingError("no readings to summarise")
    per_group = {str(g): _summary(rows) for g, rows in towers.groupby("group", sort=False)}
    return {"pooled": _summary(towers), "groups": per_group if groups is not None else {}}


@dataclass(frozen=True)
class ReadingVerdict:
    """How a reading was judged: ``p_fall`` the share of its ``samples`` perceptual samples that
    fall by ``judge`` (one of :data:`JUDGES`)."""

    p_fall: float
    samples: int
    judge: str


def _falls(scene: Scene, judge: str, physics: PhysicsParams) -> bool:
    if judge == "statics":
        return not analytic_judge(scene).stable
    return not simulate(scene, physics, engine=judge, label_only=True).stable


def judge_reading(
    read: Scene,
    *,
    sigma: float = 0.0,
    samples: int = 1,
    seed: int = 0,
    key: str = "scene",
    judge: str = "statics",
    physics: PhysicsParams = PhysicsParams(),
) -> ReadingVerdict:
    """Judge the tower ``read`` describes as the noisy-simulation observer: ``samples`` perceptual
    samples (each block moved horizontally by N(0, sigma^2) per axis, streams seeded by ``seed`` and
    ``key`` so K samples are a prefix of K + 1), each set down by :func:`settle` into a valid scene
    and judged by ``judge``. ``sigma`` 0 judges the settled reading itself, once."""
    if judge not in JUDGES:
        raise ReadingError(f"unknown judge {judge!r}; valid judges: {', '.join(JUDGES)}")
    if isinstance(sigma, bool) or not (
        isinstance(sigma, int | float) and math.isfinite(sigma) and sigma >= 0
    ):
        raise ReadingError(f"sigma must be a number >= 0 (metres), got {sigma!r}")
    if isinstance(samples, bool) or not isinstance(samples, int) or samples < 1:
        raise ReadingError(f"samples must be a whole number >= 1, got {samples!r}")
    if not read.blocks:
        raise ReadingError("a reading with no blocks cannot be judged")
    seen = settle(read.blocks, read.meta)
    if sigma == 0:
        return ReadingVerdict(float(_falls(seen, judge, physics)), 1, judge)
    falls = []
    for k in range(samples):
        noisy = jitter(seen, sigma, sample_rng(seed, key, k))
        falls.append(_falls(settle(noisy, seen.meta), judge, physics))
    return ReadingVerdict(float(np.mean(falls)), samples, judge)
