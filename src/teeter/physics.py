"""Stability labels from Bullet: every scene in a fresh DIRECT client, the same command sequence.

The protocol (docs/physics.md): 2.0 s at 1000 Hz, gravity -9.81 m/s^2, blocks as rigid bodies
of wood (600 kg/m^3) on a static ground plane, Bullet's default solver settings, friction 0.5
on every surface (pybullet multiplies the two bodies' values: a Coulomb coefficient of 0.25) and
restitution 0. A tower is unstable when any block's centre moved more than
``tau`` between t = 0 and t = T.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field, replace
from typing import Any

import numpy as np

from ._bullet import pb
from .errors import TeeterError
from .scenes import Scene, boxes_overlap

GRAVITY = 9.81
DENSITY = 600.0
"""kg/m^3, a typical pine or beech block."""
FRICTION = 0.5
RESTITUTION = 0.0
HZ = 1000
DURATION = 2.0
TAU = 0.01
"""Displacement threshold in metres; settling jitter of stable towers stays below ~1 mm
(docs/physics.md has the measurement)."""
CHECK_EVERY = 10
"""Steps between displacement checks (10 ms): Bullet is stepped in chunks of this many."""


class SimulationError(TeeterError, ValueError):
    """A simulation whose state went non-finite (a scene Bullet cannot integrate)."""


@dataclass(frozen=True)
class PhysicsParams:
    duration: float = DURATION
    hz: int = HZ
    tau: float = TAU
    friction: float = FRICTION
    restitution: float = RESTITUTION
    density: float = DENSITY
    solver_iterations: int | None = None
    """None keeps Bullet's default (50)."""


@dataclass
class SimResult:
    """What one simulation found. Per-block lists are in the scene's block order."""

    stable: bool
    max_displacement: float
    moved: list[int]
    displacement: list[float]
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
        d = asdict(self)
        d["n_moved"] = self.n_moved
        return d


def first_moved(first_exceeded: Sequence[float | None]) -> list[int]:
    """The blocks whose displacement exceeded tau first: every block whose ``first_exceeded`` time
    is the earliest (ties are common, blocks of one sub-stack crossing in the same 10 ms), in
    block order; empty when none did. None and NaN (parquet's missing value) mean "never"."""
    times = [(k, t) for k, t in enumerate(first_exceeded) if t is not None and not math.isnan(t)]
    if not times:
        return []
    earliest = min(t for _, t in times)
    return [k for k, t in times if t == earliest]


def _quat_angle(q0: np.ndarray, q1: np.ndarray) -> np.ndarray:
    dots = np.clip(np.abs(np.sum(q0 * q1, axis=1)), 0.0, 1.0)
    return 2 * np.arccos(dots)


def simulate(
    scene: Scene,
    params: PhysicsParams = PhysicsParams(),
    *,
    label_only: bool = False,
) -> SimResult:
    """Simulate ``scene`` in its own Bullet client and return its stability record.

    ``label_only`` stops as soon as a block has moved beyond tau, which settles the label
    (a block that far out does not return); the full run is the reference for the record.
    """
    cid = pb.connect(pb.DIRECT)
    try:
        return _run(cid, scene, params, label_only)
    finally:
        pb.disconnect(cid)


def _token_visual(cid: int) -> int:
    return pb.createVisualShape(pb.GEOM_BOX, halfExtents=[1e-3] * 3, physicsClientId=cid)


def _run(cid: int, scene: Scene, params: PhysicsParams, label_only: bool) -> SimResult:
    dt = 1.0 / params.hz
    engine: dict[str, Any] = {"fixedTimeStep": dt * CHECK_EVERY, "numSubSteps": CHECK_EVERY}
    if params.solver_iterations is not None:
        engine["numSolverIterations"] = params.solver_iterations
    pb.setPhysicsEngineParameter(physicsClientId=cid, **engine)
    pb.setGravity(0, 0, -GRAVITY, physicsClientId=cid)
    ground = pb.createMultiBody(
        0,
        pb.createCollisionShape(pb.GEOM_PLANE, physicsClientId=cid),
        # a token visual, so the in-process TinyRenderer does not build its textured plane mesh
        # (~5-10 ms per client); visuals play no part in the dynamics (benchmarks/bench_engine.py
        # checks the final state bit for bit against a plain ground)
        _token_visual(cid),
        useMaximalCoordinates=True,
        physicsClientId=cid,
    )
    pb.changeDynamics(
        ground, -1, lateralFriction=params.friction, restitution=params.restitution, physicsClientId=cid
    )
    ids = []
    for b in scene.blocks:
        shape = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=[s / 2 for s in b.size], physicsClientId=cid)
        body = pb.createMultiBody(
            params.density * b.volume,
            shape,
            basePosition=b.position,
            baseOrientation=b.orientation,
            useMaximalCoordinates=True,
            physicsClientId=cid,
        )
        pb.changeDynamics(
            body, -1, lateralFriction=params.friction, restitution=params.restitution, physicsClientId=cid
        )
        ids.append(body)

    p0 = np.array([b.position for b in scene.blocks], dtype=float)
    q0 = np.array([b.orientation for b in scene.blocks], dtype=float)
    n_chunks = int(round(params.duration * params.hz / CHECK_EVERY))
    first: list[float | None] = [None] * len(ids)
    pos, orn = p0, q0
    early = False
    chunk = 0
    for chunk in range(1, n_chunks + 1):
        pb.stepSimulation(physicsClientId=cid)
        states = [pb.getBasePositionAndOrientation(i, physicsClientId=cid) for i in ids]
        pos = np.array([s[0] for s in states])
        disp = np.linalg.norm(pos - p0, axis=1)
        t = chunk * CHECK_EVERY * dt
        for k in np.nonzero(disp > params.tau)[0]:
            if first[k] is None:
                first[k] = round(t, 6)
        if label_only and any(f is not None for f in first):
            early = chunk < n_chunks
            break
    orn = np.array([s[1] for s in states])
    if not (np.isfinite(pos).all() and np.isfinite(orn).all()):
        raise SimulationError(
            f"the simulation went non-finite by t = {chunk * CHECK_EVERY * dt:g} s; no label"
        )
    disp = np.linalg.norm(pos - p0, axis=1)
    moved = [int(k) for k in np.nonzero(disp > params.tau)[0]]
    if early:
        moved = [k for k, f in enumerate(first) if f is not None]
    return SimResult(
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
) -> bool:
    """Whether any of ``nudges`` random ~1 mm nudges of every block flips the label."""
    return any(
        simulate(nudged(scene, rng, amount), params, label_only=True).stable != stable for _ in range(nudges)
    )


def final_scene(scene: Scene, result: SimResult) -> Scene:
    """The tower as it stands (or lies) at the end of the simulation, for pictures."""
    return scene.moved_to(result.final_positions, result.final_orientations)
