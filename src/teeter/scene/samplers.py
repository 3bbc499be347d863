"""Tower samplers: the paper's bottom-up process and teeter's calibrated one, chosen by name.

``paper`` follows Battaglia, Hamrick & Tenenbaum (2013), whose platform the paper uses: blocks are
stacked bottom-up within a square column, each placed so that it alone would not fall off its
support, with no per-group tuning; its stable rate is whatever the process gives. ``calibrated`` is
teeter's earlier sampler, with a per-group reach chosen so that about half the towers stand.
Both are documented in docs/generation.md. ``cubes`` draws the cube family (2-4 painted cubes
stacked with random offsets, after Lerer, Gross & Fergus 2016; docs/real.md). :data:`SAMPLERS`
maps each name to its function, its parameter record, the group family it draws, whether
datasets balance its labels by default, and its default camera and randomization.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from teeter.base.errors import TeeterError
from teeter.scene.camera import Camera
from teeter.scene.randomize import FULL, NONE, Randomize
from teeter.scene.tower import CONTACT_TOL, UNI_SIZE, Block, Group, Scene


class SamplerError(TeeterError, ValueError):
    """An unknown sampler name or a parameter out of range; the message says what is valid."""


# --- calibrated: teeter's per-group reach -----------------------------------------------------


@dataclass(frozen=True)
class TowerParams:
    """Knobs of the generative process (documented in docs/generation.md).

    ``size_sigma`` and ``size_delta`` define the NonUni truncated normal N(1, sigma^2) on
    [1 - delta, 1 + delta]. ``reach`` scales how far a block's centre may sit from the centre of
    the block it is placed on, in units of that block's half width; values near 1 put centres
    near edges, where stability hinges on small overhangs. ``p_stand`` and ``p_across`` are the
    chances that a block stands upright or lies along the viewing direction instead of across it.
    """

    size_sigma: float = 0.1
    size_delta: float = 0.2
    reach: float | None = None
    """None takes REACH[n_blocks, depth], calibrated so that about half the towers stand."""
    p_stand: float = 0.1
    p_across: float = 0.1
    p_chain: float | None = None
    """Chance that a block goes on the previous one rather than on any earlier block; None takes
    0.75 for 2D and 0.45 for 3D, so 3D towers branch into layers that occlude each other."""
    depth_spread: float = 0.8


REACH: dict[tuple[int, str], float] = {
    (4, "2D"): 1.1,
    (4, "3D"): 1.1,
    (6, "2D"): 1.0,
    (6, "3D"): 0.85,
    (10, "2D"): 0.58,
    (10, "3D"): 0.45,
    (14, "2D"): 0.42,
    (14, "3D"): 0.34,
}
"""Default reach per (blocks, depth), read off a sweep of 60 towers each (Uni and NonUni) so that
about half stand (docs/generation.md): balancing by rejection then wastes few simulations."""


def _truncnorm(rng: np.random.Generator, sigma: float, delta: float) -> float:
    while True:
        v = rng.normal(1.0, sigma)
        if abs(v - 1.0) <= delta:
            return float(v)


def _quat_z90() -> tuple[float, float, float, float]:
    s = math.sqrt(0.5)
    return (0.0, 0.0, s, s)


def sample_calibrated(group: Group, rng: np.random.Generator, params: TowerParams = TowerParams()) -> Scene:
    """Build a tower bottom-up: each block is dropped straight down onto whatever lies beneath it.

    Every block is axis-aligned (yaw 0 or 90 degrees), so at t = 0 blocks touch face to face and
    never interpenetrate; each rests on the ground or on the highest block under its footprint.
    """
    reach = params.reach if params.reach is not None else REACH[group.n_blocks, group.depth]
    p_chain = params.p_chain if params.p_chain is not None else (0.75 if group.depth == "2D" else 0.45)
    blocks: list[Block] = []
    footprints: list[tuple[float, float, float, float, float]] = []  # x0, x1, y0, y1, top
    for i in range(group.n_blocks):
        dims = list(UNI_SIZE)
        if group.sizes == "NonUni":
            for axis in rng.choice(3, size=2, replace=False):
                dims[axis] *= _truncnorm(rng, params.size_sigma, params.size_delta)
        u = rng.random()
        if u < params.p_stand:
            ext = (dims[0], dims[1], dims[2])
            quat = (0.0, 0.0, 0.0, 1.0)
            if rng.random() < 0.5:
                ext, quat = (dims[1], dims[0], dims[2]), _quat_z90()
        elif u < params.p_stand + params.p_across:
            # long axis along y (the viewing direction): local z becomes world y
            s = math.sqrt(0.5)
            quat = (s, 0.0, 0.0, s)
            ext = (dims[0], dims[2], dims[1])
        else:
            # long axis along x (across the image)
            s = math.sqrt(0.5)
            quat = (0.0, s, 0.0, s)
            ext = (dims[2], dims[1], dims[0])
        if i == 0:
            cx, cy = rng.normal(0, 0.02), 0.0
        else:
            anchor = len(blocks) - 1 if rng.random() < p_chain else int(rng.integers(len(blocks)))
            ax0, ax1, ay0, ay1, _ = footprints[anchor]
            acx, acy = (ax0 + ax1) / 2, (ay0 + ay1) / 2
            half_a = (ax1 - ax0) / 2
            cx = acx + rng.uniform(-1, 1) * half_a * reach
            cy = 0.0
            if group.depth == "3D":
                half_ay = (ay1 - ay0) / 2
                cy = acy + rng.uniform(-1, 1) * half_ay * reach * params.depth_spread
        x0, x1 = cx - ext[0] / 2, cx + ext[0] / 2
        y0, y1 = cy - ext[1] / 2, cy + ext[1] / 2
        base = 0.0
        for fx0, fx1, fy0, fy1, top in footprints:
            if min(x1, fx1) - max(x0, fx0) > CONTACT_TOL and min(y1, fy1) - max(y0, fy0) > CONTACT_TOL:
                base = max(base, top)
        blocks.append(Block(tuple(dims), (cx, cy, base + ext[2] / 2), quat))  # type: ignore[arg-type]
        footprints.append((x0, x1, y0, y1, base + ext[2]))
    return Scene(blocks, {"group": group.name})


# --- paper: Battaglia et al. 2013's sequential random process -------------------------------


@dataclass(frozen=True)
class PaperParams:
    """Knobs of the paper sampler (docs/generation.md); none depends on the group.

    ``column`` is the side of the square column (2D: the width of the strip) in which block
    centres are drawn, in metres; ``max_tries`` bounds the redraws of one block's position.
    """

    size_sigma: float = 0.1
    size_delta: float = 0.2
    column: float = 0.6
    max_tries: int = 1000


_LONG_AXIS = {
    # long axis along x (across the image), y (the viewing direction), z (standing)
    "x": ((0.0, math.sqrt(0.5), 0.0, math.sqrt(0.5)), (2, 1, 0)),
    "y": ((math.sqrt(0.5), 0.0, 0.0, math.sqrt(0.5)), (0, 2, 1)),
    "z": ((0.0, 0.0, 0.0, 1.0), (0, 1, 2)),
}


def _block_dims(group: Group, rng: np.random.Generator, sigma: float, delta: float) -> list[float]:
    dims = list(UNI_SIZE)
    if group.sizes == "NonUni":
        for axis in rng.choice(3, size=2, replace=False):
            dims[axis] *= _truncnorm(rng, sigma, delta)
    return dims


def _rests_alone(cx: float, cy: float, patches: list[tuple[float, float, float, float]]) -> bool:
    """Whether a block's centre (cx, cy) lies strictly inside the convex hull of its contact
    patches (x0, x1, y0, y1): then the block alone would not fall off its support."""
    if len(patches) == 1:
        x0, x1, y0, y1 = patches[0]
        return x0 < cx < x1 and y0 < cy < y1
    from scipy.spatial import ConvexHull, QhullError

    pts = np.array([(x, y) for x0, x1, y0, y1 in patches for x in (x0, x1) for y in (y0, y1)])
    try:
        hull = ConvexHull(pts)
    except QhullError:  # patches in a line (2D towers): a segment in x at y = 0
        return bool(pts[:, 0].min() < cx < pts[:, 0].max()) and bool(pts[:, 1].min() < cy < pts[:, 1].max())
    return bool(np.all(hull.equations[:, :2] @ (cx, cy) + hull.equations[:, 2] < 0))


def sample_paper(group: Group, rng: np.random.Generator, params: PaperParams = PaperParams()) -> Scene:
    """Build a tower bottom-up as Battaglia et al. (2013) describe: blocks stacked within a square
    column by a sequential random process such that, when placed, no single block would fall off
    its support (later blocks may still make earlier ones fall).

    Each block gets a size (Uni or NonUni), a long axis along x, y or z (one in three each; a
    standing block is turned 0 or 90 degrees about z), and a centre drawn uniformly in the
    column (2D: on the strip y = 0, so the tower is one layer deep); it is lowered straight down
    onto whatever lies beneath it. A position where the block's centre is not over the convex
    hull of its contacts is redrawn. Nothing depends on the group but its three parameters.
    """
    half = params.column / 2
    blocks: list[Block] = []
    boxes: list[tuple[float, float, float, float, float]] = []  # x0, x1, y0, y1, top
    for _ in range(group.n_blocks):
        dims = _block_dims(group, rng, params.size_sigma, params.size_delta)
        axis = ("x", "y", "z")[int(rng.integers(3))]
        quat, order = _LONG_AXIS[axis]
        ext = [dims[k] for k in order]
        if axis == "z" and rng.random() < 0.5:
            quat, ext = (0.0, 0.0, math.sqrt(0.5), math.sqrt(0.5)), [dims[1], dims[0], dims[2]]
        for _try in range(params.max_tries):
            cx = float(rng.uniform(-half, half))
            cy = float(rng.uniform(-half, half)) if group.depth == "3D" else 0.0
            x0, x1, y0, y1 = cx - ext[0] / 2, cx + ext[0] / 2, cy - ext[1] / 2, cy + ext[1] / 2
            under = [
                (max(x0, bx0), min(x1, bx1), max(y0, by0), min(y1, by1), top)
                for bx0, bx1, by0, by1, top in boxes
                if min(x1, bx1) - max(x0, bx0) > CONTACT_TOL and min(y1, by1) - max(y0, by0) > CONTACT_TOL
            ]
            base = max((u[4] for u in under), default=0.0)
            patches = [u[:4] for u in under if abs(u[4] - base) <= CONTACT_TOL]
            if base == 0.0 or _rests_alone(cx, cy, patches):
                break
        else:
            raise SamplerError(f"{group}: no resting place found for a block in {params.max_tries} tries")
        blocks.append(Block(tuple(dims), (cx, cy, base + ext[2] / 2), quat))  # type: ignore[arg-type]
        boxes.append((x0, x1, y0, y1, base + ext[2]))
    return Scene(blocks, {"group": group.name})


# --- cubes: Lerer, Gross & Fergus 2016's towers of painted cubes ----------------------------

PALETTE: dict[str, tuple[float, float, float]] = {
    "red": (0.62, 0.06, 0.07),
    "green": (0.14, 0.40, 0.20),
    "blue": (0.12, 0.22, 0.55),
    "yellow": (0.85, 0.78, 0.22),
}
"""The four paints of the cubes (albedo, RGB 0..1), stored per block in the scene record."""


@dataclass(frozen=True)
class CubeParams:
    """Knobs of the cube sampler (docs/real.md).

    ``side`` is the cube's edge (m); ``offset`` the largest shift of a cube's centre from the
    centre of the cube below, along x and along y, in edges; ``p_loose`` the chance of one loose
    cube lying on the floor beside the tower.
    """

    side: float = 0.1
    offset: float | None = None
    """None takes CUBE_OFFSET[n_blocks], so that about half the towers of each size stand."""
    p_loose: float = 0.25


CUBE_OFFSET: dict[int, float] = {2: 0.7, 3: 0.6, 4: 0.5}
"""Default offset per tower height: 2 cubes stand when both shifts are under half an edge,
(0.5 / 0.7)^2 = 51% of the time; 3 and 4 cubes stood in 47% and 40% of 30 towers each at 0.6
and 0.5 (docs/real.md), so balancing the labels by rejection wastes few simulations."""


def sample_cubes(group: Group, rng: np.random.Generator, params: CubeParams = CubeParams()) -> Scene:
    """A column of ``group.n_blocks`` equal cubes, each set on the one below with a random
    horizontal offset (uniform within +-``offset`` edges in x and y, by default per tower
    height), each painted one of the four colours (no colour twice in a tower, as in the
    photographs); with chance ``p_loose`` one more
    cube lies on the floor 1.6 to 3 edges to the side. Cubes are axis-aligned and touch face to
    face, so a cube is stable on its own exactly when its centre is over the one below; whether
    the tower stands is Bullet's verdict."""
    a = params.side
    offset = params.offset if params.offset is not None else CUBE_OFFSET.get(group.n_blocks, 0.5)
    colours = [PALETTE[c] for c in np.array(list(PALETTE))[rng.permutation(len(PALETTE))]]
    blocks: list[Block] = []
    x = y = 0.0
    for i in range(group.n_blocks):
        if i:
            x += float(rng.uniform(-offset, offset)) * a
            y += float(rng.uniform(-offset, offset)) * a
        blocks.append(Block((a, a, a), (x, y, a / 2 + i * a), color=colours[i % len(colours)]))
    if rng.random() < params.p_loose:
        side = 1.0 if rng.random() < 0.5 else -1.0
        lx = side * float(rng.uniform(1.6, 3.0)) * a
        ly = float(rng.uniform(-1.5, 1.5)) * a
        paint = list(PALETTE.values())[int(rng.integers(len(PALETTE)))]
        blocks.append(Block((a, a, a), (lx, ly, a / 2), color=paint))
    return Scene(blocks, {"group": group.name})


