"""Block towers: the scene record, the 16 scene groups, the candidate streams and the scene file.

The tower samplers live in :mod:`teeter.scene.samplers`.

World frame: z up, ground plane z = 0, the camera looks along +y, so the image plane is x-z.
A block is a cuboid with full extents ``size`` along its own axes, centre ``position`` and
unit quaternion ``orientation`` in (x, y, z, w) order, as pybullet uses.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import stat
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np

from teeter.base.errors import TeeterError

UNI_SIZE = (0.2, 0.2, 0.6)
"""Battaglia et al.'s block: 0.2 m x 0.2 m x 0.6 m."""

BLOCK_COUNTS = (4, 6, 10, 14)
DEPTHS = ("2D", "3D")
SIZINGS = ("Uni", "NonUni")
CONTACT_TOL = 1e-6
"""Two boxes interpenetrate when they overlap by more than this along every separating axis (m)."""
MIN_SIZE, MAX_SIZE = 0.001, 100.0
"""A block's extents lie between 1 mm and 100 m (README, the scene file)."""
MAX_COORD = 1000.0
"""Every coordinate of a block's centre lies within 1 km of the origin."""
MAX_BLOCKS = 1000
"""The most blocks a scene may hold."""
MAX_FILE_BYTES = 16 * 2**20
"""The largest scene file read (16 MiB, far more than MAX_BLOCKS blocks need)."""


class SceneError(TeeterError, ValueError):
    """A scene that is malformed or physically impossible at t = 0; the message names the block."""


_CORNER_SIGNS = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
"""The signs of a box's 8 corners about its centre, in :meth:`Block.corners`' order."""


@dataclass(frozen=True)
class Block:
    size: tuple[float, float, float]
    position: tuple[float, float, float]
    orientation: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 1.0)
    color: tuple[float, float, float] | None = None
    """The block's paint as RGB in 0..1 (the cube family's); None: the paper's plain wood."""

    def rotation(self) -> np.ndarray:
        """3x3 rotation matrix whose columns are the block's axes in the world frame."""
        x, y, z, w = self.orientation
        return np.array(
            [
                [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
            ]
        )

    def corners(self) -> np.ndarray:
        """The 8 corners in the world frame, shape (8, 3)."""
        half = np.asarray(self.size) / 2
        return np.asarray(self.position) + (_CORNER_SIGNS * half) @ self.rotation().T

    @property
    def volume(self) -> float:
        return float(np.prod(self.size))


@dataclass
class Scene:
    """A tower at t = 0. ``meta`` carries the generator's provenance (group, seed, index)."""

    blocks: list[Block]
    meta: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        names = [f.name for f in fields(Block)]
        out: dict[str, Any] = {
            "blocks": [
                {k: [float(v) for v in vals] for k in names if (vals := getattr(b, k)) is not None}
                for b in self.blocks
            ]
        }
        if self.meta:
            out["meta"] = self.meta
        return out

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2)

    def moved_to(self, positions: list[list[float]], orientations: list[list[float]]) -> Scene:
        """The same blocks at other poses (a simulation's final state, say)."""
        blocks = [
            Block(b.size, tuple(p), tuple(q), b.color)  # type: ignore[arg-type]
            for b, p, q in zip(self.blocks, positions, orientations)
        ]
        return Scene(blocks, dict(self.meta))

    def mirrored(self) -> Scene:
        """The tower reflected in the plane x = 0 (left and right swapped in the picture): each
        position's x negated and each rotation R turned into M R M, M = diag(-1, 1, 1)."""
        blocks = [
            Block(
                b.size,
                (-b.position[0], *b.position[1:]),
                (b.orientation[0], -b.orientation[1], -b.orientation[2], b.orientation[3]),
                b.color,
            )  # type: ignore[arg-type]
            for b in self.blocks
        ]
        return Scene(blocks, dict(self.meta))

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Axis-aligned bounding box (min corner, max corner) of all blocks."""
        pts = np.concatenate([b.corners() for b in self.blocks])
        return pts.min(axis=0), pts.max(axis=0)


@dataclass(frozen=True)
class Group:
    """A scene group: one of the paper's 16 (``10B-2D-Uni``) or of another family (``3C``, a
    tower of 3 cubes)."""

    n_blocks: int
    depth: str
    sizes: str
    family: str = "paper"

    @property
    def name(self) -> str:
        if self.family == "cubes":
            return f"{self.n_blocks}C"
        return f"{self.n_blocks}B-{self.depth}-{self.sizes}"

    def __str__(self) -> str:
        return self.name


GROUPS: tuple[Group, ...] = tuple(Group(n, d, s) for n in BLOCK_COUNTS for d in DEPTHS for s in SIZINGS)
GROUP_NAMES: tuple[str, ...] = tuple(g.name for g in GROUPS)
"""The paper's 16 groups (``all``)."""
CUBE_COUNTS = (2, 3, 4)
CUBE_GROUPS: tuple[Group, ...] = tuple(Group(n, "3D", "Uni", "cubes") for n in CUBE_COUNTS)
"""The cube family (``cubes``): towers of 2, 3 or 4 equal painted cubes, as in Lerer et al. 2016's
real photographs (docs/real.md)."""
FAMILIES: dict[str, tuple[Group, ...]] = {"all": GROUPS, "cubes": CUBE_GROUPS}
"""Group families by the name ``--groups`` takes: ``all`` is the paper's 16 groups."""
ALL_GROUPS: tuple[Group, ...] = GROUPS + CUBE_GROUPS


