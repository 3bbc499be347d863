"""The camera as data: where it looks from, how wide, and how a tower is framed.

``Camera(pitch, yaw, fov, framing, span)``: the camera looks down by ``pitch`` degrees and turns
by ``yaw`` degrees about the vertical (yaw 0 looks along +y, so the image plane is x-z).
``framing="auto"`` fits each tower to the picture (the paper: "the camera is automatically adjusted
so that the whole tower is centered"); ``framing="metric"`` keeps one scale for a whole dataset,
``span`` metres across the picture at the tower's centre, so a 4-block tower looks smaller than a
14-block one; a tower too large for that scale is the one exception, drawn at the scale that just
fits it. Either way the tower is centred and whole (docs/generation.md#the-camera).
``framing="ground"`` is a photographer's tripod (the cube family, docs/real.md): one scale, ``span``
metres across, the camera aimed at a point ``GROUND_LIFT * span`` above the foot of the scene's
first block, so the ground under the tower sits at one height in every picture and a tall tower
reaches higher up it; nothing is refit, so a block far to the side may leave the picture.
The matrices are pybullet's (:func:`view_matrix`, :func:`projection_matrix` compute what its
``computeViewMatrix`` and ``computeProjectionMatrixFOV`` give, bit for bit), so framing a tower
needs no engine.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from teeter.base.errors import TeeterError
from teeter.scene.tower import Scene

FRAMINGS = ("auto", "metric", "ground")
FILL = 0.86
"""Fraction of the image that a tower's larger projected extent spans in auto framing; the most
it may span in metric framing before the camera backs off."""
NEAR, FAR = 0.05, 100.0
GROUND_LIFT = 0.34
"""Ground framing: how far above the ground the camera aims, in picture widths (``span``), which
puts the tower's foot about 0.85 of the way down a level picture."""


class CameraError(TeeterError, ValueError):
    """A camera value out of range; the message names the valid range."""


@dataclass(frozen=True)
class Camera:
    pitch: float = 35.0
    """Degrees the camera looks down (0 = level, up to 89); chosen in docs/generation.md."""
    yaw: float = 0.0
    """Degrees the camera is turned about the vertical (-45 to 45); 0 looks straight along +y."""
    fov: float = 30.0
    """Vertical (= horizontal) field of view, degrees (5 to 90)."""
    framing: str = "auto"
    span: float = 4.0
    """Metric and ground framing: metres across the picture at the tower's centre (0.5 to 50)."""

    def __post_init__(self) -> None:
        checks = [
            (0 <= self.pitch <= 89, f"pitch must be 0 to 89 degrees, got {self.pitch:g}"),
            (-45 <= self.yaw <= 45, f"yaw must be -45 to 45 degrees, got {self.yaw:g}"),
            (5 <= self.fov <= 90, f"fov must be 5 to 90 degrees, got {self.fov:g}"),
            (self.framing in FRAMINGS, f"unknown framing {self.framing!r}; valid: {', '.join(FRAMINGS)}"),
            (0.5 <= self.span <= 50, f"span must be 0.5 to 50 m, got {self.span:g}"),
        ]
        for ok, message in checks:
            if not ok:
                raise CameraError(message)

    @property
    def back(self) -> np.ndarray:
        """Unit vector from the target towards the camera."""
        p, y = math.radians(self.pitch), math.radians(self.yaw)
        return np.array([math.cos(p) * math.sin(y), -math.cos(p) * math.cos(y), math.sin(p)])

    @property
    def right(self) -> np.ndarray:
        y = math.radians(self.yaw)
        return np.array([math.cos(y), math.sin(y), 0.0])


def _unit(v: np.ndarray) -> np.ndarray:
    """``v`` over its length as Bullet's float vectors do it: times the reciprocal of the length."""
    length = np.sqrt((v[0] * v[0] + v[1] * v[1]) + v[2] * v[2])
    return v * (np.float32(1.0) / length)


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.array(
        [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]], dtype=np.float32
    )


def _dot(a: np.ndarray, b: np.ndarray) -> np.float32:
    return (a[0] * b[0] + a[1] * b[1]) + a[2] * b[2]