# --- what a sampler made -------------------------------------------------------------------


def tower_structure(scene: Scene) -> dict[str, Any]:
    """The layout facts that tell a paper 3D tower from a column (axis-aligned blocks).

    ``multi_layer``: more than one block on the ground, or two blocks side by side at one level
    (the same bottom height); ``behind``: some block stands behind another (their y ranges are
    apart while their x and z ranges overlap: a second layer in depth, hidden in part);
    ``single_layer``: every block centre lies in the plane y = 0.
    """
    boxes = [(c.min(axis=0), c.max(axis=0)) for c in (b.corners() for b in scene.blocks)]
    tol = 1e-6
    on_ground = sum(lo[2] <= tol for lo, _ in boxes)
    level = behind = False
    for i, (lo_a, hi_a) in enumerate(boxes):
        for lo_b, hi_b in boxes[i + 1 :]:
            level = level or abs(lo_a[2] - lo_b[2]) <= tol
            overlap_xz = all(min(hi_a[k], hi_b[k]) - max(lo_a[k], lo_b[k]) > tol for k in (0, 2))
            apart_y = min(hi_a[1], hi_b[1]) - max(lo_a[1], lo_b[1]) <= tol
            behind = behind or (overlap_xz and apart_y)
    return {
        "height": float(max(hi[2] for _, hi in boxes)),
        "on_ground": int(on_ground),
        "multi_layer": bool(on_ground > 1 or level),
        "behind": bool(behind),
        "single_layer": all(abs(b.position[1]) < 1e-9 for b in scene.blocks),
    }


