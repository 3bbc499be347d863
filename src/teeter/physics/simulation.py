"""Stability labels from a physics engine: every scene in a fresh world, the same command sequence.

The protocol (docs/physics.md): 2.0 s at 1000 Hz, gravity -9.81 m/s^2, blocks as rigid bodies
of wood (600 kg/m^3) on a static ground plane, friction 0.5 on every surface (pybullet multiplies
the two bodies' values: a Coulomb coefficient of 0.25) and restitution 0. A tower is unstable
when any block's centre is ever more than ``tau`` from its start within t <= T (:data:`LABEL_RULE`,
the one rule of every path: full runs, label-only runs, early exits and the judges built on them).

Two engines run it (``engine=``): ``bullet`` (pybullet at its default solver settings, the
paper's engine and the default; :mod:`teeter.physics.bullet_world`) and ``mujoco`` (MuJoCo with stiff
contacts chosen by measured agreement with Bullet, towers within a millimetre or two of the
analytic edge left to Bullet; :mod:`teeter.physics.mujoco_world`, an optional extra).
This module holds what both share: the stepping loop, the early exits and the record
(:class:`SimResult`); it reaches each engine through :data:`ENGINES` (:mod:`teeter.physics.engines`) and
re-exports the parameters and the world interface from :mod:`teeter.physics.protocol`.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, fields, replace
from typing import Any

import numpy as np

from teeter.base.errors import TeeterError
from teeter.physics.engines import DEFAULT_ENGINE as DEFAULT_ENGINE
from teeter.physics.engines import ENGINES as ENGINES
from teeter.physics.engines import Engine as Engine
from teeter.physics.protocol import CHECK_EVERY as CHECK_EVERY
from teeter.physics.protocol import DENSITY as DENSITY
from teeter.physics.protocol import DURATION as DURATION
from teeter.physics.protocol import FRICTION as FRICTION
from teeter.physics.protocol import GRAVITY as GRAVITY
from teeter.physics.protocol import HZ as HZ
from teeter.physics.protocol import LABEL_RULE as LABEL_RULE
from teeter.physics.protocol import MUJOCO as MUJOCO
from teeter.physics.protocol import RESTITUTION as RESTITUTION
from teeter.physics.protocol import STABLE_WINDOW as STABLE_WINDOW
from teeter.physics.protocol import TAU as TAU
from teeter.physics.protocol import MujocoSettings as MujocoSettings
from teeter.physics.protocol import PhysicsParams as PhysicsParams
from teeter.physics.protocol import World as World
from teeter.physics.protocol import row_norms as row_norms
from teeter.physics.statics import analytic_judge
from teeter.scene.tower import Scene, boxes_overlap

Observer = Callable[[int, World], None]
"""Called with (check number, world) after each check of :func:`run_world`, the world's state then
readable (:mod:`teeter.data.trajectories` records poses with one)."""


class SimulationError(TeeterError, ValueError):
    """A simulation whose state went non-finite (a scene the engine cannot integrate)."""


class EngineError(TeeterError, ValueError):
    """An engine name that is not one of :data:`ENGINES`."""


@dataclass
class SimResult:
    """What one simulation found. Per-block lists are in the scene's block order."""

    stable: bool
    max_displacement: float
    moved: list[int]
    """The blocks that were beyond tau at some check (:data:`LABEL_RULE`); the tower is unstable
    when there is any."""
    displacement: list[float]
    """Each block's displacement at the end of the run (m); a block that wobbled back can be in
    ``moved`` with a displacement under tau."""
    rotation: list[float]
    """Rotation angle of each block between t = 0 and the end (radians)."""
    first_exceeded: list[float | None]
    """Time (s) at which each block's displacement first exceeded tau, None if it never did."""
    simulated_time: float
    early_exit: bool
    final_positions: list[list[float]] = field(default_factory=list)
    final_orientations: list[list[float]] = field(default_factory=list)
    fragile: bool | None = None
    """True when a ~1 mm nudge of every block flips the label (None: not checked)."""

    @property
    def n_moved(self) -> int:
        return len(self.moved)

    @property
    def first_moved(self) -> list[int]:
        """The blocks that moved first (:func:`first_moved`)."""
        return first_moved(self.first_exceeded)

    def to_dict(self) -> dict[str, Any]:
        d = {f.name: _copied(getattr(self, f.name)) for f in fields(self)}
        d["n_moved"] = self.n_moved
        return d


def _copied(value: Any) -> Any:
    """``value`` with its lists (and lists in lists) copied: what ``asdict`` gives a record of
    numbers and lists, without its deep copy of every number (a noticeable share of a label's time)."""
    if isinstance(value, list):
        return [_copied(v) for v in value]
    return value