def parse_group(name: str) -> Group:
    """The group called ``name``; a SceneError listing the valid names otherwise."""
    for g in ALL_GROUPS:
        if g.name == name.strip():
            return g
    raise SceneError(f"unknown scene group {name!r}; valid groups: {_valid()}")


def _valid() -> str:
    return f"{', '.join(g.name for g in ALL_GROUPS)}, or a family: {', '.join(FAMILIES)}"


def parse_groups(spec: str | list[str] | None) -> list[Group]:
    """A family name (``all``, the paper's 16, or ``cubes``; None is ``all``), a comma-separated
    string or a list of group names (a family's name among them stands for its groups)."""
    if spec is None:
        return list(GROUPS)
    names = spec.split(",") if isinstance(spec, str) else list(spec)
    groups = [g for n in names if n.strip() for g in FAMILIES.get(n.strip()) or (parse_group(n),)]
    if not groups:
        raise SceneError(f"no scene group given; valid groups: {_valid()}")
    return list(dict.fromkeys(groups))


def group_id(group: Group) -> int:
    """A fixed number per group, for seeding its random streams (hash() is salted per process)."""
    if group in GROUPS:
        return GROUPS.index(group)
    if group in CUBE_GROUPS:
        return 2000 + group.n_blocks
    return 1000 + 4 * group.n_blocks + 2 * DEPTHS.index(group.depth) + SIZINGS.index(group.sizes)


# --- geometry -------------------------------------------------------------------------------


def boxes_overlap(a: Block, b: Block, tol: float = CONTACT_TOL) -> bool:
    """Exact oriented-box interpenetration by the separating-axis theorem (15 axes).

    Boxes that only touch (overlap of at most ``tol`` along some axis) do not interpenetrate.
    """
    ra, rb = a.rotation(), b.rotation()
    ha, hb = np.asarray(a.size) / 2, np.asarray(b.size) / 2
    d = np.asarray(b.position) - np.asarray(a.position)
    axes = [ra[:, i] for i in range(3)] + [rb[:, i] for i in range(3)]
    for i in range(3):
        for j in range(3):
            c = np.cross(ra[:, i], rb[:, j])
            n = np.linalg.norm(c)
            if n > 1e-9:
                axes.append(c / n)
    for axis in axes:
        proj_a = np.sum(ha * np.abs(ra.T @ axis))
        proj_b = np.sum(hb * np.abs(rb.T @ axis))
        if abs(d @ axis) >= proj_a + proj_b - tol:
            return False
    return True


def _aabbs(blocks: list[Block]) -> tuple[np.ndarray, np.ndarray]:
    """World-axis bounding boxes (lo, hi), each shape (n, 3)."""
    centres = np.array([b.position for b in blocks], dtype=float)
    half = np.array([np.abs(b.rotation()) @ (np.asarray(b.size) / 2) for b in blocks])
    return centres - half, centres + half


