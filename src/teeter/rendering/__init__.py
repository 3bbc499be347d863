"""Pictures of towers: the headless renderer (:mod:`~teeter.rendering.renderer`: ``render(scene)``,
the block masks and ``fall_mask``) and the one preprocessing every picture gets before a model sees it
(:mod:`~teeter.rendering.pictures`).

The names here are :mod:`~teeter.rendering.renderer`'s (as ``teeter.rendering`` has always offered).
"""

from teeter.base.exports import lazy_exports

__getattr__, __dir__, __all__ = lazy_exports(
    __name__,
    {
        "RenderError": "renderer",
        "Rendering": "renderer",
        "fall_mask": "renderer",
        "to_png": "renderer",
        "scene_record": "renderer",
        "wood_texture": "renderer",
        "paint_texture": "renderer",
        "cloth_backdrop": "renderer",
        "render": "renderer",
        "DEFAULT_SIZE": "renderer",
        "LIGHT_DIRECTION": "renderer",
        "DEPTH_FADE": "renderer",
        "MAX_FADE": "renderer",
        "SHADOW": "renderer",
        "GROUND_RGBA": "renderer",
        "BACKGROUND_RGBA": "renderer",
        "CLOTH_WALL": "renderer",
        "CLOTH_FLOOR": "renderer",
        "CLOTH_HORIZON": "renderer",
        "CLOTH_SHADOW": "renderer",
        "RESET_EVERY": "renderer",
        "prepare": "pictures",
    },
)
