"""Trajectories: each block's pose over the simulation that labelled the tower, at a fixed rate.

A :class:`~teeter.physics.recorder.Recorder` watches the labelling run itself
(:func:`teeter.physics.simulation.simulate`'s ``observer``), so a trajectory comes from the very
simulation that gave the label: same seed, same steps, same bytes, the label and record unchanged.
Poses are read at the protocol's checks (every :data:`~teeter.physics.protocol.CHECK_EVERY` steps,
10 ms at 1000 Hz), sample ``k`` at the check nearest ``k / rate`` seconds (its exact time is
stored), so the rate is at most the check rate (100 Hz); a run that stops early (``early_exit``,
``label_only``) is stepped on to the end for the record, so a trajectory always covers the whole
duration.

One parquet table per dataset (:data:`FILE`, :data:`SCHEMA`): a row per scene, sample and block
with ``scene_id, block, t, x, y, z, qx, qy, qz, qw``: the block's centre in the world frame (m; z
up, the ground the plane z = 0, the camera looking along +y) and its orientation as a unit
quaternion, scalar last (the scene file's ``orientation``), ordered by scene, then time, then
block. Its schema metadata (``teeter``) records the rate and the simulation set-up.
:func:`trajectories` re-simulates an existing dataset to make one.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from teeter.physics.protocol import CHECK_EVERY, PhysicsParams
from teeter.physics.recorder import DEFAULT_RATE as DEFAULT_RATE
from teeter.physics.recorder import Recorder as Recorder
from teeter.physics.recorder import Trajectory as Trajectory
from teeter.physics.recorder import TrajectoryError as TrajectoryError
from teeter.physics.recorder import check_rate as check_rate
from teeter.physics.recorder import record as record
from teeter.physics.recorder import sample_checks as sample_checks

if TYPE_CHECKING:
    import pandas as pd


FILE = "trajectories.parquet"
"""The dataset's trajectory table, beside its index."""
COLUMNS = ("scene_id", "block", "t", "x", "y", "z", "qx", "qy", "qz", "qw")
POSE = COLUMNS[3:]


# --- the table ------------------------------------------------------------------------------


def schema(meta: dict[str, Any]) -> Any:
    """The Arrow schema of :data:`FILE`, ``meta`` stored as JSON under the ``teeter`` key."""
    import pyarrow as pa

    cols = [("scene_id", pa.string()), ("block", pa.int32()), ("t", pa.float64())]
    cols += [(name, pa.float64()) for name in POSE]
    return pa.schema(cols, metadata={"teeter": json.dumps(meta, sort_keys=True)})


def table_meta(params: PhysicsParams, rate: float, engine: str, early_exit: bool) -> dict[str, Any]:
    """What the table records of its making: the rate, the physics and how poses are given."""
    from dataclasses import asdict

    return {
        "rate": float(rate),
        "physics": asdict(params),
        "engine": engine,
        "early_exit": bool(early_exit),
        "check_every": CHECK_EVERY,
        "frame": "world: z up, ground z = 0, camera looking along +y; positions in m",
        "quaternion": "qx qy qz qw (scalar last)",
    }


def rows(scene_id: str, traj: Trajectory) -> Any:
    """One scene's rows of the table (an Arrow record batch, by time, then block)."""
    import pyarrow as pa

    n_t, n_b, _ = traj.poses.shape
    flat = traj.poses.reshape(n_t * n_b, 7)
    arrays = [
        pa.array([scene_id] * (n_t * n_b), pa.string()),
        pa.array(np.tile(np.arange(n_b, dtype=np.int32), n_t)),
        pa.array(np.repeat(traj.times, n_b)),
        *(pa.array(flat[:, j]) for j in range(7)),
    ]
    return pa.RecordBatch.from_arrays(arrays, schema=schema({}).remove_metadata())


def write_table(path: Path, items: Iterable[tuple[str, Trajectory]], meta: dict[str, Any]) -> Path:
    """Write the trajectories ``items`` (scene id, trajectory) to ``path``, atomically."""
    import pyarrow.parquet as pq

    from teeter.base.files import atomic_path

    sch = schema(meta)
    with atomic_path(path) as tmp, pq.ParquetWriter(tmp, sch) as writer:
        for scene_id, traj in items:
            writer.write_batch(rows(scene_id, traj))
    return path


