"""A tower as a picture-reader sees it: each block in the camera's terms, and back to metres.

The block reader (:mod:`teeter.learn.reader`) does not predict metres: a picture shows where a
block lies in the frame, how far it is relative to the tower's centre and how large it looks.
:func:`encode` turns a scene's blocks into those terms through the camera that drew the picture,
one row of :data:`FIELDS` per block; :func:`decode` lifts rows back to world boxes through a
camera, the dataset's own (eye and target recorded or re-framed) or, for a bare picture, one
at the camera's pitch and a distance the reader estimates (:func:`reader_camera`). Decoding an
encoding gives the scene back to float precision (tested to 1 mm).

Every sampler teeter has makes axis-aligned blocks (yaw 0 or 90 degrees), so a block is its box
along the world axes: a reading's blocks carry those extents as their size and no rotation,
which is the same rigid body. :func:`settle` makes a read tower a scene physics accepts: blocks
are set down, lowest first, onto whatever lies beneath their footprint, as the samplers build
towers, so a small error in height neither floats a block nor sinks it into another.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from teeter.base.errors import TeeterError
from teeter.scene.camera import Camera, aim
from teeter.scene.tower import Block, Scene

FIELDS = ("u", "v", "log_depth", "ax", "ay", "az")
"""One block in the camera's terms: ``u, v`` its centre in normalised image coordinates (-1 to 1,
right and up), ``log_depth`` the log of its depth along the optical axis over the eye-to-target
distance, ``ax, ay, az`` its extents along the world axes over (depth times the half-field's
tangent): how large it looks."""
SUPPORT_SHARE = 0.5
"""In :func:`settle`, a block rests on an earlier one whose footprint it overlaps when its own
bottom was read above this share of the earlier block's height; lower, the two stand side by side
and the later one is moved sideways out of the overlap."""


class ReadoutError(TeeterError, ValueError):
    """Rows of a reading that cannot be boxes (wrong shape, not finite, extents not positive)."""


@dataclass(frozen=True)
class View:
    """Where a picture was taken from: eye and target (world, m) and the vertical field of view."""

    eye: tuple[float, float, float]
    target: tuple[float, float, float]
    fov: float

    @property
    def distance(self) -> float:
        return float(np.linalg.norm(np.subtract(self.target, self.eye)))

    def axes(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(forward, right, up) unit vectors, as the view matrix has them (world z up)."""
        forward = np.subtract(self.target, self.eye) / self.distance
        right = np.cross(forward, (0.0, 0.0, 1.0))
        right /= np.linalg.norm(right)
        return forward, right, np.cross(right, forward)

    @property
    def tan(self) -> float:
        return math.tan(math.radians(self.fov) / 2)


def scene_view(scene: Scene, camera: Camera = Camera()) -> View:
    """The view that drew ``scene`` with ``camera`` (its framing applied, as the renderer does)."""
    eye, target = aim(scene, camera)
    return View(tuple(map(float, eye)), tuple(map(float, target)), camera.fov)  # type: ignore[arg-type]


def reader_camera(camera: Camera, distance: float) -> View:
    """A view at ``camera``'s pitch, yaw and field of view, ``distance`` from a target at the
    origin: the frame a reading of a bare picture is lifted in (its ground is put at z = 0 after)."""
    back = camera.back
    return View(tuple(float(v) for v in distance * back), (0.0, 0.0, 0.0), camera.fov)  # type: ignore[arg-type]


def world_extents(block: Block) -> np.ndarray:
    """The block's full extents along the world axes (its axis-aligned box)."""
    return np.abs(block.rotation()) @ np.asarray(block.size, dtype=float)


def encode(blocks: Sequence[Block], view: View) -> np.ndarray:
    """k x 6 rows of :data:`FIELDS` for ``blocks`` seen from ``view``."""
    forward, right, up = view.axes()
    rows = np.zeros((len(blocks), len(FIELDS)))
    for i, b in enumerate(blocks):
        rel = np.subtract(b.position, view.eye)
        depth = float(rel @ forward)
        scale = depth * view.tan
        offset = [rel @ right / scale, rel @ up / scale, math.log(depth / view.distance)]
        rows[i] = [*offset, *world_extents(b) / scale]
    return rows


def decode(rows: np.ndarray, view: View) -> list[Block]:
    """The axis-aligned blocks that ``rows`` (k x 6, :data:`FIELDS`) describe from ``view``."""
    rows = np.asarray(rows, dtype=float)
    if rows.ndim != 2 or rows.shape[1] != len(FIELDS):
        raise ReadoutError(
            f"a reading has {len(FIELDS)} fields per block ({', '.join(FIELDS)}); got shape {rows.shape}"
        )
    if not np.isfinite(rows).all():
        raise ReadoutError("a reading's fields must be finite numbers")
    if (rows[:, 3:] <= 0).any():
        raise ReadoutError("a reading's extents (ax, ay, az) must be above 0")
    forward, right, up = view.axes()
    blocks = []
    for u, v, log_depth, *apparent in rows:
        depth = view.distance * math.exp(log_depth)
        scale = depth * view.tan
        centre = np.asarray(view.eye) + depth * forward + scale * (u * right + v * up)
        size = np.asarray(apparent) * scale
        blocks.append(Block(tuple(float(s) for s in size), tuple(float(c) for c in centre)))  # type: ignore[arg-type]
    return blocks


def _overlap(lo_a: np.ndarray, hi_a: np.ndarray, lo_b: np.ndarray, hi_b: np.ndarray) -> np.ndarray:
    return np.minimum(hi_a, hi_b) - np.maximum(lo_a, lo_b)


def settle(blocks: Sequence[Block], meta: dict | None = None, gap: float = 1e-4) -> Scene:
    """A scene of ``blocks`` set down lowest first (by the bottom read), each onto the highest
    top under its footprint or the ground; one read beside an earlier block (its bottom below
    :data:`SUPPORT_SHARE` of that block's height) is moved sideways out of it, ``gap`` clear.
    Footprints are the blocks' world boxes; every block comes out axis-aligned."""
    boxes = [(np.asarray(b.position, dtype=float), world_extents(b)) for b in blocks]
    order = sorted(range(len(boxes)), key=lambda i: (boxes[i][0][2] - boxes[i][1][2] / 2, i))
    placed: list[tuple[np.ndarray, np.ndarray]] = []  # (lo, hi) of blocks already set down
    out: dict[int, Block] = {}
    for i in order:
        centre, ext = boxes[i]
        centre = centre.copy()
        read_bottom = centre[2] - ext[2] / 2
        for lo, hi in placed:
            if read_bottom >= lo[2] + SUPPORT_SHARE * (hi[2] - lo[2]):
                continue
            o = _overlap(centre[:2] - ext[:2] / 2, centre[:2] + ext[:2] / 2, lo[:2], hi[:2])
            if (o > 0).all() and hi[2] > read_bottom:
                axis = int(np.argmin(o))
                side = 1.0 if centre[axis] >= (lo[axis] + hi[axis]) / 2 else -1.0
                centre[axis] += side * (o[axis] + gap)
        base = 0.0
        for lo, hi in placed:
            o = _overlap(centre[:2] - ext[:2] / 2, centre[:2] + ext[:2] / 2, lo[:2], hi[:2])
            if (o > gap).all():
                base = max(base, float(hi[2]))
        centre[2] = base + ext[2] / 2
        placed.append((centre - ext / 2, centre + ext / 2))
        out[i] = Block(tuple(float(e) for e in ext), tuple(float(c) for c in centre))  # type: ignore[arg-type]
    return Scene([out[i] for i in range(len(boxes))], dict(meta or {}))
