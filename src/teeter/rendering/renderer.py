"""Headless pictures of towers with pybullet's CPU TinyRenderer: no display, no GPU.

As in the paper: every block wears the same neutral wood texture (no coloured bricks), the
lighting is fixed, the ground and background are plain, and the tower is centred and whole in
the picture (:mod:`teeter.scene.camera` says how it is framed). So that the picture carries shape,
a key light from the side shades faces by their orientation, faces further from the camera are
drawn a little darker (a fixed fade per metre of depth), and each block casts a shadow on the
ground, drawn from its geometry (TinyRenderer's own shadow map gives moire stripes).

A scene that carries a *look* (``meta.look``, written by :func:`teeter.data.dataset.generate` for the
cube family and for randomized datasets; :mod:`teeter.scene.randomize`) is drawn as the look says: its
style (``wood``: as above; ``cloth``: painted blocks before a pale, wrinkled cloth, as in Lerer et
al.'s photographs), its camera and the drawn light, paint, backdrop, camera, blur, noise, JPEG and
crop. A scene without one is drawn exactly as before looks existed.
"""

from __future__ import annotations

import hashlib
import io
import json
import math
import os
import tempfile
import threading
from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np
from PIL import Image

from teeter.base.errors import TeeterError
from teeter.base.files import atomic_write
from teeter.physics.bullet_world import pb
from teeter.rendering.pictures import RECORD_KEY
from teeter.scene.camera import FAR, NEAR, Camera, aim, matrices, to_pixels
from teeter.scene.randomize import NEUTRAL, post
from teeter.scene.tower import Scene, SceneError, parse_group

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
CLOTH_WALL = (0.72, 0.67, 0.63)
CLOTH_FLOOR = (0.84, 0.79, 0.75)
"""The cloth style's backdrop behind the tower and the floor under it (RGB 0..1): a pale, warm
white cloth in soft light, as in the photographs."""
CLOTH_HORIZON = 0.55
"""Where the cloth's floor turns into its wall, as a fraction of the picture height from the top."""
CLOTH_SHADOW = 0.93
CLOTH_AMBIENT, CLOTH_DIFFUSE = 0.6, 0.5


class RenderError(TeeterError, ValueError):
    """A picture that cannot be made as asked (a size out of range)."""


@dataclass
class Rendering:
    rgb: np.ndarray
    """H x W x 3 uint8."""
    mask: np.ndarray
    """H x W int16: the block index seen at each pixel, -1 for ground and background."""
    record: dict[str, Any] = field(default_factory=dict)
    """What the picture shows (:func:`scene_record`), written into its PNG by :meth:`png`."""
    depth: np.ndarray | None = None
    """H x W float64: each pixel's z-depth, the distance (m) from the eye along the optical axis to
    the block or ground seen there; NaN where neither is (the background). :mod:`teeter.data.depthviews`
    stores it."""
    view: tuple[float, ...] = ()
    projection: tuple[float, ...] = ()
    """The view and projection matrices the picture was drawn with (pybullet's column-major 16)."""
    target: tuple[float, ...] = ()
    """The point the camera was aimed at (world, m; :func:`teeter.scene.camera.aim`)."""

    def png(self) -> bytes:
        """The picture as PNG bytes, carrying :attr:`record` as a text chunk (``teeter``) so that
        ``teeter predict`` can tell a tower outside a model's training groups
        (:func:`teeter.rendering.pictures.picture_record` reads it back)."""
        return to_png(self.rgb, self.record)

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


def to_png(array: np.ndarray, record: dict[str, Any] | None = None) -> bytes:
    """PNG bytes that depend only on the pixels and ``record`` (no timestamps), so same scene,
    same bytes; a non-empty ``record`` is stored as JSON in a ``teeter`` text chunk."""
    from PIL.PngImagePlugin import PngInfo

    info = None
    if record:
        info = PngInfo()
        info.add_text(RECORD_KEY, json.dumps(record, sort_keys=True, separators=(",", ":")))
    buf = io.BytesIO()
    Image.fromarray(array).save(buf, format="PNG", optimize=False, compress_level=6, pnginfo=info)
    return buf.getvalue()


def scene_record(scene: Scene) -> dict[str, Any]:
    """What a picture of ``scene`` shows, for a model to compare with the groups it learnt:
    ``blocks`` (how many), ``family`` (the scene's group's family where ``meta.group`` names one,
    else "cubes" for a tower whose every block is painted and "paper" for plain wooden blocks, as
    the paper draws them) and ``group`` where ``meta`` names one."""
    out: dict[str, Any] = {"blocks": len(scene.blocks)}
    try:
        group = parse_group(str(scene.meta["group"]))
    except (KeyError, SceneError):
        painted = bool(scene.blocks) and all(b.color is not None for b in scene.blocks)
        return {**out, "family": "cubes" if painted else "paper"}
    return {**out, "family": group.family, "group": group.name}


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


