"""The MuJoCo engine: the scene Bullet sees, in MuJoCo (an optional extra, see :data:`INSTALL`).

One free body per block with a box geom of the block's size and mass, a ground plane, the same
gravity and time step, and the Coulomb coefficient pybullet really applies (it multiplies the two
bodies' friction values, so the per-body value 0.5 is 0.25 between any two surfaces; MuJoCo
takes the larger of the two geoms' values, so every geom gets 0.25). The contact settings
(:class:`teeter.physics.protocol.MujocoSettings`) were chosen by measured agreement with Bullet's labels
(docs/physics.md#the-mujoco-engine). Its functions are those every engine module provides
(:class:`teeter.physics.engines.EngineModule`).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from teeter.base.errors import TeeterError
from teeter.physics.protocol import CHECK_EVERY, GRAVITY, MUJOCO, row_norms

if TYPE_CHECKING:
    from teeter.physics.protocol import MujocoSettings, PhysicsParams
    from teeter.scene.tower import Block, Scene

INSTALL = "python3 -m pip install 'mujoco>=3.1' (or teeter's extra: python3 -m pip install -e '.[mujoco]')"


class EngineMissing(TeeterError, RuntimeError):
    """The MuJoCo engine was asked for but MuJoCo is not installed."""


def load() -> Any:
    """The ``mujoco`` module, or EngineMissing naming the command that installs it."""
    try:
        import mujoco
    except ImportError:
        raise EngineMissing(f"the mujoco engine needs MuJoCo, which is not installed: {INSTALL}") from None
    return mujoco


def version() -> str | None:
    try:
        return load().__version__
    except EngineMissing:
        return None


def _f(x: float) -> str:
    return repr(float(x))


def _box(block: Block, density: float, inset: float) -> str:
    """The block's geom; with ``inset`` > 0 its two horizontal half-extents are ``inset`` smaller
    (every support edge moves inward by ``inset``) while the mass and inertia stay those of the
    full block (an explicit inertial)."""
    if not inset:
        return f'<geom type="box" size="{" ".join(_f(s / 2) for s in block.size)}"/>'
    up = int(np.argmax(np.abs(block.rotation()[2])))
    half = [s / 2 if k == up else s / 2 - inset for k, s in enumerate(block.size)]
    mass = density * block.volume
    sq = [s * s for s in block.size]
    inertia = [mass * (sq[(k + 1) % 3] + sq[(k + 2) % 3]) / 12 for k in range(3)]
    return (
        f'<inertial pos="0 0 0" mass="{_f(mass)}" diaginertia="{" ".join(_f(v) for v in inertia)}"/>'
        f'<geom type="box" size="{" ".join(_f(v) for v in half)}"/>'
    )


def mjcf(scene: Scene, params: PhysicsParams, settings: MujocoSettings, gravity: float) -> str:
    """The MJCF model of ``scene``: what MuJoCo is given (exact decimal reprs of every number)."""
    mu = params.friction**2
    geom = (
        f'<geom friction="{_f(mu)} 0 0" condim="3" solref="{_f(settings.timeconst)} '
        f'{_f(settings.dampratio)}" solimp="{" ".join(_f(v) for v in settings.solimp)}" '
        f'density="{_f(params.density)}"/>'
    )
    option = (
        f'<option timestep="{_f(1.0 / params.hz)}" gravity="0 0 {_f(-gravity)}" cone="{settings.cone}" '
        f'solver="{settings.solver}" iterations="{settings.iterations}" '
        f'integrator="{settings.integrator}" impratio="{_f(settings.impratio)}" '
        f'noslip_iterations="{settings.noslip_iterations}"/>'
    )
    bodies = []
    for b in scene.blocks:
        qx, qy, qz, qw = b.orientation
        bodies.append(
            f'<body pos="{" ".join(_f(v) for v in b.position)}" quat="{_f(qw)} {_f(qx)} {_f(qy)} {_f(qz)}">'
            f"<freejoint/>{_box(b, params.density, settings.edge_inset)}</body>"
        )
    return (
        f'<mujoco><compiler angle="radian"/>{option}<default>{geom}</default><worldbody>'
        f'<geom type="plane" size="0 0 1"/>{"".join(bodies)}</worldbody></mujoco>'
    )


class MujocoWorld:
    """``scene`` in MuJoCo, stepped ``chunk`` steps of 1/hz at a time (see :func:`mjcf`)."""

    def __init__(
        self, scene: Scene, params: PhysicsParams, chunk: int, gravity: float, settings: MujocoSettings
    ) -> None:
        mj = self.mj = load()
        self.model = mj.MjModel.from_xml_string(mjcf(scene, params, settings, gravity))
        self.data = mj.MjData(self.model)
        self.chunk, self.n = chunk, len(scene.blocks)
        self.radius = np.array([np.linalg.norm(b.size) / 2 for b in scene.blocks])

    def advance(self) -> None:
        self.mj.mj_step(self.model, self.data, nstep=self.chunk)

    def positions(self) -> np.ndarray:
        return self.data.qpos.reshape(self.n, 7)[:, :3].copy()

    def orientations(self) -> np.ndarray:
        """Unit quaternions [qx, qy, qz, qw] (MuJoCo keeps w first), one row per block."""
        return self.data.qpos.reshape(self.n, 7)[:, [4, 5, 6, 3]].copy()

    def speeds(self) -> np.ndarray:
        """Per block, |v| + |omega| r (r: half its diagonal): a bound on the speed of any of its points."""
        vel = self.data.qvel.reshape(self.n, 6)
        return row_norms(vel[:, :3]) + row_norms(vel[:, 3:]) * self.radius

    def close(self) -> None:
        pass


def open_world(scene: Scene, params: PhysicsParams) -> MujocoWorld:
    """``scene`` in MuJoCo at teeter's settings (:data:`teeter.physics.protocol.MUJOCO`), at rest at t = 0."""
    return MujocoWorld(scene, params, CHECK_EVERY, GRAVITY, MUJOCO)
