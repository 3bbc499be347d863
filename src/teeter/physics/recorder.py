"""Each block's pose over a simulation, read by an observer of the stepping loop itself.

A :class:`Recorder` watches the labelling run (:func:`teeter.physics.simulation.simulate`'s
``observer``), so a trajectory comes from the very simulation that gave the label: same seed, same
steps, same bytes. Poses are read at the protocol's checks (every
:data:`~teeter.physics.protocol.CHECK_EVERY` steps), so a rate is at most the check rate
(:func:`check_rate`). The table a dataset keeps of them is :mod:`teeter.data.trajectories`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from teeter.base.errors import TeeterError
from teeter.physics.protocol import CHECK_EVERY, PhysicsParams

if TYPE_CHECKING:
    from teeter.physics.protocol import World
    from teeter.physics.simulation import SimResult
    from teeter.scene.tower import Scene

DEFAULT_RATE = 30.0
"""Samples per second of a trajectory (a video's frame rate, shown in real time)."""


class TrajectoryError(TeeterError, ValueError):
    """A trajectory that cannot be made or read as asked (a rate out of range, no table)."""


@dataclass(frozen=True)
class Trajectory:
    """One scene's poses: ``poses[k, b]`` is block ``b``'s ``[x, y, z, qx, qy, qz, qw]`` at ``times[k]``."""

    times: np.ndarray
    poses: np.ndarray
    rate: float

    def scene_at(self, scene: Scene, k: int) -> Scene:
        """``scene`` with its blocks at the poses of sample ``k``."""
        return scene.moved_to(self.poses[k, :, :3].tolist(), self.poses[k, :, 3:].tolist())

    def __len__(self) -> int:
        return len(self.times)


def check_rate(rate: Any, params: PhysicsParams = PhysicsParams()) -> None:
    """TrajectoryError unless ``rate`` is a number above 0 and at most the check rate of ``params``
    (``hz / CHECK_EVERY``: poses are read at the protocol's checks, and the physics rate is above it)."""
    most = params.hz / CHECK_EVERY
    ok = isinstance(rate, (int, float)) and not isinstance(rate, bool) and math.isfinite(rate)
    if not (ok and 0 < rate <= most):
        raise TrajectoryError(
            f"the trajectory rate must be above 0 and at most {most:g} Hz, the rate the simulation's "
            f"state is checked at ({params.hz} Hz physics, every {CHECK_EVERY} steps) (got {rate!r})"
        )


def sample_checks(params: PhysicsParams, rate: float) -> list[int]:
    """The check numbers sampled at ``rate`` (0 is t = 0): the check nearest ``k / rate`` s for
    each whole ``k`` with ``k / rate`` within the duration."""
    n_checks = int(round(params.duration * params.hz / CHECK_EVERY))
    n = int(math.floor(params.duration * rate + 1e-9)) + 1
    per_check = CHECK_EVERY / params.hz
    return [min(n_checks, int(math.floor(k / rate / per_check + 0.5))) for k in range(n)]


class Recorder:
    """An observer (:data:`teeter.physics.simulation.Observer`) that keeps the poses of ``scene``'s blocks at
    the checks :func:`sample_checks` names; sample 0 is the scene's own poses."""

    def __init__(self, scene: Scene, params: PhysicsParams, rate: float) -> None:
        check_rate(rate, params)
        checks = sample_checks(params, rate)
        self.rate = float(rate)
        self.times = np.array([round(c * CHECK_EVERY / params.hz, 6) for c in checks])
        self.at = {c: k for k, c in enumerate(checks)}
        self.poses = np.full((len(checks), len(scene.blocks), 7), np.nan)
        self.poses[0] = [(*b.position, *b.orientation) for b in scene.blocks]
        self.filled = 1

    def __call__(self, check: int, world: World) -> None:
        k = self.at.get(check)
        if k is not None and k > 0:
            self.poses[k, :, :3] = world.positions()
            self.poses[k, :, 3:] = world.orientations()
            self.filled += 1

    def trajectory(self) -> Trajectory:
        if self.filled != len(self.times) or not np.isfinite(self.poses).all():
            raise TrajectoryError(
                "the simulation's poses went non-finite or were not all seen; no trajectory"
            )
        return Trajectory(self.times, self.poses, self.rate)


def record(
    scene: Scene,
    params: PhysicsParams = PhysicsParams(),
    rate: float = DEFAULT_RATE,
    **how: Any,
) -> tuple[SimResult, Trajectory]:
    """Simulate ``scene`` (:func:`teeter.physics.simulation.simulate`, ``how`` its keywords: ``engine``,
    ``early_exit``, ``label_only``) and return its record with its trajectory at ``rate``."""
    from teeter.physics.simulation import simulate

    recorder = Recorder(scene, params, rate)
    sim = simulate(scene, params, observer=recorder, **how)
    return sim, recorder.trajectory()