def paint_texture(size: int = 128) -> np.ndarray:
    """Paint on wood: near white, a faint grain and darker margins (the block's colour multiplies it)."""
    rng = np.random.default_rng(11)
    v, u = np.mgrid[0:size, 0:size] / size
    grain = 0.5 + 0.5 * np.sin(2 * math.pi * (9 * (u + 0.03 * np.sin(2 * math.pi * 2 * v))))
    noise = rng.normal(0, 1, (size, size))
    shade = 0.93 + 0.04 * grain + 0.015 * noise
    edge = np.minimum.reduce([u, 1 - u, v, 1 - v])
    shade *= 0.84 + 0.16 * np.clip(edge / 0.05, 0, 1)
    return np.clip(np.repeat(shade[..., None], 3, axis=2) * 255, 0, 255).astype(np.uint8)


def cloth_backdrop(size: int, look: dict) -> np.ndarray:
    """The cloth style's background, H x W x 3 float in 0..1: a floor that turns into a wall at the
    look's horizon, with soft folds (their pattern from ``backdrop_seed``, their depth from
    ``backdrop_wrinkle``), tinted and brightened by the look."""
    rng = np.random.default_rng(int(look.get("backdrop_seed", 0)) or 7)
    v, u = np.mgrid[0:size, 0:size] / size
    horizon = CLOTH_HORIZON + float(look.get("horizon", 0.0))
    wall = 1 / (1 + np.exp((v - horizon) / 0.04))
    folds = np.zeros((size, size))
    for _ in range(7):
        angle = rng.uniform(-0.6, 0.6) + (math.pi / 2 if rng.random() < 0.3 else 0.0)
        freq, phase = rng.uniform(2.0, 7.0), rng.uniform(0, 2 * math.pi)
        along = u * math.cos(angle) + v * math.sin(angle)
        folds += np.sin(2 * math.pi * freq * along + phase + 0.8 * np.sin(2 * math.pi * 1.3 * (u - v)))
    folds /= 7**0.5
    depth = 0.035 * float(look.get("backdrop_wrinkle", 1.0)) * (0.35 + 0.65 * wall)
    shade = 1 + depth * folds - 0.06 * (v - horizon) * wall
    base = wall[..., None] * np.array(CLOTH_WALL) + (1 - wall[..., None]) * np.array(CLOTH_FLOOR)
    tint = np.array([look.get(f"backdrop_{c}", 1.0) for c in "rgb"]) * float(look.get("backdrop_gain", 1.0))
    return np.clip(base * shade[..., None] * tint, 0, 1)


@lru_cache(maxsize=2)
def _texture_path(kind: str = "wood") -> str:
    png = to_png(wood_texture() if kind == "wood" else paint_texture())
    path = Path(tempfile.gettempdir()) / f"teeter-{kind}-{hashlib.sha256(png).hexdigest()[:12]}.png"
    if not path.exists():
        atomic_write(path, png)
    return str(path)


class _RenderClient:
    """The pybullet DIRECT client that draws this thread's pictures, with the textures loaded
    into it: made once and kept, since a fresh client and texture per picture cost more than
    the picture itself (docs/performance.md). Each picture's bodies are removed after it is
    drawn, so every picture starts from an empty world, as in a fresh client, and gives the
    same bytes (tests/test_rendering.py checks)."""

    def __init__(self) -> None:
        self.pid = os.getpid()
        self.cid = pb.connect(pb.DIRECT)
        self.textures: dict[str, int] = {}
        self.pictures = 0
        self.closed = False

    def texture(self, kind: str) -> int:
        if kind not in self.textures:
            self.textures[kind] = pb.loadTexture(_texture_path(kind), physicsClientId=self.cid)
        return self.textures[kind]

    def clear(self, bodies: Sequence[int]) -> None:
        """Remove a picture's bodies; every :data:`RESET_EVERY` pictures also reset the world,
        which frees the visual shapes that pybullet keeps after their bodies are gone."""
        for body in bodies:
            pb.removeBody(body, physicsClientId=self.cid)
        self.pictures += 1
        if self.pictures >= RESET_EVERY:
            pb.resetSimulation(physicsClientId=self.cid)
            self.textures.clear()
            self.pictures = 0

    def close(self) -> None:
        """Disconnect, in the process that made the client only (a forked child's copy of its
        parent's client is left alone); pybullet reuses the number of a closed client."""
        if not self.closed and self.pid == os.getpid() and pb.isConnected(self.cid):
            pb.disconnect(self.cid)
        self.closed = True

    def drop(self) -> None:
        """Close and forget this thread's client (after a failed picture, whose bodies may still
        be in it): the next picture makes a new one."""
        self.close()
        _held.client = None

    def __del__(self) -> None:
        """A thread's client goes with its thread (a threaded server's request threads)."""
        try:
            self.close()
        except Exception:  # pybullet already torn down at interpreter exit
            pass


