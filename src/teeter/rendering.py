"""Headless pictures of towers with pybullet's CPU TinyRenderer: no display, no GPU.

As in the paper: every block wears the same neutral wood texture (no coloured bricks), the
lighting is fixed, the ground and background are plain, and the tower is centred and whole in
the picture (:mod:`teeter.camera` says how it is framed). So that the picture carries shape,
a key light from the side shades faces by their orientation, faces further from the camera are
drawn a little darker (a fixed fade per metre of depth), and each block casts a shadow on the
ground, drawn from its geometry (TinyRenderer's own shadow map gives moire stripes).
"""

from __future__ import annotations

import hashlib
import io
import math
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np
from PIL import Image

from ._bullet import pb
from .camera import FAR, NEAR, Camera, matrices, to_pixels
from .errors import TeeterError
from .files import atomic_write
from .scenes import Scene

DEFAULT_SIZE = 128
LIGHT_DIRECTION = (-1.0, -0.55, 1.1)
"""Towards the key light: from the left, in front and above, so left, front and top faces differ."""
AMBIENT, DIFFUSE, SPECULAR = 0.45, 0.6, 0.05
DEPTH_FADE = 0.25
"""Brightness lost per metre of depth behind the tower's nearest corner (at most MAX_FADE)."""
MAX_FADE = 0.35
SHADOW = 0.62
"""Brightness of ground in a block's cast shadow, relative to lit ground."""
GROUND_RGBA = (0.78, 0.78, 0.76, 1.0)
BACKGROUND_RGBA = (0.88, 0.9, 0.93, 1.0)


class RenderError(TeeterError, ValueError):
    """A picture that cannot be made as asked (a size out of range)."""


@dataclass
class Rendering:
    rgb: np.ndarray
    """H x W x 3 uint8."""
    mask: np.ndarray
    """H x W int16: the block index seen at each pixel, -1 for ground and background."""

    def png(self) -> bytes:
        return to_png(self.rgb)

    def mask_png(self) -> bytes:
        """The mask as an 8-bit PNG: 0 where no block is seen, block index + 1 elsewhere."""
        return to_png((self.mask + 1).astype(np.uint8))

    def fall_mask_png(self, moved: Sequence[int]) -> bytes:
        """The fall mask (:func:`fall_mask`) of this picture's blocks as an 8-bit PNG."""
        return to_png(fall_mask(self.mask + 1, moved))


def fall_mask(block_mask: np.ndarray, moved: Sequence[int]) -> np.ndarray:
    """The pixels of the blocks that move: 255 where ``block_mask`` (the stored 8-bit block-id
    mask: 0 no block, k + 1 block k) shows a block listed in ``moved``, 0 elsewhere (uint8).

    Derived from the block mask alone, so a dataset's stored masks and ``moved`` lists give the
    same bytes as a fresh render."""
    ids = np.asarray([k + 1 for k in moved], dtype=np.int64)
    return np.where(np.isin(block_mask, ids), 255, 0).astype(np.uint8)


def to_png(array: np.ndarray) -> bytes:
    """PNG bytes that depend only on the pixels (no timestamps), so same scene, same bytes."""
    buf = io.BytesIO()
    Image.fromarray(array).save(buf, format="PNG", optimize=False, compress_level=6)
    return buf.getvalue()


def wood_texture(size: int = 256) -> np.ndarray:
    """A procedural light wood grain with darker margins that hint at block edges."""
    rng = np.random.default_rng(7)
    v, u = np.mgrid[0:size, 0:size] / size
    warp = 0.04 * np.sin(2 * math.pi * (3 * v + rng.random())) + 0.02 * np.sin(2 * math.pi * 7 * v)
    rings = 0.5 + 0.5 * np.sin(2 * math.pi * (11 * (u + warp)) + 2.0 * np.sin(2 * math.pi * v))
    noise = rng.normal(0, 1, (size, size))
    noise = (noise + np.roll(noise, 1, 0) + np.roll(noise, 1, 1)) / 3
    shade = 0.82 + 0.1 * rings + 0.03 * noise
    edge = np.minimum.reduce([u, 1 - u, v, 1 - v])
    shade *= 0.78 + 0.22 * np.clip(edge / 0.04, 0, 1)
    base = np.array([222, 184, 135], dtype=float)
    return np.clip(shade[..., None] * base, 0, 255).astype(np.uint8)


@lru_cache(maxsize=1)
def _texture_path() -> str:
    png = to_png(wood_texture())
    path = Path(tempfile.gettempdir()) / f"teeter-wood-{hashlib.sha256(png).hexdigest()[:12]}.png"
    if not path.exists():
        atomic_write(path, png)
    return str(path)


