"""Model-based baselines: a noisy-simulation observer and an analytic statics judge (docs/baselines.md).

The *intuitive physics engine* (IPE, Battaglia, Hamrick & Tenenbaum 2013) perceives each block's
position with Gaussian noise, runs K of these perceptual samples through the same Bullet set-up
that made the labels and judges by how often the tower falls. The *analytic* judge simulates
nothing: it checks, for every block, whether the centre of mass of everything the block carries
lies over the convex hull of the contacts beneath, and reports by how much (the margin). It lives
in :mod:`teeter.physics.statics`, below physics and the dataset, which use it too; its names are
re-exported here.

Both judge one scene at a time (:func:`ipe_judge`, :func:`analytic_judge`); :func:`evaluate`
scores either on a dataset split in the layout of the learning experiments, and
:func:`ipe_ratings` lets the IPE answer a human study on the 1-5 scale, labelled as a model.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
from collections.abc import Callable, Iterable, Mapping, Sequence
from concurrent.futures import Executor, ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from teeter.base.json_files import MadeBy
from teeter.judge.baseline_report import comparison_table as comparison_table
from teeter.judge.baseline_report import grid_table as grid_table
from teeter.judge.baseline_report import group_table as group_table
from teeter.judge.baseline_report import plot_margins as plot_margins
from teeter.judge.baseline_report import write_results as write_results
from teeter.judge.ratings import RATING_CUTS, model_rater, rating_from_p_fall
from teeter.judge.scoring import judged_to_fall, score_predictions
from teeter.physics.simulation import PhysicsParams, simulate
from teeter.physics.statics import AGREEMENT_TOL as AGREEMENT_TOL
from teeter.physics.statics import FACE_TOL as FACE_TOL
from teeter.physics.statics import MARGIN_SCALE as MARGIN_SCALE
from teeter.physics.statics import AnalyticResult as AnalyticResult
from teeter.physics.statics import BaselineError as BaselineError
from teeter.physics.statics import _finite
from teeter.physics.statics import analytic_judge as analytic_judge
from teeter.physics.statics import analytic_p_fall as analytic_p_fall
from teeter.physics.statics import signed_distance as signed_distance
from teeter.scene.tower import Block, Scene, boxes_overlap

METHODS = ("ipe", "analytic")
SPLITS = ("train", "test")
"""The halves of a dataset a baseline judges."""
DEFAULT_SAMPLES = 9
SIGMA_GRID = (0.0025, 0.005, 0.01, 0.02, 0.04)
"""Position noise (m) tried when sigma is fitted; sigma = 0 is left out because it *is* the
label generator (p_fall equals the label on every scene), so it always wins against labels."""
MAX_REDRAWS = 50
"""Rounds of re-drawing interpenetrating blocks before they fall back to their seen positions."""
# --- the noisy-simulation observer ----------------------------------------------------------


@dataclass(frozen=True)
class IPEParams:
    """The observer: position noise ``sigma`` (m, horizontal), ``samples`` perceptual samples,
    optional yaw noise ``orientation_sigma`` (radians, about the vertical) and the seed."""

    sigma: float = 0.01
    samples: int = DEFAULT_SAMPLES
    orientation_sigma: float = 0.0
    seed: int = 0
    max_redraws: int = MAX_REDRAWS

    def __post_init__(self) -> None:
        if not (isinstance(self.sigma, int | float) and math.isfinite(self.sigma) and self.sigma >= 0):
            raise BaselineError(f"noise sigma must be a number >= 0 (metres), got {self.sigma!r}")
        if not (math.isfinite(self.orientation_sigma) and self.orientation_sigma >= 0):
            raise BaselineError(f"orientation noise must be >= 0 (radians), got {self.orientation_sigma!r}")
        if not isinstance(self.samples, int) or self.samples < 1:
            raise BaselineError(f"samples must be a whole number >= 1, got {self.samples!r}")

    @property
    def noiseless(self) -> bool:
        return self.sigma == 0 and self.orientation_sigma == 0


@dataclass
class IPEResult:
    """What K perceptual samples of one scene did in Bullet."""

    p_fall: float
    """Fraction of samples in which some block moved more than tau (the label's criterion)."""
    frac_fall: float
    """Mean over samples of the fraction of blocks that moved more than tau; with
    ``label_only`` a lower bound, since a run stops at the first block out."""
    n_fall: int
    samples: int
    sigma: float
    orientation_sigma: float
    redraws: int
    """Block positions re-drawn to keep the samples free of interpenetration."""
    resets: int
    """Blocks that kept their seen position after MAX_REDRAWS rounds (0 unless sigma is large)."""
    label_only: bool

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def scene_key(scene: Scene) -> str:
    """The scene id the randomness is derived from: ``meta.scene_id``, else ``<group>-<index>``
    as in a dataset (so an exported dataset scene draws the same samples), else ``scene``."""
    meta = scene.meta or {}
    if meta.get("scene_id"):
        return str(meta["scene_id"])
    if "group" in meta and "index" in meta:
        return f"{meta['group']}-{int(meta['index']):06d}"
    return "scene"


def sample_rng(seed: int, key: str, sample: int) -> np.random.Generator:
    """The random stream of perceptual sample ``sample`` of scene ``key``: the same standard
    normals at every sigma (common random numbers), and K samples are a prefix of K + 1."""
    digest = int.from_bytes(hashlib.sha256(key.encode()).digest()[:8], "little")
    return np.random.default_rng([seed, digest, sample])


def _is_flat(scene: Scene) -> bool:
    return len({round(b.position[1], 9) for b in scene.blocks}) == 1


def _quat_mul(a: Sequence[float], b: Sequence[float]) -> tuple[float, float, float, float]:
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return (
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
        aw * bw - ax * bx - ay * by - az * bz,
    )


def _offenders(blocks: Sequence[Block]) -> set[int]:
    bad: set[int] = set()
    for i, a in enumerate(blocks):
        for j in range(i + 1, len(blocks)):
            b = blocks[j]
            reach = (np.linalg.norm(a.size) + np.linalg.norm(b.size)) / 2
            if np.linalg.norm(np.subtract(a.position, b.position)) > reach:
                continue
            if boxes_overlap(a, b):
                bad.update((i, j))
    return bad


def _drawer(
    scene: Scene, sigma: float, rng: np.random.Generator, orientation_sigma: float
) -> Callable[[Block], Block]:
    """One block's perceptual draw: shifted horizontally by N(0, sigma^2) per axis (along x only
    for a 2D tower, which stays in its plane), optionally turned about the vertical."""
    flat = _is_flat(scene)

    def draw(b: Block) -> Block:
        dx = sigma * rng.standard_normal()
        dy = 0.0 if flat else sigma * rng.standard_normal()
        x, y, z = b.position
        orientation = b.orientation
        if orientation_sigma > 0:
            half = orientation_sigma * rng.standard_normal() / 2
            orientation = _quat_mul((0.0, 0.0, math.sin(half), math.cos(half)), b.orientation)
        return replace(b, position=(x + dx, y + dy, z), orientation=orientation)

    return draw


def jitter(
    scene: Scene, sigma: float, rng: np.random.Generator, orientation_sigma: float = 0.0
) -> list[Block]:
    """The blocks of one perceptual sample as first drawn (:func:`perceive`'s first round, from the
    same stream), interpenetrations left for the caller: a reading is set down after anyway."""
    draw = _drawer(scene, sigma, rng, orientation_sigma)
    return [draw(b) for b in scene.blocks]


def perceive(
    scene: Scene,
    sigma: float,
    rng: np.random.Generator,
    orientation_sigma: float = 0.0,
    max_redraws: int = MAX_REDRAWS,
) -> tuple[Scene, int, int]:
    """One perceptual sample: every block shifted horizontally by N(0, sigma^2) per axis (along x
    only for a 2D tower, which stays in its plane) and, optionally, turned about the vertical.

    Heights are kept, so every block that still overlaps its support rests on it exactly and one
    pushed off its support hangs in the air and falls, as the observer would expect. Blocks
    that would interpenetrate are re-drawn (up to ``max_redraws`` rounds), then put back where
    they were seen. Returns (scene, blocks re-drawn, blocks put back).
    """
    seen = list(scene.blocks)
    draw = _drawer(scene, sigma, rng, orientation_sigma)
    blocks = [draw(b) for b in seen]
    redraws = resets = 0
    for _ in range(max_redraws):
        bad = _offenders(blocks)
        if not bad:
            break
        for i in sorted(bad):
            blocks[i] = draw(seen[i])
        redraws += len(bad)
    while bad := {i for i in _offenders(blocks) if blocks[i] is not seen[i]}:
        for i in sorted(bad):
            blocks[i] = seen[i]
        resets += len(bad)
    return Scene(blocks, dict(scene.meta)), redraws, resets


def ipe_judge(
    scene: Scene,
    params: IPEParams = IPEParams(),
    physics: PhysicsParams = PhysicsParams(),
    *,
    key: str | None = None,
    label_only: bool = False,
) -> IPEResult:
    """Judge ``scene`` as the noisy-simulation observer: K perceptual samples, each simulated in
    its own Bullet client. With sigma = 0 all samples are the scene itself, so it is simulated once
    and p_fall is its label (0 or 1)."""
    key = key or scene_key(scene)
    n = len(scene.blocks)
    falls, fracs = [], []
    redraws = resets = 0
    if params.noiseless:
        r = simulate(scene, physics, label_only=label_only)
        falls, fracs = [not r.stable] * params.samples, [r.n_moved / n] * params.samples
    else:
        for k in range(params.samples):
            rng = sample_rng(params.seed, key, k)
            noisy, d, b = perceive(scene, params.sigma, rng, params.orientation_sigma, params.max_redraws)
            redraws, resets = redraws + d, resets + b
            r = simulate(noisy, physics, label_only=label_only)
            falls.append(not r.stable)
            fracs.append(r.n_moved / n)
    return IPEResult(
        p_fall=float(np.mean(falls)),
        frac_fall=float(np.mean(fracs)),
        n_fall=int(sum(falls)),
        samples=params.samples,
        sigma=float(params.sigma),
        orientation_sigma=float(params.orientation_sigma),
        redraws=redraws,
        resets=resets,
        label_only=label_only,
    )


# --- the observer as a study participant ----------------------------------------------------


def ipe_ratings(
    scenes: Mapping[str, Scene] | Iterable[Mapping[str, Any]],
    sigma: float,
    *,
    samples: int = DEFAULT_SAMPLES,
    seed: int = 0,
    physics: PhysicsParams = PhysicsParams(),
    cuts: Sequence[float] = RATING_CUTS,
) -> list[dict[str, Any]]:
    """The IPE's answers to a stability study: one record ``{scene_id, rating, rater}``
    per scene, ``rater`` being ``model:ipe(sigma=...)``.

    ``scenes`` maps scene ids to scenes (they are judged here), or is a list of prediction
    records with ``scene_id`` and ``p_fall`` (e.g. ``evaluate(...)["predictions"]``) made at ``sigma``.
    """
    rater = model_rater(sigma)
    if isinstance(scenes, Mapping):
        params = IPEParams(sigma=sigma, samples=samples, seed=seed)
        items = [
            (sid, ipe_judge(sc, params, physics, key=sid, label_only=True).p_fall)
            for sid, sc in scenes.items()
        ]
    else:
        items = [(str(r["scene_id"]), float(r["p_fall"])) for r in scenes]
    return [{"scene_id": sid, "rating": rating_from_p_fall(p, cuts), "rater": rater} for sid, p in items]


# --- evaluation on a dataset ----------------------------------------------------------------


def _ipe_task(task: tuple[str, str, IPEParams, PhysicsParams, bool]) -> tuple[str, float, dict[str, Any]]:
    from teeter.scene.tower import scene_from_dict

    sid, scene_json, params, physics, label_only = task
    res = ipe_judge(scene_from_dict(json.loads(scene_json)), params, physics, key=sid, label_only=label_only)
    return sid, params.sigma, res.to_dict()


def _run_ipe(
    rows: Sequence[tuple[str, str]],
    params: Sequence[IPEParams],
    physics: PhysicsParams,
    label_only: bool,
    executor: Executor | None,
    desc: str,
    progress: bool,
) -> dict[tuple[str, float], dict[str, Any]]:
    from tqdm.auto import tqdm

    tasks = [(sid, sc, p, physics, label_only) for p in params for sid, sc in rows]
    out: dict[tuple[str, float], dict[str, Any]] = {}
    bar = tqdm(total=len(tasks), desc=desc, unit="scene", disable=not progress)
    if executor is None:
        for t in tasks:
            sid, s, res = _ipe_task(t)
            out[sid, s] = res
            bar.update(1)
    else:
        for fut in as_completed([executor.submit(_ipe_task, t) for t in tasks]):
            sid, s, res = fut.result()
            out[sid, s] = res
            bar.update(1)
    bar.close()
    return out


def log_likelihood(n_fall: Sequence[int], samples: int, fell: Sequence[bool]) -> float:
    """Bernoulli log-likelihood of the outcomes ``fell`` under p = (n_fall + 1/2) / (K + 1), the
    smoothed fall fraction (so a scene that all samples got wrong costs a finite amount)."""
    p = (np.asarray(n_fall, dtype=float) + 0.5) / (samples + 1)
    y = np.asarray(fell, dtype=bool)
    return float(np.sum(np.where(y, np.log(p), np.log1p(-p))))


def evaluate(
    data: str | Path,
    method: str,
    *,
    split: str = "test",
    sigma: float | None = None,
    samples: int = DEFAULT_SAMPLES,
    grid: Sequence[float] = SIGMA_GRID,
    seed: int = 0,
    workers: int | None = None,
    progress: bool = True,
    command: str | None = None,
) -> dict[str, Any]:
    """Judge every scene of ``split`` in the dataset ``data`` with ``method`` and score it per group.

    The IPE's sigma is fitted on the train half by maximum likelihood against the labels over
    ``grid`` unless ``sigma`` is given; the fit runs label-only simulations, the evaluation full
    ones (so frac_fall is exact). A tower is judged to fall when p_fall >= 0.5.
    """
    from teeter.data.dataset import DatasetError, load_card, load_index

    if method not in METHODS:
        raise BaselineError(f"unknown baseline {method!r}; valid: {', '.join(METHODS)}")
    if split not in SPLITS:
        raise BaselineError(f"unknown split {split!r}; valid: {', '.join(SPLITS)}")
    if sigma is not None:
        IPEParams(sigma=sigma, samples=samples)
    IPEParams(samples=samples)
    if method == "ipe" and sigma is None:
        if not grid:
            raise BaselineError("the sigma grid is empty; give sigmas > 0 or --noise SIGMA")
        for s in grid:
            IPEParams(sigma=s)
    df = load_index(data)
    try:
        physics = PhysicsParams(**load_card(data)["parameters"]["physics"])
    except (OSError, KeyError, TypeError):
        raise DatasetError(f"{data}/dataset.json is missing or lacks the physics parameters") from None
    part = df[df["split"] == split]
    if part.empty:
        raise DatasetError(f"{data} has no {split} scenes")
    rows = list(zip(part["scene_id"], part["scene"], strict=True))
    params: dict[str, Any] = {"method": method, "split": split, "seed": seed, "physics": asdict(physics)}
    fit: dict[str, Any] | None = None
    preds: list[dict[str, Any]] = []
    workers = workers or os.cpu_count() or 1
    pool = ProcessPoolExecutor(workers) if (method == "ipe" and workers > 1) else None
    try:
        if method == "ipe":
            if sigma is None:
                train = df[df["split"] == "train"]
                if train.empty:
                    raise DatasetError(f"{data} has no train scenes to fit sigma on; give --noise SIGMA")
                trows = list(zip(train["scene_id"], train["scene"], strict=True))
                grid_params = [IPEParams(sigma=float(s), samples=samples, seed=seed) for s in grid]
                res = _run_ipe(trows, grid_params, physics, True, pool, "fit sigma", progress)
                fell = [not bool(v) for v in train["stable"]]
                curve = []
                for p in grid_params:
                    n_fall = [res[sid, p.sigma]["n_fall"] for sid, _ in trows]
                    acc = float(
                        np.mean([(k / samples >= 0.5) == f for k, f in zip(n_fall, fell, strict=True)])
                    )
                    ll = log_likelihood(n_fall, samples, fell)
                    curve.append(
                        {"sigma": p.sigma, "log_likelihood": round(ll, 4), "train_accuracy": round(acc, 4)}
                    )
                best = max(curve, key=lambda c: (c["log_likelihood"], -c["sigma"]))
                sigma = float(best["sigma"])
                fit = {
                    "by": "maximum likelihood against the train labels",
                    "n_train": len(trows),
                    "grid": curve,
                }
            p = IPEParams(sigma=float(sigma), samples=samples, seed=seed)
            res = _run_ipe(rows, [p], physics, False, pool, f"ipe sigma={sigma:g}", progress)
            for (sid, _), group, stable in zip(rows, part["group"], part["stable"], strict=True):
                r = res[sid, p.sigma]
                extra = {k: r[k] for k in ("frac_fall", "redraws", "resets")}
                preds.append(_prediction(sid, group, bool(stable), r["p_fall"], **extra))
            params.update({"sigma": float(sigma), "samples": samples, "fitted": fit is not None})
        else:
            from tqdm.auto import tqdm

            from teeter.scene.tower import scene_from_dict

            params["margin_scale"] = MARGIN_SCALE

            for (sid, sc), group, stable in tqdm(
                list(zip(rows, part["group"], part["stable"], strict=True)),
                desc="analytic",
                unit="scene",
                disable=not progress,
            ):
                a = analytic_judge(scene_from_dict(json.loads(sc)))
                preds.append(
                    _prediction(
                        sid,
                        group,
                        bool(stable),
                        analytic_p_fall(a.margin),
                        margin=_finite(a.margin),
                        tree=a.tree,
                    )
                )
    finally:
        if pool is not None:
            pool.shutdown(cancel_futures=True)
    scores = score_predictions(preds)
    out: dict[str, Any] = {
        "model": _model_name(method, params.get("sigma")),
        "groups": scores["groups"],
        "pooled": scores["pooled"],
    }
    if fit is not None:
        out["fit"] = fit
    if "margin" in df.columns:
        from teeter.judge import psychometric

        joined = psychometric.join(pd.DataFrame(preds), df, f"{method} predictions")
        out["psychometric"] = psychometric.records(psychometric.curve_of(joined))
    out["data"] = str(data)
    out["predictions"] = preds
    return MadeBy.now(command, params, "numpy", "scipy", "pybullet").stamp(out)


def _prediction(sid: str, group: str, stable: bool, p_fall: float, **extra: Any) -> dict[str, Any]:
    p = round(float(p_fall), 6)
    predicted = not bool(judged_to_fall(p))
    return {
        "scene_id": sid,
        "group": group,
        "stable": stable,
        "p_fall": p,
        "predicted_stable": predicted,
        "correct": predicted == stable,
        **extra,
    }


def _model_name(method: str, sigma: float | None) -> str:
    return model_rater(sigma if sigma is not None else 0.0) if method == "ipe" else "model:analytic"