def table_path(data: str | Path) -> Path:
    """The trajectory table of ``data``: the file itself, or :data:`FILE` in a dataset folder;
    TrajectoryError when there is none."""
    path = Path(data)
    path = path / FILE if path.is_dir() else path
    if not path.is_file():
        raise TrajectoryError(
            f"{path} not found: make the dataset with `teeter generate ... --trajectories` or add them "
            f"with `teeter trajectories {data}`"
        )
    return path


def load_trajectories(data: str | Path) -> pd.DataFrame:
    """The trajectory table of a dataset folder (or the file) as a DataFrame, its set-up in
    ``df.attrs["teeter"]`` (:func:`table_meta`)."""
    import pyarrow.parquet as pq

    path = table_path(data)
    try:
        table = pq.read_table(path)
    except Exception as e:  # pyarrow's errors for a file that is not parquet
        raise TrajectoryError(f"{path} is not a trajectory table ({str(e).splitlines()[0]})") from None
    if list(table.column_names) != list(COLUMNS):
        raise TrajectoryError(f"{path} is not a trajectory table (columns {', '.join(table.column_names)})")
    df = table.to_pandas()
    df.attrs["teeter"] = json.loads((table.schema.metadata or {}).get(b"teeter", b"{}"))
    return df


def trajectory_of(df: pd.DataFrame, scene_id: str, rate: float | None = None) -> Trajectory:
    """One scene's :class:`Trajectory` from a table :func:`load_trajectories` read (``rate`` None:
    the table's own)."""
    part = df[df["scene_id"] == scene_id]
    if part.empty:
        raise TrajectoryError(f"scene {scene_id} has no trajectory in the table")
    n_b = int(part["block"].max()) + 1
    times = part["t"].to_numpy()[::n_b]
    poses = part[list(POSE)].to_numpy().reshape(len(times), n_b, 7)
    return Trajectory(times, poses, float(rate or df.attrs.get("teeter", {}).get("rate", DEFAULT_RATE)))


def by_scene(df: pd.DataFrame) -> dict[str, Trajectory]:
    """Every scene's :class:`Trajectory` in a table, by scene id."""
    rate = float(df.attrs.get("teeter", {}).get("rate", DEFAULT_RATE))
    return {str(sid): trajectory_of(part, str(sid), rate) for sid, part in df.groupby("scene_id", sort=False)}


# --- re-simulating a dataset ----------------------------------------------------------------


def dataset_setup(card: dict[str, Any]) -> tuple[PhysicsParams, str, bool]:
    """The physics, engine and early exit that labelled a dataset, from its card."""
    params = card.get("parameters", {})
    physics = PhysicsParams(**params.get("physics", {}))
    return physics, params.get("engine", "bullet"), bool(params.get("early_exit", False))


def _resimulate(job: tuple[str, str, PhysicsParams, float, str, bool]) -> tuple[str, Any, Trajectory]:
    from teeter.scene.tower import scene_from_dict

    scene_id, scene_json, physics, rate, engine, early_exit = job
    scene = scene_from_dict(json.loads(scene_json), check=False)
    sim, traj = record(scene, physics, rate, engine=engine, early_exit=early_exit)
    return scene_id, sim, traj


def resimulated(
    index: pd.DataFrame, card: dict[str, Any], rate: float, *, workers: int = 1, progress: bool = False
) -> Iterator[tuple[str, Trajectory]]:
    """Each scene of ``index`` simulated again as its dataset's card says it was labelled, with its
    trajectory at ``rate``, in index order; TrajectoryError when a scene's label or final poses
    come out other than the index records (another engine version, say)."""
    from concurrent.futures import ProcessPoolExecutor

    from tqdm.auto import tqdm

    physics, engine, early_exit = dataset_setup(card)
    check_rate(rate, physics)
    jobs = [(str(r.scene_id), r.scene, physics, rate, engine, early_exit) for r in index.itertuples()]
    finals = dict(zip(index["scene_id"], index["final_positions"]))
    labels = dict(zip(index["scene_id"], index["stable"]))
    pool = ProcessPoolExecutor(workers) if workers > 1 and len(jobs) > 1 else None
    try:
        made = pool.map(_resimulate, jobs, chunksize=4) if pool else map(_resimulate, jobs)
        for scene_id, sim, traj in tqdm(made, total=len(jobs), desc="trajectories", disable=not progress):
            if sim.stable != bool(labels[scene_id]) or sim.final_positions != json.loads(finals[scene_id]):
                raise TrajectoryError(
                    f"{scene_id} simulated again does not end as its index records (label or final "
                    "poses differ: another engine version?); its trajectory would not be the labelling run's"
                )
            yield scene_id, traj
    finally:
        if pool is not None:
            pool.shutdown(cancel_futures=True)


