"""Stability labels from physics: the protocol every engine follows (:mod:`~teeter.physics.protocol`),
the engines by name (:mod:`~teeter.physics.engines`: Bullet in :mod:`~teeter.physics.bullet_world`,
MuJoCo in :mod:`~teeter.physics.mujoco_world`), the stepping loop and its record
(:mod:`~teeter.physics.simulation`: ``simulate(scene)`` -> :class:`SimResult`) and the analytic
statics judge from geometry alone (:mod:`~teeter.physics.statics`).

The names here are :mod:`~teeter.physics.simulation`'s (as ``teeter.physics`` has always offered).
"""

from teeter.base.exports import lazy_exports

__getattr__, __dir__, __all__ = lazy_exports(
    __name__,
    {
        "DEFAULT_ENGINE": "simulation",
        "ENGINES": "simulation",
        "Engine": "simulation",
        "CHECK_EVERY": "simulation",
        "DENSITY": "simulation",
        "DURATION": "simulation",
        "FRICTION": "simulation",
        "GRAVITY": "simulation",
        "HZ": "simulation",
        "LABEL_RULE": "simulation",
        "MUJOCO": "simulation",
        "RESTITUTION": "simulation",
        "STABLE_WINDOW": "simulation",
        "TAU": "simulation",
        "MujocoSettings": "simulation",
        "PhysicsParams": "simulation",
        "World": "simulation",
        "row_norms": "simulation",
        "SimulationError": "simulation",
        "EngineError": "simulation",
        "SimResult": "simulation",
        "first_moved": "simulation",
        "check_engine": "simulation",
        "engine_settings": "simulation",
        "engine_record": "simulation",
        "open_world": "simulation",
        "simulate": "simulation",
        "refereed": "simulation",
        "stable_window": "simulation",
        "run_world": "simulation",
        "nudged": "simulation",
        "is_fragile": "simulation",
        "final_scene": "simulation",
        "analytic_judge": "statics",
    },
)
