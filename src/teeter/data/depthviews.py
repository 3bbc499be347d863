"""Depth maps and extra views of a dataset's scenes (``teeter generate --depth --views N``).

Both are off by default, so a dataset made without them has the bytes and identity it always had.
With either, every scene gets one row per view in ``views.parquet`` (:func:`write_views`), which
records the view's camera (eye, target, up, field of view, size, yaw, and the matrices the picture
was drawn with) and the paths, SHA-256 and sizes of its pictures:

- view 0 is the dataset's own camera: its picture and block mask are the scene's ``image`` and
  ``mask`` (the same files, not copies), so view 0 equals the picture the dataset has without views;
- view k >= 1 turns that camera by ``turn`` degrees about the vertical, around the tower, with the
  same framing, and its pictures live under ``views/<k>/`` (:func:`view_path`);
- a depth map (``depths/``, :func:`depth_png`) is a 16-bit greyscale PNG of z-depth in millimetres.

The segmentation per block of every view is its block-id mask (``mask``, as the dataset's own:
0 no block, k + 1 block k), written when the dataset has masks. Every pixel of a picture, mask
and depth map shows what the ray through its bottom-left corner meets (pybullet's TinyRenderer
samples there): pixel (row v, column u) of an S px picture is image point (u, v + 1), normalised
x = 2u/S - 1, y = 1 - 2(v + 1)/S. :mod:`teeter.data.dataset` makes and writes them, :mod:`teeter.data.verify`
checks them, :mod:`teeter.data.export` carries them (:func:`with_views`); torch-free
(docs/dataset.md#depth-and-views).
"""

from __future__ import annotations

import io
import math
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from teeter.base.files import atomic_path, checksum
from teeter.data.datafolder import DatasetError, sha256
from teeter.rendering.renderer import Rendering, render, to_png
from teeter.scene.camera import Camera
from teeter.scene.tower import Scene

MAX_VIEWS = 36
"""The most views a scene may have (one every 10 degrees): each costs a rendering per scene."""
DEPTH_SCALE = 1000
"""Depth map units per metre: a stored value is millimetres."""
DEPTH_FAR = 65.535
"""The farthest depth a 16-bit map holds (m); a surface further away is stored as 0, like the
background, and the dataset camera's far plane is 100 m."""
VIEW_PICTURES = ("image", "mask", "depth_map")
"""The pictures a view may have, each with ``<kind>_sha256`` and ``<kind>_bytes`` in views.parquet."""
VIEW_FOLDERS = {"image": "images", "mask": "masks", "depth_map": "depths"}


class ViewsError(DatasetError):
    """Views or depth asked for in a way that cannot be made (the message says what is valid)."""


@dataclass(frozen=True)
class TurnedCamera(Camera):
    """A :class:`Camera` turned about the tower by any yaw (-180 to 180 degrees): a dataset's
    extra views see the tower from every side, while ``--yaw`` stays within -45 to 45."""

    def __post_init__(self) -> None:
        if not -180 <= self.yaw <= 180:
            raise ViewsError(f"a view's yaw must be -180 to 180 degrees, got {self.yaw:g}")
        Camera(**{**asdict(self), "yaw": 0.0})  # the other values, checked as any camera's


def even_turns(count: int) -> tuple[float, ...]:
    """``count`` turns evenly spaced around the tower, the first 0 (the dataset's own camera)."""
    return tuple(360.0 * k / count for k in range(count))


def parse_views(count: str | None = None, yaws: str | None = None) -> tuple[float, ...] | None:
    """The views ``--views N`` or ``--yaws A,B,...`` (degrees) ask for, checked
    (:func:`check_views`); None when neither is given. ViewsError for anything else."""
    if count is not None and yaws is not None:
        raise ViewsError("give --views or --yaws, not both")
    if count is not None:
        try:
            n = int(count)
        except ValueError:
            raise ViewsError(f"--views must be a whole number, 1 to {MAX_VIEWS} (got {count!r})") from None
        if not 1 <= n <= MAX_VIEWS:
            raise ViewsError(f"--views must be 1 to {MAX_VIEWS} (got {n})")
        return even_turns(n)
    if yaws is None:
        return None
    try:
        turns = tuple(float(part) for part in yaws.split(","))
    except ValueError:
        raise ViewsError(f"--yaws must be comma-separated degrees like 0,90,180 (got {yaws!r})") from None
    check_views(turns)
    return turns


def check_views(views: Sequence[float] | None) -> None:
    """ViewsError unless ``views`` is None or 1 to :data:`MAX_VIEWS` distinct finite turns
    (degrees, -360 to 360 exclusive, distinct as directions), the first 0: view 0 is the
    dataset's own picture."""
    if views is None:
        return
    if not isinstance(views, tuple) or not all(
        isinstance(t, (int, float)) and not isinstance(t, bool) for t in views
    ):
        raise ViewsError(f"views must be a tuple of turns in degrees (got {views!r})")
    bad = [t for t in views if not math.isfinite(t)]
    if bad:
        raise ViewsError(f"a view's turn must be a finite number of degrees (got {bad[0]:g})")
    if not 1 <= len(views) <= MAX_VIEWS:
        raise ViewsError(f"a scene has 1 to {MAX_VIEWS} views (got {len(views)})")
    if views[0] != 0:
        raise ViewsError(f"the first view is the dataset's own camera: start with turn 0 (got {views[0]:g})")
    bad = [t for t in views if not -360 < t < 360]
    if bad:
        raise ViewsError(f"a view's turn must be above -360 and below 360 degrees (got {bad[0]:g})")
    seen: dict[float, float] = {}
    for t in views:
        key = round(t % 360.0, 9) % 360.0
        if key in seen:
            raise ViewsError(f"views {seen[key]:g} and {t:g} degrees are the same camera; give each once")
        seen[key] = t


