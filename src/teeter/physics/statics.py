"""Analytic statics: whether a tower of rigid blocks can stand, from its geometry alone (docs/baselines.md).

For every block, the centre of mass of everything the block carries must lie over the convex hull
of the contacts beneath; :func:`analytic_judge` reports by how much (the margin, signed) and where
the tower first fails (:attr:`AnalyticResult.critical_block` and its load). Nothing is simulated,
so it is cheap and exact for rigid blocks in a support tree: physics uses it to hand towers near
the edge to Bullet, a dataset's index stores its columns, training scores fall masks against its
critical stack and :mod:`teeter.judge.baselines` scores it as a judge. It depends on the scene alone.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from teeter.base.errors import TeeterError
from teeter.scene.tower import CONTACT_TOL, Block, Scene

FACE_TOL = 1e-6
"""Two faces touch when their heights differ by at most this (m)."""
MARGIN_SCALE = 0.002
"""The analytic judge's p_fall is 1 / (1 + exp(margin / MARGIN_SCALE)): a score that orders towers
by margin (for ROC-AUC) and crosses 0.5 at margin 0; it is not fitted to anything."""
AGREEMENT_TOL = 0.008
"""Measured on 1600 generated towers: Bullet's label and the analytic verdict agree on every tower
whose |margin| exceeds this (m). Nearer the edge Bullet is the more pessimistic: every tower with a
negative margin fell, but some with margins up to 7.6 mm (10-14 blocks) fell too (docs/baselines.md)."""


class BaselineError(TeeterError, ValueError):
    """Bad parameters for a baseline, or a scene it cannot judge; the message says what is valid."""


@dataclass
class AnalyticResult:
    """The statics verdict. ``block_margins[i]`` is the signed distance (m) of the centre of mass of
    block i's load (i and everything resting on it, transitively) from the boundary of the convex
    hull of that load's contacts with what lies beneath: positive inside, negative outside."""

    stable: bool
    margin: float
    """The tower's margin: the smallest of the sub-stack margins (-inf: a block floats)."""
    block_margins: list[float]
    critical: int
    """The block whose load has the smallest margin."""
    critical_block: int
    """Where the tower first fails: the lowest block (bottom height, then index) whose load's
    centre of mass is not inside its support (margin <= 0); for a tower judged stable, ``critical``
    (where it comes nearest to failing). Unlike ``critical`` it names the base of the largest
    failing sub-stack when several fail, not the one furthest out."""
    critical_stack: list[int]
    """The blocks of ``critical_block``'s load, ascending: the sub-stack that statics says falls."""
    tree: bool
    """Every block rests on exactly one block or the ground: then the verdict is exact."""
    supports: list[list[int]] = field(default_factory=list)
    """What each block rests on (-1: the ground)."""

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["margin"] = _finite(self.margin)
        d["block_margins"] = [_finite(m) for m in self.block_margins]
        return d


def _finite(v: float) -> float | None:
    return float(v) if math.isfinite(v) else None


def _extents(b: Block, i: int) -> tuple[np.ndarray, np.ndarray]:
    r = b.rotation()
    if not np.allclose(np.abs(r), np.round(np.abs(r)), atol=1e-6):
        raise BaselineError(
            f"block {i}: the analytic judge needs axis-aligned blocks (turned by multiples of 90 degrees)"
        )
    c = b.corners()
    return c.min(axis=0), c.max(axis=0)


def signed_distance(point: np.ndarray, polygon: np.ndarray) -> float:
    """Signed distance of a 2D point from the boundary of the convex hull of ``polygon`` (k x 2
    points): positive inside, negative outside."""
    from scipy.spatial import ConvexHull

    hull = ConvexHull(polygon)
    plane = hull.equations[:, :2] @ point + hull.equations[:, 2]
    if np.all(plane <= 0):
        return float(-plane.max())
    ring = polygon[hull.vertices]
    a, b = ring, np.roll(ring, -1, axis=0)
    ab = b - a
    t = np.clip(np.einsum("ij,ij->i", point - a, ab) / np.einsum("ij,ij->i", ab, ab), 0, 1)
    nearest = a + t[:, None] * ab
    return -float(np.min(np.linalg.norm(point - nearest, axis=1)))


