"""The simulation protocol as data: what every engine is given and what it must provide.

The constants and :class:`PhysicsParams` are docs/physics.md's protocol; :data:`STABLE_WINDOW` and
:class:`MujocoSettings` are the measured settings of the early exit and of the MuJoCo engine;
:class:`World` is the interface each engine's world offers the stepping loop. The engine modules
(:mod:`~teeter.physics.bullet_world`, :mod:`~teeter.physics.mujoco_world`) build on this module alone, and
:mod:`~teeter.physics.simulation`
(which re-exports all of it) steps them through :data:`teeter.physics.engines.ENGINES`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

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
LABEL_RULE = "some block's centre is more than tau from its start at some check within T"
"""The one definition of "falls" (docs/physics.md#the-label). The paper's words ("unstable if any
block in the scene moved in simulation") fit it, and unlike "beyond tau at T" it is settled the
moment a block crosses tau, so a run that stops there gives the full run's label exactly."""
CHECK_EVERY = 10
"""Steps between displacement checks (10 ms): the engine is stepped in chunks of this many."""


@dataclass(frozen=True)
class PhysicsParams:
    duration: float = DURATION
    hz: int = HZ
    tau: float = TAU
    friction: float = FRICTION
    restitution: float = RESTITUTION
    density: float = DENSITY
    solver_iterations: int | None = None
    """None keeps Bullet's default (50); Bullet only."""
    stable_window: float | None = None
    """The early exit's stable rule (docs/physics.md#the-early-exit): a run stops as stable once
    every block has stayed within ``stable_bound`` (m) of its start and slower than
    ``stable_speed`` (m/s, any point of the block) for ``stable_window`` seconds in a row; None
    takes the engine's validated window (:data:`STABLE_WINDOW`)."""
    stable_bound: float = 0.005
    stable_speed: float = 0.002


STABLE_WINDOW = {"bullet": 1.0, "mujoco": 0.5}
"""Seconds each engine's towers must stay still before the early exit calls them stable: no
falling tower stayed still for longer than 0.63 s (Bullet, its sweep) before it fell, nor for
longer than 0.06 s among the paper-size dataset's towers that MuJoCo labels (farther than
:attr:`MujocoSettings.referee` from the edge; within 0.5 mm of it one stood still 0.77 s, and
those towers are Bullet's: docs/physics.md#the-early-exit)."""


@dataclass(frozen=True)
class MujocoSettings:
    """MuJoCo's contact and solver settings for teeter's towers (docs/physics.md#the-mujoco-engine)."""

    timeconst: float = 0.0075
    """solref time constant (s): stiffer than MuJoCo's 0.02, whose soft contacts let the upper
    blocks of tall towers creep off (docs/physics.md#the-second-sweep-damping-and-the-edge)."""
    dampratio: float = 1.5
    """solref damping ratio: overdamped contacts keep their contact points from flickering, the
    ratchet behind most of the creep."""
    cone: str = "pyramidal"
    solver: str = "Newton"
    iterations: int = 100
    integrator: str = "Euler"
    impratio: float = 1.0
    noslip_iterations: int = 0
    """MuJoCo's post-solve friction pass (0: off; it doubles the step's cost)."""
    solimp: tuple[float, float, float, float, float] = (0.9, 0.95, 0.001, 0.5, 2.0)
    """Contact impedance (d0, d_width, width, midpoint, power), MuJoCo's default."""
    edge_inset: float = 0.00025
    """How much narrower (m) each block's collision box is than the block on each horizontal
    side, its mass and inertia staying the full block's: every support edge moves 0.25 mm inward,
    like Bullet's, which lets towers fall that stand by a fraction of a millimetre."""
    referee: float = 0.0015
    """Towers whose analytic margin is within this (m) of the edge are labelled by Bullet, the
    reference: there the two engines' contacts part and no MuJoCo setting measured follows
    Bullet's (docs/physics.md#the-bullet-referee-near-the-edge); 0: MuJoCo labels every tower."""


MUJOCO = MujocoSettings()


class World(Protocol):
    """One scene in one engine, stepped CHECK_EVERY steps at a time
    (:func:`~teeter.physics.simulation.open_world`)."""

    def advance(self) -> None: ...
    def positions(self) -> np.ndarray: ...
    def orientations(self) -> np.ndarray: ...
    def speeds(self) -> np.ndarray: ...
    def close(self) -> None: ...


def row_norms(a: np.ndarray) -> np.ndarray:
    """The Euclidean norm of each row of ``a``: bit for bit ``np.linalg.norm(a, axis=1)`` (the
    same sum of squares), without its argument checks, which cost more than the sum for a tower."""
    return np.sqrt(np.add.reduce(a * a, axis=1))