RESET_EVERY = 1000
"""Pictures between resets of the kept render client: without them, what pybullet keeps of a
picture's removed bodies (about 23 KB for 14 blocks) adds up; a reset costs two texture loads."""
_held = threading.local()


def _client() -> _RenderClient:
    """This thread's render client, made on first use in each process: a client inherited from
    the parent of a forked process (a worker pool, a Dask worker) is never used."""
    client = getattr(_held, "client", None)
    if client is None or client.pid != os.getpid() or not pb.isConnected(client.cid):
        client = _held.client = _RenderClient()
    return client


def _light(look: dict | None) -> tuple[float, float, float]:
    """The key light's direction, turned by the look's azimuth and raised by its elevation."""
    if not look:
        return LIGHT_DIRECTION
    x, y, z = LIGHT_DIRECTION
    az = math.atan2(y, x) + math.radians(float(look.get("light_azimuth", 0.0)))
    el = math.atan2(z, math.hypot(x, y)) + math.radians(float(look.get("light_elevation", 0.0)))
    el = min(max(el, math.radians(10)), math.radians(85))
    return (math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el))


def _looked_camera(camera: Camera, look: dict) -> Camera:
    """``camera`` moved by the look's pitch, field of view and distance (span), kept in range."""
    from dataclasses import replace

    return replace(
        camera,
        pitch=min(max(camera.pitch + float(look.get("pitch", 0.0)), 0.0), 89.0),
        fov=min(max(camera.fov + float(look.get("fov", 0.0)), 5.0), 90.0),
        span=min(max(camera.span * float(look.get("distance", 1.0)), 0.5), 50.0),
    )


def _rolled(view: list[float], degrees: float) -> list[float]:
    """A view matrix turned by ``degrees`` about the camera's axis (a tilted horizon)."""
    if not degrees:
        return view
    r = math.radians(degrees)
    roll = np.eye(4)
    roll[:2, :2] = [[math.cos(r), -math.sin(r)], [math.sin(r), math.cos(r)]]
    m = roll @ np.array(view).reshape(4, 4).T
    return [float(x) for x in m.T.reshape(-1)]


