"""How many pixels a tower's verdict hinges on: the visibility bound of the ceiling ladder.

The analytic statics judge (:mod:`teeter.physics.statics`) decides a tower by its margin: the signed
distance from the centre of mass of the worst sub-stack (the load of the block ``critical``) to
the edge of the convex hull of what that load rests on. A picture can only tell stands from falls
where that distance spans at least about a pixel. This module projects it through the camera that
drew the dataset's pictures:

    pixels = |margin| * f / depth,   f = (size / 2) / tan(fov / 2)

``f`` is the focal length in pixels of a ``size`` x ``size`` picture with the camera's vertical
(= horizontal) field of view, and ``depth`` the distance, along the camera's viewing axis, from the
eye to the *deciding point*: the worst sub-stack's centre of mass (x, y) at the height of the
bottom face of the block that carries it, where the support's edge is. The camera is placed
exactly as the renderer places it for that tower (:func:`teeter.scene.camera.matrices`, the dataset
card's camera, or the scene's own look, moved as :mod:`teeter.rendering.renderer` moves it). ``f / depth``
is the scale of a length parallel to the image plane at that depth; a margin that points along the
viewing direction is drawn shorter still (foreshortened by the pitch), so ``pixels`` is an upper
bound on the overhang's size in the picture, and the share of towers under one pixel is a lower
bound on the share no picture of that size can decide.

The *visibility oracle* at a size is right on every tower whose margin spans at least one pixel
and, on the others, gives the constant predictor's answer (its test cell's majority): the best a
judge can do that sees exactly what is visible. Torch-free.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from teeter.base.errors import TeeterError
from teeter.physics.statics import analytic_judge
from teeter.scene.camera import Camera, matrices
from teeter.scene.tower import Scene, scene_from_dict

PICTURE_SIZES = (64, 128, 256)
"""The picture sizes the ceiling ladder projects every margin to (px)."""
ONE_PIXEL = 1.0
"""A margin shorter than this in the picture (px) leaves the verdict undecidable at that size."""
LEGACY_CAMERA = {"pitch": 12.0, "yaw": 0.0, "fov": 30.0, "framing": "auto"}
"""The camera of a dataset card made before the camera was recorded (as :mod:`teeter.data.rerender`)."""


class VisibilityError(TeeterError, ValueError):
    """A picture size that cannot be projected to, or a dataset without the geometry to project."""


def check_sizes(sizes: Sequence[int]) -> tuple[int, ...]:
    """``sizes`` as a tuple of whole numbers of pixels, 16 to 2048 (the renderer's range), each once."""
    out = []
    for s in sizes:
        if isinstance(s, bool) or not isinstance(s, int) or not 16 <= s <= 2048:
            raise VisibilityError(f"picture sizes must be whole numbers of pixels, 16 to 2048; got {s!r}")
        if s not in out:
            out.append(s)
    if not out:
        raise VisibilityError("give at least one picture size")
    return tuple(out)


def scene_camera(scene: Scene, card_camera: dict[str, Any]) -> Camera:
    """The camera that drew ``scene``'s picture: its look's (moved by the look's pitch, field of
    view and distance, as the renderer moves it), else the dataset card's."""
    look = scene.meta.get("look") if isinstance(scene.meta.get("look"), dict) else None
    if look and "camera" in look:
        from teeter.rendering.renderer import NEUTRAL, _looked_camera

        return _looked_camera(Camera(**look["camera"]), {**NEUTRAL, **look})
    return Camera(**card_camera)


def deciding_point(scene: Scene) -> tuple[np.ndarray, float]:
    """The point where the tower's verdict is decided (the worst sub-stack's centre of mass at the
    height of its support; the whole tower's on the ground where that is the worst) and the tower's
    margin (m; -inf when a block floats)."""
    a = analytic_judge(scene)
    whole = a.margin < a.block_margins[a.critical]
    idx = list(range(len(scene.blocks))) if whole else sorted(_load(a.supports, a.critical))
    volume = np.array([scene.blocks[k].volume for k in idx])
    centre = np.array([scene.blocks[k].position for k in idx], dtype=float)
    com = (volume[:, None] * centre).sum(axis=0) / volume.sum()
    base = min(idx, key=lambda k: scene.blocks[k].corners()[:, 2].min()) if whole else a.critical
    bottom = float(scene.blocks[base].corners()[:, 2].min())
    return np.array([com[0], com[1], bottom]), float(a.margin)


def _load(supports: list[list[int]], i: int) -> set[int]:
    above: dict[int, list[int]] = {}
    for k, under in enumerate(supports):
        for j in under:
            above.setdefault(j, []).append(k)
    seen, todo = {i}, [i]
    while todo:
        for k in above.get(todo.pop(), []):
            if k not in seen:
                seen.add(k)
                todo.append(k)
    return seen


def depth_and_focal(scene: Scene, camera: Camera, point: np.ndarray) -> tuple[float, float]:
    """(depth of ``point`` along the viewing axis in metres, focal length in pixels of a 1 px
    picture): a length L at that depth, parallel to the image plane, spans L * focal / depth * size px."""
    view, _ = matrices(scene, camera)
    eye_space = np.array(view).reshape(4, 4).T @ np.append(point, 1.0)
    return float(-eye_space[2]), 0.5 / math.tan(math.radians(camera.fov) / 2)


def margin_pixels(scene: Scene, card_camera: dict[str, Any], sizes: Sequence[int]) -> dict[str, Any]:
    """One tower's margin (mm), the deciding point's depth (m), metres per pixel at the first size
    and the margin in pixels at each size (``px_<size>``; inf for a floating block)."""
    point, margin = deciding_point(scene)
    depth, focal = depth_and_focal(scene, scene_camera(scene, card_camera), point)
    per_metre = focal / depth
    out: dict[str, Any] = {
        "margin_mm": 1000 * margin if math.isfinite(margin) else None,
        "depth_m": depth,
        "mm_per_px": {str(s): 1000 / (per_metre * s) for s in sizes},
    }
    for s in sizes:
        out[f"px_{s}"] = abs(margin) * per_metre * s if math.isfinite(margin) else math.inf
    return out


def visibility_frame(index: pd.DataFrame, card: dict[str, Any], sizes: Sequence[int]) -> pd.DataFrame:
    """For the rows of a dataset index (scene_id, group, stable, scene): each tower's margin in mm,
    its deciding point's depth, and its margin in pixels at each of ``sizes`` (``px_<size>``)."""
    sizes = check_sizes(sizes)
    camera = card.get("parameters", {}).get("camera", LEGACY_CAMERA)
    rows = []
    for r in index.itertuples(index=False):
        m = margin_pixels(scene_from_dict(json.loads(r.scene), check=False), camera, sizes)
        m.pop("mm_per_px")
        rows.append({"scene_id": r.scene_id, "group": r.group, "stable": bool(r.stable), **m})
    return pd.DataFrame(rows)


def constant_falls(stable: pd.Series) -> bool:
    """The constant predictor's answer on a cell: "falls" when most of it falls ("stands" on a tie)."""
    return bool((~stable.astype(bool)).sum() > stable.astype(bool).sum())


def oracle_p_fall(frame: pd.DataFrame, size: int) -> np.ndarray:
    """The visibility oracle's p_fall at ``size`` px for the rows of :func:`visibility_frame`: the
    true answer where the margin spans at least :data:`ONE_PIXEL`, the row's group's constant
    answer elsewhere."""
    truth = (~frame["stable"].astype(bool)).to_numpy(dtype=float)
    guess = frame.groupby("group")["stable"].transform(constant_falls).to_numpy(dtype=float)
    visible = frame[f"px_{size}"].to_numpy() >= ONE_PIXEL
    return np.where(visible, truth, guess)


def write_frame(frame: pd.DataFrame, path: str | Path) -> None:
    """The per-tower visibility table as CSV, atomically."""
    from teeter.base.files import atomic_path

    with atomic_path(path) as tmp:
        frame.to_csv(tmp, index=False, float_format="%.6g")