def view_camera(camera: Camera, turn: float) -> Camera:
    """``camera`` turned by ``turn`` degrees about the vertical (yaw wrapped into -180..180);
    turn 0 gives ``camera`` itself, so view 0 is drawn exactly as the dataset's picture."""
    if turn == 0:
        return camera
    yaw = (camera.yaw + turn + 180.0) % 360.0 - 180.0
    return TurnedCamera(**{**asdict(camera), "yaw": yaw})


def depth_png(depth: np.ndarray) -> bytes:
    """A z-depth map (m, NaN for no surface) as a 16-bit greyscale PNG in millimetres, rounded to
    the nearest: 0 for the background and for anything beyond :data:`DEPTH_FAR`."""
    mm = np.rint(np.nan_to_num(depth, nan=0.0) * DEPTH_SCALE)
    mm[(mm < 1) | (mm > 65535)] = 0
    return to_png(mm.astype(np.uint16))


def read_depth(data: bytes) -> np.ndarray:
    """A depth map PNG (:func:`depth_png`) back as z-depth in metres, NaN where it stores 0."""
    from PIL import Image

    mm = np.asarray(Image.open(io.BytesIO(data)), dtype=np.float64)
    return np.where(mm > 0, mm / DEPTH_SCALE, np.nan)


def camera_record(pic: Rendering, turn: float) -> dict[str, Any]:
    """The camera a picture was drawn through, read from its matrices (so a randomized look's
    jitter and roll are in it), as views.parquet records it: ``turn`` (degrees from view 0),
    ``yaw`` and ``pitch`` (degrees, as :class:`Camera` counts them, to 1e-6: the float32 matrices
    hold no more), ``fov`` (vertical =
    horizontal, degrees), ``size`` (px), ``eye``, ``target`` and ``up`` (world, m; ``up`` the
    picture's upward axis), and the ``view_matrix`` and ``projection_matrix`` themselves."""
    m = np.array(pic.view).reshape(4, 4).T
    forward = -m[2, :3]
    return {
        "turn": float(turn),
        "yaw": round(math.degrees(math.atan2(-forward[0], forward[1])), 6),
        "pitch": round(math.degrees(math.asin(max(-1.0, min(1.0, -float(forward[2]))))), 6),
        "fov": round(2 * math.degrees(math.atan(1 / pic.projection[5])), 6),
        "size": int(pic.rgb.shape[0]),
        "eye": [float(v) for v in -m[:3, :3].T @ m[:3, 3]],
        "target": [float(v) for v in pic.target],
        "up": [float(v) for v in m[1, :3]],
        "view_matrix": list(pic.view),
        "projection_matrix": list(pic.projection),
    }


def view_pictures(
    scene: Scene,
    first: Rendering,
    camera: Camera,
    views: tuple[float, ...] | None,
    *,
    mask: bool,
    depth: bool,
) -> list[dict[str, Any]]:
    """Every view of ``scene``: its camera record and its pictures' bytes (``image``, ``mask``,
    ``depth_map``; None where not made). ``first`` is the dataset's own picture, drawn through
    ``camera``: it is view 0, whose image and mask the dataset stores already."""
    size = int(first.rgb.shape[0])
    out = []
    for k, turn in enumerate(views or (0.0,)):
        pic = first if k == 0 else render(scene, size, camera=view_camera(camera, turn))
        out.append(
            {
                "view": k,
                "camera": camera_record(pic, turn),
                "image": None if k == 0 else pic.png(),
                "mask": pic.mask_png() if mask and k else None,
                "depth_map": depth_png(pic.depth) if depth and pic.depth is not None else None,
            }
        )
    return out


def view_path(kind: str, view: int, group: str, scene_id: str) -> str:
    """Where view ``view``'s picture of ``kind`` lives, relative to the dataset folder (view 0's
    image and mask are the dataset's own: :func:`teeter.data.datafolder.picture_path`)."""
    top = "" if view == 0 else f"views/{view}/"
    return f"{top}{VIEW_FOLDERS[kind]}/{group}/{scene_id}.png"


