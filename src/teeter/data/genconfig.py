"""What a dataset is: :class:`GenerateConfig` (everything that decides its bytes) and its
identity, the checks of its parameters, the seeds (:data:`RESERVED_SEEDS`), the rules that deal
scenes to train and test (:data:`SPLITS`), the settings a resumed dataset keeps as it recorded them
(:data:`RECORDED_DEFAULTS`) and the ``teeter generate`` command that makes it.

Reads and writes nothing, so a run is refused before it touches a folder; :mod:`teeter.data.dataset`
names everything here.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from teeter.data.datafolder import DatasetError
from teeter.data.depthviews import check_views, even_turns
from teeter.physics.recorder import check_rate
from teeter.physics.simulation import (
    CHECK_EVERY,
    DEFAULT_ENGINE,
    PhysicsParams,
    check_engine,
    engine_settings,
)
from teeter.rendering.renderer import DEFAULT_SIZE
from teeter.scene.camera import Camera
from teeter.scene.randomize import Randomize, RandomizeError
from teeter.scene.samplers import (
    DEFAULT_SAMPLER,
    CubeParams,
    PaperParams,
    SamplerError,
    TowerParams,
    get_sampler,
    sampler_for,
)
from teeter.scene.tower import FAMILIES, GROUPS, SceneError, group_id, parse_group

SPLITS = ("pairs", "legacy")
RESERVED_SEEDS = {0: "the shipped models `paper` and `photo` were trained on its scenes"}
"""Seeds whose scenes trained a shipped model: a dataset made with one is no fresh test for it, so
:func:`generate` refuses them unless ``allow_reserved_seed=True`` (docs/dataset.md#seeds-and-splits)."""
DEFAULT_SEED = 1


@dataclass(frozen=True)
class GenerateConfig:
    """Everything that decides a dataset's bytes (the output folder and worker count do not)."""

    groups: tuple[str, ...] = tuple(g.name for g in GROUPS)
    per_group: int = 100
    size: int = DEFAULT_SIZE
    seed: int = DEFAULT_SEED
    balanced: bool | None = None
    """None takes the sampler's default: natural base rates for paper, 50/50 for calibrated."""
    mask: bool | None = None
    """Write a block-id mask and a fall mask (the blocks that move) beside each picture. None: yes
    for a new dataset; a resumed or extended one keeps what it recorded (:func:`generate`)."""
    split: str | None = None
    """How scenes are dealt to train and test (:data:`SPLITS`): ``pairs`` (each scene's side fixed
    by the seed and its place among its label's candidates, so datasets of one seed agree on every
    scene they share) or ``legacy`` (a permutation of the whole group, the rule before
    2026-12-21). None: ``pairs`` for a new dataset; a resumed one keeps what it recorded."""
    nudges: int = 1
    tower: TowerParams | PaperParams | CubeParams | None = None
    """The sampler's parameters; None takes its defaults."""
    physics: PhysicsParams = field(default_factory=PhysicsParams)
    sampler: str | None = None
    """None takes the groups' own: paper for the paper's groups, cubes for the cube family."""
    camera: Camera | None = None
    """None takes the sampler's default (pitch 35 for the paper's groups, docs/real.md for cubes)."""
    randomize: Randomize | None = None
    """Domain randomization (teeter.scene.randomize); None takes the sampler's default: none for the
    paper's groups, so their pictures stay as the paper drew them, all factors for the cubes."""
    engine: str = DEFAULT_ENGINE
    """The physics engine that labels the towers: bullet (the paper's) or mujoco (docs/physics.md)."""
    early_exit: bool = False
    """Stop each simulation once its label is settled: a block beyond tau, or the validated stable
    rule (docs/physics.md#the-early-exit); the record then holds the state when it stopped."""
    depth: bool = False
    """Write a depth map (16-bit PNG, z-depth in mm) beside each picture of every view
    (:mod:`teeter.data.depthviews`, docs/dataset.md#depth-and-views)."""
    views: tuple[float, ...] | None = None
    """Draw each scene through several cameras: the turns about the tower (degrees), the first 0,
    the dataset's own camera; None: one picture, no views table. Either this or ``depth`` adds
    views.parquet, the camera and pictures of every view."""
    trajectory_rate: float | None = None
    """Store each block's pose over the labelling run at this many samples per second in
    trajectories.parquet (:mod:`teeter.data.trajectories`); None: no trajectories."""

    def __post_init__(self) -> None:
        if self.sampler is None:
            try:
                object.__setattr__(self, "sampler", sampler_for(self.groups))
            except SceneError:  # an unknown group: check_config names it
                object.__setattr__(self, "sampler", DEFAULT_SAMPLER)
        sampler = get_sampler(self.sampler)
        if self.camera is None:
            object.__setattr__(self, "camera", sampler.camera)
        if self.randomize is None:
            object.__setattr__(self, "randomize", sampler.randomize)
        elif not isinstance(self.randomize, Randomize):
            raise RandomizeError(
                f"randomize must be a teeter.scene.randomize.Randomize, not {self.randomize!r}"
            )
        if self.balanced is None:
            object.__setattr__(self, "balanced", sampler.balanced)
        if self.tower is None:
            object.__setattr__(self, "tower", sampler.params())
        elif not isinstance(self.tower, sampler.params):
            raise SamplerError(
                f"the {self.sampler} sampler takes {sampler.params.__name__}, not {type(self.tower).__name__}"
            )

    def identity(self) -> dict[str, Any]:
        """The parameters a resumed run must share (each group has its own ledger), with the
        MuJoCo engine's settings and window, which give its labels (Bullet's are its own)."""
        d = asdict(self)
        d.pop("groups")
        for key, off in OPTIONAL.items():
            if d[key] == off:
                d.pop(key)  # so a dataset made without them keeps the identity it always had
        settings = engine_settings(self.engine)
        if settings is not None:
            d["engine_settings"] = settings
        return d


OPTIONAL = {"depth": False, "views": None}
"""Settings a dataset records only when set, each with its value when off."""
MAX_PER_GROUP = 10_000_000
MAX_SEED = 2**63 - 1


def _check_number(
    name: str,
    value: Any,
    lo: float,
    hi: float,
    *,
    whole: bool = False,
    above: bool = False,
    below: bool = False,
) -> None:
    """DatasetError unless ``value`` is a finite number (a whole one with ``whole``) from ``lo``
    to ``hi``; ``above``/``below`` leave out the end itself."""
    kinds = (int,) if whole else (int, float)
    ok = isinstance(value, kinds) and not isinstance(value, bool)
    ok = ok and math.isfinite(value) and (lo < value if above else lo <= value)
    ok = ok and (value < hi if below else value <= hi)
    if not ok:
        kind = "a whole number" if whole else "a number"
        low = f"greater than {lo:g}" if above else f"from {lo:g}"
        high = f"less than {hi:g}" if below else (f"to {hi}" if whole else f"to {hi:g}")
        joint = " and " if above or below else " "
        raise DatasetError(f"{name} must be {kind} {low}{joint}{high} (got {value!r})")


def check_seed(seed: int, allow_reserved: bool = False) -> None:
    """DatasetError for a seed of :data:`RESERVED_SEEDS` unless ``allow_reserved``."""
    if seed in RESERVED_SEEDS and not allow_reserved:
        raise DatasetError(
            f"seed {seed} is reserved: {RESERVED_SEEDS[seed]}, so its scenes are no test of them; "
            f"choose another `seed` (the default is {DEFAULT_SEED}) or pass `allow_reserved_seed=True`"
        )


def check_tower(tower: TowerParams | PaperParams | CubeParams) -> None:
    """DatasetError naming the first sampler parameter out of range, and its valid range.

    ``size_delta`` below 1 keeps every block size positive, and at least ``size_sigma / 100``
    keeps the truncated normal from rejecting more than about 124 draws in 125."""
    if isinstance(tower, CubeParams):
        _check_number("side", tower.side, 0.01, 10)
        if tower.offset is not None:
            _check_number("offset", tower.offset, 0, 1)
        _check_number("p_loose", tower.p_loose, 0, 1)
        return
    _check_number("`size_sigma`", tower.size_sigma, 0, 10)
    _check_number("`size_delta`", tower.size_delta, 0, 1, above=True, below=True)
    if tower.size_delta < tower.size_sigma / 100:
        raise DatasetError(
            f"`size_delta` must be at least `size_sigma` / 100 = {tower.size_sigma / 100:g} "
            f"(got {tower.size_delta!r}): else almost every draw of the truncated normal is rejected"
        )
    if isinstance(tower, PaperParams):
        _check_number("column", tower.column, 0.01, 100)
        _check_number("max_tries", tower.max_tries, 1, 1_000_000, whole=True)
        return
    if tower.reach is not None:
        _check_number("reach", tower.reach, 0, 10)
    _check_number("p_stand", tower.p_stand, 0, 1)
    _check_number("p_across", tower.p_across, 0, 1)
    if tower.p_stand + tower.p_across > 1:
        raise DatasetError(f"p_stand + p_across must be at most 1 (got {tower.p_stand + tower.p_across:g})")
    if tower.p_chain is not None:
        _check_number("p_chain", tower.p_chain, 0, 1)
    _check_number("depth_spread", tower.depth_spread, 0, 10)


def check_physics(physics: PhysicsParams) -> None:
    """DatasetError naming the first physics parameter out of range, and its valid range."""
    _check_number("physics.duration", physics.duration, 0, 60, above=True)
    _check_number("physics.hz", physics.hz, 10, 100_000, whole=True)
    if round(physics.duration * physics.hz / CHECK_EVERY) < 1:
        raise DatasetError(f"physics.duration must span at least {CHECK_EVERY} steps of 1/hz")
    _check_number("physics.tau", physics.tau, 0, 10, above=True)
    _check_number("physics.friction", physics.friction, 0, 10)
    _check_number("physics.restitution", physics.restitution, 0, 1)
    _check_number("physics.density", physics.density, 0, 100_000, above=True)
    if physics.solver_iterations is not None:
        _check_number("physics.solver_iterations", physics.solver_iterations, 1, 10_000, whole=True)
    if physics.stable_window is not None:
        _check_number("physics.stable_window", physics.stable_window, 0, 60, above=True)
    _check_number("physics.stable_bound", physics.stable_bound, 0, physics.tau, above=True)
    _check_number("physics.stable_speed", physics.stable_speed, 0, 10, above=True)


def check_config(config: GenerateConfig) -> None:
    """DatasetError naming the first parameter of ``config`` that is out of range, and its valid
    range; it reads nothing and writes nothing, so a run is refused before it touches a folder."""
    if not config.groups:
        raise DatasetError(f"no scene group given; valid groups: all, {', '.join(g.name for g in GROUPS)}")
    family = get_sampler(config.sampler).family
    found: dict[str, list[str]] = {}
    for name in config.groups:
        try:
            found.setdefault(parse_group(name).family, []).append(name)
        except ValueError as e:
            raise DatasetError(str(e)) from None
    if len(found) > 1:
        which = "; ".join(f"{', '.join(names)}: {fam}" for fam, names in found.items())
        raise DatasetError(
            f"a dataset holds groups of one family, not several ({which}); make one dataset per family"
        )
    if family not in found:
        ((other, names),) = found.items()
        theirs = sampler_for(names)
        raise DatasetError(
            f"group {names[0]} is of the {other} family, which the {theirs} sampler draws, "
            f"not {config.sampler}; use --sampler {theirs}"
        )
    if len(set(config.groups)) != len(config.groups):
        raise DatasetError(f"groups must not repeat (got {', '.join(config.groups)})")
    _check_number("`per_group`", config.per_group, 1, MAX_PER_GROUP, whole=True)
    if config.split is not None and config.split not in SPLITS:
        raise DatasetError(f"`split` must be one of {', '.join(SPLITS)} (got {config.split!r})")
    if config.balanced and config.per_group < 2:
        raise DatasetError(f"`per_group` must be at least 2 for a balanced dataset (got {config.per_group})")
    if not (isinstance(config.size, int) and 16 <= config.size <= 2048):
        raise DatasetError(f"`size` must be 16 to 2048 px (got {config.size})")
    _check_number("`seed`", config.seed, 0, MAX_SEED, whole=True)
    _check_number("`nudges`", config.nudges, 0, 100, whole=True)
    check_views(config.views)
    for name in ("balanced", "mask", "early_exit", "depth"):
        value = getattr(config, name)
        if not (isinstance(value, bool) or (name == "mask" and value is None)):
            valid = "True, False or None" if name == "mask" else "True or False"
            raise DatasetError(f"{name} must be {valid} (got {value!r})")
    check_tower(config.tower)
    check_physics(config.physics)
    check_engine(config.engine, config.physics)
    if config.trajectory_rate is not None:
        check_rate(config.trajectory_rate, config.physics)


RECORDED_DEFAULTS = {"mask": (True, False), "split": ("pairs", "legacy")}
"""The settings whose None means "new dataset: the first; resumed: as recorded, and a record
without the key predates the setting, so the second"."""


def with_recorded(config: GenerateConfig, *readers: Callable[[str], bytes | None]) -> GenerateConfig:
    """``config`` with each None of :data:`RECORDED_DEFAULTS` settled from the dataset already in
    the folder, else to a new dataset's value. Each reader returns a file of it (relative to its
    folder) or None; unreadable records are left to :func:`existing_groups` to refuse."""
    unset = [k for k in RECORDED_DEFAULTS if getattr(config, k) is None]
    if not unset:
        return config
    for rel in ("work/config.json", "dataset.json"):
        try:
            data = next((d for read in readers if (d := read(rel)) is not None), None)
            params = json.loads(data) if data is not None else None
        except (OSError, ValueError):
            continue
        if isinstance(params, dict) and rel == "dataset.json":
            params = params.get("parameters")
        if isinstance(params, dict):
            return replace(config, **{k: params.get(k, RECORDED_DEFAULTS[k][1]) for k in unset})
    return replace(config, **{k: RECORDED_DEFAULTS[k][0] for k in unset})


def split_scenes(rows: list[dict[str, Any]], seed: int, group: str, rule: str = "pairs") -> dict[str, str]:
    """Half train, half test, balanced by label within each half, fixed by the seed.

    ``pairs``: each label's scenes, in candidate order, are dealt in pairs, one to each side, a
    coin drawn from (seed, group, label, the pair's first candidate) saying which; an unpaired
    last scene takes the side it will have once its pair exists. So a smaller dataset of the same
    seed (whose scenes of each label are the first of the larger's) has every scene on the side
    the larger has it on, and each side holds half of each label, give or take that last scene.
    ``legacy``: one permutation of each label's scenes, which moves scenes between sides when the
    dataset grows (the rule before 2026-12-21, kept so older datasets resume as they were)."""
    if rule == "pairs":
        return _split_pairs(rows, seed, group)
    rng = np.random.default_rng([seed, group_id(parse_group(group)), 7919])
    split: dict[str, str] = {}
    extra_to_train = True
    for label in (True, False):
        ids = sorted(r["scene_id"] for r in rows if r["stable"] == label)
        n_train = len(ids) // 2
        if len(ids) % 2:
            n_train += extra_to_train
            extra_to_train = not extra_to_train
        for rank, k in enumerate(rng.permutation(len(ids))):
            split[ids[k]] = "train" if rank < n_train else "test"
    return split


def _split_pairs(rows: list[dict[str, Any]], seed: int, group: str) -> dict[str, str]:
    gid = group_id(parse_group(group))
    split: dict[str, str] = {}
    for label in (True, False):
        mine = sorted((r["index"], r["scene_id"]) for r in rows if r["stable"] == label)
        for k in range(0, len(mine), 2):
            coin = np.random.default_rng([seed, gid, 7919, int(label), mine[k][0]]).random() < 0.5
            sides = ("test", "train") if coin else ("train", "test")
            for (_, sid), side in zip(mine[k : k + 2], sides):
                split[sid] = side
    return split


def command_for(config: GenerateConfig, out: str | Path) -> str:
    """The ``teeter generate`` command that makes the dataset of ``config`` in ``out``, recorded on
    its card."""
    parts = ["teeter", "generate", "--out", str(out)]
    families = {name: tuple(g.name for g in groups) for name, groups in FAMILIES.items()}
    named = [name for name, groups in families.items() if groups == config.groups]
    parts += ["--groups", named[0] if named else ",".join(config.groups)]
    parts += ["--per-group", str(config.per_group), "--size", str(config.size), "--seed", str(config.seed)]
    if config.seed in RESERVED_SEEDS:
        parts.append("--allow-reserved-seed")
    if config.split == "legacy":
        parts += ["--split", "legacy"]
    parts += ["--sampler", config.sampler, "--balance" if config.balanced else "--natural"]
    if config.randomize != get_sampler(config.sampler).randomize:
        parts += ["--randomize", config.randomize.spec()]
    cam = config.camera
    parts += ["--pitch", f"{cam.pitch:g}", "--yaw", f"{cam.yaw:g}", "--fov", f"{cam.fov:g}"]
    parts += ["--framing", cam.framing] + (["--span", f"{cam.span:g}"] if cam.framing != "auto" else [])
    if config.engine != DEFAULT_ENGINE:
        parts += ["--engine", config.engine]
    if config.early_exit:
        parts.append("--early-exit")
    if config.trajectory_rate is not None:
        parts += ["--trajectories", f"{config.trajectory_rate:g}"]
    if not config.mask:
        parts.append("--no-mask")
    if config.nudges != 1:
        parts += ["--nudges", str(config.nudges)]
    if config.depth:
        parts.append("--depth")
    if config.views is not None:
        n = len(config.views)
        turns = ",".join(f"{t:.17g}" for t in config.views)
        parts += ["--views", str(n)] if config.views == even_turns(n) else ["--yaws", turns]
    for flag, key in (("--size-sigma", "size_sigma"), ("--size-delta", "size_delta")):
        if hasattr(config.tower, key) and getattr(config.tower, key) != getattr(TowerParams(), key):
            parts += [flag, repr(getattr(config.tower, key))]
    return " ".join(parts)