def trajectories(
    data: str | Path,
    *,
    rate: float = DEFAULT_RATE,
    out: str | Path | None = None,
    workers: int | None = None,
    progress: bool = True,
) -> Path:
    """Re-simulate every scene of the dataset folder ``data`` as it was labelled and write their
    trajectories at ``rate`` to ``out`` (default ``data/trajectories.parquet``); return its path.

    Each run is checked against the index (label and final poses, to the bit), so the table is
    that of the labelling runs; nothing is written unless every scene passes."""
    from teeter.base.storage import is_url
    from teeter.data.datafolder import load_card, load_index

    if is_url(data):
        raise TrajectoryError(f"trajectories are made from a local dataset folder, not {data}")
    card = load_card(data)
    physics, engine, early_exit = dataset_setup(card)
    check_rate(rate, physics)
    index = load_index(data)
    target = Path(out) if out is not None else Path(data) / FILE
    recorded = card.get("parameters", {}).get("trajectory_rate")
    if recorded is not None and recorded != rate and target.resolve() == (Path(data) / FILE).resolve():
        raise TrajectoryError(
            f"{data} was made with trajectories at {recorded:g} Hz (its card records them); "
            f"write {rate:g} Hz elsewhere with `out`"
        )
    items = resimulated(index, card, rate, workers=workers or os.cpu_count() or 1, progress=progress)
    return write_table(target, items, table_meta(physics, rate, engine, early_exit))


# --- a dataset's generation -----------------------------------------------------------------

PARTS = "work/trajectories"
"""Where ``generate`` keeps each accepted scene's trajectory until the table is written."""


def save_part(out: Path, scene_id: str, group: str, traj: Trajectory) -> None:
    """Keep one accepted scene's poses (an .npy file under :data:`PARTS`) for a resumed run."""
    import io

    from teeter.base.files import atomic_write

    buf = io.BytesIO()
    np.save(buf, traj.poses, allow_pickle=False)
    atomic_write(out / PARTS / group / f"{scene_id}.npy", buf.getvalue())


def write_dataset(out: Path, config: Any) -> Path:
    """Write ``out``'s :data:`FILE` from the kept poses of the scenes its index holds (the first
    ``per_group`` accepted of each group's ledger, in index order); ``config`` is its
    :class:`~teeter.data.genconfig.GenerateConfig`."""
    from teeter.data.ledger import read_ledger

    rate = config.trajectory_rate
    times = np.array(
        [round(c * CHECK_EVERY / config.physics.hz, 6) for c in sample_checks(config.physics, rate)]
    )

    def items() -> Iterator[tuple[str, Trajectory]]:
        for group in config.groups:
            taken = [r for r in read_ledger(out / "work" / f"{group}.jsonl") if r["accepted"]]
            for r in taken[: config.per_group]:
                part = out / PARTS / group / f"{r['scene_id']}.npy"
                if not part.is_file():
                    raise TrajectoryError(
                        f"{part} is missing; remove the dataset's work folder entry or rerun"
                    )
                yield r["scene_id"], Trajectory(times, np.load(part, allow_pickle=False), rate)

    meta = table_meta(config.physics, rate, config.engine, config.early_exit)
    return write_table(out / FILE, items(), meta)


def trajectories_for(
    data: str | Path, scene_ids: Iterable[str], *, rate: float | None = None, progress: bool = False
) -> dict[str, Trajectory]:
    """The trajectories of ``scene_ids`` of the dataset folder ``data``: read from its table when
    it has one (and ``rate`` is None or the table's), else simulated again as they were labelled
    (:func:`resimulated`, at ``rate`` or :data:`DEFAULT_RATE`)."""
    from teeter.data.datafolder import load_card, load_index

    wanted = list(dict.fromkeys(scene_ids))
    path = Path(data) / FILE
    if path.is_file():
        table = load_trajectories(path)
        if rate is None or table.attrs["teeter"].get("rate") == rate:
            have = by_scene(table[table["scene_id"].isin(wanted)])
            missing = [s for s in wanted if s not in have]
            if missing:
                raise TrajectoryError(f"scene {missing[0]} has no trajectory in {path}")
            return have
    index = load_index(data)
    rows = index[index["scene_id"].isin(wanted)]
    missing = sorted(set(wanted) - set(rows["scene_id"]))
    if missing:
        raise TrajectoryError(f"scene {missing[0]} is not in {data}'s index")
    made = resimulated(rows, load_card(data), rate or DEFAULT_RATE, workers=1, progress=progress)
    return dict(made)