# --- the table of samplers ------------------------------------------------------------------


@dataclass(frozen=True)
class Sampler:
    """A named tower sampler: its function, its parameter record, the group family it draws and
    its defaults (balance, camera, randomization)."""

    name: str
    sample: Callable[[Group, np.random.Generator, Any], Scene]
    params: type
    balanced: bool
    """Whether datasets reject candidates to 50/50 by default (``--balance`` / ``--natural``)."""
    family: str = "paper"
    """The :attr:`teeter.scene.tower.Group.family` of the groups it draws."""
    camera: Camera = Camera()
    randomize: Randomize = NONE
    """Domain randomization on by default (the cube family's pictures are meant to be varied)."""


CUBE_CAMERA = Camera(pitch=8.0, fov=30.0, framing="ground", span=0.8)
"""A camera slightly above a tower of 10 cm cubes, about 0.8 m across the picture (docs/real.md)."""

SAMPLERS: dict[str, Sampler] = {
    "paper": Sampler("paper", sample_paper, PaperParams, balanced=False),
    "calibrated": Sampler("calibrated", sample_calibrated, TowerParams, balanced=True),
    "cubes": Sampler(
        "cubes", sample_cubes, CubeParams, balanced=True, family="cubes", camera=CUBE_CAMERA, randomize=FULL
    ),
}
DEFAULT_SAMPLER = "paper"
"""The paper's own process: teeter generate and teeter reproduce use it unless told otherwise."""


def sampler_for(groups: tuple[str, ...] | list[str]) -> str:
    """The default sampler of a list of groups: ``cubes`` for the cube family, else the paper's."""
    from teeter.scene.tower import parse_group

    families = {parse_group(g).family for g in groups}
    return "cubes" if families == {"cubes"} else DEFAULT_SAMPLER


def get_sampler(name: str) -> Sampler:
    """The sampler called ``name``; SamplerError listing the valid names otherwise."""
    try:
        return SAMPLERS[name]
    except KeyError:
        raise SamplerError(f"unknown sampler {name!r}; valid: {', '.join(SAMPLERS)}") from None