def first_moved(first_exceeded: Sequence[float | None]) -> list[int]:
    """The blocks whose displacement exceeded tau first: every block whose ``first_exceeded`` time
    is the earliest (ties are common, blocks of one sub-stack crossing in the same 10 ms), in
    block order; empty when none did. None and NaN (parquet's missing value) mean "never"."""
    times = [(k, t) for k, t in enumerate(first_exceeded) if t is not None and not math.isnan(t)]
    if not times:
        return []
    earliest = min(t for _, t in times)
    return [k for k, t in times if t == earliest]


def check_engine(engine: str, params: PhysicsParams | None = None) -> None:
    """EngineError unless ``engine`` is one of :data:`ENGINES` and can honour ``params`` (Bullet's
    solver iterations and a bouncing contact are Bullet's alone); EngineMissing when it is
    ``mujoco`` and MuJoCo is not installed (each one line, naming what is valid or how to install)."""
    if engine not in ENGINES:
        raise EngineError(f"unknown engine {engine!r}; valid engines: {', '.join(ENGINES)}")
    spec = ENGINES[engine]
    if params is not None and not spec.solver_iterations and params.solver_iterations is not None:
        raise EngineError("physics.solver_iterations is a Bullet setting; leave it None for other engines")
    if params is not None and not spec.bounces and params.restitution != 0:
        raise EngineError(
            f"physics.restitution must be 0 for the {engine} engine (its contacts do not bounce)"
        )
    if spec.optional:
        spec.module().load()


def engine_settings(engine: str) -> dict[str, Any] | None:
    """The settings beyond :class:`PhysicsParams` that decide ``engine``'s labels, which a resumed
    dataset must share: MuJoCo's and its stable window; None for Bullet (the protocol itself)."""
    spec = ENGINES.get(engine)
    if spec is None or not spec.settings_decide_labels:
        return None
    return {**spec.settings, "stable_window": spec.stable_window}


def engine_record(engine: str) -> dict[str, Any]:
    """The engine's name, version and settings, as a dataset card records them."""
    check_engine(engine)
    spec = ENGINES[engine]
    return {
        "name": engine,
        "version": spec.module().version(),
        "settings": dict(spec.settings),
        "stable_window": spec.stable_window,
    }


def open_world(engine: str, scene: Scene, params: PhysicsParams = PhysicsParams()) -> World:
    """``scene`` built in a fresh world of ``engine``, at rest at t = 0."""
    check_engine(engine, params)
    return ENGINES[engine].module().open_world(scene, params)


def _quat_angle(q0: np.ndarray, q1: np.ndarray) -> np.ndarray:
    dots = np.clip(np.abs(np.sum(q0 * q1, axis=1)), 0.0, 1.0)
    return 2 * np.arccos(dots)


def simulate(
    scene: Scene,
    params: PhysicsParams = PhysicsParams(),
    *,
    engine: str = DEFAULT_ENGINE,
    label_only: bool = False,
    early_exit: bool = False,
    observer: Observer | None = None,
) -> SimResult:
    """Simulate ``scene`` in its own world of ``engine`` and return its stability record.

    ``label_only`` stops as soon as a block has moved beyond tau, which settles the label
    (:data:`LABEL_RULE`: a block once beyond tau makes the tower unstable whether or not it comes
    back), so it is the full run's label; the full run is the reference for the rest of the record.
    ``early_exit`` does that and also stops a tower that has stood still for
    ``params.stable_window`` (the validated stable rule, docs/physics.md#the-early-exit); the record
    then holds the state at the time it stopped (``simulated_time``). The ``mujoco`` engine hands
    a tower within :attr:`MujocoSettings.referee` of the analytic edge to Bullet
    (:func:`refereed`); :func:`open_world` and :func:`run_world` step MuJoCo itself. ``observer``
    sees every check to the end of the duration, the early-stopped run's too (:func:`run_world`).
    """
    referee = ENGINES[engine].referee if engine in ENGINES else None
    if referee is not None and refereed(scene):
        check_engine(engine, params)  # refuse what MuJoCo cannot honour, whichever engine labels it
        engine = referee
    world = open_world(engine, scene, params)
    try:
        how = {"label_only": label_only, "early_exit": early_exit, "observer": observer}
        return run_world(world, scene, params, engine=engine, **how)
    finally:
        world.close()


def refereed(scene: Scene, settings: MujocoSettings = MUJOCO) -> bool:
    """Whether the MuJoCo engine leaves ``scene`` to Bullet: its analytic margin is within
    ``settings.referee`` of the edge (a block in the air has no margin and stays MuJoCo's)."""
    if settings.referee <= 0:
        return False
    margin = analytic_judge(scene).margin
    return math.isfinite(margin) and abs(margin) < settings.referee