def write_pictures(
    made: list[dict[str, Any]],
    group: str,
    scene_id: str,
    own: dict[str, tuple[str | None, bytes | None]],
    put: Callable[[str, bytes], None],
) -> list[dict[str, Any]]:
    """Write each view's pictures with ``put`` and return its ledger record: the camera and each
    picture's path, SHA-256 and size. View 0's image and mask are ``own`` (the scene's path and
    bytes of each, written already)."""
    records = []
    for v in made:
        rec: dict[str, Any] = {"view": v["view"], **v["camera"]}
        for kind in VIEW_PICTURES:
            path, data = None, v[kind]
            if data is not None:
                path = view_path(kind, v["view"], group, scene_id)
                put(path, data)
            elif v["view"] == 0:
                path, data = own.get(kind, (None, None))
            rec[kind] = path if data is not None else None
            rec[f"{kind}_sha256"] = sha256(data) if data is not None else None
            rec[f"{kind}_bytes"] = len(data) if data is not None else None
        records.append(rec)
    return records


def views_schema() -> Any:
    """The Arrow schema of views.parquet."""
    import pyarrow as pa

    text, whole, real = pa.large_string(), pa.int64(), pa.float64()
    columns = [("scene_id", text), ("group", text), ("view", whole), ("turn", real), ("yaw", real)]
    columns += [("pitch", real), ("fov", real), ("size", whole)]
    columns += [(k, pa.list_(real)) for k in ("eye", "target", "up", "view_matrix", "projection_matrix")]
    for kind in VIEW_PICTURES:
        columns += [(kind, text), (f"{kind}_sha256", text), (f"{kind}_bytes", whole)]
    return pa.schema(columns)


def view_rows(ledger_rows: list[dict[str, Any]], group: str) -> list[dict[str, Any]]:
    """The views.parquet rows of a group's scenes (its accepted ledger rows that the index
    holds), one per scene and view, in their order."""
    names = views_schema().names
    return [
        {k: {"scene_id": r["scene_id"], "group": group, **v}.get(k) for k in names}
        for r in ledger_rows
        for v in r.get("views") or []
    ]


def write_views(out: Path, parts: Sequence[list[dict[str, Any]]]) -> dict[str, Any]:
    """Write views.parquet from each group's :func:`view_rows` (a row group each, atomically) and
    return its checksum for the card."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    schema = views_schema()
    with atomic_path(out / "views.parquet") as tmp:
        with pq.ParquetWriter(tmp, schema) as writer:
            for rows in parts:
                writer.write_table(pa.Table.from_pylist(rows, schema=schema))
        return checksum(tmp)


def _views_bytes(data: str | Path) -> bytes | None:
    """views.parquet of a dataset, checked against the SHA-256 and size the card records; None
    for a dataset made without ``--depth`` or ``--views``."""
    from teeter.data.datafolder import index_problem, load_card, read_file

    recorded = load_card(data).get("checksums", {}).get("views.parquet")
    if recorded is None:
        return None
    raw = read_file(data, "views.parquet")
    problem = index_problem(recorded, sha256(raw), len(raw))
    if problem is not None:
        raise ViewsError(f"{data}/views.parquet: {problem} (damaged or replaced); see teeter verify {data}")
    return raw


def load_views(data: str | Path) -> Any:
    """The views table of a dataset (a DataFrame, one row per scene and view), checked against
    the card; ViewsError for a dataset made without ``--depth`` or ``--views``."""
    import pandas as pd

    raw = _views_bytes(data)
    if raw is None:
        raise ViewsError(f"{data} has no views: it was made without --depth or --views")
    return pd.read_parquet(io.BytesIO(raw))


CAMERA_FIELDS = (
    "turn",
    "yaw",
    "pitch",
    "fov",
    "size",
    "eye",
    "target",
    "up",
    "view_matrix",
    "projection_matrix",
)
"""The columns of views.parquet that record a view's camera (:func:`camera_record`)."""


def with_views(data: str | Path, table: Any) -> tuple[Any, list[str]]:
    """``table`` (index rows, an Arrow table) with each scene's views beside it, for an export:
    ``depth_map`` (view 0's depth map), then per view k >= 1 ``view_<k>_image``, ``view_<k>_mask``,
    ``view_<k>_depth_map`` (paths, each with its ``_sha256``) where made, and per view
    ``view_<k>_camera`` (its camera record as JSON); and the names of the picture columns added.
    A dataset without views.parquet gives ``table`` as it is."""
    import json

    import pyarrow as pa
    import pyarrow.parquet as pq

    raw = _views_bytes(data)
    if raw is None:
        return table, []
    rows = pq.read_table(io.BytesIO(raw)).to_pylist()
    by = {(r["scene_id"], r["view"]): r for r in rows}
    ids = table["scene_id"].to_pylist()
    added = []
    for k in range(max(r["view"] for r in rows) + 1):
        mine = [by[(s, k)] for s in ids]
        for kind in VIEW_PICTURES:
            name = kind if k == 0 else f"view_{k}_{kind}"
            if (k == 0 and kind != "depth_map") or all(r[kind] is None for r in mine):
                continue
            for column, key in ((name, kind), (f"{name}_sha256", f"{kind}_sha256")):
                table = table.append_column(column, pa.array([r[key] for r in mine], pa.large_string()))
            added.append(name)
        cameras = [json.dumps({f: r[f] for f in CAMERA_FIELDS}) for r in mine]
        table = table.append_column(f"view_{k}_camera", pa.array(cameras, pa.large_string()))
    return table, added