def render(
    scene: Scene, size: int = DEFAULT_SIZE, *, frame: Scene | None = None, camera: Camera = Camera()
) -> Rendering:
    """Render ``scene`` at ``size`` x ``size`` pixels through ``camera``; the same call makes
    dataset images.

    ``frame`` places the camera for another scene instead (the tower at t = 0, say, when
    showing where its blocks ended up), so that two pictures share one viewpoint.
    """
    if size < 16 or size > 2048:
        raise RenderError(f"image `size` {size} px is out of range; use 16 to 2048")
    cid = pb.connect(pb.DIRECT)
    try:
        tex = pb.loadTexture(_texture_path(), physicsClientId=cid)
        lo, hi = (frame or scene).bounds()
        span = float(max(hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2])) * 4 + 4 + camera.span
        ground_shape = pb.createVisualShape(
            pb.GEOM_BOX, halfExtents=[span, span, 0.005], rgbaColor=GROUND_RGBA, physicsClientId=cid
        )
        ground = pb.createMultiBody(
            0,
            -1,
            ground_shape,
            basePosition=[(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, -0.005],
            physicsClientId=cid,
        )
        bodies = {}
        for k, b in enumerate(scene.blocks):
            vis = pb.createVisualShape(pb.GEOM_BOX, halfExtents=[s / 2 for s in b.size], physicsClientId=cid)
            body = pb.createMultiBody(
                0, -1, vis, basePosition=b.position, baseOrientation=b.orientation, physicsClientId=cid
            )
            pb.changeVisualShape(body, -1, textureUniqueId=tex, rgbaColor=[1, 1, 1, 1], physicsClientId=cid)
            bodies[body] = k
        view, proj = matrices(frame or scene, camera)
        _, _, rgba, depth, seg = pb.getCameraImage(
            size,
            size,
            viewMatrix=view,
            projectionMatrix=proj,
            renderer=pb.ER_TINY_RENDERER,
            shadow=0,
            lightDirection=LIGHT_DIRECTION,
            lightAmbientCoeff=AMBIENT,
            lightDiffuseCoeff=DIFFUSE,
            lightSpecularCoeff=SPECULAR,
            physicsClientId=cid,
        )
    finally:
        pb.disconnect(cid)
    rgba = np.asarray(rgba, dtype=np.uint8).reshape(size, size, 4)
    seg = np.asarray(seg, dtype=np.int64).reshape(size, size)
    mask = np.full(seg.shape, -1, dtype=np.int16)
    for body, k in bodies.items():
        mask[seg == body] = k
    rgb = rgba[..., :3].astype(np.float64)
    on_block = mask >= 0
    distance = _eye_distance(np.asarray(depth, dtype=np.float64).reshape(size, size))
    near = _nearest(frame or scene, view)
    fade = np.clip(DEPTH_FADE * (distance - near), 0.0, MAX_FADE)
    rgb[on_block] *= (1.0 - fade[on_block])[:, None]
    shadow = _shadow_mask(scene, size, view, proj) & (seg == ground)
    rgb[shadow] *= SHADOW
    out = np.clip(np.rint(rgb), 0, 255).astype(np.uint8)
    out[seg < 0] = (np.array(BACKGROUND_RGBA[:3]) * 255).astype(np.uint8)
    return Rendering(out, mask)


def _eye_distance(depth: np.ndarray) -> np.ndarray:
    """Distance from the eye along the view axis (m) of each pixel, from the depth buffer."""
    return FAR * NEAR / (FAR - (FAR - NEAR) * depth)


def _nearest(scene: Scene, view: list[float]) -> float:
    """View-axis distance of the scene's nearest bounding-box corner (m)."""
    m = np.array(view).reshape(4, 4).T
    lo, hi = scene.bounds()
    pts = np.array([[x, y, z, 1.0] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    return float((-(pts @ m.T)[:, 2]).min())


def _shadow_mask(scene: Scene, size: int, view: list[float], proj: list[float]) -> np.ndarray:
    """Pixels where the ground lies in some block's shadow: each box's corners projected along
    the key light onto z = 0, their convex hull drawn into the picture (True inside)."""
    from PIL import ImageDraw
    from scipy.spatial import ConvexHull, QhullError

    light = np.asarray(LIGHT_DIRECTION, dtype=float)
    canvas = Image.new("L", (size, size), 0)
    draw = ImageDraw.Draw(canvas)
    for b in scene.blocks:
        c = b.corners()
        ground = c - (c[:, 2:3] / light[2]) * light
        try:
            ring = ground[ConvexHull(ground[:, :2]).vertices]
        except QhullError:
            continue
        ring[:, 2] = 0.0
        px = to_pixels(ring, size, view, proj)
        draw.polygon([(float(u), float(v)) for u, v in px], fill=255)
    return np.asarray(canvas) > 0
