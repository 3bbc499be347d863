"""Towers as data: the scene record and its file (:mod:`~teeter.scene.tower`), the samplers that
build towers (:mod:`~teeter.scene.samplers`), their looks (:mod:`~teeter.scene.randomize`) and the
camera (:mod:`~teeter.scene.camera`). No physics, no pictures."""

from teeter.base.exports import lazy_exports

__getattr__, __dir__, __all__ = lazy_exports(
    __name__,
    {
        "Block": "tower",
        "Scene": "tower",
        "Group": "tower",
        "GROUP_NAMES": "tower",
        "load_scene": "tower",
        "parse_group": "tower",
        "SAMPLERS": "samplers",
        "Randomize": "randomize",
        "Camera": "camera",
    },
)