def candidate_pairs(blocks: list[Block]) -> list[tuple[int, int]]:
    """The pairs (i, j), i < j, in order, whose world-axis bounding boxes meet: the only pairs
    that can interpenetrate (boxes apart along a world axis are apart).

    Sort and sweep along the axis where the centres spread most, so a legal scene of n blocks
    costs about n log n, not n^2."""
    if len(blocks) < 2:
        return []
    lo, hi = _aabbs(blocks)
    eps = 1e-9
    axis = int(np.argmax(np.ptp(lo + hi, axis=0)))
    order = np.argsort(lo[:, axis], kind="stable")
    starts = lo[order, axis]
    pairs = []
    for rank, i in enumerate(order):
        end = int(np.searchsorted(starts, hi[i, axis] + eps, side="right"))
        others = order[rank + 1 : end]
        if others.size == 0:
            continue
        meet = np.all((lo[others] <= hi[i] + eps) & (lo[i] <= hi[others] + eps), axis=1)
        pairs += [(min(i, j), max(i, j)) for j in others[meet].tolist()]
    return sorted(pairs)


def validate(scene: Scene) -> None:
    """Raise SceneError naming the first block with a size outside 1 mm to 100 m, a centre more
    than 1 km from the origin along an axis, a non-unit quaternion, a corner below the ground,
    or an interpenetration with another block; or naming the limit of MAX_BLOCKS blocks."""
    if not scene.blocks:
        raise SceneError("scene has no blocks")
    if len(scene.blocks) > MAX_BLOCKS:
        raise SceneError(f"scene has {len(scene.blocks)} blocks; the limit is {MAX_BLOCKS}")
    for i, b in enumerate(scene.blocks):
        if len(b.size) != 3 or len(b.position) != 3 or len(b.orientation) != 4:
            raise SceneError(f"block {i}: size and position need 3 numbers, orientation 4")
        if not all(math.isfinite(v) for v in (*b.size, *b.position, *b.orientation)):
            raise SceneError(f"block {i}: every number must be finite")
        if min(b.size) <= 0:
            raise SceneError(f"block {i}: size {list(b.size)} must be positive in every dimension")
        if not all(MIN_SIZE <= v <= MAX_SIZE for v in b.size):
            raise SceneError(
                f"block {i}: size {list(b.size)} must be {MIN_SIZE:g} to {MAX_SIZE:g} m in every dimension"
            )
        if not all(abs(v) <= MAX_COORD for v in b.position):
            raise SceneError(
                f"block {i}: position {list(b.position)} must lie within {MAX_COORD:g} m of the origin "
                "along every axis"
            )
        norm = math.sqrt(sum(q * q for q in b.orientation))
        if abs(norm - 1) > 1e-6:
            raise SceneError(
                f"block {i}: orientation {list(b.orientation)} is not a unit quaternion "
                f"(norm {norm:.6g}); give [qx, qy, qz, qw] with norm 1"
            )
        low = float(b.corners()[:, 2].min())
        if low < -CONTACT_TOL:
            raise SceneError(f"block {i}: lies {-low:.4g} m below the ground (z = 0)")
    for i, j in candidate_pairs(scene.blocks):
        if boxes_overlap(scene.blocks[i], scene.blocks[j]):
            raise SceneError(f"block {j}: interpenetrates block {i}")


# --- the scene file -------------------------------------------------------------------------


def _numbers(raw: Any, key: str, count: int, i: int) -> tuple[float, ...]:
    """``count`` JSON numbers (not strings, not booleans) as floats; SceneError otherwise."""
    value = raw[key]
    ok = isinstance(value, list) and len(value) == count
    ok = ok and all(isinstance(v, int | float) and not isinstance(v, bool) for v in value)
    if not ok:
        raise SceneError(f"block {i}: {key} must be a list of {count} numbers (got {_brief(value)})")
    try:
        return tuple(float(v) for v in value)
    except OverflowError:
        raise SceneError(f"block {i}: {key} holds a number too large to be a length in metres") from None


def _brief(value: Any) -> str:
    text = json.dumps(value) if not isinstance(value, int) or abs(value) < 10**20 else "a huge number"
    return text if len(text) <= 40 else text[:37] + "..."


