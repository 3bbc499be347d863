"""The dataset on disk: generate balanced scene groups, label, render, split, index.

The folder's layout and reading it are :mod:`teeter.data.datafolder`'s; what a dataset is
(:class:`GenerateConfig`, its checks, seeds and splits) :mod:`teeter.data.genconfig`'s; its ledgers and
the refusal of a folder made otherwise :mod:`teeter.data.ledger`'s; local or fsspec URL
:mod:`teeter.base.storage`'s; running candidates on workers :mod:`teeter.data.workers`'. This module makes
the candidates, runs the generation and writes the index and the card; it names everything of
those modules, so ``from teeter.data.dataset import load_index`` and the like keep working.

DIR may also be an fsspec URL (``s3://bucket/towers``, ``memory://...``): the ledgers are then
kept in a local staging folder, each accepted picture is uploaded as it is made, and the index
goes up last (docs/scale.md).

Each candidate's randomness comes from (seed, group, index) alone and candidates are decided
strictly in index order, so the dataset is the same, byte for byte, whatever the number of
workers. A killed run, rerun with the same arguments, replays the ledger and goes on.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Callable, Iterator
from concurrent.futures import Executor, ProcessPoolExecutor
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from teeter.base.files import atomic_write
from teeter.base.storage import is_url as is_url
from teeter.base.storage import staging_folder as staging_folder
from teeter.data.datafolder import FOLDERS as FOLDERS
from teeter.data.datafolder import PICTURES as PICTURES
from teeter.data.datafolder import DatasetError as DatasetError
from teeter.data.datafolder import get_scene as get_scene
from teeter.data.datafolder import get_sim as get_sim
from teeter.data.datafolder import index_problem as index_problem
from teeter.data.datafolder import iter_index as iter_index
from teeter.data.datafolder import load_card as load_card
from teeter.data.datafolder import load_index as load_index
from teeter.data.datafolder import picture_path as picture_path
from teeter.data.datafolder import read_file as read_file
from teeter.data.datafolder import sha256 as sha256
from teeter.data.depthviews import view_pictures, write_pictures
from teeter.data.genconfig import DEFAULT_SEED as DEFAULT_SEED
from teeter.data.genconfig import MAX_PER_GROUP as MAX_PER_GROUP
from teeter.data.genconfig import MAX_SEED as MAX_SEED
from teeter.data.genconfig import RECORDED_DEFAULTS as RECORDED_DEFAULTS
from teeter.data.genconfig import RESERVED_SEEDS as RESERVED_SEEDS
from teeter.data.genconfig import SPLITS as SPLITS
from teeter.data.genconfig import GenerateConfig as GenerateConfig
from teeter.data.genconfig import check_config as check_config
from teeter.data.genconfig import check_physics as check_physics
from teeter.data.genconfig import check_seed as check_seed
from teeter.data.genconfig import check_tower as check_tower
from teeter.data.genconfig import command_for
from teeter.data.genconfig import with_recorded as with_recorded
from teeter.data.index import NEAR_EDGE_MM as NEAR_EDGE_MM
from teeter.data.index import index_schema as index_schema
from teeter.data.index import statics_columns as statics_columns
from teeter.data.index import write_index
from teeter.data.ledger import (
    Remote,
    accepts,
    all_groups,
    claim_folder,
    claim_staging,
    drop_missing,
    local_pictures,
    read_ledger,
    reader,
    sweep,
    wanted,
)
from teeter.data.ledger import existing_groups as existing_groups
from teeter.data.trajectories import save_part
from teeter.data.trajectories import write_dataset as write_trajectories
from teeter.data.workers import Inline, end_with
from teeter.data.workers import ordered_results as ordered_results
from teeter.physics.recorder import Trajectory, record
from teeter.physics.simulation import (
    DEFAULT_ENGINE,
    PhysicsParams,
    SimResult,
    is_fragile,
    simulate,
)
from teeter.rendering.renderer import render
from teeter.scene.camera import Camera
from teeter.scene.randomize import Randomize, draw
from teeter.scene.samplers import DEFAULT_SAMPLER, PaperParams, TowerParams, get_sampler
from teeter.scene.tower import Block, Scene, block_rng, look_rng, parse_group


@dataclass(frozen=True)
class SceneTask:
    group: str
    index: int
    seed: int
    size: int
    mask: bool
    nudges: int
    tower: TowerParams | PaperParams
    physics: PhysicsParams
    sampler: str = DEFAULT_SAMPLER
    camera: Camera = field(default_factory=Camera)
    randomize: Randomize = field(default_factory=Randomize)
    want_stable: bool = True
    want_unstable: bool = True
    """Whether the client still had room for each label when it sent the task: a candidate of a
    label whose quota is full is rejected anyway, so it gets neither nudges nor a picture."""
    engine: str = DEFAULT_ENGINE
    early_exit: bool = False
    depth: bool = False
    views: tuple[float, ...] | None = None
    trajectory_rate: float | None = None


@dataclass
class SceneOutcome:
    """One candidate, made: what the client needs to decide, record and write it."""

    group: str
    index: int
    scene: Scene
    sim: SimResult
    png: bytes
    mask_png: bytes | None
    seconds: float
    fall_png: bytes | None = None
    views: list[dict[str, Any]] | None = None
    """Every view's camera and pictures (:func:`~teeter.data.depthviews.view_pictures`), with depth or
    views."""
    trajectory: Trajectory | None = None

    @property
    def scene_id(self) -> str:
        return scene_id(self.group, self.index)


def scene_id(group: str, index: int) -> str:
    return f"{group}-{index:06d}"


def make_scene(task: SceneTask) -> SceneOutcome:
    """Sample, simulate, check fragility and render one candidate: the unit of work that
    local workers and cluster workers alike run."""
    t0 = time.perf_counter()
    group = parse_group(task.group)
    rng = block_rng(task.seed, group, task.index)
    scene = get_sampler(task.sampler).sample(group, rng, task.tower)
    scene.meta.update({"group": task.group, "index": task.index, "seed": task.seed})
    if task.randomize.on or group.family != "paper":
        look = draw(task.randomize, look_rng(task.seed, group, task.index))
        scene = with_look(scene, look, task.camera, "cloth" if group.family == "cubes" else "wood")
    how = {"engine": task.engine, "early_exit": task.early_exit}
    traj = None
    if task.trajectory_rate is None:
        sim = simulate(scene, task.physics, label_only=not task.want_unstable, **how)
    else:
        sim, traj = record(
            scene, task.physics, task.trajectory_rate, label_only=not task.want_unstable, **how
        )
    if not (task.want_stable if sim.stable else task.want_unstable):
        return SceneOutcome(task.group, task.index, scene, sim, b"", None, time.perf_counter() - t0)
    if task.nudges:
        sim.fragile = is_fragile(scene, sim.stable, rng, task.physics, nudges=task.nudges, **how)
    pic = render(scene, task.size, camera=task.camera)
    views = None
    if task.depth or task.views is not None:
        views = view_pictures(scene, pic, task.camera, task.views, mask=task.mask, depth=task.depth)
    return SceneOutcome(
        task.group,
        task.index,
        scene,
        sim,
        pic.png(),
        pic.mask_png() if task.mask else None,
        time.perf_counter() - t0,
        pic.fall_mask_png(sim.moved) if task.mask else None,
        views,
        traj,
    )


def with_look(scene: Scene, look: dict[str, float], camera: Camera, style: str) -> Scene:
    """``scene`` carrying its picture's look (``meta.look``: the family's ``style``, the camera it
    is seen through and the drawn factors), scaled by the look's ``scale`` (blocks and positions
    alike), so that the stored scene renders to its dataset picture on its own."""
    k = look["scale"]
    blocks = [
        Block(tuple(k * v for v in b.size), tuple(k * v for v in b.position), b.orientation, b.color)  # type: ignore[arg-type]
        for b in scene.blocks
    ]
    meta = {**scene.meta, "look": {"style": style, "camera": asdict(camera), **look}}
    return Scene(blocks, meta)


def _ledger_row(
    outcome: SceneOutcome,
    accepted: bool,
    paths: dict[str, str | None],
    views: list[dict[str, Any]] | None = None,
) -> dict[str, Any]:
    data = {"image": outcome.png, "mask": outcome.mask_png, "fall_mask": outcome.fall_png}
    pictures: dict[str, Any] = {}
    for kind in PICTURES:
        if paths.get(kind) is not None and data[kind] is not None:
            pictures.update({f"{kind}_sha256": sha256(data[kind]), f"{kind}_bytes": len(data[kind])})
    row = {
        "index": outcome.index,
        "scene_id": outcome.scene_id,
        "accepted": accepted,
        "stable": outcome.sim.stable,
        **{kind: paths.get(kind) for kind in PICTURES},
        **pictures,
        "scene": outcome.scene.to_dict(),
        "sim": outcome.sim.to_dict(),
        "seconds": round(outcome.seconds, 4),
    }
    return row if views is None else {**row, "views": views}


# --- generation -----------------------------------------------------------------------------


def generate(
    out: str | Path,
    config: GenerateConfig = GenerateConfig(),
    *,
    workers: int | None = None,
    executor: Executor | Any | None = None,
    progress: bool = True,
    command: str | None = None,
    staging: str | Path | None = None,
    allow_reserved_seed: bool = False,
) -> Path | str:
    """Make (or finish) the dataset in ``out`` and return the path of its index.

    ``executor`` is anything with ``submit(fn, arg)`` returning a future (a dask Client works);
    by default a process pool of ``workers`` (all cores) runs the scenes. ``out`` may be an
    fsspec URL; its ledgers then live in ``staging`` (default :func:`staging_folder`). A seed of
    :data:`RESERVED_SEEDS` is refused unless ``allow_reserved_seed`` (its scenes trained a
    shipped model, so they are no test for it). A rerun removes the temp files a killed run left
    in a local ``out``.
    """
    from tqdm.auto import tqdm

    if staging is not None and not is_url(out):
        raise DatasetError("`staging` is only for an `out` URL; a local `out` keeps its own ledgers")
    check_config(config)
    check_seed(config.seed, allow_reserved_seed)
    if config.trajectory_rate is not None and is_url(out):
        raise DatasetError("trajectories are written to a local dataset folder; copy it up afterwards")
    local = (Path(staging) if staging else staging_folder(str(out))) if is_url(out) else Path(out)
    remote = Remote(str(out)) if is_url(out) else None
    config = with_recorded(config, reader(local), *([remote.read] if remote is not None else []))
    have = existing_groups(local, config)
    if remote is not None:
        have = list(dict.fromkeys([*remote.existing_groups(config), *have]))
    full = all_groups(config, have)
    claim_folder(local, config)
    if remote is not None:
        claim_staging(local, remote)
        remote.put("work/config.json", (local / "work" / "config.json").read_bytes())
        drop_missing(local, full, remote.pictures())
        put = remote.put
    else:
        sweep(local, full.groups)
        drop_missing(local, full, local_pictures(local))

        def put(rel: str, data: bytes) -> None:
            atomic_write(local / rel, data)

    if workers is None and hasattr(executor, "nthreads"):
        workers = sum(executor.nthreads().values())  # a dask Client: keep every thread busy
    workers = workers or os.cpu_count() or 1
    own_pool = None
    if executor is None:
        if workers == 1:
            executor = Inline()
        else:
            executor = own_pool = ProcessPoolExecutor(workers, initializer=end_with, initargs=(os.getpid(),))
    # tasks in flight keep a pool busy; run inline, each would be computed and maybe thrown away
    window = 1 if isinstance(executor, Inline) else max(4, 4 * workers)
    started = time.time()
    try:
        ledger = {g: local / "work" / f"{g}.jsonl" for g in full.groups}
        done = sum(wanted(read_ledger(path), full)[2] for path in ledger.values())
        bar = tqdm(
            total=len(full.groups) * full.per_group,
            initial=done,
            desc="scenes",
            unit="scene",
            disable=not progress,
        )
        for group in full.groups:
            _generate_group(local, put, group, full, read_ledger(ledger[group]), executor, window, bar)
        bar.close()
    finally:
        if own_pool is not None:
            own_pool.shutdown(cancel_futures=True)
    if full.groups != config.groups or not command:
        command = command_for(full, out)  # the command that makes all the groups at once
    if full.trajectory_rate is not None:
        write_trajectories(local, full)
    index = write_index(
        local,
        full,
        command=command,
        seconds=time.time() - started,
        name=Path(str(out).rstrip("/")).name,
        read=remote.get if remote is not None else None,
    )
    return remote.publish(local) if remote is not None else index


def _generate_group(
    out: Path,
    put: Callable[[str, bytes], None],
    group: str,
    config: GenerateConfig,
    rows: list[dict[str, Any]],
    executor: Any,
    window: int,
    bar: Any,
) -> None:
    need_s, need_u, accepted = wanted(rows, config)
    if accepted >= config.per_group:
        return
    ledger = (out / "work" / f"{group}.jsonl").open("ab")

    def task(k: int) -> SceneTask:
        return SceneTask(
            group,
            k,
            config.seed,
            config.size,
            config.mask,
            config.nudges,
            config.tower,
            config.physics,
            config.sampler,
            config.camera,
            config.randomize,
            want_stable=not config.balanced or need_s > 0,
            want_unstable=not config.balanced or need_u > 0,
            engine=config.engine,
            early_exit=config.early_exit,
            depth=config.depth,
            views=config.views,
            trajectory_rate=config.trajectory_rate,
        )

    tasks = (task(k) for k in _count(len(rows)))
    stream = ordered_results(lambda t: executor.submit(make_scene, t), tasks, window)
    try:
        for outcome in stream:
            ok = accepts(outcome.sim.stable, need_s, need_u, accepted, config)
            paths: dict[str, str | None] = {}
            views = None
            if ok:
                made = {"image": outcome.png, "mask": outcome.mask_png, "fall_mask": outcome.fall_png}
                for kind, data in made.items():
                    if data is not None:
                        paths[kind] = picture_path(kind, group, outcome.scene_id)
                        put(paths[kind], data)
                if outcome.views is not None:
                    own = {kind: (paths.get(kind), made[kind]) for kind in ("image", "mask")}
                    views = write_pictures(outcome.views, group, outcome.scene_id, own, put)
                if outcome.trajectory is not None:
                    save_part(out, outcome.scene_id, group, outcome.trajectory)
                accepted += 1
                if outcome.sim.stable:
                    need_s -= 1
                else:
                    need_u -= 1
                bar.update(1)
            ledger.write((json.dumps(_ledger_row(outcome, ok, paths, views)) + "\n").encode())
            ledger.flush()
            if accepted >= config.per_group:
                break
            if outcome.index > 200 * config.per_group + 1000:
                raise DatasetError(f"{group}: fewer than 1 in 200 candidates fit the balance; giving up")
    finally:
        stream.close()
        ledger.close()


def _count(start: int) -> Iterator[int]:
    k = start
    while True:
        yield k
        k += 1