def _patch(lo_a: np.ndarray, hi_a: np.ndarray, lo_b: np.ndarray, hi_b: np.ndarray) -> np.ndarray | None:
    x0, x1 = max(lo_a[0], lo_b[0]), min(hi_a[0], hi_b[0])
    y0, y1 = max(lo_a[1], lo_b[1]), min(hi_a[1], hi_b[1])
    if x1 - x0 <= CONTACT_TOL or y1 - y0 <= CONTACT_TOL:
        return None
    return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]])


def analytic_judge(scene: Scene) -> AnalyticResult:
    """Judge ``scene`` from its geometry alone (uniform density, rigid blocks, vertical loads).

    Block i rests on block j when j's top face is at i's bottom height (within FACE_TOL) and the
    footprints overlap; the contact patch is the overlap rectangle. For each block i the load
    U(i) = i plus everything resting on it, transitively, must have its centre of mass over the
    convex hull of the patches through which U(i) rests on blocks outside it or on the ground;
    the whole scene is checked the same way. Each check is necessary for equilibrium; when every
    block rests on one thing only (a support tree) they are also sufficient, so the verdict is
    exact for rigid blocks, in 2D and 3D alike.
    """
    n = len(scene.blocks)
    boxes = [_extents(b, i) for i, b in enumerate(scene.blocks)]
    com = np.array([b.position[:2] for b in scene.blocks], dtype=float)
    mass = np.array([b.volume for b in scene.blocks])
    rests: list[list[tuple[int, np.ndarray]]] = []
    for i, (lo, hi) in enumerate(boxes):
        under: list[tuple[int, np.ndarray]] = []
        if lo[2] <= FACE_TOL:
            under.append((-1, _patch(lo, hi, lo, hi)))  # type: ignore[arg-type]
        for j, (lo_j, hi_j) in enumerate(boxes):
            if j != i and abs(hi_j[2] - lo[2]) <= FACE_TOL:
                patch = _patch(lo, hi, lo_j, hi_j)
                if patch is not None:
                    under.append((j, patch))
        rests.append(under)
    above: list[list[int]] = [[] for _ in range(n)]
    for i, under in enumerate(rests):
        for j, _ in under:
            if j >= 0:
                above[j].append(i)

    def load(i: int) -> frozenset[int]:
        seen, todo = {i}, [i]
        while todo:
            for k in above[todo.pop()]:
                if k not in seen:
                    seen.add(k)
                    todo.append(k)
        return frozenset(seen)

    def margin(members: frozenset[int]) -> float:
        idx = sorted(members)
        patches = [p for k in idx for j, p in rests[k] if j not in members]
        if not patches:
            return -math.inf
        centre = (mass[idx, None] * com[idx]).sum(axis=0) / mass[idx].sum()
        return signed_distance(centre, np.concatenate(patches))

    loads = [load(i) for i in range(n)]
    block_margins = [margin(u) for u in loads]
    everything = frozenset(range(n))
    whole = block_margins[loads.index(everything)] if everything in loads else margin(everything)
    critical = int(np.argmin(block_margins))
    tower = min(whole, block_margins[critical])
    failing = [i for i in range(n) if block_margins[i] <= 0]
    base = min(failing, key=lambda i: (boxes[i][0][2], i)) if failing else critical
    return AnalyticResult(
        stable=bool(tower > 0),
        margin=float(tower),
        block_margins=[float(m) for m in block_margins],
        critical=critical,
        critical_block=base,
        critical_stack=sorted(loads[base]),
        tree=all(len(u) == 1 for u in rests),
        supports=[[j for j, _ in u] for u in rests],
    )


def analytic_p_fall(margin: float) -> float:
    """The analytic judge's fall score for a margin (m): above 0.5 exactly when margin < 0."""
    if margin == -math.inf:
        return 1.0
    return float(0.5 * (1 - math.tanh(margin / (2 * MARGIN_SCALE))))
