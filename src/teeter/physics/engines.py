"""The physics engines by name: what teeter knows of each without loading it (:data:`ENGINES`).

Every engine module (:mod:`~teeter.physics.bullet_world`, :mod:`~teeter.physics.mujoco_world`) provides the
same three functions (:class:`EngineModule`) and depends on :mod:`teeter.physics.protocol` alone; an
:class:`Engine` record says the rest: its validated stable window, what a dataset card records of its set-up,
which protocol settings it honours and which engine labels the towers it leaves to another. A
module is imported only when its world is opened or its installation checked, so reading the table
(``--help``, a dataset card's check) loads no engine.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import asdict, dataclass
from typing import TYPE_CHECKING, Any, Protocol

from teeter.physics.protocol import CHECK_EVERY, MUJOCO, STABLE_WINDOW

if TYPE_CHECKING:
    from teeter.physics.protocol import PhysicsParams, World
    from teeter.scene.tower import Scene


class EngineModule(Protocol):
    """What an engine module provides."""

    def open_world(self, scene: Scene, params: PhysicsParams) -> World:
        """``scene`` in a fresh world of the engine, at rest at t = 0."""
        ...

    def version(self) -> str | None:
        """The installed engine's version (None: not installed)."""
        ...

    def load(self) -> Any:
        """The engine's library, or a one-line error saying how to install it."""
        ...


@dataclass(frozen=True)
class Engine:
    """One engine as the labels depend on it (:data:`ENGINES` holds them)."""

    name: str
    module: Callable[[], EngineModule]
    """The engine's module, imported on the first call."""
    stable_window: float
    """The early exit's validated window (s), from :data:`teeter.physics.protocol.STABLE_WINDOW`."""
    settings: Mapping[str, Any]
    """What a dataset card records of the engine's set-up."""
    settings_decide_labels: bool
    """Whether ``settings`` go beyond the protocol, so a resumed dataset must share them."""
    distributions: tuple[str, ...]
    """The packages whose versions a dataset it labels records."""
    optional: bool = False
    """An optional extra: checking the engine loads it, to say how to install it when missing."""
    solver_iterations: bool = False
    """Whether it honours :attr:`teeter.physics.protocol.PhysicsParams.solver_iterations`."""
    bounces: bool = False
    """Whether it honours a restitution other than 0."""
    referee: str | None = None
    """The engine that labels the towers this one leaves to it
    (:func:`~teeter.physics.simulation.refereed`)."""


def _bullet() -> EngineModule:
    from teeter.physics import bullet_world as module

    return module


def _mujoco() -> EngineModule:
    from teeter.physics import mujoco_world as module

    return module


ENGINES: dict[str, Engine] = {
    "bullet": Engine(
        "bullet",
        _bullet,
        STABLE_WINDOW["bullet"],
        {"bodies": "useMaximalCoordinates=True", "solver": "pybullet defaults", "substeps": CHECK_EVERY},
        settings_decide_labels=False,
        distributions=("pybullet",),
        solver_iterations=True,
        bounces=True,
    ),
    "mujoco": Engine(
        "mujoco",
        _mujoco,
        STABLE_WINDOW["mujoco"],
        asdict(MUJOCO),
        settings_decide_labels=True,
        distributions=("pybullet", "mujoco"),
        optional=True,
        referee="bullet",
    ),
}
DEFAULT_ENGINE = "bullet"