def render(
    scene: Scene, size: int = DEFAULT_SIZE, *, frame: Scene | None = None, camera: Camera | None = None
) -> Rendering:
    """Render ``scene`` at ``size`` x ``size`` pixels through ``camera``; the same call makes
    dataset images.

    ``camera`` None takes the camera the scene's look records, else the default :class:`Camera`.
    ``frame`` places the camera for another scene instead (the tower at t = 0, say, when
    showing where its blocks ended up), so that two pictures share one viewpoint.
    """
    if size < 16 or size > 2048:
        raise RenderError(f"image `size` {size} px is out of range; use 16 to 2048")
    look = scene.meta.get("look") if isinstance(scene.meta.get("look"), dict) else None
    if camera is None:
        camera = Camera(**look["camera"]) if look and "camera" in look else Camera()
    if look:
        look = {**NEUTRAL, **look}
        camera = _looked_camera(camera, look)
    cloth = bool(look) and look.get("style") == "cloth"
    light = _light(look)
    ambient, diffuse = (CLOTH_AMBIENT, CLOTH_DIFFUSE) if cloth else (AMBIENT, DIFFUSE)
    if look:
        ambient *= float(look["light_ambient"])
        diffuse *= float(look["light_diffuse"])
    ground_rgba, background = GROUND_RGBA, np.array(BACKGROUND_RGBA[:3])
    if look and not cloth:
        tint = np.array([look[f"backdrop_{c}"] for c in "rgb"]) * float(look["backdrop_gain"])
        ground_rgba = (*np.clip(np.array(GROUND_RGBA[:3]) * tint, 0, 1), 1.0)
        background = np.clip(background * tint, 0, 1)
    client = _client()
    cid = client.cid
    bodies: dict[int, int] = {}
    ground = -1
    try:
        tex = client.texture("paint" if cloth else "wood")
        lo, hi = (frame or scene).bounds()
        span = float(max(hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2])) * 4 + 4 + camera.span
        ground_shape = pb.createVisualShape(
            pb.GEOM_BOX, halfExtents=[span, span, 0.005], rgbaColor=ground_rgba, physicsClientId=cid
        )
        ground = pb.createMultiBody(
            0,
            -1,
            ground_shape,
            basePosition=[(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, -0.005],
            physicsClientId=cid,
        )
        for k, b in enumerate(scene.blocks):
            vis = pb.createVisualShape(pb.GEOM_BOX, halfExtents=[s / 2 for s in b.size], physicsClientId=cid)
            body = pb.createMultiBody(
                0, -1, vis, basePosition=b.position, baseOrientation=b.orientation, physicsClientId=cid
            )
            pb.changeVisualShape(
                body, -1, textureUniqueId=tex, rgbaColor=_paint(b.color, look), physicsClientId=cid
            )
            bodies[body] = k
        view, proj = matrices(frame or scene, camera)
        target = tuple(float(v) for v in aim(frame or scene, camera)[1])
        if look:
            view = _rolled(view, float(look["roll"]))
        _, _, rgba, depth, seg = pb.getCameraImage(
            size,
            size,
            viewMatrix=view,
            projectionMatrix=proj,
            renderer=pb.ER_TINY_RENDERER,
            shadow=0,
            lightDirection=light,
            lightAmbientCoeff=ambient,
            lightDiffuseCoeff=diffuse,
            lightSpecularCoeff=SPECULAR,
            physicsClientId=cid,
        )
        client.clear([ground, *bodies])
    except BaseException:
        client.drop()
        raise
    rgba = np.asarray(rgba, dtype=np.uint8).reshape(size, size, 4)
    seg = np.asarray(seg, dtype=np.int64).reshape(size, size)
    mask = np.full(seg.shape, -1, dtype=np.int16)
    for body, k in bodies.items():
        mask[seg == body] = k
    rgb = rgba[..., :3].astype(np.float64)
    on_block = mask >= 0
    distance = _eye_distance(np.asarray(depth, dtype=np.float64).reshape(size, size))
    if not cloth:
        near = _nearest(lo, hi, view)
        fade = np.clip(DEPTH_FADE * (distance - near), 0.0, MAX_FADE)
        rgb[on_block] *= (1.0 - fade[on_block])[:, None]
    shadow = _shadow_mask(scene, size, view, proj, light) & (seg == ground)
    if cloth:
        backdrop = cloth_backdrop(size, look) * 255  # type: ignore[arg-type]
        rgb[~on_block] = backdrop[~on_block]
        rgb[shadow] *= CLOTH_SHADOW
    else:
        rgb[shadow] *= SHADOW
    out = np.clip(np.rint(rgb), 0, 255).astype(np.uint8)
    if not cloth:
        out[seg < 0] = (background * 255).astype(np.uint8)
    z = np.where(seg >= 0, distance, np.nan)
    if look:
        out, mask = post(out, look, mask)
        z = _cropped(z, look)
    return Rendering(out, mask, scene_record(scene), z, tuple(view), tuple(proj), target)


def _cropped(z: np.ndarray, look: dict) -> np.ndarray:
    """A depth map through the look's crop, resampled nearest as :func:`teeter.scene.randomize.post`
    resamples the block mask, so depth and mask stay pixel for pixel aligned."""
    crop = float(look.get("crop", 1.0))
    if crop >= 1.0:
        return z
    size = z.shape[0]
    side = crop * size
    x0, y0 = (float(look.get(k, 0.5)) * (size - side) for k in ("crop_x", "crop_y"))
    box = (x0, y0, x0 + side, y0 + side)
    cropped = Image.fromarray(z.astype(np.float32), "F").resize((size, size), Image.NEAREST, box=box)
    return np.asarray(cropped).astype(np.float64)


def _paint(color: tuple[float, float, float] | None, look: dict | None) -> list[float]:
    """A block's rgbaColor: its paint (white for plain wood) times the look's paint jitter."""
    base = np.array(color if color is not None else (1.0, 1.0, 1.0))
    if look:
        base = base * np.array([look[f"paint_{c}"] for c in "rgb"]) * float(look["paint_gain"])
    return [*np.clip(base, 0, 1).tolist(), 1.0]


def _eye_distance(depth: np.ndarray) -> np.ndarray:
    """Distance from the eye along the view axis (m) of each pixel, from the depth buffer."""
    return FAR * NEAR / (FAR - (FAR - NEAR) * depth)


def _nearest(lo: np.ndarray, hi: np.ndarray, view: list[float]) -> float:
    """View-axis distance of the nearest corner of the bounding box ``lo``..``hi`` (m)."""
    m = np.array(view).reshape(4, 4).T
    pts = np.array([[x, y, z, 1.0] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    return float((-(pts @ m.T)[:, 2]).min())


def _shadow_mask(
    scene: Scene,
    size: int,
    view: list[float],
    proj: list[float],
    light_direction: tuple[float, float, float] = LIGHT_DIRECTION,
) -> np.ndarray:
    """Pixels where the ground lies in some block's shadow: each box's corners projected along
    the key light onto z = 0, their convex hull drawn into the picture (True inside)."""
    from PIL import ImageDraw
    from scipy.spatial import ConvexHull, QhullError

    light = np.asarray(light_direction, dtype=float)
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
