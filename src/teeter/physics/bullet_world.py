"""The Bullet engine (pybullet, the paper's): one scene in a fresh DIRECT client, built and
stepped by the same command sequence every time. pybullet is imported without the build-time
banner it prints at import (noise on every command's output, and errors must be one line).
Its functions are those every engine module provides (:class:`teeter.physics.engines.EngineModule`)."""

from __future__ import annotations

import os
import sys
from importlib.metadata import version as dist_version
from typing import TYPE_CHECKING, Any

import numpy as np

from teeter.physics.protocol import CHECK_EVERY, GRAVITY, row_norms

try:
    sys.stdout.flush()
    sys.stderr.flush()
    saved = [os.dup(1), os.dup(2)]
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, 1)
    os.dup2(devnull, 2)
    try:
        import pybullet as pb
    finally:
        os.dup2(saved[0], 1)
        os.dup2(saved[1], 2)
        for fd in (*saved, devnull):
            os.close(fd)
except OSError:
    import pybullet as pb

if TYPE_CHECKING:
    from teeter.physics.protocol import PhysicsParams
    from teeter.scene.tower import Scene

__all__ = ["BulletWorld", "load", "open_world", "pb", "version"]


def load() -> Any:
    """The ``pybullet`` module (a dependency of teeter, so always there)."""
    return pb


def version() -> str | None:
    """pybullet's installed version, read from its package metadata."""
    return dist_version("pybullet")


def open_world(scene: Scene, params: PhysicsParams) -> BulletWorld:
    """``scene`` in a fresh Bullet client, at rest at t = 0, stepped CHECK_EVERY steps at a time."""
    return BulletWorld(scene, params, CHECK_EVERY, GRAVITY)


def _token_visual(cid: int) -> int:
    return pb.createVisualShape(pb.GEOM_BOX, halfExtents=[1e-3] * 3, physicsClientId=cid)


class BulletWorld:
    """``scene`` in its own Bullet client: rigid boxes (``useMaximalCoordinates=True``) on a
    static plane, Bullet's default solver, stepped ``chunk`` steps of 1/hz at a time."""

    def __init__(self, scene: Scene, params: PhysicsParams, chunk: int, gravity: float) -> None:
        self.cid = cid = pb.connect(pb.DIRECT)
        dt = 1.0 / params.hz
        engine: dict[str, object] = {"fixedTimeStep": dt * chunk, "numSubSteps": chunk}
        if params.solver_iterations is not None:
            engine["numSolverIterations"] = params.solver_iterations
        pb.setPhysicsEngineParameter(physicsClientId=cid, **engine)
        pb.setGravity(0, 0, -gravity, physicsClientId=cid)
        ground = pb.createMultiBody(
            0,
            pb.createCollisionShape(pb.GEOM_PLANE, physicsClientId=cid),
            # a token visual, so the in-process TinyRenderer does not build its textured plane
            # mesh (~5-10 ms per client); visuals play no part in the dynamics
            # (benchmarks/bench_engine.py checks the final state bit for bit against a plain ground)
            _token_visual(cid),
            useMaximalCoordinates=True,
            physicsClientId=cid,
        )
        pb.changeDynamics(
            ground, -1, lateralFriction=params.friction, restitution=params.restitution, physicsClientId=cid
        )
        self.ids = []
        for b in scene.blocks:
            shape = pb.createCollisionShape(
                pb.GEOM_BOX, halfExtents=[s / 2 for s in b.size], physicsClientId=cid
            )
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
            self.ids.append(body)
        self.radius = np.array([np.linalg.norm(b.size) / 2 for b in scene.blocks])
        self._states: list = []

    def advance(self) -> None:
        pb.stepSimulation(physicsClientId=self.cid)
        self._states = [pb.getBasePositionAndOrientation(i, physicsClientId=self.cid) for i in self.ids]

    def positions(self) -> np.ndarray:
        return np.array([s[0] for s in self._states])

    def orientations(self) -> np.ndarray:
        """Unit quaternions [qx, qy, qz, qw], one row per block."""
        return np.array([s[1] for s in self._states])

    def speeds(self) -> np.ndarray:
        """Per block, |v| + |omega| r (r: half its diagonal): a bound on the speed of any of its points."""
        vel = np.array([pb.getBaseVelocity(i, physicsClientId=self.cid) for i in self.ids])
        return row_norms(vel[:, 0]) + row_norms(vel[:, 1]) * self.radius

    def close(self) -> None:
        pb.disconnect(self.cid)
