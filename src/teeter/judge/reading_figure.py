"""``teeter show DIR ID --estimate FILE``: a dataset picture with the true boxes drawn over it,
beside the same picture with a reading's boxes, so a reader's misses can be seen where they are.

Each box is drawn as the 12 edges between its 8 corners, projected through the camera that drew
the picture (:func:`teeter.judge.visibility.scene_camera` framed on the true tower by
:func:`teeter.scene.camera.matrices`, then the look's roll and crop, as the renderer applies them),
so the true wireframes lie on the picture's block pixels. Torch-free; a ``matplotlib.figure.Figure``
without pyplot, written whole or not at all.
"""

from __future__ import annotations

import io
import math
from pathlib import Path
from typing import Any

import numpy as np

from teeter.base.errors import TeeterError
from teeter.base.files import atomic_path
from teeter.data.datafolder import get_sim, load_card, load_index, read_file
from teeter.judge.readings import judge_reading
from teeter.judge.visibility import LEGACY_CAMERA, scene_camera
from teeter.physics.statics import analytic_judge
from teeter.scene.camera import matrices, to_pixels
from teeter.scene.tower import Scene

EDGES = tuple((i, j) for i in range(8) for j in range(i + 1, 8) if bin(i ^ j).count("1") == 1)
"""The 12 edges of a box as pairs of :meth:`teeter.scene.tower.Block.corners` indices (corners
that differ along one axis only)."""
TRUE_RGB = "#1a7f37"
READ_RGB = "#d97706"


class ReadingFigureError(TeeterError, ValueError):
    """A dataset picture that cannot be drawn on (missing or not a picture)."""


def box_pixels(blocks: Scene, frame: Scene, camera: Any, size: int) -> np.ndarray:
    """k x 8 x 2: each block's corners of ``blocks`` as (column, row) pixels of the ``size`` px
    picture of ``frame`` drawn through ``camera`` (a :class:`teeter.scene.camera.Camera`), with
    ``frame``'s look (roll, crop) applied as :mod:`teeter.rendering.renderer` applies it."""
    view, proj = matrices(frame, camera)
    look = frame.meta.get("look") if isinstance(frame.meta.get("look"), dict) else {}
    corners = np.array([b.corners() for b in blocks.blocks]).reshape(-1, 3)
    pixels = to_pixels(corners, size, view, proj)
    roll = math.radians(float(look.get("roll", 0.0)))
    if roll:
        ndc = np.column_stack([pixels[:, 0] / size * 2 - 1, 1 - pixels[:, 1] / size * 2])
        turn = np.array([[math.cos(roll), -math.sin(roll)], [math.sin(roll), math.cos(roll)]])
        ndc = ndc @ turn.T
        pixels = np.column_stack([(ndc[:, 0] + 1) / 2 * size, (1 - ndc[:, 1]) / 2 * size])
    crop = float(look.get("crop", 1.0))
    if crop < 1.0:
        side = crop * size
        origin = np.array([float(look.get(k, 0.5)) * (size - side) for k in ("crop_x", "crop_y")])
        pixels = (pixels - origin) * size / side
    return pixels.reshape(len(blocks.blocks), 8, 2)


def _picture(data: str | Path, scene_id: str) -> np.ndarray:
    from PIL import Image, UnidentifiedImageError

    index = load_index(data)
    name = str(index.loc[index["scene_id"] == scene_id, "image"].iloc[0])
    try:
        with Image.open(io.BytesIO(read_file(data, name))) as opened:
            return np.asarray(opened.convert("RGB"))
    except (UnidentifiedImageError, OSError, SyntaxError, ValueError) as e:
        raise ReadingFigureError(
            f"{data}/{name} does not decode as a picture ({type(e).__name__}); "
            "check the dataset with: teeter verify DATA"
        ) from None


def _verdict(stable: bool) -> str:
    return "stands" if stable else "falls"


def show_reading(data: str | Path, scene_id: str, read: Scene, out: str | Path) -> Path:
    """Write the PNG of scene ``scene_id`` of dataset ``data``: its picture twice, the true boxes
    over the left, the boxes of the reading ``read`` (a scene file's, :func:`load_scene`) over the
    right, each panel titled with its block count and its statics verdict (the reading's through
    :func:`teeter.judge.readings.judge_reading`, which sets its blocks down first). Everything is
    read before anything is written."""
    from matplotlib.figure import Figure

    record = get_sim(data, scene_id)
    truth: Scene = record["scene"]
    camera = scene_camera(truth, load_card(data)["parameters"].get("camera", LEGACY_CAMERA))
    picture = _picture(data, scene_id)
    size = picture.shape[0]
    true_verdict = _verdict(analytic_judge(truth).stable)
    read_verdict = _verdict(judge_reading(read).p_fall == 0)
    panels = [
        (truth, TRUE_RGB, f"truth: {len(truth.blocks)} blocks, statics {true_verdict}"),
        (read, READ_RGB, f"reading: {len(read.blocks)} blocks, statics {read_verdict}"),
    ]
    fig = Figure(figsize=(8.0, 4.4))
    axes = fig.subplots(1, 2, squeeze=False)[0]
    for ax, (blocks, colour, title) in zip(axes, panels):
        ax.imshow(picture, extent=(0, size, size, 0), interpolation="nearest")
        for box in box_pixels(blocks, truth, camera, size):
            for i, j in EDGES:
                ax.plot(*box[[i, j]].T, color=colour, linewidth=1.2)
        ax.set_xlim(0, size)
        ax.set_ylim(size, 0)
        ax.set_title(title, fontsize=10)
        ax.axis("off")
    fig.suptitle(f"{scene_id}  Bullet: {_verdict(record['stable'])}", fontsize=11)
    fig.tight_layout()
    path = Path(out)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=100, format="png")
    return path