def view_matrix(eye: Sequence[float], target: Sequence[float], up: Sequence[float]) -> tuple[float, ...]:
    """The view matrix (column-major, 16 values) of a camera at ``eye`` looking at ``target``:
    pybullet's ``computeViewMatrix``, in its float32 arithmetic, so the values are the same bits."""
    e, t, u = (np.asarray(v, dtype=np.float64).astype(np.float32) for v in (eye, target, up))
    forward = _unit(t - e)
    right = _unit(_cross(forward, _unit(u)))
    upward = _cross(right, forward)
    m = np.zeros((4, 4), dtype=np.float32)
    m[:3, 0], m[:3, 1], m[:3, 2] = right, upward, -forward
    m[3, :3] = -_dot(right, e), -_dot(upward, e), _dot(forward, e)
    m[3, 3] = 1
    return tuple(float(v) for v in m.ravel())


def projection_matrix(fov: float, aspect: float, near: float, far: float) -> tuple[float, ...]:
    """The perspective projection (column-major, 16 values) for a vertical field of view ``fov``
    (degrees): pybullet's ``computeProjectionMatrixFOV``, float32 where it is, the same bits."""
    fov32, aspect32, n, f = (np.float32(v) for v in (fov, aspect, near, far))
    y = np.float32(1.0 / math.tan(float(np.float32(math.pi)) / 180.0 * float(fov32) / 2))
    m = np.zeros(16, dtype=np.float32)
    m[0], m[5] = y / aspect32, y
    m[10] = (f + n) / (n - f)
    m[11] = -1
    m[14] = (2 * f * n) / (n - f)
    return tuple(float(v) for v in m)


def _corners(scene: Scene) -> np.ndarray:
    lo, hi = scene.bounds()
    lo[2] = max(lo[2], 0.0)
    return np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])


def _ndc(points: np.ndarray, view: Sequence[float], proj: Sequence[float]) -> np.ndarray:
    m = np.array(proj).reshape(4, 4).T @ np.array(view).reshape(4, 4).T
    h = np.column_stack([points, np.ones(len(points))]) @ m.T
    return h[:, :3] / h[:, 3:4]


def matrices(scene: Scene, camera: Camera = Camera()) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """View and projection matrices (pybullet's column-major 16-tuples) that centre ``scene``'s
    bounding box in the picture and, by the camera's framing, fill it or keep the metric scale."""
    eye, target = aim(scene, camera)
    return view_matrix(eye, target, [0, 0, 1]), projection_matrix(camera.fov, 1.0, NEAR, FAR)


def aim(scene: Scene, camera: Camera = Camera()) -> tuple[np.ndarray, np.ndarray]:
    """Where the camera of :func:`matrices` stands and the point it looks at (world, m): the
    framing's result, which a dataset's views record."""
    corners = _corners(scene)
    back, right = camera.back, camera.right
    up = np.cross(right, -back)
    tan = math.tan(math.radians(camera.fov) / 2)
    target = corners.mean(axis=0)
    if camera.framing == "auto":
        radius = float(np.linalg.norm(corners.max(axis=0) - corners.min(axis=0))) / 2 + 1e-3
        distance = radius / tan + radius
    else:
        distance = camera.span / 2 / tan
    proj = projection_matrix(camera.fov, 1.0, NEAR, FAR)
    if camera.framing == "ground":
        foot = scene.blocks[0].position
        target = np.array([foot[0], foot[1], GROUND_LIFT * camera.span])
        distance = camera.span / 2 / tan
        return target + distance * back, target
    for _ in range(5):
        view = view_matrix(target + distance * back, target, [0, 0, 1])
        ndc = _ndc(corners, view, proj)[:, :2]
        mid = (ndc.max(axis=0) + ndc.min(axis=0)) / 2
        extent = float((ndc.max(axis=0) - ndc.min(axis=0)).max()) / 2
        target = target + distance * tan * (mid[0] * right + mid[1] * up)
        if camera.framing == "auto" or extent > FILL:
            distance *= extent / FILL
    return target + distance * back, target


def to_pixels(points: np.ndarray, size: int, view: Sequence[float], proj: Sequence[float]) -> np.ndarray:
    """World points (k x 3) as (column, row) pixel coordinates of a ``size`` px picture."""
    ndc = _ndc(np.asarray(points, dtype=float), view, proj)
    return np.column_stack([(ndc[:, 0] + 1) / 2 * size, (1 - ndc[:, 1]) / 2 * size])