def scene_from_dict(data: Any, *, check: bool = True) -> Scene:
    """Parse the scene-file form ``{"blocks": [{"size", "position", "orientation"}, ...]}``.

    Numbers must be JSON numbers: a string such as ``"0.2"`` or a boolean is refused.
    ``check=False`` skips ``validate`` (its bounds and box tests), for scenes this package wrote."""
    if not isinstance(data, dict) or not isinstance(data.get("blocks"), list):
        raise SceneError('scene must be a JSON object with a list "blocks"')
    if len(data["blocks"]) > MAX_BLOCKS:
        raise SceneError(f"scene has {len(data['blocks'])} blocks; the limit is {MAX_BLOCKS}")
    blocks = []
    for i, raw in enumerate(data["blocks"]):
        if not isinstance(raw, dict):
            raise SceneError(f"block {i}: must be an object with size, position, orientation")
        try:
            size = _numbers(raw, "size", 3, i)
            pos = _numbers(raw, "position", 3, i)
            quat = _numbers({"orientation": [0, 0, 0, 1], **raw}, "orientation", 4, i)
        except KeyError as e:
            raise SceneError(f"block {i}: missing {e.args[0]!r}") from None
        color = _numbers(raw, "color", 3, i) if "color" in raw else None
        if color is not None and not all(0 <= c <= 1 for c in color):
            raise SceneError(f"block {i}: color {list(color)} must be 3 numbers from 0 to 1 (RGB)")
        blocks.append(Block(size, pos, quat, color))  # type: ignore[arg-type]
    meta = data.get("meta") if isinstance(data.get("meta"), dict) else {}
    scene = Scene(blocks, meta)
    if check:
        validate(scene)
    return scene


def _read_regular(path: str | Path) -> str:
    """The text of ``path`` if it is a regular file of at most MAX_FILE_BYTES; a FIFO, device or
    folder is refused without blocking on it."""
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK)
    except OSError as e:
        raise SceneError(f"cannot read scene file {path}: {e.strerror}") from None
    info = os.fstat(fd)
    if not stat.S_ISREG(info.st_mode):
        os.close(fd)
        raise SceneError(f"scene file {path} is not a regular file")
    with os.fdopen(fd, "rb") as f:
        if info.st_size > MAX_FILE_BYTES:
            raise SceneError(f"scene file {path} is {info.st_size} bytes; the limit is {MAX_FILE_BYTES}")
        data = f.read(MAX_FILE_BYTES + 1)
    try:
        return data.decode()
    except UnicodeDecodeError:
        raise SceneError(f"{path} is not valid JSON: not UTF-8 text") from None


def load_scene(path: str | Path) -> Scene:
    """Read and validate a scene file; SceneError with a one-line reason if it is not valid."""
    text = _read_regular(path)
    try:
        data = json.loads(text)
    except json.JSONDecodeError as e:
        raise SceneError(f"{path} is not valid JSON: {e.msg} at line {e.lineno}") from None
    except RecursionError:
        raise SceneError(f"{path} is nested too deeply to be a scene file") from None
    except ValueError:  # an integer of more digits than Python converts (sys.get_int_max_str_digits)
        raise SceneError(f"{path} is not a scene file: it holds a number too long to read") from None
    return scene_from_dict(data)


# --- candidate streams ------------------------------------------------------------------


def block_rng(seed: int, group: Group, index: int) -> np.random.Generator:
    """The random stream of one candidate scene, derived from (seed, group, index) alone."""
    return np.random.default_rng([seed, group_id(group), index])


LOOK_STREAM = 104729
"""Marks the stream of a candidate's picture draws (:func:`look_rng`)."""


def look_rng(seed: int, group: Group, index: int) -> np.random.Generator:
    """The random stream of one candidate's picture (its domain randomization), apart from its
    tower's, so turning a factor on or off changes no tower and no label."""
    return np.random.default_rng([seed, group_id(group), index, LOOK_STREAM])


def scene_digest(scene: str | dict[str, Any]) -> str:
    """A tower's identity: 16 hex digits of the SHA-256 of its blocks (sizes, poses, paint) as a
    scene file or the index's ``scene`` column holds them, whatever its picture, seed or folder.
    Two datasets that drew the same tower give it the same digest, which is how a model's
    training scenes are told apart from a test set's (``teeter.learn.checkpoints.trained_scenes``)."""
    data = json.loads(scene) if isinstance(scene, str) else scene
    text = json.dumps(data["blocks"], sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:16]
