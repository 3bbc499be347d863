"""The effective Coulomb coefficient of teeter's contacts: a block sliding on the ground.

A Uni block lying on the ground is given a horizontal speed and left to slide under Bullet with
teeter's settings (friction value F on the block and on the ground, 1000 Hz). While it slides its
deceleration is mu * g; pybullet combines the two bodies' friction values by multiplying them, so
mu should read F * F (0.25 for teeter's 0.5), not F.

    python benchmarks/measure_friction.py
"""

from __future__ import annotations

import numpy as np

from teeter.physics.bullet_world import pb
from teeter.physics.simulation import DENSITY, FRICTION, GRAVITY, HZ


def sliding_mu(friction: float = FRICTION, speed: float = 2.0) -> float:
    cid = pb.connect(pb.DIRECT)
    try:
        pb.setGravity(0, 0, -GRAVITY, physicsClientId=cid)
        pb.setPhysicsEngineParameter(fixedTimeStep=1.0 / HZ, physicsClientId=cid)
        ground = pb.createMultiBody(
            0, pb.createCollisionShape(pb.GEOM_PLANE, physicsClientId=cid), physicsClientId=cid
        )
        pb.changeDynamics(ground, -1, lateralFriction=friction, physicsClientId=cid)
        shape = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=[0.3, 0.1, 0.1], physicsClientId=cid)
        body = pb.createMultiBody(
            DENSITY * 0.024, shape, basePosition=[0, 0, 0.1], useMaximalCoordinates=True, physicsClientId=cid
        )
        pb.changeDynamics(body, -1, lateralFriction=friction, physicsClientId=cid)
        for _ in range(50):  # settle
            pb.stepSimulation(physicsClientId=cid)
        pb.resetBaseVelocity(body, [speed, 0, 0], [0, 0, 0], physicsClientId=cid)
        v = []
        for _ in range(200):
            pb.stepSimulation(physicsClientId=cid)
            v.append(pb.getBaseVelocity(body, physicsClientId=cid)[0][0])
    finally:
        pb.disconnect(cid)
    v = np.array(v)
    sliding = v > 0.2 * speed
    t = np.arange(len(v))[sliding] / HZ
    slope = np.polyfit(t, v[sliding], 1)[0]
    return float(-slope / GRAVITY)


if __name__ == "__main__":
    for f in (0.5, 0.8, 1.0):
        print(f"friction {f}: sliding deceleration / g = {sliding_mu(f):.3f} (F * F = {f * f:.3f})")