def stable_window(params: PhysicsParams, engine: str) -> float:
    """The early exit's window in seconds: ``params.stable_window``, or the engine's validated one."""
    return STABLE_WINDOW[engine] if params.stable_window is None else params.stable_window


def run_world(
    world: World,
    scene: Scene,
    params: PhysicsParams,
    *,
    engine: str = DEFAULT_ENGINE,
    label_only: bool = False,
    early_exit: bool = False,
    observer: Observer | None = None,
) -> SimResult:
    """Step ``world`` (``scene`` built by :func:`open_world` or an engine's own class) to the
    record; ``label_only`` and ``early_exit`` as in :func:`simulate`. ``observer`` is called after
    every check; a run that stops early is then stepped on to the end for it alone, the record
    still the state when it stopped, so the label and record are those of a run without it."""
    label_only = label_only or early_exit
    dt = 1.0 / params.hz
    p0 = np.array([b.position for b in scene.blocks], dtype=float)
    q0 = np.array([b.orientation for b in scene.blocks], dtype=float)
    n_chunks = int(round(params.duration * params.hz / CHECK_EVERY))
    window = max(1, int(round(stable_window(params, engine) * params.hz / CHECK_EVERY)))
    first: list[float | None] = [None] * len(scene.blocks)
    pos = p0
    early = False
    calm = 0
    chunk = 0
    for chunk in range(1, n_chunks + 1):
        world.advance()
        pos = world.positions()
        if observer is not None:
            observer(chunk, world)
        disp = row_norms(pos - p0)
        over = disp > params.tau
        if over.any():
            t = round(chunk * CHECK_EVERY * dt, 6)
            for k in np.flatnonzero(over):
                if first[k] is None:
                    first[k] = t
            if label_only:
                early = chunk < n_chunks
                break
        if early_exit:
            still = disp.max() <= params.stable_bound and world.speeds().max() <= params.stable_speed
            calm = calm + 1 if still else 0
            if calm >= window:
                early = chunk < n_chunks
                break
    orn = world.orientations()
    if not (np.isfinite(pos).all() and np.isfinite(orn).all()):
        raise SimulationError(
            f"the simulation went non-finite by t = {chunk * CHECK_EVERY * dt:g} s; no label"
        )
    disp = row_norms(pos - p0)
    moved = [k for k, f in enumerate(first) if f is not None]
    result = SimResult(
        stable=not moved,
        max_displacement=float(disp.max()),
        moved=moved,
        displacement=[float(v) for v in disp],
        rotation=[float(v) for v in _quat_angle(q0, orn)],
        first_exceeded=first,
        simulated_time=round(chunk * CHECK_EVERY * dt, 6),
        early_exit=early,
        final_positions=pos.tolist(),
        final_orientations=orn.tolist(),
    )
    if observer is not None:
        for rest in range(chunk + 1, n_chunks + 1):
            world.advance()
            observer(rest, world)
    return result


def nudged(scene: Scene, rng: np.random.Generator, amount: float = 0.001) -> Scene:
    """The scene with every block shifted horizontally by ``amount``: along x for a 2D tower
    (it stays in its plane), in a random horizontal direction for a 3D one.

    A block whose shift would make it interpenetrate a neighbour keeps its place.
    """
    flat = len({round(b.position[1], 9) for b in scene.blocks}) == 1
    blocks = list(scene.blocks)
    for i, b in enumerate(blocks):
        angle = rng.choice([0.0, math.pi]) if flat else rng.uniform(0, 2 * math.pi)
        x, y, z = b.position
        shifted = replace(b, position=(x + amount * math.cos(angle), y + amount * math.sin(angle), z))
        if not any(boxes_overlap(shifted, o) for j, o in enumerate(blocks) if j != i):
            blocks[i] = shifted
    return Scene(blocks, dict(scene.meta))


def is_fragile(
    scene: Scene,
    stable: bool,
    rng: np.random.Generator,
    params: PhysicsParams = PhysicsParams(),
    *,
    nudges: int = 1,
    amount: float = 0.001,
    engine: str = DEFAULT_ENGINE,
    early_exit: bool = False,
) -> bool:
    """Whether any of ``nudges`` random ~1 mm nudges of every block flips the label."""
    return any(
        simulate(
            nudged(scene, rng, amount), params, engine=engine, label_only=True, early_exit=early_exit
        ).stable
        != stable
        for _ in range(nudges)
    )


def final_scene(scene: Scene, result: SimResult) -> Scene:
    """The tower as it stands (or lies) at the end of the simulation, for pictures."""
    return scene.moved_to(result.final_positions, result.final_orientations)
